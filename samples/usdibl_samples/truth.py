"""The ground truth of a sample capture: ``truth.json`` and ``truth.usda`` with baked textures.

``truth.usda`` is a USD scene whose radiance a USD renderer reproduces: every surface is a
Mesh with ``primvars:st`` bound to a UsdPreviewSurface that reflects nothing (diffuseColor
black, specular workflow with specularColor black) and emits its baked float32 radiance
texture (UsdUVTexture, sourceColorSpace "raw", wrap "clamp", st via UsdPrimvarReader_float2);
the area lights are UsdLux RectLights with intensity 1, exposure 0, color (1, 1, 1),
normalize false and a 4 x 4 float32 ``inputs:texture:file`` holding their constant radiance;
the far field is a DomeLight_1 (poleAxis "Y", format "latlong") seen only through the window,
with a PortalLight in the opening. The textures are the very arrays that
:meth:`usdibl_samples.room.Room.radiance` samples, so the oracle and the USD scene agree.

References
----------
usdibl method notes, sections 4 (UsdLux radiometry) and 6 (layer hygiene).
"""
from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import tempfile
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade, Vt

from usdibl.usd.stage import Provenance, file_digest, new_stage, save_stage

from .imageio import make_readable, write_exr
from .room import LIGHT_OFFSET_M, AreaLight, Room, Surface

__all__ = ["write_truth", "write_json", "copy_atomic", "surface_mesh", "TEXTURE_DIR", "LIGHT_TEXTURE_SIZE"]

TEXTURE_DIR = "textures"
_SCALAR = r"(?:-?[0-9][0-9.eE+-]*|null|true|false)"
_NUMBER_LIST = re.compile(rf"\[\s*({_SCALAR}(?:\s*,\s*{_SCALAR})*)\s*\]")
LIGHT_TEXTURE_SIZE = 4
#: film-back width (mm) the cameras' pinhole intrinsics are expressed on: 36 mm is full frame;
#: any width gives the same projection, since focal length and apertures scale with it
_CAMERA_APERTURE_MM = 36.0


def write_json(path: str | os.PathLike, data: Any) -> Path:
    """Write JSON (indent 2, trailing newline) atomically: temp file in the folder + os.replace."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".json", dir=path.parent)
    try:
        text = json.dumps(data, indent=2, allow_nan=False)
        # innermost lists of numbers on one line: matrices read row by row
        text = _NUMBER_LIST.sub(lambda m: "[" + ", ".join(x.strip() for x in m.group(1).split(",")) + "]", text)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text + "\n")
        make_readable(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def copy_atomic(src: str | os.PathLike, dst: str | os.PathLike) -> Path:
    """Copy a file's bytes atomically (temp file next to ``dst`` + os.replace)."""
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{dst.stem}.", suffix=dst.suffix, dir=dst.parent)
    os.close(fd)
    try:
        shutil.copyfile(src, tmp)
        make_readable(tmp)
        os.replace(tmp, dst)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return dst


def surface_mesh(surface: Surface) -> tuple[NDArray[np.float64], NDArray[np.float64], list[int], list[int]]:
    """(points (P, 3), st (P, 2), faceVertexCounts, faceVertexIndices) of a surface.

    A single quad, or, with holes, the grid on the holes' st breakpoints without the cells
    inside a hole. Quads wind counter-clockwise in (u, v), so their normal is u x v.
    """
    ss = sorted({0.0, 1.0, *(h[0] for h in surface.holes), *(h[1] for h in surface.holes)})
    ts = sorted({0.0, 1.0, *(h[2] for h in surface.holes), *(h[3] for h in surface.holes)})
    sg, tg = np.meshgrid(ss, ts)  # (T, S)
    st = np.stack([sg.ravel(), tg.ravel()], axis=1)
    points = surface.rect.point(st[:, 0], st[:, 1])
    ns = len(ss)
    counts: list[int] = []
    indices: list[int] = []
    for j in range(len(ts) - 1):
        for i in range(ns - 1):
            sc, tc = 0.5 * (ss[i] + ss[i + 1]), 0.5 * (ts[j] + ts[j + 1])
            if any(h[0] < sc < h[1] and h[2] < tc < h[3] for h in surface.holes):
                continue
            a = j * ns + i
            counts.append(4)
            indices += [a, a + 1, a + 1 + ns, a + ns]
    return points, st, counts, indices


