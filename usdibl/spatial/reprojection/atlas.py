"""Step 1, UV atlas: xatlas charts and packs each mesh at a texel density; the charts rasterised.

References
----------
Young, J. (2018-). xatlas: mesh parameterization / UV unwrapping library.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..geometry import GeometryError, SurfaceMesh
from .xatlas_lifetime import retire

__all__ = ["MeshAtlas", "texel_size_from_footprint", "build_atlas"]

log = logging.getLogger("usdibl.spatial.reproject")


@dataclass(frozen=True, eq=False)
class MeshAtlas:
    """A mesh split at its UV seams, with its xatlas chart layout.

    Attributes
    ----------
    name : str
    points : (V, 3) float64
        World positions (vertices duplicated along seams).
    faces : (F, 3) int32
    uv : (V, 2) float32
        Atlas coordinates in [0, 1]: x right, y *down* (image rows); USD st = (x, 1 - y).
    width, height : int
        Texture size in texels.
    texel_size : float
        Texel edge in scene units.
    chart : (H, W) bool
        Texels whose centre lies inside a triangle.
    texel_world : (H, W, 3) float32
        World position of each chart texel's centre (0 elsewhere).
    texel_normal : (H, W, 3) float32
        Unit geometric normal there.
    source_vertex : (V,) int64
        Original vertex of each atlas vertex.
    """

    name: str
    points: NDArray[np.float64]
    faces: NDArray[np.int32]
    uv: NDArray[np.float32]
    width: int
    height: int
    texel_size: float
    chart: NDArray[np.bool_]
    texel_world: NDArray[np.float32]
    texel_normal: NDArray[np.float32]
    source_vertex: NDArray[np.int64]
    kind: str = "room"

    @property
    def st(self) -> NDArray[np.float32]:
        """USD ``primvars:st`` (vertex): (x, 1 - y)."""
        return np.stack([self.uv[:, 0], 1.0 - self.uv[:, 1]], axis=1).astype(np.float32)


def texel_size_from_footprint(solid_angle: ArrayLike, distance: ArrayLike, cos: ArrayLike | None = None,
                              *, factor: float = 1.0, clamp: tuple[float, float] = (0.005, 0.25)) -> float:
    """Texel edge that matches the samples' footprint on the surfaces they hit.

    A panorama pixel of solid angle w seen at distance D covers about sqrt(w) D on a surface
    facing it (method notes, section 5: 2 pi D / W for a lat-long of width W). The texel is
    the median footprint over all hits times ``factor``, clamped to ``clamp`` (metres), so
    one capture position contributes about one sample per texel at normal incidence and every
    texel collects one sample from each position that sees it.
    """
    sa = np.asarray(solid_angle, dtype=np.float64).reshape(-1)
    d = np.asarray(distance, dtype=np.float64).reshape(-1)
    ok = np.isfinite(d) & (d > 0) & (sa > 0)
    if not ok.any():
        raise GeometryError("no radiance sample hits the geometry: cannot derive a texel size")
    f = np.sqrt(sa[ok]) * d[ok]
    return float(np.clip(np.median(f) * float(factor), *clamp))


def build_atlas(mesh: SurfaceMesh, texel_size: float, *, padding: int = 2, max_size: int = 8192) -> MeshAtlas:
    """Chart and pack a mesh with xatlas at ``texel_size`` and rasterise the charts.

    Raises
    ------
    GeometryError
        The mesh has no triangle with area (a degenerate atlas), or the atlas would exceed
        ``max_size`` texels on a side.
    """
    import xatlas

    pts = np.asarray(mesh.points, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    tri = pts[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    good = area > max(1e-12, 1e-6 * texel_size * texel_size)
    if not good.any():
        raise GeometryError(f"mesh {mesh.name!r} ({mesh.source}): every triangle has zero area; "
                            "xatlas cannot chart it (degenerate atlas)")
    if not good.all():
        log.warning("mesh %r: %d zero-area triangle(s) left out of the atlas", mesh.name, int((~good).sum()))
        faces = faces[good]
    h = float(texel_size)
    if not (math.isfinite(h) and h > 0):
        raise GeometryError(f"texel size must be a positive length, got {texel_size!r}")
    atlas = xatlas.Atlas()
    try:
        atlas.add_mesh(pts.astype(np.float32), faces.astype(np.uint32))
        co = xatlas.ChartOptions()
        po = xatlas.PackOptions()
        po.texels_per_unit = float(1.0 / h)
        po.padding = int(padding)
        po.bilinear = True
        po.bruteForce = False
        po.resolution = 0
        atlas.generate(co, po)
        vmap, idx, uv = (np.array(a) for a in atlas[0])
        w, hgt = int(atlas.width), int(atlas.height)
    finally:
        # xatlas' teardown races its own workers (a lost wakeup, a hung join): never destroy
        # an atlas right after use (xatlas_lifetime).
        retire(atlas)
        del atlas
    if w > max_size or hgt > max_size:
        raise GeometryError(f"mesh {mesh.name!r}: a {w}x{hgt} atlas at texel {h:g} exceeds {max_size}; "
                            "use a larger --texel-size")
    vmap = np.asarray(vmap, dtype=np.int64)
    new_pts = pts[vmap]
    new_faces = np.asarray(idx, dtype=np.int32).reshape(-1, 3)
    uv = np.asarray(uv, dtype=np.float32).reshape(-1, 2)
    chart, world, normal = _rasterise(new_pts, new_faces, uv, w, hgt)
    return MeshAtlas(mesh.name, new_pts, new_faces, uv, w, hgt, h, chart, world, normal, vmap, mesh.kind)


def _rasterise(pts: NDArray, faces: NDArray, uv: NDArray, w: int, h: int) -> tuple[NDArray, NDArray, NDArray]:
    chart = np.zeros((h, w), bool)
    world = np.zeros((h, w, 3), np.float32)
    normal = np.zeros((h, w, 3), np.float32)
    px = uv.astype(np.float64) * np.array([w, h])
    for f in faces:
        a, b, c = px[f]
        lo = np.floor(np.minimum(np.minimum(a, b), c)).astype(int)
        hi = np.ceil(np.maximum(np.maximum(a, b), c)).astype(int)
        lo = np.clip(lo, 0, [w - 1, h - 1])
        hi = np.clip(hi, 0, [w, h])
        xs = np.arange(lo[0], hi[0]) + 0.5
        ys = np.arange(lo[1], hi[1]) + 0.5
        if len(xs) == 0 or len(ys) == 0:
            continue
        gx, gy = np.meshgrid(xs, ys)
        den = (b[1] - c[1]) * (a[0] - c[0]) + (c[0] - b[0]) * (a[1] - c[1])
        if abs(den) < 1e-12:
            continue
        l0 = ((b[1] - c[1]) * (gx - c[0]) + (c[0] - b[0]) * (gy - c[1])) / den
        l1 = ((c[1] - a[1]) * (gx - c[0]) + (a[0] - c[0]) * (gy - c[1])) / den
        l2 = 1.0 - l0 - l1
        inside = (l0 >= -1e-9) & (l1 >= -1e-9) & (l2 >= -1e-9)
        if not inside.any():
            continue
        iy = (gy[inside] - 0.5).astype(int)
        ix = (gx[inside] - 0.5).astype(int)
        p = pts[f]
        wp = l0[inside, None] * p[0] + l1[inside, None] * p[1] + l2[inside, None] * p[2]
        n = np.cross(p[1] - p[0], p[2] - p[0])
        n = n / max(np.linalg.norm(n), 1e-300)
        chart[iy, ix] = True
        world[iy, ix] = wp
        normal[iy, ix] = n
    return chart, world, normal

