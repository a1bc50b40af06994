"""Value clips: stitched chunks equal the single layer at every time; frame rates; resumed runs."""
from __future__ import annotations

import math

import numpy as np
import pytest
from pxr import Sdf, Usd

from usdibl.capture.frames import read_image
from usdibl.capture.manifest import load_capture
from usdibl.probe.resample import resample_latlong
from usdibl.temporal import TemporalSettings, run_temporal
from usdibl.usd.clips import CLIP_ATTRIBUTES, CLIP_NAME, MARKER_NAME, read_chunk_marker
from usdibl.usd.temporal_layer import DOME_PATH
from usdibl.usd.validate import validate_stage
from usdibl_samples.environment import write_environment_capture

W = 32
SETTINGS = TemporalSettings(width=W, supersample=2)
FRAMES = range(1001, 1011)
GAINS = [1.0, 1.5, 0.8, 1.2, 1.0, 3.0, 1.0, 0.7, 1.0, 1.1]
TEX, ORIENT, SH = CLIP_ATTRIBUTES


@pytest.fixture(scope="module")
def capture(tmp_path_factory, hdri):
    pano = resample_latlong(np.array(hdri("courtyard")), 128, supersample=2).image
    d = tmp_path_factory.mktemp("clips_cap")
    cap = write_environment_capture(pano, d / "cap", frames=FRAMES, size=64, yaw_per_frame_deg=7.0, gains=GAINS,
                                    supersample=2)
    return load_capture(cap.manifest)


@pytest.fixture(scope="module")
def single(tmp_path_factory, capture):
    out = tmp_path_factory.mktemp("clips_single") / "out"
    return run_temporal(capture, out, SETTINGS)


def _values(prim, t):
    tex = prim.GetAttribute(TEX).Get(t)
    return (read_image(tex.resolvedPath), prim.GetAttribute(ORIENT).Get(t),
            np.array(prim.GetAttribute(SH).Get(t)), tex)


def test_stitched_equals_single_layer_at_every_time(capture, single, tmp_path):
    res = run_temporal(capture, tmp_path / "out", SETTINGS, chunk_frames=3)
    out = tmp_path / "out"
    assert sorted(p.name for p in (out / "chunks").iterdir()) == ["1001_1003", "1004_1006", "1007_1009", "1010_1010"]
    assert res.frames == tuple(FRAMES) and res.layer == out / "temporal.usda"
    stage_c, stage_s = Usd.Stage.Open(str(res.layer)), Usd.Stage.Open(str(single.layer))
    pc, ps = stage_c.GetPrimAtPath(DOME_PATH), stage_s.GetPrimAtPath(DOME_PATH)
    # every time code (frame) before, inside and after the range: identical values; between frames
    # (across every chunk border too) textures are held and orient / SH interpolate alike, to the
    # float32 rounding of the clip's time mapping
    for t in np.arange(999.0, 1012.01, 0.25):
        img_c, rot_c, sh_c, tex_c = _values(pc, t)
        img_s, rot_s, sh_s, tex_s = _values(ps, t)
        assert tex_c.resolvedPath != tex_s.resolvedPath and tex_c.resolvedPath.endswith(tex_s.path[1:])
        assert np.array_equal(img_c, img_s), t
        if t == int(t):
            assert rot_c == rot_s, (t, rot_c, rot_s)
            assert np.array_equal(sh_c, sh_s), t
        else:
            np.testing.assert_allclose(np.array([rot_c.GetReal(), *rot_c.GetImaginary()]),
                                       np.array([rot_s.GetReal(), *rot_s.GetImaginary()]), rtol=0, atol=1e-6)
            np.testing.assert_allclose(sh_c, sh_s, rtol=1e-6, atol=1e-6)
        for name in CLIP_ATTRIBUTES:
            assert pc.GetAttribute(name).GetResolveInfo(t).GetSource() == Usd.ResolveInfoSourceValueClips
    # default time: the first frame, like the single layer's default
    assert np.array_equal(read_image(pc.GetAttribute(TEX).Get().resolvedPath),
                          read_image(ps.GetAttribute(TEX).Get().resolvedPath))
    # every other attribute of the dome is the same
    names = {a.GetName() for a in ps.GetAttributes()}
    assert names == {a.GetName() for a in pc.GetAttributes()}
    for name in names - set(CLIP_ATTRIBUTES):
        assert pc.GetAttribute(name).Get() == ps.GetAttribute(name).Get(), name
    assert (stage_c.GetStartTimeCode(), stage_c.GetEndTimeCode(), stage_c.GetTimeCodesPerSecond()) == (1001, 1010, 25)
    # the root holds no opinion (no time sample, no default) on a clip-driven attribute
    root = Sdf.Layer.FindOrOpen(str(res.layer))
    spec = root.GetPrimAtPath(DOME_PATH)
    assert spec.GetInfo("clips")["default"]["primPath"] == DOME_PATH
    for name in CLIP_ATTRIBUTES:
        assert name not in spec.properties
    assert root.subLayerPaths == ["./temporal.topology.usda"]
    topo = Sdf.Layer.FindOrOpen(str(out / "temporal.topology.usda"))
    for name in CLIP_ATTRIBUTES:
        attr = topo.GetAttributeAtPath(f"{DOME_PATH}.{name}")
        assert attr.HasDefaultValue() and topo.GetNumTimeSamplesForPath(attr.path) == 0
    assert (out / "temporal.manifest.usda").is_file()
    errors = [i for i in validate_stage(stage_c) if i.severity == "Error"]
    assert not errors, errors
    prov = root.customLayerData["usdibl"]
    assert prov["parameters"]["chunk_frames"] == 3 and prov["inputs"]["frames"] == \
        Sdf.Layer.FindOrOpen(str(single.layer)).customLayerData["usdibl"]["inputs"]["frames"]


