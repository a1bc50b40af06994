"""A lit room: surfaces with known diffuse reflectance, radiance with interreflection.

Unlike :mod:`usdibl_samples.room` (whose textures *are* the outgoing radiance, no bounce), this
room is a scene to be rendered: a closed box whose six faces are Lambertian UsdPreviewSurfaces
of known ``diffuseColor`` (five constant albedos, one wall with a two-albedo stripe texture),
lit by one-sided UsdLux RectLights under the ceiling. Its probe panoramas are rendered by
``usdibl_hydra`` (a path tracer over the same ``truth.usda``, next-event estimation, Russian
roulette, ``max_depth`` bounces), so the captured radiance contains the interreflection a
renderer computes and the truth is what any USD renderer of ``truth.usda`` sees.

The capture (``capture.json``, lat-long probe frames on a grid, identity rotations, the
manifest of :mod:`usdibl_samples.captures`) runs through ``usdibl spatial``; ``truth.json``
holds the albedos, the lights and the probe poses; ``truth.usda`` can be given as
``--user-geometry`` (its meshes are the true room).

Conventions (usdibl method notes, section 2): world +Y up, metres; lat-long as OpenEXR. A
surface's normal points into the room.
"""
from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from .captures import MANIFEST_VERSION, PROBE_PATTERN, frame_path, spatial_positions
from .imageio import write_exr
from .truth import write_json

__all__ = ["LitSurface", "LitLight", "LitRoom", "default_lit_room", "write_scene", "render_panoramas",
           "lit_room", "albedo_at", "STRIPE_ALBEDOS", "DEFAULT_SPP", "DEFAULT_MAX_DEPTH", "DEFAULT_RES",
           "latlong_dirs"]

log = logging.getLogger(__name__)

#: The textured wall's two albedos (grey), alternating in vertical stripes.
STRIPE_ALBEDOS = (0.2, 0.7)
#: Stripes across the textured wall (each 4 m / 4 = 1 m wide: several texels of any texel size
#: the spatial stage picks, so a median over the wall is not dominated by the stripe edges).
STRIPES = 4
#: Paths per panorama pixel (split over SUPERSAMPLE^2 sub-pixel directions): 64 keeps the wall
#: pixels' Monte Carlo noise near 5% (measured on the default room), which the reprojection's
#: per-texel means average further.
DEFAULT_SPP = 64
#: Sub-pixel directions per axis (box filter of the pixel footprint).
SUPERSAMPLE = 2
#: Bounces: with albedos <= 0.8 and Russian roulette, paths beyond 12 bounces carry < 0.1%.
DEFAULT_MAX_DEPTH = 12
#: Default panorama width (height half): small, for tests.
DEFAULT_RES = 96


@dataclass(frozen=True)
class LitSurface:
    """A rectangle ``origin + s u + t v`` (s, t in [0, 1]) with Lambertian albedo.

    ``albedo`` RGB in [0, 1]; ``stripes`` > 0 makes it a texture of vertical stripes along s
    alternating :data:`STRIPE_ALBEDOS` (grey), starting with the first.
    """

    name: str
    origin: tuple[float, float, float]
    u: tuple[float, float, float]
    v: tuple[float, float, float]
    albedo: tuple[float, float, float] = (0.5, 0.5, 0.5)
    stripes: int = 0

    @property
    def normal(self) -> NDArray[np.float64]:
        n = np.cross(self.u, self.v)
        return n / np.linalg.norm(n)


@dataclass(frozen=True)
class LitLight:
    """A one-sided rect light under the ceiling, emitting straight down (UsdLux RectLight)."""

    name: str
    centre: tuple[float, float, float]
    width: float
    height: float
    radiance: tuple[float, float, float]


