"""The spatial stage's USD layers: capture, far field, the root ``spatial.usda``, and the
single-probe dome (the spatial stage's one-dome result, and the evaluation's baseline; the
evaluation's test-object stages are in :mod:`usdibl.usd.evaluation_stage`).

Layout (every layer: upAxis, metersPerUnit, defaultPrim, provenance in customLayerData):

- ``capture.usda`` (defaultPrim ``World``): ``/World/Capture/Probes``, a UsdGeomPoints of the
  probe positions (purpose guide), with ``primvars:usdibl:frame``; ``/World/Capture/Cameras/
  cam_NNNN``: a UsdGeomCamera per ordinary HDR frame (36 mm horizontal aperture, focal length
  fx x 36 / width, aperture offsets from the principal point);
- ``farfield.usda``: ``/World/Lighting/FarField``, a DomeLight_1 (latlong, poleAxis Y: the
  far field is world-aligned; or the plain DomeLight with ``dome_schema``; the
  texture is the radiance: intensity 1, exposure 0, color 1, normalize false) with a
  PortalLight per opening under ``/World/Lighting/Portals``;
- ``spatial.usda`` (the root): sublayers geometry, lights, far field, capture and volume
  (strongest first), the point cloud as a payload on ``/World/PointCloud`` (heavy, and only
  evidence), and an ``over`` making the focal volume purpose ``guide`` (it is a measurement,
  not a fog to render).

References
----------
usdibl method notes, sections 4 and 6. Pixar, UsdLux (DomeLight_1, PortalLight), UsdGeom.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, Vt

from ..capture.colour import WORKING_SPACE
from ..errors import StageError
from .lux import DEFAULT_DOME_SCHEMA, define_dome_prim, dome_orientation
from .stage import Provenance, new_stage, save_stage

__all__ = ["CameraSpec", "write_capture_layer", "write_farfield_layer", "write_root_layer",
           "write_single_probe_layer", "FAR_FIELD_PATH"]

FAR_FIELD_PATH = "/World/Lighting/FarField"


@dataclass(frozen=True)
class CameraSpec:
    """A pinhole camera: pixel intrinsics and world_from_camera (looking down -Z, +Y up)."""

    name: str
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    world_from_camera: np.ndarray


def _gf(m: np.ndarray) -> Gf.Matrix4d:
    return Gf.Matrix4d(np.asarray(m, dtype=np.float64).T.tolist())


def _define_camera(stage: Usd.Stage, path: Sdf.Path, c: CameraSpec) -> UsdGeom.Camera:
    cam = UsdGeom.Camera.Define(stage, path)
    UsdGeom.Xformable(cam).AddTransformOp().Set(_gf(c.world_from_camera))
    aperture = 36.0
    focal = float(c.fx) * aperture / float(c.width)
    cam.CreateFocalLengthAttr(focal)
    cam.CreateHorizontalApertureAttr(aperture)
    cam.CreateVerticalApertureAttr(float(c.height) / float(c.fy) * focal)
    # USD's aperture offsets move the film window: the optical axis lands at MINUS the offset, so
    # a principal point right of centre (cx > W/2) is a negative horizontal offset, one below the
    # centre (cy > H/2, image y down) a positive vertical one (as usdibl.usd.camera)
    cam.CreateHorizontalApertureOffsetAttr(-(float(c.cx) - 0.5 * c.width) / float(c.fx) * focal)
    cam.CreateVerticalApertureOffsetAttr((float(c.cy) - 0.5 * c.height) / float(c.fy) * focal)
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.01, 100.0))
    return cam


def write_capture_layer(path: str | os.PathLike, probe_positions: np.ndarray, frames: Sequence[int],
                        cameras: Sequence[CameraSpec], provenance: Provenance, *, up_axis: str = "Y",
                        meters_per_unit: float = 1.0, probe_radius: float = 0.05) -> Path:
    """Probe positions (UsdGeomPoints, purpose guide) and the ordinary cameras."""
    path = Path(path)
    stage = new_stage(default_prim="World", provenance=provenance, up_axis=up_axis, meters_per_unit=meters_per_unit)
    root = Sdf.Path("/World/Capture")
    UsdGeom.Scope.Define(stage, root)
    p = np.asarray(probe_positions, dtype=np.float32).reshape(-1, 3)
    if len(p) == 0 or not np.all(np.isfinite(p)):
        raise StageError(f"{path}: probe positions must be finite and non-empty")
    pts = UsdGeom.Points.Define(stage, root.AppendChild("Probes"))
    pts.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(p))
    pts.CreateWidthsAttr(Vt.FloatArray.FromNumpy(np.full(len(p), 2.0 * probe_radius, np.float32)))
    pts.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
    pts.CreatePurposeAttr(UsdGeom.Tokens.guide)
    pts.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*(p.min(axis=0) - probe_radius).tolist()),
                                        Gf.Vec3f(*(p.max(axis=0) + probe_radius).tolist())]))
    UsdGeom.PrimvarsAPI(pts).CreatePrimvar("usdibl:frame", Sdf.ValueTypeNames.IntArray,
                                           UsdGeom.Tokens.vertex).Set(Vt.IntArray([int(f) for f in frames]))
    if cameras:
        cams = root.AppendChild("Cameras")
        UsdGeom.Scope.Define(stage, cams)
        for c in cameras:
            _define_camera(stage, cams.AppendChild(c.name), c)
    return save_stage(stage, path)


def _dome(stage: Usd.Stage, path: str, texture: str, schema: str = DEFAULT_DOME_SCHEMA,
          world_from_texture: np.ndarray | None = None) -> UsdLux.DomeLight_1 | UsdLux.DomeLight:
    """A dome of ``schema`` whose lat-long texture frame is ``world_from_texture`` (identity:
    world-aligned), oriented for the stage's up axis (:func:`usdibl.usd.lux.dome_orientation`)."""
    rot = np.eye(3) if world_from_texture is None else np.asarray(world_from_texture, dtype=np.float64)[:3, :3]
    pole, (xform,) = dome_orientation([rot], UsdGeom.GetStageUpAxis(stage), schema)
    dome = define_dome_prim(stage, path, schema, pole)
    dome.CreateTextureFileAttr(Sdf.AssetPath(texture))
    if not np.allclose(xform, np.eye(3), atol=1e-9):
        from scipy.spatial.transform import Rotation

        x, y, z, w = Rotation.from_matrix(xform).as_quat()
        UsdGeom.Xformable(dome).AddOrientOp(UsdGeom.XformOp.PrecisionFloat).Set(
            Gf.Quatf(float(w), Gf.Vec3f(float(x), float(y), float(z))))
    return dome


