"""Value clips for long temporal sequences: one ``.usdc`` clip layer per chunk of frames.

Each chunk of frames is written as its own clip layer by whichever worker made it, beside its
textures and a completion marker; one serial :func:`stitch_clip_layers` (``UsdUtils.StitchClips``)
then writes the root layer with the topology and manifest layers beside it::

    OUT/temporal.usda             root: stage metadata, provenance, the dome's static attributes,
                                  the clip metadata on the dome, sublayer ./temporal.topology.usda
    OUT/temporal.topology.usda    prim and attribute specs of the clip-driven attributes, with
                                  their defaults (first frame); no time samples
    OUT/temporal.manifest.usda    the attributes the clips drive
    OUT/chunks/<first>_<last>/    clip.usdc, textures/probe.<frame>.exr, done.json (written last)

The clip-driven attributes of the dome (:data:`CLIP_ATTRIBUTES`: texture file, orient, SH
coefficients) have no opinion at all in the root: a local time sample *or a default* in the
layer the clips are anchored in is stronger than the clips and hides them at every time
(method notes, section 6; measured in usd-core 26.11). Defaults live in the topology layer,
which is weaker than the clips.

Each clip holds its chunk's samples plus one sample of the orient and SH at the next chunk's
first frame (its time range ends there); as in a single layer, every orient and SH value is
held until the next frame by a closing sample just before it (:func:`usdibl.usd.lux.held_times`),
so between frames they agree with the texture (an asset, held by USD) at every time.

The chunk folders themselves (completion markers, install, leftovers: no USD) are
:mod:`usdibl.io.chunks`; their names stay importable here.
"""
from __future__ import annotations

import logging
import os
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdUtils, Vt

from ..errors import StageError
from ..io.chunks import (CHUNKS_DIR, CLIP_NAME, MARKER_NAME, chunk_dir_name, install_chunk_dir, read_chunk_marker,
                         remove_stale_chunks, write_chunk_marker)
from ..io.staging import atomic_output
from .camera import define_capture_prims
from .lux import DEFAULT_DOME_SCHEMA, DomeLightSpec, _quat, define_dome_light, held_times
from .stage import Provenance, new_stage, save_stage
from .temporal_layer import DOME_PATH, define_source_lights
from .validate import require_valid

__all__ = ["CLIP_ATTRIBUTES", "CLIP_NAME", "MARKER_NAME", "CHUNKS_DIR", "ClipSamples", "chunk_dir_name",
           "write_clip_layer", "write_chunk_marker", "read_chunk_marker", "install_chunk_dir",
           "stitch_clip_layers", "remove_stale_chunks", "reload_layers"]

log = logging.getLogger(__name__)

#: The dome attributes the clips drive (never authored in the root layer).
CLIP_ATTRIBUTES = ("inputs:texture:file", "xformOp:orient", "usdibl:sh:coefficients")
_ATTR_TYPES = {"inputs:texture:file": Sdf.ValueTypeNames.Asset, "xformOp:orient": Sdf.ValueTypeNames.Quatf,
               "usdibl:sh:coefficients": Sdf.ValueTypeNames.Float3Array}


@dataclass(frozen=True)
class ClipSamples:
    """The time samples of one clip layer.

    ``sh_times`` (ascending) carry the SH coefficients and, when ``rotations`` is given, the
    orient (one 3x3 world_from_dome rotation per SH time); ``texture_times`` (a prefix of them:
    the chunk's own frames) carry the textures, asset paths relative to the clip layer.
    """

    texture_times: Sequence[float]
    textures: Sequence[str]
    sh_times: Sequence[float]
    sh: Sequence[np.ndarray]
    rotations: Sequence[np.ndarray] | None
    fps: float
    up_axis: str = "Y"
    meters_per_unit: float = 1.0


