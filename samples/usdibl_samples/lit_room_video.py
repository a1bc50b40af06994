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

The radiance is the analytic room of :mod:`usdibl_samples.room` (exact, cheap: seconds): its
surfaces are emissive textures that do not respond to the lights (no interreflection, no direct
light either), so this truth tests the tracking of the lights themselves, not the walls they
light. A switched-off light is a black panel (radiance 0), as a real fitting is, not the
transparent light of :func:`usdibl_samples.room.set_light`. ``truth.usda`` carries the base
state; the per-frame truth is in ``truth.json``.
"""
from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from .captures import _probe_capture, spatial_positions, temporal_poses
from .render import Sensor, pose
from .room import LIGHT_OFFSET_M, AreaLight, Room, default_room
from .truth import write_json

__all__ = ["video_room", "light_states", "lit_room_video", "REC709_LUMA", "LIGHT_ROLES", "FIXED_PROBE"]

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
_X = np.array([1.0, 0.0, 0.0])
_Z = np.array([0.0, 0.0, 1.0])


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


def light_states(room: Room, frames: int) -> dict[str, dict[str, NDArray[np.float64]]]:
    """Per light: ``scale`` (F,) and ``colour`` (F, 3) of each frame of the take.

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
        role = LIGHT_ROLES.get(light.name, "constant")
        if role == "switch":
            scale[(k >= frames / 3) & (k < 2 * frames / 3)] = 0.0
        elif role == "dimmer":
            p = np.clip((k / n - 0.25) / 0.5, 0.0, 1.0)
            scale = 1.0 + (DIMMER_END - 1.0) * p
        elif role == "colour":
            p = np.clip((k / n - 1 / 3) * 3.0, 0.0, 1.0)
            base = np.asarray(light.radiance, np.float64)
            target = _colour_ratio(base, COLOUR_TARGET)
            colour = np.stack([_colour_ratio(base, 1.0 + (target - 1.0) * q) for q in p])
        out[light.name] = {"scale": scale, "colour": colour}
    return out


def _frame_room(room: Room, states: Mapping[str, Mapping[str, NDArray]], k: int) -> Room:
    lights = tuple(dataclasses.replace(l, radiance=np.asarray(l.radiance, np.float64) * states[l.name]["scale"][k]
                                       * states[l.name]["colour"][k]) for l in room.lights)
    return dataclasses.replace(room, lights=lights)


def _track_record(room: Room, states: Mapping[str, Mapping[str, NDArray]], frames: Sequence[int]) -> dict[str, Any]:
    return {"frames": [int(f) for f in frames],
            "definition": "radiance(frame) = base_radiance * scale * colour; scale = Rec.709 luminance ratio",
            "lights": {l.name: {"role": LIGHT_ROLES.get(l.name, "constant"),
                                "base_radiance": [float(c) for c in l.radiance],
                                "scale": [float(s) for s in states[l.name]["scale"]],
                                "colour": [[float(c) for c in row] for row in states[l.name]["colour"]]}
                       for l in room.lights}}


def lit_room_video(out_dir: str | os.PathLike, *, frames: int = 32, res: int = 128, spatial_res: int = 128,
                   grid: Sequence[int] = (2, 2, 2), extent_m: float = 1.0, moving: bool = False,
                   supersample: int = 2, first_frame: int = 1001, fps: float = 24.0, seed: int = 0,
                   texels_per_m: float = 32.0, spatial: bool = True, sensor: Sensor | None = None,
                   projection: str = "latlong") -> tuple[Path | None, Path]:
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
        Sub-pixel samples per axis of both captures.
    spatial : bool
        False: the temporal capture only (the first manifest is then None).
    sensor : Sensor, optional
        Noise and clipping of both captures' images (seeded by ``seed``); None: exact radiance.
    projection : {"latlong", "mirrorball"}
        The probe video's frames (the spatial capture is always lat-long): a mirror-ball video is
        ``res`` x ``res``, orthographic, reflectance 0.6.
    """
    out = Path(out_dir)
    room = video_room(texels_per_m)
    common = dict(projection="latlong", supersample=supersample, distance_over_radius=None, reflectance=0.6,
                  radius_m=0.05, fps=fps, sensor=sensor, tracking_noise=(0.0, 0.0), seed=seed,
                  write_clean=False, progress=False)
    s_poses = [pose(np.eye(3), p) for p in spatial_positions(grid, extent_m, (0.0, 1.5, 0.0))]
    spatial = None if not spatial else _probe_capture(out / "spatial", name="lit_room_video_spatial", kind="spatial",
                             rooms=[room] * len(s_poses), poses=s_poses, first_frame=first_frame,
                             res=spatial_res, parameters={"grid": list(grid), "extent_m": extent_m,
                                                          "texels_per_m": texels_per_m}, **common)
    states = light_states(room, frames)
    t_poses = (temporal_poses(frames) if moving else [pose(np.eye(3), FIXED_PROBE)] * frames)
    rooms = [_frame_room(room, states, k) for k in range(frames)]
    temporal = _probe_capture(out / "temporal", name="lit_room_video_temporal", kind="temporal", rooms=rooms,
                              poses=t_poses, first_frame=first_frame, res=res, **{**common, "projection": projection},
                              parameters={"moving": moving, "light_roles": dict(LIGHT_ROLES),
                                          "texels_per_m": texels_per_m})
    truth_path = out / "temporal" / "truth.json"
    truth = json.loads(truth_path.read_text(encoding="utf-8"))
    truth["light_tracks"] = _track_record(room, states, [first_frame + k for k in range(frames)])
    write_json(truth_path, truth)
    return spatial, temporal
