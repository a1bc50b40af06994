"""The fitter's axis-plane candidates for a plane search that ended between two world axes (issue
15's 1.2 x 0.3 m strip at 512 px: 48 and 49 degrees off X and Y, its rect missing 58 % of its rays,
so the light was lost to two fragments above the ceiling)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from usdibl.spatial.light_extraction import fit_rays


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def _ceiling_cost(p, m, u, v):
    """Cost of a plane through p: its distance from the ceiling y = 2.8 (any orientation)."""
    return abs(float(p[1]) - 2.8)


@pytest.mark.parametrize("deg", [30.0, 47.9, 55.0])
def test_between_the_axes_every_near_axis_is_a_candidate(deg):
    a = math.radians(deg)
    n = _unit([math.sin(a), math.cos(a), 0.05])           # deg off Y, about 90 - deg off X
    p0 = np.array([0.3, 2.6, -0.1])
    planes = fit_rays._axis_planes(_ceiling_cost, n, p0, 0.6)
    axes = sorted(int(np.argmax(np.abs(m))) for _, m in planes)
    near = [k for k in range(3) if math.degrees(math.acos(abs(n[k]))) <= fit_rays.AXIS_FALLBACK_DEG]
    assert axes == sorted(near) and 1 in axes and 2 not in axes
    p_y = next(p for p, m in planes if abs(m[1]) == 1.0)
    assert p_y[1] == pytest.approx(2.8, abs=0.01)          # the ceiling's offset found along Y


def test_near_one_axis_only_that_axis():
    n = _unit([0.2, 1.0, 0.1])                              # 12.5 degrees off Y
    planes = fit_rays._axis_planes(_ceiling_cost, n, np.array([0.0, 2.5, 0.0]), 0.6)
    assert len(planes) == 1 and np.array_equal(np.abs(planes[0][1]), [0.0, 1.0, 0.0])


def test_already_on_an_axis_no_candidate():
    assert fit_rays._axis_planes(_ceiling_cost, np.array([0.0, 1.0, 0.0]), np.zeros(3), 0.6) == []
