"""The capture's own prims in the temporal layer: the plate camera and the probe's path.

- ``/World/Capture/PlateCamera`` (:func:`define_plate_camera`): a UsdGeomCamera, time-sampled
  on the dome's time codes (each plate frame at the time code of the probe frame it was
  exposed at, :meth:`usdibl.capture.plate.Plate.probe_frames`, then ``--fps-out`` and
  ``--start-frame`` exactly as the dome's samples). ``xformOp:translate`` (double3) and
  ``xformOp:orient`` (quatd) from the manifest's ``world_from_camera``: USD interpolates them
  linearly and by slerp between samples, the manifest's own rule for poses (a matrix op would
  be interpolated element-wise, off the rotations). Lens and film back follow UsdGeomCamera's
  units, *tenths of a scene unit* (millimetres only when metersPerUnit is 0.01):
  ``focalLength = f_mm / (100 * metersPerUnit)``, likewise ``horizontalAperture``,
  ``verticalAperture`` and the aperture offsets (minus the principal point's offset from the
  film back's centre: USD offsets the film back, the frustum's window); ``clippingRange`` in
  scene units. The millimetre values are kept as well (``usdibl:lens:focalLengthMm``,
  ``usdibl:lens:sensorMm``, ``usdibl:lens:principalPointOffsetMm``), so nothing depends on a
  reader honouring the unit rule.
- Lens distortion: UsdGeomCamera is a pinhole and USD has no distortion schema, so the
  Brown-Conrady coefficients are recorded as custom attributes ``usdibl:lens:distortion:model``
  and ``usdibl:lens:distortion:k1`` ... ``p2`` (OpenCV's convention, see
  :mod:`usdibl.capture.plate`); a renderer ignores them, a compositor's lens node reads them.
- The plate, for compositing: OpenUSD's own back-plate schema, ``UsdGeomBackPlateAPI`` (applied
  as ``BackPlateAPI:plate``, in UsdGeom since 26.08: the camera-attached image a DCC and
  usdview show behind the camera's view), with ``backPlate:plate:image`` time-sampled to the
  plate frame of each time code (an asset: held until the next, as the dome's textures).
  Chosen over a textured card because it is the standard that says *this image is this
  camera's plate* (a card is geometry a renderer would light and a layout would move), and over
  a DCC's own attribute (Houdini's ``houdini:backgroundimage``) because every reader of USD 26
  can read it. ``usdibl:plate:pattern`` keeps the frame pattern (relative to the layer) for a
  compositor's read node, ``usdibl:plate:frame`` the plate frame number at each time code.
- ``/World/Capture/Probe`` (:func:`define_probe_path`): an Xform with time-sampled translate and
  orient, the probe's ``world_from_probe`` per frame (so CG can be put where the light was
  measured: parent to it, or snap to it), with a guide sphere of the ball's radius; and
  ``/World/Capture/ProbePath``, a linear BasisCurves (purpose guide) through every position,
  for usdview. Interpolated between frames (the probe moves continuously; only the dome's
  texture and orient are held).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from ..errors import StageError
from .stage import relative_asset_path, validate_prim_path

__all__ = ["PlateCameraSpec", "ProbePathSpec", "CapturePrims", "define_plate_camera", "define_probe_path",
           "define_capture_prims", "capture_prims", "PLATE_CAMERA_PATH", "PROBE_PATH", "PROBE_CURVE_PATH",
           "tenths_of_unit", "DEFAULT_CLIPPING_M"]

log = logging.getLogger(__name__)

PLATE_CAMERA_PATH = "/World/Capture/PlateCamera"
PROBE_PATH = "/World/Capture/Probe"
PROBE_CURVE_PATH = "/World/Capture/ProbePath"
#: Clipping range (metres) when the manifest gives none: 1 cm (a lens's closest focus is
#: further) to 100 km (beyond any set; the far plane only bounds the depth buffer).
DEFAULT_CLIPPING_M = (0.01, 100_000.0)
# guide sphere radius (metres) marking the probe when the manifest gives no radius_m: a
# typical chrome ball of 10 cm diameter
_PROBE_MARKER_M = 0.05


def tenths_of_unit(mm: float, meters_per_unit: float) -> float:
    """Millimetres in UsdGeomCamera's lens units, tenths of a scene unit (100 * mpu mm each)."""
    return float(mm) / (100.0 * float(meters_per_unit))


