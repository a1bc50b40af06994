"""Issue 16, data loss: a run never destroys a user's files, and a killed run leaves OUT as it was.

Each case was a reproduced loss before :mod:`usdibl.io.staging` and :mod:`usdibl.executor`:
``-o`` the capture folder, two stages into one OUT, a killed ``--chunk-frames`` rerun, two runs
at once, and the workers of a killed ``--workers 2`` run.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from usdibl.capture.manifest import load_capture
from usdibl.errors import OutputError, SettingsError
from usdibl.executor import local_processes
from usdibl.io.staging import (RECORD_NAME, OutputLock, check_file_not_in_output, check_output, check_own_folder,
                               pid_alive, staged_output, write_folder_record)
from usdibl.probe.resample import resample_latlong
from usdibl.temporal import TemporalSettings, run_temporal
from usdibl.temporal import pipeline as pipeline_mod
from usdibl_samples.environment import write_environment_capture

SETTINGS = TemporalSettings(width=16, supersample=1)
#: Seconds a test waits for a subprocess to reach a state (far above what it needs).
WAIT_S = 60.0


@pytest.fixture(scope="module")
def pano(hdri):
    return resample_latlong(np.array(hdri("courtyard")), 64, supersample=2).image


@pytest.fixture()
def cap(tmp_path, pano):
    c = write_environment_capture(pano, tmp_path / "cap", frames=range(1, 7), size=32, supersample=1,
                                  yaw_per_frame_deg=5.0)
    return load_capture(c.manifest)


def _tree(folder: Path) -> dict[str, str]:
    """Every file under ``folder`` (hidden ones too) and its sha256."""
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _no_work(monkeypatch):
    def fail(*a, **k):
        raise AssertionError("work started before the output was checked")

    monkeypatch.setattr(pipeline_mod, "process_chunk", fail)


def _python(script: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", textwrap.dedent(script), *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _wait_for(cond, what: str) -> None:
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > WAIT_S:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


# ---------------------------------------------------------------------------------------------
# outputs that hold or lie in inputs, other stages' outputs, files, read-only folders


@pytest.mark.parametrize("where", [".", "probe", "out"], ids=["capture-folder", "frames-folder", "inside-capture"])
def test_output_in_or_around_the_capture_is_refused_and_nothing_changes(cap, monkeypatch, where):
    before = _tree(cap.path.parent)
    _no_work(monkeypatch)
    with pytest.raises(OutputError, match="input") as e:
        run_temporal(cap, cap.path.parent / where, SETTINGS)
    assert "\n" not in str(e.value) and str(cap.path.parent) in str(e.value)
    assert _tree(cap.path.parent) == before
    assert not list(cap.path.parent.parent.glob(".*"))        # no lock, no staging left beside it


def test_output_holding_a_frame_is_refused(tmp_path, pano):
    c = write_environment_capture(pano, tmp_path / "shot" / "cap", frames=range(1, 3), size=32, supersample=1)
    with pytest.raises(OutputError, match="holds an input"):
        run_temporal(load_capture(c.manifest), tmp_path / "shot", SETTINGS)


def test_temporal_into_a_spatial_output_is_refused(cap, tmp_path, monkeypatch):
    shot = tmp_path / "shot"
    (shot / "textures").mkdir(parents=True)
    (shot / "spatial.usda").write_text("#usda 1.0\n")
    (shot / "textures" / "Wall.exr").write_bytes(b"spatial texture")
    before = _tree(shot)
    _no_work(monkeypatch)
    with pytest.raises(OutputError, match=r"holds the output of usdibl spatial \(spatial\.usda\)"):
        run_temporal(cap, shot, SETTINGS)
    assert _tree(shot) == before


def test_spatial_into_a_temporal_output_is_refused(cap, tmp_path):
    out = tmp_path / "shot"
    run_temporal(cap, out, SETTINGS)
    with pytest.raises(OutputError, match="holds the output of usdibl temporal"):
        check_output(out, stage="spatial", claims=("spatial.usda", "textures"))
    with pytest.raises(OutputError, match="holds the output of usdibl temporal"):
        check_output(out, stage="focal", claims=("lights.usda",))


def test_textures_not_written_by_the_stage_are_never_replaced(cap, tmp_path, monkeypatch):
    out = tmp_path / "out"
    (out / "textures").mkdir(parents=True)
    (out / "textures" / "mine.exr").write_bytes(b"the user's")
    _no_work(monkeypatch)
    with pytest.raises(OutputError, match=r"textures: exists and was not written by usdibl temporal"):
        run_temporal(cap, out, SETTINGS)
    assert (out / "textures" / "mine.exr").read_bytes() == b"the user's"


def test_a_file_dropped_into_an_owned_folder_stops_the_rerun(cap, tmp_path):
    out = tmp_path / "out"
    run_temporal(cap, out, SETTINGS)
    (out / "textures" / "notes.txt").write_text("keep me")
    with pytest.raises(OutputError, match=r"notes\.txt: was not written by usdibl temporal"):
        run_temporal(cap, out, SETTINGS)
    assert (out / "textures" / "notes.txt").read_text() == "keep me"
    assert (out / "textures" / "probe.0001.exr").is_file()


def test_existing_file_and_read_only_folder_fail_before_work(cap, tmp_path, monkeypatch):
    _no_work(monkeypatch)
    f = tmp_path / "out.usda"
    f.write_text("not a folder")
    with pytest.raises(OutputError, match="exists and is not a folder"):
        run_temporal(cap, f, SETTINGS)
    assert f.read_text() == "not a folder"
    if os.geteuid() == 0:
        pytest.skip("root writes into read-only folders: the read-only case cannot be made here")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        with pytest.raises(OutputError, match="not writable"):
            run_temporal(cap, ro, SETTINGS)
    finally:
        ro.chmod(0o755)


def test_ownership_record_is_deterministic_and_lists_what_was_written(cap, tmp_path):
    out = tmp_path / "out"
    run_temporal(cap, out, SETTINGS)
    first = (out / RECORD_NAME).read_bytes()
    record = json.loads(first)
    assert record["stage"] == "temporal" and record["root"] == "temporal.usda"
    assert record["entries"]["textures"] == [f"textures/probe.{f:04d}.exr" for f in range(1, 7)]
    assert record["entries"]["temporal.usda"] is None
    layer = (out / "temporal.usda").read_bytes()
    run_temporal(cap, out, SETTINGS)
    assert (out / RECORD_NAME).read_bytes() == first and (out / "temporal.usda").read_bytes() == layer
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cap", "out"]    # no lock, no staging left


# ---------------------------------------------------------------------------------------------
# two runs at once: the lock


_HOLD_LOCK = """
import sys, time
from pathlib import Path
from usdibl.io.staging import OutputLock
OutputLock(Path(sys.argv[1])).acquire()
print("locked", flush=True)
time.sleep(120)
"""


def test_second_live_run_is_refused_and_a_dead_holders_lock_is_taken_over(cap, tmp_path, monkeypatch):
    out = tmp_path / "out"
    run_temporal(cap, out, SETTINGS)
    before = _tree(out)
    holder = _python(_HOLD_LOCK, str(out))
    sleeper = subprocess.Popen(["sleep", "120"])
    try:
        assert holder.stdout.readline().strip() == "locked"
        # a live run's staging beside OUT: not removed by anyone else
        live = tmp_path / f".out.partial-{sleeper.pid}_abcdefgh"
        live.mkdir()
        (live / "x").write_text("live")
        dead = tmp_path / ".out.partial-999999999_deadbeef"
        dead.mkdir()
        with monkeypatch.context() as m:
            _no_work(m)
            with pytest.raises(OutputError, match=rf"{re.escape(str(out))} is being written by pid {holder.pid} on "
                                                  rf"\S+ since \S+"):
                run_temporal(cap, out, SETTINGS)
        assert _tree(out) == before and live.is_dir() and dead.is_dir()
    finally:
        holder.kill()
        holder.wait(timeout=WAIT_S)
    try:
        # the holder died (kill -9): its lock is free; the dead staging goes, the live one's stays
        run_temporal(cap, out, SETTINGS)
        assert _tree(out) == before
        assert not dead.exists() and (live / "x").read_text() == "live"
        assert not (tmp_path / ".out.usdibl-lock").exists()
    finally:
        sleeper.kill()
        sleeper.wait(timeout=WAIT_S)


def test_lock_message_names_pid_in_this_process(tmp_path):
    out = tmp_path / "o"
    with OutputLock(out):
        with pytest.raises(OutputError, match=rf"is being written by pid {os.getpid()} "):
            OutputLock(out).acquire()
    with OutputLock(out):     # released: free again
        pass


# ---------------------------------------------------------------------------------------------
# killed runs leave the previous output


_KILLED_CHUNK_RERUN = """
import os, signal, sys
from usdibl.capture.manifest import load_capture
from usdibl.temporal import TemporalSettings, run_temporal, pipeline
calls = []
original = pipeline.process_chunk
def dying(*a, **k):
    calls.append(1)
    if len(calls) == 2:                      # the second chunk: one new chunk folder exists already
        os.kill(os.getpid(), signal.SIGKILL)
    return original(*a, **k)
