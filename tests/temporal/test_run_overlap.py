"""The overlapped per-frame loop (decode ahead, encode behind on threads) against the serial one:
the same bytes, bounded memory, errors where the serial loop meets them, the frame hook."""
import dataclasses
import functools
import hashlib
import threading
import time
import weakref

import numpy as np
import pytest

from usdibl.capture.frames import load_probe_frame
from usdibl.capture.manifest import load_capture
from usdibl.errors import FrameError, OutputError, SettingsError
from usdibl.io.images import TEXTURE_COMPRESSIONS, write_latlong_texture
from usdibl.probe.resample import resample_latlong
from usdibl.sh.project import project_latlong
from usdibl.temporal import TemporalSettings, run_temporal
from usdibl.temporal import pipeline as pipeline_mod
from usdibl_samples.environment import write_environment_capture

SETTINGS = TemporalSettings(width=32, supersample=1, sh_order=2, filter_width=5)


@pytest.fixture(scope="module")
def cap(tmp_path_factory, hdri):
    pano = resample_latlong(np.array(hdri("courtyard")), 64, supersample=2).image
    d = tmp_path_factory.mktemp("overlap")
    c = write_environment_capture(pano, d / "cap", frames=range(1, 10), size=40, supersample=1,
                                  yaw_per_frame_deg=7.0, gains=[1.0, 1.3, 0.9, 1.1, 1.0, 1.4, 0.8, 1.2, 1.0])
    return load_capture(c.manifest)


def _tree(folder):
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("texture_frame", ["probe", "world"])
def test_overlapped_chunk_equals_serial_chunk_bit_for_bit(cap, tmp_path, texture_frame):
    s = TemporalSettings(width=32, supersample=1, sh_order=2, texture_frame=texture_frame)
    idx = list(range(2, 8))                                   # a chunk reading neighbours beyond its borders
    a = pipeline_mod.process_chunk(cap, s, idx, tmp_path / "serial", overlap=False)
    b = pipeline_mod.process_chunk(cap, s, idx, tmp_path / "overlap", overlap=True)
    assert _tree(tmp_path / "serial") == _tree(tmp_path / "overlap")
    assert len(_tree(tmp_path / "serial")) == len(idx)
    for x, y in zip(a, b):
        assert (x.frame, x.texture, x.digest, x.report, x.valid_fraction, x.peak) == \
               (y.frame, y.texture, y.digest, y.report, y.valid_fraction, y.peak)
        assert x.sh.tobytes() == y.sh.tobytes()
        assert y.timings["encode"] > 0
    assert sum(r.timings["decode"] for r in b) > 0


def test_overlapped_run_writes_the_serial_runs_layer_and_textures(cap, tmp_path, monkeypatch):
    run_temporal(cap, tmp_path / "overlap", SETTINGS)
    serial = functools.partial(pipeline_mod.process_chunk, overlap=False)
    monkeypatch.setattr(pipeline_mod, "process_chunk", serial)
    run_temporal(cap, tmp_path / "serial", SETTINGS)
    a, b = _tree(tmp_path / "overlap"), _tree(tmp_path / "serial")
    a.pop(".usdibl-output.json"), b.pop(".usdibl-output.json")          # names the run's time and folder
    assert a == b
    assert "temporal.usda" in a and len([k for k in a if k.startswith("textures/")]) == 9


