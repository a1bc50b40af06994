"""The room model of the room family: the sample room plus disk and sphere lights and non-box shapes.

:class:`FamilyRoom` is a :class:`usdibl_samples.room.Room` (walls, rect lights, windows, boxes,
far field: traced exactly as there) with three more kinds of primitive, each intersected
analytically in float64:

- :class:`DiskLight`: a one-sided disk of constant radiance (UsdLux DiskLight: emits along its
  local -Z);
- :class:`SphereLight`: a sphere of constant radiance seen from outside (UsdLux SphereLight);
- :class:`Shape`: opaque furniture that is not a box: a vertical cylinder (side and top cap) or a
  sphere, of constant radiance.

The nearest hit over all primitives wins, so the oracle stays one exact truth for any ray.
Emitters are Lambertian (view independent) as everywhere in usdibl_samples.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .room import Hit, Room

__all__ = ["DiskLight", "SphereLight", "Shape", "FamilyRoom", "HIT_DISK", "HIT_SPHERE", "HIT_SHAPE",
           "light_records"]

HIT_DISK = 3  #: the emitting side of a disk light (room.py's kinds are -1 .. 2)
HIT_SPHERE = 4  #: a sphere light
HIT_SHAPE = 5  #: a non-box furniture shape

_EPS_T = 1e-9  # minimum hit distance (m), as in room.py
_CHUNK = 1 << 16  # rays per block of the extra intersections


def _vec(a: ArrayLike) -> NDArray[np.float64]:
    out = np.asarray(a, dtype=np.float64).reshape(3) + 0.0
    out.setflags(write=False)
    return out


def _unit(v: ArrayLike) -> NDArray[np.float64]:
    v = _vec(v)
    out = v / np.linalg.norm(v) + 0.0
    out.setflags(write=False)
    return out


def _rgb(v: ArrayLike) -> NDArray[np.float32]:
    out = np.asarray(v, dtype=np.float32).reshape(3).copy()
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class DiskLight:
    """A one-sided disk light: centre, unit emission direction ``normal``, ``radius`` (m), RGB nits."""

    name: str
    centre: NDArray[np.float64]
    normal: NDArray[np.float64]
    radius: float
    radiance: NDArray[np.float32]

    def __post_init__(self) -> None:
        object.__setattr__(self, "centre", _vec(self.centre))
        object.__setattr__(self, "normal", _unit(self.normal))
        object.__setattr__(self, "radiance", _rgb(self.radiance))

    @property
    def area(self) -> float:
        return float(np.pi * self.radius ** 2)

    @property
    def world_from_light(self) -> NDArray[np.float64]:
        """Columns local X, Y, Z (= -normal) and the centre (column vectors)."""
        z = -self.normal
        x = np.cross((0.0, 1.0, 0.0), z) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
        x = x / np.linalg.norm(x)
        m = np.eye(4)
        m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, np.cross(z, x), z, self.centre
        return m + 0.0


@dataclass(frozen=True, eq=False)
class SphereLight:
    """A sphere light seen from outside: centre, ``radius`` (m), RGB nits."""

    name: str
    centre: NDArray[np.float64]
    radius: float
    radiance: NDArray[np.float32]

    def __post_init__(self) -> None:
        object.__setattr__(self, "centre", _vec(self.centre))
        object.__setattr__(self, "radiance", _rgb(self.radiance))

    @property
    def area(self) -> float:
        return float(4.0 * np.pi * self.radius ** 2)

    @property
    def world_from_light(self) -> NDArray[np.float64]:
        m = np.eye(4)
        m[:3, 3] = self.centre
        return m


@dataclass(frozen=True, eq=False)
class Shape:
    """Opaque non-box furniture of constant radiance.

    ``kind`` "cylinder": vertical axis, base centre ``centre`` (on the floor), ``radius``,
    ``height``; its side and top cap are seen. ``kind`` "sphere": centre and radius.
    """

    name: str
    kind: str
    centre: NDArray[np.float64]
    radius: float
    height: float
    radiance: NDArray[np.float32]

    def __post_init__(self) -> None:
        if self.kind not in ("cylinder", "sphere"):
            raise ValueError(f"shape {self.name}: kind must be 'cylinder' or 'sphere', got {self.kind!r}")
        object.__setattr__(self, "centre", _vec(self.centre))
        object.__setattr__(self, "radiance", _rgb(self.radiance))

    def contains(self, p: NDArray[np.float64], clearance: float) -> NDArray[np.bool_]:
        """True where points (N, 3) are within ``clearance`` of the shape."""
        if self.kind == "sphere":
            return np.linalg.norm(p - self.centre, axis=1) < self.radius + clearance
        r = np.hypot(p[:, 0] - self.centre[0], p[:, 2] - self.centre[2])
        return (r < self.radius + clearance) & (p[:, 1] < self.centre[1] + self.height + clearance)


def _sphere_t(o: NDArray, d: NDArray, c: NDArray, r: float) -> NDArray[np.float64]:
    """Nearest positive hit distance of rays on a sphere seen from outside (inf if none)."""
    oc = o - c
    a = np.einsum("ij,ij->i", d, d)
    b = np.einsum("ij,ij->i", oc, d)
    cc = np.einsum("ij,ij->i", oc, oc) - r * r
    disc = b * b - a * cc
    with np.errstate(invalid="ignore"):
        t = (-b - np.sqrt(disc)) / a
    return np.where((disc >= 0) & (t > _EPS_T) & (cc > 0), t, np.inf)


def _disk_t(o: NDArray, d: NDArray, c: NDArray, n: NDArray, r: float) -> NDArray[np.float64]:
    """Hit distance on a one-sided disk (seen by rays travelling against ``n``), inf if none."""
    dn = d @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((c - o) @ n) / dn
    p = o + t[:, None] * d
    ok = (dn < 0) & (t > _EPS_T) & (np.einsum("ij,ij->i", p - c, p - c) <= r * r)
    return np.where(ok, t, np.inf)


def _cylinder_t(o: NDArray, d: NDArray, s: Shape) -> NDArray[np.float64]:
    """Hit distance on a vertical cylinder's side or top cap from outside, inf if none."""
    c, r, top = s.centre, s.radius, s.centre[1] + s.height
    ox, oz = o[:, 0] - c[0], o[:, 2] - c[2]
    a = d[:, 0] ** 2 + d[:, 2] ** 2
    b = ox * d[:, 0] + oz * d[:, 2]
    cc = ox * ox + oz * oz - r * r
    disc = b * b - a * cc
    with np.errstate(invalid="ignore", divide="ignore"):
        t_side = (-b - np.sqrt(disc)) / a
        y = o[:, 1] + t_side * d[:, 1]
        t_side = np.where((disc >= 0) & (a > 0) & (t_side > _EPS_T) & (cc > 0) & (y >= c[1]) & (y <= top),
                          t_side, np.inf)
        t_cap = (top - o[:, 1]) / d[:, 1]
    px, pz = ox + t_cap * d[:, 0], oz + t_cap * d[:, 2]
    t_cap = np.where((d[:, 1] < 0) & (t_cap > _EPS_T) & (px * px + pz * pz <= r * r), t_cap, np.inf)
    return np.minimum(t_side, t_cap)


