"""A planar light's extent across pixel scales (issues 12 and 15; ninth session, H1).

The coverage extent (light_extraction/extent.py) measures the solid angle a light fills in each
view, as an area on the plane it was fitted on: a plane fitted a distance delta behind the light
reads ((D + delta) / D)^2 of its area from views at depth D, however many pixels it spans. The
lit room of usdibl_samples.lit_room at 64 px (tests/spatial/test_reflectance.py): its 0.6 m panel,
9.5 px across, fitted 3.1 cm behind its ceiling, read 1.068 of its area there and 0.989 on the true
plane; seated onto the ceiling with its size kept it stayed +6.8 % (floor reflectance -5.6 %). So
the light must keep its solid angle when the stage moves it along the line of sight: seating
scales its extent by the views' distance (reprojection.seating), and the stage carries the
views' depth to seating (seating.VIEW_DEPTH_KEY). The room step's own scaling of a light it puts
on a face (spatial_stage.ROOM_STEP_KEEPS_SOLID_ANGLE) stays off: a loss on the 128 px take.
"""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

import test_detection_extent as lamp          # the analytic ceiling lamp and its probes' pixels
from usdibl.spatial.light import AreaLight
from usdibl.spatial.light_extraction import extent
from usdibl.spatial.light_extraction.rays import SampleSet


def _smp(monkeypatch, pix_deg: float) -> SampleSet:
    """The analytic lamp (0.62 x 0.31 m, 4 probes 1.3 - 1.5 m below it) at pixels of pix_deg."""
    monkeypatch.setattr(lamp, "PIX_DEG", pix_deg)
    return SampleSet(lamp._samples(), weights=np.full(3, 1.0 / 3.0))


def _px_across(pix_deg: float) -> float:
    d = float(np.min(np.linalg.norm(lamp.PROBES - lamp.CENTRE, axis=1)))
    return math.sqrt(lamp.W * lamp.H) / d / math.radians(pix_deg)


@pytest.mark.parametrize("pix_deg", [0.7, 2.8, 4.0])
def test_the_coverage_area_is_right_on_the_true_plane_down_to_a_few_pixels(monkeypatch, pix_deg):
    """At 25, 6 and 4 px across (512, 128 and 90 px lat-longs' pixels) the pixels' coverage on
    the lamp's own plane gives its area within 1 % (measured 0.998 - 1.001): the pixel count is
    not what breaks it."""
    smp = _smp(monkeypatch, pix_deg)
    cov = extent.coverage_area(smp, "rect", lamp.CENTRE, lamp.NORMAL, lamp.EX, lamp.EY, lamp.W, lamp.H, 0.0)
    assert cov is not None and cov.agree, _px_across(pix_deg)
    assert abs(cov.median / (lamp.W * lamp.H) - 1.0) < 0.01, (_px_across(pix_deg), cov.median / (lamp.W * lamp.H))


def test_on_a_plane_behind_the_light_the_coverage_reads_the_solid_angle(monkeypatch):
    """3 cm behind the lamp (the lit room's plane error at 64 px) each view reads the area that
    fills the same solid angle there: ((t + delta) / t)^2 of the true area, t the view's depth
    (1.3 - 1.5 m here: +4 - 5 %); the median view's factor within 1 %."""
    smp = _smp(monkeypatch, 2.8)
    delta = 0.03
    behind = lamp.CENTRE - delta * lamp.NORMAL          # the lamp emits along NORMAL (down): behind is up
    cov = extent.coverage_area(smp, "rect", behind, lamp.NORMAL, lamp.EX, lamp.EY, lamp.W, lamp.H, 0.0)
    depth = np.abs((lamp.CENTRE - lamp.PROBES) @ lamp.NORMAL)
    want = float(np.median(((depth + delta) / depth) ** 2))
    assert want > 1.04
    assert cov.median / (lamp.W * lamp.H) == pytest.approx(want, rel=0.01)


