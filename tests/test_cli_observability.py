"""The observability contract of every ``usdibl`` command (usdibl.cli.app, usdibl.cli.info,
usdibl.progress): -v/-q/--json before and after the command, one JSON object on stdout, the
versions ``info`` lists, progress on stderr, and layers that do not change between reruns."""
from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from usdibl.cli import build_parser, main
from usdibl.cli.app import JSON_KEYS, _subcommand_parsers, merge_common_flags
from usdibl.progress import LINE_STEPS, configure, is_quiet, progress


def _leaves():
    parser = build_parser()
    return parser, _subcommand_parsers(parser)


def test_every_subcommand_takes_v_q_json_after_itself():
    _, leaves = _leaves()
    names = [p.prog for p in leaves]
    assert {"usdibl temporal", "usdibl focal", "usdibl spatial", "usdibl info", "usdibl bench",
            "usdibl capture init", "usdibl capture check", "usdibl render"} <= set(names), names
    for p in leaves:
        opts = p._option_string_actions
        assert {"-v", "-q", "--json"} <= set(opts), (p.prog, sorted(opts))


@pytest.mark.parametrize("argv, verbose, quiet, as_json", [
    (["temporal", "cap.json", "-o", "out", "-v", "-q", "--json"], 1, True, True),
    (["-v", "temporal", "cap.json", "-o", "out", "-v"], 2, False, False),
    (["-q", "--json", "temporal", "cap.json", "-o", "out"], 0, True, True),   # temporal's own -q keeps the top one
    (["focal", "cap.json", "-o", "out", "-vv"], 2, False, False),
    (["capture", "check", "cap.json", "-q", "--json"], 0, True, True),
    (["samples", "make", "temporal", "-o", "x", "-q"], 0, True, False),       # samples' own --quiet, -q added
    (["render", "s.usda", "-o", "x.exr", "--json", "-v"], 1, False, True),
    (["info", "-q"], 0, True, False),
])
def test_flags_before_and_after_merge(argv, verbose, quiet, as_json):
    args = merge_common_flags(build_parser().parse_args(argv))
    assert (args.verbose, args.quiet, args.json) == (verbose, quiet, as_json)


