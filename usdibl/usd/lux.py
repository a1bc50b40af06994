"""UsdLux writers: lights authored so every renderer reproduces the measured radiance.

Convention (method.md section 4): the dome texture holds linear radiance in nits; intensity 1,
exposure 0, color (1, 1, 1), normalize false. Area lights (RectLight) by default hold a
unit-mean texture with the scale in intensity x color
(:func:`usdibl.usd.lights_layer.normalized_light_texture`):
exact where the texture is honoured, the mean radiance where a consumer drops it (Storm,
Blender). DomeLight_1 with poleAxis authored explicitly ("Y", or "Z" on a Z-up stage where
the texture's pole is compensated: :func:`dome_orientation`) or, by choice, the plain
DomeLight (always +Y pole in its local frame: the orientation goes in its xform), and
``inputs:texture:format`` "latlong" authored explicitly. Asset-valued time samples are held
by USD, never interpolated, and a default value is authored too.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, Vt

from ..capture.colour import WORKING_SPACE
from ..errors import StageError
from .stage import validate_prim_path

__all__ = ["DomeLightSpec", "define_dome_light", "author_unit_radiometry", "DistantLightSpec",
           "define_distant_light", "held_times", "HOLD_FRACTION", "orient_towards", "DOME_SCHEMAS",
           "DEFAULT_DOME_SCHEMA", "POLE_Z_FROM_Y", "dome_orientation", "define_dome_prim"]

#: The dome schemas usdibl writes (``--dome-schema``): DomeLight_1 (USD 23.11 and later, with
#: ``poleAxis``) and the plain DomeLight every older package reads (pole always its local +Y).
DOME_SCHEMAS = ("DomeLight_1", "DomeLight")
DEFAULT_DOME_SCHEMA = "DomeLight_1"
#: Rotation +90 degrees about X: the lat-long's +Y pole onto +Z, +Z onto -Y. What UsdLux applies
#: to a DomeLight_1 of poleAxis "Z" (its schema doc: latitude 0, longitude 0 then points to -Y),
#: and the level orientation of a Y-up frame in a Z-up world.
POLE_Z_FROM_Y = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])

#: Where a held value's closing sample sits: this fraction of the gap before the next time code
#: (the sample at ``t_next - HOLD_FRACTION * (t_next - t)`` repeats the value of ``t``). USD
#: interpolates between samples, so without it an orient or SH coefficient would drift between
#: frames while the texture (an asset, always held) stays; a millionth of a frame is far below
#: any motion-blur sub-sample (1/1000 frame at most in practice) and far above double rounding
#: of time codes below 1e9.
HOLD_FRACTION = 1e-6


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
    working_colour_space: str = WORKING_SPACE
    repaired_pixels: int = 0
    extra: Mapping[str, object] = field(default_factory=dict)


def _quat(rot: np.ndarray) -> Gf.Quatf:
    """The orient-op quaternion of a rotation matrix acting on column vectors."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(np.asarray(rot, dtype=np.float64)[:3, :3]).as_quat()
    return Gf.Quatf(float(w), Gf.Vec3f(float(x), float(y), float(z)))


def held_times(times: Sequence[float]) -> list[tuple[float, int]]:
    """(time code, index of the value) pairs that hold each value until the next time code.

    Each time ``t_i`` (ascending) gets its own value and, when a later time follows, a second
    sample of the same value at ``t_{i+1} - HOLD_FRACTION * (t_{i+1} - t_i)``: at any time in
    ``[t_i, t_{i+1})`` but that last millionth of the gap the attribute equals value i exactly.
    """
    ts = [float(t) for t in times]
    out: list[tuple[float, int]] = []
    for i, t in enumerate(ts):
        out.append((t, i))
        if i + 1 < len(ts):
            closing = ts[i + 1] - HOLD_FRACTION * (ts[i + 1] - t)
            if t < closing < ts[i + 1]:
                out.append((closing, i))
    return out