@dataclass(frozen=True)
class LitRoom:
    """The box ``lo``..``hi`` (m), its surfaces and lights."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    surfaces: tuple[LitSurface, ...]
    lights: tuple[LitLight, ...]
    extra: Mapping[str, Any] = field(default_factory=dict)

    def surface(self, name: str) -> LitSurface:
        for s in self.surfaces:
            if s.name == name:
                return s
        raise KeyError(name)


def default_lit_room(lights: int = 2) -> LitRoom:
    """A 4 x 2.6 x 3 m room (x in [-2, 2], y in [0, 2.6], z in [-1.5, 1.5]).

    Floor (0.35, 0.30, 0.25), ceiling 0.8 grey, -X wall (0.6, 0.45, 0.35), +X wall
    (0.25, 0.45, 0.6), -Z wall 0.5 grey, +Z wall stripes of 0.2 / 0.7; one or two rect lights
    just under the ceiling.
    """
    x0, y0, z0, x1, y1, z1 = -2.0, 0.0, -1.5, 2.0, 2.6, 1.5
    w, h, d = x1 - x0, y1 - y0, z1 - z0
    surfaces = (
        LitSurface("floor", (x0, y0, z1), (w, 0, 0), (0, 0, -d), (0.35, 0.30, 0.25)),
        LitSurface("ceiling", (x0, y1, z0), (w, 0, 0), (0, 0, d), (0.8, 0.8, 0.8)),
        LitSurface("wall_nx", (x0, y0, z1), (0, 0, -d), (0, h, 0), (0.6, 0.45, 0.35)),
        LitSurface("wall_px", (x1, y0, z0), (0, 0, d), (0, h, 0), (0.25, 0.45, 0.6)),
        LitSurface("wall_nz", (x0, y0, z0), (w, 0, 0), (0, h, 0), (0.5, 0.5, 0.5)),
        LitSurface("wall_pz", (x1, y0, z1), (-w, 0, 0), (0, h, 0), (1.0, 1.0, 1.0), stripes=STRIPES),
    )
    lts = [LitLight("Light_a", (0.7, y1 - 0.002, 0.2), 0.6, 0.6, (40.0, 38.0, 34.0)),
           LitLight("Light_b", (-1.0, y1 - 0.002, -0.5), 0.4, 0.4, (30.0, 24.0, 18.0))]
    return LitRoom((x0, y0, z0), (x1, y1, z1), surfaces, tuple(lts[:max(1, int(lights))]))


def albedo_at(surface: LitSurface, s: NDArray[np.float64]) -> NDArray[np.float64]:
    """The true albedo (N, 3) at st coordinate ``s`` (along ``u``) of a surface."""
    s = np.asarray(s, dtype=np.float64).reshape(-1)
    if not surface.stripes:
        return np.broadcast_to(np.asarray(surface.albedo, np.float64), (len(s), 3)).copy()
    k = np.clip(np.floor(s * surface.stripes), 0, surface.stripes - 1).astype(int)
    a = np.asarray(STRIPE_ALBEDOS, np.float64)[k % 2]
    return np.repeat(a[:, None], 3, axis=1)


def _stripe_texture(surface: LitSurface, texels_per_stripe: int = 8) -> NDArray[np.float32]:
    n = surface.stripes * texels_per_stripe
    s = (np.arange(n) + 0.5) / n
    row = albedo_at(surface, s).astype(np.float32)
    return np.ascontiguousarray(np.broadcast_to(row[None], (2, n, 3)))


def _material(stage, path, surface: LitSurface, texture: str | None):
    from pxr import Gf, Sdf, UsdShade

    mat = UsdShade.Material.Define(stage, path)
    pbr = UsdShade.Shader.Define(stage, path.AppendChild("PreviewSurface"))
    pbr.CreateIdAttr("UsdPreviewSurface")
    pbr.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
    pbr.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.0, 0.0, 0.0))
    pbr.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
    diffuse = pbr.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f)
    if texture is None:
        diffuse.Set(Gf.Vec3f(*surface.albedo))
    else:
        reader = UsdShade.Shader.Define(stage, path.AppendChild("StReader"))
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
        reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
        tex = UsdShade.Shader.Define(stage, path.AppendChild("Albedo"))
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(texture))
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("raw")
        for w in ("wrapS", "wrapT"):
            tex.CreateInput(w, Sdf.ValueTypeNames.Token).Set("clamp")
        tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
        tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
        diffuse.ConnectToSource(tex.ConnectableAPI(), "rgb")
    pbr.CreateOutput("surface", Sdf.ValueTypeNames.Token)
    mat.CreateSurfaceOutput().ConnectToSource(pbr.ConnectableAPI(), "surface")
    return mat


def _mesh(stage, path, surface: LitSurface, mat) -> None:
    from pxr import Sdf, UsdGeom, UsdShade, Vt

    o, u, v = (np.asarray(x, np.float64) for x in (surface.origin, surface.u, surface.v))
    pts = np.stack([o, o + u, o + u + v, o + v]).astype(np.float32)
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])   # counter-clockwise seen from the normal's side
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateDoubleSidedAttr(True)
    mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([pts.min(0), pts.max(0)])))
    st = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)
    UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                            UsdGeom.Tokens.vertex).Set(Vt.Vec2fArray.FromNumpy(st))
    mesh.GetPrim().SetCustomDataByKey("usdibl:kind", "room")
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(mat)


def write_scene(out_dir: str | os.PathLike, room: LitRoom, *, name: str = "truth.usda") -> Path:
    """Write the room as a renderable USD stage (``out_dir/name`` and ``out_dir/textures/``)."""
    from pxr import Gf, Sdf, UsdGeom, UsdLux

    from usdibl.usd.stage import Provenance, new_stage, save_stage

    out = Path(out_dir)
    path = out / name
    stage = new_stage(default_prim="World", provenance=Provenance(command="usdibl samples make lit-room"))
    UsdGeom.Scope.Define(stage, "/World/Room")
    UsdGeom.Scope.Define(stage, "/World/Room/Materials")
    for s in room.surfaces:
        texture = None
        if s.stripes:
            write_exr(out / "textures" / f"{s.name}_albedo.exr", _stripe_texture(s))
            texture = f"./textures/{s.name}_albedo.exr"
        mat = _material(stage, Sdf.Path(f"/World/Room/Materials/{s.name}"), s, texture)
        _mesh(stage, Sdf.Path(f"/World/Room/{s.name}"), s, mat)
    UsdGeom.Xform.Define(stage, "/World/Lights")
    for lt in room.lights:
        light = UsdLux.RectLight.Define(stage, f"/World/Lights/{lt.name}")
        light.CreateWidthAttr(float(lt.width))
        light.CreateHeightAttr(float(lt.height))
        rad = np.asarray(lt.radiance, np.float64)
        peak = float(rad.max())
        light.CreateIntensityAttr(peak)
        light.CreateColorAttr(Gf.Vec3f(*(rad / peak).tolist()))
        light.CreateNormalizeAttr(False)
        xf = UsdGeom.Xformable(light)
        xf.AddTranslateOp().Set(Gf.Vec3d(*lt.centre))
        xf.AddRotateXOp().Set(-90.0)   # local -Z (the emission) to world -Y
    return save_stage(stage, path)


def latlong_dirs(width: int, supersample: int = 1) -> NDArray[np.float64]:
    """(H, W, S*S, 3) unit directions of a W x W/2 lat-long's sub-pixel centres (method notes, 2)."""
    h = width // 2
    k = (np.arange(supersample) + 0.5) / supersample
    u = ((np.arange(width)[None, :, None, None] + k[None, None, :, None]) / width)
    v = ((np.arange(h)[:, None, None, None] + k[None, None, None, :]) / h)
    u, v = np.broadcast_arrays(u, v)
    lon, lat = np.pi - 2 * np.pi * u, np.pi / 2 - np.pi * v
    d = np.stack([np.cos(lat) * np.sin(lon), np.sin(lat), np.cos(lat) * np.cos(lon)], axis=-1)
    return d.reshape(h, width, supersample * supersample, 3)


