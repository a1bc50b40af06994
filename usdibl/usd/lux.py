"""UsdLux writers: lights authored so every renderer reproduces the measured radiance.

Convention (method.md section 4): the dome texture holds linear radiance in nits; intensity 1,
exposure 0, color (1, 1, 1), normalize false. Area lights (RectLight) by default hold a
unit-mean texture with the scale in intensity x color
(:func:`usdibl.usd.lights_layer.normalized_light_texture`):
exact where the texture is honoured, the mean radiance where a consumer drops it (Storm,
Blender). DomeLight_1 with poleAxis "Y" and
``inputs:texture:format`` "latlong" authored explicitly. Asset-valued time samples are held
by USD, never interpolated, and a default value is authored too.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, Vt

from ..errors import StageError
from .stage import validate_prim_path

__all__ = ["DomeLightSpec", "define_dome_light", "author_unit_radiometry"]


def author_unit_radiometry(light: UsdLux.LightAPI) -> None:
    """intensity 1, exposure 0, color 1, normalize false: the texture is the radiance."""
    light.CreateIntensityAttr(1.0)
    light.CreateExposureAttr(0.0)
    light.CreateColorAttr(Gf.Vec3f(1.0, 1.0, 1.0))
    light.CreateNormalizeAttr(False)
    light.CreateEnableColorTemperatureAttr(False)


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