@dataclass(frozen=True)
class PlateCameraSpec:
    """Plain data for the plate camera: one entry per plate frame, in time order."""

    times: Sequence[float]                 # time code of each plate frame
    plate_frames: Sequence[int]
    world_from_camera: np.ndarray          # (T, 4, 4), column vectors, camera looks down -Z
    focal_length_mm: np.ndarray            # (T,)
    sensor_mm: tuple[float, float]
    principal_point_offset_mm: tuple[float, float] = (0.0, 0.0)
    resolution: tuple[int, int] = (0, 0)
    clipping_range: tuple[float, float] | None = None     # scene units; None: DEFAULT_CLIPPING_M
    distortion_model: str = "none"
    distortion: tuple[tuple[str, float], ...] = ()
    images: Sequence[str] = ()             # anchored relative asset path per plate frame, or none
    pattern: str = ""
    time_offset_frames: float = 0.0
    fps: float | None = None               # the plate's frame rate (None: the capture's)


@dataclass(frozen=True)
class ProbePathSpec:
    """The probe's pose per frame: time codes and world_from_probe (F, 4, 4)."""

    times: Sequence[float]
    frames: Sequence[int]
    world_from_probe: np.ndarray
    radius: float | None = None            # scene units (the ball's radius_m / mpu), None: a default


@dataclass(frozen=True)
class CapturePrims:
    """What :func:`define_capture_prims` writes (either may be None)."""

    plate: PlateCameraSpec | None = None
    probe_path: ProbePathSpec | None = None


def _check_times(times: Sequence[float], n: int, what: str) -> list[float]:
    ts = [float(t) for t in times]
    if len(ts) != n or not ts:
        raise StageError(f"{what}: {len(ts)} time codes for {n} samples")
    if not all(np.isfinite(ts)) or any(b <= a for a, b in zip(ts, ts[1:])):
        raise StageError(f"{what}: time codes must be finite and strictly increasing")
    return ts


def _pose_ops(xf: UsdGeom.Xformable, times: Sequence[float], mats: np.ndarray) -> None:
    """Time-sampled translate (double3) and orient (quatd) from column-vector 4x4 matrices."""
    from scipy.spatial.transform import Rotation

    translate = xf.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble)
    orient = xf.AddOrientOp(UsdGeom.XformOp.PrecisionDouble)
    quats = Rotation.from_matrix(mats[:, :3, :3]).as_quat()   # x, y, z, w
    for i, t in enumerate(times):
        tc = Usd.TimeCode(t)
        translate.Set(Gf.Vec3d(*(float(v) for v in mats[i, :3, 3])), tc)
        x, y, z, w = (float(v) for v in quats[i])
        orient.Set(Gf.Quatd(w, Gf.Vec3d(x, y, z)), tc)


def _custom(prim: Usd.Prim, name: str, type_name, value) -> Usd.Attribute:
    attr = prim.CreateAttribute(name, type_name, custom=True)
    attr.Set(value)
    return attr


def define_plate_camera(stage: Usd.Stage, path: str, spec: PlateCameraSpec) -> UsdGeom.Camera:
    """Author the time-sampled plate camera at ``path`` (see the module docstring).

    Raises
    ------
    StageError
        For an invalid prim path, mismatched or non-increasing time codes, or poses that are not
        rigid transforms.
    """
    where = str(validate_prim_path(path))
    mats = np.asarray(spec.world_from_camera, dtype=np.float64).reshape(-1, 4, 4)
    times = _check_times(spec.times, len(mats), where)
    focal = np.asarray(spec.focal_length_mm, dtype=np.float64).reshape(-1)
    if len(focal) != len(times) or not np.all(np.isfinite(mats)) or not np.all(focal > 0):
        raise StageError(f"{where}: world_from_camera and focal_length_mm need one finite value per time code")
    mpu = UsdGeom.GetStageMetersPerUnit(stage)
    cam = UsdGeom.Camera.Define(stage, where)
    _pose_ops(cam, times, mats)
    cam.CreateProjectionAttr(UsdGeom.Tokens.perspective)
    focal_attr = cam.CreateFocalLengthAttr(tenths_of_unit(focal[0], mpu))
    if len(set(focal.tolist())) > 1:   # a zoom: sampled (interpolated linearly between frames)
        for t, f in zip(times, focal):
            focal_attr.Set(tenths_of_unit(f, mpu), Usd.TimeCode(t))
    (sw, sh), (ox, oy) = spec.sensor_mm, spec.principal_point_offset_mm
    cam.CreateHorizontalApertureAttr(tenths_of_unit(sw, mpu))
    cam.CreateVerticalApertureAttr(tenths_of_unit(sh, mpu))
    # USD's aperture offsets move the film back (the frustum's window) off the lens axis: the
    # optical centre lands at minus the offset from the film back's centre (Gf.Camera frustum)
    cam.CreateHorizontalApertureOffsetAttr(tenths_of_unit(-ox, mpu))
    cam.CreateVerticalApertureOffsetAttr(tenths_of_unit(-oy, mpu))
    near, far = spec.clipping_range or tuple(m / mpu for m in DEFAULT_CLIPPING_M)
    cam.CreateClippingRangeAttr(Gf.Vec2f(float(near), float(far)))
    _lens_attributes(cam.GetPrim(), spec, focal)
    _plate_attributes(cam.GetPrim(), spec, times)
    return cam