def render_panoramas(stage_path: str | os.PathLike, positions: Sequence[NDArray], *, res: int = DEFAULT_RES,
                     spp: int = DEFAULT_SPP, max_depth: int = DEFAULT_MAX_DEPTH, seed: int = 0,
                     threads: int | None = None) -> list[NDArray[np.float32]]:
    """Lat-long panoramas (H, W, 3) float32 of the stage seen from each position (usdibl_hydra).

    Each pixel is the mean of :data:`SUPERSAMPLE`^2 sub-pixel directions with ``spp`` /
    SUPERSAMPLE^2 paths each (seeded per position).
    """
    from usdibl_hydra import radiance_along

    if res % 2 or res < 8:
        raise ValueError(f"lat-long width must be even and at least 8, got {res}")
    dirs = latlong_dirs(res, SUPERSAMPLE)
    h, w, k, _ = dirs.shape
    per = max(1, int(spp) // k)
    out = []
    for i, p in enumerate(positions):
        o = np.broadcast_to(np.asarray(p, np.float64), (h * w * k, 3))
        rad = radiance_along(os.fspath(stage_path), o, dirs.reshape(-1, 3), spp=per, seed=int(seed) * 1000 + i,
                             max_depth=int(max_depth), threads=threads)
        out.append(rad.reshape(h, w, k, 3).mean(axis=2).astype(np.float32))
    return out


def _pose(position: NDArray) -> list[list[float]]:
    """world_from_probe (4 x 4 rows) of a probe at ``position`` with identity rotation."""
    m = np.eye(4)
    m[:3, 3] = np.asarray(position, np.float64)
    return (m + 0.0).tolist()


def _truth_record(room: LitRoom, frames: Sequence[int], positions: Sequence[NDArray],
                  params: Mapping[str, Any]) -> dict[str, Any]:
    return {
        "name": "lit_room",
        "scene": "truth.usda",
        "room": {"lo": list(room.lo), "hi": list(room.hi)},
        "surfaces": [{"name": s.name, "origin": list(s.origin), "u": list(s.u), "v": list(s.v),
                      "normal": s.normal.tolist(), "albedo": list(s.albedo),
                      "stripes": s.stripes, "stripe_albedos": list(STRIPE_ALBEDOS) if s.stripes else None}
                     for s in room.surfaces],
        "lights": [{"name": lt.name, "shape": "rect", "centre": list(lt.centre), "width": lt.width,
                    "height": lt.height, "radiance": list(lt.radiance), "emits": [0.0, -1.0, 0.0]}
                   for lt in room.lights],
        "probe_poses": {str(f): _pose(p) for f, p in zip(frames, positions)},
        "capture": dict(params),
    }


def lit_room(out_dir: str | os.PathLike, *, grid: Sequence[int] = (2, 2, 2), extent_m: float = 1.0,
             centre: Sequence[float] = (0.0, 1.3, 0.0), res: int = DEFAULT_RES, spp: int = DEFAULT_SPP,
             max_depth: int = DEFAULT_MAX_DEPTH, lights: int = 2, seed: int = 0, first_frame: int = 1001,
             fps: float = 25.0, threads: int | None = None) -> Path:
    """Write the lit room's spatial capture into ``out_dir``; returns the manifest path.

    ``truth.usda`` (the scene) and ``textures/``; ``probe/probe.####.exr`` lat-long panoramas
    rendered from a grid of positions (:func:`usdibl_samples.captures.spatial_positions`, x
    fastest) by usdibl_hydra; ``capture.json``; ``truth.json`` (albedos, lights, true poses,
    the render settings).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    room = default_lit_room(lights)
    scene = write_scene(out, room)
    positions = spatial_positions(grid, extent_m, centre)
    frames = [first_frame + i for i in range(len(positions))]
    t0 = time.perf_counter()
    panos = render_panoramas(scene, positions, res=res, spp=spp, max_depth=max_depth, seed=seed, threads=threads)
    for f, img in zip(frames, panos):
        write_exr(out / frame_path(PROBE_PATTERN, f), img)
    log.info("lit room: %d panoramas %dx%d at %d spp in %.1f s", len(frames), res, res // 2, spp,
             time.perf_counter() - t0)
    params = {"grid": list(grid), "extent_m": extent_m, "centre": list(centre), "res": res, "spp": spp,
              "supersample": SUPERSAMPLE, "max_depth": max_depth, "seed": seed, "renderer": "usdibl_hydra"}
    write_json(out / "truth.json", _truth_record(room, frames, positions, params))
    manifest = {"usdibl_capture": MANIFEST_VERSION, "name": "lit_room", "up_axis": "Y", "meters_per_unit": 1.0,
                "color_space": "lin_rec709_scene", "fps": float(fps),
                "probe": {"projection": "latlong", "images": PROBE_PATTERN, "frames": [frames[0], frames[-1]],
                          "poses": [{"frame": f, "world_from_probe": _pose(p)} for f, p in zip(frames, positions)]},
                "cameras": []}
    return write_json(out / "capture.json", manifest)


# --------------------------------------------------------------------------------------------
# differential rendering (Debevec 1998): a CG object on the floor of the reconstructed set

#: The CG object of the differential render: a sphere of this centre (m), radius (m) and grey
#: albedo on the lit room's floor, between the lights and the camera.
CG_SPHERE = ((0.0, 0.35, -0.3), 0.35, 0.7)
#: The differential render's camera: eye and target (m), vertical field of view (degrees).
CG_CAMERA = ((-1.4, 1.7, 1.3), (0.1, 0.2, -0.4), 60.0)


def write_cg_layer(path: str | os.PathLike, base: str | os.PathLike, *, sphere: bool = True,
                   variant: str | None = None) -> Path:
    """A layer over ``base`` (sublayered) adding the camera, optionally the CG sphere and a
    ``surfaces`` variant selection on ``/World/Geometry``."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade

    from .render import look_at

    path = Path(path)
    if path.exists():
        path.unlink()
    stage = Usd.Stage.Open(Sdf.Layer.CreateNew(os.fspath(path)))
    stage.GetRootLayer().subLayerPaths.append(os.path.relpath(os.fspath(base), path.parent))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    eye, target, fov = CG_CAMERA
    cam = UsdGeom.Camera.Define(stage, "/World/CG/Camera")
    cam.CreateFocalLengthAttr(0.5 * 24.0 / np.tan(np.radians(fov) / 2))
    cam.CreateVerticalApertureAttr(24.0)
    cam.CreateHorizontalApertureAttr(32.0)
    cam.AddTransformOp().Set(Gf.Matrix4d(look_at(eye, target).T.tolist()))
    if sphere:
        centre, radius, albedo = CG_SPHERE
        s = UsdGeom.Sphere.Define(stage, "/World/CG/Sphere")
        s.CreateRadiusAttr(float(radius))
        s.AddTranslateOp().Set(Gf.Vec3d(*centre))
        mat = UsdShade.Material.Define(stage, "/World/CG/Grey")
        pbr = UsdShade.Shader.Define(stage, "/World/CG/Grey/PreviewSurface")
        pbr.CreateIdAttr("UsdPreviewSurface")
        pbr.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(albedo, albedo, albedo))
        pbr.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
        pbr.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.0, 0.0, 0.0))
        pbr.CreateOutput("surface", Sdf.ValueTypeNames.Token)
        mat.CreateSurfaceOutput().ConnectToSource(pbr.ConnectableAPI(), "surface")
        UsdShade.MaterialBindingAPI.Apply(s.GetPrim()).Bind(mat)
    if variant:
        over = stage.OverridePrim("/World/Geometry")
        over.GetVariantSets().AddVariantSet("surfaces").SetVariantSelection(variant)
    stage.GetRootLayer().Save()
    return path