def test_memory_stays_bounded_by_the_window_and_the_queue_depths(cap, tmp_path, monkeypatch):
    """With a slow encoder the loop must wait, not pile up panoramas; decoded frames held are
    the filter window plus DECODE_AHEAD (plus the one being decoded)."""
    live = {"decoded": 0, "panoramas": 0}
    peak = dict(live)
    lock = threading.Lock()

    def count(kind, arr):
        with lock:
            live[kind] += 1
            peak[kind] = max(peak[kind], live[kind])

        def gone():
            with lock:
                live[kind] -= 1
        weakref.finalize(arr, gone)

    def reader(capture, index, settings, expected):
        img, report, digest = load_probe_frame(capture, index, settings.pixel_policy, settings.working_space,
                                               expected)
        count("decoded", img)
        return img, report, digest

    def projecting(acc, order):
        count("panoramas", acc)
        return project_latlong(acc, order)

    def slow_writer(path, image, **kw):
        time.sleep(0.05)
        return write_latlong_texture(path, image, **kw)

    monkeypatch.setattr(pipeline_mod, "project_latlong", projecting)
    monkeypatch.setattr(pipeline_mod, "write_latlong_texture", slow_writer)
    s = TemporalSettings(width=32, supersample=1, sh_order=1, filter_kind="box", filter_width=3)
    res = pipeline_mod.process_chunk(cap, s, list(range(9)), tmp_path / "tex", read_frame=reader)
    assert len(res) == 9 and len(list((tmp_path / "tex").iterdir())) == 9
    assert peak["decoded"] <= 3 + pipeline_mod.DECODE_AHEAD + 1
    assert peak["decoded"] >= 3                                            # the window itself was held
    assert 2 <= peak["panoramas"] <= pipeline_mod.ENCODE_BEHIND + 2       # encoding overlapped, and bounded
    assert sum(r.timings.get("encode_wait", 0.0) for r in res) > 0.1     # the loop waited for the encoder


def test_a_missing_frame_fails_naming_it_and_leaves_no_thread(cap, tmp_path):
    def reader(capture, index, settings, expected):
        if index == 5:
            raise FrameError(f"{capture.probe.images[index]}: frame 6 not found")
        return load_probe_frame(capture, index, settings.pixel_policy, settings.working_space, expected)

    before = threading.active_count()
    with pytest.raises(FrameError, match="frame 6 not found"):
        pipeline_mod.process_chunk(cap, SETTINGS, list(range(9)), tmp_path / "tex", read_frame=reader)
    assert threading.active_count() == before
    # the outputs whose windows end before frame 6 were written, as the serial loop writes them
    assert sorted(p.name for p in (tmp_path / "tex").iterdir()) == ["probe.0001.exr", "probe.0002.exr",
                                                                    "probe.0003.exr"]


def _halve_and_report(latlong, index):
    return latlong * np.float32(0.5), {"index": index, "sum": float(latlong.sum())}


def test_frame_transform_feeds_texture_and_sh_and_returns_its_extra(cap, tmp_path):
    plain = pipeline_mod.process_chunk(cap, SETTINGS, [3, 4], None)
    hooked = pipeline_mod.process_chunk(cap, SETTINGS, [3, 4], tmp_path / "tex", frame_transform=_halve_and_report)
    for p, h in zip(plain, hooked):
        np.testing.assert_allclose(h.sh, 0.5 * p.sh, rtol=1e-6, atol=1e-12)
        assert h.peak == pytest.approx(0.5 * p.peak, rel=1e-7)
        assert h.extra["index"] == cap.probe.frames.index(h.frame) and h.extra["sum"] > 0
        assert h.timings["transform"] > 0
    assert plain[0].extra is None


def test_texture_compressions_offered_and_checked():
    assert {"zip", "zip:1", "zip:9", "zips", "piz", "none"} <= set(TEXTURE_COMPRESSIONS)
    assert not any("half" in c or c in ("b44", "dwaa", "dwab", "pxr24") for c in TEXTURE_COMPRESSIONS)  # lossy/half
    assert TemporalSettings().texture_compression == "zip"
    for bad in ("zip:0", "zip:10", "dwaa", "half"):
        with pytest.raises(SettingsError, match="--texture-compression"):
            TemporalSettings(texture_compression=bad)


@pytest.mark.parametrize("comp", ["zip:1", "zip:9", "piz", "none"])
def test_every_texture_compression_is_lossless(tmp_path, comp):
    from usdibl.capture.frames import read_image

    img = np.random.default_rng(3).lognormal(0, 3, (16, 32, 3)).astype(np.float32) * np.float32(1e4)
    assert img.max() > 65504                                                   # beyond half's range
    p = write_latlong_texture(tmp_path / "t.exr", img, compression=comp)
    np.testing.assert_array_equal(read_image(p), img)