def _lens_attributes(prim: Usd.Prim, spec: PlateCameraSpec, focal: np.ndarray) -> None:
    """The lens in millimetres and its distortion (custom ``usdibl:lens:*`` attributes)."""
    focal_mm = _custom(prim, "usdibl:lens:focalLengthMm", Sdf.ValueTypeNames.Double, float(focal[0]))
    if len(set(focal.tolist())) > 1:
        for t, f in zip(spec.times, focal):
            focal_mm.Set(float(f), Usd.TimeCode(float(t)))
    _custom(prim, "usdibl:lens:sensorMm", Sdf.ValueTypeNames.Double2, Gf.Vec2d(*spec.sensor_mm))
    _custom(prim, "usdibl:lens:principalPointOffsetMm", Sdf.ValueTypeNames.Double2,
            Gf.Vec2d(*spec.principal_point_offset_mm))
    _custom(prim, "usdibl:lens:distortion:model", Sdf.ValueTypeNames.Token, spec.distortion_model)
    for name, value in spec.distortion:
        _custom(prim, f"usdibl:lens:distortion:{name}", Sdf.ValueTypeNames.Double, float(value))


def _plate_attributes(prim: Usd.Prim, spec: PlateCameraSpec, times: Sequence[float]) -> None:
    """The plate: BackPlateAPI's image per time code, and the plate's frames, rate and offset."""
    _custom(prim, "usdibl:plate:resolution", Sdf.ValueTypeNames.Int2, Gf.Vec2i(*(int(v) for v in spec.resolution)))
    _custom(prim, "usdibl:plate:timeOffsetFrames", Sdf.ValueTypeNames.Double, float(spec.time_offset_frames))
    if spec.fps is not None:
        _custom(prim, "usdibl:plate:fps", Sdf.ValueTypeNames.Double, float(spec.fps))
    frame_attr = _custom(prim, "usdibl:plate:frame", Sdf.ValueTypeNames.Int, int(spec.plate_frames[0]))
    for t, f in zip(times, spec.plate_frames):
        frame_attr.Set(int(f), Usd.TimeCode(t))
    if spec.pattern:
        _custom(prim, "usdibl:plate:pattern", Sdf.ValueTypeNames.String, spec.pattern)
    if not any(spec.images):
        return
    if len(spec.images) != len(times):
        raise StageError(f"{prim.GetPath()}: {len(spec.images)} plate images for {len(times)} time codes")
    plate = UsdGeom.BackPlateAPI.Apply(prim, "plate")
    image = plate.CreateImageAttr(Sdf.AssetPath(next(a for a in spec.images if a)))
    for t, asset in zip(times, spec.images):
        image.Set(Sdf.AssetPath(asset), Usd.TimeCode(t))


def define_probe_path(stage: Usd.Stage, spec: ProbePathSpec, path: str = PROBE_PATH,
                      curve_path: str = PROBE_CURVE_PATH) -> tuple[UsdGeom.Xform, UsdGeom.BasisCurves]:
    """The probe's pose per frame (an Xform) and its whole path (a guide BasisCurves)."""
    where, curve_where = str(validate_prim_path(path)), str(validate_prim_path(curve_path))
    mats = np.asarray(spec.world_from_probe, dtype=np.float64).reshape(-1, 4, 4)
    times = _check_times(spec.times, len(mats), where)
    if not np.all(np.isfinite(mats)):
        raise StageError(f"{where}: world_from_probe must be finite")
    xf = UsdGeom.Xform.Define(stage, where)
    _pose_ops(xf, times, mats)
    frame_attr = _custom(xf.GetPrim(), "usdibl:probe:frame", Sdf.ValueTypeNames.Int, int(spec.frames[0]))
    for t, f in zip(times, spec.frames):
        frame_attr.Set(int(f), Usd.TimeCode(t))
    radius = spec.radius or _PROBE_MARKER_M / UsdGeom.GetStageMetersPerUnit(stage)
    marker = UsdGeom.Sphere.Define(stage, f"{where}/Marker")
    marker.CreateRadiusAttr(float(radius))
    marker.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(-radius), Gf.Vec3f(radius)]))
    marker.CreatePurposeAttr(UsdGeom.Tokens.guide)
    pts = mats[:, :3, 3].astype(np.float32)
    if len(pts) == 1:   # a curve needs two vertices: a still probe's path is one point, twice
        pts = np.repeat(pts, 2, axis=0)
    curve = UsdGeom.BasisCurves.Define(stage, curve_where)
    curve.CreateTypeAttr(UsdGeom.Tokens.linear)
    curve.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
    curve.CreateCurveVertexCountsAttr(Vt.IntArray([len(pts)]))
    curve.CreateWidthsAttr(Vt.FloatArray([float(radius) * 0.2]))
    curve.SetWidthsInterpolation(UsdGeom.Tokens.constant)
    curve.CreatePurposeAttr(UsdGeom.Tokens.guide)
    curve.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*pts.min(axis=0).tolist()), Gf.Vec3f(*pts.max(axis=0).tolist())]))
    return xf, curve


