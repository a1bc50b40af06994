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

from ..errors import StageError
from .read import read_lights, referenced_files

__all__ = ["read_preview_inputs", "dome_frames"]


def _open(path: str | os.PathLike) -> Usd.Stage:
    if not os.path.isfile(path):
        raise StageError(f"{path}: no such USD layer")
    try:
        stage = Usd.Stage.Open(str(path))
    except Exception as exc:  # Tf.ErrorException on parse errors
        raise StageError(f"{path}: cannot open as USD ({str(exc).splitlines()[0] if str(exc) else exc})") from None
    if stage is None:
        raise StageError(f"{path}: cannot open as USD")
    return stage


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
        volume's file or None; ``geometry``: the number of visible gprims to render (not UsdVol volumes, not guides or proxies); ``up_axis``.

    Raises
    ------
    StageError
        The file is missing or not USD, or a light's texture does not resolve.
    """
    stage = _open(path)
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
            "geometry": gprims, "up_axis": str(UsdGeom.GetStageUpAxis(stage))}