def write_farfield_layer(path: str | os.PathLike, texture: str, openings: Sequence[Mapping[str, Any]],
                         provenance: Provenance, *, confidence: str | None = None, up_axis: str = "Y",
                         meters_per_unit: float = 1.0, color_space: str = WORKING_SPACE,
                         stats: Mapping[str, Any] | None = None, dome_schema: str = DEFAULT_DOME_SCHEMA,
                         unsure: Sequence[Mapping[str, Any]] = ()) -> Path:
    """The far-field dome (DomeLight_1, or DomeLight with ``dome_schema``; world-aligned) and
    one PortalLight per opening (transmitting into the room).

    ``unsure``: regions the stage could not decide (``kind`` token, ``reason``), flagged on the
    dome with ``UsdIblUnsureAPI`` (:mod:`usdibl.usd.unsure`).

    ``openings`` carry ``corners`` (4, 3) world (in order around the rectangle) and
    ``normal_out``; ``texture`` and ``confidence`` are anchored relative asset paths.
    """
    import json

    path = Path(path)
    stage = new_stage(default_prim="World", provenance=provenance, up_axis=up_axis, meters_per_unit=meters_per_unit)
    UsdGeom.Xform.Define(stage, "/World/Lighting")
    dome = _dome(stage, FAR_FIELD_PATH, texture, dome_schema)
    prim = dome.GetPrim()
    Usd.ColorSpaceAPI.Apply(prim).CreateColorSpaceNameAttr(color_space)
    if confidence:
        prim.CreateAttribute("usdibl:farField:confidenceFile", Sdf.ValueTypeNames.Asset,
                             custom=True).Set(Sdf.AssetPath(confidence))
    if stats:
        prim.SetCustomDataByKey("usdibl:farField", json.dumps(dict(stats), sort_keys=True, default=str))
    if unsure:
        from .unsure import author_unsure

        author_unsure(prim, [str(u["kind"]) for u in unsure], [str(u["reason"]) for u in unsure])
    portals = []
    if openings:
        UsdGeom.Xform.Define(stage, "/World/Lighting/Portals")
    for k, op in enumerate(openings):
        c = np.asarray(op["corners"], dtype=np.float64).reshape(4, 3)
        n_out = np.asarray(op["normal_out"], dtype=np.float64)
        e1, e2 = c[1] - c[0], c[3] - c[0]
        w, h = float(np.linalg.norm(e1)), float(np.linalg.norm(e2))
        if w <= 0 or h <= 0:
            raise StageError(f"{path}: opening {k} is degenerate")
        x = e1 / w
        z = n_out / np.linalg.norm(n_out)  # PortalLight transmits along its local -Z: into the room
        y = np.cross(z, x)
        m = np.eye(4)
        m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, z, c.mean(axis=0)
        pl = UsdLux.PortalLight.Define(stage, f"/World/Lighting/Portals/opening_{k:02d}")
        UsdGeom.Xformable(pl).AddTransformOp().Set(_gf(m))
        pl.CreateWidthAttr(w)
        pl.CreateHeightAttr(h)
        portals.append(pl.GetPath())
    if portals:
        dome.CreatePortalsRel().SetTargets(portals)
    return save_stage(stage, path)