def _sphere_mask(width: int, height: int) -> NDArray[np.bool_]:
    """Pixels of the CG camera whose centre ray meets the CG sphere."""
    from .render import look_at

    eye, target, fov = CG_CAMERA
    m = look_at(eye, target)
    t = np.tan(np.radians(fov) / 2)
    jj, ii = np.mgrid[0:height, 0:width]
    x = ((ii + 0.5) / width * 2 - 1) * t * width / height
    y = (1 - (jj + 0.5) / height * 2) * t
    d = np.stack([x, y, -np.ones_like(x)], -1) @ m[:3, :3].T
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    centre, radius, _ = CG_SPHERE
    oc = np.asarray(eye) - np.asarray(centre)
    b = d @ oc
    return b * b - (oc @ oc - radius * radius) > 0


def differential_render(capture_dir: str | os.PathLike, spatial_stage: str | os.PathLike,
                        out_dir: str | os.PathLike, *, res: tuple[int, int] = (160, 120), spp: int = 64,
                        max_depth: int = DEFAULT_MAX_DEPTH, seed: int = 0) -> dict[str, Any]:
    """Debevec's differential render of the CG sphere into the lit room, against the truth.

    Renders (usdibl_hydra, the CG camera): the plate (the truth scene, no object), the truth
    with the object, and the reconstructed stage (``surfaces`` variant reflectance) with and
    without it; composite = plate + (with - without) off the object, the reconstructed render
    on it. Writes the five images (EXR) into ``out_dir`` and returns the figures: the region the
    object changes (its shadow and bounce, |truth with - plate| > 5% of the plate, off the
    object), the shadow's depth (1 - with / plate) in the truth and the composite, and the
    composite's error against the truth there.
    """
    from usdibl_hydra import render

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    truth = Path(capture_dir) / "truth.usda"
    layers = {"truth_with": write_cg_layer(out / "truth_with.usda", truth),
              "plate": write_cg_layer(out / "plate.usda", truth, sphere=False),
              "recon_with": write_cg_layer(out / "recon_with.usda", spatial_stage, variant="reflectance"),
              "recon_without": write_cg_layer(out / "recon_without.usda", spatial_stage, sphere=False,
                                              variant="reflectance")}
    img = {k: render(p, spp=spp, res=res, seed=seed, max_depth=max_depth).image.astype(np.float64)
           for k, p in layers.items()}
    obj = _sphere_mask(*res)
    comp = img["plate"] + img["recon_with"] - img["recon_without"]
    comp[obj] = img["recon_with"][obj]
    img["composite"] = comp
    for k, v in img.items():
        write_exr(out / f"{k}.exr", v.astype(np.float32))
    return _differential_figures({k: v.mean(axis=2) for k, v in img.items()}, obj, res, spp)