def test_version_and_info_list_the_real_versions(capsys):
    import OpenImageIO
    import PyOpenColorIO
    import colour
    import pycolmap
    from pxr import Usd

    from usdibl import __version__, _native

    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0 and capsys.readouterr().out.strip() == f"usdibl {__version__}"
    assert main(["info", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    v = info["versions"]
    assert v["usdibl"] == __version__
    assert v["USD"] == f"{Usd.GetVersion()[1]}.{Usd.GetVersion()[2]:02d}"
    assert v["OpenImageIO"] == OpenImageIO.VERSION_STRING
    assert v["OpenColorIO"] == PyOpenColorIO.GetVersion()
    assert v["OpenVDB"] == _native.openvdb_version
    assert v["Embree"].split(" ")[0].startswith("4.")  # the library embreex bundles, asked through its C API
    assert v["pycolmap"] == pycolmap.__version__
    assert v["colour-science"] == colour.__version__
    assert v["numpy"] == np.__version__
    assert v["Python"] == ".".join(map(str, sys.version_info[:3]))
    assert {"xatlas"} <= set(v) and info["unavailable"] == {}
    assert info["machine"]["usable_cpus"] >= 1 and info["machine"]["memory_bytes"] > 0
    assert main(["info"]) == 0
    text = capsys.readouterr().out
    assert f"OpenVDB         {_native.openvdb_version}" in text and "CPUs" in text


def test_json_error_is_one_object_and_the_error_line_stays_on_stderr(tmp_path, capsys):
    rc = main(["temporal", str(tmp_path / "missing.json"), "-o", str(tmp_path / "out"), "--json"])
    cap = capsys.readouterr()
    obj = json.loads(cap.out)  # the whole of stdout is one JSON object
    assert rc == 2 and tuple(obj) == JSON_KEYS
    assert obj["ok"] is False and obj["exit_code"] == 2 and "manifest not found" in obj["error"]
    assert cap.err.strip().splitlines() == [f"usdibl temporal: error: {obj['error']}"]


def test_json_temporal_end_to_end(tmp_path, capsys):
    from usdibl_samples.environment import write_environment_capture

    cap = write_environment_capture(np.ones((32, 64, 3), np.float32), tmp_path / "cap", frames=range(1, 3), size=32,
                                    supersample=1)
    assert main(["temporal", str(cap.manifest), "-o", str(tmp_path / "out"), "--width", "16", "-q", "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["ok"] is True and obj["error"] is None and obj["command"] == "temporal"
    assert any(m.startswith(f"wrote {tmp_path / 'out'}") for m in obj["messages"])
    assert obj["seconds"] > 0


def test_json_render_summary(tmp_path, capsys):
    from pxr import Usd, UsdGeom, UsdLux

    stage = Usd.Stage.CreateNew(str(tmp_path / "s.usda"))
    UsdLux.DomeLight.Define(stage, "/Dome").CreateIntensityAttr(2.0)
    UsdGeom.Sphere.Define(stage, "/Ball")
    stage.GetRootLayer().Save()
    assert main(["render", str(tmp_path / "s.usda"), "-o", str(tmp_path / "i.exr"), "--res", "8x6", "--spp", "1",
                 "--json", "-q"]) == 0
    obj = json.loads(capsys.readouterr().out)
    s = obj["summary"]
    assert (s["width"], s["height"], s["spp"], s["camera"]) == (8, 6, 1, "<default view>")
    assert Path(s["output"]).is_file()


def test_progress_lines_when_not_a_terminal_and_silence_when_quiet():
    buf = io.StringIO()
    with progress(1000, "temporal", unit="frame", stream=buf) as step:
        for _ in range(1000):
            step(1)
    lines = buf.getvalue().splitlines()
    assert len(lines) == LINE_STEPS and lines[-1].startswith("usdibl temporal: 1000/1000 frame (100%)")
    buf = io.StringIO()
    with progress(7, "x", stream=buf) as step:
        for _ in range(7):
            step(1)
    assert len(buf.getvalue().splitlines()) == 7  # fewer steps than LINE_STEPS: every one
    try:
        configure(quiet=True)  # what main does with -q
        assert is_quiet()
        buf = io.StringIO()
        with progress(5, "x", stream=buf) as step:
            step(5)
        assert buf.getvalue() == ""
    finally:
        configure(quiet=False)
    assert main(["-q", "info"]) == 0 and not is_quiet()  # main turns it off again when done


def _layers(folder: Path) -> dict[str, bytes]:
    """The layers and the preview PNG of an output folder, by relative path."""
    files = sorted([*folder.rglob("*.usd*"), *folder.glob("preview.png")])
    return {str(p.relative_to(folder)): p.read_bytes() for p in files}


def test_temporal_layers_are_the_same_bytes_in_another_folder_and_time(tmp_path):
    """No staging path, output path or timing in the layers: two runs into different folders
    (different staging folders, different times) write the same bytes."""
    from usdibl_samples.environment import write_environment_capture

    rng = np.random.default_rng(5)
    cap = write_environment_capture(rng.uniform(0.1, 2.0, (16, 32, 3)).astype(np.float32), tmp_path / "cap",
                                    frames=range(1, 4), size=32, supersample=1)
    for name in ("a", "b"):
        assert main(["temporal", str(cap.manifest), "-o", str(tmp_path / name), "--width", "16", "-q"]) == 0
    a, b = _layers(tmp_path / "a"), _layers(tmp_path / "b")
    assert {"temporal.usda", "preview.png"} <= set(a) and a.keys() == b.keys()
    for k in a:
        assert a[k] == b[k], k
        assert str(tmp_path).encode() not in a[k], k


def test_focal_layers_are_the_same_bytes_in_another_folder(tmp_path_factory):
    from usdibl_samples import captures

    cap = tmp_path_factory.mktemp("focal_cap")
    captures.spatial(cap / "c", res=64)
    root = tmp_path_factory.mktemp("focal_runs")
    for name in ("a", "b"):
        assert main(["focal", str(cap / "c"), "-o", str(root / name), "--stride", "2", "--threads", "2", "-q"]) == 0
    a, b = _layers(root / "a"), _layers(root / "b")
    assert {"lights.usda", "volume.usda", "preview.png"} <= set(a) and a.keys() == b.keys()
    for k in a:
        assert a[k] == b[k], k
        assert str(root).encode() not in a[k], k


def test_the_command_table_names_the_family_of_every_command():
    """usdibl COMMAND imports only COMMANDS[COMMAND]: the table must match what each family registers."""
    import argparse
    import importlib

    from usdibl.cli.app import COMMANDS, FAMILIES

    registered = {}
    for name in FAMILIES:
        try:
            mod = importlib.import_module(name)
        except ImportError:
            continue
        parser = argparse.ArgumentParser()
        mod.add_parsers(parser.add_subparsers())
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        registered.update({cmd: name for cmd in sub.choices})
    assert registered == COMMANDS


def test_a_command_starts_with_its_family_only():
    code = ("import sys; from usdibl.cli.app import main; main(['info', '--json']); "
            "print('samples' if 'usdibl_samples.cli' in sys.modules else 'alone', file=sys.stderr)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stderr.strip().splitlines()[-1] == "alone", out.stderr
    assert json.loads(out.stdout)["versions"]["usdibl"]


def test_the_bench_suites_are_listed_once():
    """bench.SUITES is the one list: argparse offers exactly it (and all) and the README names every suite."""
    import re

    from usdibl.bench import ALL_SUITES, SUITES

    parser = build_parser()
    bench = next(p for p in _subcommand_parsers(parser) if p.prog == "usdibl bench")
    suite = next(a for a in bench._actions if a.dest == "suite")
    assert tuple(suite.choices) == (*SUITES, "all")
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    listed = re.search(r"`usdibl bench SUITE` \(([^)]*)\)", readme.replace("\n", " ")).group(1)
    named = [w.strip(" ,") for w in listed.split(", or all:")[0].split(",")]
    assert named == list(SUITES), named
    assert listed.split(", or all:")[1].strip() == ", ".join(ALL_SUITES)


def test_temporal_progress_is_a_line_per_step_in_a_log_and_silent_with_q(tmp_path, capsys):
    from usdibl_samples.environment import write_environment_capture

    cap = write_environment_capture(np.ones((16, 32, 3), np.float32), tmp_path / "cap", frames=range(1, 4), size=32,
                                    supersample=1)
    run = ["temporal", str(cap.manifest), "--width", "16", "-o"]
    capsys.readouterr()
    assert main([*run, str(tmp_path / "a")]) == 0          # stderr here is not a terminal: the line form
    loud = capsys.readouterr()
    lines = [ln for ln in loud.err.splitlines() if ln.startswith("usdibl temporal: ")]
    assert lines and lines[-1].startswith("usdibl temporal: 3/3 frame (100%)"), loud.err
    assert "usdibl temporal:" not in loud.out                      # stdout: the summary only
    assert main([*run, str(tmp_path / "b"), "-q"]) == 0
    assert capsys.readouterr().err == ""