def write_clip_layer(path: str | os.PathLike, samples: ClipSamples, provenance: Provenance,
                     dome_path: str = DOME_PATH) -> Path:
    """Write one chunk's clip layer (``.usdc``, atomically): only the clip-driven attributes.

    The layer's start and end time codes are its first and last SH time, which is how
    ``UsdUtils.StitchClips`` decides when each clip is active.

    Raises
    ------
    StageError
        Inconsistent sample counts or non-finite SH.
    """
    tt, st = [float(t) for t in samples.texture_times], [float(t) for t in samples.sh_times]
    if not st or len(samples.sh) != len(st) or len(samples.textures) != len(tt) or not tt:
        raise StageError(f"{path}: a clip needs matching textures ({len(tt)}) and SH ({len(st)}) samples")
    if samples.rotations is not None and len(samples.rotations) != len(st):
        raise StageError(f"{path}: {len(samples.rotations)} rotations for {len(st)} SH samples")
    stage = new_stage(default_prim="World", provenance=provenance, up_axis=samples.up_axis,
                      meters_per_unit=samples.meters_per_unit, time_codes_per_second=samples.fps,
                      start_time_code=st[0], end_time_code=st[-1])
    UsdGeom.Scope.Define(stage, str(Sdf.Path(dome_path).GetParentPath()))
    prim = stage.DefinePrim(dome_path, "DomeLight_1")
    tex = prim.CreateAttribute("inputs:texture:file", _ATTR_TYPES["inputs:texture:file"], custom=False)
    for t, p in zip(tt, samples.textures):
        tex.Set(Sdf.AssetPath(p), Usd.TimeCode(t))
    coeffs = prim.CreateAttribute("usdibl:sh:coefficients", _ATTR_TYPES["usdibl:sh:coefficients"], custom=False)
    sh = [np.asarray(c, dtype=np.float32) for c in samples.sh]
    for t, c in zip(st, sh):
        if c.ndim != 2 or c.shape[1] != 3 or not np.all(np.isfinite(c)):
            raise StageError(f"{path}: SH at time {t} must be (K, 3) finite values, got {c.shape}")
    for t, i in held_times(st):   # held until the next frame, like the texture
        coeffs.Set(Vt.Vec3fArray.FromNumpy(sh[i]), Usd.TimeCode(t))
    if samples.rotations is not None:
        orient = prim.CreateAttribute("xformOp:orient", _ATTR_TYPES["xformOp:orient"], custom=False)
        quats = [_quat(r) for r in samples.rotations]
        for t, i in held_times(st):
            orient.Set(quats[i], Usd.TimeCode(t))
    return save_stage(stage, path)


# ---------------------------------------------------------------------------------------------
# stitching

def reload_layers(paths: Sequence[str | os.PathLike]) -> None:
    """Reload layers this process still holds open whose files were rewritten (by workers, or
    by the install of a staged output)."""
    for p in paths:
        layer = Sdf.Layer.Find(str(p))
        if layer is not None:
            layer.Reload(force=True)


def _hygiene(layer: Sdf.Layer, *, fps: float, up_axis: str, meters_per_unit: float, provenance: Provenance) -> None:
    layer.defaultPrim = "World"
    layer.timeCodesPerSecond = float(fps)
    layer.framesPerSecond = float(fps)
    root = layer.pseudoRoot
    root.SetInfo(UsdGeom.Tokens.upAxis, UsdGeom.Tokens.y if up_axis == "Y" else UsdGeom.Tokens.z)
    root.SetInfo(UsdGeom.Tokens.metersPerUnit, float(meters_per_unit))
    data = dict(layer.customLayerData)
    data["usdibl"] = provenance.as_dict()
    layer.customLayerData = data


def _export(layer: Sdf.Layer, path: Path) -> None:
    with atomic_output(path) as tmp:
        if not layer.Export(tmp):
            raise StageError(f"{path}: USD could not write the layer")


def _root_layer(name: str, dome: DomeLightSpec, dome_path: str, clip_info: dict, topology: str, *, fps: float,
                start: float, end: float, provenance: Provenance, up_axis: str,
                meters_per_unit: float, sources: Sequence = (),
                dome_schema: str = DEFAULT_DOME_SCHEMA, capture_prims=None) -> tuple[Sdf.Layer, dict]:
    """The root: everything but the clip-driven attributes, whose defaults are returned; the
    compact sources' lights (tracks over all chunks, not clip-driven) are authored here."""
    stage = new_stage(default_prim="World", provenance=provenance, up_axis=up_axis,
                      meters_per_unit=meters_per_unit, time_codes_per_second=fps,
                      start_time_code=float(start), end_time_code=float(end))
    UsdGeom.Scope.Define(stage, str(Sdf.Path(dome_path).GetParentPath()))
    # the clip layers author the orient samples as world_from_texture itself: the pole stays "Y"
    define_dome_light(stage, dome_path, dome, dome_schema, pole_axis="Y")
    define_source_lights(stage, sources, dome.working_colour_space)
    define_capture_prims(stage, capture_prims)   # plate camera, probe path (usd.camera; not clip-driven)
    # edited as a plain layer: a stage would try to compose the relative paths from memory
    layer = Sdf.Layer.CreateAnonymous(name)
    layer.TransferContent(stage.GetRootLayer())
    spec = layer.GetPrimAtPath(dome_path)
    defaults = {}
    for attr in CLIP_ATTRIBUTES:
        prop = spec.properties.get(attr)
        if prop is not None:
            if prop.HasDefaultValue():
                defaults[attr] = prop.default
            spec.RemoveProperty(prop)
    spec.SetInfo("clips", clip_info)
    layer.subLayerPaths.append(topology)
    return layer, defaults


