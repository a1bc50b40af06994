"""Structure from motion at known poses: SIFT features of the ordinary HDR frames, triangulated.

:func:`sfm_point_cloud` runs COLMAP (pycolmap) without solving for poses, in steps:

1. the frames are read, repaired, converted to the working space and tone-mapped to 8 bit
   (:func:`~usdibl.spatial.geom.features.tonemap_for_features`);
2. COLMAP extracts SIFT features (one camera per intrinsics group);
3. the pose check: mutual-nearest-neighbour matches with a strict ratio test and no geometry
   (COLMAP's RANSAC verification locks onto repeated wall patterns and cannot judge the poses)
   are scored against the known epipolar geometry (:func:`~usdibl.spatial.geom.epipolar.pose_check`);
4. matches guided by the known poses (candidates within ``max_epipolar_px`` of the epipolar
   line, mutual nearest neighbours with Lowe's ratio test) are written to the database as
   verified two-view geometries;
5. ``pycolmap.triangulate_points`` triangulates with ``fix_existing_frames`` and no
   intrinsics refinement, two-view tracks included; the poses are checked unchanged;
6. the points, their errors, track lengths and HDR colours are collected and filtered by
   reprojection error.

References
----------
Schönberger, J. L., Frahm, J.-M. (2016). Structure-from-motion revisited. CVPR.

Lowe, D. G. (2004). Distinctive image features from scale-invariant keypoints. IJCV 60(2),
91-110 (the ratio test).

Hartley, R., Zisserman, A. (2004). Multiple View Geometry in Computer Vision, 2nd ed.,
section 11.4.3 (Sampson distance).
"""
from __future__ import annotations

import logging
import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from ...capture.colour import WORKING_SPACE
from ...errors import FrameError
from .epipolar import PoseCheck, cam_from_world, fundamental, guided_matches, pose_check
from .features import tonemap_for_features, write_feature_png
from .model import SOURCE_SFM, PointCloud

__all__ = ["sfm_point_cloud", "bilinear"]

log = logging.getLogger(__name__)

#: COLMAP's SIFT peak (contrast) threshold: a third of its default 0.0067, because the
#: contrast-normalised interior frames are smooth and the default finds too few features.
SIFT_PEAK_THRESHOLD = 0.002
#: COLMAP feature-extraction threads. One: with two, the same capture gave 621, 623 and 629
#: triangulated points in three runs (and from them another room box, other openings and lights),
#: with one the same 623 every time; the extraction of 12 small frames costs about 0.4 s more.
#: Triangulation keeps the caller's threads (three runs identical with two).
EXTRACTION_THREADS = 1
#: Lowe's ratio of the guided matches: looser than the pose check's, since the epipolar
#: constraint already removes most wrong candidates.
GUIDED_RATIO = 0.85
#: Fewest guided matches for an image pair to be written to the database.
MIN_GUIDED_MATCHES = 4
#: Largest change of a fixed camera pose (cam_from_world entries) that triangulation may make
#: without a warning: float64 round-off of the pose conversion, nothing more.
POSE_CHANGE_TOLERANCE = 1e-6
#: COLMAP's (glog's) minimum log level while it runs: 2 = errors only (its INFO lines per image
#: would drown the stage's own log).
_COLMAP_LOG_LEVEL = 2


@dataclass(frozen=True)
class _Features:
    """What COLMAP's database holds after feature extraction, indexed for matching."""

    images: Mapping[str, Any]            # image name -> pycolmap.Image (with image_id, camera_id)
    cameras: Sequence[Any]               # pycolmap cameras
    index_of: Mapping[int, int]          # image_id -> index in the manifest's cameras
    keypoints: Mapping[int, NDArray]     # image_id -> (K, 2) pixel positions
    descriptors: Mapping[int, NDArray]   # image_id -> (K, 128) SIFT descriptors


def bilinear(img: NDArray, xy: NDArray) -> NDArray[np.float32]:
    """Bilinear lookup of an (H, W, C) image at pixel positions (N, 2) (pixel centres at +0.5)."""
    h, w = img.shape[:2]
    x = np.clip(xy[:, 0] - 0.5, 0, w - 1)
    y = np.clip(xy[:, 1] - 0.5, 0, h - 1)
    x0 = np.minimum(np.floor(x).astype(int), w - 2 if w > 1 else 0)
    y0 = np.minimum(np.floor(y).astype(int), h - 2 if h > 1 else 0)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    return (img[y0, x0] * (1 - fx) * (1 - fy) + img[y0, x1] * fx * (1 - fy) + img[y1, x0] * (1 - fx) * fy
            + img[y1, x1] * fx * fy).astype(np.float32)