def test_a_frame_range_never_replaces_an_output_of_other_frames(cap, tmp_path):
    out = tmp_path / "out"
    run_temporal(cap, out, SETTINGS)
    before = _tree(out)
    with pytest.raises(OutputError, match="holds a temporal output of frames all; --frames 2:3"):
        run_temporal(cap, out, SETTINGS, frames="2:3")
    assert _tree(out) == before
    part = tmp_path / "part"
    assert run_temporal(cap, part, SETTINGS, frames="2:3").frames == (2, 3)
    assert run_temporal(cap, part, SETTINGS, frames="2:3").frames == (2, 3)     # the same range: a rerun


def test_digest_none_writes_the_same_textures_and_sh_and_says_so(cap, tmp_path):
    """``digest="none"`` skips the blake2b read: the same pixels, SH and textures; the layer's
    provenance records that the frames were not digested, and a default run names no digest
    parameter (its layer is the one written before the option existed)."""
    from pxr import Usd

    a = run_temporal(cap, tmp_path / "b2", SETTINGS)
    b = run_temporal(cap, tmp_path / "none", dataclasses.replace(SETTINGS, digest="none"))
    ta, tb = _tree(tmp_path / "b2"), _tree(tmp_path / "none")
    assert {k: v for k, v in ta.items() if k.startswith("textures/")} == \
           {k: v for k, v in tb.items() if k.startswith("textures/")}
    assert [r.sh.tobytes() for r in a.results] == [r.sh.tobytes() for r in b.results]
    assert all(r.digest.startswith("blake2b:") and len(r.digest) == 40 for r in a.results)
    assert {r.digest for r in b.results} == {"none"}
    text = {k: (tmp_path / k / "temporal.usda").read_text() for k in ("b2", "none")}
    assert "9 frames blake2b:" in text["b2"] and "not digested (--digest none)" in text["none"]
    assert "digest =" not in text["b2"] and 'string digest = "none"' in text["none"]
    assert Usd.Stage.Open(str(tmp_path / "none" / "temporal.usda"))
    with pytest.raises(SettingsError, match="--digest must be one of blake2b, none"):
        TemporalSettings(digest="md5")


def test_cli_summary_of_an_unfiltered_run_names_no_width(cap, tmp_path, capsys):
    from usdibl.cli.app import main

    assert main(["temporal", str(cap.path), "-o", str(tmp_path / "o"), "--width", "32", "--supersample", "1",
                 "--filter", "none", "--digest", "none", "-q"]) == 0
    line = capsys.readouterr().out
    assert "no temporal filter;" in line and "filter width" not in line
    assert "not digested" in (tmp_path / "o" / "temporal.usda").read_text()


def test_later_settings_are_checked_and_listed_only_when_not_default():
    from usdibl.temporal.pipeline import LATER_DEFAULTS

    plain = TemporalSettings().as_dict()
    assert not set(LATER_DEFAULTS) & set(plain)                  # a default run's provenance is unchanged
    odd = TemporalSettings(digest="none", dome_schema="DomeLight", texture_format="tx").as_dict()
    assert (odd["digest"], odd["dome_schema"], odd["texture_format"]) == ("none", "DomeLight", "tx")
    for field, flag in (("dome_schema", "--dome-schema"), ("texture_format", "--texture-format")):
        with pytest.raises(SettingsError, match=flag):
            TemporalSettings(**{field: "bogus"})


def test_decode_threads_are_the_usable_cpus(cap, tmp_path):
    """OpenEXR decodes (and encodes) a frame's blocks on every usable core: the decode thread
    takes both cores while the resampling thread waits on it."""
    import OpenImageIO as oiio

    from usdibl.io.images import configure_io_threads
    from usdibl.resources import usable_cpus

    configure_io_threads(1)
    pipeline_mod.process_chunk(cap, SETTINGS, [0], None)
    assert oiio.get_int_attribute("exr_threads") == usable_cpus() == oiio.get_int_attribute("threads")
    pipeline_mod.process_chunk(cap, dataclasses.replace(SETTINGS, threads=1), [0], None)
    assert oiio.get_int_attribute("exr_threads") == 1                    # an explicit share is kept
    configure_io_threads(usable_cpus())
