"""A room whose practical lights change during a take: the time-varying truth of issue 15 part 2.

Two captures of the same set in the same world frame (world +Y up, metres):

- ``spatial/``: the static spatial capture as :func:`usdibl_samples.captures.spatial` makes it
  (lat-long panoramas on a grid, every light at its base radiance);
- ``temporal/``: a probe video during the shot (lat-long frames, a fixed probe or the moving
  path of :func:`usdibl_samples.captures.temporal_poses`, poses in the manifest) during which
  ``key`` switches off and on, ``strip`` follows a dimmer ramp, ``lamp`` changes colour and
  ``accent`` stays as it was.

``temporal/truth.json`` gains ``light_tracks``: per light and per frame the intensity scale
(luminance of the frame's radiance over the base radiance's) and the colour ratio (RGB ratio
over the scale, so its Rec.709 luminance weighted by the base radiance is 1).

Two truths (``truth=``):

- ``"interreflecting"`` (the take of issue 15 part 3): the same geometry as a reflectance scene.
  Every surface is a Lambertian UsdPreviewSurface whose ``diffuseColor`` is the emissive room's
  texture times :data:`ALBEDO_PER_NIT` (clamped to :data:`MAX_ALBEDO`), lit by the four
  RectLights and by the far field through the window (a DomeLight behind a PortalLight). Light
  transport is linear, so the scene is rendered by ``usdibl_hydra``'s path tracer once per
  *basis*: each light alone at its base radiance and the far field alone (``basis/<name>.usda``,
  over ``truth.usda``); each probe-video frame is the combination
  ``sum_lights basis * scale * colour + far_field_scale * basis_far_field`` with the frame's
  states, so every frame holds the interreflection a renderer computes for its lights. The
  spatial panoramas are path traced from ``truth.usda`` at the base state. During the take the
  sky behind the window dims (a cloud over the sun: :func:`far_field_track`), recorded as
  ``far_field_track`` in ``temporal/truth.json``. ``truth.usda`` is the reflectance scene (its
  lights and far field at their base); ``truth.json`` gains ``basis`` (name -> layer) and
  ``interreflection`` (the render settings). A switched-off light shows the ceiling behind it
  (a UsdLux light is not geometry), lit by the others.
- ``"emissive"`` (the default, issue 15 part 2's truth; the tracker's tests use it): the
  analytic room of :mod:`usdibl_samples.room` (exact, cheap: seconds). Its surfaces are emissive
  textures that do not respond to the lights (no interreflection, no direct light), so it tests
  the tracking of the lights themselves. A switched-off light is a black panel (radiance 0), as
  a real fitting is, not the transparent light of :func:`usdibl_samples.room.set_light`.
  ``truth.usda`` carries the base state; the per-frame truth is in ``truth.json``. The far field
  is constant.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import os
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from .captures import _STREAM_SENSOR, PROBE_PATTERN, _probe_capture, _rng, _write_image, frame_path, \
    spatial_positions, temporal_poses
from .imageio import read_exr, write_exr
from .lit_room import latlong_dirs
from .render import Sensor, pose
from .room import LIGHT_OFFSET_M, AreaLight, Room, default_room
from .truth import TEXTURE_DIR, write_json

__all__ = ["video_room", "light_states", "far_field_track", "frame_weights", "lit_room_video", "REC709_LUMA",
           "LIGHT_ROLES", "FIXED_PROBE", "FAR_FIELD", "FAR_FIELD_SUPERSAMPLE", "LIGHT_SUPERSAMPLE", "TRUTHS",
           "ALBEDO_PER_NIT", "MAX_ALBEDO", "PT_SPP",
           "PT_MAX_DEPTH", "CLOUD_END", "TakeVariant", "take_variant", "BASE_TAKE"]

log = logging.getLogger(__name__)

#: Rec.709 luminance weights (the intensity scale is a luminance ratio).
REC709_LUMA = np.array([0.2126, 0.7152, 0.0722])
#: What each light does during the take.
LIGHT_ROLES = {"key": "switch", "strip": "dimmer", "lamp": "colour", "accent": "constant"}
#: The fixed probe position (m): mid-room at head height, clear of the furniture.
FIXED_PROBE = (0.0, 1.4, 0.0)
#: The dimmer ramp's end value (of the base intensity) and the colour change's target colour
#: (a cool white from the lamp's warm base; normalised to the base's luminance per frame).
DIMMER_END = 0.25
COLOUR_TARGET = (0.7, 1.0, 1.45)
#: The extra ceiling lights (name, centre x, z as fractions of the room size, width, height,
#: base radiance in nits): away from "key" and "strip" and from the window.
#: 0.6 m panels: at 2.2-2.6 m from the probe they cover 4-6 pixels of a 128-pixel lat-long.
_EXTRA_LIGHTS = (("lamp", 0.2, -0.2, 0.6, 0.6, (900.0, 700.0, 450.0)),
                 ("accent", -0.25, 0.25, 0.6, 0.6, (600.0, 620.0, 640.0)))
#: The truths :func:`lit_room_video` can write (see the module docstring).
TRUTHS = ("emissive", "interreflecting")
#: The far field's basis name (beside the lights') and its per-frame track's name in truth.json.
FAR_FIELD = "far_field"
#: The far field's scale at the end of the take: a cloud over the sun dims the sky behind the
#: window to this share between the half and three quarters of the take, held after.
CLOUD_END = 0.4
#: Albedo per nit of the emissive room's textures (0.05-1.6 nits): albedos 0.02-0.72, the range
#: of painted walls and furniture; clamped to MAX_ALBEDO (no real diffuse surface reflects more).
ALBEDO_PER_NIT = 0.45
MAX_ALBEDO = 0.9
#: Paths per panorama pixel (split over the sub-pixel directions) and bounces of the
#: interreflecting truth: with albedos <= 0.72 and Russian roulette, paths beyond 8 bounces carry
#: < 0.5 %; the per-pixel Monte Carlo noise at 16 paths is measured in docs/reflectance.md.
PT_SPP = 16
PT_MAX_DEPTH = 8
#: Sub-pixel rays per axis of the take's far-field basis (the sky seen through the window), one
#: path each: a real camera integrates its pixels, and 2 x 2 point samples of the 1024-px sky (a
#: sun under a 64-px frame's 5.6-degree pixel) alias. On the moving takes (seeds 1, 4, 6, 7 of
#: take_variant, 64 x 32 frames, the true window) the window's sky per frame against a 24 x 24
#: integration: 2 x 2 up to 28 % off, 4 x 4 25 %, 6 x 6 12 %, 8 x 8 7.6 % (a fixed probe repeats
#: the same points every frame, so its changes were exact; a moving probe's were not).
FAR_FIELD_SUPERSAMPLE = 8
#: Sub-pixel rays per axis (one path each) of the take's light bases: the tracker reads a light
#: small in the frame from the pixels it partly covers, their coverage integrated over the pixel
#: (8 x 8 sub-rays), which 2 x 2 point samples do not match. Seed 6 of take_variant (moving):
#: the accent's track 0.162 off at 2 x 2, 0.038 at 4 x 4 (the strip 0.077 -> 0.043); cost 2x.
LIGHT_SUPERSAMPLE = 4
_X = np.array([1.0, 0.0, 0.0])
_Z = np.array([0.0, 0.0, 1.0])


@dataclasses.dataclass(frozen=True)
class TakeVariant:
    """What varies from take to take (:func:`take_variant`): the room's size, which light does
    what, how far the dimmer goes, the colour the colour change reaches, the far field's change,
    the probe (fixed where, or moving) and the frame count."""

    seed: int = 0
    size: tuple[float, float, float] = (6.0, 3.0, 5.0)
    roles: tuple[tuple[str, str], ...] = tuple(LIGHT_ROLES.items())
    dimmer_end: float = DIMMER_END
    colour_target: tuple[float, float, float] = COLOUR_TARGET
    cloud_end: float = CLOUD_END
    moving: bool = False
    probe: tuple[float, float, float] = FIXED_PROBE
    frames: int = 4

    def role_map(self) -> dict[str, str]:
        """Light name -> role."""
        return dict(self.roles)

    def record(self) -> dict[str, Any]:
        """JSON-able record (``truth.json`` ``variant``)."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}