@dataclass(frozen=True, eq=False)
class FamilyRoom(Room):
    """A :class:`Room` with disk lights, sphere lights and non-box shapes (see the module notes)."""

    disk_lights: tuple[DiskLight, ...] = ()
    sphere_lights: tuple[SphereLight, ...] = ()
    shapes: tuple[Shape, ...] = ()

    @classmethod
    def from_room(cls, room: Room, **extra: Any) -> "FamilyRoom":
        """A FamilyRoom with the fields of ``room`` and the given extras."""
        fields = {f.name: getattr(room, f.name) for f in dataclasses.fields(Room) if f.init}
        return cls(**fields, **extra)

    def _extra_distances(self, o: NDArray, d: NDArray) -> list[tuple[int, int, NDArray]]:
        out = [(HIT_DISK, i, _disk_t(o, d, l.centre, l.normal, l.radius)) for i, l in enumerate(self.disk_lights)]
        out += [(HIT_SPHERE, i, _sphere_t(o, d, l.centre, l.radius)) for i, l in enumerate(self.sphere_lights)]
        for i, s in enumerate(self.shapes):
            t = _sphere_t(o, d, s.centre, s.radius) if s.kind == "sphere" else _cylinder_t(o, d, s)
            out.append((HIT_SHAPE, i, t))
        return out

    def trace(self, origins: ArrayLike, dirs: ArrayLike) -> Hit:
        """First hit of every ray over the room's rectangles and the extra primitives."""
        hit = super().trace(origins, dirs)
        if not (self.disk_lights or self.sphere_lights or self.shapes):
            return hit
        o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
        if o.shape[0] == 1 and d.shape[0] > 1:
            o = np.broadcast_to(o, d.shape)
        kind, index, dist = hit.kind.copy(), hit.index.copy(), hit.distance.copy()
        for a in range(0, d.shape[0], _CHUNK):
            b = min(d.shape[0], a + _CHUNK)
            for k, i, t in self._extra_distances(o[a:b], d[a:b]):
                nearer = t < dist[a:b]
                dist[a:b][nearer] = t[nearer]
                kind[a:b][nearer] = k
                index[a:b][nearer] = i
        return Hit(kind=kind, index=index, distance=dist, s=hit.s, t=hit.t)

    def shade(self, hit: Hit, dirs: ArrayLike) -> NDArray[np.float64]:
        """Radiance (N, 3) float64: the room's kinds as in :class:`Room`, then the extra ones."""
        out = super().shade(hit, dirs)
        for kind, items in ((HIT_DISK, self.disk_lights), (HIT_SPHERE, self.sphere_lights),
                            (HIT_SHAPE, self.shapes)):
            for i, item in enumerate(items):
                sel = (hit.kind == kind) & (hit.index == i)
                out[sel] = item.radiance
        return out

    def contains(self, points: ArrayLike, clearance: float = 0.0) -> NDArray[np.bool_]:
        """True where a point is inside the room, outside every box, shape and sphere light."""
        ok = super().contains(points, clearance)
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        for s in self.shapes:
            ok &= ~s.contains(p, clearance)
        for l in self.sphere_lights:
            ok &= np.linalg.norm(p - l.centre, axis=1) >= l.radius + clearance
        return ok


