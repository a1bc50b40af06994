"""PortalLight: the dome seen only through its portals (usdibl_hydra.lights.PortalDome).

Ground truth: a constant dome of radiance L seen from a point through a square of side s at
height h above it, parallel to the receiver, gives E = L * pi * F with F the point-to-rectangle
form factor (four corner rectangles, e.g. Howell's catalogue C-11):
F_corner = 1/(2 pi) [X/sqrt(1+X^2) atan(Y/sqrt(1+X^2)) + Y/sqrt(1+Y^2) atan(X/sqrt(1+Y^2))].
"""
from __future__ import annotations

import math

import numpy as np
from pxr import Gf, UsdGeom, UsdLux, Vt

from hydra_stages import bind, new_stage, preview_material
from usdibl_hydra import irradiance_at
from usdibl_hydra.scene import load_scene
from usdibl_hydra.lights import PortalDome

SIDE, HEIGHT, L = 1.0, 1.0, 2.0
#: The receiver sits 1 mm above the floor (off the surface), so its height below the opening is:
DEPTH = HEIGHT - 1e-3
#: Relative tolerance of a 2048-path estimate: its spread across seeds is 0.6% (4 seeds at 1024
#: paths: 0.8%), so 2.5% is over 4 standard deviations.
TOL = 0.025


def _form_factor_square(side: float, height: float) -> float:
    x = y = (side / 2) / height
    corner = (x / math.sqrt(1 + x * x) * math.atan(y / math.sqrt(1 + x * x))
              + y / math.sqrt(1 + y * y) * math.atan(x / math.sqrt(1 + y * y))) / (2 * math.pi)
    return 4 * corner


def _room(stage, half: float, height: float, hole: float) -> None:
    """A black closed box (floor y=0, ceiling y=height) whose ceiling has a centred square hole."""
    h, a = half, hole / 2
    pts = [(-h, 0, -h), (h, 0, -h), (h, 0, h), (-h, 0, h),           # 0-3 floor
           (-h, height, -h), (h, height, -h), (h, height, h), (-h, height, h),  # 4-7 ceiling corners
           (-a, height, -a), (a, height, -a), (a, height, a), (-a, height, a)]  # 8-11 hole corners
    faces = [(0, 1, 2, 3), (0, 4, 5, 1), (1, 5, 6, 2), (2, 6, 7, 3), (3, 7, 4, 0),
             (4, 8, 9, 5), (5, 9, 10, 6), (6, 10, 11, 7), (7, 11, 8, 4)]  # walls and the ceiling ring
    mesh = UsdGeom.Mesh.Define(stage, "/Room")
    mesh.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(*p) for p in pts]))
    mesh.CreateFaceVertexCountsAttr([4] * len(faces))
    mesh.CreateFaceVertexIndicesAttr([i for f in faces for i in f])
    mesh.CreateDoubleSidedAttr(True)
    bind(mesh.GetPrim(), preview_material(stage, "/Black", diffuse=(0.0, 0.0, 0.0)))


def _stage(path, *, portal: bool, room: bool, portal_side: float = SIDE):
    stage = new_stage(path)
    dome = UsdLux.DomeLight.Define(stage, "/Dome")
    dome.CreateIntensityAttr(L)
    if room:
        _room(stage, 1.5, HEIGHT, SIDE)
    if portal:
        pl = UsdLux.PortalLight.Define(stage, "/Portal")
        # local -Z (the direction light passes) to world -Y: down into the room
        pl.AddTransformOp().Set(Gf.Matrix4d().SetRotate(Gf.Rotation(Gf.Vec3d(1, 0, 0), -90))
                                * Gf.Matrix4d().SetTranslate(Gf.Vec3d(0, HEIGHT, 0)))
        pl.CreateWidthAttr(portal_side)
        pl.CreateHeightAttr(portal_side)
        dome.CreatePortalsRel().SetTargets([pl.GetPath()])
    stage.GetRootLayer().Save()
    return str(path)


def _irradiance(path, spp, seed=0):
    p = np.array([[0.0, 1e-3, 0.0]])
    n = np.array([[0.0, 1.0, 0.0]])
    return float(irradiance_at(path, p, n, spp=spp, seed=seed, max_depth=1, threads=1)[0, 1])


def test_portal_is_read_and_restricts_the_dome_to_the_opening(tmp_path):
    path = _stage(tmp_path / "portal.usda", portal=True, room=False)
    scene = load_scene(path)
    assert any(isinstance(lt, PortalDome) for lt in scene.lights)
    assert not any("Portal" in s for s in scene.skipped)
    truth = L * math.pi * _form_factor_square(SIDE, DEPTH)  # 1.507 for L = 2, s = 1, h = 0.999
    e = _irradiance(path, 2048)
    assert abs(e - truth) / truth < TOL, (e, truth)
    assert e < 0.5 * L * math.pi  # the plain dome would give L pi = 6.28


def test_portal_over_the_only_opening_matches_the_plain_dome_with_less_noise(tmp_path):
    with_portal = _stage(tmp_path / "with.usda", portal=True, room=True)
    without = _stage(tmp_path / "without.usda", portal=False, room=True)
    truth = L * math.pi * _form_factor_square(SIDE, DEPTH)
    e_portal = np.array([_irradiance(with_portal, 64, seed) for seed in range(6)])
    e_plain = np.array([_irradiance(without, 64, seed) for seed in range(6)])
    # both are the same integral: the black room hides the dome except through the hole
    assert abs(e_portal.mean() - truth) / truth < TOL, (e_portal, truth)
    assert abs(e_plain.mean() - truth) / truth < 0.15, (e_plain, truth)  # 384 paths of the whole sphere
    # the portal guides the samples through the hole: far less spread across seeds
    assert e_portal.std() < 0.25 * e_plain.std(), (e_portal.std(), e_plain.std())


def test_a_half_size_portal_lets_in_only_its_own_square(tmp_path):
    path = _stage(tmp_path / "half.usda", portal=True, room=True, portal_side=SIDE / 2)
    truth = L * math.pi * _form_factor_square(SIDE / 2, DEPTH)
    e = _irradiance(path, 2048)
    assert abs(e - truth) / truth < TOL, (e, truth)


def test_a_point_outside_the_room_side_gets_nothing_through_the_portal(tmp_path):
    path = _stage(tmp_path / "out.usda", portal=True, room=False)
    p = np.array([[0.0, HEIGHT + 0.5, 0.0]])
    n = np.array([[0.0, 1.0, 0.0]])
    assert float(irradiance_at(path, p, n, spp=64, max_depth=1, threads=1)[0, 1]) == 0.0
