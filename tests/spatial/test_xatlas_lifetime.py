"""xatlas teardown kept out of its lost-wakeup race: atlases are destroyed only when old enough."""
from __future__ import annotations

import gc
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from usdibl.spatial.geometry import SurfaceMesh
from usdibl.spatial.reprojection import xatlas_lifetime as xl
from usdibl.spatial.reprojection.atlas import build_atlas


class _Tracked:
    alive = 0

    def __init__(self) -> None:
        _Tracked.alive += 1

    def __del__(self) -> None:
        _Tracked.alive -= 1


@pytest.fixture()
def empty_park():
    xl.drain(sleep=lambda s: None, clock=lambda: float("inf"))
    yield
    xl.drain(sleep=lambda s: None, clock=lambda: float("inf"))


def test_parked_objects_live_until_they_are_old_enough(empty_park):
    now = [100.0]
    clock = lambda: now[0]  # noqa: E731
    for _ in range(3):
        xl.retire(_Tracked(), clock=clock)
        now[0] += 0.3
    gc.collect()
    assert _Tracked.alive == 3 and xl.retired_count() == 3  # the oldest is 0.9 s old
    now[0] = 100.0 + xl.RETIRE_AGE_S + 0.05  # the first is 1.05 s old, the second 0.75 s
    assert xl.reap(now[0]) == 1
    assert _Tracked.alive == 2
    assert xl.reap(now[0] + 0.6) == 2 and _Tracked.alive == 0 and xl.retired_count() == 0


def test_drain_waits_for_the_youngest_then_destroys_all(empty_park):
    now = [5.0]
    slept = []
    xl.retire(_Tracked(), clock=lambda: now[0])
    now[0] = 5.25
    xl.drain(sleep=slept.append, clock=lambda: now[0])
    assert slept == [pytest.approx(xl.RETIRE_AGE_S - 0.25)]
    assert _Tracked.alive == 0 and xl.retired_count() == 0


def _box_mesh() -> SurfaceMesh:
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 6, 5], [4, 7, 6], [0, 4, 5], [0, 5, 1], [1, 5, 6], [1, 6, 2],
                  [2, 6, 7], [2, 7, 3], [3, 7, 4], [3, 4, 0]], np.int32)
    return SurfaceMesh("box", v, f)


def test_build_atlas_parks_its_atlas_and_the_result_owns_its_arrays(empty_park):
    a = build_atlas(_box_mesh(), 0.1)
    assert xl.retired_count() == 1
    xl.drain(sleep=lambda s: None, clock=lambda: float("inf"))
    # the atlas is gone; the result still reads (its arrays were copied out of xatlas' buffers)
    assert a.chart.sum() > 0 and np.isfinite(a.uv).all() and a.uv.min() >= 0 and a.uv.max() <= 1
    assert a.faces.shape[1] == 3 and a.faces.max() < len(a.points)


def test_many_atlases_in_a_row_finish_and_exit(tmp_path):
    # 300 create/generate/retire cycles and an interpreter exit, under a watchdog: the old
    # immediate teardown hung here at a rate we measured (docs/benchmarks.md, xatlas).
    code = textwrap.dedent("""
        import faulthandler, numpy as np
        faulthandler.dump_traceback_later(60, exit=True)
        from usdibl.spatial.geometry import SurfaceMesh
        from usdibl.spatial.reprojection.atlas import build_atlas
        from usdibl.spatial.reprojection import xatlas_lifetime as xl
        v = np.array([[0,0,0],[1,0,0],[1,1,0],[0,1,0]], float)
        f = np.array([[0,1,2],[0,2,3]], np.int32)
        peak = 0
        for i in range(300):
            build_atlas(SurfaceMesh("quad", v, f), 0.05)
            peak = max(peak, xl.retired_count())
        print("peak", peak)
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       env={**os.environ, "PYTHONFAULTHANDLER": "1"})
    assert r.returncode == 0, r.stderr[-2000:]
    peak = int(r.stdout.split()[-1])
    assert 1 <= peak <= 300
