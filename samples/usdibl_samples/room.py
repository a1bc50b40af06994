"""A procedural room with exactly known, view-independent radiance: the ground truth.

Every opaque surface is a rectangle carrying a baked float32 radiance texture (linear Rec.709,
nits); the texture IS the outgoing radiance in every direction (no interreflection is
simulated). Area lights are one-sided rectangles of constant radiance that hang
:data:`LIGHT_OFFSET_M` below the ceiling. A window is a hole in a wall through which rays leave
the room and see the far field, a real HDR lat-long panorama looked up by direction.

:meth:`Room.radiance` is the radiance oracle. It evaluates the *same* baked textures that
``truth.usda`` references, with the same convention (UsdPreviewSurface st, (0, 0) = bottom-left
of the image, bilinear with clamp-to-edge, texel centres at (i + 0.5) / W), so a USD renderer
and the oracle share one truth.

Conventions (usdibl method notes, section 2): world +Y up, metres. A surface rectangle has an
``origin`` corner (st = (0, 0)) and edge vectors ``u`` (to st = (1, 0)) and ``v`` (to
st = (0, 1)); its normal u x v points to the side it is seen from (into the room for walls,
out of the box for box faces). Vertical surfaces have v = +Y, so textures stand upright.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from usdibl.probe.latlong import world_to_latlong

from .imageio import read_exr

__all__ = [
    "Rect",
    "Surface",
    "AreaLight",
    "Window",
    "FarField",
    "Box",
    "Hit",
    "Room",
    "HIT_SURFACE",
    "HIT_LIGHT",
    "HIT_WINDOW",
    "HIT_MISS",
    "LIGHT_OFFSET_M",
    "default_far_field_path",
    "load_far_field",
    "evaluate_pattern",
    "bake_texture",
    "sample_texture",
    "sample_latlong",
    "box_surfaces",
    "default_room",
    "move_box",
    "set_light",
]

HIT_MISS = -1  #: the ray hit nothing (only possible from outside the room); shaded by the far field
HIT_SURFACE = 0  #: an opaque textured surface
HIT_LIGHT = 1  #: the emitting side of an area light that is on
HIT_WINDOW = 2  #: the ray left the room through a window; shaded by the far field

#: Area lights hang this far below (in front of) their ceiling so that no renderer z-fights.
LIGHT_OFFSET_M = 0.002

_EPS_ST = 1e-9  # rectangles are closed sets up to this (in st units): no gaps at shared edges
_EPS_T = 1e-9  # minimum hit distance (m)
_CHUNK = 1 << 14  # rays per vectorised intersection block (fits in cache)
_SHADE_CHUNK = 1 << 18  # rays per trace + shade pass


def _vec(a: ArrayLike) -> NDArray[np.float64]:
    out = np.asarray(a, dtype=np.float64).reshape(3) + 0.0  # + 0.0 turns -0.0 into 0.0
    out.setflags(write=False)
    return out


def _dots(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """(N, M) dot products of rows of a (N, 3) and b (M, 3), without BLAS.

    Written out so that the result is bit-identical whatever the BLAS threading (and fast on
    a busy machine, where a threaded BLAS for 3-long inner products is not).
    """
    return a[:, 0:1] * b[:, 0] + a[:, 1:2] * b[:, 1] + a[:, 2:3] * b[:, 2]


# --------------------------------------------------------------------------------------------
# geometry records


@dataclass(frozen=True, eq=False)
class Rect:
    """A parallelogram (here always a rectangle): ``origin + s u + t v`` for s, t in [0, 1]."""

    origin: NDArray[np.float64]
    u: NDArray[np.float64]
    v: NDArray[np.float64]

    def __post_init__(self) -> None:
        object.__setattr__(self, "origin", _vec(self.origin))
        object.__setattr__(self, "u", _vec(self.u))
        object.__setattr__(self, "v", _vec(self.v))
        if abs(float(self.u @ self.v)) > 1e-9 * self.width * self.height:
            raise ValueError("Rect edges u and v must be orthogonal")

    @property
    def width(self) -> float:
        """Length of ``u`` (m)."""
        return float(np.linalg.norm(self.u))

    @property
    def height(self) -> float:
        """Length of ``v`` (m)."""
        return float(np.linalg.norm(self.v))

    @property
    def normal(self) -> NDArray[np.float64]:
        """Unit normal u x v / |u x v|."""
        n = np.cross(self.u, self.v)
        return n / np.linalg.norm(n) + 0.0  # + 0.0: no -0.0 in the truth files

    @property
    def centre(self) -> NDArray[np.float64]:
        return self.origin + 0.5 * (self.u + self.v)

    @property
    def corners(self) -> NDArray[np.float64]:
        """(4, 3) corners at st = (0, 0), (1, 0), (1, 1), (0, 1)."""
        o, u, v = self.origin, self.u, self.v
        return np.stack([o, o + u, o + u + v, o + v])

    def point(self, s: ArrayLike, t: ArrayLike) -> NDArray[np.float64]:
        """World points (..., 3) at st coordinates."""
        s = np.asarray(s, dtype=np.float64)[..., None]
        t = np.asarray(t, dtype=np.float64)[..., None]
        return self.origin + s * self.u + t * self.v

    def translated(self, offset: ArrayLike) -> "Rect":
        return Rect(self.origin + _vec(offset), self.u, self.v)

    def as_dict(self) -> dict[str, Any]:
        return {
            "origin": self.origin.tolist(),
            "u": self.u.tolist(),
            "v": self.v.tolist(),
            "corners": self.corners.tolist(),
            "normal": self.normal.tolist(),
            "centre": self.centre.tolist(),
            "width_m": self.width,
            "height_m": self.height,
        }


@dataclass(frozen=True, eq=False)
class Surface:
    """An opaque rectangle with a baked radiance texture (H, W, 3) float32, st convention.

    ``holes`` are open st rectangles ``(s0, s1, t0, t1)`` cut out of the surface (windows).
    ``group`` names the object it belongs to ("room" for walls, else the box name).
    """

    name: str
    rect: Rect
    texture: NDArray[np.float32]
    pattern: Mapping[str, Any]
    group: str = "room"
    holes: tuple[tuple[float, float, float, float], ...] = ()

    def __post_init__(self) -> None:
        tex = np.ascontiguousarray(np.asarray(self.texture, dtype=np.float32))
        if tex.ndim != 3 or tex.shape[2] != 3:
            raise ValueError(f"surface {self.name}: texture must be (H, W, 3), got {tex.shape}")
        tex.setflags(write=False)
        object.__setattr__(self, "texture", tex)


@dataclass(frozen=True, eq=False)
class AreaLight:
    """A one-sided rectangular light in UsdLux RectLight terms.

    Centred at ``centre``; ``x_axis`` (unit) spans ``width``, ``y_axis`` (unit) spans ``height``;
    it emits along ``-(x_axis x y_axis)`` (the local -Z), with constant ``radiance`` (nits, RGB).
    A light that is off is transparent (a UsdLux light that is invisible), not a black panel.
    """

    name: str
    centre: NDArray[np.float64]
    x_axis: NDArray[np.float64]
    y_axis: NDArray[np.float64]
    width: float
    height: float
    radiance: NDArray[np.float32]
    on: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "centre", _vec(self.centre))
        x, y = _vec(self.x_axis), _vec(self.y_axis)
        if abs(np.linalg.norm(x) - 1) > 1e-12 or abs(np.linalg.norm(y) - 1) > 1e-12 or abs(x @ y) > 1e-12:
            raise ValueError(f"light {self.name}: x_axis and y_axis must be orthonormal")
        object.__setattr__(self, "x_axis", x)
        object.__setattr__(self, "y_axis", y)
        rad = np.asarray(self.radiance, dtype=np.float32).reshape(3).copy()
        rad.setflags(write=False)
        object.__setattr__(self, "radiance", rad)

    @property
    def emission_direction(self) -> NDArray[np.float64]:
        """Unit direction the light emits into (its local -Z)."""
        return -np.cross(self.x_axis, self.y_axis)

    @property
    def rect(self) -> Rect:
        """The light's rectangle; st (0, 0) is its (-X, -Y) corner."""
        u, v = self.x_axis * self.width, self.y_axis * self.height
        return Rect(self.centre - 0.5 * (u + v), u, v)

    @property
    def world_from_light(self) -> NDArray[np.float64]:
        """4x4 matrix acting on column vectors: columns local X, Y, Z and the centre."""
        m = np.eye(4)
        m[:3, 0] = self.x_axis
        m[:3, 1] = self.y_axis
        m[:3, 2] = np.cross(self.x_axis, self.y_axis)
        m[:3, 3] = self.centre
        return m

    def texture(self, size: int = 4) -> NDArray[np.float32]:
        """The constant radiance texture (size, size, 3) float32 written for USD."""
        return np.broadcast_to(self.radiance, (size, size, 3)).astype(np.float32)


