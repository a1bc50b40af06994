"""Far-field routing (issue 12 part 2): a light fitted to parallel rays that leave through an
opening (the sun seen through a window) is a far source and goes to the far field; a local
lamp on the ceiling is not. Geometry: a 4 x 3 x 4 m box with a window cut in wall_xpos."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from usdibl.spatial.geom.meshes import FACE_DIRS, room_face_mesh
from usdibl.spatial.geom.openings import with_openings
from usdibl.spatial.geometry import SceneGeometry
from usdibl.spatial.light import AreaLight
from usdibl.spatial.reprojection.atlas import build_atlas
from usdibl.spatial.reprojection.caster import HIT_LIGHT, Caster
from usdibl.spatial.reprojection.openings import far_source_lights

LO, HI = np.array([-2.0, 0.0, -2.0]), np.array([2.0, 3.0, 2.0])


def _rect(centre, x_axis, normal, size):
    """A rect light emitting along ``normal`` (its local -Z)."""
    z = -np.asarray(normal, float)
    x = np.asarray(x_axis, float)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, np.cross(z, x), z, centre
    return AreaLight("rect", m, size, size, radiance=np.array([1e4, 1e4, 1e4], np.float32))


def test_sun_fitted_as_a_light_goes_to_the_far_field_the_lamp_stays():
    meshes = tuple(room_face_mesh(LO, HI, np.eye(3), f, [], {}) for f in FACE_DIRS)
    geom = with_openings(SceneGeometry(meshes, room_min=LO, room_max=HI), {"wall_xpos": [(0.2, 0.8, 0.25, 0.75)]})
    assert [o["mesh"] for o in geom.openings] == ["wall_xpos"]
    atlases = [build_atlas(m, 0.1) for m in geom.meshes]
    sun = _rect((1.9, 1.6, 0.0), (0.0, 0.0, -1.0), (-1.0, 0.0, 0.0), 1.2)  # in front of the window
    lamp = _rect((0.0, 2.95, 0.0), (1.0, 0.0, 0.0), (0.0, -1.0, 0.0), 0.4)  # on the ceiling
    rng = np.random.default_rng(2)
    g = np.linspace(-0.3, 0.3, 3)
    probes = np.array([(x, 1.5 + y, z) for x in g for y in g for z in g])
    to_sun = np.array([1.0, 0.1, 0.0]) / np.linalg.norm([1.0, 0.1, 0.0])
    o, d, f = [], [], []
    for k, p in enumerate(probes):
        o += [p] * 40
        d += list(to_sun + rng.normal(scale=0.002, size=(20, 3)))
        d += list((np.array([0.0, 2.95, 0.0]) + rng.uniform(-0.15, 0.15, size=(20, 3)) * [1, 0, 1]) - p)
        f += [k] * 40
    d = np.asarray(d) / np.linalg.norm(d, axis=1, keepdims=True)
    samples = SimpleNamespace(origins=np.asarray(o), dirs=d, frame=np.asarray(f))
    hits = Caster(atlases, [sun, lamp]).cast(samples.origins, d)
    assert (hits.kind == HIT_LIGHT).sum() > 0.9 * len(d)  # both lights catch their rays
    far = far_source_lights([sun, lamp], atlases, samples, hits)
    assert [x["index"] for x in far] == [0], far
    assert far[0]["escape_share"] > 0.95 and far[0]["footprint"] < 1.5
