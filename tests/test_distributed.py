"""Dask runs against single-process runs: the same textures, SH and focal volume; bad input."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

from usdibl.capture.manifest import load_capture  # noqa: E402
from usdibl.distributed import SchedulerError, connect, distributed_focal_partial  # noqa: E402
from usdibl.errors import UsdiblError  # noqa: E402
from usdibl.probe.resample import resample_latlong  # noqa: E402
from usdibl.spatial.focal_volume import (  # noqa: E402
    GridSpec,
    build_focal_partial,
    build_focal_volume,
    merge_focal_partials,
)
from usdibl.spatial.radiance_samples import radiance_samples  # noqa: E402
from usdibl.temporal import TemporalSettings, run_temporal  # noqa: E402
from usdibl.usd.temporal_layer import DOME_PATH  # noqa: E402
from usdibl_samples.environment import write_environment_capture  # noqa: E402

W = 32
SETTINGS = TemporalSettings(width=W, supersample=2, filter_width=5)   # windows of +-2 frames cross the chunk borders
FRAMES = range(1001, 1013)
# a flicker: frames 1004 and 1005 are 4x brighter than their neighbours
GAINS = [1.0, 1.2, 0.9, 4.0, 4.0, 1.0, 1.1, 1.0, 1.0, 0.8, 1.3, 1.0]


@pytest.fixture(scope="module")
def cluster():
    """Two single-threaded worker processes (closed at the end of the module)."""
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1, dashboard_address=None,
                                  silence_logs=40) as c:
        yield c


@pytest.fixture(scope="module")
def pano(hdri):
    return resample_latlong(np.array(hdri("courtyard")), 128, supersample=2).image


@pytest.fixture(scope="module")
def capture(tmp_path_factory, pano):
    d = tmp_path_factory.mktemp("dask_cap")
    cap = write_environment_capture(pano, d / "cap", frames=FRAMES, size=64, yaw_per_frame_deg=9.0, gains=GAINS,
                                    supersample=2)
    return load_capture(cap.manifest)


@pytest.fixture(scope="module")
def reference(tmp_path_factory, capture):
    """The default local path: one process, one chunk."""
    out = tmp_path_factory.mktemp("dask_ref") / "out"
    return run_temporal(capture, out, SETTINGS), out


def _textures(out):
    return {p.name: p.read_bytes() for p in sorted((out / "textures").glob("*.exr"))}


def _chunk_sh(out):
    """Per-frame SH (float64) of a clip run, from the chunks' completion markers."""
    return {r["frame"]: np.array(r["sh"]) for m in sorted((out / "chunks").glob("*/done.json"))
            for r in json.loads(m.read_text())["results"]}


def test_dask_equals_single_process(cluster, capture, reference, tmp_path):
    ref, ref_out = reference
    res = run_temporal(capture, tmp_path / "out", SETTINGS, scheduler=cluster.scheduler_address)
    assert res.frames == ref.frames == tuple(FRAMES)
    got, want = _textures(tmp_path / "out"), _textures(ref_out)
    assert sorted(got) == sorted(want) and len(got) == len(FRAMES)
    assert all(got[k] == want[k] for k in want), "textures differ byte for byte"
    for a, b in zip(res.results, ref.results):
        np.testing.assert_array_equal(a.sh, b.sh)
        assert (a.digest, a.report, a.valid_fraction, a.peak) == (b.digest, b.report, b.valid_fraction, b.peak)
    # the layer: same time samples and SH (float32) at every frame
    from pxr import Usd

    stage_a, stage_b = Usd.Stage.Open(str(res.layer)), Usd.Stage.Open(str(ref.layer))
    pa, pb = stage_a.GetPrimAtPath(DOME_PATH), stage_b.GetPrimAtPath(DOME_PATH)
    sh_a, sh_b = pa.GetAttribute("usdibl:sh:coefficients"), pb.GetAttribute("usdibl:sh:coefficients")
    # a sample at every frame, plus the hold just before the next one (usd.lux.held_times)
    assert sh_a.GetTimeSamples() == sh_b.GetTimeSamples()
    assert [t for t in sh_a.GetTimeSamples() if t == int(t)] == [float(f) for f in FRAMES]
    for f in FRAMES:
        assert np.array_equal(np.array(sh_a.Get(f)), np.array(sh_b.Get(f)))
        assert pa.GetAttribute("xformOp:orient").Get(f) == pb.GetAttribute("xformOp:orient").Get(f)
    prov = stage_a.GetRootLayer().customLayerData["usdibl"]
    assert prov["parameters"]["executor"] == "dask" and prov["parameters"]["workers"] == 2


