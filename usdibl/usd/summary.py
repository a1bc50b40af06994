"""What a written stage holds, read back for a report (``usdibl demo`` says it line by line).

:func:`summarize_dome_stage` reads a time-sampled probe dome (texture and SH time samples, its
schemas, the stage's time codes per second) and :func:`summarize_layer` a root layer's
sublayers and the prims it flags unsure (issue 12); both run UsdValidation on the composed stage.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from pxr import Usd

from ..errors import StageError
from .unsure import unsure_prims
from .validate import validate_stage

__all__ = ["DomeSummary", "LayerSummary", "summarize_dome_stage", "summarize_layer", "unsure_lines"]


@dataclass(frozen=True)
class DomeSummary:
    """A probe dome as written: where, what schemas, how many time samples; validation counts."""

    prim_path: str
    type_name: str
    api_schemas: tuple[str, ...]
    texture_samples: int
    sh_order: int | None
    sh_samples: int
    time_codes_per_second: float
    errors: int
    warnings: int


@dataclass(frozen=True)
class LayerSummary:
    """A root layer: its sublayers' file names (strongest first); validation counts; one line
    per prim the stage flagged unsure (``UsdIblUnsureAPI``: path, flags, reason)."""

    sublayers: tuple[str, ...]
    errors: int
    warnings: int
    unsure: tuple[str, ...] = ()


def _open(path: str | os.PathLike) -> Usd.Stage:
    stage = Usd.Stage.Open(os.fspath(path))
    if stage is None:
        raise StageError(f"{path}: USD could not open the stage")
    return stage


def _counts(stage: Usd.Stage) -> tuple[int, int]:
    issues = validate_stage(stage)
    errors = sum(1 for i in issues if i.severity == "Error")
    return errors, len(issues) - errors


def summarize_dome_stage(path: str | os.PathLike, dome_path: str = "/World/Lighting/ProbeDome") -> DomeSummary:
    """The probe dome at ``dome_path`` of the stage at ``path``.

    Raises
    ------
    StageError
        When the stage cannot be opened or has no prim at ``dome_path``.
    """
    stage = _open(path)
    dome = stage.GetPrimAtPath(dome_path)
    if not dome:
        raise StageError(f"{path}: no prim at {dome_path}")
    errors, warnings = _counts(stage)
    order = dome.GetAttribute("usdibl:sh:order").Get()
    return DomeSummary(str(dome.GetPath()), str(dome.GetTypeName()), tuple(dome.GetAppliedSchemas()),
                       len(dome.GetAttribute("inputs:texture:file").GetTimeSamples()),
                       None if order is None else int(order),
                       len(dome.GetAttribute("usdibl:sh:coefficients").GetTimeSamples()),
                       float(stage.GetTimeCodesPerSecond()), errors, warnings)


def summarize_layer(path: str | os.PathLike) -> LayerSummary:
    """The root layer at ``path``: its sublayers and the composed stage's validation counts."""
    stage = _open(path)
    errors, warnings = _counts(stage)
    return LayerSummary(tuple(Path(p).name for p in stage.GetRootLayer().subLayerPaths), errors, warnings,
                        unsure_lines(stage))


def unsure_lines(stage: Usd.Stage) -> tuple[str, ...]:
    """"<prim>: unsure <flag>[, <flag>]: <reason>" for every prim flagged with UsdIblUnsureAPI."""
    return tuple(f"{path}: unsure {', '.join(flags)}: {reason}" for path, flags, reason in unsure_prims(stage))