def dome_orientation(rotations: Sequence[np.ndarray], up_axis: str, schema: str,
                     pole_axis: str | None = None) -> tuple[str | None, list[np.ndarray]]:
    """(poleAxis token or None, xform rotations) that give each ``world_from_texture`` rotation.

    A renderer orients a dome as ``xform @ pole`` with ``pole`` the identity for DomeLight and
    for DomeLight_1 of poleAxis "Y", and :data:`POLE_Z_FROM_Y` for poleAxis "Z". On a Z-up stage
    a DomeLight_1 gets poleAxis "Z" when any texture is not world-aligned (a probe-frame
    texture whose +Y is the sky, for a level probe world_from_texture = POLE_Z_FROM_Y, so the
    xform is then the identity) and "Y" when every texture is world-aligned (its pole is the
    world's +Y: no rotation is right). The plain DomeLight has no poleAxis: its xform is the
    rotation itself. ``pole_axis`` ("Y" or "Z") imposes the pole instead (value clips, whose
    orient samples are authored elsewhere, use "Y": the orient is world_from_texture itself).
    """
    rots = [np.asarray(r, dtype=np.float64)[:3, :3] for r in rotations]
    if schema == "DomeLight":
        return None, rots
    if schema != "DomeLight_1":
        raise StageError(f"dome schema must be one of {', '.join(DOME_SCHEMAS)}, got {schema!r}")
    if pole_axis not in (None, "Y", "Z"):
        raise StageError(f"poleAxis must be 'Y' or 'Z', got {pole_axis!r}")
    if pole_axis == "Z" or (pole_axis is None and up_axis == "Z"
                            and any(not np.allclose(r, np.eye(3), atol=1e-12) for r in rots)):
        return "Z", [r @ POLE_Z_FROM_Y.T for r in rots]
    return "Y", rots


def define_dome_prim(stage: Usd.Stage, path: str | Sdf.Path, schema: str, pole_axis: str | None):
    """Define a DomeLight_1 (poleAxis authored) or a plain DomeLight, unit radiometry, lat-long."""
    if schema not in DOME_SCHEMAS:
        raise StageError(f"{path}: dome schema must be one of {', '.join(DOME_SCHEMAS)}, got {schema!r}")
    dome = UsdLux.DomeLight_1.Define(stage, path) if schema == "DomeLight_1" else UsdLux.DomeLight.Define(stage, path)
    author_unit_radiometry(UsdLux.LightAPI(dome))
    dome.CreateTextureFormatAttr(UsdLux.Tokens.latlong)
    if schema == "DomeLight_1":
        dome.CreatePoleAxisAttr(UsdLux.Tokens.Z if pole_axis == "Z" else UsdLux.Tokens.Y)
    return dome


def define_dome_light(stage: Usd.Stage, path: str, spec: DomeLightSpec, schema: str = DEFAULT_DOME_SCHEMA, *,
                      pole_axis: str | None = None) -> UsdLux.DomeLight_1 | UsdLux.DomeLight:
    """Author a dome (DomeLight_1 or DomeLight, ``schema``) with time-sampled texture, rotation
    and SH (UsdIblProbeAPI), oriented for the stage's up axis (:func:`dome_orientation`;
    ``pole_axis`` imposes the DomeLight_1 pole)."""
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

    rot_times = sorted(spec.rotations) if spec.rotations else []
    pole, rots = dome_orientation([spec.rotations[t] for t in rot_times], UsdGeom.GetStageUpAxis(stage), schema,
                                  pole_axis)
    dome = define_dome_prim(stage, prim_path, schema, pole)
    tex = dome.CreateTextureFileAttr()
    tex.Set(Sdf.AssetPath(spec.textures[times[0]]))
    if len(times) > 1:
        for t in times:
            tex.Set(Sdf.AssetPath(spec.textures[t]), Usd.TimeCode(t))

    if rots and not (pole == "Z" and all(np.allclose(r, np.eye(3), atol=1e-12) for r in rots)):
        op = UsdGeom.Xformable(dome).AddOrientOp(UsdGeom.XformOp.PrecisionFloat)
        op.Set(_quat(rots[0]))
        if len(rot_times) > 1:
            for t, i in held_times(rot_times):
                op.Set(_quat(rots[i]), Usd.TimeCode(t))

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
        for t, i in held_times(times):
            coeffs.Set(Vt.Vec3fArray.FromNumpy(np.asarray(spec.sh[times[i]], dtype=np.float32)), Usd.TimeCode(t))
    prim.GetAttribute("usdibl:filter:kind").Set(spec.filter_kind)
    prim.GetAttribute("usdibl:filter:width").Set(int(spec.filter_width))
    prim.GetAttribute("usdibl:source:projection").Set(spec.source_projection)
    prim.GetAttribute("usdibl:source:framePattern").Set(spec.source_pattern)
    prim.GetAttribute("usdibl:source:colorSpace").Set(spec.source_colour_space)
    prim.GetAttribute("usdibl:pixelPolicy:repairedCount").Set(int(spec.repaired_pixels))
    return dome


