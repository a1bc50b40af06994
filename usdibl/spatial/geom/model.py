"""The scene model's types: point clouds, planes, surface meshes and the fitted scene.

Every step of :mod:`usdibl.spatial.geometry` passes these along: point clouds (SfM and depth
from focus) become planes, the planes a :class:`SceneGeometry` of :class:`SurfaceMesh` es.

Notes
-----
All arrays are world coordinates in the capture's units (metres by default), +Y up unless the
capture says Z.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["SOURCE_SFM", "SOURCE_FOCAL", "PointCloud", "Plane", "SurfaceMesh", "SceneGeometry", "merge_point_clouds"]

SOURCE_SFM = 0  #: a point triangulated from the ordinary HDR frames
SOURCE_FOCAL = 1  #: a point found by depth from focus in the focal volume
SOURCE_STEREO = 2  #: a point found by plane-sweep stereo on the probe images (:mod:`.stereo`)
#: Smallest cross-product length a face normal is divided by: keeps a degenerate (zero-area)
#: triangle's normal at zero instead of NaN.
_NORMAL_EPS = 1e-300



@dataclass(frozen=True)
class PointCloud:
    """Surface points with where they came from.

    Attributes
    ----------
    points : (N, 3) float64
        World positions.
    colors : (N, 3) float32
        Radiance seen at the point (nits): the HDR pixel for SfM points, the voxel mean for
        focal points.
    source : (N,) int8
        :data:`SOURCE_SFM` or :data:`SOURCE_FOCAL`.
    error : (N,) float32
        Reprojection error in pixels (SfM) or the log-luminance variance at the depth found
        (focal).
    stats : mapping
        What was measured (counts, reprojection error, pose check, timings).
    """

    points: NDArray[np.float64]
    colors: NDArray[np.float32]
    source: NDArray[np.int8]
    error: NDArray[np.float32]
    stats: Mapping[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @staticmethod
    def empty(stats: Mapping[str, Any] | None = None) -> "PointCloud":
        return PointCloud(np.zeros((0, 3)), np.zeros((0, 3), np.float32), np.zeros(0, np.int8),
                          np.zeros(0, np.float32), dict(stats or {}))


@dataclass(frozen=True)
class Plane:
    """A plane ``normal . x = offset`` (unit normal) with the indices of its inlier points."""

    normal: NDArray[np.float64]
    offset: float
    inliers: NDArray[np.int64]
    rms: float

    def distance(self, points: ArrayLike) -> NDArray[np.float64]:
        return np.asarray(points, dtype=np.float64) @ self.normal - self.offset


@dataclass(frozen=True)
class SurfaceMesh:
    """A triangle mesh of one surface of the model.

    Attributes
    ----------
    name : str
        A USD identifier (``floor``, ``wall_xneg``, ``box_00``, a user prim's name).
    points : (V, 3) float64
        World positions.
    faces : (F, 3) int32
        Triangles, wound so that ``(p1 - p0) x (p2 - p0)`` points to the side the surface is
        seen from (into the room for walls, out of boxes).
    kind : str
        ``room``, ``box``, ``remainder`` or ``user``.
    stats : mapping
        Support points, RMS, photo-consistency refinement, openings.
    source : str
        Where it came from (``auto`` or the user layer path and prim).
    """

    name: str
    points: NDArray[np.float64]
    faces: NDArray[np.int32]
    kind: str = "room"
    stats: Mapping[str, Any] = field(default_factory=dict)
    source: str = "auto"

    @property
    def area(self) -> float:
        p = self.points[self.faces]
        return float(0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum())

    def face_normals(self) -> NDArray[np.float64]:
        p = self.points[self.faces]
        c = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        return c / np.maximum(np.linalg.norm(c, axis=1, keepdims=True), _NORMAL_EPS)


@dataclass(frozen=True)
class SceneGeometry:
    """The modelled scene: meshes, the Manhattan frame and the room box, and what was measured.

    ``world_from_room`` (3x3) maps room-frame axes (x, up, z) to world; ``room_min`` and
    ``room_max`` are the room box in the room frame (None when no room was found).
    ``openings`` lists each cut opening: mesh name, world corners (4, 3), area.
    """

    meshes: tuple[SurfaceMesh, ...]
    world_from_room: NDArray[np.float64] = field(default_factory=lambda: np.eye(3))
    room_min: NDArray[np.float64] | None = None
    room_max: NDArray[np.float64] | None = None
    openings: tuple[Mapping[str, Any], ...] = ()
    stats: Mapping[str, Any] = field(default_factory=dict)

    def mesh(self, name: str) -> SurfaceMesh:
        for m in self.meshes:
            if m.name == name:
                return m
        raise KeyError(name)


def merge_point_clouds(clouds: Iterable[PointCloud]) -> PointCloud:
    """One cloud from several (stats merged by source name)."""
    parts = [c for c in clouds if c is not None]
    if not parts:
        return PointCloud.empty()
    stats: dict[str, Any] = {}
    for c in parts:
        stats.update(c.stats)
    return PointCloud(np.concatenate([c.points for c in parts]), np.concatenate([c.colors for c in parts]),
                      np.concatenate([c.source for c in parts]), np.concatenate([c.error for c in parts]), stats)