#: The take of the tests and the demo (seed 0 of :func:`take_variant`).
BASE_TAKE = TakeVariant()
#: The family's ranges (what real takes vary; the base take's value inside each): room size
#: (m) per axis, the dimmer's end, the far field's end scale (a cloud dims, the sun comes out),
#: the fixed probe's offset from the centre (m, horizontal; the capture grid spans +-0.5 m), the
#: frame counts, the colour change's targets (cool from warm, warm from cool, a green-tinted
#: gel) and the share of moving-probe takes.
FAMILY_SIZE = ((5.0, 7.0), (2.7, 3.3), (4.2, 5.8))
FAMILY_DIMMER_END = (0.1, 0.6)
FAMILY_CLOUD_END = ((0.3, 0.7), (1.3, 1.6))
FAMILY_PROBE_OFFSET_M = 0.4
FAMILY_FRAMES = (4, 5, 6)
FAMILY_COLOURS = (COLOUR_TARGET, (1.4, 1.0, 0.65), (0.85, 1.2, 0.8))
FAMILY_MOVING_SHARE = 1.0 / 3.0


def take_variant(seed: int) -> TakeVariant:
    """The take of family seed ``seed``: seed 0 is :data:`BASE_TAKE`; other seeds draw the room
    size, a permutation of the four roles over the lights, the dimmer's end, the colour target,
    the far field's change (dimming or brightening), a fixed probe position or the moving path,
    and the frame count from the ``FAMILY_*`` ranges (deterministic per seed)."""
    if int(seed) == 0:
        return BASE_TAKE
    rng = np.random.default_rng([int(seed), 15])
    size = tuple(round(float(rng.uniform(a, b)), 2) for a, b in FAMILY_SIZE)
    names = list(LIGHT_ROLES)
    roles = tuple(zip(names, (LIGHT_ROLES[n] for n in rng.permutation(names))))
    lo, hi = FAMILY_CLOUD_END[int(rng.integers(len(FAMILY_CLOUD_END)))]
    off = rng.uniform(-FAMILY_PROBE_OFFSET_M, FAMILY_PROBE_OFFSET_M, 2)
    return TakeVariant(seed=int(seed), size=size, roles=roles,
                       dimmer_end=round(float(rng.uniform(*FAMILY_DIMMER_END)), 3),
                       colour_target=FAMILY_COLOURS[int(rng.integers(len(FAMILY_COLOURS)))],
                       cloud_end=round(float(rng.uniform(lo, hi)), 3), moving=bool(rng.random() < FAMILY_MOVING_SHARE),
                       probe=(round(float(off[0]), 2), round(float(rng.uniform(1.2, 1.6)), 2), round(float(off[1]), 2)),
                       frames=int(FAMILY_FRAMES[int(rng.integers(len(FAMILY_FRAMES)))]))


