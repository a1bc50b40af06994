"""UsdPreviewSurface networks read from USD and evaluated per hit.

Supported nodes: ``UsdPreviewSurface`` (diffuseColor, emissiveColor,
roughness, metallic, useSpecularWorkflow, specularColor, ior),
``UsdUVTexture`` (file, st, wrapS, wrapT, fallback, scale, bias,
sourceColorSpace; outputs rgb/r/g/b/a), ``UsdPrimvarReader_float2`` (the
``st`` set, by ``varname``) and ``UsdTransform2d``.  Anything else falls back
to the input's authored value or the UsdPreviewSurface default and is
reported to the caller.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .bsdf import SurfaceParams
from .textures import ImageTexture, load_image

__all__ = ["ConstInput", "TextureInput", "Material", "default_material", "white_lambert",
           "material_from_usd", "asset_path"]

_LOG = logging.getLogger(__name__)

Note = Callable[[str, str], None]


@dataclass
class ConstInput:
    """A constant shader input."""

    value: np.ndarray

    def eval(self, st: np.ndarray) -> np.ndarray:
        """Broadcast to ``(N, C)``."""
        return np.broadcast_to(self.value, (st.shape[0], self.value.size)).astype(np.float64)


@dataclass
class TextureInput:
    """A shader input driven by a ``UsdUVTexture`` output."""

    texture: ImageTexture | None
    output: str
    scale: np.ndarray
    bias: np.ndarray
    fallback: np.ndarray
    st_transform: tuple[float, np.ndarray, np.ndarray] | None = None
    st_const: np.ndarray | None = None

    def eval(self, st: np.ndarray) -> np.ndarray:
        """Texture value ``(N, C)`` at ``st`` (C = 3 for rgb, else 1)."""
        n = st.shape[0]
        if self.texture is None:
            rgba = np.broadcast_to(self.fallback, (n, 4)).astype(np.float64)
        else:
            if self.st_const is not None:
                st = np.broadcast_to(self.st_const, (n, 2))
            if self.st_transform is not None:
                rot_deg, scale, trans = self.st_transform
                c, s = math.cos(math.radians(rot_deg)), math.sin(math.radians(rot_deg))
                st = st * scale
                st = np.stack([c * st[:, 0] - s * st[:, 1], s * st[:, 0] + c * st[:, 1]],
                              axis=1) + trans
            val = self.texture.lookup(st)
            ch = val.shape[1]
            rgb = val[:, :3] if ch >= 3 else np.repeat(val[:, :1], 3, axis=1)
            if ch == 4:
                a = val[:, 3:4]
            elif ch == 2:
                a = val[:, 1:2]
            else:
                a = np.ones((n, 1))
            rgba = np.concatenate([rgb, a], axis=1) * self.scale + self.bias
        if self.output == "rgb":
            return rgba[:, :3]
        return rgba[:, "rgba".index(self.output)][:, None]


Input = ConstInput | TextureInput


@dataclass
class Material:
    """A UsdPreviewSurface material (or a built-in fallback).

    ``emission_scale`` multiplies ``emissiveColor`` (used for MeshLightAPI
    meshes, whose light intensity/exposure/color tint the glow).
    """

    path: str
    diffuse: Input
    emissive: Input
    roughness: Input
    metallic: Input
    specular: Input
    use_specular_workflow: bool = False
    ior: float = 1.5
    uv_set: str = "st"
    emission_scale: np.ndarray = field(default_factory=lambda: np.ones(3))
    emission_override: np.ndarray | None = None

    @property
    def emits(self) -> bool:
        """Whether the material can emit (non-zero emissive input or override)."""
        if self.emission_override is not None:
            return bool(np.any(self.emission_override != 0.0))
        if isinstance(self.emissive, ConstInput):
            return bool(np.any(self.emissive.value != 0.0)) and bool(
                np.any(self.emission_scale != 0.0))
        return bool(np.any(self.emission_scale != 0.0))

    @property
    def is_diffuse(self) -> bool:
        """True unless the material is (partly or texture-driven) metallic."""
        if self.use_specular_workflow:
            return True
        return isinstance(self.metallic, ConstInput) and float(self.metallic.value[0]) <= 0.0

    def albedo(self, st: np.ndarray) -> np.ndarray:
        """Diffuse albedo ``(N, 3)`` (diffuseColor, after the metallic blend)."""
        kd = np.clip(self.diffuse.eval(st), 0.0, None)
        if not self.use_specular_workflow:
            kd = kd * (1.0 - np.clip(self.metallic.eval(st), 0.0, 1.0))
        return kd

    def params(self, st: np.ndarray) -> SurfaceParams:
        """BSDF parameters at ``(N, 2)`` texture coordinates."""
        n = st.shape[0]
        base = np.clip(self.diffuse.eval(st), 0.0, None)
        rough = np.clip(self.roughness.eval(st)[:, 0], 0.0, 1.0)
        if self.use_specular_workflow:
            kd = base
            f0 = np.clip(self.specular.eval(st), 0.0, 1.0)
        else:
            metal = np.clip(self.metallic.eval(st), 0.0, 1.0)
            r = (1.0 - self.ior) / (1.0 + self.ior)
            f0 = (1.0 - metal) * (r * r) + metal * np.clip(base, 0.0, 1.0)
            kd = base * (1.0 - metal)
        f90 = np.clip(50.0 * (f0 @ np.array([0.2126, 0.7152, 0.0722])), 0.0, 1.0)
        f90 = np.repeat(f90[:, None], 3, axis=1)
        if self.emission_override is not None:
            emission = np.broadcast_to(self.emission_override, (n, 3)).astype(np.float64)
        else:
            emission = self.emissive.eval(st) * self.emission_scale
        return SurfaceParams(kd=kd, f0=f0, f90=f90, alpha=rough * rough, emission=emission)


def _const(*v: float) -> ConstInput:
    return ConstInput(np.array(v, dtype=np.float64))


def default_material(albedo: float = 0.18, path: str = "<default grey>") -> Material:
    """Pure Lambert of the given grey albedo (used when no material is bound)."""
    return Material(path=path, diffuse=_const(albedo, albedo, albedo), emissive=_const(0, 0, 0),
                    roughness=_const(1.0), metallic=_const(0.0), specular=_const(0, 0, 0),
                    use_specular_workflow=True)


def white_lambert() -> Material:
    """Albedo-1 Lambert used as the virtual receiver of :func:`irradiance_at`."""
    return default_material(1.0, path="<white lambert>")


# ---------------------------------------------------------------------------
# USD parsing
# ---------------------------------------------------------------------------

_PREVIEW_DEFAULTS: dict[str, tuple] = {
    "diffuseColor": (0.18, 0.18, 0.18),
    "emissiveColor": (0.0, 0.0, 0.0),
    "roughness": (0.5,),
    "metallic": (0.0,),
    "specularColor": (0.0, 0.0, 0.0),
}


def asset_path(attr, time) -> tuple[str | None, str]:
    """Resolve an asset-valued attribute at ``time`` (held, never interpolated).

    Returns
    -------
    (resolved, display)
        ``resolved`` is the file path or ``None`` if the asset does not
        resolve; ``display`` is the best path to show in messages (anchored to
        the authoring layer when possible).
    """
    from pxr import Sdf

    value = attr.Get(time)
    if value is None:
        return None, ""
    authored = value.path
    if not authored:
        return None, ""
    if value.resolvedPath:
        return value.resolvedPath, value.resolvedPath
    display = authored
    try:
        stack = attr.GetPropertyStack(time)
        if stack:
            display = stack[0].layer.ComputeAbsolutePath(authored)
    except Exception:  # pragma: no cover - best effort message only
        pass
    if os.path.isfile(display):  # e.g. resolver without file anchoring
        return display, display
    if "<UDIM>" in authored:
        return None, display
    return None, display if display else Sdf.AssetPath(authored).path


def _input_source(shader, name: str):
    """(attribute, is_output) producing the value of input ``name``, or (None, False)."""
    from pxr import UsdShade

    inp = shader.GetInput(name)
    if not inp:
        return None, False
    attrs = inp.GetValueProducingAttributes()
    if not attrs:
        return None, False
    attr = attrs[0]
    _, kind = UsdShade.Utils.GetBaseNameAndType(attr.GetName())
    return attr, kind == UsdShade.AttributeType.Output


def _value(shader, name: str, time, default):
    attr, is_output = _input_source(shader, name)
    if attr is None or is_output:
        return default
    v = attr.Get(time)
    return default if v is None else v


def _wrap_mode(token: str, meta: str) -> str:
    if token in ("repeat", "clamp", "mirror", "black"):
        return token
    # useMetadata: the file's wrap metadata, else black
    m = meta.split(",")[0] if meta else ""
    return {"periodic": "repeat", "clamp": "clamp", "mirror": "mirror",
            "black": "black"}.get(m, "black")


def _st_source(tex_shader, time, note: Note) -> tuple[str | None, tuple | None, np.ndarray | None]:
    """(uv_set varname, st_transform, st_const) feeding ``inputs:st`` of a UsdUVTexture."""
    from pxr import UsdShade

    attr, is_output = _input_source(tex_shader, "st")
    if attr is None:
        return None, None, np.zeros(2)
    if not is_output:
        v = attr.Get(time)
        return None, None, np.array(v if v is not None else (0.0, 0.0), dtype=np.float64)
    src = UsdShade.Shader(attr.GetPrim())
    sid = src.GetShaderId() or ""
    transform = None
    if sid == "UsdTransform2d":
        rot = float(_value(src, "rotation", time, 0.0))
        scale = np.array(_value(src, "scale", time, (1.0, 1.0)), dtype=np.float64)
        trans = np.array(_value(src, "translation", time, (0.0, 0.0)), dtype=np.float64)
        transform = (rot, scale, trans)
        attr, is_output = _input_source(src, "in")
        if attr is None or not is_output:
            v = attr.Get(time) if attr is not None else None
            return None, transform, np.array(v if v is not None else (0.0, 0.0))
        src = UsdShade.Shader(attr.GetPrim())
        sid = src.GetShaderId() or ""
    if sid.startswith("UsdPrimvarReader"):
        varname = _value(src, "varname", time, "st")
        return str(varname), transform, None
    note(str(src.GetPath()), f"unsupported st source shader '{sid}', using st=(0,0)")
    return None, transform, np.zeros(2)


def _texture_input(tex_shader, output: str, time, note: Note) -> tuple[TextureInput, str | None]:
    file_attr = tex_shader.GetInput("file")
    resolved, display = (None, "")
    if file_attr:
        resolved, display = asset_path(file_attr.GetAttr(), time)
    fallback = np.array(_value(tex_shader, "fallback", time, (0.0, 0.0, 0.0, 1.0)),
                        dtype=np.float64)
    scale = np.array(_value(tex_shader, "scale", time, (1.0, 1.0, 1.0, 1.0)), dtype=np.float64)
    bias = np.array(_value(tex_shader, "bias", time, (0.0, 0.0, 0.0, 0.0)), dtype=np.float64)
    color_space = str(_value(tex_shader, "sourceColorSpace", time, "auto"))
    uv_set, transform, st_const = _st_source(tex_shader, time, note)
    texture = None
    if resolved is None:
        if display:
            _LOG.warning("texture file not found: %s (shader %s)", display, tex_shader.GetPath())
            note(str(tex_shader.GetPath()), f"missing texture file {display}; using fallback")
    else:
        loaded = load_image(resolved, color_space if color_space in ("raw", "sRGB") else "auto")
        if loaded is None:
            note(str(tex_shader.GetPath()), f"unreadable texture file {resolved}; using fallback")
        else:
            img, info = loaded
            wrap_s = _wrap_mode(str(_value(tex_shader, "wrapS", time, "useMetadata")),
                                info["wrapmodes"])
            meta_t = info["wrapmodes"].split(",")[-1] if info["wrapmodes"] else ""
            wrap_t = _wrap_mode(str(_value(tex_shader, "wrapT", time, "useMetadata")), meta_t)
            texture = ImageTexture(img, wrap_s, wrap_t)
    if output not in ("rgb", "r", "g", "b", "a"):
        note(str(tex_shader.GetPath()), f"unsupported UsdUVTexture output '{output}', using rgb")
        output = "rgb"
    return TextureInput(texture=texture, output=output, scale=scale, bias=bias,
                        fallback=fallback, st_transform=transform, st_const=st_const), uv_set


def _read_input(shader, name: str, time, note: Note, channels: int
                ) -> tuple[Input, str | None]:
    from pxr import UsdShade

    default = _PREVIEW_DEFAULTS[name]
    attr, is_output = _input_source(shader, name)
    if attr is None:
        return ConstInput(np.array(default, dtype=np.float64)), None
    if not is_output:
        v = attr.Get(time)
        if v is None:
            v = default
        arr = np.atleast_1d(np.array(v, dtype=np.float64))
        if arr.size != channels:
            arr = np.resize(arr, channels)
        return ConstInput(arr), None
    src = UsdShade.Shader(attr.GetPrim())
    sid = src.GetShaderId() or ""
    out_name = UsdShade.Utils.GetBaseNameAndType(attr.GetName())[0]
    if sid == "UsdUVTexture":
        tin, uv = _texture_input(src, out_name, time, note)
        if channels == 1 and tin.output == "rgb":
            tin.output = "r"
        return tin, uv
    note(str(src.GetPath()), f"unsupported shader '{sid}' driving {name}; using default")
    return ConstInput(np.array(default, dtype=np.float64)), None


def material_from_usd(usd_material, time, note: Note) -> Material:
    """Build a :class:`Material` from a bound ``UsdShade.Material``.

    Non-UsdPreviewSurface surfaces become the default grey Lambert (noted).
    """

    path = str(usd_material.GetPath())
    shader, _, _ = usd_material.ComputeSurfaceSource()
    if not shader or (shader.GetShaderId() or "") != "UsdPreviewSurface":
        sid = shader.GetShaderId() if shader else None
        note(path, f"no UsdPreviewSurface surface (found {sid!r}); using grey 0.18 Lambert")
        return default_material(path=path)
    uv_sets: list[str] = []
    inputs: dict[str, Input] = {}
    for name, ch in (("diffuseColor", 3), ("emissiveColor", 3), ("roughness", 1),
                     ("metallic", 1), ("specularColor", 3)):
        inp, uv = _read_input(shader, name, time, note, ch)
        inputs[name] = inp
        if uv:
            uv_sets.append(uv)
    use_spec = bool(_value(shader, "useSpecularWorkflow", time, 0))
    ior = float(_value(shader, "ior", time, 1.5))
    if len(set(uv_sets)) > 1:
        note(path, f"several st sets {sorted(set(uv_sets))}; using {uv_sets[0]!r} for all")
    return Material(path=path, diffuse=inputs["diffuseColor"], emissive=inputs["emissiveColor"],
                    roughness=inputs["roughness"], metallic=inputs["metallic"],
                    specular=inputs["specularColor"], use_specular_workflow=use_spec, ior=ior,
                    uv_set=uv_sets[0] if uv_sets else "st")

