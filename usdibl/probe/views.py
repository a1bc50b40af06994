"""A capture's probe frame unwarped with everything the manifest says about it: the hold-out
mask (``probe.mask``) and, where there is one, the second view (``probe.second_view``),
merged with :func:`usdibl.probe.mask.merge_two_views` (the classic two-ball merge)."""
from __future__ import annotations

import dataclasses

import numpy as np

from ..capture.colour import WORKING_SPACE
from ..capture.frames import load_probe_frame
from ..capture.manifest import Capture
from ..capture.mask import probe_keep
from .mask import merge_two_views
from .resample import DEFAULT_MASK_POLAR_DEG, Unwarped, resample_latlong, unwarp_mirrorball

__all__ = ["second_view_capture", "unwarp_frame", "with_second_view"]


def second_view_capture(capture: Capture) -> Capture | None:
    """The capture as its second view sees it (that view's images, ball and mask; the same
    encoding, exposures and colour space), or None without a second view."""
    sv = capture.probe.second_view
    if sv is None:
        return None
    probe = dataclasses.replace(capture.probe, images=sv.images, mirrorball=sv.mirrorball, mask=sv.mask,
                                second_view=None)
    return dataclasses.replace(capture, probe=probe)


def unwarp_frame(capture: Capture, index: int, width: int, *, source_from_target=np.eye(3), supersample: int = 2,
                 mask_polar_deg: float = DEFAULT_MASK_POLAR_DEG, policy: str = "repair",
                 working_space: str = WORKING_SPACE, threads: int = 0) -> Unwarped:
    """Probe frame ``index`` as a ``width`` x ``width/2`` lat-long in the target frame
    (``source_from_target``: target -> the first view's probe frame), masked, and merged with
    the second view where the manifest has one."""
    rot = np.asarray(source_from_target, dtype=np.float64)[:3, :3]
    a = _unwarp_one(capture, index, width, rot, supersample, mask_polar_deg, policy, working_space, threads)
    return with_second_view(capture, index, a, rot, width, supersample=supersample, mask_polar_deg=mask_polar_deg,
                            policy=policy, working_space=working_space, threads=threads)


def _unwarp_one(capture: Capture, index: int, width: int, rot: np.ndarray, supersample: int, mask_polar_deg: float,
                policy: str, working_space: str, threads: int) -> Unwarped:
    img, _, _ = load_probe_frame(capture, index, policy, working_space, digest="none")
    keep = probe_keep(capture, img.shape[:2])
    if capture.probe.projection == "mirrorball":
        return unwarp_mirrorball(img, capture.probe.mirrorball, width, source_from_target=rot, supersample=supersample,
                                 mask_polar_deg=mask_polar_deg, threads=threads, keep=keep)
    return resample_latlong(img, width, source_from_target=rot, supersample=supersample, threads=threads, keep=keep)


def with_second_view(capture: Capture, index: int, a: Unwarped, source_from_target, width: int, *,
                     supersample: int = 2, mask_polar_deg: float = DEFAULT_MASK_POLAR_DEG, policy: str = "repair",
                     working_space: str = WORKING_SPACE, threads: int = 0) -> Unwarped:
    """``a`` (the first view of frame ``index``, already unwarped with ``source_from_target``)
    merged with the second view of the same frame; ``a`` itself without a second view.

    For a caller that decoded the first view itself (the temporal stage's overlapped reader)."""
    other = second_view_capture(capture)
    if other is None:
        return a
    rot = np.asarray(source_from_target, dtype=np.float64)[:3, :3]
    b_rot = np.asarray(capture.probe.second_view.probe_from_view, dtype=np.float64)[:3, :3].T @ rot
    b = _unwarp_one(other, index, width, b_rot, supersample, mask_polar_deg, policy, working_space, threads)
    return merge_two_views(a, b, rot, b_rot)
