"""UsdLux lights: radiometry, sampling and ray hits (vectorised).

Radiometry (UsdLux): ``L = intensity * 2^exposure * color *
blackbody(colorTemperature) * texture / (normalize ? size : 1)`` where
``size`` is the world-space emitting area for Rect/Disk/Sphere lights and,
for DistantLight, ``pi sin^2(theta_max)`` (``theta_max`` = half the angle;
1 for ``angle = 0``), so a normalized distant light delivers ``intensity``
of irradiance at normal incidence.  DomeLight ignores ``normalize``.

Every light implements

* ``sample_li(p, u) -> (wi, dist, li, pdf)``: a direction from the points
  ``p`` toward the light, the distance to the sampled point (``inf`` for
  infinite lights), the incident radiance and the solid-angle pdf; for delta
  lights ``pdf = 1`` and ``li`` is the irradiance at normal incidence.
* ``emission_hit(o, d, t_max) -> (li, pdf)``: radiance a ray picks up by
  crossing the light's emitting surface before ``t_max`` (infinite lights:
  for rays that escaped) and the pdf ``sample_li`` would have had for it, for
  MIS.

Lights are emit-only: they do not occlude (shadow rays ignore them) and rays
pass through them, accumulating their emission.

References
----------
.. [1] pbrt-v4, ch. 12 (light sources, sphere cone sampling) and 13.4 (MIS).
.. [2] UsdLux schema documentation, OpenUSD 26.x, and the UsdLux clarification
   proposal (NVIDIA, 2024) for the distant-light ``sizeFactor``.
"""

from __future__ import annotations

import math

import numpy as np

from .sampling import (DiscreteDistribution, concentric_disk, dot, normalize,
                       orthonormal_basis, uniform_cone, uniform_sphere)
from .sh import latlong_directions

__all__ = ["Light", "DomeLight", "RectLight", "DiskLight", "SphereLight", "PointLight",
           "DistantLight", "Portal", "PortalDome", "latlong_lookup_index"]

_LUM = np.array([0.2126, 0.7152, 0.0722])


