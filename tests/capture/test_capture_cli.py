"""``usdibl capture init`` and ``capture check`` on a rendered capture (usdibl_samples)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from usdibl.capture.manifest import load_capture
from usdibl.cli.capture import EXIT_CHECK_FAILED, main
from usdibl_samples import captures


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    out = tmp_path_factory.mktemp("cap")
    captures.temporal(out, frames=3, res=128, supersample=2)
    truth = json.loads((out / "capture.json").read_text())
    return out, truth


def test_init_finds_sequence_and_ball(rendered, tmp_path, capsys):
    folder, truth = rendered
    manifest = tmp_path / "capture.json"
    assert main(["capture", "init", str(folder), "-o", str(manifest), "--fps", "24", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["sequence"]["pattern"] == "probe/probe.####.exr"
    cap = load_capture(manifest)
    assert cap.probe.frames == (1001, 1002, 1003) and cap.fps == 24.0 and cap.probe.projection == "mirrorball"
    want = truth["probe"]["mirrorball"]
    got = cap.probe.mirrorball
    # the rendered ball fills the frame on a black background (no stand): measured within 0.05 px
    assert np.hypot(got.center_px[0] - want["center_px"][0], got.center_px[1] - want["center_px"][1]) < 0.3
    assert abs(got.radius_px - want["radius_px"]) < 0.3
    assert report["ball"]["residual_px"] < 0.5
    assert [str(p) for p in cap.probe.images] == [str((folder / "probe" / f"probe.{f}.exr").resolve())
                                                   for f in (1001, 1002, 1003)]


def test_init_refuses_to_overwrite(rendered, tmp_path):
    folder, _ = rendered
    manifest = tmp_path / "capture.json"
    manifest.write_text("{}")
    assert main(["capture", "init", str(folder), "-o", str(manifest)]) == 2
    assert manifest.read_text() == "{}"


def test_check_warns_and_draws_overlay(rendered, tmp_path, capsys):
    import OpenImageIO as oiio

    folder, truth = rendered
    assert main(["capture", "check", str(folder / "capture.json"), "--strict"]) == 0
    data = json.loads((folder / "capture.json").read_text())
    data["probe"]["mirrorball"]["radius_px"] += 5.0
    data["probe"]["images"] = str(folder / "probe" / "probe.####.exr")
    bad = tmp_path / "capture.json"
    bad.write_text(json.dumps(data))
    png = tmp_path / "overlay.png"
    capsys.readouterr()
    assert main(["capture", "check", str(bad), "-o", str(png), "--strict", "--json"]) == EXIT_CHECK_FAILED
    report = json.loads(capsys.readouterr().out)
    assert abs(report["d_radius_px"] - 5.0) < 0.3
    assert report["warnings"][0].startswith(f"radius {abs(report['d_radius_px']):.1f} px larger than the fitted edge")
    img = oiio.ImageBuf(str(png))
    assert (img.spec().width, img.spec().height, img.spec().format) == (128, 128, oiio.TypeDesc("uint8"))
    px = np.asarray(img.get_pixels(oiio.UINT8))
    assert (px[..., 0] > 200).any() and (px[..., 1] > 200).any()   # the red rim band, the green circle
    assert main(["capture", "check", str(bad), "-o", str(tmp_path / "overlay.exr")]) == 2
