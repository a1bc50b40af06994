"""The lights layer: extracted area lights as UsdLux lights with ``UsdIblExtractedLightAPI``.

Each light is authored under ``/World/Lighting/Extracted/Light_<n>`` as

- ``rect``: a UsdLuxRectLight, centred in its local XY plane, emitting along local -Z, with
  ``inputs:width`` along local X, ``inputs:height`` along local Y and ``inputs:texture:file`` an
  anchored relative path to its own float32 EXR holding linear radiance (nits);
- ``disk``: a UsdLuxDiskLight (``inputs:radius``; emits along -Z);
- ``sphere``: a UsdLuxSphereLight (``inputs:radius``, ``treatAsPoint`` false).

The transform is one ``xformOp:transform``, the 4x4 ``world_from_light`` (local X, Y, Z axes
and centre). Radiometry (method notes, section 4): by default the RectLight's texture is the
radiance divided by its mean RGB (``AreaLight.texture_scale``, :func:`encode_light`), and the
mean goes into intensity (largest channel) and color (RGB divided by it), exposure 0, normalize
false:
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

The encodings (:data:`LIGHT_ENCODINGS`: "normalized", a unit-mean texture with its mean in
intensity x color; "radiance", the texture is the radiance, intensity 1) live here alone:
:func:`encode_light` gives the pixels to write and the light with its file and scale; the
algorithms that find lights never see an encoding.

``UsdIblExtractedLightAPI`` records why the light exists (seed, threshold, PCA eigenvalues,
sample count, energy share, fit residual); anything else (flags, residuals of the other shapes,
merged seeds) is JSON in the prim's customData ``usdibl:light``.

References
----------
Pixar, UsdLux schemas (RectLight, DiskLight, SphereLight). Unger, J., Kronander, J., Larsson, P., Gustavson, S., Ynnerman, A. (2013). Temporally and
spatially varying image based lighting using HDR-video. EUSIPCO 2013, section 5.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np
from numpy.typing import ArrayLike
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux

from ..capture.colour import WORKING_SPACE
from ..errors import StageError
from ..io.staging import atomic_output
from .lux import author_unit_radiometry
from .unsure import author_unsure
from .stage import (
    Provenance,
    new_stage,
    relative_asset_path,
    save_stage,
    validate_prim_path,
)
from .validate import require_valid

if TYPE_CHECKING:
    from ..spatial.light import AreaLight

__all__ = ["EXTRACTED_LIGHTS_PATH", "define_extracted_light", "write_lights_layer",
           "light_prim_name", "LIGHT_ENCODINGS", "normalized_light_texture", "encode_light_texture",
           "encode_light", "threshold_provenance_words"]

#: Where the extracted lights live.
EXTRACTED_LIGHTS_PATH = "/World/Lighting/Extracted"
_SHAPES = ("rect", "disk", "sphere")


def light_prim_name(index: int) -> str:
    """``Light_<n>`` for the n-th light (1-based)."""
    if int(index) < 1:
        raise StageError(f"light index must be >= 1, got {index!r}")
    return f"Light_{int(index)}"


# ---------------------------------------------------------------------------------------------
# encodings: how a RectLight's radiance texture is split between its file and its prim


#: How RectLight textures are written: "normalized" (a unit-mean texture, the mean in intensity
#: x color) or "radiance" (the texture is the radiance, intensity 1, color 1).
LIGHT_ENCODINGS = ("normalized", "radiance")


def normalized_light_texture(texture: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Split an area light's radiance texture into a per-channel unit-mean texture and its scale.

    ``texture = normalized * scale`` (per channel), ``scale`` the texture's mean RGB (float64,
    over texels). A RectLight written with the normalised texture, ``intensity = max(scale)``
    and ``color = scale / max(scale)`` (exposure 0, normalize false) emits exactly the captured
    radiance where the renderer honours ``inputs:texture:file`` (L = intensity x color x
    texture), and the light's mean radiance where it drops the texture: Hydra Storm (area
    lights become point lights of intensity x area) and Blender's USD import both drop it
    (docs/interop.md), which with the radiance in the texture and intensity 1 left the lights
    about a thousand times too dark there.

    Parameters
    ----------
    texture : (H, W, 3) array_like
        Linear radiance, finite and >= 0.

    Returns
    -------
    normalized : (H, W, 3) float32
        Mean 1 in every channel whose mean is > 0; 0 in a channel that is 0 everywhere.
    scale : (3,) float64

    Raises
    ------
    StageError
        Not an (H, W, 3) texture, or not finite and >= 0.
    """
    t = np.asarray(texture, dtype=np.float32)
    if t.ndim != 3 or t.shape[2] != 3 or t.size == 0:
        raise StageError(f"a light texture must be (H, W, 3), got shape {t.shape}")
    if not np.all(np.isfinite(t)) or np.any(t < 0):
        raise StageError("a light texture must be finite and >= 0")
    scale = t.reshape(-1, 3).astype(np.float64).mean(axis=0)
    inv = np.divide(1.0, scale, out=np.zeros(3), where=scale > 0)
    return (t.astype(np.float64) * inv).astype(np.float32), scale