@dataclass(frozen=True, eq=False)
class Window:
    """An opening in surface ``surface``; ``rect`` is the opening in world space."""

    name: str
    surface: str
    rect: Rect


@dataclass(frozen=True, eq=False)
class FarField:
    """The far field: a lat-long panorama (H, W, 3) float32, OpenEXR / DomeLight orientation."""

    image: NDArray[np.float32]
    source: Path

    def __post_init__(self) -> None:
        img = np.ascontiguousarray(np.asarray(self.image, dtype=np.float32))
        if img.ndim != 3 or img.shape[2] != 3 or img.shape[1] != 2 * img.shape[0]:
            raise ValueError(f"far field must be a 2:1 (H, W, 3) lat-long, got {img.shape}")
        img.setflags(write=False)
        object.__setattr__(self, "image", img)
        object.__setattr__(self, "source", Path(self.source))


@dataclass(frozen=True, eq=False)
class Box:
    """An axis-aligned box (m); its faces are the surfaces of group ``name``."""

    name: str
    lo: NDArray[np.float64]
    hi: NDArray[np.float64]

    def __post_init__(self) -> None:
        object.__setattr__(self, "lo", _vec(self.lo))
        object.__setattr__(self, "hi", _vec(self.hi))
        if not np.all(self.hi > self.lo):
            raise ValueError(f"box {self.name}: hi must exceed lo on every axis")

    @property
    def centre(self) -> NDArray[np.float64]:
        return 0.5 * (self.lo + self.hi)


