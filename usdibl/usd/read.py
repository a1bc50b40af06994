"""Reading USD: the meshes, lights and referenced files of a (user-edited) stage.

The spatial stage's ``--from-stage`` rerun and ``user_geometry`` read stages through these
functions only (``usdibl.spatial`` does not import ``pxr``):

- :func:`read_meshes`: every renderable UsdGeomMesh in world coordinates;
- :func:`read_lights`: every visible RectLight, DiskLight and SphereLight, with its radiometry;
- :func:`read_portals`: every visible PortalLight (the openings the far field is seen through);
- :func:`referenced_files`: the focal volume (``volume.usda`` and its ``.vdb``) and the point
  cloud (``pointcloud.usdc``) the stage's layer stack or payloads rely on;
- :func:`layer_has_prim` and :func:`require_valid_layer`: checks of layers just written.

Nothing here writes; errors are :class:`usdibl.errors.StageError` naming the file.

References
----------
Pixar, UsdGeomMesh, UsdLux (RectLight, DiskLight, SphereLight), UsdVol (OpenVDBAsset).
"""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdVol

from ..errors import StageError

__all__ = ["open_stage", "read_meshes", "read_lights", "read_portals", "referenced_files", "layer_has_prim", "require_valid_layer",
           "VOLUME_LAYER_NAME", "POINTS_LAYER_NAME"]

#: File names :func:`referenced_files` looks for in an edited stage's layers (the spatial
#: stage's own output names: ``usdibl.spatial.focal_stage.VOLUME_LAYER`` and
#: ``usdibl.spatial.spatial_stage.POINTS_LAYER``).
VOLUME_LAYER_NAME = "volume.usda"
POINTS_LAYER_NAME = "pointcloud.usdc"




def open_stage(path: str | os.PathLike) -> Usd.Stage:
    """Open a USD layer as a stage; :class:`StageError` naming the file if it is missing or
    does not parse."""
    p = Path(path)
    if not p.is_file():
        raise StageError(f"{p}: no such USD layer")
    try:
        stage = Usd.Stage.Open(str(p))
    except Exception as exc:  # Tf.ErrorException on parse errors
        raise StageError(f"{p}: cannot open as USD ({str(exc).splitlines()[0] if str(exc) else exc})") from None
    if stage is None:
        raise StageError(f"{p}: cannot open as USD")
    return stage


def _matrix(gf: Gf.Matrix4d) -> np.ndarray:
    return np.array(gf, dtype=np.float64).T


def read_meshes(path: str | os.PathLike, *, root: str | None = None) -> list[dict[str, Any]]:
    """Every renderable UsdGeomMesh of a (composed) USD stage, in world coordinates.

    Returns records ``name``, ``prim`` (path), ``points`` (V, 3) float64 world, ``counts``,
    ``indices``, ``kind`` (``usdibl:kind`` customData, or "user"), ``reprojected`` (has
    UsdIblReprojectedSurfaceAPI). Invisible meshes and guide / proxy purposes are skipped;
    ``root`` restricts the search to a subtree. Nothing is validated here (see
    :func:`usdibl.spatial.geometry.user_geometry`).
    """
    stage = open_stage(path)
    start = stage.GetPrimAtPath(root) if root else stage.GetPseudoRoot()
    if root and not start:
        raise StageError(f"{path}: no prim at {root}")
    cache = UsdGeom.XformCache(Usd.TimeCode.Default())
    out = []
    it = iter(Usd.PrimRange(start))
    for prim in it:
        img = UsdGeom.Imageable(prim)
        if img and img.ComputeVisibility() == UsdGeom.Tokens.invisible:
            it.PruneChildren()
            continue
        if not prim.IsA(UsdGeom.Mesh):
            continue
        if img.ComputePurpose() not in (UsdGeom.Tokens.default_, UsdGeom.Tokens.render):
            continue
        mesh = UsdGeom.Mesh(prim)
        pts = mesh.GetPointsAttr().Get()
        counts = mesh.GetFaceVertexCountsAttr().Get()
        idx = mesh.GetFaceVertexIndicesAttr().Get()
        p = np.asarray(pts if pts is not None else [], dtype=np.float64).reshape(-1, 3)
        m = _matrix(cache.GetLocalToWorldTransform(prim))
        world = p @ m[:3, :3].T + m[:3, 3] if len(p) else p
        if (mesh.GetOrientationAttr().Get() or "rightHanded") == "leftHanded":
            c = np.asarray(counts if counts is not None else [], dtype=np.int64)
            ii = np.asarray(idx if idx is not None else [], dtype=np.int64)
            starts = np.concatenate([[0], np.cumsum(c)[:-1]]) if len(c) else np.zeros(0, np.int64)
            ii = ii.copy()
            for s_, n_ in zip(starts, c):
                ii[s_:s_ + n_] = ii[s_:s_ + n_][::-1]
            idx = ii
        kind = prim.GetCustomDataByKey("usdibl:kind")
        out.append({"name": prim.GetName(), "prim": str(prim.GetPath()), "points": world,
                    "counts": np.asarray(counts if counts is not None else [], dtype=np.int64),
                    "indices": np.asarray(idx if idx is not None else [], dtype=np.int64),
                    "kind": str(kind) if kind else "user",
                    "reprojected": prim.HasAPI("UsdIblReprojectedSurfaceAPI")})
    return out