def define_capture_prims(stage: Usd.Stage, prims: CapturePrims | None) -> None:
    """The plate camera and the probe path under ``/World/Capture`` (nothing for None)."""
    if prims is None or (prims.plate is None and prims.probe_path is None):
        return
    UsdGeom.Scope.Define(stage, "/World/Capture")
    if prims.plate is not None:
        define_plate_camera(stage, PLATE_CAMERA_PATH, prims.plate)
    if prims.probe_path is not None:
        define_probe_path(stage, prims.probe_path)


def capture_prims(capture, probe_frames: Sequence[int], time_code: Callable[[float], float],
                  layer_path: str | Path) -> CapturePrims | None:
    """The capture's prims for a layer at ``layer_path``: the plate camera when the manifest has
    a ``plate``, the probe path when it has ``probe.poses``; None when neither.

    ``capture`` is a :class:`usdibl.capture.manifest.Capture` (plain data); ``time_code`` maps a
    capture frame number (float, may be fractional) to the layer's time code, the same function
    that places the dome's samples.
    """
    plate = getattr(capture, "plate", None)
    plate_spec = None
    if plate is not None:
        probe_t = plate.probe_frames(capture.fps)
        plate_spec = PlateCameraSpec(
            times=[time_code(float(f)) for f in probe_t], plate_frames=list(plate.frames),
            world_from_camera=plate.world_from_camera(), focal_length_mm=plate.focal_length_mm(),
            sensor_mm=plate.lens.sensor_mm, principal_point_offset_mm=plate.lens.principal_point_offset_mm,
            resolution=plate.resolution, clipping_range=plate.clipping_range,
            distortion_model=plate.lens.distortion_model, distortion=plate.lens.distortion,
            images=_plate_assets(plate.images, layer_path), pattern=_pattern(plate, layer_path),
            time_offset_frames=plate.time_offset_frames, fps=plate.fps)
    path_spec = None
    probe = capture.probe
    if probe.pose_frames:
        frames = list(probe_frames)
        radius_m = probe.mirrorball.radius_m if probe.mirrorball is not None else None
        path_spec = ProbePathSpec([time_code(float(f)) for f in frames], frames, probe.world_from_probe(frames),
                                  None if radius_m is None else radius_m / capture.meters_per_unit)
    if plate_spec is None and path_spec is None:
        return None
    return CapturePrims(plate_spec, path_spec)


def _plate_assets(images: Sequence[Path], layer_path: str | Path) -> list[str]:
    """Anchored relative asset paths of the plate frames; "" (no plate at that time) for a
    frame that does not exist, logged with a count (a layer must resolve every asset it names)."""
    out = [relative_asset_path(p, layer_path) if Path(p).is_file() else "" for p in images]
    missing = [Path(p).name for p, a in zip(images, out) if not a]
    if missing:
        log.warning("plate: %d of %d plate frames not found (%s%s); those time codes get no plate image",
                    len(missing), len(out), ", ".join(missing[:3]), ", ..." if len(missing) > 3 else "")
    return out


def _pattern(plate, layer_path: str | Path) -> str:
    """The plate's frame pattern relative to the layer (as a compositor's read node wants it)."""
    if not plate.pattern or not plate.images or not isinstance(plate.pattern, str):
        return ""
    folder = relative_asset_path(plate.images[0], layer_path).rsplit("/", 1)
    name = plate.pattern.replace("\\", "/").rsplit("/", 1)[-1]
    return f"{folder[0]}/{name}" if len(folder) == 2 else name
