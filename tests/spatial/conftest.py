"""Shared fixtures of the spatial tests: one small capture of the sample room and its runs.

The spatial stage on the default room takes a while, so the tests share one run (made once per
session under the session's base temp folder, and reused when its files already exist): the
capture (256-wide panoramas, 12 ordinary frames), ``run_spatial`` on it with the analysis
decision recorded, and the same capture without its ordinary frames with its own run.
"""
from __future__ import annotations

import os
from pathlib import Path

import pytest

#: the folder under the session's base temp that the shared capture and runs live in
SHARED = "spatial_shared"


def small_capture(out_dir: str | os.PathLike, *, res: int = 128, cameras: int = 8,
                  camera_size: tuple[int, int, float] = (320, 240, 250.0)) -> Path:
    """A small spatial capture of the default room (made once: reused if ``capture.json`` exists)."""
    from usdibl_samples import captures

    out = Path(out_dir)
    if not (out / "capture.json").is_file():
        captures.spatial(out, res=res, cameras=cameras, camera_size=camera_size)
    return out


def no_frames_capture(capture_dir: str | os.PathLike, out_dir: str | os.PathLike) -> Path:
    """The same capture without its ordinary frames (made once)."""
    from usdibl.evaluation import no_frames_copy

    out = Path(out_dir)
    if not (out / "capture.json").is_file():
        no_frames_copy(capture_dir, out)
    return out


def cached_run(capture_dir: str | os.PathLike, out_dir: str | os.PathLike, settings=None) -> Path:
    """``run_spatial`` once into ``out_dir`` (reused if ``spatial.usda`` exists); the root layer."""
    from usdibl.capture.manifest import load_capture
    from usdibl.spatial.spatial_stage import SpatialSettings, run_spatial

    out = Path(out_dir)
    if not (out / "spatial.usda").is_file():
        # with the analysis decision recorded (usdibl analyze at 5%)
        run_spatial(load_capture(capture_dir), out, settings or SpatialSettings(analysis_tolerance=0.05))
    return out / "spatial.usda"


@pytest.fixture(scope="session")
def spatial_shared(tmp_path_factory) -> tuple[Path, Path, Path]:
    """(capture folder, its run's ``spatial.usda``, the shared base folder)."""
    base = tmp_path_factory.getbasetemp() / SHARED
    cap = small_capture(base / "capture", res=256, cameras=12)
    return cap, cached_run(cap, base / "out"), base


@pytest.fixture(scope="session")
def spatial_no_frames(spatial_shared) -> tuple[Path, Path]:
    """(the shared capture without ordinary frames, its run's ``spatial.usda``)."""
    cap, _, base = spatial_shared
    nf = no_frames_capture(cap, base / "capture_no_frames")
    return nf, cached_run(nf, base / "out_no_frames")
