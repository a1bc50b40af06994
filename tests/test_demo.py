"""`make demo` runs the main job on built-in data; the quick variant, checked end to end."""
from usdibl.demo import run_demo


def test_quick_demo_writes_both_stages(tmp_path):
    lines = run_demo(tmp_path, quick=True)
    text = "\n".join(lines)
    assert (tmp_path / "temporal" / "temporal.usda").is_file()
    assert (tmp_path / "focal" / "lights.usda").is_file() and (tmp_path / "focal" / "volume.vdb").is_file()
    assert "UsdValidation: 0 errors" in text
    assert "2 light(s) extracted of 2 in the truth" in text
    # every extracted light lies within 3 cm of a true one at the quick size (128-wide panoramas)
    errs = [float(l.split("; ")[-1].split(" mm")[0]) for l in lines if "mm from the nearest true light" in l]
    assert len(errs) == 2 and max(errs) < 30.0, errs


def test_spatiotemporal_demo_tracks_the_take(tmp_path):
    """The full demo's last step (issue 15): the take's extracted lights tracked per frame,
    each within 3% of its true intensity scale in every frame, the switched light reading 0."""
    import re

    from usdibl.demo import _spatiotemporal_demo

    lines: list[str] = []
    _spatiotemporal_demo(tmp_path, lines.append)
    entry = tmp_path / "spatiotemporal" / "spatiotemporal.usda"
    assert entry.is_file() and any(str(entry) in line for line in lines)
    tracked = [line for line in lines if "intensity scale" in line]
    assert tracked, lines
    for line in tracked:
        assert float(re.search(r"worst error ([0-9.]+)", line).group(1)) < 0.03, line
    assert any("(switch): intensity scale 0.00.." in line for line in tracked), tracked
