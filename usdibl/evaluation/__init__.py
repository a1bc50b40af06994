"""The paper's evaluation as numbers: spatially varying IBL against the truth and one probe.

One module per measurement family:

- :mod:`.irradiance`: irradiance on a diffuse test object at several positions (truth from the
  room's radiance oracle, the stages under test rendered by ``usdibl_hydra``), the error table;
- :mod:`.appearance`: a glossy sphere's rendered pixels against the truth scene, side-by-side
  renders tone-mapped through OpenColorIO;
- :mod:`.surfaces`: reconstructed geometry against the true surfaces, wall texture radiance;
- :mod:`.baselines`: the single-probe dome (traditional IBL) and the no-ordinary-frames capture;
- :mod:`.run`: all of them for one spatial run.

Everything here reads stages through ``usdibl_hydra`` (the consumer) or ``usdibl.usd``;
``usdibl bench spatial`` and the tests call it.

References
----------
Unger, J., Kronander, J., Larsson, P., Gustavson, S., Ynnerman, A. (2013). Temporally and
spatially varying image based lighting using HDR-video. EUSIPCO 2013, section 5.
"""
from __future__ import annotations

from .appearance import GLOSSY, glossy_appearance, look_at, render_side_by_side, tonemap
from .baselines import no_frames_copy, single_probe_stage
from .irradiance import (EVAL_NORMALS, EVAL_POSITIONS, NORMAL_NAMES, TARGET_ERROR, TARGET_RATIO, evaluate_irradiance,
                         evaluation_table, relative_luminance_error, stage_irradiance, truth_irradiance)
from .run import run_evaluation
from .surfaces import geometry_error, wall_texture_error

__all__ = ["EVAL_POSITIONS", "EVAL_NORMALS", "NORMAL_NAMES", "GLOSSY", "TARGET_RATIO", "TARGET_ERROR",
           "truth_irradiance", "stage_irradiance", "relative_luminance_error", "evaluate_irradiance",
           "evaluation_table", "glossy_appearance", "look_at", "tonemap", "render_side_by_side", "geometry_error",
           "wall_texture_error", "single_probe_stage", "no_frames_copy", "run_evaluation"]