# --------------------------------------------------------------------------------------------
# truth.json


def _m(m: NDArray) -> list[list[float]]:
    return (np.asarray(m, dtype=np.float64) + 0.0).tolist()


def _light_dict(light: AreaLight, texture: str) -> dict[str, Any]:
    return {
        "name": light.name,
        "centre": light.centre.tolist(),
        "normal": (light.emission_direction + 0.0).tolist(),
        "x_axis": light.x_axis.tolist(),
        "y_axis": light.y_axis.tolist(),
        "width": light.width,
        "height": light.height,
        "radiance": [float(c) for c in light.radiance],
        "corners": light.rect.corners.tolist(),
        "world_from_light": _m(light.world_from_light),
        "texture": texture,
        "usd": "RectLight: centred in local XY, emits along local -Z (= normal), width along local X, "
               "height along local Y; intensity 1, exposure 0, color 1, normalize false, texture = radiance",
    }


def _frame_states(frames: Sequence[int], rooms: Sequence[Room]) -> list[dict[str, Any]]:
    out = []
    for f, r in zip(frames, rooms):
        out.append({
            "frame": int(f),
            "lights_on": {l.name: bool(l.on) for l in r.lights},
            "boxes": {b.name: {"centre": b.centre.tolist(), "lo": b.lo.tolist(), "hi": b.hi.tolist()}
                      for b in r.boxes},
        })
    return out


def _truth_dict(room: Room, name: str, frames: Sequence[int] | None, rooms: Sequence[Room] | None,
                probe_poses: Mapping[int, NDArray] | None, cameras: Sequence[Mapping[str, Any]] | None,
                extra: Mapping[str, Any]) -> dict[str, Any]:
    surfaces = []
    for s in room.surfaces:
        h, w = s.texture.shape[:2]
        surfaces.append({
            "name": s.name,
            "group": s.group,
            **s.rect.as_dict(),
            "holes_st": [list(h_) for h_ in s.holes],
            "texture": f"{TEXTURE_DIR}/{s.name}.exr",
            "texture_size": [w, h],
            "pattern": dict(s.pattern),
        })
    win = room.windows[0] if room.windows else None
    data: dict[str, Any] = {
        "usdibl_truth": 1,
        "name": name,
        "up_axis": "Y",
        "meters_per_unit": 1.0,
        "color_space": "lin_rec709_scene",
        "radiance_convention": (
            "outgoing radiance in nits, view independent, no interreflection; a surface's value at st "
            "is the bilinear (clamp-to-edge) lookup of its texture, st (0,0) = bottom-left of the image, "
            "texel centres at ((i+0.5)/W, 1-(j+0.5)/H); st = (s, t) with point = origin + s u + t v"),
        "room": {"min": room.bounds_min.tolist(), "max": room.bounds_max.tolist(),
                 "size": (room.bounds_max - room.bounds_min).tolist()},
        "texels_per_m": room.texels_per_m,
        "surfaces": surfaces,
        "boxes": [{"name": b.name, "lo": b.lo.tolist(), "hi": b.hi.tolist(), "centre": b.centre.tolist()}
                  for b in room.boxes],
        "lights": [_light_dict(l, f"{TEXTURE_DIR}/light_{l.name}.exr") for l in room.lights],
        "light_offset_m": LIGHT_OFFSET_M,
        "windows": [{"name": w.name, "surface": w.surface, **w.rect.as_dict()} for w in room.windows],
        "window": ({"name": win.name, "surface": win.surface, **win.rect.as_dict()} if win else None),
        "far_field": {
            "file": f"{TEXTURE_DIR}/farfield.exr",
            "source": room.far_field.source.name,
            "sha256": file_digest(room.far_field.source),
            "size": [room.far_field.image.shape[1], room.far_field.image.shape[0]],
            "projection": "latlong",
            "orientation": "OpenEXR / UsdLux DomeLight: image centre +Z, u = 0.25 +X, top row +Y",
            "filter": "bilinear, wrap in u, clamp in v",
            "seen": "only through the window; by direction (at infinity)",
        },
    }
    if frames is not None and rooms is not None:
        data["frames"] = _frame_states(frames, rooms)
    if probe_poses is not None:
        data["probe_poses"] = [{"frame": int(f), "world_from_probe": _m(m)} for f, m in probe_poses.items()]
    if cameras is not None:
        data["cameras"] = [dict(c) for c in cameras]
    data.update(extra)
    return data


