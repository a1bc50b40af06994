import subprocess
import sys

import numpy as np

from usdibl.cli import build_parser, main
from usdibl_samples.environment import write_environment_capture


def _commands():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    return sorted(sub.choices)


def test_every_command_has_help():
    cmds = _commands()
    assert {"temporal", "demo", "bench", "info"} <= set(cmds)
    for cmd in cmds:
        out = subprocess.run([sys.executable, "-m", "usdibl.cli", cmd, "--help"], capture_output=True, text=True)
        assert out.returncode == 0 and "usage:" in out.stdout, (cmd, out.stderr)


def test_user_error_is_one_line_and_exit_2(tmp_path, capsys):
    assert main(["temporal", str(tmp_path / "missing.json"), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "manifest not found" in err[0]
    assert main(["temporal", str(tmp_path), "-o", str(tmp_path / "o"), "--filter-width", "4"]) == 2
    assert "odd" in capsys.readouterr().err


def test_temporal_command_end_to_end(tmp_path, capsys):
    pano = np.ones((32, 64, 3), np.float32)
    cap = write_environment_capture(pano, tmp_path / "cap", frames=range(1, 3), size=48, supersample=1)
    assert main(["temporal", str(cap.manifest), "-o", str(tmp_path / "out"), "--width", "32", "-q"]) == 0
    assert "wrote" in capsys.readouterr().out and (tmp_path / "out/temporal.usda").exists()