def encode_light_texture(texture: ArrayLike, encoding: str) -> tuple[np.ndarray, np.ndarray | None]:
    """The pixels to write for a RectLight's radiance texture, and the scale its prim carries.

    Parameters
    ----------
    texture : (H, W, 3) array_like
        Linear radiance, nits.
    encoding : {"normalized", "radiance"}
        See :data:`LIGHT_ENCODINGS`.

    Returns
    -------
    pixels : (H, W, 3) float32
    scale : (3,) float64 or None
        None for "radiance" (intensity 1, color 1).

    Raises
    ------
    StageError
        Unknown encoding, or a bad texture (:func:`normalized_light_texture`).
    """
    if encoding not in LIGHT_ENCODINGS:
        raise StageError(f"light encoding must be one of {', '.join(LIGHT_ENCODINGS)}, got {encoding!r}")
    if encoding == "radiance":
        return np.asarray(texture, dtype=np.float32), None
    return normalized_light_texture(texture)


def encode_light(light: "AreaLight", texture_file: str | os.PathLike, encoding: str,
                 texture: ArrayLike | None = None) -> tuple["AreaLight", np.ndarray]:
    """A RectLight ready for the writer, and the texture pixels to write to ``texture_file``.

    Parameters
    ----------
    light : AreaLight
    texture_file : str or path-like
        Where the caller writes the pixels, as the prim will reference it
        (``./lights/Light_1.exr``).
    encoding : {"normalized", "radiance"}
    texture : (H, W, 3) array_like, optional
        The radiance texture (default: ``light.texture``).

    Returns
    -------
    light : AreaLight
        With ``texture_file`` and ``texture_scale`` set.
    pixels : (H, W, 3) float32
    """
    from dataclasses import replace

    pixels, scale = encode_light_texture(light.texture if texture is None else texture, encoding)
    return replace(light, texture_file=texture_file, texture_scale=scale), pixels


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


def _author_rect(stage: Usd.Stage, path: Sdf.Path, spec: "AreaLight", layer_path: str | os.PathLike | None,
                 where: str) -> UsdLux.RectLight:
    """A RectLight: size, texture file, and the encoding's scale in intensity x color."""
    width = _positive(spec.width, "width", where)
    height = _positive(spec.height, "height", where)
    if spec.texture_file is None:
        raise StageError(f"{where}: a rect light needs its radiance texture")
    asset = _asset(spec.texture_file, stage, layer_path, where)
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
        _author_rgb(api, scale)
    return light


def _author_round(stage: Usd.Stage, path: Sdf.Path, spec: "AreaLight", where: str) -> UsdLux.BoundableLightBase:
    """A DiskLight or SphereLight: radius, and the mean radiance in intensity x color."""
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
    _author_rgb(api, rgb)
    return light


def _author_rgb(api: UsdLux.LightAPI, rgb: np.ndarray) -> None:
    """intensity = the largest channel, color = RGB / intensity (white for black)."""
    peak = float(rgb.max())
    api.GetIntensityAttr().Set(peak)
    api.GetColorAttr().Set(Gf.Vec3f(*(float(c / peak) if peak > 0 else 1.0 for c in rgb)))


