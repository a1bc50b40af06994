"""The take family's per-light extent figure (usdibl.bench.takes_family.extent_area): the
emitting area of a light record, analytic."""
from __future__ import annotations

import math

import pytest

from usdibl.bench.takes_family import extent_area


@pytest.mark.parametrize("rec, want", [
    ({"shape": "rect", "width": 0.6, "height": 0.5}, 0.30),
    ({"width": 1.2, "height": 0.3}, 0.36),                 # a truth record (no shape: the take's rects)
    ({"shape": "disk", "radius": 0.5}, math.pi / 4.0),
    ({"shape": "sphere", "radius": 0.1}, 4.0 * math.pi * 0.01),
    ({"shape": "rect", "width": None, "height": None}, None),
])
def test_extent_area_of_rects_disks_and_spheres(rec, want):
    got = extent_area(rec)
    assert (got is None) if want is None else abs(got - want) < 1e-12, got
