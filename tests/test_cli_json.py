"""The ``--json`` contract on every command (usdibl.cli.app.JSON_KEYS): one JSON object on
stdout, and a structured ``summary`` naming the files the command wrote (which exist) and the
numbers it decided, checked against the inputs' truth where there is one.

Built-in tiny captures, made once per module: a 2-frame mirror-ball capture (96 px, a 32x64
panorama) and the sample room's spatial capture at 64 px on a 2x2x2 grid (``samples make``).
The focal and spatial runs also show their progress lines (one per phase, stderr not a
terminal). ``demo --quick`` (about 13 s) and ``bench render --quick`` (about 12 s) are the
slowest; the whole file took 30-45 s on the shared 2-CPU machine.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from usdibl.cli.app import JSON_KEYS, main
from usdibl.spatial.focal_stage import FOCAL_PHASES
from usdibl.spatial.spatial_stage import SPATIAL_PHASES

#: size of the mirror-ball frames (px; the ball fills the frame): 48 px left only 37% of the rim
#: supporting capture check's fit, 96 px is enough
BALL = 96


def _run(capsys, argv: list[str], stderr: list[str] | None = None) -> dict:
    assert main(argv) == 0, capsys.readouterr().err
    cap = capsys.readouterr()
    if stderr is not None:
        stderr.append(cap.err)
    return json.loads(cap.out)       # the whole of stdout is one object


def _phase_lines(err: str, name: str, phases) -> None:
    """stderr is not a terminal here: one progress line per phase, each naming the phase done."""
    lines = [ln for ln in err.splitlines() if ln.startswith(f"usdibl {name}: ")]
    assert len(lines) == len(phases), err
    for i, (ln, phase) in enumerate(zip(lines, phases), 1):
        assert ln.startswith(f"usdibl {name}: {i}/{len(phases)} phase ") and ln.endswith(f"({phase} done)"), ln


def _wrapped(capsys, argv: list[str], command: str, stderr: list[str] | None = None) -> dict:
    obj = _run(capsys, argv, stderr)
    assert tuple(obj) == JSON_KEYS
    assert obj["command"] == command and obj["ok"] is True and obj["exit_code"] == 0 and obj["error"] is None
    assert isinstance(obj["summary"], dict) and obj["messages"], obj
    return obj["summary"]


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    from usdibl_samples.environment import write_environment_capture

    root = tmp_path_factory.mktemp("json_env")
    pano = np.ones((32, 64, 3), np.float32)
    pano[:16] *= 4.0                                     # a brighter upper half: something to see
    cap = write_environment_capture(pano, root / "cap", frames=range(1, 3), size=BALL, supersample=1)
    return root, Path(cap.manifest)


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    """A folder for ``samples make spatial`` (made by the test, which checks its --json) and the stages."""
    return tmp_path_factory.mktemp("json_room")


def test_samples_make_and_the_room_stages(room, capsys):
    cap = room / "cap"
    s = _wrapped(capsys, ["samples", "make", "spatial", "-o", str(cap), "--res", "64", "--grid", "2",
                          "--supersample", "1", "--json", "-q"], "samples make")
    assert s["name"] == "spatial" and s["output"] == str(cap.absolute()) and s["seed"] == 0
    assert all(Path(p).is_file() for p in s["paths"]) and {"capture.json", "truth.json"} <= set(s["entries"])
    assert len(list((cap / "probe").glob("*.exr"))) == 8                               # the 2x2x2 grid

    err: list[str] = []
    f = _wrapped(capsys, ["focal", str(cap), "-o", str(room / "foc"), "--stride", "2", "--threads", "2",
                          "--json"], "focal", err)
    _phase_lines(err[-1], "focal", FOCAL_PHASES)
    for key in ("volume_vdb", "volume_layer", "lights_layer"):
        assert Path(f[key]).is_file() and Path(f[key]).parent == room / "foc", key
    assert all(Path(p).is_file() for p in f["textures"]) and len(f["textures"]) <= f["lights"] + 1
    assert f["voxels"] > 0 and f["voxels"] <= np.prod(f["grid_dims"]) and f["samples"] == 8 * 32 * 16
    assert f["threshold"]["method"] and f["threshold"]["value"] > 0

    g = _wrapped(capsys, ["focal-surface", f["volume_vdb"], "--plane", "0,1.5,0", "0,1,0", "--size", "2",
                          "--res", "8", "-o", str(room / "slice.exr"), "--json"], "focal-surface")
    assert Path(g["output"]).is_file() and g["res"] == 8 and g["plane_normal"] == [0, 1, 0]

    s = _wrapped(capsys, ["spatial", str(cap), "-o", str(room / "sp"), "--stride", "2", "--threads", "2",
                          "--far-field-width", "32", "--texel-size", "0.1", "--json"], "spatial", err)
    _phase_lines(err[-1], "spatial", SPATIAL_PHASES)
    assert Path(s["layer"]).is_file() and Path(s["layer"]).parent == room / "sp"
    assert s["decisions"]["texel_size"] == {"value": 0.1, "from": "given"}
    # the sample room is a box: six wall/floor/ceiling meshes
    assert {"ceiling", "floor"} <= set(s["textures"]) and len(s["textures"]) == 6 and s["lights"] >= 1

    p = _wrapped(capsys, ["prt-bake", s["layer"], "-o", str(room / "prt.usda"), "--dirs", "8", "--order", "1",
                          "--json"], "prt-bake")
    assert Path(p["output"]).is_file() and (p["order"], p["dirs"]) == (1, 8)


def test_temporal_and_analyze(env, capsys):
    root, manifest = env
    s = _wrapped(capsys, ["temporal", str(manifest), "-o", str(root / "t"), "--width", "16", "-q", "--json"],
                 "temporal")
    assert Path(s["layer"]).is_file() and Path(s["layer"]).parent == root / "t"
    assert (s["frames"], s["frame_range"], s["width"], s["sh_order"]) == (2, [1, 2], 16, 2)
    assert s["sh_order_given"] is False and s["pixel_policy_repaired"] == 0 and s["filter"]
    a = _run(capsys, ["analyze", str(manifest), "--width", "16", "--max-order", "2", "--json"])  # its own object
    assert {"dome", "sh_order", "spatial_model_needed", "lights"} <= set(a)
    assert a["spatial_model_needed"] is False               # one far-field panorama, a still probe


def test_capture_init_and_check(env, capsys):
    root, manifest = env
    out = root / "init.json"
    i = _run(capsys, ["capture", "init", str(manifest.parent), "-o", str(out), "--fps", "25", "--json"])
    assert Path(i["manifest"]).is_file() and i["sequence"]
    ball = i["ball"]
    truth = json.loads(manifest.read_text())["probe"]["mirrorball"]
    assert np.hypot(*np.subtract(ball["center_px"], truth["center_px"])) < 0.5
    assert abs(ball["radius_px"] - truth["radius_px"]) < 0.5
    png = root / "overlay.png"
    c = _run(capsys, ["capture", "check", str(manifest), "-o", str(png), "--json"])
    assert c["overlay"] == str(png) and png.is_file() and c["frame"] == 1 and c["warnings"] == []


def test_demo_quick(tmp_path, capsys):
    s = _wrapped(capsys, ["demo", "--quick", "-o", str(tmp_path / "demo"), "-q", "--json"], "demo")
    assert s["quick"] is True and s["output"] == str((tmp_path / "demo").absolute())
    assert {"capture", "temporal", "focal"} <= set(s["entries"]) and s["lines"]
    names = {Path(p).relative_to(tmp_path / "demo").as_posix() for p in s["layers"]}
    assert {"temporal/temporal.usda", "focal/volume.usda", "focal/lights.usda"} <= names
    assert all(Path(p).is_file() for p in s["layers"])
    # the capture it made: 8 frames, as its first line says
    assert s["lines"][0].startswith("capture: ") and "8 mirror-ball frames" in s["lines"][0]


def test_bench_quick(tmp_path, capsys):
    out = tmp_path / "bench"
    s = _wrapped(capsys, ["bench", "render", "--quick", "-o", str(out), "-q", "--json"], "bench")
    assert (s["suite"], s["output"], s["quick"]) == ("render", str(out.absolute()), True)
    assert s["reports"] == [str(out.absolute() / "render.json"), str(out.absolute() / "render.md")]
    assert json.loads((out / "render.json").read_text())     # the report it names is the JSON written