@pytest.mark.parametrize("chunk_frames", [None, 4], ids=["single-layer", "clips"])
def test_fps_out_24_on_a_25_fps_capture(capture, single, tmp_path, chunk_frames):
    """Rule: at shot time code t the dome shows capture frame floor(t * 25 / 24) (held), clamped to
    the capture's frames; orient and SH interpolate between the retimed frames."""
    res = run_temporal(capture, tmp_path / "out", SETTINGS, fps_out=24.0, chunk_frames=chunk_frames)
    layer = Sdf.Layer.FindOrOpen(str(res.layer))
    assert layer.timeCodesPerSecond == 24 and layer.framesPerSecond == 24
    assert (layer.startTimeCode, layer.endTimeCode) == (1001 * 24 / 25, 1010 * 24 / 25)
    shot = Sdf.Layer.CreateAnonymous("shot.usda")
    shot.timeCodesPerSecond = shot.framesPerSecond = 24
    shot.subLayerPaths.append(str(res.layer))
    stage = Usd.Stage.Open(shot)
    dome = stage.GetPrimAtPath(DOME_PATH)
    # the alternative: the 25 fps layer itself under the 24 fps shot (USD retimes it by 24/25)
    retimed = Sdf.Layer.CreateAnonymous("shot25.usda")
    retimed.timeCodesPerSecond = retimed.framesPerSecond = 24
    retimed.subLayerPaths.append(str(single.layer))
    stage25 = Usd.Stage.Open(retimed)
    dome25 = stage25.GetPrimAtPath(DOME_PATH)
    textures = single.layer.parent / "textures"
    seen = set()
    for t in range(955, 975):
        f = min(max(math.floor(t * 25 / 24), 1001), 1010)
        seen.add(f)
        tex = dome.GetAttribute(TEX).Get(t)
        assert tex.resolvedPath.endswith(f"probe.{f}.exr"), (t, f, tex)
        assert np.array_equal(read_image(tex.resolvedPath), read_image(textures / f"probe.{f}.exr"))
        assert dome25.GetAttribute(TEX).Get(t).resolvedPath.endswith(f"probe.{f}.exr")
        np.testing.assert_allclose(np.array(dome.GetAttribute(SH).Get(t)), np.array(dome25.GetAttribute(SH).Get(t)),
                                   rtol=1e-5, atol=1e-6)
        q, q25 = dome.GetAttribute(ORIENT).Get(t), dome25.GetAttribute(ORIENT).Get(t)
        assert abs(abs(float(q.GetReal() * q25.GetReal() + np.dot(q.GetImaginary(), q25.GetImaginary()))) - 1) < 1e-6
    assert seen == set(FRAMES)          # (24 shot frames show 24 of every 25 capture frames: 1025 is skipped)
    # shot frames 961 and 962 both show capture frame 1001 / 1002: 961 * 25 / 24 = 1001.04, 962 -> 1002.08
    assert dome.GetAttribute(TEX).Get(961).resolvedPath.endswith("probe.1001.exr")
    # the layer-offset recipe of docs/scaling.md: first frames aligned (shot 1001 = capture 1001)
    aligned = Sdf.Layer.CreateAnonymous("aligned.usda")
    aligned.timeCodesPerSecond = aligned.framesPerSecond = 24
    aligned.subLayerPaths.append(str(single.layer))
    aligned.subLayerOffsets[0] = Sdf.LayerOffset(1001 - 1001 * 24 / 25, 1.0)
    stage_al = Usd.Stage.Open(aligned)
    dome_al = stage_al.GetPrimAtPath(DOME_PATH)
    for t, f in ((1001, 1001), (1002, 1002), (1006, 1006), (1009, 1009)):   # 1009 -> 1001 + 8 * 25 / 24 = 1009.3
        assert dome_al.GetAttribute(TEX).Get(t).resolvedPath.endswith(f"probe.{f}.exr"), (t, f)