def _author_extraction_facts(prim: Usd.Prim, spec: "AreaLight", seed: Gf.Vec3f, eig: Gf.Vec3f, where: str) -> None:
    """UsdIblExtractedLightAPI's attributes and the customData JSON."""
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
    _author_flags(prim, dict(spec.custom or {}), where)


def threshold_provenance_words(choice: Any) -> str:
    """One line from an extraction's ``threshold_choice`` (method, value in nits, statistics)."""
    if not choice:
        return ""
    if not isinstance(choice, dict):
        return str(choice)
    stats = choice.get("statistics") or {}
    parts = [f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in sorted(stats.items())
             if isinstance(v, (int, float, str))]
    value = choice.get("value")
    head = f"{choice.get('method', 'unknown')}: {value:.4g} nits" if isinstance(value, (int, float)) else str(
        choice.get("method", "unknown"))
    return head + (f" ({', '.join(parts)})" if parts else "")


def _author_flags(prim: Usd.Prim, custom: dict, where: str) -> None:
    """The threshold's provenance and the unsure flags the extraction left in ``custom``
    (``threshold_provenance``: words; ``unsure``: tokens; ``unsure_reason``: one string per
    token, or one for all)."""
    words = custom.get("threshold_provenance")
    if words:
        if not prim.GetAttribute("usdibl:light:thresholdProvenance").Set(str(words)):
            raise StageError(f"{where}: could not author usdibl:light:thresholdProvenance")
    flags = [str(f) for f in (custom.get("unsure") or ())]
    if flags:
        why = custom.get("unsure_reason") or ""
        reasons = [str(r) for r in why] if isinstance(why, (list, tuple)) else [str(why)] * len(flags)
        author_unsure(prim, flags, reasons)


def define_extracted_light(stage: Usd.Stage, prim_path: str | Sdf.Path, spec: "AreaLight", *,
                           layer_path: str | os.PathLike | None = None) -> UsdLux.BoundableLightBase:
    """Author one extracted light (see the module notes) with UsdIblExtractedLightAPI applied.

    Parameters
    ----------
    stage : Usd.Stage
    prim_path : str or Sdf.Path
        Absolute path; its parent must exist and nothing may be there yet.
    spec : AreaLight
        A rect needs ``texture_file`` (and ``texture_scale`` for the normalised encoding,
        :func:`encode_light`); a disk or sphere its ``radiance``.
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
        light = _author_rect(stage, path, spec, layer_path, where)
    else:
        light = _author_round(stage, path, spec, where)
    UsdGeom.Xformable(light).AddTransformOp().Set(xform)
    _author_extraction_facts(light.GetPrim(), spec, seed, eig, where)
    return light


def write_lights_layer(
    path: str | os.PathLike,
    lights: Sequence["AreaLight"],
    provenance: Provenance,
    *,
    up_axis: str = "Y",
    meters_per_unit: float = 1.0,
    color_space: str | None = WORKING_SPACE,
    parent: str = EXTRACTED_LIGHTS_PATH,
    threshold_provenance: str = "",
) -> Path:
    """Write a validated lights layer atomically: ``parent/Light_<n>`` for the n-th light.

    Parameters
    ----------
    path : path-like
        Target ``.usda`` (or ``.usdc``); relative texture paths are anchored to it.
    lights : sequence of AreaLight
        In order; may be empty (the layer then holds the empty ``parent`` group).
    provenance : Provenance
    up_axis, meters_per_unit : str, float
        Stage metrics.
    color_space : str, optional
        Working colour space (ColorSpaceAPI on the group), e.g. ``lin_rec709_scene``.
    parent : str
        The group holding the lights; must lie under ``/World``.
    threshold_provenance : str
        How the extraction's threshold was chosen (:func:`threshold_provenance_words`): written
        as ``usdibl:light:thresholdProvenance`` on every light that has none of its own.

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
        if threshold_provenance and not (spec.custom or {}).get("threshold_provenance"):
            spec = replace(spec, custom={**dict(spec.custom or {}), "threshold_provenance": threshold_provenance})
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