@dataclass(frozen=True, eq=False)
class Hit:
    """First hits of a batch of rays (all arrays of length N).

    ``kind`` is one of HIT_SURFACE, HIT_LIGHT, HIT_WINDOW, HIT_MISS; ``index`` indexes
    ``room.surfaces``, ``room.lights`` or ``room.windows`` by kind (-1 on a miss); ``s``, ``t``
    are the st coordinates on the hit rectangle; ``distance`` is inf on a miss.
    """

    kind: NDArray[np.int8]
    index: NDArray[np.int32]
    distance: NDArray[np.float64]
    s: NDArray[np.float64]
    t: NDArray[np.float64]


# --------------------------------------------------------------------------------------------
# textures and patterns


def evaluate_pattern(pattern: Mapping[str, Any], x_m: ArrayLike, y_m: ArrayLike, width_m: float,
                     height_m: float) -> NDArray[np.float64]:
    """Radiance (..., 3) of a procedural pattern at surface coordinates in metres.

    Parameters
    ----------
    pattern : mapping
        ``type`` is ``"checker"`` (soft checker, ``period_m``, ``sharpness``), ``"stripes"``
        (``period_m``, ``sharpness``, ``angle_deg`` from the s axis) or ``"gradient"``
        (``axis`` "s" or "t"); colours ``rgb0`` and ``rgb1`` are blended by the pattern weight
        w in [0, 1]. An optional ``detail`` = {period_m, amplitude, sharpness} multiplies by
        1 + amplitude tanh(sharpness sin(2 pi x / p) sin(2 pi y / p)) (fine texture for
        feature matching); an optional ``shade`` = [g0, g1] multiplies by
        g0 + (g1 - g0) y / height.
    x_m, y_m : array_like
        Distances along the surface's u and v edges from its origin (m).
    width_m, height_m : float
        The surface's extent (m).
    """
    x = np.asarray(x_m, dtype=np.float64)
    y = np.asarray(y_m, dtype=np.float64)
    kind = pattern["type"]
    if kind == "checker":
        p, k = float(pattern["period_m"]), float(pattern.get("sharpness", 4.0))
        w = 0.5 * (1.0 + np.tanh(k * np.sin(2 * np.pi * x / p) * np.sin(2 * np.pi * y / p)))
    elif kind == "stripes":
        p, k = float(pattern["period_m"]), float(pattern.get("sharpness", 4.0))
        a = np.deg2rad(float(pattern.get("angle_deg", 0.0)))
        w = 0.5 * (1.0 + np.tanh(k * np.sin(2 * np.pi * (x * np.cos(a) + y * np.sin(a)) / p)))
    elif kind == "gradient":
        w = x / width_m if pattern.get("axis", "t") == "s" else y / height_m
    else:
        raise ValueError(f"unknown pattern type {kind!r}")
    c0 = np.asarray(pattern["rgb0"], dtype=np.float64)
    c1 = np.asarray(pattern["rgb1"], dtype=np.float64)
    out = c0 + (c1 - c0) * w[..., None]
    if "detail" in pattern:  # fine soft-checker texture for feature matching
        dp, da = float(pattern["detail"]["period_m"]), float(pattern["detail"]["amplitude"])
        dk = float(pattern["detail"].get("sharpness", 3.0))
        dw = np.tanh(dk * np.sin(2 * np.pi * x / dp) * np.sin(2 * np.pi * y / dp))
        out = out * (1.0 + da * dw)[..., None]
    if "shade" in pattern:
        g0, g1 = (float(g) for g in pattern["shade"])
        out = out * (g0 + (g1 - g0) * (y / height_m))[..., None]
    return out


def bake_texture(pattern: Mapping[str, Any], width_m: float, height_m: float,
                 texels_per_m: float) -> NDArray[np.float32]:
    """Bake a pattern into an (H, W, 3) float32 texture, UsdPreviewSurface st orientation.

    Texel (col i, row j) has its centre at s = (i + 0.5) / W, t = 1 - (j + 0.5) / H
    (row 0 is the top of the image, st (0, 0) its bottom-left corner).
    """
    w = max(2, int(round(width_m * texels_per_m)))
    h = max(2, int(round(height_m * texels_per_m)))
    s = (np.arange(w) + 0.5) / w
    t = 1.0 - (np.arange(h) + 0.5) / h
    ss, tt = np.meshgrid(s, t)
    return evaluate_pattern(pattern, ss * width_m, tt * height_m, width_m, height_m).astype(np.float32)


