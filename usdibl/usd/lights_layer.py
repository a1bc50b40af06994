"""The lights layer: extracted area lights as UsdLux lights with ``UsdIblExtractedLightAPI``.

Each light is authored under ``/World/Lighting/Extracted/Light_<n>`` as

- ``rect``: a UsdLuxRectLight, centred in its local XY plane, emitting along local -Z, with
  ``inputs:width`` along local X, ``inputs:height`` along local Y and ``inputs:texture:file`` an
  anchored relative path to its own float32 EXR holding linear radiance (nits);
- ``disk``: a UsdLuxDiskLight (``inputs:radius``; emits along -Z);
- ``sphere``: a UsdLuxSphereLight (``inputs:radius``, ``treatAsPoint`` false).

The transform is one ``xformOp:transform``, the 4x4 ``world_from_light`` (local X, Y, Z axes
and centre). Radiometry (method notes, section 4): by default the RectLight's texture is the
radiance divided by its mean RGB (``LightPrimSpec.texture_scale``), and the mean goes into
intensity (largest channel) and color (RGB divided by it), exposure 0, normalize false:
L = intensity * color * texture where the texture is honoured, the mean radiance where a
consumer drops it (Hydra Storm and Blender do, docs/interop.md); without a scale the texture
*is* the radiance: intensity 1, exposure 0, color (1, 1, 1). Disk and Sphere lights have no
texture input, so their mean radiance goes into intensity (the largest channel) and color (RGB
divided by it), exposure 0, normalize false: L = intensity * color in every renderer.

Texture orientation (UsdLux RectLight: texture min coordinates at (+X, +Y), max at (-X, -Y)):
the image's first pixel of the top row lies at local (+X, +Y) and the last pixel of the bottom
row at (-X, -Y), so pixel (row r, column c) of an H x W image covers the light-local point
x = (0.5 - (c + 0.5) / W) width, y = (0.5 - (r + 0.5) / H) height. Seen from the lit side
(looking along +Z) the image reads upright and unmirrored. The writer only references the file:
whoever makes the texture lays it out this way.

``UsdIblExtractedLightAPI`` records why the light exists (seed, threshold, PCA eigenvalues,
sample count, energy share, fit residual); anything else (flags, residuals of the other shapes,
merged seeds) is JSON in the prim's customData ``usdibl:light``.

References
----------
Pixar, UsdLux schemas (RectLight, DiskLight, SphereLight). Unger, J. et al. (2013). Spatially
varying image based lighting using HDR-video. Computers & Graphics 37(7).
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux

from .._fs import atomic_output
from ..errors import StageError
from .lux import author_unit_radiometry
from .stage import Provenance, new_stage, relative_asset_path, save_stage, validate_prim_path
from .validate import require_valid

__all__ = ["LightPrimSpec", "EXTRACTED_LIGHTS_PATH", "define_extracted_light", "write_lights_layer",
           "light_prim_name"]

#: Where the extracted lights live.
EXTRACTED_LIGHTS_PATH = "/World/Lighting/Extracted"
_SHAPES = ("rect", "disk", "sphere")


def light_prim_name(index: int) -> str:
    """``Light_<n>`` for the n-th light (1-based)."""
    if int(index) < 1:
        raise StageError(f"light index must be >= 1, got {index!r}")
    return f"Light_{int(index)}"


@dataclass(frozen=True)
class LightPrimSpec:
    """One extracted light, as the writer needs it (no knowledge of how it was found).

    Attributes
    ----------
    shape : {"rect", "disk", "sphere"}
    world_from_light : (4, 4) array_like
        Column-vector transform: columns are the local X, Y, Z axes (orthonormal, right-handed:
        the light emits along -Z) and the centre, world units.
    width, height : float
        RectLight extents along local X and Y (> 0).
    radius : float
        Disk / Sphere radius (> 0).
    texture : str or path-like, optional
        RectLight radiance texture: an anchored relative asset path ("./lights/Light_1.exr") or a
        filesystem path (made relative to the layer). Required for a RectLight.
    radiance : (3,) array_like, optional
        Disk / Sphere mean RGB radiance (nits). Required for them.
    seed : (3,) array_like
    threshold : float
    eigenvalues : (3,) array_like
    sample_count : int
    energy_share : float
    fit_residual : float
    custom : mapping
        Extra JSON-able facts, stored in customData ``usdibl:light``.
    texture_scale : (3,) array_like, optional
        RGB the RectLight's texture is multiplied by (the texture was divided by it, see
        :func:`usdibl.usd.lux.normalized_light_texture`): authored as intensity = max(scale),
        color = scale / max(scale). None: the texture is the radiance (intensity 1, color 1).
    """

    shape: str
    world_from_light: Any
    width: float = 0.0
    height: float = 0.0
    radius: float = 0.0
    texture: str | os.PathLike | None = None
    radiance: Any = None
    seed: Any = (0.0, 0.0, 0.0)
    threshold: float = 0.0
    eigenvalues: Any = (0.0, 0.0, 0.0)
    sample_count: int = 0
    energy_share: float = 0.0
    fit_residual: float = 0.0
    custom: Mapping[str, Any] = field(default_factory=dict)
    texture_scale: Any = None


def _matrix(m: Any, where: str) -> Gf.Matrix4d:
    a = np.asarray(m, dtype=np.float64)
    if a.shape != (4, 4) or not np.all(np.isfinite(a)):
        raise StageError(f"{where}: world_from_light must be a finite 4x4 matrix, got shape {a.shape}")
    if not np.allclose(a[3], [0, 0, 0, 1], atol=1e-9):
        raise StageError(f"{where}: world_from_light's last row must be (0, 0, 0, 1) (column vectors)")
    r = a[:3, :3]
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
        raise StageError(f"{where}: world_from_light's 3x3 part must be a rotation (orthonormal, det +1)")
    return Gf.Matrix4d(a.T.tolist())   # USD matrices act on row vectors


def _vec3(v: Any, what: str, where: str) -> Gf.Vec3f:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise StageError(f"{where}: {what} must be 3 finite numbers, got {v!r}")
    return Gf.Vec3f(*(float(x) for x in a))


def _positive(v: float, what: str, where: str) -> float:
    x = float(v)
    if not (math.isfinite(x) and x > 0):
        raise StageError(f"{where}: {what} must be finite and > 0, got {v!r}")
    return x


def _asset(path: str | os.PathLike, stage: Usd.Stage, layer_path: str | os.PathLike | None, where: str) -> str:
    asset = os.fspath(path)
    if asset.startswith("./") or asset.startswith("../"):
        return asset
    anchor = os.fspath(layer_path) if layer_path is not None else None
    if anchor is None:
        root = stage.GetRootLayer()
        if root.anonymous or not root.realPath:
            raise StageError(f"{where}: texture {asset!r} is not an anchored relative path and the stage has no "
                             "file to anchor it to; pass layer_path")
        anchor = root.realPath
    return relative_asset_path(asset, anchor)


def define_extracted_light(stage: Usd.Stage, prim_path: str | Sdf.Path, spec: LightPrimSpec, *,
                           layer_path: str | os.PathLike | None = None) -> UsdLux.BoundableLightBase:
    """Author one extracted light (see the module notes) with UsdIblExtractedLightAPI applied.

    Parameters
    ----------
    stage : Usd.Stage
    prim_path : str or Sdf.Path
        Absolute path; its parent must exist and nothing may be there yet.
    spec : LightPrimSpec
    layer_path : path-like, optional
        Where the layer will be saved, to anchor a filesystem texture path.

    Returns
    -------
    UsdLux.RectLight, UsdLux.DiskLight or UsdLux.SphereLight

    Raises
    ------
    StageError
        Bad path, existing prim, missing parent, unknown shape, bad size, transform, texture or
        radiance, or the schema plugin is not registered.
    """
    path = validate_prim_path(prim_path)
    where = str(path)
    if stage.GetPrimAtPath(path):
        raise StageError(f"{where}: a prim already exists there")
    parent = path.GetParentPath()
    if parent != Sdf.Path.absoluteRootPath and not stage.GetPrimAtPath(parent):
        raise StageError(f"{where}: parent prim does not exist")
    if spec.shape not in _SHAPES:
        raise StageError(f"{where}: unknown light shape {spec.shape!r} (one of {', '.join(_SHAPES)})")
    xform = _matrix(spec.world_from_light, where)
    seed = _vec3(spec.seed, "seed", where)
    eig = _vec3(spec.eigenvalues, "eigenvalues", where)
    for what in ("threshold", "energy_share", "fit_residual"):
        if not math.isfinite(float(getattr(spec, what))):
            raise StageError(f"{where}: {what} must be finite, got {getattr(spec, what)!r}")
    if int(spec.sample_count) < 0:
        raise StageError(f"{where}: sample_count must be >= 0, got {spec.sample_count!r}")

    if spec.shape == "rect":
        width = _positive(spec.width, "width", where)
        height = _positive(spec.height, "height", where)
        if spec.texture is None:
            raise StageError(f"{where}: a rect light needs its radiance texture")
        asset = _asset(spec.texture, stage, layer_path, where)
        light = UsdLux.RectLight.Define(stage, path)
        light.CreateWidthAttr(width)
        light.CreateHeightAttr(height)
        light.CreateTextureFileAttr(Sdf.AssetPath(asset))
        api = UsdLux.LightAPI(light)
        author_unit_radiometry(api)
        if spec.texture_scale is not None:
            scale = np.asarray(spec.texture_scale, dtype=np.float64).reshape(-1)
            if scale.shape != (3,) or not np.all(np.isfinite(scale)) or np.any(scale < 0):
                raise StageError(f"{where}: texture_scale must be 3 finite numbers >= 0, got {spec.texture_scale!r}")
            peak = float(scale.max())
            api.GetIntensityAttr().Set(peak)
            api.GetColorAttr().Set(Gf.Vec3f(*(float(c / peak) if peak > 0 else 1.0 for c in scale)))
    else:
        radius = _positive(spec.radius, "radius", where)
        if spec.radiance is None:
            raise StageError(f"{where}: a {spec.shape} light needs its radiance (it has no texture input)")
        rgb = np.asarray(spec.radiance, dtype=np.float64).reshape(-1)
        if rgb.shape != (3,) or not np.all(np.isfinite(rgb)) or np.any(rgb < 0):
            raise StageError(f"{where}: radiance must be 3 finite numbers >= 0, got {spec.radiance!r}")
        light = (UsdLux.DiskLight if spec.shape == "disk" else UsdLux.SphereLight).Define(stage, path)
        light.CreateRadiusAttr(radius)
        if spec.shape == "sphere":
            light.CreateTreatAsPointAttr(False)
        api = UsdLux.LightAPI(light)
        author_unit_radiometry(api)
        peak = float(rgb.max())
        api.GetIntensityAttr().Set(peak)
        api.GetColorAttr().Set(Gf.Vec3f(*(float(c / peak) if peak > 0 else 1.0 for c in rgb)))
    UsdGeom.Xformable(light).AddTransformOp().Set(xform)

    prim = light.GetPrim()
    if not prim.ApplyAPI("UsdIblExtractedLightAPI"):
        raise StageError(f"{where}: UsdIblExtractedLightAPI is not registered (import usdibl before opening stages)")
    values = {
        "usdibl:light:seed": seed,
        "usdibl:light:threshold": float(spec.threshold),
        "usdibl:light:eigenvalues": eig,
        "usdibl:light:sampleCount": int(spec.sample_count),
        "usdibl:light:energyShare": float(spec.energy_share),
        "usdibl:light:fitResidual": float(spec.fit_residual),
    }
    for name, value in values.items():
        attr = prim.GetAttribute(name)
        if not attr or not attr.Set(value):
            raise StageError(f"{where}: could not author {name}")
    if spec.custom:
        prim.SetCustomDataByKey("usdibl:light", json.dumps(dict(spec.custom), sort_keys=True, default=str))
    return light


def write_lights_layer(
    path: str | os.PathLike,
    lights: Sequence[LightPrimSpec],
    provenance: Provenance,
    *,
    up_axis: str = "Y",
    meters_per_unit: float = 1.0,
    color_space: str | None = "lin_rec709_scene",
    parent: str = EXTRACTED_LIGHTS_PATH,
) -> Path:
    """Write a validated lights layer atomically: ``parent/Light_<n>`` for the n-th light.

    Parameters
    ----------
    path : path-like
        Target ``.usda`` (or ``.usdc``); relative texture paths are anchored to it.
    lights : sequence of LightPrimSpec
        In order; may be empty (the layer then holds the empty ``parent`` group).
    provenance : Provenance
    up_axis, meters_per_unit : str, float
        Stage metrics.
    color_space : str, optional
        Working colour space (ColorSpaceAPI on the group), e.g. ``lin_rec709_scene``.
    parent : str
        The group holding the lights; must lie under ``/World``.

    Returns
    -------
    Path

    Raises
    ------
    StageError
        Invalid input, or the layer fails UsdValidation (then nothing is written).

    Notes
    -----
    The layer is exported to a temporary file beside ``path``, opened and validated there (so
    relative texture paths resolve: write the textures first), and renamed into place only if
    it passes.
    """
    path = Path(path)
    group = validate_prim_path(parent)
    if not str(group).startswith("/World/"):
        raise StageError(f"{group}: the lights group must lie under /World")
    stage = new_stage(default_prim="World", provenance=provenance, up_axis=up_axis,
                      meters_per_unit=meters_per_unit)
    # every ancestor an Xform, so the lights' transforms compose as authored
    for p in group.GetPrefixes()[1:]:
        UsdGeom.Xform.Define(stage, p)
    group_prim = stage.GetPrimAtPath(group)
    if color_space:
        Usd.ColorSpaceAPI.Apply(group_prim).CreateColorSpaceNameAttr(color_space)
    for i, spec in enumerate(lights, start=1):
        define_extracted_light(stage, group.AppendChild(light_prim_name(i)), spec, layer_path=path)
    # validate the saved file (asset paths resolve against its folder) before it takes the name
    with atomic_output(path) as tmp:
        save_stage(stage, tmp)
        saved = Usd.Stage.Open(tmp)
        try:
            require_valid(saved, str(path))
        finally:
            del saved
    return path