def _snapshot(chunks):
    return {p.relative_to(chunks).as_posix(): (p.stat().st_mtime_ns, p.stat().st_ino)
            for p in sorted(chunks.rglob("*")) if p.is_file()}


def test_rerun_redoes_only_damaged_chunks(capture, single, tmp_path):
    out = tmp_path / "out"
    run_temporal(capture, out, SETTINGS, chunk_frames=3)
    chunks = out / "chunks"
    first = _snapshot(chunks)
    clip_bytes = (chunks / "1004_1006" / CLIP_NAME).read_bytes()

    # a rerun with nothing changed rewrites no chunk
    run_temporal(capture, out, SETTINGS, chunk_frames=3)
    assert _snapshot(chunks) == first

    # a crash mid-chunk: clip truncated, marker never written -> detected and redone, others untouched
    damaged = chunks / "1004_1006"
    clip = damaged / CLIP_NAME
    clip.write_bytes(clip_bytes[: len(clip_bytes) // 3])
    (damaged / MARKER_NAME).unlink()
    assert read_chunk_marker(damaged, "any") is None
    run_temporal(capture, out, SETTINGS, chunk_frames=3)
    after = _snapshot(chunks)
    assert set(after) == set(first)
    for rel, st in first.items():
        if rel.startswith("1004_1006/"):
            assert after[rel] != st, rel
        else:
            assert after[rel] == st, rel
    assert clip.read_bytes() == clip_bytes     # the same bytes again

    # a damaged texture under a valid marker: the digest catches it
    tex = chunks / "1007_1009" / "textures" / "probe.1008.exr"
    good = tex.read_bytes()
    tex.write_bytes(good[:-1] + bytes([good[-1] ^ 0xFF]))
    run_temporal(capture, out, SETTINGS, chunk_frames=3)
    assert tex.read_bytes() == good
    now = _snapshot(chunks)
    assert all(now[r] == after[r] for r in after if not r.startswith("1007_1009/"))

    # the final stage equals the single layer at every frame
    stage_c, stage_s = Usd.Stage.Open(str(out / "temporal.usda")), Usd.Stage.Open(str(single.layer))
    pc, ps = stage_c.GetPrimAtPath(DOME_PATH), stage_s.GetPrimAtPath(DOME_PATH)
    for t in FRAMES:
        a, b = _values(pc, t), _values(ps, t)
        assert np.array_equal(a[0], b[0]) and a[1] == b[1] and np.array_equal(a[2], b[2])

    # other settings: every chunk is redone; another chunking: stale folders go
    run_temporal(capture, out, TemporalSettings(width=W, supersample=2, sh_order=1), chunk_frames=5)
    assert sorted(p.name for p in chunks.iterdir()) == ["1001_1005", "1006_1010"]
    stage = Usd.Stage.Open(str(out / "temporal.usda"))
    assert len(stage.GetPrimAtPath(DOME_PATH).GetAttribute(SH).Get(1003)) == 4


def test_cli_chunk_frames_and_fps_out(capture, tmp_path, capsys):
    from usdibl.cli import main

    out = tmp_path / "out"
    assert main(["temporal", str(capture.path), "-o", str(out), "--width", "16", "--supersample", "1",
                 "--chunk-frames", "4", "--fps-out", "24", "-q"]) == 0
    assert "wrote" in capsys.readouterr().out
    layer = Sdf.Layer.FindOrOpen(str(out / "temporal.usda"))
    assert layer.timeCodesPerSecond == 24 and layer.customLayerData["usdibl"]["parameters"]["chunk_frames"] == 4
    assert sorted(p.name for p in (out / "chunks").iterdir()) == ["1001_1004", "1005_1008", "1009_1010"]
    with pytest.raises(SystemExit) as refused:          # a flag out of range: argparse's one line, exit 2
        main(["temporal", str(capture.path), "-o", str(out), "--fps-out", "0", "-q"])
    assert refused.value.code == 2