# --------------------------------------------------------------------------------------------
# truth.usda


def _material(stage, path: Sdf.Path, texture: str) -> UsdShade.Material:
    """The room's emissive radiance material: the same network usdibl writes for its geometry."""
    from usdibl.usd.geometry_layer import define_radiance_material

    return define_radiance_material(stage, path, texture)


def _mesh(stage, path: Sdf.Path, surface: Surface, offset: NDArray, material: UsdShade.Material) -> UsdGeom.Mesh:
    points, st, counts, indices = surface_mesh(surface)
    points = points - offset
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray(counts))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray(indices))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateDoubleSidedAttr(True)
    mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*points.min(axis=0)), Gf.Vec3f(*points.max(axis=0))]))
    pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
    pv.Set(Vt.Vec2fArray.FromNumpy(st.astype(np.float32)))
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
    return mesh


def _gf_matrix(m: NDArray) -> Gf.Matrix4d:
    """USD matrices act on row vectors: the transpose of a column-vector target_from_source."""
    return Gf.Matrix4d(np.asarray(m, dtype=np.float64).T.tolist())


def _write_usda(path: Path, room: Room, frames: Sequence[int] | None, rooms: Sequence[Room] | None,
                probe_poses: Mapping[int, NDArray] | None, cameras: Sequence[Mapping[str, Any]] | None,
                fps: float, provenance: Provenance) -> Path:
    """Write ``truth.usda``: /Room with Geometry, Materials, Lights, and optionally Probe and Cameras.

    With frames, the stage's time range is the frames' and moving boxes, switching lights and
    the probe pose are time-sampled at them.
    """
    timed = frames is not None and len(frames) > 0
    stage = new_stage(default_prim="Room", provenance=provenance,
                      time_codes_per_second=fps if timed else None,
                      start_time_code=float(frames[0]) if timed else None,
                      end_time_code=float(frames[-1]) if timed else None)
    root = Sdf.Path("/Room")
    geom = root.AppendChild("Geometry")
    UsdGeom.Scope.Define(stage, geom)
    mats = root.AppendChild("Materials")
    UsdGeom.Scope.Define(stage, mats)
    lights_path = root.AppendChild("Lights")
    UsdGeom.Scope.Define(stage, lights_path)
    animated = frames if timed and rooms is not None else None
    _define_surfaces(stage, geom, mats, room, animated, rooms)
    for light in room.lights:
        _define_rect_light(stage, lights_path, light, animated, rooms)
    _define_far_field(stage, lights_path, room)
    if probe_poses:
        _define_probe(stage, root, probe_poses, timed)
    if cameras:
        _define_cameras(stage, root, cameras)
    saved = save_stage(stage, path)
    make_readable(saved)
    return saved


