"""usdibl temporal --texture-format tx --dome-schema DomeLight: the layer points at the .tx
textures written beside the EXRs, reruns write the same bytes, value clips carry both."""
from __future__ import annotations

import hashlib

import numpy as np
import pytest
from pxr import Usd

from usdibl.cli import main
from usdibl.usd.temporal_layer import DOME_PATH
from usdibl_samples.environment import write_environment_capture


@pytest.fixture(scope="module")
def capture(tmp_path_factory, hdri):
    d = tmp_path_factory.mktemp("txcap")
    return write_environment_capture(np.array(hdri("courtyard")), d / "cap", frames=range(1, 3), size=96,
                                     yaw_per_frame_deg=20.0, supersample=2)


def _run(capture, out, *extra):
    return main(["temporal", str(capture.manifest), "-o", str(out), "--width", "32", "--filter", "none", "-q",
                 *extra])


def _digests(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.glob("*.tx"))}


def test_tx_textures_and_plain_dome_light(capture, tmp_path):
    assert _run(capture, tmp_path / "a", "--texture-format", "tx", "--dome-schema", "DomeLight") == 0
    stage = Usd.Stage.Open(str(tmp_path / "a" / "temporal.usda"))
    prim = stage.GetPrimAtPath(DOME_PATH)
    assert prim.GetTypeName() == "DomeLight" and not prim.HasAttribute("poleAxis")
    tex = prim.GetAttribute("inputs:texture:file")
    for t in (1.0, 2.0):
        asset = tex.Get(Usd.TimeCode(t))
        assert asset.path.endswith(".tx") and asset.resolvedPath, asset
    assert len(_digests(tmp_path / "a" / "textures")) == 2
    assert _run(capture, tmp_path / "b", "--texture-format", "tx", "--dome-schema", "DomeLight") == 0
    assert _digests(tmp_path / "a" / "textures") == _digests(tmp_path / "b" / "textures")


def test_cli_value_clips_with_tx(capture, tmp_path):
    assert _run(capture, tmp_path / "c", "--texture-format", "tx", "--dome-schema", "DomeLight",
                "--chunk-frames", "1") == 0
    stage = Usd.Stage.Open(str(tmp_path / "c" / "temporal.usda"))
    prim = stage.GetPrimAtPath(DOME_PATH)
    assert prim.GetTypeName() == "DomeLight"
    assert prim.GetAttribute("inputs:texture:file").Get(Usd.TimeCode(2.0)).path.endswith(".tx")


def test_value_clips_carry_the_schema_and_the_tx_textures(capture, tmp_path):
    from usdibl.capture.manifest import load_capture
    from usdibl.temporal import TemporalSettings, run_temporal
    from usdibl_hydra import radiance_along

    s = TemporalSettings(width=32, supersample=1, filter_kind="none", dome_schema="DomeLight", texture_format="tx")
    single = run_temporal(load_capture(capture.manifest), tmp_path / "single", s).layer
    clipped = run_temporal(load_capture(capture.manifest), tmp_path / "clips", s, chunk_frames=1).layer
    stage = Usd.Stage.Open(str(clipped))
    prim = stage.GetPrimAtPath(DOME_PATH)
    assert prim.GetTypeName() == "DomeLight"
    for t in (1.0, 2.0):
        asset = prim.GetAttribute("inputs:texture:file").Get(Usd.TimeCode(t))
        assert asset.path.endswith(".tx") and asset.resolvedPath, asset
    d = np.random.default_rng(5).standard_normal((1000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    for t in (1.0, 2.0):
        a = radiance_along(single, np.zeros_like(d), d, time=t, spp=1, max_depth=1)
        b = radiance_along(clipped, np.zeros_like(d), d, time=t, spp=1, max_depth=1)
        assert np.mean(np.all(np.isclose(a, b, rtol=1e-5), axis=1)) > 0.99, t
        assert a.std() > 0.1 * a.mean() > 0   # the .tx was read (a missing texture is a constant dome)
