"""The focal grid is a function of the capture and the settings: not of the memory free at the
time, nor of the machine's core count (a rerun under load gave another voxel size before)."""
from __future__ import annotations

import numpy as np
import pytest

from usdibl import resources
from usdibl.spatial.focal import kernel
from usdibl.spatial.focal_stage import DEFAULT_GRID_BUDGET_BYTES, FocalSettings, plan_grid
from usdibl.spatial.radiance_samples import RadianceSamples


def _samples(n: int = 20000, seed: int = 4) -> RadianceSamples:
    rng = np.random.default_rng(seed)
    o = rng.uniform(-0.5, 0.5, (n, 3))
    d = rng.normal(size=(n, 3)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return RadianceSamples(o, d, np.ones((n, 3), np.float32), np.full(n, 1e-3, np.float32),
                           np.zeros(n, np.int32))


@pytest.mark.parametrize("free_bytes", [1 << 20, 1 << 40])   # 1 MiB free coarsened the old plan
def test_plan_ignores_the_memory_free_now(monkeypatch, free_bytes):
    s = _samples()
    ref = plan_grid(s, 256, FocalSettings(threads=1, max_distance=2.0))
    monkeypatch.setattr(resources, "available_memory_bytes", lambda: free_bytes)
    monkeypatch.setattr(kernel, "available_memory_bytes", lambda: free_bytes)
    got = plan_grid(s, 256, FocalSettings(threads=2, max_distance=2.0))
    assert got.grid == ref.grid and got.decisions == ref.decisions
    assert "4 GiB" in got.decisions["memory_budget"] and DEFAULT_GRID_BUDGET_BYTES == 4 << 30


def test_a_given_budget_still_coarsens_the_grid_and_says_so():
    s = _samples()
    fine = plan_grid(s, 256, FocalSettings(threads=1, max_distance=2.0))
    need = fine.decisions["memory_estimate_bytes"]
    coarse = plan_grid(s, 256, FocalSettings(threads=1, max_distance=2.0, max_bytes=need // 4))
    assert coarse.decisions["voxel_grown_for_memory"] >= 1 and coarse.decisions["memory_budget"] == "given"
    assert coarse.grid.voxel_size > fine.grid.voxel_size * 1.5           # about the cube root of 4
    assert coarse.decisions["memory_estimate_bytes"] <= need // 4
