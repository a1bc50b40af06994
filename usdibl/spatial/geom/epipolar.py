"""Epipolar geometry of the known camera poses: fundamental matrices, matching, the pose check.

SfM here never solves for poses: the manifest's poses give every pair's fundamental matrix,
which guides the matching (:func:`guided_matches`) and judges the poses against distinctive,
geometry-free matches (:func:`pose_check`, :class:`PoseCheck`).

Notes
-----
COLMAP cameras look down +Z with +Y down; USD (and the manifest) cameras look down -Z with +Y
up, so ``cam_from_world = (world_from_camera @ diag(1, -1, -1, 1))^-1``.

References
----------
Hartley, R., Zisserman, A. (2004). Multiple View Geometry in Computer Vision, 2nd ed.,
section 11.4.3 (Sampson distance).

Lowe, D. G. (2004). Distinctive image features from scale-invariant keypoints. IJCV 60(2),
91-110 (the ratio test).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["PoseCheck", "cam_from_world", "fundamental", "sampson", "guided_matches", "distinctive_matches",
           "pose_check", "POSE_WINDOW_PX", "POSE_MIN_MATCHES"]

#: Matches farther than this from their epipolar lines (pixels) are left out of the pose check's
#: median: wrong matches (repeated wall patterns) spread over the whole image, true ones sit
#: within a pixel or two when the poses are right, and within this when they are a little off.
POSE_WINDOW_PX = 10.0
#: Fewest matches in the window for a camera's own median to be reported as meaningful.
POSE_MIN_MATCHES = 5
#: A camera alone is judged bad only with at least this many matches in the window...
_CAMERA_MIN_MATCHES = 10
#: ...and a median beyond this multiple of the threshold (it is judged on fewer matches).
_CAMERA_THRESHOLD_FACTOR = 2.0
#: Lowe's ratio of the pose check's geometry-free matches: strict, so that what survives is
#: distinctive (0.8 is Lowe's usual value; with no geometry to help, stricter).
_DISTINCT_RATIO = 0.7
#: Fewest distinctive matches for an image pair to enter the pose check (the eight-point minimum).
_MIN_PAIR_MATCHES = 8
#: Largest descriptor distance of a guided match (unit SIFT vectors, distance in [0, 2]).
_MAX_DESCRIPTOR_DISTANCE = 0.7
#: Smallest descriptor norm divided by (a zero descriptor stays zero).
_DESCRIPTOR_EPS = 1e-12
#: Smallest denominator of the Sampson and epipolar distances (no division by zero at an epipole).
_DISTANCE_EPS = 1e-300


@dataclass(frozen=True)
class PoseCheck:
    """How well the known camera poses agree with the images.

    ``median_px`` is the median Sampson distance (pixels), under the known poses, of the
    distinctive geometry-free SIFT matches (mutual nearest neighbours, ratio 0.7) that lie
    within ``window_px`` of their epipolar lines; ``per_camera`` the same per camera (index in
    the manifest's ``cameras``), ``per_camera_matches`` how many matches each has in the
    window; ``fraction`` the share of all ``matches`` within ``threshold_px``; ``pairs`` the
    image pairs with at least 8 matches.
    """

    median_px: float
    per_camera: Mapping[int, float]
    pairs: int
    threshold_px: float
    fraction: float = float("nan")
    per_camera_matches: Mapping[int, int] = field(default_factory=dict)
    window_px: float = POSE_WINDOW_PX
    matches: int = 0
    matches_in_window: int = 0
    min_matches: int = POSE_MIN_MATCHES

    @property
    def bad_cameras(self) -> list[int]:
        # a camera alone is judged on fewer matches: it must be off by twice the threshold
        return [k for k, v in self.per_camera.items()
                if self.per_camera_matches.get(k, 0) >= max(self.min_matches, _CAMERA_MIN_MATCHES)
                and v > _CAMERA_THRESHOLD_FACTOR * self.threshold_px]

    #: fewer matches near the epipolar lines than this and the check cannot tell (ok, undetermined)
    min_window_matches: int = 50

    @property
    def determined(self) -> bool:
        return bool(self.pairs and math.isfinite(self.median_px) and self.matches_in_window >= self.min_window_matches)

    @property
    def ok(self) -> bool:
        if not self.determined:
            return True
        return self.median_px <= self.threshold_px and not self.bad_cameras

    def as_dict(self) -> dict[str, Any]:
        return {"median_epipolar_px": self.median_px, "window_px": self.window_px,
                "fraction_within_threshold": self.fraction, "pairs": self.pairs, "matches": self.matches,
                "matches_in_window": self.matches_in_window, "threshold_px": self.threshold_px, "ok": self.ok,
                "determined": self.determined,
                "bad_cameras": self.bad_cameras,
                "per_camera_median_px": {str(k): v for k, v in self.per_camera.items()},
                "per_camera_matches": {str(k): v for k, v in self.per_camera_matches.items()}}


def cam_from_world(world_from_camera: ArrayLike) -> NDArray[np.float64]:
    """COLMAP 3x4 cam_from_world of a manifest (USD-convention) world_from_camera."""
    m = np.asarray(world_from_camera, dtype=np.float64)
    r_wc = m[:3, :3] @ np.diag([1.0, -1.0, -1.0])
    r = r_wc.T
    return np.hstack([r, (-r @ m[:3, 3])[:, None]])


def intrinsics(cam) -> NDArray[np.float64]:
    """The pinhole calibration matrix K of a manifest camera."""
    return np.array([[cam.fx, 0.0, cam.cx], [0.0, cam.fy, cam.cy], [0.0, 0.0, 1.0]])


def fundamental(cam1, cam2) -> NDArray[np.float64]:
    """F with x2^T F x1 = 0 (pixels) from the known poses and intrinsics."""
    p1, p2 = cam_from_world(cam1.world_from_camera), cam_from_world(cam2.world_from_camera)
    r = p2[:, :3] @ p1[:, :3].T
    t = p2[:, 3] - r @ p1[:, 3]
    tx = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    return np.linalg.inv(intrinsics(cam2)).T @ tx @ r @ np.linalg.inv(intrinsics(cam1))


def sampson(f: NDArray, x1: NDArray, x2: NDArray) -> NDArray[np.float64]:
    """Sampson distance (pixels) of correspondences x1 (N, 2) -> x2 (N, 2) under F."""
    h1 = np.c_[x1, np.ones(len(x1))]
    h2 = np.c_[x2, np.ones(len(x2))]
    fx1 = h1 @ f.T
    ftx2 = h2 @ f
    num = np.sum(h2 * fx1, axis=1) ** 2
    den = fx1[:, 0] ** 2 + fx1[:, 1] ** 2 + ftx2[:, 0] ** 2 + ftx2[:, 1] ** 2
    return np.sqrt(num / np.maximum(den, _DISTANCE_EPS))


def epipolar_distance_matrix(f: NDArray, x1: NDArray, x2: NDArray) -> NDArray[np.float32]:
    """(N1, N2) symmetric epipolar distance in pixels between every keypoint pair."""
    h1 = np.c_[x1, np.ones(len(x1))]
    h2 = np.c_[x2, np.ones(len(x2))]
    l2 = h1 @ f.T  # lines in image 2
    l1 = h2 @ f    # lines in image 1
    n2 = np.maximum(np.hypot(l2[:, 0], l2[:, 1]), _DISTANCE_EPS)
    n1 = np.maximum(np.hypot(l1[:, 0], l1[:, 1]), _DISTANCE_EPS)
    alg = h1 @ f.T @ h2.T  # (N1, N2): x2^T F x1
    return (np.abs(alg) * 0.5 * (1.0 / n2[:, None] + 1.0 / n1[None, :])).astype(np.float32)


def guided_matches(desc1: NDArray, desc2: NDArray, x1: NDArray, x2: NDArray, f: NDArray,
                    max_epipolar_px: float, max_ratio: float) -> NDArray[np.uint32]:
    """Mutual nearest neighbours among descriptors near each other's epipolar line."""
    if len(x1) == 0 or len(x2) == 0:
        return np.zeros((0, 2), np.uint32)
    d1 = desc1.astype(np.float32)
    d2 = desc2.astype(np.float32)
    d1 /= np.maximum(np.linalg.norm(d1, axis=1, keepdims=True), _DESCRIPTOR_EPS)
    d2 /= np.maximum(np.linalg.norm(d2, axis=1, keepdims=True), _DESCRIPTOR_EPS)
    dist = np.sqrt(np.maximum(2.0 - 2.0 * (d1 @ d2.T), 0.0))
    dist[epipolar_distance_matrix(f, x1, x2) > max_epipolar_px] = np.inf
    if dist.shape[1] < 2:
        return np.zeros((0, 2), np.uint32)
    part = np.partition(dist, 1, axis=1)
    best, second = part[:, 0], part[:, 1]
    j = np.argmin(dist, axis=1)
    i_back = np.argmin(dist, axis=0)
    i = np.arange(len(j))
    ok = np.isfinite(best) & (best < max_ratio * second) & (i_back[j] == i) & (best < _MAX_DESCRIPTOR_DISTANCE)
    return np.stack([i[ok], j[ok]], axis=1).astype(np.uint32)


def distinctive_matches(desc1: NDArray, desc2: NDArray, max_ratio: float = _DISTINCT_RATIO) -> NDArray[np.int64]:
    """Mutual nearest neighbours passing a strict ratio test, with no geometry at all."""
    if len(desc1) < 2 or len(desc2) < 2:
        return np.zeros((0, 2), np.int64)
    d1 = desc1.astype(np.float32)
    d2 = desc2.astype(np.float32)
    d1 /= np.maximum(np.linalg.norm(d1, axis=1, keepdims=True), _DESCRIPTOR_EPS)
    d2 /= np.maximum(np.linalg.norm(d2, axis=1, keepdims=True), _DESCRIPTOR_EPS)
    dist = np.sqrt(np.maximum(2.0 - 2.0 * (d1 @ d2.T), 0.0))
    part = np.partition(dist, 1, axis=1)
    j = np.argmin(dist, axis=1)
    i = np.arange(len(j))
    ok = (part[:, 0] < max_ratio * part[:, 1]) & (np.argmin(dist, axis=0)[j] == i)
    return np.stack([i[ok], j[ok]], axis=1)


def pose_check(ids: Sequence[int], index_of: Mapping[int, int], kps: Mapping[int, NDArray],
               descs: Mapping[int, NDArray], cams: Sequence, threshold_px: float,
               window_px: float = POSE_WINDOW_PX, min_matches: int = POSE_MIN_MATCHES) -> PoseCheck:
    """Agreement of the known poses with distinctive, geometry-free matches.

    Every pair's mutual-nearest-neighbour SIFT matches with a strict ratio test (0.7) are
    scored by their Sampson distance to the epipolar geometry of the known poses. True
    matches sit within a fraction of a pixel of their epipolar lines when the poses are right;
    wrong matches (repeated wall patterns) spread over the whole image. The statistic is the
    median Sampson distance of the matches within ``window_px`` (a robust location of the
    true-match peak, blind to the spread-out wrong ones): it grows with the pose error. The
    poses disagree with the images when it exceeds ``threshold_px`` overall, or twice that for a
    camera with at least 10 matches in the window.
    """
    errs: list[NDArray] = []
    per_cam: dict[int, list[NDArray]] = {}
    pairs = 0
    for a in range(len(ids)):
        for b in range(a + 1, len(ids)):
            i1, i2 = ids[a], ids[b]
            m = distinctive_matches(descs[i1], descs[i2])
            if len(m) < _MIN_PAIR_MATCHES:
                continue
            c1, c2 = index_of[i1], index_of[i2]
            e = sampson(fundamental(cams[c1], cams[c2]), kps[i1][m[:, 0]], kps[i2][m[:, 1]])
            errs.append(e)
            per_cam.setdefault(c1, []).append(e)
            per_cam.setdefault(c2, []).append(e)
            pairs += 1
    if not errs:
        return PoseCheck(float("nan"), {}, 0, threshold_px)
    allv = np.concatenate(errs)
    win = allv[allv <= window_px]
    cam_med: dict[int, float] = {}
    cam_n: dict[int, int] = {}
    for k, v in sorted(per_cam.items()):
        vv = np.concatenate(v)
        vv = vv[vv <= window_px]
        cam_n[k] = int(len(vv))
        cam_med[k] = float(np.median(vv)) if len(vv) else float("nan")
    return PoseCheck(float(np.median(win)) if len(win) else float("nan"), cam_med, pairs, threshold_px,
                     float(np.mean(allv <= threshold_px)), cam_n, window_px, int(len(allv)), int(len(win)),
                     min_matches)
