"""Hostile numbers (issue 16, F7-F14): non-finite and huge pixels, degenerate emitters and
out-of-range flags end in one line (exit 2) naming the frame or flag, never in a black dome,
a NaN light or raw numpy warnings."""
from __future__ import annotations

import logging
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from usdibl.capture.frames import FINITE_BOUND, MAX_REPAIRED_FRACTION, apply_pixel_policy, load_probe_frame
from usdibl.capture.manifest import load_capture
from usdibl.cli import main
from usdibl.cli.app import EXIT_USER_ERROR
from usdibl.errors import FrameError
from usdibl.io.images import read_image, write_exr
from usdibl_samples.environment import write_environment_capture

FRAMES = range(1001, 1005)


@pytest.fixture(scope="module")
def capture_dir(tmp_path_factory) -> Path:
    """A 4-frame 24 px mirror-ball capture of a constant grey world (copied per test)."""
    root = tmp_path_factory.mktemp("numbers")
    write_environment_capture(np.ones((16, 32, 3), np.float32), root / "cap", frames=FRAMES, size=24,
                              supersample=1)
    return root / "cap"


def _copy(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def _fill_frames(cap: Path, value: float, frames=FRAMES) -> None:
    for f in frames:
        p = cap / "probe" / f"probe.{f:04d}.exr"
        shape = read_image(p).shape
        write_exr(p, np.full(shape, value, np.float32))


def _run(argv) -> int:
    try:
        return main([str(a) for a in argv])
    except SystemExit as e:
        return int(e.code)


def _one_line(rc: int, err: str, *needles: str) -> str:
    lines = err.strip().splitlines()
    assert rc == EXIT_USER_ERROR, err
    assert len(lines) == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def test_frame_paths_exist(capture_dir):
    names = sorted(p.name for p in (capture_dir / "probe").iterdir())
    assert names == [f"probe.{f:04d}.exr" for f in FRAMES]


# --- F7: frames with no finite data are refused, not a black dome -------------------------------

@pytest.mark.parametrize("value", [np.nan, np.inf], ids=["nan", "inf"])
def test_temporal_refuses_frames_without_finite_data(capture_dir, tmp_path, capsys, value):
    cap = _copy(capture_dir, tmp_path / "cap")
    _fill_frames(cap, value)
    rc = _run(["temporal", cap, "-o", tmp_path / "out", "--width", "16", "-q"])
    line = _one_line(rc, capsys.readouterr().err, "probe.1001.exr", "frame 1001", "more than 50%")
    assert "24x24x3" not in line and f"{24 * 24 * 3} of {24 * 24 * 3}" in line
    assert not (tmp_path / "out" / "temporal.usda").exists()


def test_a_frame_just_over_the_repair_threshold_is_refused_one_under_is_repaired(capture_dir):
    cap = load_capture(capture_dir)
    shape = read_image(cap.probe.images[0]).shape
    size = int(np.prod(shape))
    over = np.ones(size, np.float32)
    over[: int(MAX_REPAIRED_FRACTION * size) + 1] = np.nan
    write_exr(cap.probe.images[0], over.reshape(shape))
    with pytest.raises(FrameError, match=f"frame 1001 has {int(MAX_REPAIRED_FRACTION * size) + 1} of {size}"):
        load_probe_frame(cap, 0)
    under = np.ones(size, np.float32)
    under[: int(MAX_REPAIRED_FRACTION * size)] = np.nan
    write_exr(cap.probe.images[0], under.reshape(shape))
    img, report, _ = load_probe_frame(cap, 0)
    assert report.nan == int(MAX_REPAIRED_FRACTION * size) and np.isfinite(img).all()
    write_exr(cap.probe.images[0], np.ones(shape, np.float32))


def test_analyze_refuses_an_all_nan_capture(capture_dir, tmp_path, capsys):
    cap = _copy(capture_dir, tmp_path / "cap")
    _fill_frames(cap, np.nan)
    rc = _run(["analyze", cap, "--width", "8"])
    assert rc == 2
    _one_line(rc, capsys.readouterr().err, "frame 1001", "NaN")


# --- F8: huge finite values are counted and repaired like Inf; no numpy warnings ---------------

def test_values_beyond_the_bound_are_counted_as_huge_and_repaired():
    img = np.full((4, 4, 3), 2.0, np.float32)
    img[1, 1] = 3e38
    img[2, 2, 0] = -3e38
    img[3, 3, 1] = np.float32(0.99 * FINITE_BOUND)   # below the bound: a highlight, kept
    out, rep = apply_pixel_policy(img)
    assert (rep.huge, rep.nan, rep.pos_inf, rep.neg_inf, rep.negative, rep.repaired) == (4, 0, 0, 0, 0, 4)
    assert np.all(out[1, 1] == 2.0) and out[2, 2, 0] == 2.0 and out[3, 3, 1] == np.float32(0.99 * FINITE_BOUND)
    assert rep.as_dict()["huge"] == 4 and "huge" not in apply_pixel_policy(np.ones((2, 2, 3)))[1].as_dict()
    with pytest.raises(FrameError, match="4 beyond 1e\\+30"):
        apply_pixel_policy(img, "reject", "f.exr")


def test_a_huge_valued_capture_fails_in_one_line_naming_the_frame(capture_dir, tmp_path):
    cap = _copy(capture_dir, tmp_path / "cap")
    _fill_frames(cap, 3e38)
    env = {**os.environ, "PYTHONWARNINGS": "default"}
    proc = subprocess.run([sys.executable, "-m", "usdibl.cli", "temporal", str(cap), "-o", str(tmp_path / "out"),
                           "--width", "16", "-q"], capture_output=True, text=True, env=env, timeout=120)
    assert "RuntimeWarning" not in proc.stderr, proc.stderr
    _one_line(proc.returncode, proc.stderr, "probe.1001.exr", "frame 1001", f"{24 * 24 * 3} huge")


def test_python_warnings_become_log_records_shown_only_with_verbose(capsys):
    from usdibl.cli.app import _configure_logging

    logger = logging.getLogger("py.warnings")
    try:
        _configure_logging(0)
        assert logger.getEffectiveLevel() == logging.ERROR
        _configure_logging(1)
        assert logger.level == logging.NOTSET
    finally:
        logging.captureWarnings(False)
        logger.setLevel(logging.NOTSET)


# --- F9: a one-texel emitter has no principal axis: tangents, never NaN --------------------------

@dataclass
class _Texture:
    name: str
    radiance: np.ndarray
    observed: np.ndarray
    stats: dict = field(default_factory=dict)


def test_one_texel_emitter_gets_a_finite_light():
    from usdibl.spatial.reprojection.emitters import lights_from_textures

    h = w = 8
    size = 0.2
    ij = np.stack(np.meshgrid(np.arange(w), np.arange(h)), axis=-1).astype(np.float64)
    world = np.concatenate([ij * size, np.full((h, w, 1), 2.0)], axis=-1)
    normal = np.broadcast_to(np.array([0.0, 0.0, -1.0]), (h, w, 3)).copy()
    atlas = SimpleNamespace(name="ceiling", chart=np.ones((h, w), bool), texel_world=world, texel_normal=normal,
                            texel_size=size)
    rad = np.ones((h, w, 3), np.float32)
    rad[4, 4] = 1000.0
    tex = _Texture("ceiling", rad, np.ones((h, w), bool))
    with np.errstate(all="raise"):
        lights, textures = lights_from_textures([atlas], [tex])
    assert len(lights) == 1
    light = lights[0]
    m = np.asarray(light.world_from_light)
    assert np.isfinite(m).all() and np.isfinite(light.radiance).all() and light.radiance.min() > 0
    assert light.width == pytest.approx(size) and light.height == pytest.approx(size)
    assert np.allclose(m[:3, 2], [0, 0, 1]) and abs(np.linalg.det(m[:3, :3]) - 1.0) < 1e-9
    assert np.allclose(m[:3, 3], [4 * size, 4 * size, 2.0 - 0.002])
    assert textures[0].stats["emitter_texels_refilled"] == 9


# --- F11, F14: flags in range ---------------------------------------------------------------------

@pytest.mark.parametrize("flag, value", [("--fps-out", "1e308"), ("--fps-out", "0"), ("--fps-out", "nan"),
                                         ("--fps-out", "1e-4"), ("--mask-polar", "1000"), ("--mask-polar", "0"),
                                         ("--mask-polar", "-5"), ("--mask-polar", "inf")])
def test_temporal_flags_out_of_range_are_one_line(capture_dir, tmp_path, capsys, flag, value):
    rc = _run(["temporal", capture_dir, "-o", tmp_path / "out", flag, value])
    _one_line(rc, capsys.readouterr().err, flag, repr(value))
    assert not (tmp_path / "out").exists()


def test_temporal_flags_at_their_bounds_are_accepted():
    from usdibl.cli.temporal import _fps_out, _mask_polar

    assert (_fps_out("0.001"), _fps_out("10000"), _mask_polar("180"), _mask_polar("1e-3")) == (1e-3, 1e4, 180.0,
                                                                                                 1e-3)


# --- F13: Y-only frames warn once per folder ------------------------------------------------------

def test_luminance_only_frames_warn_once_per_folder(tmp_path, caplog):
    import OpenImageIO as oiio

    paths = []
    for i in range(3):
        p = tmp_path / f"y.{i}.exr"
        spec = oiio.ImageSpec(4, 2, 1, "float")
        spec.channelnames = ("Y",)
        out = oiio.ImageOutput.create(str(p))
        out.open(str(p), spec)
        out.write_image(np.full((2, 4, 1), 3.0, np.float32))
        out.close()
        paths.append(p)
    with caplog.at_level(logging.INFO, logger="usdibl.io.images"):
        imgs = [read_image(p) for p in paths]
    assert all(np.all(im == 3.0) and im.shape == (2, 4, 3) for im in imgs)
    levels = [(r.levelname, r.getMessage()) for r in caplog.records]
    assert levels == [("WARNING", f"{paths[0]}: grey RGB from Y"), ("INFO", f"{paths[1]}: grey RGB from Y"),
                      ("INFO", f"{paths[2]}: grey RGB from Y")]


# --- F12: a frame range far beyond the files on disk is reported in seconds ------------------------

def test_missing_frames_of_a_huge_range_are_reported_quickly(capture_dir, tmp_path, capsys):
    import json

    cap = _copy(capture_dir, tmp_path / "cap")
    data = json.loads((cap / "capture.json").read_text())
    data["probe"]["frames"] = [1001, 1001000]
    data["probe"].pop("world_from_probe", None)
    (cap / "capture.json").write_text(json.dumps(data))
    t0, c0 = time.perf_counter(), time.process_time()
    rc = _run(["temporal", cap, "-o", tmp_path / "out", "--width", "16", "-q"])
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    _one_line(rc, capsys.readouterr().err, "probe.1005.exr", "not found", "more")
    # a guard against the old hang (89 s of CPU: a stat and a Path.resolve per frame), not a
    # benchmark: the CPU time of this process (about 8 s on the idle 2-vCPU EPYC) does not grow
    # with other jobs' load the way wall time does (53 s at load 13); the wall bound catches a hang
    assert cpu < 20.0 and wall < 180.0, (cpu, wall)