def sample_texture(texture: NDArray, s: ArrayLike, t: ArrayLike) -> NDArray[np.float64]:
    """Bilinear, clamp-to-edge lookup (..., C) of an (H, W, C) texture at st (float64).

    The UsdPreviewSurface / OpenGL convention: st (0, 0) is the bottom-left corner of the
    image, texel centres at ((i + 0.5) / W, 1 - (j + 0.5) / H).
    """
    tex = np.asarray(texture)
    h, w = tex.shape[:2]
    x = np.clip(np.asarray(s, dtype=np.float64) * w - 0.5, 0.0, w - 1.0)
    y = np.clip((1.0 - np.asarray(t, dtype=np.float64)) * h - 0.5, 0.0, h - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.intp), w - 1)
    y0 = np.minimum(np.floor(y).astype(np.intp), h - 1)
    fx = (x - x0)[..., None]
    fy = (y - y0)[..., None]
    x1 = np.minimum(x0 + 1, w - 1)
    y1 = np.minimum(y0 + 1, h - 1)
    top = tex[y0, x0].astype(np.float64) * (1 - fx) + tex[y0, x1] * fx
    bot = tex[y1, x0].astype(np.float64) * (1 - fx) + tex[y1, x1] * fx
    return top * (1 - fy) + bot * fy


def sample_latlong(image: NDArray, dirs: ArrayLike) -> NDArray[np.float64]:
    """Bilinear lookup (..., C) of a lat-long image by direction; wraps in u, clamps in v.

    Uses :func:`usdibl.probe.latlong.world_to_latlong`; pixel (i, j) has its centre at
    u = (i + 0.5) / W, v = (j + 0.5) / H.
    """
    img = np.asarray(image)
    h, w = img.shape[:2]
    u, v = world_to_latlong(np.asarray(dirs, dtype=np.float64))
    x = u * w - 0.5
    y = np.clip(v * h - 0.5, 0.0, h - 1.0)
    x0f = np.floor(x)
    fx = (x - x0f)[..., None]
    x0 = np.mod(x0f.astype(np.intp), w)
    x1 = np.mod(x0 + 1, w)
    y0 = np.minimum(np.floor(y).astype(np.intp), h - 1)
    y1 = np.minimum(y0 + 1, h - 1)
    fy = (y - y0)[..., None]
    top = img[y0, x0].astype(np.float64) * (1 - fx) + img[y0, x1] * fx
    bot = img[y1, x0].astype(np.float64) * (1 - fx) + img[y1, x1] * fx
    return top * (1 - fy) + bot * fy


# --------------------------------------------------------------------------------------------
# the room