def _define_surfaces(stage, geom: Sdf.Path, mats: Sdf.Path, room: Room, frames: Sequence[int] | None,
                     rooms: Sequence[Room] | None) -> None:
    """Surfaces: walls directly under Geometry/Walls, each box under an Xform translated to its
    centre (time-sampled when ``frames`` is given and the box moves); one material each."""
    groups: dict[str, UsdGeom.Xform] = {}
    for box in room.boxes:
        xf = UsdGeom.Xform.Define(stage, geom.AppendChild(box.name))
        op = xf.AddTranslateOp()
        op.Set(Gf.Vec3d(*box.centre))
        if frames is not None:
            centres = [r.box(box.name).centre for r in rooms]
            if any(not np.array_equal(c, box.centre) for c in centres):
                for f, c in zip(frames, centres):
                    op.Set(Gf.Vec3d(*c), Usd.TimeCode(float(f)))
        groups[box.name] = xf
    walls = geom.AppendChild("Walls")
    UsdGeom.Xform.Define(stage, walls)
    for s in room.surfaces:
        mat = _material(stage, mats.AppendChild(s.name), f"./{TEXTURE_DIR}/{s.name}.exr")
        if s.group in groups:
            parent, offset = groups[s.group].GetPath(), room.box(s.group).centre
        else:
            parent, offset = walls, np.zeros(3)
        _mesh(stage, parent.AppendChild(s.name), s, offset, mat)


def _define_rect_light(stage, lights_path: Sdf.Path, light: AreaLight, frames: Sequence[int] | None,
                       rooms: Sequence[Room] | None) -> None:
    """A RectLight showing its radiance texture; a light off in some frame gets time-sampled
    intensity (1 / 0) and visibility (inherited / invisible)."""
    lp = UsdLux.RectLight.Define(stage, lights_path.AppendChild(light.name))
    UsdGeom.Xformable(lp).AddTransformOp().Set(_gf_matrix(light.world_from_light))
    lp.CreateWidthAttr(float(light.width))
    lp.CreateHeightAttr(float(light.height))
    intensity = lp.CreateIntensityAttr(1.0)
    lp.CreateExposureAttr(0.0)
    lp.CreateColorAttr(Gf.Vec3f(1.0, 1.0, 1.0))
    lp.CreateNormalizeAttr(False)
    lp.CreateTextureFileAttr(Sdf.AssetPath(f"./{TEXTURE_DIR}/light_{light.name}.exr"))
    if frames is not None:
        states = [r.light(light.name).on for r in rooms]
        if not all(states):
            vis = lp.CreateVisibilityAttr(UsdGeom.Tokens.inherited)
            for f, on in zip(frames, states):
                intensity.Set(1.0 if on else 0.0, Usd.TimeCode(float(f)))
                vis.Set(UsdGeom.Tokens.inherited if on else UsdGeom.Tokens.invisible, Usd.TimeCode(float(f)))


def _define_far_field(stage, lights_path: Sdf.Path, room: Room) -> None:
    """The far field: a lat-long DomeLight_1 (pole +Y) with a PortalLight in each window."""
    dome = UsdLux.DomeLight_1.Define(stage, lights_path.AppendChild("FarField"))
    dome.CreateTextureFileAttr(Sdf.AssetPath(f"./{TEXTURE_DIR}/farfield.exr"))
    dome.CreateTextureFormatAttr(UsdLux.Tokens.latlong)
    dome.CreatePoleAxisAttr("Y")
    dome.CreateIntensityAttr(1.0)
    dome.CreateExposureAttr(0.0)
    dome.CreateColorAttr(Gf.Vec3f(1.0, 1.0, 1.0))
    dome.CreateNormalizeAttr(False)
    portals = []
    for win in room.windows:
        # PortalLight transmits along its local -Z: into the room, i.e. against the host wall's
        # outward direction. Local X along the window's u edge reversed keeps X x Y = -inward.
        host = room.surface(win.surface).rect
        inward = host.normal
        y_axis = win.rect.v / win.rect.height
        z_axis = -inward
        x_axis = np.cross(y_axis, z_axis)
        m = np.eye(4)
        m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x_axis, y_axis, z_axis, win.rect.centre
        pl = UsdLux.PortalLight.Define(stage, lights_path.AppendChild(f"{win.name}_portal"))
        UsdGeom.Xformable(pl).AddTransformOp().Set(_gf_matrix(m + 0.0))
        pl.CreateWidthAttr(float(win.rect.width))
        pl.CreateHeightAttr(float(win.rect.height))
        portals.append(pl.GetPath())
    if portals:
        dome.CreatePortalsRel().SetTargets(portals)