def test_filter_window_spans_chunk_borders(cluster, capture, reference, tmp_path):
    """Chunks of 4 frames put a border in the middle of the flicker (1004 | 1005): every frame
    equals the one-chunk run, and each side of the border saw the other side's bright frame."""
    ref, ref_out = reference
    res = run_temporal(capture, tmp_path / "out", SETTINGS, scheduler=cluster.scheduler_address, chunk_frames=4)
    names = sorted(p.name for p in (tmp_path / "out" / "chunks").iterdir())
    assert names == ["1001_1004", "1005_1008", "1009_1012"]
    want = _textures(ref_out)
    for f in FRAMES:
        chunk = names[(f - 1001) // 4]
        got = (tmp_path / "out" / "chunks" / chunk / "textures" / f"probe.{f}.exr").read_bytes()
        assert got == want[f"probe.{f}.exr"], f
    assert res.results == () and res.frames == tuple(FRAMES)   # clip runs keep per-frame results on disk
    sh = _chunk_sh(tmp_path / "out")
    assert sorted(sh) == list(FRAMES)
    for b in ref.results:
        np.testing.assert_array_equal(sh[b.frame], b.sh)
    # the DC term is rotation invariant: it follows the window's mean gain. Frame 1003 (chunk 1)
    # reaches 1005 (chunk 2), frame 1006 (chunk 2) reaches 1004 (chunk 1).
    dc = {f: float(c[0].sum()) for f, c in sh.items()}
    assert dc[1003] > 1.5 * dc[1001] and dc[1006] > 1.5 * dc[1009]


def test_dask_focal_volume_equals_single_process(cluster, tmp_path, pano):
    """Frames at three probe positions: partial volumes on the workers, merged in a fixed tree."""
    cap = write_environment_capture(pano, tmp_path / "cap", frames=range(1, 7), projection="latlong", size=48,
                                    yaw_per_frame_deg=20.0, supersample=2)
    data = json.loads(cap.manifest.read_text())
    for i, pose in enumerate(data["probe"]["poses"]):
        m = np.array(pose["world_from_probe"])
        m[:3, 3] = [0.3 * (i % 3), 0.1 * i, -0.2 * (i % 2)]
        pose["world_from_probe"] = m.tolist()
    cap.manifest.write_text(json.dumps(data))
    capture = load_capture(cap.manifest)
    grid = GridSpec.from_bounds((-2.0, -2.0, -2.0), (2.5, 2.5, 2.0), 0.125)
    s = radiance_samples(capture)
    single = build_focal_volume(s.origins, s.dirs, s.radiance, grid, threads=1)
    raw = build_focal_partial(s.origins, s.dirs, s.radiance, grid, threads=1)
    part = distributed_focal_partial(capture, grid, scheduler=cluster.scheduler_address, frames_per_task=1,
                                     split_every=2)
    assert part.stats["partials"] == 6 and part.stats["rays"] == len(s)
    np.testing.assert_array_equal(part.ijk, single.ijk)
    np.testing.assert_array_equal(part.count, single.count)          # exact
    assert part.count.sum() == single.stats["voxel_updates"] and len(single) > 10_000
    for f in ("sum_rgb", "lum_m2", "log_sum", "log_sumsq"):
        a, b = getattr(part, f), getattr(raw, f)
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.abs(b).max(), err_msg=f)
    vol = part.volume()
    np.testing.assert_allclose(vol.mean, single.mean, rtol=1e-6)
    np.testing.assert_allclose(vol.luminance_variance, single.luminance_variance, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(vol.log_luminance_variance, single.log_luminance_variance, rtol=1e-6, atol=1e-6)
    # the same reduction without a scheduler gives the same sums
    local = distributed_focal_partial(capture, grid, frames_per_task=1, split_every=2)
    np.testing.assert_array_equal(local.sum_rgb, part.sum_rgb)
    np.testing.assert_array_equal(local.lum_m2, part.lum_m2)
    # slabs in space, all frames in one batch: the one-thread single pass, bit for bit
    slabs = distributed_focal_partial(capture, grid, scheduler=cluster.scheduler_address, frames_per_task=None,
                                      slab_voxels=8)
    assert slabs.stats["slabs"] == 5 and slabs.stats["rays"] == len(s)
    for f in ("ijk", "count", "sum_rgb", "lum_m2", "log_sum", "log_sumsq"):
        np.testing.assert_array_equal(getattr(slabs, f), getattr(raw, f), err_msg=f)
    # slabs x frame batches: merged per slab, then joined; the same as the ray partition's sums
    both = distributed_focal_partial(capture, grid, scheduler=cluster.scheduler_address, frames_per_task=2,
                                     slab_voxels=16, split_every=2)
    assert both.stats["slabs"] == 3 and both.stats["partials"] == 3
    np.testing.assert_array_equal(both.count, single.count)
    np.testing.assert_allclose(both.sum_rgb, raw.sum_rgb, rtol=1e-12, atol=1e-12 * np.abs(raw.sum_rgb).max())


def test_merge_partials_exact_on_any_partition():
    """Dyadic radiance: every float64 sum is exact, so any partition merges to the single pass's bits."""
    rng = np.random.default_rng(3)
    grid = GridSpec((-1.0, -1.0, -1.0), 0.25, (8, 8, 8))
    n = 6000
    o = rng.uniform(-1.2, 1.2, (n, 3))
    d = rng.normal(size=(n, 3))
    r = (rng.integers(0, 64, (n, 3)) / 16.0).astype(np.float32)
    whole = build_focal_partial(o, d, r, grid, threads=1)
    for cuts in ([0, 1, 2500, 2501, n], [0, n // 2, n], list(range(0, n + 1, 600))):
        parts = [build_focal_partial(o[a:b], d[a:b], r[a:b], grid, threads=1) for a, b in zip(cuts, cuts[1:])]
        merged = merge_focal_partials(parts)
        np.testing.assert_array_equal(merged.ijk, whole.ijk)
        np.testing.assert_array_equal(merged.count, whole.count)
        np.testing.assert_array_equal(merged.sum_rgb, whole.sum_rgb)
        np.testing.assert_allclose(merged.lum_m2, whole.lum_m2, rtol=1e-12, atol=1e-12)
        assert merged.stats["rays"] == n and merged.stats["partials"] == len(parts)
    with pytest.raises(UsdiblError, match="grids differ"):
        merge_focal_partials([whole, build_focal_partial(o, d, r, GridSpec((0, 0, 0), 0.5, (4, 4, 4)), threads=1)])


def test_unreachable_scheduler_fails_fast(capture, tmp_path):
    t0 = time.perf_counter()
    with pytest.raises(SchedulerError, match=r"cannot reach the Dask scheduler at tcp://127\.0\.0\.1:9 "):
        run_temporal(capture, tmp_path / "out", SETTINGS, scheduler="tcp://127.0.0.1:9")
    assert time.perf_counter() - t0 < 10.0
    assert not (tmp_path / "out").exists()
    with pytest.raises(SchedulerError, match="tcp://HOST:PORT"):
        connect("tcp://nohost")


def test_cli_unreachable_scheduler_one_line_exit_2(capture, tmp_path):
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "usdibl.cli", "temporal", str(capture.path), "-o", str(tmp_path / "o"),
                        "--width", "16", "--scheduler", "tcp://127.0.0.1:9", "--chunk-frames", "4", "--fps-out", "24",
                        "-q"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("usdibl temporal: error: cannot reach the Dask scheduler")
    assert time.perf_counter() - t0 < 30.0


def _arm_kill_once(marker: str, module: str = "usdibl.temporal.pipeline", name: str = "process_chunk") -> int:
    """On a worker: the next call of ``module.name`` kills its worker process (once, machine-wide)."""
    import importlib

    mod = importlib.import_module(module)
    original = getattr(mod, "_usdibl_test_original", getattr(mod, name))
    mod._usdibl_test_original = original

    def dying(*args, **kwargs):
        try:
            fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            return original(*args, **kwargs)
        os.write(fd, str(os.getpid()).encode())
        os.close(fd)
        os._exit(1)   # the worker process dies mid-task, without a word to the scheduler

    setattr(mod, name, dying)
    return os.getpid()


def _disarm(module: str = "usdibl.temporal.pipeline", name: str = "process_chunk") -> None:
    import importlib

    mod = importlib.import_module(module)
    if hasattr(mod, "_usdibl_test_original"):
        setattr(mod, name, mod._usdibl_test_original)
        del mod._usdibl_test_original


def test_worker_dying_mid_chunk_reruns_the_chunk(cluster, capture, reference, tmp_path):
    import cloudpickle

    ref, ref_out = reference
    marker = tmp_path / "killed.pid"
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    with distributed.Client(cluster.scheduler_address, set_as_default=False) as client:
        before = set(client.run(_arm_kill_once, str(marker)).values())
        try:
            res = run_temporal(capture, tmp_path / "out", SETTINGS, scheduler=cluster.scheduler_address,
                               chunk_frames=3)
        finally:
            client.run(_disarm)
        after = set(client.run(os.getpid).values())
    cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    killed = int(marker.read_text())
    assert killed in before and killed not in after      # that worker died and was replaced
    assert res.frames == tuple(FRAMES)
    want = _textures(ref_out)
    got = {p.name: p.read_bytes() for p in (tmp_path / "out" / "chunks").glob("*/textures/*.exr")}
    assert got == want
    sh = _chunk_sh(tmp_path / "out")
    for b in ref.results:
        np.testing.assert_array_equal(sh[b.frame], b.sh)
    assert not list((tmp_path / "out" / "chunks").glob(".*"))   # no partial folder left behind


# ---------------------------------------------------------------------------------------------
# the spatial stage on Dask

@pytest.fixture(scope="module")
def room(tmp_path_factory):
    """The sample room at a small size: 27 lat-long panoramas of 128 x 64."""
    from usdibl_samples import captures

    p = captures.spatial(tmp_path_factory.mktemp("dask_room") / "room", res=128, supersample=1)
    return load_capture(p if p.name == "capture.json" else p / "capture.json")


def _exr_pixels(folder):
    from usdibl.capture.frames import read_image

    return {p.relative_to(folder).as_posix(): np.asarray(read_image(p)) for p in sorted(folder.rglob("*.exr"))}


def _light_values(layer):
    from pxr import Usd, UsdLux

    st = Usd.Stage.Open(str(layer))
    out = {}
    for prim in st.Traverse():
        if prim.HasAPI(UsdLux.LightAPI):
            vals = {a.GetName(): a.Get() for a in prim.GetAttributes()}
            # asset paths as authored (their resolved paths name the two output folders)
            out[str(prim.GetPath())] = {k: (v.path if hasattr(v, "resolvedPath") else v) for k, v in vals.items()}
    return out


def test_dask_spatial_stage_equals_single_process(cluster, room, tmp_path):
    """`spatial --scheduler`: the focal volume built on the workers in slabs; every output equal."""
    from usdibl.spatial.focal_volume import read_focal_volume_vdb
    from usdibl.spatial.spatial_stage import SpatialSettings, run_spatial

    settings = SpatialSettings(threads=1)
    local = run_spatial(room, tmp_path / "local", settings)
    dask = run_spatial(room, tmp_path / "dask", settings, scheduler=cluster.scheduler_address)
    a = read_focal_volume_vdb(tmp_path / "local" / "volume.vdb")
    b = read_focal_volume_vdb(tmp_path / "dask" / "volume.vdb")
    assert len(a) > 100_000
    np.testing.assert_array_equal(a.ijk, b.ijk)
    np.testing.assert_array_equal(a.count, b.count)
    for f in ("mean", "luminance_variance", "log_luminance_variance"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    assert len(local.lights) == len(dask.lights) == 2
    assert _light_values(tmp_path / "local" / "lights.usda") == _light_values(tmp_path / "dask" / "lights.usda")
    pa, pb = _exr_pixels(tmp_path / "local"), _exr_pixels(tmp_path / "dask")
    assert set(pa) == set(pb) and any(k.startswith("textures/") for k in pa) and "textures/farfield.exr" in pa
    for k in pa:
        np.testing.assert_array_equal(pa[k], pb[k], err_msg=k)
    built = json.loads((tmp_path / "dask" / "report.json").read_text())
    assert built["decisions"]["focal"]["volume_built"].startswith("on Dask: ")
    assert json.loads((tmp_path / "local" / "report.json").read_text())["decisions"]["focal"]["volume_built"] == \
        "in this process"


def test_worker_dying_in_a_focal_task_reruns_it(cluster, room, tmp_path):
    import cloudpickle

    from usdibl.spatial.focal_stage import FocalSettings, run_focal
    from usdibl.spatial.focal_volume import read_focal_volume_vdb

    marker = tmp_path / "killed.pid"
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    with distributed.Client(cluster.scheduler_address, set_as_default=False) as client:
        focal = ("usdibl.spatial.focal_volume", "build_focal_partial")
        before = set(client.run(_arm_kill_once, str(marker), *focal).values())
        try:
            res = run_focal(room, tmp_path / "dask", FocalSettings(threads=1), scheduler=client, slab_voxels=16)
        finally:
            client.run(_disarm, *focal)
        after = set(client.run(os.getpid).values())
    cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    killed = int(marker.read_text())
    assert killed in before and killed not in after
    ref = run_focal(room, tmp_path / "local", FocalSettings(threads=1))
    a, b = (read_focal_volume_vdb(r.volume_vdb) for r in (ref, res))
    np.testing.assert_array_equal(a.count, b.count)
    np.testing.assert_array_equal(a.mean, b.mean)
    assert [x.describe() for x in ref.extraction.lights] == [x.describe() for x in res.extraction.lights]


@pytest.mark.parametrize("command", ["spatial", "focal"])
def test_cli_spatial_unreachable_scheduler_one_line_exit_2(room, tmp_path, command):
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "usdibl.cli", command, str(room.path), "-o", str(tmp_path / "o"),
                        "--scheduler", "tcp://127.0.0.1:9"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"usdibl {command}: error: cannot reach the Dask scheduler")
    assert time.perf_counter() - t0 < 30.0 and not (tmp_path / "o").exists()


def _cancel_own_task_once(x: int, marker: str) -> int:
    """Task ``x`` (a Dask task): task 1, on its first run, has the cluster cancel it (as a
    scheduler does with a task it lost under load), then returns; every run returns 10 x."""
    if x == 1 and not os.path.exists(marker):
        open(marker, "w").close()
        c = distributed.get_client()
        c.cancel([distributed.Future(distributed.get_worker().get_current_task(), c)], force=True)
        time.sleep(1.0)
    return 10 * x


def test_a_task_the_cluster_cancels_is_submitted_again(cluster, tmp_path):
    """A future the cluster cancels (not this client) comes back from ``as_completed`` as a
    FutureCancelledError *result*: it must be run again, never returned as the task's result
    (seen in a clean-clone `make test` at load 4: a chunk's outcome was the error object)."""
    import cloudpickle

    from usdibl.executor import DaskExecutor

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    marker = tmp_path / "cancelled"
    with distributed.Client(cluster.scheduler_address, set_as_default=False) as client:
        got = DaskExecutor(client, own=False).map(_cancel_own_task_once, [(i, str(marker)) for i in range(4)],
                                                   lambda i: None, name="cancelled")
    assert marker.exists()           # the cancellation happened ...
    assert got == [0, 10, 20, 30]    # ... and task 1 was run again