@dataclass(frozen=True, eq=False)
class Room:
    """The scene: bounds, opaque surfaces, area lights, windows, boxes and the far field.

    Immutable; :func:`move_box` and :func:`set_light` return modified copies.
    """

    bounds_min: NDArray[np.float64]
    bounds_max: NDArray[np.float64]
    surfaces: tuple[Surface, ...]
    lights: tuple[AreaLight, ...]
    windows: tuple[Window, ...]
    boxes: tuple[Box, ...]
    far_field: FarField
    texels_per_m: float
    _packed: Any = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "bounds_min", _vec(self.bounds_min))
        object.__setattr__(self, "bounds_max", _vec(self.bounds_max))
        object.__setattr__(self, "surfaces", tuple(self.surfaces))
        object.__setattr__(self, "lights", tuple(self.lights))
        object.__setattr__(self, "windows", tuple(self.windows))
        object.__setattr__(self, "boxes", tuple(self.boxes))
        names = [s.name for s in self.surfaces] + [l.name for l in self.lights] + [w.name for w in self.windows]
        if len(set(names)) != len(names):
            raise ValueError("surface, light and window names must be unique")
        object.__setattr__(self, "_packed", self._pack())

    # -- packing: every candidate rectangle as rows of arrays ---------------------------------
    def _pack(self) -> dict[str, NDArray]:
        rects: list[Rect] = []
        kinds: list[int] = []
        index: list[int] = []
        one_sided: list[bool] = []
        normals: list[NDArray] = []
        holes: list[tuple[int, float, float, float, float]] = []
        for i, srf in enumerate(self.surfaces):
            for hole in srf.holes:
                holes.append((len(rects), *hole))
            rects.append(srf.rect)
            kinds.append(HIT_SURFACE)
            index.append(i)
            one_sided.append(False)
            normals.append(srf.rect.normal)
        for i, light in enumerate(self.lights):
            if not light.on:
                continue
            rects.append(light.rect)
            kinds.append(HIT_LIGHT)
            index.append(i)
            one_sided.append(True)
            normals.append(light.emission_direction)  # seen by rays travelling against it
        for i, win in enumerate(self.windows):
            rects.append(win.rect)
            kinds.append(HIT_WINDOW)
            index.append(i)
            one_sided.append(False)
            normals.append(win.rect.normal)
        p0 = np.array([r.origin for r in rects])
        uu = np.array([r.u / (r.u @ r.u) for r in rects])
        vv = np.array([r.v / (r.v @ r.v) for r in rects])
        nn = np.array(normals)
        return {
            "p0": p0,
            "uu": uu,
            "vv": vv,
            "nn": nn,
            "p0n": np.einsum("ij,ij->i", p0, nn),
            "p0u": np.einsum("ij,ij->i", p0, uu),
            "p0v": np.einsum("ij,ij->i", p0, vv),
            "kind": np.array(kinds, dtype=np.int8),
            "index": np.array(index, dtype=np.int32),
            "one_sided": np.array(one_sided, dtype=bool),
            "holes": np.array(holes, dtype=np.float64).reshape(-1, 5),
        }

    # -- queries -----------------------------------------------------------------------------
    def trace(self, origins: ArrayLike, dirs: ArrayLike) -> Hit:
        """First hit of every ray (origins (N, 3), directions (N, 3), need not be unit).

        Exact in float64: every rectangle is intersected analytically, the nearest kept.
        Rectangles are closed (edges shared by two walls are hit by both, never by neither);
        holes are open.
        """
        o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
        if o.shape[0] == 1 and d.shape[0] > 1:
            o = np.broadcast_to(o, d.shape)
        if o.shape != d.shape:
            raise ValueError(f"origins {o.shape} and dirs {d.shape} must match")
        n = o.shape[0]
        kind = np.full(n, HIT_MISS, np.int8)
        index = np.full(n, -1, np.int32)
        dist = np.full(n, np.inf)
        s_out = np.zeros(n)
        t_out = np.zeros(n)
        pk = self._packed
        for a in range(0, n, _CHUNK):
            b = min(n, a + _CHUNK)
            k, i, tt, ss, vv = self._trace_block(o[a:b], d[a:b], pk)
            kind[a:b], index[a:b], dist[a:b], s_out[a:b], t_out[a:b] = k, i, tt, ss, vv
        return Hit(kind=kind, index=index, distance=dist, s=s_out, t=t_out)

    @staticmethod
    def _trace_block(o: NDArray, d: NDArray, pk: Mapping[str, NDArray]):
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            dn = _dots(d, pk["nn"])
            t = (pk["p0n"] - _dots(o, pk["nn"])) / dn
            sa = (_dots(o, pk["uu"]) - pk["p0u"]) + t * _dots(d, pk["uu"])
            tb = (_dots(o, pk["vv"]) - pk["p0v"]) + t * _dots(d, pk["vv"])
            ok = (t > _EPS_T) & (sa >= -_EPS_ST) & (sa <= 1 + _EPS_ST) & (tb >= -_EPS_ST) & (tb <= 1 + _EPS_ST)
            ok &= ~pk["one_sided"] | (dn < 0)
            for m, s0, s1, t0, t1 in pk["holes"]:
                m = int(m)
                ok[:, m] &= ~((sa[:, m] > s0) & (sa[:, m] < s1) & (tb[:, m] > t0) & (tb[:, m] < t1))
            t = np.where(ok, t, np.inf)
        j = np.argmin(t, axis=1)
        rows = np.arange(t.shape[0])
        tmin = t[rows, j]
        hit = np.isfinite(tmin)
        kind = np.where(hit, pk["kind"][j], HIT_MISS).astype(np.int8)
        index = np.where(hit, pk["index"][j], -1).astype(np.int32)
        return kind, index, tmin, np.where(hit, sa[rows, j], 0.0), np.where(hit, tb[rows, j], 0.0)

    def shade(self, hit: Hit, dirs: ArrayLike) -> NDArray[np.float64]:
        """Radiance (N, 3) float64 for the hits of rays with directions ``dirs``."""
        d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
        out = np.zeros((d.shape[0], 3))
        for i, srf in enumerate(self.surfaces):
            sel = np.flatnonzero((hit.kind == HIT_SURFACE) & (hit.index == i))
            if sel.size:
                out[sel] = sample_texture(srf.texture, hit.s[sel], hit.t[sel])
        for i, light in enumerate(self.lights):
            sel = (hit.kind == HIT_LIGHT) & (hit.index == i)
            out[sel] = light.radiance
        far = np.flatnonzero((hit.kind == HIT_WINDOW) | (hit.kind == HIT_MISS))
        if far.size:
            out[far] = sample_latlong(self.far_field.image, d[far])
        return out

    def radiance(self, origins: ArrayLike, dirs: ArrayLike) -> NDArray[np.float32]:
        """Radiance (N, 3) float32 (nits, linear Rec.709) arriving along rays from inside.

        The value at the first hit: a surface's baked texture (bilinear, st convention), a
        light's constant radiance, or, through a window, the far field by direction
        (bilinear). Rays that hit nothing (possible only from outside the room) also see the
        far field, as in a renderer with a dome.
        """
        o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
        out = np.empty((d.shape[0], 3), np.float32)
        if o.shape[0] == 1 and d.shape[0] > 1:
            o = np.broadcast_to(o, d.shape)
        for a in range(0, d.shape[0], _SHADE_CHUNK):
            b = min(d.shape[0], a + _SHADE_CHUNK)
            out[a:b] = self.shade(self.trace(o[a:b], d[a:b]), d[a:b])
        return out

    def contains(self, points: ArrayLike, clearance: float = 0.0) -> NDArray[np.bool_]:
        """True where a point is inside the room, outside every box, by at least ``clearance``."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        ok = np.all((p >= self.bounds_min + clearance) & (p <= self.bounds_max - clearance), axis=1)
        for box in self.boxes:
            ok &= ~np.all((p > box.lo - clearance) & (p < box.hi + clearance), axis=1)
        return ok

    def surface(self, name: str) -> Surface:
        """The surface called ``name``."""
        for s in self.surfaces:
            if s.name == name:
                return s
        raise KeyError(name)

    def light(self, name: str) -> AreaLight:
        """The light called ``name``."""
        for light in self.lights:
            if light.name == name:
                return light
        raise KeyError(name)

    def box(self, name: str) -> Box:
        """The box called ``name``."""
        for b in self.boxes:
            if b.name == name:
                return b
        raise KeyError(name)


# --------------------------------------------------------------------------------------------
# construction

_X, _Y, _Z = np.eye(3)


def _axis_rect(normal: ArrayLike, plane: float, lo: ArrayLike, hi: ArrayLike) -> Rect:
    """An axis-aligned rectangle with unit ``normal`` (u x v) on the plane coordinate ``plane``.

    Vertical: v = +Y and u = Y x n. Horizontal: u = +X, v = -Z (facing +Y) or +Z (facing -Y).
    The rectangle spans the box [lo, hi] on the two other axes.
    """
    n = np.asarray(normal, dtype=np.float64)
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    axis = int(np.argmax(np.abs(n)))
    if axis == 1:
        eu, ev = _X.copy(), (-_Z if n[1] > 0 else _Z).copy()
    else:
        ev = _Y.copy()
        eu = np.cross(ev, n)
    origin = np.where(eu + ev > 0, lo, hi)  # the corner at the minimum of u and v
    origin[axis] = plane
    ext = hi - lo
    return Rect(origin, eu * float(np.abs(eu) @ ext), ev * float(np.abs(ev) @ ext))


def _surface(name: str, rect: Rect, pattern: Mapping[str, Any], texels_per_m: float, group: str = "room",
             holes: tuple[tuple[float, float, float, float], ...] = ()) -> Surface:
    tex = bake_texture(pattern, rect.width, rect.height, texels_per_m)
    return Surface(name=name, rect=rect, texture=tex, pattern=dict(pattern), group=group, holes=holes)


_FACES = {  # name suffix -> outward normal
    "top": (0, 1, 0), "bottom": (0, -1, 0),
    "xpos": (1, 0, 0), "xneg": (-1, 0, 0), "zpos": (0, 0, 1), "zneg": (0, 0, -1),
}


def box_surfaces(name: str, lo: ArrayLike, hi: ArrayLike, patterns: Mapping[str, Mapping[str, Any]],
                 texels_per_m: float, bottom: bool = False) -> tuple[Surface, ...]:
    """The faces of an axis-aligned box as surfaces with outward normals.

    ``patterns`` maps "top", "side" (the four vertical faces, unless a face's own name
    "xpos", "xneg", "zpos", "zneg" is given) and "bottom" to pattern descriptions.
    """
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    out = []
    for face, normal in _FACES.items():
        if face == "bottom" and not bottom:
            continue
        n = np.asarray(normal, dtype=np.float64)
        axis = int(np.argmax(np.abs(n)))
        plane = hi[axis] if n[axis] > 0 else lo[axis]
        pattern = patterns.get(face) or patterns.get("side" if axis != 1 else face) or patterns["side"]
        out.append(_surface(f"{name}_{face}", _axis_rect(n, plane, lo, hi), pattern, texels_per_m, group=name))
    return tuple(out)


def default_far_field_path() -> Path:
    """The bundled panorama, ``samples/usdibl_samples/data/courtyard.exr`` (CC0, Poly Haven)."""
    return Path(__file__).resolve().parent / "data" / "courtyard.exr"


def load_far_field(path: str | Path | None = None) -> FarField:
    """Read a 2:1 lat-long EXR as the far field (values as stored, tiny negatives included)."""
    path = Path(path) if path is not None else default_far_field_path()
    if not path.is_file():
        raise FileNotFoundError(f"far-field panorama not found: {path}")
    img = read_exr(path)[:, :, :3]
    return FarField(image=img, source=path)


#: default surface patterns (radiance in nits, linear Rec.709). Band-limited for the default
#: bake (64 texels/m): sharpness / period <= ~4.5 per metre, fine detail at low amplitude, so the
#: baked textures follow the analytic patterns closely (see samples/README.md for the numbers).
DEFAULT_PATTERNS: dict[str, dict[str, Any]] = {
    "floor": {"type": "checker", "period_m": 1.0, "sharpness": 3.0,
              "rgb0": [0.08, 0.065, 0.05], "rgb1": [0.42, 0.36, 0.28],
              "detail": {"period_m": 0.2, "amplitude": 0.08, "sharpness": 1.0}},
    "ceiling": {"type": "gradient", "axis": "s", "rgb0": [0.55, 0.55, 0.52], "rgb1": [0.8, 0.78, 0.74],
                "detail": {"period_m": 0.37, "amplitude": 0.06, "sharpness": 1.0}},
    "wall_xneg": {"type": "stripes", "period_m": 0.6, "sharpness": 2.5, "angle_deg": 35.0,
                  "rgb0": [0.12, 0.3, 0.12], "rgb1": [0.45, 0.7, 0.4], "shade": [0.8, 1.2],
                  "detail": {"period_m": 0.2, "amplitude": 0.08, "sharpness": 1.0}},
    "wall_xpos": {"type": "gradient", "axis": "t", "rgb0": [0.35, 0.35, 0.38], "rgb1": [0.75, 0.74, 0.72],
                  "detail": {"period_m": 0.25, "amplitude": 0.12, "sharpness": 1.0}},
    "wall_zneg": {"type": "stripes", "period_m": 0.8, "sharpness": 3.5, "angle_deg": 0.0,
                  "rgb0": [0.3, 0.1, 0.07], "rgb1": [0.95, 0.62, 0.4], "shade": [0.9, 1.1],
                  "detail": {"period_m": 0.18, "amplitude": 0.08, "sharpness": 1.0}},
    "wall_zpos": {"type": "checker", "period_m": 1.5, "sharpness": 5.0,
                  "rgb0": [0.1, 0.14, 0.35], "rgb1": [0.5, 0.6, 1.0],
                  "detail": {"period_m": 0.2, "amplitude": 0.1, "sharpness": 1.0}},
    "table_top": {"type": "checker", "period_m": 0.4, "sharpness": 1.5,
                  "rgb0": [0.35, 0.2, 0.08], "rgb1": [1.4, 0.9, 0.5]},
    "table_side": {"type": "stripes", "period_m": 0.25, "sharpness": 1.0, "angle_deg": 90.0,
                   "rgb0": [0.15, 0.08, 0.05], "rgb1": [0.5, 0.3, 0.15]},
    "cabinet_top": {"type": "gradient", "axis": "s", "rgb0": [0.9, 0.9, 0.9], "rgb1": [1.6, 1.6, 1.5],
                    "detail": {"period_m": 0.2, "amplitude": 0.1, "sharpness": 1.0}},
    "cabinet_side": {"type": "stripes", "period_m": 0.3, "sharpness": 1.2, "angle_deg": 0.0,
                     "rgb0": [0.08, 0.08, 0.09], "rgb1": [0.3, 0.32, 0.36]},
    "occluder": {"type": "checker", "period_m": 0.25, "sharpness": 1.0,
                 "rgb0": [0.6, 0.12, 0.1], "rgb1": [2.0, 1.9, 1.8]},
}


def default_room(
    *,
    size: Sequence[float] = (6.0, 3.0, 5.0),
    texels_per_m: float = 64.0,
    far_field: str | Path | FarField | None = None,
    light_radiance: Sequence[Sequence[float]] = ((1500.0, 1450.0, 1300.0), (480.0, 500.0, 540.0)),
    occluder: bool = False,
    occluder_centre: Sequence[float] = (0.0, 1.1, 1.7),
    occluder_size: float = 0.5,
) -> Room:
    """The default procedural room.

    A ``size`` = (6, 3, 5) m room (x in [-3, 3], y in [0, 3], z in [-2.5, 2.5]) with six
    textured walls, a table and a cabinet (boxes on the floor), two ceiling lights ("key",
    0.6 x 0.6 m, and "strip", 1.2 x 0.3 m) hanging :data:`LIGHT_OFFSET_M` below the ceiling,
    and a 1.5 x 1.2 m window in the +X wall. With ``occluder`` a textured cube of edge
    ``occluder_size`` floats at ``occluder_centre`` (move it with :func:`move_box`).

    Parameters
    ----------
    size : (3,) floats
        Room extent in x, y, z (m); the room is centred on x = z = 0 with the floor at y = 0.
        Furniture, lights and the window are placed relative to the walls.
    texels_per_m : float
        Bake density of the surface textures.
    far_field : path, FarField or None
        Lat-long panorama seen through the window; None is the bundled courtyard.
    light_radiance : two RGB triples
        Radiance (nits) of the "key" and "strip" lights.
    """
    sx, sy, sz = (float(a) for a in size)
    lo = np.array([-sx / 2, 0.0, -sz / 2])
    hi = np.array([sx / 2, sy, sz / 2])
    ff = far_field if isinstance(far_field, FarField) else load_far_field(far_field)
    window, hole = _default_window(lo, hi, size)
    surfaces = _default_walls(lo, hi, hole, texels_per_m)
    boxes, furniture = _default_furniture(lo, hi, texels_per_m, occluder, occluder_centre, occluder_size)
    surfaces += furniture
    lights = _default_ceiling_lights(hi, sx, sz, light_radiance)
    return Room(bounds_min=lo, bounds_max=hi, surfaces=tuple(surfaces), lights=tuple(lights),
                windows=(window,), boxes=tuple(boxes), far_field=ff, texels_per_m=float(texels_per_m))


#: the default window: 1.5 m wide (along z) x 1.2 m tall (m), a typical domestic window
_WINDOW_SIZE_M = (1.5, 1.2)


def _default_window(lo: NDArray[np.float64], hi: NDArray[np.float64], size: Sequence[float]
                    ) -> tuple[Window, tuple[float, float, float, float]]:
    """The window in the +X wall and its hole in that wall's st: ``(s0, s1, t0, t1)``.

    It is :data:`_WINDOW_SIZE_M`, centred at z = 0.1 sz and y = 8/15 sy ((0.5, 1.6) m in the
    default room).
    """
    sy, sz = float(size[1]), float(size[2])
    win_w, win_h = _WINDOW_SIZE_M
    win_cz, win_cy = 0.1 * sz, sy * 8 / 15  # (0.5, 1.6) in the default room
    wall_xpos = _axis_rect((-1, 0, 0), hi[0], lo, hi)  # u = +Z from z = lo, v = +Y
    s0 = (win_cz - win_w / 2 - lo[2]) / sz
    s1 = (win_cz + win_w / 2 - lo[2]) / sz
    t0 = (win_cy - win_h / 2) / sy
    t1 = (win_cy + win_h / 2) / sy
    if not (0 < s0 < s1 < 1 and 0 < t0 < t1 < 1):
        raise ValueError(f"room {size} too small for the {win_w} x {win_h} m window")
    window = Window("window", "wall_xpos", Rect(wall_xpos.point(s0, t0), wall_xpos.u * (s1 - s0),
                                                wall_xpos.v * (t1 - t0)))
    return window, (s0, s1, t0, t1)


def _default_walls(lo: NDArray[np.float64], hi: NDArray[np.float64], hole: tuple[float, float, float, float],
                   texels_per_m: float) -> list[Surface]:
    """Floor, ceiling and the four walls (facing into the room), the +X wall with the window hole."""
    P = DEFAULT_PATTERNS
    return [
        _surface("floor", _axis_rect((0, 1, 0), lo[1], lo, hi), P["floor"], texels_per_m),
        _surface("ceiling", _axis_rect((0, -1, 0), hi[1], lo, hi), P["ceiling"], texels_per_m),
        _surface("wall_xneg", _axis_rect((1, 0, 0), lo[0], lo, hi), P["wall_xneg"], texels_per_m),
        _surface("wall_xpos", _axis_rect((-1, 0, 0), hi[0], lo, hi), P["wall_xpos"], texels_per_m,
                 holes=(hole,)),
        _surface("wall_zneg", _axis_rect((0, 0, 1), lo[2], lo, hi), P["wall_zneg"], texels_per_m),
        _surface("wall_zpos", _axis_rect((0, 0, -1), hi[2], lo, hi), P["wall_zpos"], texels_per_m),
    ]


def _default_furniture(lo: NDArray[np.float64], hi: NDArray[np.float64], texels_per_m: float, occluder: bool,
                       occluder_centre: Sequence[float], occluder_size: float) -> tuple[list[Box], list[Surface]]:
    """The boxes (a table and a cabinet on the floor, optionally the floating occluder cube) and
    their surfaces."""
    P = DEFAULT_PATTERNS
    boxes = [
        Box("table", lo + [0.4, 0.0, 0.3], [lo[0] + 1.8, 0.75, lo[2] + 1.2]),
        Box("cabinet", [hi[0] - 1.5, 0.0, lo[2] + 0.05], [hi[0] - 0.5, 1.1, lo[2] + 0.65]),
    ]
    surfaces = box_surfaces("table", boxes[0].lo, boxes[0].hi,
                            {"top": P["table_top"], "side": P["table_side"]}, texels_per_m)
    surfaces += box_surfaces("cabinet", boxes[1].lo, boxes[1].hi,
                             {"top": P["cabinet_top"], "side": P["cabinet_side"]}, texels_per_m)
    if occluder:
        c = np.asarray(occluder_centre, dtype=np.float64)
        half = 0.5 * float(occluder_size)
        boxes.append(Box("occluder", c - half, c + half))
        surfaces += box_surfaces("occluder", c - half, c + half,
                                 {"top": P["occluder"], "side": P["occluder"], "bottom": P["occluder"]},
                                 texels_per_m, bottom=True)
    return boxes, surfaces


def _default_ceiling_lights(hi: NDArray[np.float64], sx: float, sz: float,
                            light_radiance: Sequence[Sequence[float]]) -> list[AreaLight]:
    """The "key" (0.6 x 0.6 m) and "strip" (1.2 x 0.3 m) lights, :data:`LIGHT_OFFSET_M` below
    the ceiling, emitting down."""
    # ceiling lights: local X = +X, local Y = -Z, so local -Z (emission) = -Y (down)
    y_light = hi[1] - LIGHT_OFFSET_M
    return [
        AreaLight("key", [-0.2 * sx, y_light, -0.12 * sz], _X, -_Z, 0.6, 0.6, light_radiance[0]),
        AreaLight("strip", [0.17 * sx, y_light, 0.18 * sz], _X, -_Z, 1.2, 0.3, light_radiance[1]),
    ]


def move_box(room: Room, name: str, centre: ArrayLike) -> Room:
    """A copy of ``room`` with box ``name`` (and its faces) translated so its centre is ``centre``."""
    box = room.box(name)
    offset = _vec(centre) - box.centre
    surfaces = tuple(dataclasses.replace(s, rect=s.rect.translated(offset)) if s.group == name else s
                     for s in room.surfaces)
    boxes = tuple(Box(b.name, b.lo + offset, b.hi + offset) if b.name == name else b for b in room.boxes)
    return dataclasses.replace(room, surfaces=surfaces, boxes=boxes)


def set_light(room: Room, name: str, on: bool) -> Room:
    """A copy of ``room`` with light ``name`` switched on or off (off = transparent)."""
    room.light(name)
    lights = tuple(dataclasses.replace(l, on=bool(on)) if l.name == name else l for l in room.lights)
    return dataclasses.replace(room, lights=lights)
