"""CLI hooks (`add_parsers`) and the benchmark hook."""

from __future__ import annotations

import argparse
import json
import os
import stat

import numpy as np
import OpenImageIO as oiio
import pytest
from hydra_stages import add_camera, new_stage
from pxr import UsdGeom, UsdLux

from usdibl_hydra import RenderError
from usdibl_hydra.cli import add_parsers, parse_res


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="usdibl")
    add_parsers(p.add_subparsers(dest="command", required=True))
    return p


@pytest.mark.parametrize("cmd", ["render", "prt-bake"])
def test_help_works(cmd, capsys):
    with pytest.raises(SystemExit) as exc:
        _parser().parse_args([cmd, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "STAGE" in out and ("--spp" in out if cmd == "render" else "--dirs" in out)


def test_render_and_bake_commands(tmp_path, capsys):
    stage = new_stage(tmp_path / "s.usda")
    UsdLux.DomeLight.Define(stage, "/Dome")
    UsdGeom.Sphere.Define(stage, "/Ball")
    add_camera(stage, "/Cam", (0, 0, 5), (0, 0, 0))
    stage.Save()
    out = tmp_path / "img.exr"
    args = _parser().parse_args(["render", str(tmp_path / "s.usda"), "-o", str(out),
                                 "--res", "12x8", "--spp", "2", "--threads", "1"])
    assert args.func(args) == 0
    inp = oiio.ImageInput.open(str(out))
    spec = inp.spec()
    img = inp.read_image(0, 0, 0, 3, "float")
    inp.close()
    assert (spec.width, spec.height, spec.nchannels) == (12, 8, 3)
    assert spec.format == oiio.TypeDesc(oiio.FLOAT)
    assert np.all(img[0, 0] == 1.0)  # dome background
    assert "wrote" in capsys.readouterr().out
    args = _parser().parse_args(["prt-bake", str(tmp_path / "s.usda"), "--dirs", "16",
                                 "--order", "1"])
    assert args.func(args) == 0
    assert (tmp_path / "s.prt.usda").exists()
    bad = _parser().parse_args(["render", str(tmp_path / "s.usda"), "-o", str(out),
                                "--res", "12by8"])
    with pytest.raises(RenderError, match="12by8"):
        bad.func(bad)
    bad = _parser().parse_args(["render", str(tmp_path / "s.usda"), "-o", str(out),
                                "--camera", "/Missing"])
    with pytest.raises(RenderError, match="/Missing"):
        bad.func(bad)


def test_parse_res():
    assert parse_res("640x480") == (640, 480)
    with pytest.raises(RenderError):
        parse_res("0x10")


def test_bench_quick(tmp_path):
    from usdibl_hydra.bench import bench_render

    r = bench_render(tmp_path, quick=True)
    assert json.loads((tmp_path / "render.json").read_text()) == json.loads(json.dumps(r))
    assert "| spp | RMSE |" in (tmp_path / "render.md").read_text()
    assert r["machine"]["cpu_count"] >= 1
    assert r["throughput"]["paths_per_second"] > 0
    # Monte Carlo convergence: slope near -0.5 (quick run: 3 points, loose bound)
    assert -0.8 < r["convergence"]["slope_log_rmse_vs_log_spp"] < -0.3
    assert set(r["prt"]["orders"]) == {"2", "4"}


def test_render_and_bake_outputs_get_the_ordinary_file_mode(tmp_path, capsys):
    # mkstemp's 0600 used to survive the rename: outputs must be what open() would create
    stage = new_stage(tmp_path / "s.usda")
    UsdLux.DomeLight.Define(stage, "/Dome")
    UsdGeom.Sphere.Define(stage, "/Ball")
    add_camera(stage, "/Cam", (0, 0, 5), (0, 0, 0))
    stage.Save()
    old = os.umask(0o027)
    try:
        args = _parser().parse_args(["render", str(tmp_path / "s.usda"), "-o", str(tmp_path / "img.exr"),
                                     "--res", "4x4", "--spp", "1", "--threads", "1"])
        assert args.func(args) == 0
        args = _parser().parse_args(["prt-bake", str(tmp_path / "s.usda"), "--dirs", "4", "--order", "1"])
        assert args.func(args) == 0
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(tmp_path / "img.exr").st_mode) == 0o640
    assert stat.S_IMODE(os.stat(tmp_path / "s.prt.usda").st_mode) == 0o640


@pytest.mark.parametrize("flags, words", [
    (["--spp", "1000000000000", "--res", "8x8"], ["--spp", "core-hours", "6.4e+13 paths"]),
    (["--time", "nan", "--res", "8x8"], ["--time", "finite"]),
    (["--max-depth", "100000000", "--res", "8x8"], ["--max-depth", "0..1024"]),
], ids=["spp-time-estimate", "time-nan", "max-depth"])
def test_render_requests_refused_before_rendering(tmp_path, flags, words):
    stage = new_stage(tmp_path / "s.usda")
    UsdLux.DomeLight.Define(stage, "/Dome")
    add_camera(stage, "/Cam", (0, 0, 5), (0, 0, 0))
    stage.Save()
    args = _parser().parse_args(["render", str(tmp_path / "s.usda"), "-o", str(tmp_path / "x.exr"), *flags])
    with pytest.raises(RenderError) as e:
        args.func(args)
    assert all(w in str(e.value) for w in words) and "\n" not in str(e.value)
    assert not (tmp_path / "x.exr").exists()