def read_lights(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The area lights of a (composed) USD stage: RectLight, DiskLight, SphereLight.

    Returns records ``name``, ``prim``, ``shape`` (rect / disk / sphere), ``world_from_light``
    (4x4, column vectors), ``width``, ``height`` (rect), ``radius`` (disk, sphere), ``texture``
    (resolved file path or None), ``scale`` (intensity x 2^exposure x color, RGB) and
    ``default_radiometry`` (True when intensity, exposure and color are all unauthored or 1, 0,
    1 and there is no texture: a light whose radiance the samples must tell). Invisible lights
    (deleted by the user through visibility) are skipped; inactive prims never appear.
    """
    stage = open_stage(path)
    cache = UsdGeom.XformCache(Usd.TimeCode.Default())
    out = []
    it = iter(Usd.PrimRange(stage.GetPseudoRoot()))
    for prim in it:
        img = UsdGeom.Imageable(prim)
        if img and img.ComputeVisibility() == UsdGeom.Tokens.invisible:
            it.PruneChildren()
            continue
        shape = ("rect" if prim.IsA(UsdLux.RectLight) else "disk" if prim.IsA(UsdLux.DiskLight)
                 else "sphere" if prim.IsA(UsdLux.SphereLight) else None)
        if shape is None:
            continue
        api = UsdLux.LightAPI(prim)
        intensity = float(api.GetIntensityAttr().Get() if api.GetIntensityAttr().HasAuthoredValue() else 1.0)
        exposure = float(api.GetExposureAttr().Get() if api.GetExposureAttr().HasAuthoredValue() else 0.0)
        color = np.array(api.GetColorAttr().Get() if api.GetColorAttr().HasAuthoredValue() else (1.0, 1.0, 1.0),
                         dtype=np.float64)
        m = _matrix(cache.GetLocalToWorldTransform(prim))
        rec: dict[str, Any] = {"name": prim.GetName(), "prim": str(prim.GetPath()), "shape": shape,
                               "world_from_light": m, "scale": intensity * 2.0 ** exposure * color,
                               "texture": None}
        if shape == "rect":
            rl = UsdLux.RectLight(prim)
            rec["width"] = float(rl.GetWidthAttr().Get() or 1.0)
            rec["height"] = float(rl.GetHeightAttr().Get() or 1.0)
            attr = rl.GetTextureFileAttr()
            val = attr.Get() if attr else None
            if val is not None and val.path:
                resolved = val.resolvedPath
                if not resolved:
                    raise StageError(f"{path}: light {prim.GetPath()}: texture {val.path!r} not found")
                rec["texture"] = resolved
        elif shape == "disk":
            rec["radius"] = float(UsdLux.DiskLight(prim).GetRadiusAttr().Get() or 0.5)
        else:
            rec["radius"] = float(UsdLux.SphereLight(prim).GetRadiusAttr().Get() or 0.5)
        rec["default_radiometry"] = bool(rec["texture"] is None and math.isclose(intensity, 1.0)
                                         and math.isclose(exposure, 0.0) and np.allclose(color, 1.0))
        out.append(rec)
    return out


def read_portals(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The openings of a (composed) USD stage: every visible PortalLight.

    Returns records ``name``, ``prim``, ``corners`` ((4, 3) world, in order around the
    rectangle), ``normal_out`` (world unit vector, the portal's local +Z: UsdLux portals
    transmit along -Z, into the room) and ``area`` (m^2 in scene units squared).
    """
    stage = open_stage(path)
    cache = UsdGeom.XformCache(Usd.TimeCode.Default())
    out = []
    for prim in stage.Traverse():
        if not prim.IsA(UsdLux.PortalLight):
            continue
        if UsdGeom.Imageable(prim).ComputeVisibility() == UsdGeom.Tokens.invisible:
            continue
        m = _matrix(cache.GetLocalToWorldTransform(prim))
        pl = UsdLux.PortalLight(prim)
        # the rectangle's half extents along the transformed local X and Y (scale included)
        ex = 0.5 * float(pl.GetWidthAttr().Get() or 1.0) * m[:3, 0]
        ey = 0.5 * float(pl.GetHeightAttr().Get() or 1.0) * m[:3, 1]
        c = m[:3, 3]
        corners = np.array([c - ex - ey, c + ex - ey, c + ex + ey, c - ex + ey])
        n = np.cross(m[:3, 0], m[:3, 1])
        if not np.linalg.norm(n) > 0:
            raise StageError(f"{path}: portal {prim.GetPath()} has a degenerate transform")
        n = n / np.linalg.norm(n)
        if float(n @ m[:3, 2]) < 0:  # a mirrored transform: +Z stays the side it points to
            n = -n
        out.append({"name": prim.GetName(), "prim": str(prim.GetPath()), "corners": corners,
                    "normal_out": n, "area": float(4.0 * np.linalg.norm(np.cross(ex, ey)))})
    return out


def referenced_files(stage_path: str | os.PathLike, *, volume_layer: str = VOLUME_LAYER_NAME,
                     points_layer: str = POINTS_LAYER_NAME) -> dict[str, Path]:
    """The focal volume and point cloud an edited stage relies on.

    Returns
    -------
    dict
        ``volume_layer`` (the layer named ``volume_layer`` in its layer stack), ``volume_vdb``
        (the resolved file of its OpenVDBAsset fields), ``points_layer`` (the layer named
        ``points_layer`` in its layer stack or among the layers its payloads use); a key is
        absent when the stage has no such file.

    Raises
    ------
    StageError
        The file cannot be opened as USD.
    """
    stage = open_stage(stage_path)
    out: dict[str, Path] = {}
    for layer in stage.GetLayerStack(includeSessionLayers=False):
        p = layer.realPath
        if p and os.path.basename(p) == volume_layer:
            out["volume_layer"] = Path(p)
        if p and os.path.basename(p) == points_layer:
            out["points_layer"] = Path(p)
    for prim in stage.Traverse():
        if prim.IsA(UsdVol.OpenVDBAsset):
            v = UsdVol.OpenVDBAsset(prim).GetFilePathAttr().Get()
            if v is not None and v.resolvedPath:
                out["volume_vdb"] = Path(v.resolvedPath)
    for used in stage.GetUsedLayers():
        p = used.realPath
        if p and os.path.basename(p) == points_layer:
            out["points_layer"] = Path(p)
    return out


def layer_has_prim(layer_path: str | os.PathLike, prim_path: str) -> bool:
    """Whether the layer file (not its composition) holds a spec at ``prim_path``."""
    lay = Sdf.Layer.FindOrOpen(str(layer_path))
    return bool(lay and lay.GetPrimAtPath(prim_path))


def require_valid_layer(path: str | os.PathLike, what: str) -> None:
    """Open the layer just written as a stage and require it to pass UsdValidation.

    Raises
    ------
    StageError
        The stage has validation errors (``what`` names it in the message).
    """
    from .validate import require_valid

    require_valid(Usd.Stage.Open(str(path)), what)