def _feature_images(capture, cams: Sequence, working_space: str, images_dir: Path
                    ) -> tuple[list[NDArray[np.float32]], list[str]]:
    """Step 1: every frame read, checked, repaired, converted and written as an 8-bit PNG."""
    from ...capture.colour import canonical_name, convert
    from ...capture.frames import apply_pixel_policy, read_image

    src_space = canonical_name(capture.color_space)
    hdr: list[NDArray[np.float32]] = []
    names: list[str] = []
    for i, cam in enumerate(cams):
        img = read_image(cam.image)
        if img.shape[:2] != (cam.height, cam.width):
            raise FrameError(f"{cam.image}: image is {img.shape[1]}x{img.shape[0]} but the manifest "
                             f"{capture.path} says {cam.width}x{cam.height} (cameras[{i}])")
        img, _ = apply_pixel_policy(img, "repair", str(cam.image))
        if src_space != canonical_name(working_space):
            img = convert(img, src_space, working_space)
        hdr.append(img)
        name = f"cam_{i:04d}.png"
        write_feature_png(images_dir / name, tonemap_for_features(img, working_space))
        names.append(name)
    return hdr, names


def _extract_features(db_path: Path, images_dir: Path, cams: Sequence, names: Sequence[str],
                      max_features: int) -> None:
    """Step 2: COLMAP SIFT features, one PINHOLE camera per group of equal intrinsics, on
    :data:`EXTRACTION_THREADS` thread(s) (more made the point cloud differ run to run)."""
    import pycolmap

    groups: dict[tuple, list[int]] = {}
    for i, cam in enumerate(cams):
        groups.setdefault((cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy), []).append(i)
    ext = pycolmap.FeatureExtractionOptions()
    ext.num_threads = EXTRACTION_THREADS
    ext.sift.max_num_features = int(max_features)
    ext.sift.peak_threshold = SIFT_PEAK_THRESHOLD
    for (w, h, fx, fy, cx, cy), members in groups.items():
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = "PINHOLE"
        reader.camera_params = f"{fx!r},{fy!r},{cx!r},{cy!r}"
        pycolmap.extract_features(db_path, images_dir, image_names=[names[i] for i in members],
                                  camera_mode=pycolmap.CameraMode.PER_IMAGE, reader_options=reader,
                                  extraction_options=ext, device=pycolmap.Device.cpu)


def _read_features(db_path: Path, names: Sequence[str], capture) -> _Features:
    """Step 2 (read back): images, cameras, keypoints and descriptors from the database."""
    import pycolmap

    with pycolmap.Database.open(db_path) as db:
        images = {im.name: im for im in db.read_all_images()}
        db_cameras = db.read_all_cameras()
        if set(images) != set(names):
            raise FrameError(f"{capture.path}: COLMAP could not read every frame "
                             f"({len(images)} of {len(names)} imported)")
        index_of = {images[n].image_id: i for i, n in enumerate(names)}
        kps = {iid: db.read_keypoints(iid)[:, :2].astype(np.float64) for iid in index_of}
        descs = {iid: np.asarray(db.read_descriptors(iid).data) for iid in index_of}
    return _Features(images, db_cameras, index_of, kps, descs)


def _check_poses(capture, feats: _Features, cams: Sequence, threshold_px: float) -> PoseCheck:
    """Step 3: the pose check, logged (a warning with the worst cameras when it fails)."""
    check = pose_check(sorted(feats.index_of), feats.index_of, feats.keypoints, feats.descriptors, cams,
                       threshold_px)
    if not check.determined:
        log.info("%s: too few distinctive matches (%d near the epipolar lines) to check the camera poses",
                 capture.path, check.matches_in_window)
    if not check.ok:
        worst = sorted(((k, v) for k, v in check.per_camera.items()
                        if math.isfinite(v) and check.per_camera_matches.get(k, 0) >= check.min_matches),
                       key=lambda kv: -kv[1])[:3]
        log.warning("%s: the camera poses disagree with the images: distinctive matches lie a median %.2f px "
                    "(Sampson) from the epipolar lines of the known poses (threshold %.2f px; %d matches within "
                    "%.0f px, %d pairs); worst cameras %s", capture.path, check.median_px,
                    threshold_px, check.matches_in_window, check.window_px, check.pairs,
                    ", ".join(f"cameras[{k}] {v:.2f} px" for k, v in worst))
    return check


