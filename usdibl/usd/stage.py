"""Stages with the hygiene every usdibl layer has: metrics, defaultPrim, provenance, atomic save.

References
----------
usdibl method notes, section 6 (USD layer hygiene). NVIDIA usd-exchange ``createStage``.
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from pxr import Sdf, Usd, UsdGeom

from ..io.staging import atomic_output
from ..errors import StageError

__all__ = ["Provenance", "new_stage", "save_stage", "file_digest", "validate_prim_path", "relative_asset_path"]


@dataclass(frozen=True)
class Provenance:
    """What made a layer: the tool, its version, the command, parameters and input digests."""

    command: str
    parameters: Mapping[str, Any] = field(default_factory=dict)
    inputs: Mapping[str, str] = field(default_factory=dict)  # path -> "sha256:..."
    decisions: Mapping[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        from .. import __version__

        def clean(v: Any) -> Any:
            if isinstance(v, Mapping):
                return {str(k): clean(x) for k, x in v.items()}
            if isinstance(v, (list, tuple)):
                # USD dictionaries hold no Python lists: keep them readable as JSON text
                return json.dumps([clean(x) for x in v])
            if isinstance(v, (bool, int, float, str)):
                return v
            return str(v)

        return {
            "tool": "usdibl",
            "version": __version__,
            "usd": ".".join(str(x) for x in Usd.GetVersion()),
            "command": self.command,
            "parameters": clean(dict(self.parameters)),
            "inputs": clean(dict(self.inputs)),
            "decisions": clean(dict(self.decisions)),
        }


def file_digest(path: str | os.PathLike, algorithm: str = "sha256") -> str:
    """Hex digest of a file's bytes, prefixed with the algorithm (``sha256:...``)."""
    h = hashlib.new(algorithm)
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return f"{algorithm}:{h.hexdigest()}"


def validate_prim_path(path: str | Sdf.Path) -> Sdf.Path:
    """An absolute, valid prim path, or a :class:`StageError` that says why not."""
    p = Sdf.Path(str(path))
    if not Sdf.Path.IsValidPathString(str(path)) or not p.IsAbsolutePath() or not p.IsPrimPath():
        raise StageError(f"invalid prim path {str(path)!r}: must be an absolute prim path like /World/Lights/Dome")
    return p


def new_stage(
    *,
    default_prim: str,
    provenance: Provenance,
    up_axis: str = "Y",
    meters_per_unit: float = 1.0,
    time_codes_per_second: float | None = None,
    start_time_code: float | None = None,
    end_time_code: float | None = None,
    default_prim_type: str = "Xform",
    kind: str | None = "assembly",
) -> Usd.Stage:
    """An in-memory stage with metrics, a defined defaultPrim and provenance.

    Save it with :func:`save_stage`. Raises :class:`StageError` for a bad up axis, non-positive
    metersPerUnit or an invalid default prim name.
    """
    if up_axis not in ("Y", "Z"):
        raise StageError(f"up_axis must be 'Y' or 'Z', got {up_axis!r}")
    if not meters_per_unit > 0:
        raise StageError(f"meters_per_unit must be > 0, got {meters_per_unit!r}")
    if not Sdf.Path.IsValidIdentifier(default_prim):
        raise StageError(f"default prim name {default_prim!r} is not a valid identifier")
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if up_axis == "Y" else UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, float(meters_per_unit))
    root = stage.DefinePrim(f"/{default_prim}", default_prim_type)
    stage.SetDefaultPrim(root)
    if kind:
        Usd.ModelAPI(root).SetKind(kind)
    if time_codes_per_second is not None:
        stage.SetTimeCodesPerSecond(float(time_codes_per_second))
        stage.SetFramesPerSecond(float(time_codes_per_second))
    if start_time_code is not None:
        stage.SetStartTimeCode(float(start_time_code))
    if end_time_code is not None:
        stage.SetEndTimeCode(float(end_time_code))
    data = dict(stage.GetRootLayer().customLayerData)
    # no wall-clock timestamp: a rerun on the same inputs writes the same bytes
    data["usdibl"] = provenance.as_dict()
    stage.GetRootLayer().customLayerData = data
    return stage


def save_stage(stage: Usd.Stage, path: str | os.PathLike) -> Path:
    """Export the stage's root layer to ``path`` atomically (temp file in the folder + rename).

    The format follows the extension (.usda, .usdc, .usd). Refuses stages without the
    hygiene of :func:`new_stage`.
    """
    path = Path(path)
    layer = stage.GetRootLayer()
    missing = [name for name, ok in (
        ("upAxis", stage.HasAuthoredMetadata("upAxis")),
        ("metersPerUnit", stage.HasAuthoredMetadata("metersPerUnit")),
        ("defaultPrim", bool(layer.defaultPrim)),
        ("provenance", "usdibl" in dict(layer.customLayerData)),
    ) if not ok]
    if missing:
        raise StageError(f"{path}: refusing to save a layer without {', '.join(missing)}")
    with atomic_output(path) as tmp:
        if not layer.Export(tmp):
            raise StageError(f"{path}: USD could not write the layer")
    return path


def relative_asset_path(target: str | os.PathLike, layer_path: str | os.PathLike) -> str:
    """An anchored relative asset path ("./textures/a.exr") from a layer file to a target."""
    rel = os.path.relpath(os.fspath(target), os.path.dirname(os.path.abspath(os.fspath(layer_path))))
    rel = rel.replace(os.sep, "/")
    return rel if rel.startswith("../") else f"./{rel}"