def _define_probe(stage, root: Sdf.Path, probe_poses: Mapping[int, NDArray], timed: bool) -> None:
    """/Room/Probe: the first pose as default value, every frame's as time samples when timed."""
    probe = UsdGeom.Xform.Define(stage, root.AppendChild("Probe"))
    op = probe.AddTransformOp()
    items = list(probe_poses.items())
    op.Set(_gf_matrix(items[0][1]))
    if timed:
        for f, m in items:
            op.Set(_gf_matrix(m), Usd.TimeCode(float(f)))


def _define_cameras(stage, root: Sdf.Path, cameras: Sequence[Mapping[str, Any]]) -> None:
    """/Room/Cameras: one UsdGeomCamera per record, the pinhole intrinsics on a 36 mm aperture."""
    cams = root.AppendChild("Cameras")
    UsdGeom.Scope.Define(stage, cams)
    for c in cameras:
        cam = UsdGeom.Camera.Define(stage, cams.AppendChild(c["name"]))
        UsdGeom.Xformable(cam).AddTransformOp().Set(_gf_matrix(np.asarray(c["world_from_camera"])))
        aperture_mm = _CAMERA_APERTURE_MM
        focal = float(c["fx"]) * aperture_mm / float(c["width"])
        cam.CreateFocalLengthAttr(focal)
        cam.CreateHorizontalApertureAttr(aperture_mm)
        cam.CreateVerticalApertureAttr(float(c["height"]) / float(c["fy"]) * focal)
        cam.CreateHorizontalApertureOffsetAttr((float(c["cx"]) - 0.5 * c["width"]) / float(c["fx"]) * focal)
        cam.CreateVerticalApertureOffsetAttr(-(float(c["cy"]) - 0.5 * c["height"]) / float(c["fy"]) * focal)
        cam.CreateClippingRangeAttr(Gf.Vec2f(0.01, 100.0))


def write_truth(
    out_dir: str | os.PathLike,
    room: Room,
    *,
    name: str,
    frames: Sequence[int] | None = None,
    rooms: Sequence[Room] | None = None,
    probe_poses: Mapping[int, NDArray] | None = None,
    cameras: Sequence[Mapping[str, Any]] | None = None,
    fps: float = 25.0,
    provenance: Provenance | None = None,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Write ``truth.json``, ``truth.usda`` and ``textures/`` into ``out_dir``.

    Parameters
    ----------
    room : Room
        The reference state (for animated scenes, the first frame's).
    frames, rooms : sequences, optional
        Frame numbers and the room at each (lights switching, boxes moving); animated
        attributes are time-sampled in truth.usda and listed per frame in truth.json.
    probe_poses : mapping frame -> 4x4, optional
        True world_from_probe per frame.
    cameras : sequence of dicts, optional
        Camera records (``name``, ``image``, ``width``, ``height``, ``fx``, ``fy``, ``cx``,
        ``cy``, true ``world_from_camera``).
    extra : mapping, optional
        More top-level truth.json entries (capture parameters, sensor model).

    Returns
    -------
    dict
        The truth.json content.
    """
    out = Path(out_dir)
    tex_dir = out / TEXTURE_DIR
    for s in room.surfaces:
        write_exr(tex_dir / f"{s.name}.exr", s.texture)
    for light in room.lights:
        write_exr(tex_dir / f"light_{light.name}.exr", light.texture(LIGHT_TEXTURE_SIZE))
    copy_atomic(room.far_field.source, tex_dir / "farfield.exr")
    data = _truth_dict(room, name, frames, rooms, probe_poses, cameras, extra or {})
    write_json(out / "truth.json", data)
    prov = provenance or Provenance(command=f"usdibl samples make {name}")
    prov = dataclasses.replace(prov, inputs={**dict(prov.inputs),
                                             room.far_field.source.name: data["far_field"]["sha256"]})
    _write_usda(out / "truth.usda", room, frames, rooms, probe_poses, cameras, fps, prov)
    return data