pipeline.process_chunk = dying
run_temporal(load_capture(sys.argv[1]), sys.argv[2], TemporalSettings(width=16, supersample=1, sh_order=1),
             chunk_frames=2)
"""


def test_killed_chunk_frames_rerun_leaves_the_previous_output(cap, tmp_path):
    out = tmp_path / "out"
    run_temporal(cap, out, SETTINGS, chunk_frames=2)
    before = _tree(out)
    p = _python(_KILLED_CHUNK_RERUN, str(cap.path), str(out))
    p.communicate(timeout=WAIT_S)
    assert p.returncode == -signal.SIGKILL
    assert _tree(out) == before                     # the old layer still plays the old chunks
    assert list(tmp_path.glob(".out.partial-*"))     # the dead run's staging (removed by the next run)
    res = run_temporal(cap, out, TemporalSettings(width=16, supersample=1, sh_order=1), chunk_frames=2)
    assert res.frames == tuple(range(1, 7))
    assert not list(tmp_path.glob(".out.*"))
    from pxr import Usd

    stage = Usd.Stage.Open(str(out / "temporal.usda"))
    dome = stage.GetPrimAtPath("/World/Lighting/ProbeDome")
    assert len(dome.GetAttribute("usdibl:sh:coefficients").Get(3)) == 4     # order 1 now


_KILLED_INSTALL = """
import os, signal, sys
from usdibl.capture.manifest import load_capture
from usdibl.io import staging
from usdibl.temporal import TemporalSettings, run_temporal
real = os.replace
moves = []
out = os.path.realpath(sys.argv[2])
def replace(a, b):
    real(a, b)
    if "partial-" in str(a) and os.path.dirname(os.path.realpath(b)) == out:
        moves.append(b)
        if len(moves) == 1:                  # the textures are in, the layer is not
            os.kill(os.getpid(), signal.SIGKILL)