#: Block edge (pixels) of the differential render's figures: per-block medians, robust to the
#: fireflies of a path-traced emissive patch (the residual emission of a light the extraction
#: missed is found only by BSDF sampling).
DIFF_BLOCK = 6
#: A block is in the object's shadow when the truth loses more than this share of the plate there.
SHADOW_DEPTH = 0.1


def _differential_figures(lum: Mapping[str, NDArray], obj: NDArray, res: tuple[int, int], spp: int
                          ) -> dict[str, Any]:
    b = DIFF_BLOCK
    h, w = (obj.shape[0] // b) * b, (obj.shape[1] // b) * b

    def blocks(a: NDArray) -> NDArray:
        return np.median(a[:h, :w].reshape(h // b, b, w // b, b).transpose(0, 2, 1, 3).reshape(h // b, w // b, -1),
                         axis=-1)
    m = {k: blocks(v) for k, v in lum.items()}
    off = blocks(obj.astype(np.float64)) == 0
    depth_t = 1 - m["truth_with"] / m["plate"]
    depth_c = 1 - m["composite"] / m["plate"]
    shadow = off & (depth_t > SHADOW_DEPTH)
    err = m["composite"][shadow] / m["truth_with"][shadow] - 1
    return {"res": list(res), "spp": spp, "block_px": b, "shadow_blocks": int(shadow.sum()),
            "object_pixels": int(obj.sum()),
            "shadow_depth_truth_median": float(np.median(depth_t[shadow])) if shadow.any() else 0.0,
            "shadow_depth_composite_median": float(np.median(depth_c[shadow])) if shadow.any() else 0.0,
            "composite_vs_truth_shadow_median_abs": float(np.median(np.abs(err))) if shadow.any() else 0.0,
            "composite_vs_truth_elsewhere_median_abs": float(np.median(np.abs(
                m["composite"][off & ~shadow] / m["truth_with"][off & ~shadow] - 1))),
            "object_recon_vs_truth_median": float(np.median(lum["recon_with"][obj]) / np.median(lum["truth_with"][obj]))}