def _write_guided_matches(db_path: Path, feats: _Features, cams: Sequence, max_epipolar_px: float) -> int:
    """Step 4: matches guided by the known poses, written as verified two-view geometries."""
    import pycolmap

    ids = sorted(feats.index_of)
    kps, descs = feats.keypoints, feats.descriptors
    n_matches = 0
    with pycolmap.Database.open(db_path) as db:
        for a in range(len(ids)):
            for b in range(a + 1, len(ids)):
                i1, i2 = ids[a], ids[b]
                f = fundamental(cams[feats.index_of[i1]], cams[feats.index_of[i2]])
                m = guided_matches(descs[i1], descs[i2], kps[i1], kps[i2], f, max_epipolar_px, GUIDED_RATIO)
                if len(m) < MIN_GUIDED_MATCHES:
                    continue
                db.write_matches(i1, i2, m)
                tvg = pycolmap.TwoViewGeometry()
                tvg.config = pycolmap.TwoViewGeometryConfiguration.UNCALIBRATED
                tvg.F = f
                tvg.inlier_matches = m
                db.write_two_view_geometry(i1, i2, tvg)
                n_matches += len(m)
    return n_matches


def _triangulate(db_path: Path, work: Path, feats: _Features, cams: Sequence, names: Sequence[str], threads: int,
                 seed: int) -> tuple[Any, float]:
    """Step 5: triangulation with every frame fixed; the reconstruction and the largest pose change."""
    import pycolmap

    rec = pycolmap.Reconstruction()
    for c in feats.cameras:
        rec.add_camera_with_trivial_rig(c)
    for name in names:
        im = feats.images[name]
        cam = cams[feats.index_of[im.image_id]]
        rec.add_image_with_trivial_frame(pycolmap.Image(name=name, camera_id=im.camera_id, image_id=im.image_id),
                                         pycolmap.Rigid3d(cam_from_world(cam.world_from_camera)))
    opts = pycolmap.IncrementalPipelineOptions()
    opts.num_threads = int(threads)
    opts.fix_existing_frames = True
    opts.ba_refine_focal_length = False
    opts.ba_refine_principal_point = False
    opts.ba_refine_extra_params = False
    opts.triangulation.ignore_two_view_tracks = False
    opts.random_seed = int(seed)
    out = pycolmap.triangulate_points(rec, db_path, work / "images", work / "sparse", options=opts,
                                      refine_intrinsics=False)
    moved = 0.0
    for im in out.images.values():
        cam = cams[feats.index_of[im.image_id]]
        moved = max(moved, float(np.abs(np.asarray(im.cam_from_world().matrix()) -
                                        cam_from_world(cam.world_from_camera)).max()))
    if moved > POSE_CHANGE_TOLERANCE:
        log.warning("COLMAP moved a fixed camera pose by up to %.3g during triangulation", moved)
    return out, moved


def _collect_points(out, hdr: Sequence[NDArray], index_of: Mapping[int, int]
                    ) -> tuple[NDArray[np.float64], NDArray[np.float32], NDArray[np.int32], NDArray[np.float32]]:
    """Step 6: points (N, 3), reprojection errors, track lengths and HDR colours (first observation)."""
    pts, err, track, cols = [], [], [], []
    for p in out.points3D.values():
        pts.append(np.asarray(p.xyz, dtype=np.float64))
        err.append(float(p.error))
        track.append(p.track.length())
        el = p.track.elements[0]
        im = out.images[el.image_id]
        xy = np.asarray(im.points2D[el.point2D_idx].xy, dtype=np.float64)[None]
        cols.append(bilinear(hdr[index_of[el.image_id]], xy)[0])
    return (np.asarray(pts, dtype=np.float64).reshape(-1, 3), np.asarray(err, dtype=np.float32),
            np.asarray(track, dtype=np.int32), np.asarray(cols, dtype=np.float32).reshape(-1, 3))


