"""UsdLux writers: lights authored so every renderer reproduces the measured radiance.

Convention (method.md section 4): the dome texture holds linear radiance in nits; intensity 1,
exposure 0, color (1, 1, 1), normalize false. Area lights (RectLight) by default hold a
unit-mean texture with the scale in intensity x color (:func:`normalized_light_texture`):
exact where the texture is honoured, the mean radiance where a consumer drops it (Storm,
Blender). DomeLight_1 with poleAxis "Y" and
``inputs:texture:format`` "latlong" authored explicitly. Asset-valued time samples are held
by USD, never interpolated, and a default value is authored too.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Sequence

from numpy.typing import ArrayLike

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, Vt

from ..errors import StageError
from .stage import validate_prim_path

__all__ = ["DomeLightSpec", "define_dome_light", "author_unit_radiometry", "normalized_light_texture"]


def author_unit_radiometry(light: UsdLux.LightAPI) -> None:
    """intensity 1, exposure 0, color 1, normalize false: the texture is the radiance."""
    light.CreateIntensityAttr(1.0)
    light.CreateExposureAttr(0.0)
    light.CreateColorAttr(Gf.Vec3f(1.0, 1.0, 1.0))
    light.CreateNormalizeAttr(False)
    light.CreateEnableColorTemperatureAttr(False)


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
    """
    t = np.asarray(texture, dtype=np.float32)
    if t.ndim != 3 or t.shape[2] != 3 or t.size == 0:
        raise StageError(f"a light texture must be (H, W, 3), got shape {t.shape}")
    if not np.all(np.isfinite(t)) or np.any(t < 0):
        raise StageError("a light texture must be finite and >= 0")
    scale = t.reshape(-1, 3).astype(np.float64).mean(axis=0)
    inv = np.divide(1.0, scale, out=np.zeros(3), where=scale > 0)
    return (t.astype(np.float64) * inv).astype(np.float32), scale


@dataclass(frozen=True)
class DomeLightSpec:
    """Everything a time-sampled probe dome carries.

    ``textures`` maps time code to an anchored relative asset path; ``rotations`` maps time
    code to a 3x3 rotation world_from_dome (omitted: identity, no xform op authored);
    ``sh`` maps time code to (K, 3) coefficients in the dome's local frame.
    """

    textures: Mapping[float, str]
    sh_order: int
    sh: Mapping[float, np.ndarray]
    rotations: Mapping[float, np.ndarray] | None = None
    filter_kind: str = "none"
    filter_width: int = 1
    source_projection: str = "latlong"
    source_pattern: str = ""
    source_colour_space: str = ""
    working_colour_space: str = "lin_rec709_scene"
    repaired_pixels: int = 0
    extra: Mapping[str, object] = field(default_factory=dict)


def _quat(rot: np.ndarray) -> Gf.Quatf:
    """The orient-op quaternion of a rotation matrix acting on column vectors."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(np.asarray(rot, dtype=np.float64)[:3, :3]).as_quat()
    return Gf.Quatf(float(w), Gf.Vec3f(float(x), float(y), float(z)))


def define_dome_light(stage: Usd.Stage, path: str, spec: DomeLightSpec) -> UsdLux.DomeLight_1:
    """Author a DomeLight_1 with time-sampled texture, rotation and SH (UsdIblProbeAPI)."""
    prim_path = validate_prim_path(path)
    if stage.GetPrimAtPath(prim_path):
        raise StageError(f"{prim_path}: a prim already exists there")
    if not stage.GetPrimAtPath(prim_path.GetParentPath()) and prim_path.GetParentPath() != Sdf.Path.absoluteRootPath:
        raise StageError(f"{prim_path}: parent prim does not exist")
    if not spec.textures:
        raise StageError(f"{prim_path}: a dome needs at least one texture")
    times = sorted(spec.textures)
    if sorted(spec.sh) != times:
        raise StageError(f"{prim_path}: SH time codes differ from the texture time codes")

    dome = UsdLux.DomeLight_1.Define(stage, prim_path)
    light = UsdLux.LightAPI(dome)
    author_unit_radiometry(light)
    dome.CreateTextureFormatAttr(UsdLux.Tokens.latlong)
    dome.CreatePoleAxisAttr(UsdLux.Tokens.Y)
    tex = dome.CreateTextureFileAttr()
    tex.Set(Sdf.AssetPath(spec.textures[times[0]]))
    if len(times) > 1:
        for t in times:
            tex.Set(Sdf.AssetPath(spec.textures[t]), Usd.TimeCode(t))

    if spec.rotations:
        op = UsdGeom.Xformable(dome).AddOrientOp(UsdGeom.XformOp.PrecisionFloat)
        rot_times = sorted(spec.rotations)
        op.Set(_quat(spec.rotations[rot_times[0]]))
        if len(rot_times) > 1:
            for t in rot_times:
                op.Set(_quat(spec.rotations[t]), Usd.TimeCode(t))

    prim = dome.GetPrim()
    Usd.ColorSpaceAPI.Apply(prim).CreateColorSpaceNameAttr(spec.working_colour_space)
    prim.ApplyAPI("UsdIblProbeAPI")
    prim.GetAttribute("usdibl:sh:order").Set(int(spec.sh_order))
    coeffs = prim.GetAttribute("usdibl:sh:coefficients")
    first = np.asarray(spec.sh[times[0]], dtype=np.float32)
    expect = (spec.sh_order + 1) ** 2
    for t in times:
        c = np.asarray(spec.sh[t], dtype=np.float32)
        if c.shape != (expect, 3) or not np.all(np.isfinite(c)):
            raise StageError(f"{prim_path}: SH at time {t} must be ({expect}, 3) finite values, got {c.shape}")
    coeffs.Set(Vt.Vec3fArray.FromNumpy(first))
    if len(times) > 1:
        for t in times:
            coeffs.Set(Vt.Vec3fArray.FromNumpy(np.asarray(spec.sh[t], dtype=np.float32)), Usd.TimeCode(t))
    prim.GetAttribute("usdibl:filter:kind").Set(spec.filter_kind)
    prim.GetAttribute("usdibl:filter:width").Set(int(spec.filter_width))
    prim.GetAttribute("usdibl:source:projection").Set(spec.source_projection)
    prim.GetAttribute("usdibl:source:framePattern").Set(spec.source_pattern)
    prim.GetAttribute("usdibl:source:colorSpace").Set(spec.source_colour_space)
    prim.GetAttribute("usdibl:pixelPolicy:repairedCount").Set(int(spec.repaired_pixels))
    return dome