def stitch_clip_layers(root_path: str | os.PathLike, clip_paths: Sequence[str | os.PathLike], dome: DomeLightSpec, *,
                       fps: float, start: float, end: float, provenance: Provenance, up_axis: str = "Y",
                       meters_per_unit: float = 1.0, dome_path: str = DOME_PATH, sources: Sequence = (),
                       dome_schema: str = DEFAULT_DOME_SCHEMA, capture_prims=None) -> Path:
    """Stitch clip layers into the root layer (serial, once all clips exist).

    ``UsdUtils.StitchClips`` writes the clip metadata, the topology and the manifest; the root
    then gets the stage metadata, provenance and the dome's static attributes from ``dome`` (a
    spec with one time code, the first frame: texture path relative to the root), whose values
    of :data:`CLIP_ATTRIBUTES` become defaults in the topology instead. Stitching happens under
    hidden names; the topology and manifest are renamed into place, the root validated
    (UsdValidation, errors raise) and renamed last.

    Returns
    -------
    Path
        The root layer.
    """
    root_path = Path(root_path).resolve()
    folder, stem, ext = root_path.parent, root_path.stem, root_path.suffix
    clips = [Path(p).resolve() for p in clip_paths]
    if not clips:
        raise StageError(f"{root_path}: no clip layers to stitch")
    missing = [str(p) for p in clips if not p.is_file()]
    if missing:
        raise StageError(f"{root_path}: clip layer(s) missing: {', '.join(missing[:3])}")
    for p in folder.glob(f".{stem}.stitch-*"):
        p.unlink(missing_ok=True)
    reload_layers(clips)
    token = uuid.uuid4().hex[:12]
    tmp_root = folder / f".{stem}.stitch-{token}{ext}"
    final_topology = Path(UsdUtils.GenerateClipTopologyName(str(root_path)))
    final_manifest = Path(UsdUtils.GenerateClipManifestName(str(root_path)))
    tmp_topology = Path(UsdUtils.GenerateClipTopologyName(str(tmp_root)))
    tmp_manifest = Path(UsdUtils.GenerateClipManifestName(str(tmp_root)))
    tmp_final = folder / f".{stem}.stitch-{token}.root{ext}"
    try:
        stitched = Sdf.Layer.New(Sdf.FileFormat.FindByExtension(ext.lstrip(".")), str(tmp_root))
        if not UsdUtils.StitchClips(stitched, [str(p) for p in clips], dome_path):
            raise StageError(f"{root_path}: UsdUtils.StitchClips failed")
        clip_info = dict(stitched.GetPrimAtPath(dome_path).GetInfo("clips"))
        for name, d in clip_info.items():
            d = dict(d)
            d["manifestAssetPath"] = Sdf.AssetPath(f"./{final_manifest.name}")
            clip_info[name] = d

        layer, defaults = _root_layer(f"{stem}{ext}", dome, dome_path, clip_info, f"./{final_topology.name}",
                                      fps=fps, start=start, end=end, provenance=provenance, up_axis=up_axis,
                                      meters_per_unit=meters_per_unit, sources=sources, dome_schema=dome_schema,
                                      capture_prims=capture_prims)

        # the topology: the defaults of the clip-driven attributes (weaker than the clips)
        topology = Sdf.Layer.FindOrOpen(str(tmp_topology))
        if topology is None:
            raise StageError(f"{root_path}: UsdUtils.StitchClips wrote no topology layer")
        tspec = topology.GetPrimAtPath(dome_path)
        for name, value in defaults.items():
            attr = tspec.attributes.get(name) if tspec else None
            if attr is None:
                raise StageError(f"{root_path}: the clips carry no {name} (the topology lacks it)")
            attr.default = value
        _hygiene(topology, fps=fps, up_axis=up_axis, meters_per_unit=meters_per_unit, provenance=provenance)
        manifest = Sdf.Layer.FindOrOpen(str(tmp_manifest))
        if manifest is None:
            raise StageError(f"{root_path}: UsdUtils.StitchClips wrote no manifest layer")
        _hygiene(manifest, fps=fps, up_axis=up_axis, meters_per_unit=meters_per_unit, provenance=provenance)
        _export(topology, final_topology)
        _export(manifest, final_manifest)
        reload_layers([final_topology, final_manifest])

        _export(layer, tmp_final)
        require_valid(Usd.Stage.Open(str(tmp_final)), str(root_path))
        os.replace(tmp_final, root_path)
        reload_layers([root_path])
    finally:
        for p in (tmp_root, tmp_topology, tmp_manifest, tmp_final):
            p.unlink(missing_ok=True)
    log.info("stitched %d clip layers -> %s", len(clips), root_path)
    return root_path