def video_room(texels_per_m: float = 32.0, size: Sequence[float] = (6.0, 3.0, 5.0)) -> Room:
    """The default room with two more ceiling lights: key, strip, lamp and accent."""
    room = default_room(size=size, texels_per_m=texels_per_m)
    sx, sy, sz = (float(a) for a in size)
    extra = [AreaLight(n, [fx * sx, sy - LIGHT_OFFSET_M, fz * sz], _X, -_Z, w, h, rad)
             for n, fx, fz, w, h, rad in _EXTRA_LIGHTS]
    return dataclasses.replace(room, lights=room.lights + tuple(extra))


def _colour_ratio(base: NDArray[np.float64], target: NDArray[np.float64]) -> NDArray[np.float64]:
    """Per-channel ratio ``target`` scaled so the base radiance's luminance is unchanged."""
    c = np.asarray(target, np.float64)
    return c * float(REC709_LUMA @ base) / float(REC709_LUMA @ (base * c))


def light_states(room: Room, frames: int, variant: TakeVariant = BASE_TAKE) -> dict[str, dict[str, NDArray[np.float64]]]:
    """Per light: ``scale`` (F,) and ``colour`` (F, 3) of each frame of the take.

    The roles, the dimmer's end and the colour target are ``variant``'s (default the base take:
    :data:`LIGHT_ROLES`, :data:`DIMMER_END`, :data:`COLOUR_TARGET`).

    key: off over the middle third of the frames; strip: 1 for the first quarter, a linear ramp
    to :data:`DIMMER_END` by the third quarter, held; lamp: its colour moves linearly from the
    base (ratio 1) to :data:`COLOUR_TARGET` between the first and last third (luminance kept);
    accent: constant. The radiance of frame k is ``base * scale[k] * colour[k]``.
    """
    k = np.arange(frames, dtype=np.float64)
    n = max(frames - 1, 1)
    out: dict[str, dict[str, NDArray[np.float64]]] = {}
    for light in room.lights:
        scale = np.ones(frames)
        colour = np.ones((frames, 3))
        role = variant.role_map().get(light.name, "constant")
        if role == "switch":
            scale[(k >= frames / 3) & (k < 2 * frames / 3)] = 0.0
        elif role == "dimmer":
            p = np.clip((k / n - 0.25) / 0.5, 0.0, 1.0)
            scale = 1.0 + (float(variant.dimmer_end) - 1.0) * p
        elif role == "colour":
            p = np.clip((k / n - 1 / 3) * 3.0, 0.0, 1.0)
            base = np.asarray(light.radiance, np.float64)
            target = _colour_ratio(base, np.asarray(variant.colour_target, np.float64))
            colour = np.stack([_colour_ratio(base, 1.0 + (target - 1.0) * q) for q in p])
        out[light.name] = {"scale": scale, "colour": colour}
    return out


