"""Furniture surfaces from the probe images: plane-sweep stereo (geom/stereo.py).

An analytic room with a cabinet on the floor, seen by a probe grid with one layer below the
cabinet's top and one above it (the family's case where depth from focus fails: each voxel of
the top is crossed by the top's rays from above and the sides' from below): lat-long rays cast
against the room and the cabinet, each face's radiance a procedural texture. The stereo points
lie on the cabinet's top and front, and ``fit_geometry`` with the probe images fits it as a box.
"""
from __future__ import annotations

import functools

import numpy as np
import pytest

from usdibl.probe.latlong import latlong_directions
from usdibl.spatial.geom import furniture
from usdibl.spatial.geom.face_sweep import probe_views
from usdibl.spatial.geom.furniture import GROW_BAND_TOLERANCES, RoomFrame, grow_depth, photo_evidence
from usdibl.spatial.geom.stereo import stereo_points
from usdibl.spatial.geometry import fit_geometry

from box_room import box_hit, face_points, focal_cloud, soft_checker

#: The room and the cabinet (world, metres; the cabinet stands free on the floor).
LO = np.array([-2.5, 0.0, -2.5])
HI = np.array([2.5, 2.8, 2.5])
CAB_LO = np.array([0.5, 0.0, -1.7])
CAB_HI = np.array([1.5, 1.0, -1.0])
#: The probes: 3 x 2 x 3 at 0.7 m, the lower layer 0.4 m below the cabinet's top.
GRID = np.stack(np.meshgrid([-1.0, -0.3, 0.4], [0.6, 1.6], [-0.3, 0.4, 1.1], indexing="ij"), -1).reshape(-1, 3)
#: Lat-long width (the family's quick captures: 128).
WIDTH = 128
#: A stereo point counts on a face within this of it, metres (the family's stereo points lie a
#: median 2.4 - 3.9 cm from the true furniture, the 90th percentile 9 - 10 cm).
ON_FACE_M = 0.10
#: The fitted box's seen faces within this of the cabinet's, metres.
BOX_TOL_M = 0.15


