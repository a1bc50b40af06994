"""``--sources`` end to end through run_temporal: one layer and value clips (``chunk_frames``).

A rotating, flickering lat-long probe of a two-tone sky with a sun: every frame gives one
source whose power plus the remainder texture's equals the unsplit texture's, the layer holds
one DistantLight for the sun (not one per frame, not one per chunk) pointing at the sun in the
world, its samples held between frames, and the clip mode writes the same light."""
import numpy as np
import pytest
from pxr import Gf, Usd, UsdLux

from usdibl.capture.frames import read_image
from usdibl.capture.manifest import load_capture
from usdibl.probe.latlong import latlong_directions, latlong_solid_angles
from usdibl.temporal import TemporalSettings, run_temporal
from usdibl.usd.temporal_layer import DOME_PATH, SOURCES_PATH
from usdibl_samples.environment import write_environment_capture

W_IN, W_OUT = 128, 64
SUN = np.array([0.5, 0.7, -0.5]) / np.linalg.norm([0.5, 0.7, -0.5])
GAINS = [1.0, 1.4, 0.8, 1.2]
SETTINGS = TemporalSettings(width=W_OUT, supersample=1, filter_kind="none", sh_order=2)


def _sky():
    d = latlong_directions(W_IN, W_IN // 2, np.float64)
    sky = np.where(d[..., 1:2] > 0, np.array([0.6, 0.8, 1.0]), np.array([0.3, 0.25, 0.2]))
    sun = (d @ SUN > np.cos(np.radians(7.0)))[..., None] * np.array([400.0, 380.0, 340.0])
    return (sky + sun).astype(np.float32)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("sources_run")
    c = write_environment_capture(_sky(), d / "cap", frames=range(1, 5), projection="latlong", size=W_IN,
                                  supersample=2, yaw_per_frame_deg=20.0, gains=GAINS)
    cap = load_capture(c.manifest)
    return {"cap": cap, "plain": run_temporal(cap, d / "plain", SETTINGS),
            "one": run_temporal(cap, d / "one", SETTINGS, sources=1),
            "clips": run_temporal(cap, d / "clips", SETTINGS, sources=1, chunk_frames=2), "dir": d}


def _power(img):
    return (img.astype(np.float64) * latlong_solid_angles(img.shape[1], img.shape[0])[..., None]).sum((0, 1))


def _light(path):
    stage = Usd.Stage.Open(str(path))
    scope = stage.GetPrimAtPath(SOURCES_PATH)
    return stage, [p for p in scope.GetChildren()] if scope else []


def test_source_plus_remainder_is_the_unsplit_texture(runs):
    d = runs["dir"]
    for plain, split in zip(runs["plain"].results, runs["one"].results):
        assert len(split.extra) == 1
        whole = _power(read_image(d / "plain" / "textures" / plain.texture))
        rest = _power(read_image(d / "one" / "textures" / split.texture))
        np.testing.assert_allclose(rest + split.extra[0].power, whole, rtol=1e-9)
        assert split.extra[0].power[0] > 0.5 * whole[0]                 # the sun is most of the energy
        assert split.peak < 0.01 * plain.peak                             # and is gone from the texture


def test_one_held_distant_light_per_source_pointing_at_the_sun(runs):
    stage, prims = _light(runs["dir"] / "one" / "temporal.usda")
    assert [p.GetName() for p in prims] == ["Source_0"]
    light = UsdLux.DistantLight(prims[0])
    assert light.GetNormalizeAttr().Get() is True
    for k, r in enumerate(runs["one"].results):
        t = float(r.frame)
        e = np.asarray(light.GetIntensityAttr().Get(t)) * np.array(light.GetColorAttr().Get(t))
        np.testing.assert_allclose(e, r.extra[0].irradiance, rtol=1e-5)
        if k + 1 < len(GAINS):                                           # held, not interpolated
            assert light.GetIntensityAttr().Get(t + 0.5) == light.GetIntensityAttr().Get(t)
            assert light.GetIntensityAttr().Get(t + 0.999) == light.GetIntensityAttr().Get(t)
        z = np.array(Gf.Matrix4d(light.ComputeLocalToWorldTransform(t)).ExtractRotationMatrix())[2]
        assert np.degrees(np.arccos(np.clip(z @ SUN, -1, 1))) < 3.0       # the world's sun, whatever the yaw
    ratio = [float(light.GetIntensityAttr().Get(float(r.frame))) for r in runs["one"].results]
    np.testing.assert_allclose(np.array(ratio) / ratio[0], np.array(GAINS) / GAINS[0], rtol=2e-3)


def test_clips_write_the_same_light_once_across_chunks(runs):
    stage, prims = _light(runs["dir"] / "clips" / "temporal.usda")
    assert [p.GetName() for p in prims] == ["Source_0"]                  # one prim over both chunks
    _, single = _light(runs["dir"] / "one" / "temporal.usda")
    a, b = UsdLux.DistantLight(single[0]), UsdLux.DistantLight(prims[0])
    for f in (1.0, 1.5, 2.0, 3.0, 3.5, 4.0):
        assert b.GetIntensityAttr().Get(f) == pytest.approx(a.GetIntensityAttr().Get(f), rel=1e-6)
        np.testing.assert_allclose(np.array(b.ComputeLocalToWorldTransform(f)),
                                   np.array(a.ComputeLocalToWorldTransform(f)), atol=1e-6)
    # the clips carry the remainder: the dome's texture at frame 3 is the split one
    dome = stage.GetPrimAtPath(DOME_PATH)
    tex = dome.GetAttribute("inputs:texture:file").Get(3.0).resolvedPath
    rest = read_image(tex)
    np.testing.assert_array_equal(rest, read_image(runs["dir"] / "one" / "textures" / runs["one"].results[2].texture))


def test_cli_sources_with_chunks_records_the_spec(runs, tmp_path):
    from usdibl.cli.app import main

    out = tmp_path / "cli"
    assert main(["temporal", str(runs["cap"].path), "-o", str(out), "--width", str(W_OUT), "--supersample", "1",
                 "--filter", "none", "--sources", "1", "--chunk-frames", "3", "-q"]) == 0
    stage, prims = _light(out / "temporal.usda")
    assert [p.GetName() for p in prims] == ["Source_0"]
    assert stage.GetRootLayer().customLayerData["usdibl"]["parameters"]["sources"] == 1