def _luminance(rgb: ArrayLike) -> float:
    from usdibl.capture.colour import WORKING_SPACE, luminance_weights

    return float(np.asarray(rgb, dtype=np.float64) @ luminance_weights(WORKING_SPACE))


def light_records(room: Room) -> list[dict[str, Any]]:
    """Every light of a room as one record: shape, centre, normal, area, radiance, power, energy share.

    Notes
    -----
    The power of a Lambertian emitter of radiance L (luminance Y) and area A is pi Y A (a
    flat one-sided emitter over its hemisphere; a sphere over its whole surface, A = 4 pi r^2).
    ``energy_share`` is a light's part of the sum over all lights (the far field excluded).
    """
    recs: list[dict[str, Any]] = []
    for l in room.lights:
        recs.append({"name": l.name, "shape": "rect", "centre": l.centre.tolist(),
                     "normal": (l.emission_direction + 0.0).tolist(), "width": l.width, "height": l.height,
                     "radius": 0.0, "area": l.width * l.height, "radiance": [float(c) for c in l.radiance],
                     "world_from_light": (l.world_from_light + 0.0).tolist()})
    for l in getattr(room, "disk_lights", ()):
        recs.append({"name": l.name, "shape": "disk", "centre": l.centre.tolist(), "normal": l.normal.tolist(),
                     "width": 2 * l.radius, "height": 2 * l.radius, "radius": l.radius, "area": l.area,
                     "radiance": [float(c) for c in l.radiance], "world_from_light": l.world_from_light.tolist()})
    for l in getattr(room, "sphere_lights", ()):
        recs.append({"name": l.name, "shape": "sphere", "centre": l.centre.tolist(), "normal": None,
                     "width": 2 * l.radius, "height": 2 * l.radius, "radius": l.radius, "area": l.area,
                     "radiance": [float(c) for c in l.radiance], "world_from_light": l.world_from_light.tolist()})
    for r in recs:
        r["luminance"] = _luminance(r["radiance"])
        r["power"] = float(np.pi * r["luminance"] * r["area"])
    total = sum(r["power"] for r in recs) or 1.0
    for r in recs:
        r["energy_share"] = r["power"] / total
    return recs