def _texture(face: str, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Radiance on a face at in-plane coordinates u, v (m): soft checkers, a brightness per face."""
    base = {"xneg": 0.3, "xpos": 0.5, "yneg": 0.2, "ypos": 0.7, "zneg": 0.4, "zpos": 0.35,
            "cab_top": 1.2, "cab_side": 0.15}[face]
    return soft_checker(base, 0.35 if face.startswith("cab") else 1.0, u, v)


@functools.lru_cache(maxsize=1)
def _views():
    d = latlong_directions(WIDTH).reshape(-1, 3).astype(np.float64)
    o = np.repeat(GRID, len(d), axis=0)
    dd = np.tile(d, (len(GRID), 1))
    t_room, a_room = box_hit(o, dd, LO, HI, True)
    t_cab, a_cab = box_hit(o, dd, CAB_LO, CAB_HI, False)
    cab = t_cab < t_room
    t, axis = np.where(cab, t_cab, t_room), np.where(cab, a_cab, a_room)
    hit = o + t[:, None] * dd
    lum = np.zeros(len(o))
    for a in range(3):
        others = [k for k in range(3) if k != a]
        for sign, name in ((1, "pos"), (-1, "neg")):
            m = (axis == a) & (np.sign(dd[:, a]) == sign)
            face = np.where(cab[m], "cab_top" if (a == 1 and sign < 0) else "cab_side", f"{'xyz'[a]}{name}")
            for f in np.unique(face):
                mm = np.flatnonzero(m)[face == f]
                lum[mm] = _texture(str(f), hit[mm, others[0]], hit[mm, others[1]])
    rad = np.repeat(lum[:, None], 3, axis=1).astype(np.float32)
    return probe_views(o, dd, rad, np.repeat(np.arange(len(GRID)), len(d)), frame_positions=GRID)


def _cabinet_faces(p: np.ndarray) -> dict[str, np.ndarray]:
    """Distance of points to the cabinet's top and its four sides (as planes within the face)."""
    inx = (p[:, 0] > CAB_LO[0] - ON_FACE_M) & (p[:, 0] < CAB_HI[0] + ON_FACE_M)
    iny = (p[:, 1] > CAB_LO[1] - ON_FACE_M) & (p[:, 1] < CAB_HI[1] + ON_FACE_M)
    inz = (p[:, 2] > CAB_LO[2] - ON_FACE_M) & (p[:, 2] < CAB_HI[2] + ON_FACE_M)
    return {"top": np.where(inx & inz, np.abs(p[:, 1] - CAB_HI[1]), np.inf),
            "front": np.where(inx & iny, np.abs(p[:, 2] - CAB_HI[2]), np.inf),     # facing the probes
            "xneg": np.where(iny & inz, np.abs(p[:, 0] - CAB_LO[0]), np.inf)}


def test_stereo_points_lie_on_the_cabinet_top_and_front():
    views = _views()
    pts, scores, stats = stereo_points(views, np.eye(3), LO, HI, 0.05)
    faces = _cabinet_faces(pts)
    on = {k: int(np.count_nonzero(v <= ON_FACE_M)) for k, v in faces.items()}
    near_any = np.min(np.stack(list(faces.values())), axis=0) <= ON_FACE_M
    assert on["top"] >= 15 and on["front"] >= 100, (on, stats)
    # the points found are the cabinet's: few lie anywhere else
    assert np.mean(near_any) >= 0.8, (on, len(pts), stats)
    assert np.all(scores >= 0)


def test_fit_geometry_with_probe_images_fits_the_cabinet_as_a_box():
    rng = np.random.default_rng(0)
    faces = ((0, LO[0]), (0, HI[0]), (1, LO[1]), (1, HI[1]), (2, LO[2]), (2, HI[2]))
    p = np.concatenate(face_points(rng, LO, HI, faces, 1200))
    p = p[~np.all((p >= CAB_LO - 0.01) & (p <= CAB_HI + 0.01), axis=1)]
    cloud = focal_cloud(p, 0.5)
    without = fit_geometry(cloud, viewpoints=GRID)
    assert without.stats["boxes"] == 0   # no point of the cloud is on the cabinet
    g = fit_geometry(cloud, viewpoints=_views())
    boxes = [m for m in g.meshes if m.kind == "box"]
    assert len(boxes) == 1, (g.stats["stereo"], [m.kind for m in g.meshes])
    lo, hi = np.asarray(boxes[0].stats["lo_room"]), np.asarray(boxes[0].stats["hi_room"])
    r = np.asarray(g.world_from_room)
    corners = np.array([lo, hi]) @ r.T
    blo, bhi = corners.min(axis=0), corners.max(axis=0)
    # the faces the probes see square-on (front, -X side, top; the bottom on the floor) are right
    seen = np.array([blo[0] - CAB_LO[0], blo[1] - CAB_LO[1], bhi[1] - CAB_HI[1], bhi[2] - CAB_HI[2]])
    assert np.all(np.abs(seen) <= BOX_TOL_M), (blo, bhi)
    # and the box stays inside the cabinet: its back and +X side, seen only at grazing angles
    # over the top (2 - 3 texels a checker period at 128 px: few points), are short of the truth
    assert np.all(blo >= CAB_LO - BOX_TOL_M) and np.all(bhi <= CAB_HI + BOX_TOL_M), (blo, bhi)


#: The growth's slab (a clustering cell: 3 tolerances of 5 cm).
STEP = 0.15


def _photo(box_aware: bool):
    room = RoomFrame(np.eye(3), LO, HI, 0.05)
    band = GROW_BAND_TOLERANCES * room.tolerance

    def evidence(lo, hi, box):
        return photo_evidence(_views(), room, lo, hi, STEP, band, box=box if box_aware else None)
    return room, evidence


@pytest.mark.parametrize("box_aware", [True, False])
def test_growth_keeps_a_seen_front_out_of_the_free_floor_before_it(box_aware):
    # boxes fitted to the cabinet's seen faces: the front 0 - 8 cm proud of the true front (family
    # seed 0's cabinet: 4 cm), the unseen +X side short by 0 - 0.3 m. The slab of free floor before
    # the front sees the cabinet's front face just under the top, inside the fitted footprint;
    # counted as the slab's top (box=None: the evidence before this rule) the front grows a slab
    # into the room (seed 0: front -1.81 -> -1.66, true -1.85)
    room, evidence = _photo(box_aware)
    grown_front, past_side = 0, 0
    for x_hi in (1.2, 1.35, 1.5):
        for proud in (0.0, 0.02, 0.04, 0.06, 0.08):
            blo, bhi = CAB_LO.copy(), np.array([x_hi, CAB_HI[1], CAB_HI[2] + proud])
            glo, ghi, info = grow_depth(blo, bhi, room, evidence, [], step=STEP, views=GRID)
            grown_front += int(ghi[2] > bhi[2])
            past_side += int(ghi[0] > CAB_HI[0] + 0.01)
    if box_aware:   # the front stays; the unseen +X side never grows past the cabinet's
        assert grown_front == 0 and past_side == 0
    else:   # the defect the box-aware evidence removes
        assert grown_front >= 3, grown_front


def test_free_floor_before_a_front_is_seen_through_once_the_box_is_left_out():
    # the slab of free floor just before the fitted front: leaving out the surfaces inside the
    # box, well over the stop (GROW_FREE_SHARE, 0.5) of the rays see through it; counting the
    # cabinet's front face under its top, the share falls to the stop (0.49 - 0.68 measured)
    shares = []
    for proud in (0.0, 0.02, 0.04, 0.06):
        bhi = CAB_HI + np.array([0.0, 0.0, proud])
        lo, hi = CAB_LO.copy(), bhi.copy()
        lo[2], hi[2] = bhi[2], bhi[2] + STEP
        top, through = _photo(True)[1](lo, hi, (CAB_LO, bhi))
        top_all, through_all = _photo(False)[1](lo, hi, None)
        assert through == through_all and top < top_all   # only the box's surfaces are left out
        assert through / (top + through) >= 0.6, (proud, top, through)
        shares.append(through_all / (top_all + through_all))
    assert min(shares) < furniture.GROW_FREE_SHARE, shares
