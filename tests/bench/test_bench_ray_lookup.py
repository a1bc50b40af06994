"""The focal benchmark's ray-lookup section: the light search's per-frame cone lookup against the
brute-force test over every ray, in one process, on 27 positions' panoramas."""
from __future__ import annotations

import pytest

from usdibl.bench.focal import _lookup_markdown, _ray_lookup


def test_ray_lookup_section_reports_the_same_rays_and_both_times():
    lk = _ray_lookup(quick=True)
    assert lk["identical"] is True
    assert lk["rays"] == 27 * 128 * 64 and lk["positions"] == 27
    assert lk["rays_found_mean"] > 100            # the queries find rays: the comparison is not vacuous
    assert lk["cone_ms"] > 0 and lk["brute_ms"] > 0
    assert lk["speedup"] == pytest.approx(lk["brute_ms"] / lk["cone_ms"], rel=1e-9)
    md = "\n".join(_lookup_markdown(lk))
    assert "ray lookup" in md and "| yes |" in md and f"{lk['rays']:,} rays" in md
    assert _lookup_markdown(None) == []