def far_field_track(frames: int, end: float = CLOUD_END) -> NDArray[np.float64]:
    """The far field's scale (F,) per frame: 1, then a cloud over the sun dims it linearly to
    ``end`` (:data:`CLOUD_END`; above 1: the sun comes out) between the half and three quarters
    of the take, held after."""
    k = np.arange(frames, dtype=np.float64)
    p = np.clip((k / max(frames - 1, 1) - 0.5) / 0.25, 0.0, 1.0)
    return 1.0 + (float(end) - 1.0) * p


def frame_weights(tracks: Mapping[str, Any]) -> dict[str, NDArray[np.float64]]:
    """Per basis (each light, :data:`FAR_FIELD`), the RGB weight (F, 3) of each frame.

    ``tracks`` is ``truth.json``'s content (``light_tracks``, optionally ``far_field_track``):
    a frame's radiance is ``sum_b weights[b][k] * basis_b`` (per channel).
    """
    lights = tracks["light_tracks"]["lights"]
    out = {name: np.asarray(rec["scale"], np.float64)[:, None] * np.asarray(rec["colour"], np.float64)
           for name, rec in lights.items()}
    n = len(tracks["light_tracks"]["frames"])
    ff = tracks.get("far_field_track", {}).get("scale", [1.0] * n)
    out[FAR_FIELD] = np.repeat(np.asarray(ff, np.float64)[:, None], 3, axis=1)
    return out


def _to_reflectance_scene(out: Path, room: Room) -> Path:
    """Turn ``out/truth.usda`` (emissive surfaces) into the reflectance scene, in place: each
    material's texture becomes its albedo (``textures/<surface>_albedo.exr``), connected to
    ``diffuseColor``; ``emissiveColor`` black."""
    from pxr import Gf, Sdf, Usd, UsdShade

    path = out / "truth.usda"
    stage = Usd.Stage.Open(os.fspath(path))
    for srf in room.surfaces:
        albedo = np.clip(np.asarray(srf.texture, np.float64) * ALBEDO_PER_NIT, 0.0, MAX_ALBEDO)
        write_exr(out / TEXTURE_DIR / f"{srf.name}_albedo.exr", albedo.astype(np.float32))
        mat = Sdf.Path("/Room/Materials").AppendChild(srf.name)
        tex = UsdShade.Shader(stage.GetPrimAtPath(mat.AppendChild("Radiance")))
        tex.GetInput("file").Set(Sdf.AssetPath(f"./{TEXTURE_DIR}/{srf.name}_albedo.exr"))
        pbr = UsdShade.Shader(stage.GetPrimAtPath(mat.AppendChild("PreviewSurface")))
        em = pbr.GetInput("emissiveColor")
        em.DisconnectSource()
        em.Set(Gf.Vec3f(0.0, 0.0, 0.0))
        pbr.GetInput("diffuseColor").ConnectToSource(tex.ConnectableAPI(), "rgb")
    stage.GetRootLayer().Save()
    return path