def _nearest_rotation(m: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(m)
    r = u @ vt
    if np.linalg.det(r) < 0:  # keep it a rotation
        u[:, -1] = -u[:, -1]
        r = u @ vt
    return r


def latlong_lookup_index(d_tex: np.ndarray, width: int, height: int
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Nearest texel (column i, row j) of unit directions in a lat-long map's frame."""
    lon = np.arctan2(d_tex[:, 0], d_tex[:, 2])
    lat = np.arcsin(np.clip(d_tex[:, 1], -1.0, 1.0))
    u = (math.pi - lon) / (2.0 * math.pi)
    v = (0.5 * math.pi - lat) / math.pi
    i = np.clip(np.floor(u * width).astype(np.int64), 0, width - 1)
    j = np.clip(np.floor(v * height).astype(np.int64), 0, height - 1)
    return i, j


class Light:
    """Base class; see the module docstring for the interface."""

    is_delta = False
    is_infinite = False

    def __init__(self, path: str) -> None:
        self.path = path

    def sample_li(self, p: np.ndarray, u: np.ndarray):  # pragma: no cover - interface
        raise NotImplementedError

    def emission_hit(self, o: np.ndarray, d: np.ndarray, t_max: np.ndarray):
        n = o.shape[0]
        return np.zeros((n, 3)), np.zeros(n)


class DomeLight(Light):
    """Lat-long (or constant) environment at infinity.

    Parameters
    ----------
    scale : (3,)
        ``intensity * 2^exposure * color * blackbody``.
    world_from_texture : (3, 3)
        Rotation from the lat-long texture frame to world (the light's
        xform rotation times the DomeLight_1 pole-axis rotation).
    image : (H, W, 3) or None
        Linear radiance texture; ``None`` = constant ``scale``.

    Notes
    -----
    Texels are importance sampled with probability proportional to
    ``luminance * texel solid angle`` (i.e. luminance x sin(theta) integrated
    exactly over the texel), then uniformly in solid angle inside the texel,
    so ``pdf_solid_angle = P(texel) / Omega(texel)`` matches the nearest-texel
    (piecewise constant) radiance exactly (pbrt-v4 12.5.2).
    """

    is_infinite = True

    def __init__(self, path: str, scale: np.ndarray, world_from_texture: np.ndarray,
                 image: np.ndarray | None) -> None:
        super().__init__(path)
        self.scale = np.asarray(scale, dtype=np.float64)
        self.world_from_texture = _nearest_rotation(np.asarray(world_from_texture, float))
        self.image = None if image is None else np.ascontiguousarray(image[..., :3], np.float64)
        # SH data attached by the scene loader (usdibl:sh:coefficients), in the texture frame
        self.sh_coefficients: np.ndarray | None = None
        self.sh_order: int | None = None
        if self.image is not None:
            h, w, _ = self.image.shape
            self.height, self.width = h, w
            _, self.solid_angle = latlong_directions(w, h)
            lum = np.clip(self.image, 0.0, None) @ _LUM
            weights = lum * self.solid_angle[:, None]
            self.dist = DiscreteDistribution(weights)
            theta = np.arange(h + 1) * math.pi / h
            self.cos_theta = np.cos(theta)

    def radiance(self, d_world: np.ndarray) -> np.ndarray:
        """Radiance arriving from world directions ``d_world`` (N, 3)."""
        if self.image is None:
            return np.broadcast_to(self.scale, d_world.shape).copy()
        d_tex = d_world @ self.world_from_texture
        i, j = latlong_lookup_index(d_tex, self.width, self.height)
        return self.image[j, i] * self.scale

    def pdf(self, d_world: np.ndarray) -> np.ndarray:
        """Solid-angle pdf of :meth:`sample_li` for world directions."""
        if self.image is None:
            return np.full(d_world.shape[0], 1.0 / (4.0 * math.pi))
        d_tex = d_world @ self.world_from_texture
        i, j = latlong_lookup_index(d_tex, self.width, self.height)
        return self.dist.pmf[j * self.width + i] / self.solid_angle[j]

    def sample_li(self, p: np.ndarray, u: np.ndarray):
        n = p.shape[0]
        if self.image is None:
            wi = uniform_sphere(u[:, 1:3])
            return wi, np.full(n, np.inf), np.broadcast_to(self.scale, (n, 3)).copy(), np.full(
                n, 1.0 / (4.0 * math.pi))
        cell = self.dist.sample(u[:, 0])
        j = cell // self.width
        i = cell % self.width
        lon = math.pi - 2.0 * math.pi * (i + u[:, 1]) / self.width
        c0 = self.cos_theta[j]
        c1 = self.cos_theta[j + 1]
        y = c0 - u[:, 2] * (c0 - c1)
        s = np.sqrt(np.maximum(0.0, 1.0 - y * y))
        d_tex = np.stack([s * np.sin(lon), y, s * np.cos(lon)], axis=1)
        wi = d_tex @ self.world_from_texture.T
        li = self.image[j, i] * self.scale
        pdf = self.dist.pmf[cell] / self.solid_angle[j]
        return wi, np.full(n, np.inf), li, pdf

    def emission_hit(self, o: np.ndarray, d: np.ndarray, t_max: np.ndarray):
        return self.radiance(d), self.pdf(d)


class _PlanarLight(Light):
    """Shared code of Rect and Disk lights (one-sided, emit along local -Z)."""

    def __init__(self, path: str, radiance_scale: np.ndarray, world_from_light: np.ndarray,
                 ex_local: np.ndarray, ey_local: np.ndarray) -> None:
        super().__init__(path)
        m = np.asarray(world_from_light, dtype=np.float64)
        lin = m[:3, :3]
        self.center = m[:3, 3].copy()
        self.ex = lin @ ex_local
        self.ey = lin @ ey_local
        nrm = np.cross(self.ex, self.ey)
        emit_dir = lin @ np.array([0.0, 0.0, -1.0])
        self.n_emit = normalize(nrm[None])[0] * (1.0 if nrm @ emit_dir >= 0 else -1.0)
        self.radiance_scale = np.asarray(radiance_scale, dtype=np.float64)
        g = np.array([[self.ex @ self.ex, self.ex @ self.ey],
                      [self.ex @ self.ey, self.ey @ self.ey]])
        self.gram_inv = np.linalg.inv(g) if abs(np.linalg.det(g)) > 0 else np.zeros((2, 2))

    def _plane_hit(self, o: np.ndarray, d: np.ndarray, t_max: np.ndarray):
        denom = d @ self.n_emit
        safe = np.where(np.abs(denom) > 1e-12, denom, 1.0)
        t = ((self.center - o) @ self.n_emit) / safe
        front = denom < -1e-12  # the ray travels against the emission normal
        q = o + t[:, None] * d
        r = q - self.center
        ab = np.stack([r @ self.ex, r @ self.ey], axis=1) @ self.gram_inv.T
        ok = front & (t > 0.0) & (t < t_max)
        return t, ab, ok, -denom


class RectLight(_PlanarLight):
    """UsdLuxRectLight: ``width`` along local X, ``height`` along Y, emits along -Z.

    The texture's first pixel of the top row sits at local (+X, +Y) and the
    last pixel of the bottom row at (-X, -Y) (UsdLux: "texture min coordinates
    at (+X, +Y), max at (-X, -Y)"), so seen from the lit side the image reads
    unmirrored and upright.  Sampled uniformly by world area.
    """

    def __init__(self, path: str, scale: np.ndarray, world_from_light: np.ndarray, width: float,
                 height: float, normalize_power: bool, image: np.ndarray | None) -> None:
        super().__init__(path, scale, world_from_light, np.array([width, 0.0, 0.0]),
                         np.array([0.0, height, 0.0]))
        self.area = float(np.linalg.norm(np.cross(self.ex, self.ey)))
        if normalize_power and self.area > 0:
            self.radiance_scale = self.radiance_scale / self.area
        self.image = None if image is None else np.ascontiguousarray(image[..., :3], np.float64)

    def _texture(self, s: np.ndarray, t: np.ndarray) -> np.ndarray:
        if self.image is None:
            return np.broadcast_to(self.radiance_scale, (s.size, 3)).copy()
        h, w, _ = self.image.shape
        col = np.clip(np.floor((1.0 - s) * w).astype(np.int64), 0, w - 1)
        row = np.clip(np.floor((1.0 - t) * h).astype(np.int64), 0, h - 1)
        return self.image[row, col] * self.radiance_scale

    def sample_li(self, p: np.ndarray, u: np.ndarray):
        s, t = u[:, 0], u[:, 1]
        q = self.center + (s - 0.5)[:, None] * self.ex + (t - 0.5)[:, None] * self.ey
        v = q - p
        dist = np.linalg.norm(v, axis=1)
        wi = v / np.where(dist > 0, dist, 1.0)[:, None]
        cos_l = -(wi @ self.n_emit)
        ok = (cos_l > 1e-9) & (self.area > 0)
        pdf = np.where(ok, dist * dist / (np.where(ok, cos_l, 1.0) * max(self.area, 1e-30)), 0.0)
        li = np.where(ok[:, None], self._texture(s, t), 0.0)
        return wi, dist, li, pdf

    def emission_hit(self, o: np.ndarray, d: np.ndarray, t_max: np.ndarray):
        t, ab, ok, cos_l = self._plane_hit(o, d, t_max)
        s = ab[:, 0] + 0.5
        tt = ab[:, 1] + 0.5
        ok &= (s >= 0.0) & (s <= 1.0) & (tt >= 0.0) & (tt <= 1.0)
        li = np.where(ok[:, None], self._texture(np.clip(s, 0, 1), np.clip(tt, 0, 1)), 0.0)
        pdf = np.where(ok, t * t / (np.where(ok, cos_l, 1.0) * max(self.area, 1e-30)), 0.0)
        return li, pdf


class DiskLight(_PlanarLight):
    """UsdLuxDiskLight: disk of ``radius`` in local XY, emits along -Z (one-sided)."""

    def __init__(self, path: str, scale: np.ndarray, world_from_light: np.ndarray,
                 radius: float, normalize_power: bool) -> None:
        super().__init__(path, scale, world_from_light, np.array([radius, 0.0, 0.0]),
                         np.array([0.0, radius, 0.0]))
        self.area = float(math.pi * np.linalg.norm(np.cross(self.ex, self.ey)))
        if normalize_power and self.area > 0:
            self.radiance_scale = self.radiance_scale / self.area

    def sample_li(self, p: np.ndarray, u: np.ndarray):
        ab = concentric_disk(u[:, 0:2])
        q = self.center + ab[:, 0:1] * self.ex + ab[:, 1:2] * self.ey
        v = q - p
        dist = np.linalg.norm(v, axis=1)
        wi = v / np.where(dist > 0, dist, 1.0)[:, None]
        cos_l = -(wi @ self.n_emit)
        ok = (cos_l > 1e-9) & (self.area > 0)
        pdf = np.where(ok, dist * dist / (np.where(ok, cos_l, 1.0) * max(self.area, 1e-30)), 0.0)
        li = np.where(ok[:, None], self.radiance_scale, 0.0)
        return wi, dist, li, pdf

    def emission_hit(self, o: np.ndarray, d: np.ndarray, t_max: np.ndarray):
        t, ab, ok, cos_l = self._plane_hit(o, d, t_max)
        ok &= (ab[:, 0] ** 2 + ab[:, 1] ** 2) <= 1.0
        li = np.where(ok[:, None], self.radiance_scale, 0.0)
        pdf = np.where(ok, t * t / (np.where(ok, cos_l, 1.0) * max(self.area, 1e-30)), 0.0)
        return li, pdf


class SphereLight(Light):
    """UsdLuxSphereLight: emits outward from a sphere; sampled by subtended cone.

    A non-uniform scale is approximated by a sphere of the mean scaled radius.
    """

    def __init__(self, path: str, scale: np.ndarray, world_from_light: np.ndarray,
                 radius: float, normalize_power: bool) -> None:
        super().__init__(path)
        m = np.asarray(world_from_light, dtype=np.float64)
        self.center = m[:3, 3].copy()
        self.radius = float(radius * np.mean(np.linalg.norm(m[:3, :3], axis=0)))
        self.area = 4.0 * math.pi * self.radius ** 2
        self.radiance_scale = np.asarray(scale, dtype=np.float64)
        if normalize_power and self.area > 0:
            self.radiance_scale = self.radiance_scale / self.area

    def _cone(self, p: np.ndarray):
        v = self.center - p
        dc = np.linalg.norm(v, axis=1)
        outside = dc > self.radius * (1.0 + 1e-9)
        sin2 = np.where(outside, (self.radius / np.where(dc > 0, dc, 1.0)) ** 2, 1.0)
        cos_max = np.sqrt(np.maximum(0.0, 1.0 - sin2))
        one_minus_cos = sin2 / (1.0 + cos_max)
        return v, dc, outside, cos_max, one_minus_cos

    def sample_li(self, p: np.ndarray, u: np.ndarray):
        n = p.shape[0]
        v, dc, outside, cos_max, omc = self._cone(p)
        axis = v / np.where(dc > 0, dc, 1.0)[:, None]
        t, b = orthonormal_basis(axis)
        cos_t = 1.0 - u[:, 0] * omc
        sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t * cos_t))
        phi = 2.0 * math.pi * u[:, 1]
        wi = (sin_t * np.cos(phi))[:, None] * t + (sin_t * np.sin(phi))[:, None] * b \
            + cos_t[:, None] * axis
        # distance to the near intersection
        disc = self.radius ** 2 - (dc * sin_t) ** 2
        dist = dc * cos_t - np.sqrt(np.maximum(disc, 0.0))
        ok = outside & (self.radius > 0) & (omc > 0)
        pdf = np.where(ok, 1.0 / (2.0 * math.pi * np.where(ok, omc, 1.0)), 0.0)
        li = np.where(ok[:, None], np.broadcast_to(self.radiance_scale, (n, 3)), 0.0)
        return wi, np.maximum(dist, 0.0), li, pdf

    def emission_hit(self, o: np.ndarray, d: np.ndarray, t_max: np.ndarray):
        n = o.shape[0]
        v, dc, outside, cos_max, omc = self._cone(o)
        b = dot(v, d)
        disc = b * b - (dc * dc - self.radius ** 2)
        t = b - np.sqrt(np.maximum(disc, 0.0))
        ok = outside & (disc > 0.0) & (t > 0.0) & (t < t_max) & (self.radius > 0)
        pdf = np.where(ok, 1.0 / (2.0 * math.pi * np.where(omc > 0, omc, 1.0)), 0.0)
        li = np.where(ok[:, None], np.broadcast_to(self.radiance_scale, (n, 3)), 0.0)
        return li, pdf


