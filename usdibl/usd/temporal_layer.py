"""The temporal IBL layer: a DomeLight_1 whose texture, rotation and SH change every frame, and
the compact sources taken out of it as DistantLights (one prim per tracked source).

Timing: the texture is an asset (held by USD); the orient, the SH and every light attribute
get a closing sample just before the next time code (:func:`usdibl.usd.lux.held_times`), so
at any sub-frame time (motion blur, a faster shot rate) rotation, SH and lights are exactly
those of the texture's frame.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
from pxr import Usd, UsdGeom

from ..capture.colour import WORKING_SPACE
from .lux import (
    DEFAULT_DOME_SCHEMA,
    DistantLightSpec,
    DomeLightSpec,
    define_distant_light,
    define_dome_light,
)
from .camera import CapturePrims, define_capture_prims
from .stage import Provenance, new_stage, save_stage
from .validate import require_valid

__all__ = ["TemporalLayer", "write_temporal_layer", "DOME_PATH", "SOURCES_PATH", "define_source_lights",
           "existing_frames"]

DOME_PATH = "/World/Lighting/ProbeDome"
#: Scope of the compact sources' lights (``Source_0``, ``Source_1``, ...).
SOURCES_PATH = "/World/Lighting/Sources"


@dataclass(frozen=True)
class TemporalLayer:
    """Plain data for the layer: one entry per frame, in frame order."""

    frames: Sequence[int]
    fps: float
    textures: Sequence[str]               # anchored relative asset paths
    sh: Sequence[np.ndarray]              # (K, 3) each
    sh_order: int
    rotations: Sequence[np.ndarray] | None  # world_from_dome (3, 3) each, or None
    up_axis: str = "Y"
    meters_per_unit: float = 1.0
    start: float | None = None              # stage time range (default: first and last frame)
    end: float | None = None
    filter_kind: str = "none"
    filter_width: int = 1
    source_projection: str = "latlong"
    source_pattern: str = ""
    source_colour_space: str = ""
    working_colour_space: str = WORKING_SPACE
    repaired_pixels: int = 0
    #: tracked compact sources (:class:`usdibl.temporal.sources.SourceTrack`-like: name, times,
    #: directions, intensity, colour, angles_deg); empty: none written
    sources: Sequence = ()
    #: the plate camera and the probe path (:func:`usdibl.usd.camera.capture_prims`); None: neither
    capture_prims: CapturePrims | None = None
    #: ``--dome-schema``: DomeLight_1 (poleAxis) or the plain DomeLight (usdibl.usd.lux.DOME_SCHEMAS)
    dome_schema: str = DEFAULT_DOME_SCHEMA
    #: ``--texture-format``: "exr" (the textures as written) or "tx" (a maketx texture beside each
    #: EXR, which the layer then points at: usdibl.io.tx.make_tx_textures)
    texture_format: str = "exr"


def define_source_lights(stage: Usd.Stage, tracks: Sequence, working_colour_space: str,
                         scope: str = SOURCES_PATH) -> list:
    """One DistantLight per tracked source under ``scope`` (nothing when there are none)."""
    if not tracks:
        return []
    UsdGeom.Scope.Define(stage, scope)
    return [define_distant_light(stage, f"{scope}/{t.name}",
                                 DistantLightSpec(t.times, t.directions, t.intensity, t.colour, t.angles_deg,
                                                  working_colour_space)) for t in tracks]


def existing_frames(path: str | Path) -> str | None:
    """The ``frames`` selection recorded in an existing temporal layer's provenance ("all" or
    "A:B"), or None when there is no readable layer there."""
    from pxr import Sdf

    path = Path(path)
    if not path.is_file():
        return None
    layer = Sdf.Layer.OpenAsAnonymous(str(path))
    if layer is None:
        return None
    params = dict(layer.customLayerData).get("usdibl", {}).get("parameters", {})
    frames = params.get("frames")
    return None if frames is None else str(frames)


def write_temporal_layer(path: str | Path, layer: TemporalLayer, provenance: Provenance) -> Path:
    """Author and atomically save the layer; validate it with UsdValidation (errors raise)."""
    frames = [float(f) for f in layer.frames]
    stage = new_stage(default_prim="World", provenance=provenance, up_axis=layer.up_axis,
                      meters_per_unit=layer.meters_per_unit, time_codes_per_second=layer.fps,
                      start_time_code=frames[0] if layer.start is None else float(layer.start),
                      end_time_code=frames[-1] if layer.end is None else float(layer.end))
    UsdGeom.Scope.Define(stage, "/World/Lighting")
    rotations = None
    if layer.rotations is not None:
        rots = [np.asarray(r, dtype=np.float64) for r in layer.rotations]
        if any(not np.allclose(r, np.eye(3), atol=1e-12) for r in rots):
            rotations = dict(zip(frames, rots))
    textures = list(layer.textures)
    if layer.texture_format != "exr":
        from ..io.tx import make_tx_textures

        textures = make_tx_textures(textures, Path(path).parent, layer.texture_format)
    spec = DomeLightSpec(
        textures=dict(zip(frames, textures)), sh_order=layer.sh_order, sh=dict(zip(frames, layer.sh)),
        rotations=rotations, filter_kind=layer.filter_kind, filter_width=layer.filter_width,
        source_projection=layer.source_projection, source_pattern=layer.source_pattern,
        source_colour_space=layer.source_colour_space, working_colour_space=layer.working_colour_space,
        repaired_pixels=layer.repaired_pixels)
    define_dome_light(stage, DOME_PATH, spec, layer.dome_schema)
    define_source_lights(stage, layer.sources, layer.working_colour_space)
    define_capture_prims(stage, layer.capture_prims)
    path = Path(path)
    save_stage(stage, path)
    require_valid(Usd.Stage.Open(str(path)), str(path))
    return path
