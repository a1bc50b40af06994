"""What ``usdibl preview`` draws, read from a (composed) USD stage and nothing else.

:func:`read_preview_inputs` returns plain records (file paths, numbers): the dome lights'
texture files over time, the area lights (:func:`usdibl.usd.read.read_lights`), the focal
volume's ``.vdb`` (:func:`usdibl.usd.read.referenced_files`), whether there is geometry to
render, and the stage's up axis. The preview itself (usdibl/cli/preview.py) never opens USD.
"""
from __future__ import annotations

import os
from typing import Any

from pxr import Usd, UsdGeom, UsdLux, UsdVol

from .read import open_stage, read_lights, referenced_files

__all__ = ["read_preview_inputs", "dome_frames", "write_view_layer", "has_camera", "PROBES_PRIM"]

#: Where the spatial stage's capture layer keeps the probe positions (a guide UsdGeomPoints).
PROBES_PRIM = "/World/Capture/Probes"


def dome_frames(attr: Usd.Attribute, picks: int = 3) -> list[tuple[float | None, str]]:
    """``(time code, resolved file)`` of the first, middle and last texture of a dome's
    ``inputs:texture:file`` (one ``(None, file)`` when it is not time-sampled; value clips
    included). Unresolvable paths are left out."""
    times = list(attr.GetTimeSamples())
    if not times:
        v = attr.Get()
        return [(None, v.resolvedPath)] if v is not None and v.resolvedPath else []
    chosen = sorted({times[0], times[(len(times) - 1) // 2], times[-1]})[:picks]
    out = []
    for t in chosen:
        v = attr.Get(Usd.TimeCode(t))
        if v is not None and v.resolvedPath:
            out.append((float(t), v.resolvedPath))
    return out


def read_preview_inputs(path: str | os.PathLike) -> dict[str, Any]:
    """The records ``usdibl preview`` draws from the stage at ``path``.

    Returns
    -------
    dict
        ``domes``: per dome light ``{"prim", "frames": [(time, file), ...]}``; ``lights``: the
        area lights (see :func:`usdibl.usd.read.read_lights`); ``volume_vdb``: the focal
        volume's file or None; ``geometry``: the number of visible gprims to render (not UsdVol
        volumes, not guides or proxies); ``up_axis``; ``probes``: the capture's probe positions.

    Raises
    ------
    StageError
        The file is missing or not USD, or a light's texture does not resolve.
    """
    stage = open_stage(path)
    domes, gprims = [], 0
    for prim in stage.Traverse():
        if prim.IsA(UsdLux.DomeLight) or prim.IsA(UsdLux.DomeLight_1):
            api = UsdLux.DomeLight_1(prim) if prim.IsA(UsdLux.DomeLight_1) else UsdLux.DomeLight(prim)
            domes.append({"prim": str(prim.GetPath()), "frames": dome_frames(api.GetTextureFileAttr())})
        elif prim.IsA(UsdGeom.Gprim) and not prim.IsA(UsdVol.Volume):
            img = UsdGeom.Imageable(prim)
            gprims += int(img.ComputeVisibility() != UsdGeom.Tokens.invisible
                          and img.ComputePurpose() in (UsdGeom.Tokens.default_, UsdGeom.Tokens.render))
    vdb = referenced_files(path).get("volume_vdb")
    return {"domes": domes, "lights": read_lights(path), "volume_vdb": None if vdb is None else str(vdb),
            "geometry": gprims, "up_axis": str(UsdGeom.GetStageUpAxis(stage)), "probes": _probes(stage)}


def _probes(stage: Usd.Stage) -> list[tuple[float, float, float]]:
    """World positions of the capture's probes (:data:`PROBES_PRIM`), or none."""
    prim = stage.GetPrimAtPath(PROBES_PRIM)
    if not prim or not prim.IsA(UsdGeom.Points):
        return []
    pts = UsdGeom.Points(prim).GetPointsAttr().Get() or []
    m = UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default())
    return [tuple(float(c) for c in m.Transform(p)) for p in pts]


def write_view_layer(stage_path: str | os.PathLike, layer_path: str | os.PathLike, eye, forward,
                     up_axis: str = "Y", focal_mm: float = 12.0, aperture_mm: float = 36.0) -> str:
    """A layer that sublayers ``stage_path`` and adds the camera ``/PreviewCamera`` at ``eye``
    looking along ``forward`` (level, the stage's up kept up); returns its path. The stage
    itself is not touched."""
    from pxr import Gf, Sdf

    layer = Sdf.Layer.CreateNew(str(layer_path))
    layer.subLayerPaths.append(os.path.abspath(stage_path))
    stage = Usd.Stage.Open(layer)
    UsdGeom.SetStageUpAxis(stage, up_axis)
    cam = UsdGeom.Camera.Define(stage, "/PreviewCamera")
    up = Gf.Vec3d(0, 0, 1) if up_axis == "Z" else Gf.Vec3d(0, 1, 0)
    eye_v = Gf.Vec3d(*[float(c) for c in eye])
    view = Gf.Matrix4d().SetLookAt(eye_v, eye_v + Gf.Vec3d(*[float(c) for c in forward]), up)
    cam.AddTransformOp().Set(view.GetInverse())
    cam.CreateFocalLengthAttr(float(focal_mm))
    cam.CreateHorizontalApertureAttr(float(aperture_mm))
    cam.CreateVerticalApertureAttr(float(aperture_mm))
    layer.Save()
    return str(layer_path)


def has_camera(path: str | os.PathLike) -> bool:
    """Whether the composed stage holds a UsdGeomCamera."""
    stage = open_stage(path)  # held: a traversal of a stage already released is invalid
    return any(p.IsA(UsdGeom.Camera) for p in stage.Traverse())
