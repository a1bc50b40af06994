"""Step 2, casting: every sample's ray against all meshes and the area lights (Embree).

References
----------
Wald, I. et al. (2014). Embree: a kernel framework for efficient CPU ray tracing. ACM TOG 33(4).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..geometry import GeometryError
from ..light import AreaLight
from .atlas import MeshAtlas

__all__ = ["HIT_NONE", "HIT_MESH", "HIT_LIGHT", "Hits", "Caster"]

HIT_NONE = -1  #: the ray left the model
HIT_MESH = 0  #: the ray hit a mesh (target = mesh index)
HIT_LIGHT = 1  #: the ray hit an area light (target = light index)

#: Rays cast per Embree call (2^18: about 10 MB of ray and hit buffers at a time).
CAST_BLOCK = 1 << 18


@dataclass(frozen=True)
class Hits:
    """Nearest hits of N rays: kind (HIT_*), target index, triangle (within the target),
    barycentrics (u, v) (Embree: p = (1 - u - v) p0 + u p1 + v p2), distance and |n . d|."""

    kind: NDArray[np.int8]
    target: NDArray[np.int32]
    tri: NDArray[np.int64]
    bary: NDArray[np.float32]
    distance: NDArray[np.float32]
    cos: NDArray[np.float32]


class Caster:
    """Embree scene of the atlas meshes and the area lights (two triangles each).

    Parameters
    ----------
    atlases : sequence of MeshAtlas
    lights : sequence of AreaLight
    """

    def __init__(self, atlases: Sequence[MeshAtlas], lights: Sequence[AreaLight] = ()) -> None:
        from embreex import rtcore as rtc
        from embreex import rtcore_scene as rtcs
        from embreex.mesh_construction import TriangleMesh

        tris, kind, target, local = [], [], [], []
        for i, a in enumerate(atlases):
            t = a.points[a.faces]
            tris.append(t)
            kind.append(np.full(len(t), HIT_MESH, np.int8))
            target.append(np.full(len(t), i, np.int32))
            local.append(np.arange(len(t)))
        for i, light in enumerate(lights):
            t = light.triangles()
            tris.append(t)
            kind.append(np.full(len(t), HIT_LIGHT, np.int8))
            target.append(np.full(len(t), i, np.int32))
            local.append(np.arange(len(t)))
        if not tris:
            raise GeometryError("nothing to cast against: no meshes and no lights")
        self.tri = np.concatenate(tris).astype(np.float64)
        self.kind = np.concatenate(kind)
        self.target = np.concatenate(target)
        self.local = np.concatenate(local).astype(np.int64)
        n = np.cross(self.tri[:, 1] - self.tri[:, 0], self.tri[:, 2] - self.tri[:, 0])
        self.normal = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        self._device = rtc.EmbreeDevice()
        self._scene = rtcs.EmbreeScene(self._device)
        TriangleMesh(self._scene, self.tri.astype(np.float32))

    def cast(self, origins: ArrayLike, dirs: ArrayLike, block: int = CAST_BLOCK) -> Hits:
        """Nearest hit of every ray (origins (N, 3), unit dirs (N, 3))."""
        o = np.ascontiguousarray(np.asarray(origins, dtype=np.float32).reshape(-1, 3))
        d = np.ascontiguousarray(np.asarray(dirs, dtype=np.float32).reshape(-1, 3))
        n = len(o)
        kind = np.full(n, HIT_NONE, np.int8)
        target = np.full(n, -1, np.int32)
        tri = np.full(n, -1, np.int64)
        bary = np.zeros((n, 2), np.float32)
        dist = np.full(n, np.inf, np.float32)
        cos = np.zeros(n, np.float32)
        for a in range(0, n, block):
            b = min(n, a + block)
            res = self._scene.run(o[a:b], d[a:b], output=1)
            prim = np.asarray(res["primID"]).astype(np.int64)
            ok = prim >= 0
            p = prim[ok]
            sl = np.arange(a, b)[ok]
            kind[sl] = self.kind[p]
            target[sl] = self.target[p]
            tri[sl] = self.local[p]
            bary[sl, 0] = np.asarray(res["u"])[ok]
            bary[sl, 1] = np.asarray(res["v"])[ok]
            dist[sl] = np.asarray(res["tfar"])[ok]
            cos[sl] = np.abs(np.einsum("ij,ij->i", self.normal[p], d[sl].astype(np.float64)))
        return Hits(kind, target, tri, bary, dist, cos)