def test_seating_a_light_keeps_the_solid_angle_the_views_measured():
    """A rect fitted 3 cm behind its ceiling, its extent the cross-section of the views' cone
    there, is moved onto the ceiling with its extent scaled by (D - 3 cm) / D (D the views'
    median depth, ``view_depth_m``): the directions of its corners from a view at depth D on its
    axis are unchanged; without the depth it keeps its size."""
    from usdibl.spatial.geometry import SurfaceMesh, rectangle_mesh
    from usdibl.spatial.reprojection import seating
    from usdibl.spatial.reproject import build_atlas, seat_lights

    pts, tri = rectangle_mesh([-1.0, 0, 1.0], [2.0, 0, 0], [0, 0, -2.0])
    atlas = build_atlas(SurfaceMesh("ceiling", pts, tri, "room"), 0.1)   # the plane y = 0, lit side +y
    depth, delta, w = 1.3, 0.03, 0.62
    m = np.eye(4)
    z = np.array([0.0, -1.0, 0.0])                     # local +Z = -emission: emits up (+y), towards the view
    x = np.array([1.0, 0.0, 0.0])
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, np.cross(z, x), z, [0.1, -delta, 0.0]
    fitted = AreaLight(name="L", world_from_light=m, width=w, height=0.5 * w,
                       stats={seating.VIEW_DEPTH_KEY: depth + delta})
    seated, moves = seat_lights([fitted], [atlas], tolerance=0.05)
    s = seated[0]
    shift = moves[0]["shift_m"]
    assert shift == pytest.approx(delta + 0.002, abs=1e-6)
    view = np.array([0.1, depth, 0.0])                 # on the light's axis, depth D above the ceiling
    dirs = lambda c: (c - view) / np.linalg.norm(c - view, axis=1, keepdims=True)   # noqa: E731
    np.testing.assert_allclose(dirs(s.corners), dirs(fitted.corners), atol=1e-6)
    assert s.width == pytest.approx(w * (depth + delta - shift) / (depth + delta))
    plain, _ = seat_lights([AreaLight(name="L", world_from_light=m, width=w, height=0.5 * w)], [atlas], tolerance=0.05)
    assert plain[0].width == w


def test_the_stage_carries_the_views_depth_to_seating_and_the_view_stats_only_by_the_switch(monkeypatch):
    """The stage rebuilds each extracted light's stats: the views' depth travels to seating
    (``seating.VIEW_DEPTH_KEY``); the views' centroid and depth, by which the room step
    (``room._along_views``) scales a light it puts on a face, only with
    ``ROOM_STEP_KEEPS_SOLID_ANGLE`` (off: measured a loss on the 128 px take)."""
    from usdibl.spatial import spatial_stage
    from usdibl.spatial.reprojection import seating

    stats = {"view_centroid": [0.1, 1.2, -0.3], "view_depth_m": 1.37, "coverage": {"area_m2": 0.36}}
    x = AreaLight(name="", width=0.6, height=0.6, radiance=np.ones(3), stats=stats)
    got = spatial_stage._lights_from_extraction(SimpleNamespace(lights=(x,)), [None])[0]
    assert spatial_stage.ROOM_STEP_KEEPS_SOLID_ANGLE is False
    assert got.stats[seating.VIEW_DEPTH_KEY] == 1.37
    assert not set(spatial_stage.VIEW_STATS) & set(got.stats) and "coverage" not in got.stats
    monkeypatch.setattr(spatial_stage, "ROOM_STEP_KEEPS_SOLID_ANGLE", True)
    got = spatial_stage._lights_from_extraction(SimpleNamespace(lights=(x,)), [None])[0]
    assert got.stats["view_centroid"] == stats["view_centroid"] and got.stats["view_depth_m"] == 1.37


def test_the_switch_is_on_and_off_keeps_the_size(monkeypatch):
    """``seating.KEEP_SOLID_ANGLE`` on by default; off, a seated light keeps its size (main's rule)."""
    from usdibl.spatial.reprojection import seating

    assert seating.KEEP_SOLID_ANGLE is True
    light = AreaLight(name="L", width=0.6, height=0.3, stats={seating.VIEW_DEPTH_KEY: 1.3})
    assert seating._depth_scale(light, 0.03) == pytest.approx(1.27 / 1.3)
    monkeypatch.setattr(seating, "KEEP_SOLID_ANGLE", False)
    assert seating._depth_scale(light, 0.03) == 1.0
