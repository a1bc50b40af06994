"""Hostile input at the command line (issue 16): one row per case.

Every row asserts exit code 2, exactly one stderr line that names the path or flag, no
traceback, nothing left beside OUT, and the inputs byte-identical. Rows run in-process through
``usdibl.cli.main``; the read-only rows run in a subprocess: the folder has mode 0555, and when
the tests run as root (whom file modes do not stop) the child runs in a private mount namespace
where the folder is bind-mounted read-only.
"""
from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from usdibl.cli import main
from usdibl.cli.app import EXIT_INTERRUPTED, EXIT_USER_ERROR, run_parsed, user_error_types
from usdibl.errors import FrameError
from usdibl_samples.environment import write_environment_capture

def _digest_tree(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _stage(folder: Path) -> Path:
    """A one-sphere stage with a textured dome and a camera (render and prt-bake input)."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux

    from usdibl.capture.frames import write_exr

    write_exr(folder / "sky.exr", np.ones((4, 8, 3), np.float32))
    stage = Usd.Stage.CreateNew(str(folder / "scene.usda"))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    dome = UsdLux.DomeLight.Define(stage, "/Dome")
    dome.CreateTextureFileAttr(Sdf.AssetPath("./sky.exr"))
    UsdGeom.Sphere.Define(stage, "/Ball")
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    view = Gf.Matrix4d().SetLookAt(Gf.Vec3d(0, 0, 5), Gf.Vec3d(0, 0, 0), Gf.Vec3d(0, 1, 0))
    cam.AddTransformOp().Set(view.GetInverse())
    stage.GetRootLayer().Save()
    return folder / "scene.usda"


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """A folder holding a 2-frame capture, a stage, odd layers and a read-only folder."""
    from pxr import Sdf, Usd

    root = tmp_path_factory.mktemp("inputs")
    cap = write_environment_capture(np.ones((32, 64, 3), np.float32), root / "cap", frames=range(1, 3), size=48,
                                    supersample=1)
    scene = _stage(root)
    loop = Sdf.Layer.CreateNew(str(root / "loop.usda"))
    loop.subLayerPaths.append("./loop.usda")
    loop.subLayerPaths.append("./scene.usda")
    loop.Save()
    claims = Usd.Stage.CreateNew(str(root / "claims.usda"))
    claims.GetRootLayer().subLayerPaths.append("./scene.usda")
    over = claims.OverridePrim("/Dome")
    over.CreateAttribute("usdibl:sh:order", Sdf.ValueTypeNames.Int).Set(100000)
    claims.GetRootLayer().Save()
    (root / "a_file").write_text("not a folder\n")
    (root / "a_folder").mkdir()
    (root / "volume.vdb").write_bytes(b"not read: refused before")
    owned = root / "owned"                 # an earlier focal output, as its ownership record says
    (owned / "lights").mkdir(parents=True)
    (owned / "lights" / "Light_1.exr").write_bytes(b"a texture lights.usda uses")
    (owned / "lights.usda").write_text("#usda 1.0\n")
    (owned / ".usdibl-output.json").write_text(json.dumps(
        {"usdibl_output": 1, "stage": "focal", "root": "lights.usda",
         "entries": {"lights": ["lights/Light_1.exr"], "lights.usda": None}}))
    ro = root / "readonly"
    ro.mkdir()
    os.chmod(ro, 0o555)
    yield {"root": root, "cap": str(cap.manifest), "scene": str(scene), "loop": str(root / "loop.usda"),
           "claims": str(root / "claims.usda")}
    os.chmod(ro, 0o755)


# id, argv (with {cap} {scene} {loop} {claims} {root} {out}), what the one line must name
ROWS = [
    ("temporal -o a file", ["temporal", "{cap}", "-o", "{root}/a_file"], "{root}/a_file"),
    ("render -o a folder", ["render", "{scene}", "-o", "{root}/a_folder"], "{root}/a_folder"),
    ("prt-bake -o a folder", ["prt-bake", "{scene}", "-o", "{root}/a_folder"], "{root}/a_folder"),
    ("render -o the input", ["render", "{scene}", "-o", "{scene}"], "{scene}"),
    ("render -o a texture it composes", ["render", "{scene}", "-o", "{root}/sky.exr"], "sky.exr"),
    ("prt-bake -o the input", ["prt-bake", "{scene}", "-o", "{scene}"], "{scene}"),
    ("prt-bake a layer that sublayers itself", ["prt-bake", "{loop}", "-o", "{out}.usda"], "loop.usda"),
    ("render -o x.png", ["render", "{scene}", "-o", "{out}.png"], ".exr"),
    ("focal-surface -o x.png", ["focal-surface", "{root}/volume.vdb", "--plane", "0,0,0", "0,0,1", "--size", "1",
                                "--res", "8", "-o", "{out}.png"], ".exr"),
    ("demo -o a file", ["demo", "--quick", "-o", "{root}/a_file"], "{root}/a_file"),
    ("focal -o a file", ["focal", "{cap}", "-o", "{root}/a_file"], "{root}/a_file"),
    ("spatial -o a file", ["spatial", "{cap}", "-o", "{root}/a_file"], "{root}/a_file"),
    ("temporal --tolerance 0", ["temporal", "{cap}", "-o", "{out}", "--tolerance", "0"], "--tolerance"),
    ("temporal --tolerance 1.5", ["temporal", "{cap}", "-o", "{out}", "--tolerance", "1.5"], "--tolerance"),
    ("spatial --tolerance 1", ["spatial", "{cap}", "-o", "{out}", "--tolerance", "1"], "--tolerance"),
    ("spatial --tolerance nan", ["spatial", "{cap}", "-o", "{out}", "--tolerance", "nan"], "--tolerance"),
    ("capture check --mask-polar 0", ["capture", "check", "{cap}", "--mask-polar", "0"], "--mask-polar"),
    ("capture check --mask-polar nan", ["capture", "check", "{cap}", "--mask-polar", "nan"], "--mask-polar"),
    ("analyze --max-order -1", ["analyze", "{cap}", "--max-order", "-1"], "--max-order"),
    ("analyze --max-order 10000", ["analyze", "{cap}", "--max-order", "10000"], "--max-order"),
    ("analyze --width 1", ["analyze", "{cap}", "--width", "1"], "--width"),
    ("analyze --width 1000000", ["analyze", "{cap}", "--width", "1000000"], "--width"),
    ("temporal --width 1000000", ["temporal", "{cap}", "-o", "{out}", "--width", "1000000"], "--width"),
    ("temporal --filter-width 999999999", ["temporal", "{cap}", "-o", "{out}", "--filter-width", "999999999"],
     "--filter-width"),
    ("render --seed -1", ["render", "{scene}", "-o", "{out}.exr", "--seed", "-1"], "--seed"),
    ("render --res 100000x100000", ["render", "{scene}", "-o", "{out}.exr", "--res", "100000x100000"], "--res"),
    ("prt-bake --dirs 1e8", ["prt-bake", "{scene}", "-o", "{out}.usda", "--dirs", "1e8"], "--dirs"),
    ("prt-bake --dirs 100000000", ["prt-bake", "{scene}", "-o", "{out}.usda", "--dirs", "100000000"], "--dirs"),
    ("prt-bake --order 200", ["prt-bake", "{scene}", "-o", "{out}.usda", "--order", "200"], "--order"),
    ("prt-bake a stage claiming sh order 100000", ["prt-bake", "{claims}", "-o", "{out}.usda"], "usdibl:sh:order"),
    ("render --prt a stage claiming sh order 100000", ["render", "{claims}", "-o", "{out}.exr", "--prt"],
     "usdibl:sh:order"),
    ("focal-surface --sweep 1e6", ["focal-surface", "{root}/volume.vdb", "--plane", "0,0,0", "0,0,1", "--size", "1",
                                   "--res", "64", "-o", "{out}.exr", "--sweep", "1e6", "--depth-map",
                                   "{out}-d.exr"], "--sweep"),
    ("focal-surface --sweep 1000000", ["focal-surface", "{root}/volume.vdb", "--plane", "0,0,0", "0,0,1", "--size",
                                       "1", "--res", "64", "-o", "{out}.exr", "--sweep", "1000000", "--depth-map",
                                       "{out}-d.exr"], "--sweep"),
    ("samples make --res 100000", ["samples", "make", "temporal", "-o", "{out}", "--res", "100000", "--quiet"],
     "--res"),
    ("samples make --grid 1000", ["samples", "make", "spatial", "-o", "{out}", "--grid", "1000", "--quiet"],
     "--grid"),
    ("samples make --frames 0", ["samples", "make", "temporal", "-o", "{out}", "--frames", "0"], "--frames"),
    # issue 16 review F2-F5: nothing is written into a capture, another run's output or inside one
    ("samples make -o a capture", ["samples", "make", "temporal", "-o", "{root}/cap", "--quiet"], "{root}/cap"),
    ("samples make -o an output", ["samples", "make", "temporal", "-o", "{root}/owned", "--quiet"],
     "{root}/owned"),
    ("samples make -o inside an output", ["samples", "make", "temporal", "-o", "{root}/owned/lights/x", "--quiet"],
     "lies inside {root}/owned"),
    ("demo -o a folder holding a capture", ["demo", "--quick", "-o", "{root}"], "{root}"),
    ("demo -o an output", ["demo", "--quick", "-o", "{root}/owned"], "{root}/owned"),
    ("temporal -o inside an output", ["temporal", "{cap}", "-o", "{root}/owned/lights"], "lies inside {root}/owned"),
    ("focal -o inside an output", ["focal", "{cap}", "-o", "{root}/owned/new"], "lies inside {root}/owned"),
    ("focal-surface -o an output's texture", ["focal-surface", "{root}/volume.vdb", "--plane", "0,0,0", "0,0,1",
                                              "--size", "1", "--res", "8", "-o", "{root}/owned/lights/Light_1.exr"],
     "{root}/owned/lights/Light_1.exr"),
    ("render -o an output's texture", ["render", "{scene}", "-o", "{root}/owned/lights/Light_1.exr"],
     "{root}/owned/lights/Light_1.exr"),
    ("prt-bake -o an output's layer", ["prt-bake", "{scene}", "-o", "{root}/owned/lights.usda"],
     "{root}/owned/lights.usda"),
]

READ_ONLY_ROWS = [
    ("temporal", ["temporal", "{cap}", "-o", "{root}/readonly", "--width", "16", "-q"], "{root}/readonly"),
    ("temporal (inside)", ["temporal", "{cap}", "-o", "{root}/readonly/out", "--width", "16", "-q"],
     "{root}/readonly"),
    ("focal", ["focal", "{cap}", "-o", "{root}/readonly"], "{root}/readonly"),
    ("spatial", ["spatial", "{cap}", "-o", "{root}/readonly"], "{root}/readonly"),
    ("render", ["render", "{scene}", "-o", "{root}/readonly/x.exr", "--res", "4x4", "--spp", "1"],
     "{root}/readonly"),
]


def _run(argv) -> int:
    """``usdibl ARGV`` in-process; a bad flag ends in argparse's SystemExit, returned as its code."""
    try:
        return main(argv)
    except SystemExit as e:
        return int(e.code)


def _fill(items, inputs, out):
    return [s.format(out=out, **inputs) for s in items]


def _check_one_line(rc: int, err: str, name: str) -> None:
    lines = err.strip().splitlines()
    assert rc == EXIT_USER_ERROR, err
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert name in lines[0], (name, lines[0])


@pytest.mark.parametrize("argv, names", [r[1:] for r in ROWS], ids=[r[0] for r in ROWS])
def test_row_is_one_line_exit_2_and_touches_nothing(argv, names, inputs, tmp_path, capsys):
    out = tmp_path / "out"
    before, beside = _digest_tree(inputs["root"]), sorted(os.listdir(tmp_path))
    rc = _run(_fill(argv, inputs, out))
    err = capsys.readouterr().err
    _check_one_line(rc, err, names.format(**inputs))
    assert _digest_tree(inputs["root"]) == before
    assert sorted(os.listdir(tmp_path)) == beside      # no OUT, no staging, no temporary beside it


def _read_only_command(command: list[str], folder: Path) -> list[str]:
    """``command``, run where ``folder`` cannot be written, also by root."""
    if os.geteuid() != 0:
        return command                                  # mode 0555 is enough
    probe = subprocess.run(["unshare", "-m", "true"], capture_output=True)
    if probe.returncode != 0:
        pytest.skip("running as root without mount namespaces (unshare -m): cannot make a read-only folder")
    return ["unshare", "-m", "sh", "-c", 'mount --bind -o ro "$0" "$0" && exec "$@"', str(folder), *command]


@pytest.mark.parametrize("argv, names", [r[1:] for r in READ_ONLY_ROWS], ids=[r[0] for r in READ_ONLY_ROWS])
def test_read_only_out_is_one_line_exit_2(argv, names, inputs):
    root = inputs["root"]
    before, listing = _digest_tree(root), sorted(p.name for p in root.iterdir())
    command = [sys.executable, "-m", "usdibl.cli", *_fill(argv, inputs, root / "o")]
    p = subprocess.run(_read_only_command(command, root / "readonly"), capture_output=True, text=True, timeout=300)
    _check_one_line(p.returncode, p.stderr, names.format(**inputs))
    assert _digest_tree(root) == before and sorted(p.name for p in root.iterdir()) == listing
    assert os.listdir(root / "readonly") == []


def test_analyze_json_writes_null_for_nan_and_says_so(inputs, monkeypatch, capsys, caplog):
    import usdibl.analyze as analyze

    real = analyze.analyze_capture

    def with_nan(*a, **k):
        result = real(*a, **k)
        result.errors["spatial"] = math.nan
        result.details["sh_error_by_order"][0] = math.inf
        return result

    monkeypatch.setattr(analyze, "analyze_capture", with_nan)
    with caplog.at_level(logging.WARNING, logger="usdibl.cli"):
        assert main(["analyze", inputs["cap"], "--width", "16", "--max-order", "2", "--json"]) == 0
    text = capsys.readouterr().out

    def no_constants(name):
        raise AssertionError(f"bare {name} in the JSON")

    d = json.loads(text, parse_constant=no_constants)
    assert d["errors"]["spatial"] is None and d["details"]["sh_error_by_order"][0] is None
    assert d["errors"]["dome"] == pytest.approx(0.0, abs=1e-12)       # an ordinary number stays a number
    assert "errors.spatial" in caplog.text and "details.sh_error_by_order[0]" in caplog.text
    assert "null" in caplog.text


def _namespace(func, command="temporal"):
    import argparse

    return argparse.Namespace(func=func, command=command)


def test_multi_line_library_errors_become_one_line(capsys):
    def raises(_):
        raise FrameError("/x/probe.0001.exr: cannot read\nOpenEXR: bad header\n\n  line three  ")

    assert run_parsed(_namespace(raises), user_error_types()) == EXIT_USER_ERROR
    err = capsys.readouterr().err
    assert err == ("usdibl temporal: error: /x/probe.0001.exr: cannot read; OpenEXR: bad header; line three\n")


def test_consumer_error_bases_map_by_type_not_by_name(capsys):
    from usdibl_hydra import RenderError
    from usdibl_samples.errors import SampleError

    types = user_error_types()
    assert RenderError in types and SampleError in types

    class SampleErrorLookalike(Exception):   # the old code matched the class *name*
        pass

    def lookalike(_):
        raise SampleErrorLookalike("a bug, not a user error")

    with pytest.raises(SampleErrorLookalike):
        run_parsed(_namespace(lookalike, "samples"), types)

    def render_error(_):
        raise RenderError("camera /Missing not found")

    assert run_parsed(_namespace(render_error, "render"), types) == EXIT_USER_ERROR
    assert capsys.readouterr().err == "usdibl render: error: camera /Missing not found\n"


def test_interrupt_is_one_line_exit_130_and_a_bug_keeps_its_traceback(capsys):
    def interrupted(_):
        raise KeyboardInterrupt

    assert run_parsed(_namespace(interrupted), user_error_types()) == EXIT_INTERRUPTED == 130
    assert capsys.readouterr().err == "usdibl temporal: interrupted\n"

    def bug(_):
        raise ZeroDivisionError("a bug")

    with pytest.raises(ZeroDivisionError):
        run_parsed(_namespace(bug), user_error_types())


def test_a_bad_flag_is_one_line(capsys):
    with pytest.raises(SystemExit) as e:
        main(["temporal", "cap", "-o", "o", "--workers", "zero"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("usdibl temporal: error: argument --workers") and "'zero'" in err[0]