def _basis_layers(out: Path, names: Sequence[str]) -> dict[str, Path]:
    """``out/basis/<name>.usda`` over ``truth.usda``: each light alone, and the far field alone."""
    from pxr import Sdf, Usd, UsdGeom

    scene = Usd.Stage.Open(os.fspath(out / "truth.usda"))
    emitters = {p.GetName(): p.GetPath() for p in scene.GetPrimAtPath("/Room/Lights").GetChildren()
                if p.GetTypeName() in ("RectLight", "DomeLight_1", "DomeLight")}
    ff_name = next(n for n, p in emitters.items() if n not in names)
    (out / "basis").mkdir(parents=True, exist_ok=True)
    layers = {}
    for basis in (*names, FAR_FIELD):
        keep = ff_name if basis == FAR_FIELD else basis
        path = out / "basis" / f"{basis}.usda"
        if path.exists():
            path.unlink()
        layer = Sdf.Layer.CreateNew(os.fspath(path))
        layer.subLayerPaths.append("../truth.usda")
        stage = Usd.Stage.Open(layer)
        UsdGeom.SetStageUpAxis(stage, UsdGeom.GetStageUpAxis(scene))
        UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.GetStageMetersPerUnit(scene))
        for n, p in emitters.items():
            if n != keep:
                stage.OverridePrim(p).SetActive(False)
        layer.Save()
        layers[basis] = path
    return layers