def _save_with_composition_arcs(stage: Usd.Stage, path: Path, sublayers: Sequence[str],
                                payloads: Mapping[str, str] | None = None) -> Path:
    """Save a hygienic stage, then add sublayers and payloads at the Sdf level (no composition
    of relative paths against an anonymous layer), atomically."""
    from ..io.staging import atomic_output

    for s in list(sublayers) + list((payloads or {}).values()):
        if not (s.startswith("./") or s.startswith("../")):
            raise StageError(f"{path}: {s!r} must be an anchored relative path")
    with atomic_output(path) as tmp:
        save_stage(stage, tmp)
        layer = Sdf.Layer.FindOrOpen(tmp)
        if layer is None:
            raise StageError(f"{path}: cannot reopen the layer just written")
        layer.subLayerPaths = list(sublayers)
        for name, asset in (payloads or {}).items():
            spec = layer.GetPrimAtPath(f"/World/{name}")
            if spec is None:
                spec = Sdf.PrimSpec(layer.GetPrimAtPath("/World"), name, Sdf.SpecifierDef)
            spec.payloadList.Prepend(Sdf.Payload(asset))
        if not layer.Save():
            raise StageError(f"{path}: USD could not write the layer")
        del layer
    return path


def write_root_layer(path: str | os.PathLike, sublayers: Sequence[str], provenance: Provenance, *,
                     payloads: Mapping[str, str] | None = None, guide_prims: Sequence[str] = (),
                     up_axis: str = "Y", meters_per_unit: float = 1.0) -> Path:
    """The root layer: sublayers (strongest first), payloads ``{child name of /World: asset}``,
    and ``over`` prims made purpose guide (measurements that renderers should not draw)."""
    path = Path(path)
    stage = new_stage(default_prim="World", provenance=provenance, up_axis=up_axis, meters_per_unit=meters_per_unit)
    for name in (payloads or {}):
        # typeless: the payload's own prim type (e.g. Points) must win; a typed def here is a
        # stronger opinion and would turn the composed prim into that type
        stage.DefinePrim(f"/World/{name}")
    for p in guide_prims:
        over = stage.OverridePrim(p)
        over.CreateAttribute("purpose", Sdf.ValueTypeNames.Token, custom=False,
                             variability=Sdf.VariabilityUniform).Set(UsdGeom.Tokens.guide)
    return _save_with_composition_arcs(stage, path, sublayers, payloads)


def write_single_probe_layer(path: str | os.PathLike, texture: str, world_from_probe: np.ndarray,
                             provenance: Provenance, *, up_axis: str = "Y", meters_per_unit: float = 1.0,
                             dome_schema: str = DEFAULT_DOME_SCHEMA) -> Path:
    """Traditional IBL: one dome (DomeLight_1, or DomeLight with ``dome_schema``) from one
    panorama whose lat-long frame is ``world_from_probe``'s rotation.

    The spatial stage's root layer where the analysis finds no spatial model needed, and the
    evaluation's single-probe baseline.
    """
    path = Path(path)
    stage = new_stage(default_prim="World", provenance=provenance, up_axis=up_axis, meters_per_unit=meters_per_unit)
    UsdGeom.Xform.Define(stage, "/World/Lighting")
    _dome(stage, "/World/Lighting/Probe", texture, dome_schema, world_from_probe)
    return save_stage(stage, path)
