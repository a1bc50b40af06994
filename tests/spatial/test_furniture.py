"""The furniture step against known scenes: carving free space, walls kept out of furniture."""
import numpy as np

from usdibl.spatial.geom import furniture as F
from usdibl.spatial.geom.carving import SightRays, carved, fibonacci_dirs
from usdibl.spatial.geom.furniture import RoomFrame, furniture

ROOM_LO, ROOM_HI = np.array([-2.0, 0.0, -2.0]), np.array([2.0, 2.5, 2.0])
CAB_LO, CAB_HI = np.array([0.8, 0.0, -1.95]), np.array([1.6, 0.9, -1.35])   # a cabinet by wall zneg
TOL = 0.05


def _slab(o, d, lo, hi):
    """Entry and exit distances of rays o + t d through the box [lo, hi] (inf where missed)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (lo - o) / d, (hi - o) / d
    tn = np.nanmax(np.minimum(t0, t1), axis=1)
    tf = np.nanmin(np.maximum(t0, t1), axis=1)
    return np.where(tf >= np.maximum(tn, 0), tn, np.inf), tf


def _probe_rays():
    """Rays of a 3 x 3 x 3 probe grid (0.6 m apart) to the first true surface: the cabinet or the
    room's walls (their exact depth, as a perfect depth from focus would find it)."""
    g = np.array([-0.6, 0.0, 0.6])
    views = np.array([[x, 1.2 + y, z] for x in g for y in g for z in g])
    d = fibonacci_dirs(4096)
    o = np.repeat(views, len(d), axis=0)
    dd = np.tile(d, (len(views), 1))
    t_cab, _ = _slab(o, dd, CAB_LO, CAB_HI)
    _, t_room = _slab(o, dd, ROOM_LO, ROOM_HI)
    return views, SightRays(o, dd, np.minimum(t_cab, t_room)), t_cab


def test_carving_clips_a_hull_grown_towards_the_probes_to_the_object():
    views, rays, t_cab = _probe_rays()
    rng = np.random.default_rng(3)
    on_cab = np.flatnonzero(np.isfinite(t_cab))
    pick = rng.choice(on_cab, 600, replace=False)
    # the cabinet's points (depth from focus: scattered by half a tolerance along the ray) ...
    surface = rays.origins[pick] + (t_cab[pick] + rng.normal(0, 0.5 * TOL, 600))[:, None] * rays.dirs[pick]
    # ... and its spread towards the probes (60 - 90 % of the way), as the hulls of the family grew
    spread_rows = rng.choice(on_cab, 200, replace=False)
    spread = rays.origins[spread_rows] + (t_cab[spread_rows] * rng.uniform(0.6, 0.9, 200))[:, None] \
        * rays.dirs[spread_rows]
    pts = np.vstack([surface, spread])
    free = carved(pts, rays, voxel=0.05, tolerance=TOL)
    assert free[600:].mean() > 0.9          # the spread is space the other probes saw through
    assert free[:600].mean() < 0.05         # the cabinet's own points stay
    kept = pts[~free]
    # what is left spans the cabinet to within the carving margin (3 tolerances) and a cell
    clip = 3 * TOL + 0.05
    assert np.all(kept.min(axis=0) > CAB_LO - clip) and np.all(kept.max(axis=0) < CAB_HI + clip)
    # without carving the hull reached far towards the probes (the test can fail)
    assert np.any(pts.max(axis=0) > CAB_HI + 0.5) or np.any(pts.min(axis=0) < CAB_LO - 0.5)


def test_carving_needs_rays_that_reach_beyond():
    """A point no ray passes through, or one where the rays end, is not carved."""
    rays = SightRays(np.zeros((3, 3)), np.tile([1.0, 0.0, 0.0], (3, 1)), np.array([2.0, 2.0, np.nan]))
    p = np.array([[1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [1.0, 1.0, 0.0]])   # through, at the end, aside
    assert carved(p, rays, voxel=0.1, tolerance=0.05).tolist() == [True, False, False]


def _box_surface(lo, hi, n, rng, faces):
    out = []
    for axis, side in faces:
        u = rng.uniform(lo, hi, (n, 3))
        u[:, axis] = (hi if side else lo)[axis]
        out.append(u)
    return np.vstack(out)


def test_a_cabinet_by_a_wall_is_a_box_not_merged_with_the_walls_points(monkeypatch):
    rng = np.random.default_rng(5)
    room = RoomFrame(np.eye(3), ROOM_LO, ROOM_HI, TOL)
    # the cabinet's top and seen sides (front, both ends), dense as a real surface
    cab = _box_surface(CAB_LO, CAB_HI, 150, rng, ((1, 1), (2, 1), (0, 0), (0, 1)))
    # the wall's depth-from-focus spread in front of it: 2 - 6 tolerances out, floor to ceiling,
    # where the room does not explain it (beyond two tolerances), joining the cabinet's cluster
    n = 900
    wall = np.c_[rng.uniform(-1.5, 1.9, n), rng.uniform(0.05, 2.45, n), ROOM_LO[2] + rng.uniform(2.2, 5.5, n) * TOL]
    q = np.vstack([cab, wall])
    rest = np.arange(len(q))
    kw = dict(cell=3 * TOL, min_points=20, room_density=300.0, box_explained=0.7, density_fraction=0.2,
              remainder=True, threads=None, carve=False)
    out = furniture(q, q, rest, room, None, **kw)
    boxes = [m for m in out.meshes if m.kind == "box"]
    assert len(boxes) == 1 and out.remainders == 0
    lo, hi = np.array(boxes[0].stats["lo_room"]), np.array(boxes[0].stats["hi_room"])
    assert np.all(np.abs(lo - np.array([CAB_LO[0], 0.0, ROOM_LO[2]])) < 2 * TOL)   # snapped to floor and wall
    assert np.all(np.abs(hi - CAB_HI) < 2 * TOL)
    assert out.wall > 0.8 * n
    # without the rule the wall's points and the cabinet are one mesh from the floor to the ceiling
    monkeypatch.setattr(F, "WALL_SPAN_SHARE", float("inf"))
    merged = furniture(q, q, rest, room, None, **kw)
    assert max(np.ptp(m.points[:, 1]) for m in merged.meshes) > 2.0


def test_the_carving_rays_find_the_sample_rooms_surfaces(spatial_shared):
    """Depth from focus along the carving rays (the shared small capture's focal volume), aimed
    at a strip in front of the sample room's wall xneg, ends on the true first surface (the
    oracle's): measured 98 % of the rays with a minimum, median error 2 cm."""
    from usdibl_samples.room import default_room

    from usdibl.capture.manifest import load_capture
    from usdibl.spatial.focal_volume import read_focal_volume_vdb
    from usdibl.spatial.geom.carving import sight_rays

    cap_path, root, _ = spatial_shared
    vol = read_focal_volume_vdb(root.parent / "volume.vdb")
    views = np.asarray(load_capture(cap_path).probe.world_from_probe(), float)[::4, :3, 3]
    box = [(np.array([-3.0, 0.5, -1.0]), np.array([-2.7, 2.5, 1.0]))]
    rays = sight_rays(vol, np.eye(3), views, box, directions=4096)
    ok = np.isfinite(rays.depth)
    assert len(rays) > 500 and ok.mean() > 0.8
    truth = default_room().trace(rays.origins[ok], rays.dirs[ok]).distance
    err = np.abs(rays.depth[ok] - truth)
    assert np.median(err) < 0.05 and np.mean(err < 0.1) > 0.85