class PointLight(Light):
    """SphereLight with ``treatAsPoint``: radiant intensity ``I = L pi r^2``.

    ``L`` is the (possibly normalized) radiance the sphere would have, so the
    point light matches the far field of the sphere it replaces.
    """

    is_delta = True

    def __init__(self, path: str, position: np.ndarray, intensity_rgb: np.ndarray) -> None:
        super().__init__(path)
        self.position = np.asarray(position, dtype=np.float64)
        self.intensity = np.asarray(intensity_rgb, dtype=np.float64)

    def sample_li(self, p: np.ndarray, u: np.ndarray):
        v = self.position - p
        dist = np.linalg.norm(v, axis=1)
        wi = v / np.where(dist > 0, dist, 1.0)[:, None]
        li = self.intensity[None, :] / np.where(dist > 0, dist * dist, np.inf)[:, None]
        return wi, dist, li, np.ones(p.shape[0])


class DistantLight(Light):
    """UsdLuxDistantLight: light arriving from local +Z (emitted along -Z).

    ``angle`` is the angular diameter in degrees; ``angle = 0`` is a delta
    light whose ``li`` is the irradiance at normal incidence.
    """

    is_infinite = True

    def __init__(self, path: str, scale: np.ndarray, world_from_light: np.ndarray,
                 angle_deg: float, normalize_power: bool) -> None:
        super().__init__(path)
        m = np.asarray(world_from_light, dtype=np.float64)
        self.to_light = normalize((m[:3, :3] @ np.array([0.0, 0.0, 1.0]))[None])[0]
        theta_max = min(max(math.radians(angle_deg) * 0.5, 0.0), math.pi)
        self.theta_max = theta_max
        self.is_delta = theta_max <= 0.0
        self.cos_max = math.cos(theta_max)
        self.one_minus_cos = 2.0 * math.sin(theta_max * 0.5) ** 2
        if theta_max <= 0.0:
            size = 1.0
        elif theta_max <= 0.5 * math.pi:
            size = math.pi * math.sin(theta_max) ** 2
        else:
            size = math.pi * (2.0 - math.sin(theta_max) ** 2)
        self.radiance_scale = np.asarray(scale, dtype=np.float64) / (size if normalize_power
                                                                      else 1.0)
        t, b = orthonormal_basis(self.to_light[None])
        self.frame = (t[0], b[0])

    def sample_li(self, p: np.ndarray, u: np.ndarray):
        n = p.shape[0]
        li = np.broadcast_to(self.radiance_scale, (n, 3)).copy()
        if self.is_delta:
            return np.broadcast_to(self.to_light, (n, 3)).copy(), np.full(n, np.inf), li, \
                np.ones(n)
        loc = uniform_cone(u[:, 0:2], self.one_minus_cos)
        t, b = self.frame
        wi = loc[:, 0:1] * t + loc[:, 1:2] * b + loc[:, 2:3] * self.to_light
        pdf = np.full(n, 1.0 / (2.0 * math.pi * self.one_minus_cos))
        return wi, np.full(n, np.inf), li, pdf

    def emission_hit(self, o: np.ndarray, d: np.ndarray, t_max: np.ndarray):
        n = o.shape[0]
        if self.is_delta:
            return np.zeros((n, 3)), np.zeros(n)
        # 1 - cos(angle) = |d - to_light|^2 / 2, precise for sun-sized cones
        inside = 0.5 * np.sum((d - self.to_light) ** 2, axis=1) <= self.one_minus_cos
        li = np.where(inside[:, None], self.radiance_scale, 0.0)
        pdf = np.where(inside, 1.0 / (2.0 * math.pi * self.one_minus_cos), 0.0)
        return li, pdf