def _sfm_stats(n_frames: int, n_features: Sequence[int], n_matches: int, points: NDArray, errors: NDArray,
               tracks: NDArray, keep: NDArray, check: PoseCheck, moved: float) -> dict[str, Any]:
    """What :func:`sfm_point_cloud` measured (its ``stats["sfm"]``)."""
    import pycolmap

    return {
        "frames": n_frames,
        "features_per_frame_median": float(np.median(n_features)),
        "guided_matches": int(n_matches),
        "triangulated": int(len(points)),
        "kept": int(keep.sum()),
        "mean_reprojection_error_px": float(errors[keep].mean()) if keep.any() else float("nan"),
        "median_reprojection_error_px": float(np.median(errors[keep])) if keep.any() else float("nan"),
        "mean_track_length": float(tracks[keep].mean()) if keep.any() else 0.0,
        "pose_check": check.as_dict(),
        "max_pose_change": moved,
        "library": f"pycolmap {pycolmap.__version__} (COLMAP {pycolmap.COLMAP_version})",
    }


def _scratch(work_dir: str | os.PathLike) -> Path:
    """An empty scratch folder with ``images/``; COLMAP's own log quietened."""
    import pycolmap

    work = Path(work_dir)
    shutil.rmtree(work, ignore_errors=True)
    (work / "images").mkdir(parents=True)
    try:
        pycolmap.logging.minloglevel = _COLMAP_LOG_LEVEL
    except AttributeError:  # pragma: no cover - older pycolmap
        pass
    return work


def sfm_point_cloud(
    capture,
    work_dir: str | os.PathLike,
    *,
    working_space: str = WORKING_SPACE,
    max_features: int = 4000,
    max_epipolar_px: float = 2.0,
    pose_threshold_px: float = 1.0,
    max_reprojection_px: float = 2.0,
    threads: int = 2,
    seed: int = 0,
) -> PointCloud:
    """Triangulate SIFT features of the capture's ordinary HDR frames at their known poses.

    Parameters
    ----------
    capture : usdibl.capture.manifest.Capture
        With ``cameras`` (ordinary HDR frames with intrinsics and world_from_camera).
    work_dir : path-like
        Scratch folder for the 8-bit images and COLMAP's database (created, then removed).
    working_space : str
        Working colour space the HDR frames are converted to.
    max_features : int
        SIFT features per frame.
    max_epipolar_px : float
        Guided matching keeps candidates this close to the known epipolar line.
    pose_threshold_px : float
        Largest median Sampson distance (pixels) of distinctive matches near their epipolar
        lines (see :class:`PoseCheck`) at which the poses agree with the images; beyond it,
        overall or for one camera, a warning gives the numbers (``stats["pose_check"]``).
    max_reprojection_px : float
        Triangulated points with a larger mean reprojection error are dropped.
    threads : int
        COLMAP threads.

    Returns
    -------
    PointCloud
        ``source`` all :data:`SOURCE_SFM`; ``stats["sfm"]`` holds the frame, feature, match
        and point counts, the mean and median reprojection error (px), the mean track length
        and the pose check.

    Raises
    ------
    FrameError
        A frame is missing or unreadable (names the file).

    Notes
    -----
    The steps, why each is done so, and the references are in this module's docstring.
    """
    cams = list(capture.cameras)
    if not cams:
        return PointCloud.empty({"sfm": {"frames": 0}})
    work = _scratch(work_dir)
    hdr, names = _feature_images(capture, cams, working_space, work / "images")
    db_path = work / "features.db"
    _extract_features(db_path, work / "images", cams, names, max_features)
    feats = _read_features(db_path, names, capture)
    n_features = [len(feats.keypoints[feats.images[n].image_id]) for n in names]
    check = _check_poses(capture, feats, cams, pose_threshold_px)
    n_matches = _write_guided_matches(db_path, feats, cams, max_epipolar_px)
    out, moved = _triangulate(db_path, work, feats, cams, names, threads, seed)
    points, errors, tracks, colors = _collect_points(out, hdr, feats.index_of)
    shutil.rmtree(work, ignore_errors=True)
    keep = errors <= max_reprojection_px
    stats = _sfm_stats(len(cams), n_features, n_matches, points, errors, tracks, keep, check, moved)
    log.info("SfM at known poses: %d frames, %d guided matches, %d points (mean reprojection error %.2f px), "
             "pose check %.2f px over %d pairs", len(cams), n_matches, int(keep.sum()),
             stats["mean_reprojection_error_px"], check.median_px, check.pairs)
    return PointCloud(points[keep], colors[keep], np.full(int(keep.sum()), SOURCE_SFM, np.int8), errors[keep],
                      {"sfm": stats})