staging.os.replace = replace
run_temporal(load_capture(sys.argv[1]), sys.argv[2], TemporalSettings(width=32, supersample=1))
"""


def test_run_killed_inside_the_install_is_rolled_back(cap, tmp_path):
    out = tmp_path / "out"
    run_temporal(cap, out, SETTINGS)
    before = _tree(out)
    p = _python(_KILLED_INSTALL, str(cap.path), str(out))
    p.communicate(timeout=WAIT_S)
    assert p.returncode == -signal.SIGKILL
    assert _tree(out) != before                     # mixed: new textures, old layer
    with pytest.raises(RuntimeError, match="stop"):
        with staged_output(out, stage="temporal", root="temporal.usda", claims=("textures",)):
            raise RuntimeError("stop")             # entering recovers the dead run's install
    assert _tree(out) == before
    assert not list(tmp_path.glob(".out.*"))


# ---------------------------------------------------------------------------------------------
# workers die with the run


_POOL_PARENT = """
import logging, sys, time
from usdibl.executor import LocalExecutor
logging.basicConfig(level=logging.INFO)
LocalExecutor(int(sys.argv[1])).map(time.sleep, [(120,), (120,)], lambda i: None)
"""


def _children(pid: int) -> set[int]:
    out = set()
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    out.add(int(d.name))
            except (OSError, IndexError, ValueError):
                pass
    return out


@pytest.mark.skipif(not Path("/proc").is_dir() or len(os.sched_getaffinity(0)) < 2,
                    reason="needs /proc and 2 CPUs (one worker process per CPU at most)")
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["kill-9", "term"])
def test_killing_the_parent_of_two_workers_leaves_no_process(sig):
    parent = _python(_POOL_PARENT, "2")
    try:
        # two workers and the resource tracker
        _wait_for(lambda: len(_children(parent.pid)) >= 3, "the worker processes")
        kids = _children(parent.pid)
        time.sleep(0.5)     # the workers are past their initializer
        os.kill(parent.pid, sig)
        parent.wait(timeout=WAIT_S)
        t0 = time.monotonic()
        while any(pid_alive(k) for k in kids) and time.monotonic() - t0 < 5.0:
            time.sleep(0.05)
        alive = [k for k in kids if pid_alive(k)]
        assert not alive, f"orphaned after {sig.name}: {alive}"
    finally:
        if parent.poll() is None:
            parent.kill()
        for k in _children(parent.pid):
            os.kill(k, signal.SIGKILL)


def test_workers_are_capped_by_cpus_and_work(caplog):
    cpus = len(os.sched_getaffinity(0))
    with caplog.at_level(logging.INFO, logger="usdibl.executor"):
        assert local_processes(1000, 12) == min(cpus, 12)
        assert local_processes(1000, 1) == 1
        assert local_processes(1, 50) == 1
    assert f"--workers 1000: using {min(cpus, 12)} process" in caplog.text
    assert f"({cpus} CPUs, 12 tasks)" in caplog.text


# ---------------------------------------------------------------------------------------------
# settings that would allocate beyond the machine


def test_settings_name_the_flag():
    with pytest.raises(SettingsError, match=r"--width 1000000: at most 32768 texels .* 7\.45e\+03 GiB"):
        TemporalSettings(width=1000000)
    with pytest.raises(SettingsError, match="--filter-width 999999999: at most 1001 frames"):
        TemporalSettings(filter_width=999999999)
    with pytest.raises(SettingsError, match="--width: lat-long width must be an even number"):
        TemporalSettings(width=7)
    with pytest.raises(SettingsError, match="--filter / --filter-width: filter width must be an odd"):
        TemporalSettings(filter_width=4)
    with pytest.raises(ValueError):          # still a ValueError for callers of the Python API
        TemporalSettings(sh_order=65)


def test_memory_estimate_refuses_before_allocating(cap, tmp_path, monkeypatch):
    monkeypatch.setattr(pipeline_mod, "_physical_memory", lambda: 2**30)       # a 1 GiB machine
    # 4096 x 2048 texels x 16 bytes = 128 MiB a panorama; 5 taps + the accumulator = 768 MiB > 512 MiB
    with pytest.raises(SettingsError, match=r"--width 4096 / --filter-width 5: needs about 0\.75 GiB \(5 panorama"):
        run_temporal(cap, tmp_path / "out", TemporalSettings(width=4096, supersample=1, filter_width=5))
    assert not (tmp_path / "out").exists() and not list(tmp_path.glob(".out*"))
    # the estimate counts the taps the sequence has (6 frames), not the nominal window
    assert pipeline_mod.check_memory(TemporalSettings(width=1024, filter_width=1001), 6) == 7 * 1024 * 512 * 16


# ---------------------------------------------------------------------------------------------
# review of issue 16 (F1-F5): folders without a record, corrupt records, outputs inside outputs


def _earlier_output(cap, tmp_path) -> Path:
    out = tmp_path / "out"
    run_temporal(cap, out, SETTINGS, show_progress=False)
    assert (out / RECORD_NAME).is_file() and any((out / "textures").iterdir())
    return out


@pytest.mark.parametrize("stage, root, folder", [("temporal", "temporal.usda", "textures"),
                                                 ("focal", "lights.usda", "lights")], ids=["temporal", "focal"])
def test_a_users_folder_holding_the_root_layer_but_no_record_is_never_adopted(tmp_path, stage, root, folder):
    out = tmp_path / "user_out"
    (out / folder).mkdir(parents=True)
    (out / root).write_text("#usda 1.0\n")
    (out / folder / "mine.exr").write_text("mine\n")
    before = _tree(out)
    with pytest.raises(OutputError, match=f"holds {folder}/ that usdibl did not record writing"):
        check_output(out, stage=stage, claims=(root, folder))
    assert _tree(out) == before


def test_temporal_never_adopts_a_users_textures(cap, tmp_path, monkeypatch):
    out = tmp_path / "user_out"
    (out / "textures").mkdir(parents=True)
    (out / "temporal.usda").write_text("#usda 1.0\n")
    (out / "textures" / "mine.exr").write_text("mine\n")
    before = _tree(out)
    _no_work(monkeypatch)
    with pytest.raises(OutputError, match="did not record writing"):
        run_temporal(cap, out, SETTINGS, show_progress=False)
    assert _tree(out) == before and (out / "textures" / "mine.exr").read_text() == "mine\n"


@pytest.mark.parametrize("record", ["garbage{", "[]", '{"usdibl_output": 1, "stage": "temporal", "entries": 3}'],
                         ids=["not-json", "a-list", "entries-not-a-table"])
def test_a_corrupt_record_is_refused_and_nothing_changes(cap, tmp_path, monkeypatch, record):
    out = _earlier_output(cap, tmp_path)
    (out / RECORD_NAME).write_text(record)
    before = _tree(out)
    _no_work(monkeypatch)
    with pytest.raises(OutputError, match="unreadable or not a usdibl ownership record"):
        run_temporal(cap, out, SETTINGS, show_progress=False)
    assert _tree(out) == before


@pytest.mark.parametrize("sub", ["textures", "new", "textures/deeper"])
def test_an_output_inside_an_earlier_output_is_refused(cap, tmp_path, monkeypatch, sub):
    out = _earlier_output(cap, tmp_path)
    before = _tree(out)
    _no_work(monkeypatch)
    with pytest.raises(OutputError, match=f"lies inside {re.escape(str(out.resolve()))}, the output of usdibl temporal"):
        run_temporal(cap, out / sub, SETTINGS, show_progress=False)
    assert _tree(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cap", "out"]    # no lock or staging left beside


def test_a_file_output_into_a_recorded_entry_is_refused(cap, tmp_path):
    from usdibl.cli.outputs import check_output_file

    out = _earlier_output(cap, tmp_path)
    texture = min((out / "textures").iterdir())
    for target in (texture, out / "textures" / "new.exr", out / "temporal.usda", out / RECORD_NAME):
        with pytest.raises(OutputError, match="written by usdibl temporal"):
            check_output_file(target, suffixes=(".exr", ".usda", ".json"))
    assert check_output_file(out / "render.exr") == out / "render.exr"    # a new name beside: nothing lost


def test_a_folder_record_reserves_its_stage_slots_and_nothing_else(tmp_path):
    out = tmp_path / "demo"
    first = write_folder_record(out, stage="demo", entries=["capture", "temporal"], outputs={"temporal": "temporal"})
    assert write_folder_record(out, stage="demo", entries=["temporal", "capture"],
                               outputs={"temporal": "temporal"}).read_bytes() == first.read_bytes()
    (out / "capture").mkdir()
    assert check_own_folder(out, stage="demo") == out.resolve()               # its own earlier output
    assert check_output(out / "temporal", stage="temporal") == (out / "temporal").resolve()
    for where, stage in (("temporal", "focal"), ("capture", "temporal"), ("capture/x", "temporal"),
                         ("other", "temporal")):
        with pytest.raises(OutputError, match="lies inside"):
            check_output(out / where, stage=stage)
    with pytest.raises(OutputError, match="holds the output of usdibl demo"):
        check_output(out, stage="temporal")
    with pytest.raises(OutputError, match="holds the output of usdibl demo"):
        check_own_folder(out, stage="samples make temporal")
    with pytest.raises(OutputError, match="written by usdibl demo"):
        check_file_not_in_output(out / "capture" / "capture.json")
    (out / "temporal").mkdir()
    (out / "temporal" / RECORD_NAME).write_text(json.dumps({"usdibl_output": 1, "stage": "temporal",
                                                            "root": "temporal.usda", "entries": {}}))
    check_file_not_in_output(out / "temporal" / "beside.exr")                # the slot's own record decides
    with pytest.raises(OutputError, match="written by usdibl temporal"):
        check_file_not_in_output(out / "temporal" / "temporal.usda")


def test_samples_make_refuses_a_capture_or_output_and_reruns_into_its_own(cap, tmp_path, capsys):
    from usdibl.cli.app import main

    make = ["samples", "make", "temporal", "--res", "16", "--frames", "2", "--supersample", "1", "--quiet", "-o"]
    earlier = _earlier_output(cap, tmp_path)
    for target in (cap.root, earlier, earlier / "textures", tmp_path):
        before = _tree(tmp_path)
        assert main([*make, str(target)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and str(Path(target).resolve()) in err[0], err
        assert _tree(tmp_path) == before
    mine = tmp_path / "mine"
    assert main([*make, str(mine)]) == 0
    first = _tree(mine)
    assert json.loads((mine / RECORD_NAME).read_text())["stage"] == "samples make temporal"
    assert main([*make, str(mine)]) == 0 and _tree(mine) == first             # a rerun: same bytes
    assert main(["samples", "make", "spatial", "--res", "16", "--grid", "1", "--quiet", "-o", str(mine)]) == 2
    assert _tree(mine) == first


def test_demo_refuses_a_folder_it_did_not_write(cap, tmp_path):
    from usdibl.demo import run_demo

    earlier = _earlier_output(cap, tmp_path)
    for target, message in ((tmp_path, "holds no usdibl demo output"), (earlier, "holds the output of usdibl temporal"),
                            (earlier / "textures", "lies inside")):
        before = _tree(tmp_path)
        with pytest.raises(OutputError, match=message):
            run_demo(target, quick=True)
        assert _tree(tmp_path) == before