class Portal:
    """A UsdLuxPortalLight: a ``width`` x ``height`` rectangle in its local XY plane, centred on
    its origin, through which a dome's light passes along local -Z (into the room).

    Parameters
    ----------
    world_from_light : (4, 4)
        The portal's local-to-world transform.
    width, height : float
        ``inputs:width`` and ``inputs:height`` (UsdLux defaults 1).
    """

    def __init__(self, path: str, world_from_light: np.ndarray, width: float, height: float) -> None:
        m = np.asarray(world_from_light, dtype=np.float64)
        lin = m[:3, :3]
        self.path = path
        self.center = m[:3, 3].copy()
        self.ex = lin @ np.array([float(width), 0.0, 0.0])
        self.ey = lin @ np.array([0.0, float(height), 0.0])
        nrm = np.cross(self.ex, self.ey)
        self.area = float(np.linalg.norm(nrm))
        into = lin @ np.array([0.0, 0.0, -1.0])
        self.n_in = normalize(nrm[None])[0] * (1.0 if nrm @ into >= 0 else -1.0) if self.area > 0 else into
        g = np.array([[self.ex @ self.ex, self.ex @ self.ey], [self.ex @ self.ey, self.ey @ self.ey]])
        self.gram_inv = np.linalg.inv(g) if abs(np.linalg.det(g)) > 0 else np.zeros((2, 2))

    def crossing(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(through, t)``: whether rays from the room side ``o`` along ``d`` leave through the
        rectangle (against ``n_in``), and the distance to it (inf where not)."""
        side = (o - self.center) @ self.n_in
        denom = d @ self.n_in
        safe = np.where(np.abs(denom) > 1e-12, denom, -1.0)
        t = -side / safe
        q = o + t[:, None] * d - self.center
        ab = np.stack([q @ self.ex, q @ self.ey], axis=1) @ self.gram_inv.T
        inside = np.all(np.abs(ab) <= 0.5, axis=1)
        through = (side > 0.0) & (denom < -1e-12) & (t > 0.0) & inside & (self.area > 0)
        return through, np.where(through, t, np.inf)


class PortalDome(Light):
    """A dome light seen only through its portals (UsdLuxDomeLight ``portals``).

    UsdLux defines a portal as the opening through which the dome's light enters: light from
    the dome reaches a point only along directions that pass through one of the portal
    rectangles, travelling along the portal's -Z (this is also how RenderMan's and Karma's
    portals behave). Rendering is then both restricted and guided: next-event estimation
    samples a point uniformly on the portals' total area, converted to solid angle
    (``pdf = d^2 / (A_total |cos|)`` summed over the portals the direction crosses), instead of
    the whole sphere, most of which the room's walls block. Where the portals cover the only
    openings of a closed room the image is that of the plain dome, with less noise.

    Parameters
    ----------
    dome : DomeLight
        The dome whose radiance the portals let in.
    portals : list of Portal
    """

    is_infinite = True

    def __init__(self, dome: DomeLight, portals: list[Portal]) -> None:
        super().__init__(dome.path)
        self.dome = dome
        self.portals = [p for p in portals if p.area > 0]
        self.total_area = float(sum(p.area for p in self.portals))
        self.cdf = np.cumsum([p.area for p in self.portals]) / max(self.total_area, 1e-300)

    def pdf(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Solid-angle pdf of :meth:`sample_li` for rays from ``o`` along unit ``d``."""
        out = np.zeros(o.shape[0])
        for p in self.portals:
            through, t = p.crossing(o, d)
            cos = np.abs(d @ p.n_in)
            out += np.where(through, t * t / (self.total_area * np.maximum(cos, 1e-12)), 0.0)
        return out

    def sample_li(self, p: np.ndarray, u: np.ndarray):
        n = p.shape[0]
        if not self.portals:
            return np.zeros((n, 3)), np.full(n, np.inf), np.zeros((n, 3)), np.zeros(n)
        k = np.minimum(np.searchsorted(self.cdf, u[:, 0] * self.cdf[-1], side="right"), len(self.portals) - 1)
        centers = np.array([q.center for q in self.portals])[k]
        ex = np.array([q.ex for q in self.portals])[k]
        ey = np.array([q.ey for q in self.portals])[k]
        target = centers + (u[:, 1:2] - 0.5) * ex + (u[:, 2:3] - 0.5) * ey
        wi = normalize(target - p)
        pdf = self.pdf(p, wi)
        li = np.where((pdf > 0.0)[:, None], self.dome.radiance(wi), 0.0)
        return wi, np.full(n, np.inf), li, pdf

    def emission_hit(self, o: np.ndarray, d: np.ndarray, t_max: np.ndarray):
        pdf = self.pdf(o, d)
        return np.where((pdf > 0.0)[:, None], self.dome.radiance(d), 0.0), pdf
