"""One spatial run evaluated whole: irradiance table, glossy sphere, geometry and wall texture error."""
from __future__ import annotations

from pathlib import Path
from typing import Any

from .appearance import glossy_appearance
from .baselines import single_probe_stage
from .irradiance import evaluate_irradiance
from .surfaces import geometry_error, wall_texture_error

__all__ = ["run_evaluation"]


def run_evaluation(capture_dir: Path, spatial_root: Path, work: Path, *, spp: int, width: int,
                   threads: int | None = None, glossy: bool = True, glossy_res: int = 48, glossy_spp: int = 64
                   ) -> dict[str, Any]:
    """Irradiance table, glossy appearance, geometry and wall texture error for one spatial run.

    ``capture_dir`` holds the sample room's capture (its ``truth.usda`` is the glossy
    reference); ``spatial_root`` is the run's ``spatial.usda``; the single-probe baseline and
    the evaluation stages are written under ``work``. Luminance uses the capture's colour space.
    """
    from usdibl_samples.room import default_room

    from ..capture.manifest import load_capture

    room = default_room()
    capture = load_capture(capture_dir)
    space = capture.color_space
    single = single_probe_stage(capture, work)
    res: dict[str, Any] = {"irradiance": evaluate_irradiance(room, spatial_root, single, spp=spp, width=width,
                                                             threads=threads, working_space=space)}
    if glossy:
        g = glossy_appearance(Path(capture_dir) / "truth.usda", spatial_root, single, Path(work) / "glossy",
                              res=glossy_res, spp=glossy_spp, threads=threads, working_space=space)
        g.pop("images", None)
        res["glossy"] = g
    res["geometry_error"] = geometry_error(room, spatial_root)
    res["wall_texture_error"] = wall_texture_error(room, spatial_root, threads=threads, working_space=space)
    res["single_probe_stage"] = str(single)
    return res
