"""Room faces placed by the extracted flush panels (usdibl.spatial.geom.emitter_faces)."""
import numpy as np
import pytest

from usdibl.spatial.geom.emitter_faces import (AGREE_M, WEAK_DENSITY_SHARE, face_density_share,
                                               faces_behind_emitters)
from usdibl.spatial.geom.meshes import ROOM_FACES, room_face_mesh
from usdibl.spatial.geom.model import SceneGeometry

# a 5.76 x 2.8 x 4.81 m room (the take family's seed 3) whose ceiling was fitted at 2.077 m
TRUE_CEILING = 2.8
LO = np.array([-2.88, 0.0, -2.405])
HI = np.array([2.88, 2.077, 2.405])
PANELS = np.array([[-1.14, 2.785, -0.58], [1.16, 2.806, -0.96], [0.97, 2.798, 0.87], [-1.44, 2.810, 1.20]])
DOWN = np.tile([0.0, -1.0, 0.0], (4, 1))


def _geometry(ceiling_support: int, hi=HI, unsupported=()):
    support = {"xmin": 270, "xmax": 268, "ymin": 1002, "ymax": ceiling_support, "zmin": 531, "zmax": 432}
    offsets = {"xmin": LO[0], "xmax": hi[0], "ymin": LO[1], "ymax": hi[1], "zmin": LO[2], "zmax": hi[2]}
    evidence = {s: {"tried": [{"offset": float(offsets[s]), "support": n}], "chosen": float(offsets[s])}
                for s, n in support.items() if s not in unsupported}
    meshes = tuple(room_face_mesh(LO, hi, np.eye(3), f, (), {"support_points": 1}) for f in ROOM_FACES)
    return SceneGeometry(meshes, np.eye(3), LO.copy(), np.array(hi, float),
                         stats={"room": {"face_evidence": evidence, "unsupported": list(unsupported)}})


def test_weak_ceiling_in_front_of_four_panels_moves_out_to_them():
    g, moves = faces_behind_emitters(_geometry(30), PANELS, DOWN, [True] * 4, ["a", "b", "c", "d"])
    assert len(moves) == 1 and moves[0]["face"] == "ceiling"
    assert moves[0]["density_share"] < WEAK_DENSITY_SHARE
    assert abs(g.room_max[1] - TRUE_CEILING) < 0.01          # median of the panels: 2.802
    assert g.room_max[1] == pytest.approx(np.median(PANELS[:, 1]), abs=1e-9)
    ceiling = g.mesh("ceiling")
    np.testing.assert_allclose(ceiling.points[:, 1], g.room_max[1], atol=1e-9)
    assert ceiling.stats["support_points"] == 1                # the mesh's own stats are kept
    # the walls reach the new ceiling; the floor and the other sides did not move
    assert g.mesh("wall_xpos").points[:, 1].max() == pytest.approx(g.room_max[1])
    np.testing.assert_array_equal(g.room_min, LO)
    assert g.stats["room"]["faces_from_emitters"] == moves


def test_a_sweep_placed_ceiling_without_a_plane_is_weak_and_moves_a_few_centimetres():
    hi = np.array([2.88, 2.784, 2.405])
    g, moves = faces_behind_emitters(_geometry(0, hi, unsupported=("ymax",)), PANELS, DOWN, [True] * 4)
    assert face_density_share(_geometry(0, hi, unsupported=("ymax",)).stats["room"], "ypos", LO, hi) == 0.0
    assert [m["face"] for m in moves] == ["ceiling"]
    assert g.room_max[1] == pytest.approx(np.median(PANELS[:, 1]))


@pytest.mark.parametrize("case", ["dense_ceiling", "one_panel", "disagree", "spheres", "tilted", "in_front"])
def test_faces_stay_without_agreeing_evidence(case):
    support, c, d, planar = 30, PANELS.copy(), DOWN.copy(), [True] * 4
    if case == "dense_ceiling":        # a ceiling with the walls' density is the room's surface
        support = 900
    elif case == "one_panel":
        c, d, planar = c[:1], d[:1], planar[:1]
    elif case == "disagree":           # no two within AGREE_M of their median
        c[:, 1] = [2.3, 2.3 + 3 * AGREE_M, 2.3 + 6 * AGREE_M, 2.3 + 9 * AGREE_M]
    elif case == "spheres":
        planar = [False] * 4
    elif case == "tilted":             # 30 degrees off the ceiling's inward normal
        d = np.tile([np.sin(np.radians(30)), -np.cos(np.radians(30)), 0.0], (4, 1))
    elif case == "in_front":           # hanging lamps below a (wrong) ceiling never pull it down
        c[:, 1] = 1.9
    geom = _geometry(support)
    g, moves = faces_behind_emitters(geom, c, d, planar)
    assert moves == [] and g is geom


def test_density_share_is_points_per_square_metre_against_the_room():
    geom = _geometry(30)
    ext = HI - LO
    areas = {"x": ext[1] * ext[2], "y": ext[0] * ext[2], "z": ext[0] * ext[1]}
    total = (270 + 268 + 1002 + 30 + 531 + 432) / (2 * sum(areas.values()))
    assert face_density_share(geom.stats["room"], "ypos", LO, HI) == pytest.approx(30 / areas["y"] / total)
    assert face_density_share(geom.stats["room"], "yneg", LO, HI) == pytest.approx(1002 / areas["y"] / total)


def test_no_room_or_no_lights_changes_nothing():
    g0 = SceneGeometry(())
    assert faces_behind_emitters(g0, PANELS, DOWN, [True] * 4) == (g0, [])
    g1 = _geometry(30)
    assert faces_behind_emitters(g1, np.zeros((0, 3)), np.zeros((0, 3)), []) == (g1, [])
