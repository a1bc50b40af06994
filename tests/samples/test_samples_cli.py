"""The ``usdibl samples`` argparse hook."""
from __future__ import annotations

import argparse
import json

from usdibl_samples.cli import add_parsers, main


def test_add_parsers_hook():
    parser = argparse.ArgumentParser()
    add_parsers(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["samples", "make", "temporal", "-o", "x", "--res", "64", "--frames", "3",
                              "--seed", "4", "--noise", "100", "--clip", "200", "--reflectance", "0.5,0.6,0.7",
                              "--tracking-noise", "0.01,0.5", "--projection", "latlong"])
    assert callable(args.func)
    assert args.reflectance == [0.5, 0.6, 0.7] and args.tracking_noise == [0.01, 0.5]
    assert parser.parse_args(["samples", "list"]).func is not args.func


def test_list(capsys):
    assert main(["samples", "list"]) == 0
    out = capsys.readouterr().out
    listed = {line.split()[0] for line in out.splitlines() if line.strip()}
    # every name `samples make` accepts is listed
    assert listed == {"temporal", "spatial", "cameras", "room", "room-family", "lit-room"}


def test_make_temporal(tmp_path, capsys):
    out = tmp_path / "t"
    rc = main(["samples", "make", "temporal", "-o", str(out), "--res", "16", "--frames", "2", "--noise", "100",
               "--read-noise", "2", "--clip", "100", "--reflectance", "0.5,0.6,0.7", "--tracking-noise",
               "0.01,0.5", "--supersample", "1", "--seed", "3", "--quiet"])
    assert rc == 0
    man = json.loads((out / "capture.json").read_text())
    assert man["probe"]["mirrorball"]["reflectance"] == [0.5, 0.6, 0.7]
    assert man["probe"]["frames"] == [1001, 1002]
    truth = json.loads((out / "truth.json").read_text())
    assert truth["sensor"]["gain_e_per_unit"] == 100.0 and truth["sensor"]["clip"] == 100.0
    assert truth["tracking_noise"]["rotation_std_deg"] == 0.5
    assert str(out / "capture.json") in capsys.readouterr().out


def test_make_room_and_errors(tmp_path, capsys):
    rc = main(["samples", "make", "room", "-o", str(tmp_path / "r"), "--res", "16", "--frames", "2",
               "--grid", "1", "--views", "1", "--supersample", "1", "--quiet"])
    assert rc == 0
    for sub in ("temporal", "spatial", "cameras"):
        assert (tmp_path / "r" / sub / "capture.json").is_file()
    rc = main(["samples", "make", "spatial", "-o", str(tmp_path / "bad"), "--res", "15", "--grid", "1", "--quiet"])
    assert rc == 2  # odd lat-long width
    assert "error" in capsys.readouterr().err