def _path_traced(stage: Path, world_from_probe: NDArray, res: int, supersample: int, spp: int, seed: int,
                 threads: int | None) -> NDArray[np.float64]:
    """A (res/2, res) lat-long panorama of ``stage`` seen from a probe pose (usdibl_hydra)."""
    from usdibl_hydra import radiance_along

    dirs = latlong_dirs(res, supersample)
    h, w, k, _ = dirs.shape
    d = dirs.reshape(-1, 3) @ np.asarray(world_from_probe, np.float64)[:3, :3].T
    o = np.broadcast_to(np.asarray(world_from_probe, np.float64)[:3, 3], d.shape)
    rad = radiance_along(os.fspath(stage), o, d, spp=max(1, int(spp) // k), seed=int(seed),
                         max_depth=PT_MAX_DEPTH, threads=threads)
    return rad.reshape(h, w, k, 3).mean(axis=2)


def _rewrite_frames(capture: Path, images: Sequence[NDArray], first_frame: int, sensor: Sensor | None,
                    seed: int) -> None:
    for i, img in enumerate(images):
        f = first_frame + i
        _write_image(capture.parent, frame_path(PROBE_PATTERN, f), img.astype(np.float32), sensor or Sensor(),
                     _rng(seed, _STREAM_SENSOR, f), False)


def _interreflecting(spatial: Path | None, temporal: Path, room: Room, s_poses: Sequence[NDArray],
                     t_poses: Sequence[NDArray], truth: dict[str, Any], *, res: int, spatial_res: int,
                     supersample: int, spp: int, first_frame: int, sensor: Sensor | None, seed: int,
                     threads: int | None) -> dict[str, Any]:
    """Path trace the captures of the interreflecting truth over the ones ``_probe_capture`` wrote."""
    t0 = time.perf_counter()
    names = [l.name for l in room.lights]
    if spatial is not None:
        scene = _to_reflectance_scene(spatial.parent, room)
        _rewrite_frames(spatial, [_path_traced(scene, m, spatial_res, supersample, spp, seed * 1000 + i, threads)
                                  for i, m in enumerate(s_poses)], first_frame, sensor, seed)
    t1 = time.perf_counter()
    _to_reflectance_scene(temporal.parent, room)
    basis = _basis_layers(temporal.parent, names)
    weights = frame_weights(truth)
    cache: dict[bytes, dict[str, NDArray]] = {}
    frames = []
    for k, m in enumerate(t_poses):
        key = np.asarray(m, np.float64).tobytes()
        if key not in cache:
            cache[key] = {b: _path_traced(p, m, res, max(supersample, FAR_FIELD_SUPERSAMPLE if b == FAR_FIELD
                                                         else LIGHT_SUPERSAMPLE), spp,
                                          seed * 1000 + 500 + 7 * len(cache) + j, threads)
                          for j, (b, p) in enumerate(basis.items())}
        frames.append(sum(weights[b][k] * img for b, img in cache[key].items()))
    _rewrite_frames(temporal, frames, first_frame, sensor, seed)
    log.info("lit room video (interreflecting): spatial %.1f s, %d basis renders %.1f s",
             t1 - t0, len(cache) * len(basis), time.perf_counter() - t1)
    return {"basis": {b: os.path.relpath(p, temporal.parent) for b, p in basis.items()},
            "interreflection": {"renderer": "usdibl_hydra radiance_along", "spp": int(spp),
                                "supersample": int(supersample), "max_depth": PT_MAX_DEPTH,
                                "far_field_supersample": max(int(supersample), FAR_FIELD_SUPERSAMPLE),
                                "light_supersample": max(int(supersample), LIGHT_SUPERSAMPLE),
                                "albedo_per_nit": ALBEDO_PER_NIT, "max_albedo": MAX_ALBEDO,
                                "basis_renders": len(cache) * len(basis),
                                "definition": "frame = sum_b basis_b * weight_b (frame_weights)"}}


def _frame_room(room: Room, states: Mapping[str, Mapping[str, NDArray]], k: int) -> Room:
    lights = tuple(dataclasses.replace(l, radiance=np.asarray(l.radiance, np.float64) * states[l.name]["scale"][k]
                                       * states[l.name]["colour"][k]) for l in room.lights)
    return dataclasses.replace(room, lights=lights)


def _track_record(room: Room, states: Mapping[str, Mapping[str, NDArray]], frames: Sequence[int],
                  roles: Mapping[str, str]) -> dict[str, Any]:
    return {"frames": [int(f) for f in frames],
            "definition": "radiance(frame) = base_radiance * scale * colour; scale = Rec.709 luminance ratio",
            "lights": {l.name: {"role": roles.get(l.name, "constant"),
                                "base_radiance": [float(c) for c in l.radiance],
                                "scale": [float(s) for s in states[l.name]["scale"]],
                                "colour": [[float(c) for c in row] for row in states[l.name]["colour"]]}
                       for l in room.lights}}


def lit_room_video(out_dir: str | os.PathLike, *, frames: int = 32, res: int = 128, spatial_res: int = 128,
                   grid: Sequence[int] = (2, 2, 2), extent_m: float = 1.0, moving: bool = False,
                   supersample: int = 2, first_frame: int = 1001, fps: float = 24.0, seed: int = 0,
                   texels_per_m: float = 32.0, spatial: bool = True, sensor: Sensor | None = None,
                   projection: str = "latlong", truth: str = "emissive", spp: int = PT_SPP,
                   threads: int | None = None, variant: TakeVariant = BASE_TAKE) -> tuple[Path | None, Path]:
    """Write ``spatial/`` and ``temporal/`` into ``out_dir``; returns both manifests.

    Parameters
    ----------
    frames, res : int
        Probe video length and lat-long width (height res / 2).
    spatial_res, grid, extent_m : int, (3,), float
        The static capture's lat-long width and grid (see
        :func:`usdibl_samples.captures.spatial_positions`, centred at y = 1.5 m).
    moving : bool
        False: the probe stays at :data:`FIXED_PROBE`; True: the arc-and-yaw path of
        :func:`usdibl_samples.captures.temporal_poses` (poses in the manifest).
    supersample : int
        Sub-pixel samples per axis of both captures (the take's bases: :data:`LIGHT_SUPERSAMPLE`).
    spatial : bool
        False: the temporal capture only (the first manifest is then None).
    sensor : Sensor, optional
        Noise and clipping of both captures' images (seeded by ``seed``); None: exact radiance.
    projection : {"latlong", "mirrorball"}
        The probe video's frames (the spatial capture is always lat-long): a mirror-ball video is
        ``res`` x ``res``, orthographic, reflectance 0.6.
    truth : {"emissive", "interreflecting"}
        The radiance (module docstring): the analytic emissive room, or the reflectance scene
        path traced by usdibl_hydra per basis (lat-long only; the far field dims during the
        take). Its cost: one render per spatial position, and per distinct probe pose one per
        light and one for the far field.
    spp, threads : int, int or None
        The interreflecting truth's paths per pixel and render threads.
    variant : TakeVariant
        The family's take (:func:`take_variant`): room size, roles, dimmer end, colour target, the
        far field's end scale, the fixed probe (the moving path's centre); ``frames`` and ``moving``
        stay arguments (pass ``variant.frames``, ``variant.moving``); in both ``truth.json``.

    Raises
    ------
    ValueError
        An unknown ``truth``, or the interreflecting truth with mirror-ball frames.
    """
    if truth not in TRUTHS:
        raise ValueError(f"truth must be one of {TRUTHS}, got {truth!r}")
    if truth == "interreflecting" and projection != "latlong":
        raise ValueError(f"the interreflecting truth renders lat-long frames only, got projection {projection!r}")
    out, room, roles = Path(out_dir), video_room(texels_per_m, size=variant.size), variant.role_map()
    common = dict(projection="latlong", supersample=supersample, distance_over_radius=None, reflectance=0.6,
                  radius_m=0.05, fps=fps, sensor=sensor, tracking_noise=(0.0, 0.0), seed=seed,
                  write_clean=False, progress=False)
    s_poses = [pose(np.eye(3), p) for p in spatial_positions(grid, extent_m, (0.0, 1.5, 0.0))]
    spatial = None if not spatial else _probe_capture(out / "spatial", name="lit_room_video_spatial", kind="spatial",
                             rooms=[room] * len(s_poses), poses=s_poses, first_frame=first_frame,
                             res=spatial_res, parameters={"grid": list(grid), "extent_m": extent_m,
                                                          "texels_per_m": texels_per_m}, **common)
    states = light_states(room, frames, variant)
    t_poses = (temporal_poses(frames, path_centre=variant.probe) if moving
               else [pose(np.eye(3), variant.probe)] * frames)
    rooms = [_frame_room(room, states, k) for k in range(frames)]
    temporal = _probe_capture(out / "temporal", name="lit_room_video_temporal", kind="temporal", rooms=rooms,
                              poses=t_poses, first_frame=first_frame, res=res, **{**common, "projection": projection},
                              parameters={"moving": moving, "light_roles": roles, "texels_per_m": texels_per_m})
    truth_path = out / "temporal" / "truth.json"
    record = json.loads(truth_path.read_text(encoding="utf-8"))
    record["light_tracks"] = _track_record(room, states, [first_frame + k for k in range(frames)], roles)
    record["truth"] = truth
    record["variant"] = variant.record()
    if truth == "interreflecting":
        record["far_field_track"] = {"frames": record["light_tracks"]["frames"], "role": "cloud over the sun",
                                     "definition": "far-field radiance(frame) = base * scale",
                                     "scale": [float(v) for v in far_field_track(frames, variant.cloud_end)]}
        record.update(_interreflecting(spatial, temporal, room, s_poses, t_poses, record, res=res,
                                       spatial_res=spatial_res, supersample=supersample, spp=spp,
                                       first_frame=first_frame, sensor=sensor, seed=seed, threads=threads))
    if spatial is not None:
        _stamp_spatial_truth(spatial.parent / "truth.json", record)
    write_json(truth_path, record)
    return spatial, temporal


def _stamp_spatial_truth(path: Path, record: Mapping[str, Any]) -> None:
    """The spatial capture's truth.json gains the take's truth kind, variant and render settings."""
    srec = json.loads(path.read_text(encoding="utf-8"))
    srec.update({k: record[k] for k in ("truth", "variant", "interreflection") if k in record})
    write_json(path, srec)