@dataclass(frozen=True)
class DistantLightSpec:
    """A time-sampled distant light (one compact source tracked across frames).

    One entry per time code (ascending): ``directions`` (F, 3) world unit vectors towards the
    source, ``intensity`` (F,) the irradiance at normal incidence in luminance, ``colour``
    (F, 3) with luminance 1 (intensity x colour: the irradiance per channel), ``angles_deg``
    (F,) the angular diameter.
    """

    times: Sequence[float]
    directions: np.ndarray
    intensity: np.ndarray
    colour: np.ndarray
    angles_deg: np.ndarray
    working_colour_space: str = WORKING_SPACE


def orient_towards(direction: np.ndarray) -> np.ndarray:
    """The rotation (3, 3) that turns +Z onto ``direction`` (a DistantLight shines along its
    local -Z, so it then lights the scene from ``direction``); the shortest such rotation."""
    from scipy.spatial.transform import Rotation

    u = np.asarray(direction, dtype=np.float64)
    u = u / np.linalg.norm(u)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, u)
    s, c = float(np.linalg.norm(axis)), float(z @ u)
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    return Rotation.from_rotvec(axis / s * np.arctan2(s, c)).as_matrix()


def define_distant_light(stage: Usd.Stage, path: str, spec: DistantLightSpec) -> UsdLux.DistantLight:
    """Author a DistantLight whose direction (``xformOp:orient``), intensity, colour and angle
    are held from each time code to the next (:func:`held_times`).

    ``inputs:normalize`` is true, so by the UsdLux convention the intensity x colour is the
    illuminance (irradiance) at normal incidence whatever ``inputs:angle``; the default values
    are the first time code's.

    Raises
    ------
    StageError
        The prim exists, the counts differ, or a value is not finite (or intensity < 0).
    """
    prim_path = validate_prim_path(path)
    if stage.GetPrimAtPath(prim_path):
        raise StageError(f"{prim_path}: a prim already exists there")
    times = [float(t) for t in spec.times]
    dirs = np.asarray(spec.directions, dtype=np.float64).reshape(-1, 3)
    inten = np.asarray(spec.intensity, dtype=np.float64).reshape(-1)
    colour = np.asarray(spec.colour, dtype=np.float64).reshape(-1, 3)
    angles = np.asarray(spec.angles_deg, dtype=np.float64).reshape(-1)
    if not times or not all(len(a) == len(times) for a in (dirs, inten, colour, angles)):
        raise StageError(f"{prim_path}: a distant light needs one direction, intensity, colour and angle per time")
    if not all(np.all(np.isfinite(a)) for a in (dirs, inten, colour, angles)) or np.any(inten < 0):
        raise StageError(f"{prim_path}: distant light values must be finite (intensity >= 0)")
    light = UsdLux.DistantLight.Define(stage, prim_path)
    api = UsdLux.LightAPI(light)
    api.CreateExposureAttr(0.0)
    api.CreateNormalizeAttr(True)
    api.CreateEnableColorTemperatureAttr(False)
    attrs = [(UsdGeom.Xformable(light).AddOrientOp(UsdGeom.XformOp.PrecisionFloat),
              [_quat(orient_towards(d)) for d in dirs]),
             (api.CreateIntensityAttr(), [float(x) for x in inten]),
             (api.CreateColorAttr(), [Gf.Vec3f(*(float(x) for x in c)) for c in colour]),
             (light.CreateAngleAttr(), [float(a) for a in angles])]
    for attr, values in attrs:
        attr.Set(values[0])
        if len(times) > 1:
            for t, i in held_times(times):
                attr.Set(values[i], Usd.TimeCode(t))
    Usd.ColorSpaceAPI.Apply(light.GetPrim()).CreateColorSpaceNameAttr(spec.working_colour_space)
    return light
