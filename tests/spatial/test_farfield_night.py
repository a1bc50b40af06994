"""The far field through a night window (eighth session): the dome holds the night, not the room.

An analytic room (the family's seed 3, its window onto the family's night) with a lit cabinet in
front of the window that the model lacks, probe pixels 2 x 2 supersampled (so the pixels at the
window's edges mix in the lit wall) and sensor-like read noise three times the night's mean. The
model is the true room box with the true window cut: every sample whose ray leaves through the
window in the model reaches the dome, also those that in truth end on the cabinet or, in part, on
the wall. The dome's mean luminance over the directions the room's centre sees through the window
must be the night's within ``MEAN_TOL``; without the linear rejection (:func:`distant_inliers`)
the cabinet's and the wall's light, 100 - 200 x the night, and the log rejection's dropping of the
negative noise alone make it about 20 times too bright.
"""
from __future__ import annotations

import copy

import numpy as np
import pytest

from usdibl.capture.colour import luminance_weights
from usdibl.probe.latlong import latlong_directions, latlong_solid_angles, latlong_to_world, world_to_latlong
from usdibl.spatial import farfield as ff
from usdibl_samples import room_family as rf
from usdibl_samples.room import HIT_WINDOW, sample_latlong

W = 128  #: probe lat-long width
DOME_W = 64  #: dome width (the stage: 256 at 512 px probes; the same 2 x 2 probe pixels per texel)
SEED = 3  #: a 4.5 x 3.5 x 4.7 m room, one 2.1 x 1.5 m window on wall_xpos (x = 2.23 m)
#: a 0.3 x 1.5 x 0.5 m lit cabinet about 1 m in front of the window (x 1.0 - 1.3 m, z 0.4 - 0.9 m),
#: absent from the model
CABINET = {"name": "box_0", "lo": [1.0, 0.0, 0.4], "hi": [1.3, 1.5, 0.9], "style": "table", "gain": 1.5}
NOISE_OVER_NIGHT = 3.0  #: read noise (std) over the night's mean luminance through the window
#: the dome's mean within this share of the night's (measured 0.95 - 1.21 x over noise seeds 0 - 4,
#: the noise's own scatter over ~100 directions; without the rule 19 - 21 x)
MEAN_TOL = 0.25
LEAK = 3.0  #: without the rule the dome is more than this many times the night


def _samples(spec, noise_seed):
    room = rf.build_room(spec, texels_per_m=16.0)
    model = rf.build_room({**spec, "boxes": []}, texels_per_m=16.0)
    d = latlong_directions(W, W // 2, np.float64).reshape(-1, 3)
    u, v = world_to_latlong(d)
    probes = rf.probe_positions(spec["probe"])
    sub = [latlong_to_world(u + du / W, v + dv / (W // 2)) for du in (-0.25, 0.25) for dv in (-0.25, 0.25)]
    o = np.repeat(probes, len(d), axis=0)
    pix = np.mean([room.radiance(o, np.tile(s.reshape(-1, 3), (len(probes), 1))) for s in sub], axis=0)
    dirs = np.tile(d, (len(probes), 1))
    esc = model.trace(o, dirs).kind == HIT_WINDOW
    return room, dirs[esc], pix[esc], np.repeat(np.arange(len(probes)), len(d))[esc]


def _night_mean(room, image, centre):
    d = latlong_directions(64, 32, np.float64).reshape(-1, 3)
    sa = np.broadcast_to(latlong_solid_angles(64, 32).reshape(32, -1), (32, 64)).reshape(-1)
    sel = room.trace(np.asarray(centre)[None], d).kind == HIT_WINDOW
    lw = luminance_weights()
    return [float(sa[sel] @ (sample_latlong(img, d[sel]) @ lw) / sa[sel].sum())
            for img in (room.far_field.image, image)]


@pytest.fixture(scope="module")
def night_room():
    spec = copy.deepcopy(rf.room_spec(SEED))
    spec["far_field"] = {"kind": "night", "panorama": "sunset", "scale": rf.NIGHT_SCALE}
    spec["boxes"] = [CABINET]
    return spec, _samples(spec, 0)


@pytest.mark.parametrize("noise_seed", [0, 4])
def test_the_dome_through_a_night_window_holds_the_night(night_room, noise_seed, monkeypatch):
    spec, (room, dirs, pix, frames) = night_room
    truth, _ = _night_mean(room, room.far_field.image, spec["probe"]["centre"])
    rng = np.random.default_rng(noise_seed)
    rad = pix + rng.normal(0.0, NOISE_OVER_NIGHT * truth, (len(pix), 1))
    dome = ff.far_field_dome(dirs, rad, width=DOME_W, openings=[{"normal_out": [1.0, 0.0, 0.0]}], frames=frames)
    _, got = _night_mean(room, dome.image, spec["probe"]["centre"])
    assert abs(got / truth - 1.0) < MEAN_TOL, (got, truth, dome.stats)
    assert dome.stats["rejected_not_distant"] > 0
    monkeypatch.setattr(ff, "DISTANT_REJECT", False)   # the log rejection alone: the room leaks in
    old = ff.far_field_dome(dirs, rad, width=DOME_W, openings=[{"normal_out": [1.0, 0.0, 0.0]}], frames=frames)
    _, bad = _night_mean(room, old.image, spec["probe"]["centre"])
    assert bad / truth > LEAK, (bad, truth)
