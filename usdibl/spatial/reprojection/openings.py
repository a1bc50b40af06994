"""Openings in room faces (windows, doors) by parallax, whatever is behind them.

A window is a hole in a reconstructed wall plane. Rays from the capture positions that cross
the plane there see no surface of the room: what they see depends on their *direction*, not
on where they cross the plane (the far field does not move with the probe). A wall, lit or
painted however brightly, gives every capture position the same radiance at one point. So,
per cell of a room face (``cell`` metres in its (s, t) rectangle) and in ln luminance:

- the **surface spread**: the spread over capture positions of the per-position means of the
  samples that reach the cell (large on a window, on a near object's parallax, on a glossy
  panel; small on a Lambertian wall);
- the **direction spread**: the spread over capture positions of the per-position means of the
  samples *in the same direction bin* (``dir_width`` lat-long), among the cells that are
  candidates (small through a window: the far field; large where the inconsistency comes from
  something near: a hanging light seen against the ceiling, a panel reflecting the room).

A candidate cell (surface spread over ``min_spread``) whose direction spread is under
``FAR_RATIO`` of its surface spread is *far*. Far cells are grown into the neighbouring cells
that the far field predicts (the dome built from the far cells' own samples, direction by
direction, within ``GROW_TOL`` in ln luminance): a uniform overcast sky is inconsistent only in
the band of the horizon between the probes' heights, and the growth fills the rest of the pane
up to the wall around it. A night window is found the same way (the test is on ratios in ln
luminance, not on brightness) as long as its far field stands above the sensor noise: below
``DARK_SHARE`` of the room's median luminance every sample reads as that floor and a window
is indistinguishable from a black patch of wall (for the lighting it is one).

Regions whose direction spread is between ``FAR_RATIO`` and ``UNSURE_RATIO`` of the surface
spread are neither: a window or a glossy panel. They are not cut; they are returned as unsure
(the stage flags them in the layers and the summary).

Without samples (``samples=None``) only the surface spread of the reprojected textures is
used (the earlier rule), so an edited stage or a caller without rays still gets openings.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...probe.latlong import world_to_latlong
from ..geometry import ROOM_FACE_OF, SceneGeometry, face_frame, room_face_params
from .atlas import MeshAtlas
from .caster import HIT_MESH, Hits
from .gather import SurfaceTexture

__all__ = ["find_openings", "detect_openings", "OpeningsResult", "direction_consistency", "direction_footprint",
           "far_source_lights", "unsure_summary", "FAR_RATIO",
           "UNSURE_RATIO", "GROW_TOL", "DARK_SHARE", "DARK_PANE_SHARE"]

log = logging.getLogger("usdibl.spatial.reproject")

#: Fewest chart texels seen from ``min_probes`` positions for a face to be judged (16: a 4 x 4
#: patch; fewer say nothing about a window).
MIN_JUDGED_TEXELS = 16

#: A cell is inconsistent when more than half its texels are.
BAD_CELL_SHARE = 0.5

#: A candidate cell is far when its direction spread is under this share of its surface spread.
#: 0.5: through a window the direction spread is the far field's variation within one direction
#: bin plus noise (0.1 - 0.25 of the surface spread on the family's courtyard, sunset and
#: overcast windows at 128 px); for a near cause (a hanging light against the ceiling, the
#: room reflected in a panel) the same directions see different things (ratio near or over 1).
FAR_RATIO = 0.5

#: Between FAR_RATIO and this the region is reported unsure (a window or a glossy panel).
UNSURE_RATIO = 0.8

#: A neighbouring cell joins a far region when the far field predicts its samples within this
#: ln-luminance distance (median over its samples): 0.25, a factor of 1.28, above the spread of
#: a uniform sky between direction bins and under the contrast of a wall to the sky behind it.
GROW_TOL = 0.25

#: Luminances are floored at this share of the median room-face sample (1 %): under it a dark
#: window and sensor noise are the same, and ln of noise says nothing about parallax.
DARK_SHARE = 0.001

#: The far-field predictor of the growth is a coarser lat-long (32: 11 degrees), so that cells
#: seen in directions next to the seed's are predicted too (a uniform sky needs no detail).
GROW_DOME_WIDTH = 32

#: An unsure region is far when at least this share (median over its cells) of its samples are
#: rays the light extraction found converging nowhere (half: most of what is seen there).
FAR_RAY_SHARE = 0.5

#: An edge row or column of an opening with under this share of its cells inside the pane
#: (inconsistent across probes, or predicted by the far field) is wall and is trimmed (half).
TRIM_SHARE = 0.5

#: Most growth steps (cells) from a far region: 30 cells of 10 cm, a 3 m pane.
MAX_GROW_STEPS = 30

#: Direction bins: lat-long width (128: 2.8 degrees, about one 10 cm cell seen from 2 m).
DIR_WIDTH = 128

#: A direction bin says something about parallax when this many capture positions saw it.
MIN_DIR_PROBES = 3

#: An opening's shorter side is at least this long (0.3 m: a narrow window; thinner strips are
#: the parallax of a misfitted corner or edge, not a hole).
MIN_OPENING_SIDE = 0.3

#: A far region must hold this many far cells before it grows (10 cells of 10 cm: 0.1 m^2, the
#: smallest opening; a smaller direction-consistent patch inside a mirror panel grew into a
#: 0.4 x 0.5 m "window" in the test with 4).
MIN_SEED_CELLS = 10

#: The faces searched for openings by default: the walls. The ceiling holds the lights, whose
#: parallax against it (hanging lamps, a light slightly off the fitted plane) is the main
#: confounder, and a uniform ceiling is predicted by any dome a false seed builds; on the
#: family's rooms (windows on walls only) every ceiling "opening" was one of those. A
#: skylight needs ``faces=`` with the ceiling.
OPENING_FACES = ("wall_xneg", "wall_xpos", "wall_zneg", "wall_zpos")

#: A wall region whose cells' median luminance is under this share of the face's median cell is
#: *dark* (2 %: a factor 50). A window onto a night scene is sunset / 300 (room_family's
#: NIGHT_SCALE, 0.1 - 0.2 % of the walls at the family's full sizes), often under DARK_SHARE and
#: the sensor noise, so its parallax says nothing (the family's night windows were never cut at
#: full size, seeds 16 and 20); a lit wall's darkest cells in the family stay above 10 %.
DARK_PANE_SHARE = 0.02

#: A dark region is a pane (a window onto a dark scene, or a dark panel) when it fills this share
#: of its rectangle (a window is a rectangle; a furniture shadow is not)...
DARK_PANE_FILL = 0.8

#: ...and when this share of the judged cells of the one-cell ring around its rectangle (half of
#: the ring at least judged) is lit wall: a window
#: lies inside its wall (room_family: at least 0.7 m above the floor, 0.4 m under the ceiling,
#: 0.5 m from the corners); a shadow cast by furniture reaches the floor or a corner.
DARK_RING_LIT = 0.8

#: A dark pane is cut this many cells inside its dark cells' rectangle: its edge cells are partly
#: wall (a cell is dark when most of its samples are), and the wall's samples through the cut
#: would feed the far-field dome, whose truth there is a night (family seed 20 at quick sizes,
#: the rectangle itself: area x1.11 of the true window, dome 4.3 % of the wall luminance where
#: the truth has 0.08 %).
DARK_PANE_INSET_CELLS = 1

#: Whether a dark pane's edges are placed from its samples (:func:`_pane_edges`: where the lit
#: wall's samples end) instead of the cells' rectangle inset by DARK_PANE_INSET_CELLS. The inset
#: cuts 10 cm off each edge: at the issue's full sizes every night window was found at 0.63 -
#: 0.69 of its true area (seeds 5, 10, 16, 20; docs/spatial_family.md, seventh session, HC).
PANE_EDGE_FROM_SAMPLES = True
#: An edge is searched within this many cells of the dark cells' rectangle's edge (a cell is
#: dark when most of its samples are: the true edge is within half a cell of it)...
PANE_EDGE_BAND_CELLS = 1.5
#: ...this share of the lit samples there may lie inside the cut (stray bright samples: sensor
#: noise, a reflection). Full-size seed 20 (docs/spatial_family.md, seventh session, HC): 0.01
#: found its two night windows at 0.74 and 0.98 of their area, far field 212 % off; 0 (every lit
#: sample out) at 0.65 and 0.97, far field 237 % off: the far field's excess is not these samples.
PANE_EDGE_LIT_QUANTILE = 0.01
#: ...and an edge with fewer lit samples than this in its band keeps the inset cells' edge.
MIN_PANE_EDGE_SAMPLES = 8


@dataclass(frozen=True)
class OpeningsResult:
    """Openings (mesh name -> list of (s0, s1, t0, t1)), the unsure regions (each a mapping:
    mesh, st, area, ratio, reason) and per-face statistics."""

    openings: dict[str, list[tuple[float, float, float, float]]]
    unsure: tuple[Mapping[str, Any], ...] = ()
    stats: Mapping[str, Any] = field(default_factory=dict)


def _grouped_spread(key: NDArray, probe: NDArray, val: NDArray, n_keys: int, n_probes: int
                    ) -> tuple[NDArray, NDArray, NDArray]:
    """Per key: distinct probes, standard deviation and mean of the per-probe means of ``val``."""
    k2 = key.astype(np.int64) * n_probes + probe
    uk, inv = np.unique(k2, return_inverse=True)
    m = np.bincount(inv, val) / np.bincount(inv)
    kk = uk // n_probes
    n = np.bincount(kk, minlength=n_keys)
    s1 = np.bincount(kk, m, minlength=n_keys)
    s2 = np.bincount(kk, m * m, minlength=n_keys)
    mu = s1 / np.maximum(n, 1)
    return n, np.sqrt(np.maximum(s2 / np.maximum(n, 1) - mu * mu, 0.0)), mu


def _dir_bins(dirs: NDArray, width: int) -> NDArray[np.int64]:
    u, v = world_to_latlong(dirs)
    h = width // 2
    return np.clip((v * h).astype(np.int64), 0, h - 1) * width + np.clip((u * width).astype(np.int64), 0, width - 1)


def direction_consistency(dirs: ArrayLike, log_y: ArrayLike, probe: ArrayLike, *, width: int = DIR_WIDTH
                          ) -> tuple[float, float]:
    """(direction spread, surface-free spread) of a set of samples, medians in ln luminance.

    The direction spread is the median over direction bins seen from at least two capture
    positions of the spread of the per-position means; the second number is the spread of all
    the samples' per-position means (what the set looks like without the direction model).
    """
    d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
    ly = np.asarray(log_y, dtype=np.float64).ravel()
    pr = np.asarray(probe, dtype=np.int64).ravel()
    if len(d) == 0:
        return math.nan, math.nan
    npr = int(pr.max()) + 1
    keys = _dir_bins(d, width)
    n, sd, _ = _grouped_spread(keys, pr, ly, width * (width // 2), npr)
    ok = n >= 2
    _, sd_all, _ = _grouped_spread(np.zeros(len(d), np.int64), pr, ly, 1, npr)
    return (float(np.median(sd[ok])) if ok.any() else math.nan), float(sd_all[0])


@dataclass(frozen=True)
class _Face:
    """The samples on one room face, binned on its (s, t) cell grid."""

    name: str
    nu: int
    nv: int
    cu: float  # cell edge along s (m)
    cv: float  # cell edge along t (m)
    ck: NDArray  # cell of each sample
    probe: NDArray
    ly: NDArray
    dbin: NDArray
    cbin: NDArray  # coarse direction bin (GROW_DOME_WIDTH)
    far: NDArray  # the extraction's far-field rays (bright, converging on nothing in the room)
    st: NDArray | None = None  # (N, 2) face coordinates of each sample


def _face_samples(geometry: SceneGeometry, name: str, index: int, hits: Hits, origins: NDArray, dirs: NDArray,
                  ly: NDArray, probe: NDArray, cell: float, width: int, far: NDArray) -> _Face | None:
    sel = (hits.kind == HIT_MESH) & (hits.target == index)
    if sel.sum() < MIN_JUDGED_TEXELS:
        return None
    p = origins[sel] + dirs[sel] * hits.distance[sel, None].astype(np.float64)
    st = room_face_params(geometry, name, p)
    if st is None:
        return None
    _, u, v = face_frame(geometry.room_min, geometry.room_max, ROOM_FACE_OF[name], True)
    lu, lv = float(np.linalg.norm(u)), float(np.linalg.norm(v))
    nu, nv = max(2, int(math.ceil(lu / cell))), max(2, int(math.ceil(lv / cell)))
    iu = np.clip((st[:, 0] * nu).astype(np.int64), 0, nu - 1)
    iv = np.clip((st[:, 1] * nv).astype(np.int64), 0, nv - 1)
    return _Face(name, nu, nv, lu / nu, lv / nv, iv * nu + iu, probe[sel], ly[sel], _dir_bins(dirs[sel], width),
                 _dir_bins(dirs[sel], GROW_DOME_WIDTH), far[sel], st)


def _cell_median(keys: NDArray, values: NDArray, n_keys: int, min_count: int) -> NDArray:
    """Median of ``values`` per key (NaN under ``min_count`` values), from one sort."""
    cnt = np.bincount(keys, minlength=n_keys)
    order = np.lexsort((values, keys))
    vs = values[order]
    start = np.searchsorted(keys[order], np.arange(n_keys))
    med = np.full(n_keys, np.nan)
    has = cnt >= max(min_count, 1)
    med[has] = vs[start[has] + cnt[has] // 2]
    return med


def _grow(face: _Face, far: NDArray, judged: NDArray, width: int) -> tuple[NDArray, NDArray]:
    """``far`` (nv, nu) grown into the neighbouring cells the far field of its samples predicts;
    also the predicted cells."""
    from scipy import ndimage

    nb = GROW_DOME_WIDTH * (GROW_DOME_WIDTH // 2)
    region = far.ravel().copy()
    in_far = region[face.ck]
    if not in_far.any():
        return far, far
    cb = face.cbin
    cnt = np.bincount(cb[in_far], minlength=nb)
    dome = np.bincount(cb[in_far], face.ly[in_far], minlength=nb) / np.maximum(cnt, 1)
    covered = cnt[cb] > 0
    med = _cell_median(face.ck[covered], np.abs(face.ly - dome[cb])[covered], face.nu * face.nv, 3)
    predicted = (med < GROW_TOL) & judged.ravel()
    grid = region.reshape(face.nv, face.nu)
    pred = predicted.reshape(face.nv, face.nu)
    for _ in range(MAX_GROW_STEPS):
        nxt = grid | (ndimage.binary_dilation(grid) & pred)
        if (nxt == grid).all():
            break
        grid = nxt
    return grid, pred


def _trim(tj: slice, si: slice, inside: NDArray) -> tuple[slice, slice]:
    """The rectangle (rows ``tj``, columns ``si``) shrunk while an edge row or column has under
    TRIM_SHARE of its cells ``inside`` (wall next to the pane, taken in by the closing)."""
    t0, t1, s0, s1 = tj.start, tj.stop, si.start, si.stop
    while t1 - t0 > 2 and s1 - s0 > 2:
        edges = {"t0": inside[t0, s0:s1].mean(), "t1": inside[t1 - 1, s0:s1].mean(),
                 "s0": inside[t0:t1, s0].mean(), "s1": inside[t0:t1, s1 - 1].mean()}
        worst = min(edges, key=edges.get)
        if edges[worst] >= TRIM_SHARE:
            break
        t0, t1, s0, s1 = t0 + (worst == "t0"), t1 - (worst == "t1"), s0 + (worst == "s0"), s1 - (worst == "s1")
    return slice(t0, t1), slice(s0, s1)


def _regions(grid: NDArray, face: _Face, min_area: float, min_fill: float,
             inside: NDArray | None = None) -> list[tuple[float, float, float, float]]:
    from scipy import ndimage

    grid = ndimage.binary_closing(grid, structure=np.ones((3, 3)))
    lab, _ = ndimage.label(grid)
    holes = []
    for k, sl in enumerate(ndimage.find_objects(lab), start=1):
        if sl is None:
            continue
        region = lab[sl] == k
        tj, si = sl if inside is None else _trim(*sl, inside)
        if float(region.sum()) * face.cu * face.cv < min_area or region.mean() < min_fill:
            continue
        if min((si.stop - si.start) * face.cu, (tj.stop - tj.start) * face.cv) < MIN_OPENING_SIDE:
            continue
        holes.append((si.start / face.nu, si.stop / face.nu, tj.start / face.nv, tj.stop / face.nv))
    return holes


def _classify(cand: NDArray, ratio: NDArray, far_share: NDArray) -> tuple[NDArray, NDArray]:
    """Far and unsure regions: connected groups (3 x 3 closing) of candidate cells whose ratio is
    under UNSURE_RATIO, far when their median ratio is under FAR_RATIO or when most of their
    samples are rays the light extraction found converging nowhere (``far_share``), else unsure."""
    from scipy import ndimage

    with np.errstate(invalid="ignore"):
        low = cand & (ratio < UNSURE_RATIO)
    lab, nlab = ndimage.label(ndimage.binary_closing(low, structure=np.ones((3, 3))) | low)
    far, unsure = np.zeros_like(cand), np.zeros_like(cand)
    for k in range(1, nlab + 1):
        cells = (lab == k) & low
        if cells.sum() < MIN_SEED_CELLS:
            continue
        log.debug("region of %d cells: median ratio %.3f", int(cells.sum()), float(np.median(ratio[cells])))
        if float(np.median(ratio[cells])) < FAR_RATIO or float(np.median(far_share[cells])) >= FAR_RAY_SHARE:
            far |= cells
        else:
            unsure |= cells
    return far, unsure


def _dark_panes(face: _Face, judged: NDArray, taken: NDArray, min_area: float
                ) -> list[tuple[float, float, float, float]]:
    """Dark rectangles inside a wall (:data:`DARK_PANE_SHARE`, :data:`DARK_PANE_FILL`,
    :data:`DARK_RING_LIT`) not already in ``taken`` (nv, nu): windows onto a dark scene, whose
    parallax is under the noise floor, or dark panels."""
    from scipy import ndimage

    shape = (face.nv, face.nu)
    med = _cell_median(face.ck, face.ly, face.nu * face.nv, 3).reshape(shape)
    ok = judged.reshape(shape) & np.isfinite(med)
    if ok.sum() < MIN_JUDGED_TEXELS:
        return []
    dark = ok & (med < float(np.median(med[ok])) + math.log(DARK_PANE_SHARE)) & ~taken
    lab, _ = ndimage.label(ndimage.binary_closing(dark, structure=np.ones((3, 3))) | dark)   # unjudged gaps
    panes = []
    for k, (tj, si) in enumerate(ndimage.find_objects(lab), start=1):
        region = lab[tj, si] == k
        if tj.start == 0 or si.start == 0 or tj.stop == face.nv or si.stop == face.nu:
            continue   # touches the wall's edge: a shadow, or a wall partly outside the room
        if region.mean() < DARK_PANE_FILL or region.sum() * face.cu * face.cv < min_area:
            continue
        if min((si.stop - si.start) * face.cu, (tj.stop - tj.start) * face.cv) < MIN_OPENING_SIDE:
            continue
        ring = np.ones((tj.stop - tj.start + 2, si.stop - si.start + 2), bool)
        ring[1:-1, 1:-1] = False
        box = (slice(tj.start - 1, tj.stop + 1), slice(si.start - 1, si.stop + 1))
        lit, seen = (ok[box] & ~dark[box])[ring].sum(), ok[box][ring].sum()
        if seen < 0.5 * ring.sum() or lit < DARK_RING_LIT * seen:
            continue
        panes.append(_pane_edges(face, tj, si, float(np.median(med[ok])) + math.log(DARK_PANE_SHARE)))
    return panes


def _pane_edges(face: _Face, tj: slice, si: slice, dark_log: float) -> tuple[float, float, float, float]:
    """A dark pane's rectangle (s0, s1, t0, t1) from its cells (rows ``tj``, columns ``si``): each
    edge where the lit samples (ln luminance over ``dark_log``) end, within
    :data:`PANE_EDGE_BAND_CELLS` of the cells' edge and across the pane's inner rows (columns),
    :data:`PANE_EDGE_LIT_QUANTILE` of them left out; no lit wall sample then escapes through the cut
    to the far-field dome, and the pane keeps its size (the cells' rectangle inset by a cell, where
    too few samples say: :data:`DARK_PANE_INSET_CELLS`)."""
    i = DARK_PANE_INSET_CELLS
    cells = [(si.start + i) / face.nu, (si.stop - i) / face.nu, (tj.start + i) / face.nv, (tj.stop - i) / face.nv]
    if face.st is None or not PANE_EDGE_FROM_SAMPLES:
        return tuple(cells)   # type: ignore[return-value]
    lit = face.ly > dark_log
    out = list(cells)
    b = PANE_EDGE_BAND_CELLS
    for k, (axis, edge, n, n_other, inner, sign) in enumerate((
            (0, si.start, face.nu, face.nv, (tj.start + 1, tj.stop - 1), 1),
            (0, si.stop, face.nu, face.nv, (tj.start + 1, tj.stop - 1), -1),
            (1, tj.start, face.nv, face.nu, (si.start + 1, si.stop - 1), 1),
            (1, tj.stop, face.nv, face.nu, (si.start + 1, si.stop - 1), -1))):
        a, o = face.st[:, axis], face.st[:, 1 - axis]
        band = (np.abs(a - edge / n) <= b / n) & (o >= inner[0] / n_other) & (o <= inner[1] / n_other) & lit
        if np.count_nonzero(band) < MIN_PANE_EDGE_SAMPLES:
            continue
        q = 100.0 * (1.0 - PANE_EDGE_LIT_QUANTILE) if sign > 0 else 100.0 * PANE_EDGE_LIT_QUANTILE
        out[k] = float(np.percentile(a[band], q))
    if out[1] - out[0] < MIN_OPENING_SIDE / (face.nu * face.cu) or out[3] - out[2] < MIN_OPENING_SIDE / (face.nv * face.cv):
        return tuple(cells)   # type: ignore[return-value]
    return tuple(out)   # type: ignore[return-value]


_DARK_WHAT = ("a dark, texture-poor rectangle inside the wall (under DARK_PANE_SHARE of its median): a window onto a "
              "dark scene, whose parallax is under the noise, or a dark panel; cut as an opening (the light through "
              "it is the same either way)")


def _pane_mask(face: _Face, holes: Sequence[tuple[float, float, float, float]]) -> NDArray:
    m = np.zeros((face.nv, face.nu), bool)
    for s0, s1, t0, t1 in holes:
        m[int(round(t0 * face.nv)):int(round(t1 * face.nv)), int(round(s0 * face.nu)):int(round(s1 * face.nu))] = True
    return m


def _unsure_entry(face: _Face, st: Sequence[float], kind: str, what: str) -> dict[str, Any]:
    area = (st[1] - st[0]) * (st[3] - st[2]) * face.nu * face.nv * face.cu * face.cv
    return {"mesh": face.name, "st": list(st), "area": area, "kind": kind,
            "reason": f"{face.name} at s {st[0]:.2f}-{st[1]:.2f}, t {st[2]:.2f}-{st[3]:.2f} ({area:.2f} m^2): {what}"}


def _judge_face(face: _Face, n_probes: int, *, min_spread: float, min_probes: int, min_area: float,
                min_fill: float, width: int) -> tuple[list, list, dict]:
    """Openings and unsure regions of one face from its samples."""
    ncell = face.nu * face.nv
    n_c, sd_c, _ = _grouped_spread(face.ck, face.probe, face.ly, ncell, n_probes)
    judged = n_c >= min_probes
    cand = judged & (sd_c > min_spread)
    stats: dict[str, Any] = {"judged_cells": int(judged.sum()), "candidate_cells": int(cand.sum())}
    if cand.sum() < 2:
        dark = _dark_panes(face, judged, np.zeros((face.nv, face.nu), bool), min_area)
        stats["dark_panes"] = len(dark)
        return dark, [_unsure_entry(face, st, "window_or_dark_panel", _DARK_WHAT) for st in dark], stats
    cs = cand[face.ck]
    n_d, sd_d, _ = _grouped_spread(face.dbin[cs], face.probe[cs], face.ly[cs], width * (width // 2), n_probes)
    per = sd_d[face.dbin[cs]]
    ok = n_d[face.dbin[cs]] >= MIN_DIR_PROBES
    dsd = _cell_median(face.ck[cs][ok], per[ok], ncell, 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = dsd / sd_c
    far_share = np.bincount(face.ck, face.far.astype(np.float64), minlength=ncell) / np.maximum(
        np.bincount(face.ck, minlength=ncell), 1)
    shape = (face.nv, face.nu)
    far, unsure_cells = _classify(cand.reshape(shape), ratio.reshape(shape), far_share.reshape(shape))
    grown, pred = _grow(face, far, judged.reshape(shape), width)
    with np.errstate(invalid="ignore"):
        pane = pred | (cand & (ratio < UNSURE_RATIO)).reshape(shape)
    holes = _regions(grown, face, min_area, min_fill, inside=pane)
    unsure = [_unsure_entry(face, st, "window_or_glossy_panel",
                            "its radiance changes with the capture position but only partly follows the "
                            "direction (a window or a glossy panel); not cut")
              for st in _regions(unsure_cells & ~grown, face, min_area, min_fill)]
    dark = _dark_panes(face, judged, grown | unsure_cells | _pane_mask(face, holes), min_area)
    holes = holes + dark
    unsure += [_unsure_entry(face, st, "window_or_dark_panel", _DARK_WHAT) for st in dark]
    stats["dark_panes"] = len(dark)
    stats.update(far_cells=int(far.sum()), grown_cells=int(grown.sum()),
                 median_ratio=float(np.nanmedian(ratio[cand])) if np.isfinite(ratio[cand]).any() else None)
    return holes, unsure, stats


def detect_openings(geometry: SceneGeometry, atlases: Sequence[MeshAtlas], textures: Sequence[SurfaceTexture], *,
                    samples: Any = None, hits: Hits | None = None, luminance: ArrayLike | None = None,
                    min_spread: float = 0.45, min_probes: int = 3, min_area: float = 0.1, cell: float = 0.1,
                    min_fill: float = 0.6, dir_width: int = DIR_WIDTH,
                    faces: Sequence[str] = OPENING_FACES, far_rays: ArrayLike | None = None) -> OpeningsResult:
    """Openings in the room faces by parallax (see the module notes), with the unsure regions.

    Parameters
    ----------
    geometry, atlases, textures
        The model, its atlases and the reprojected textures (``hits`` are against these atlases:
        ``hits.target`` indexes ``atlases``).
    samples : RadianceSamples, optional
        ``origins``, ``dirs``, ``radiance``, ``frame``; None: the texture-spread rule only.
    hits : Hits, optional
        Every sample's nearest hit on the model (required with ``samples``).
    luminance : (3,) array_like, optional
        Luminance weights of the working space; default Rec. 709.
    min_spread, min_probes, min_area, cell, min_fill
        A candidate cell has samples from ``min_probes`` capture positions and a surface spread
        over ``min_spread`` (ln luminance); an opening has ``min_area`` m^2 and fills
        ``min_fill`` of its rectangle.
    faces : sequence of str
        Room faces searched (default :data:`OPENING_FACES`, the walls).
    far_rays : array_like of int, optional
        Indices of the samples the light extraction found bright and converging on nothing in
        the room (``LightExtraction.far_field``): a region that is unsure by parallax but made
        mostly of them is far.
    """
    if samples is None or hits is None or geometry.room_min is None:
        return OpeningsResult(find_openings(geometry, atlases, textures, min_spread=min_spread, min_probes=min_probes,
                                            min_area=min_area, cell=cell, min_fill=min_fill))
    lw = np.asarray(luminance if luminance is not None else (0.2126, 0.7152, 0.0722), dtype=np.float64)
    y = np.asarray(samples.radiance, dtype=np.float64) @ lw
    on_room = np.isin(hits.target, [i for i, a in enumerate(atlases) if a.kind == "room"]) & (hits.kind == HIT_MESH)
    ref = float(np.median(y[on_room & (y > 0)])) if (on_room & (y > 0)).any() else 1.0
    ly = np.log(np.maximum(y, DARK_SHARE * ref))
    origins = np.asarray(samples.origins, dtype=np.float64)
    dirs = np.asarray(samples.dirs, dtype=np.float64)
    probe = np.asarray(samples.frame, dtype=np.int64)
    n_probes = int(probe.max()) + 1 if len(probe) else 1
    far = np.zeros(len(y), bool)
    if far_rays is not None and len(far_rays):
        far[np.asarray(far_rays, dtype=np.int64)] = True
    out: dict[str, list[tuple[float, float, float, float]]] = {}
    unsure: list[Mapping[str, Any]] = []
    stats: dict[str, Any] = {"method": "parallax", "dark_floor": DARK_SHARE * ref}
    for i, a in enumerate(atlases):
        if a.kind != "room" or a.name not in ROOM_FACE_OF or a.name not in faces:
            continue
        face = _face_samples(geometry, a.name, i, hits, origins, dirs, ly, probe, cell, dir_width, far)
        if face is None:
            continue
        holes, uns, st = _judge_face(face, n_probes, min_spread=min_spread, min_probes=min_probes, min_area=min_area,
                                     min_fill=min_fill, width=dir_width)
        stats[a.name] = st
        unsure.extend(uns)
        if holes:
            out[a.name] = holes
            log.info("opening(s) in %s by parallax: %s", a.name, [tuple(round(x, 3) for x in h) for h in holes])
    return OpeningsResult(out, tuple(unsure), stats)


def find_openings(geometry: SceneGeometry, atlases: Sequence[MeshAtlas], textures: Sequence[SurfaceTexture], *,
                  min_spread: float = 0.45, min_probes: int = 3, min_area: float = 0.1, cell: float = 0.1,
                  min_fill: float = 0.6) -> dict[str, list[tuple[float, float, float, float]]]:
    """Openings in room faces from the textures alone: regions where the reprojected samples disagree.

    A texel of a room face is *inconsistent* when samples from at least ``min_probes``
    capture positions reached it and their robust spread of ln luminance exceeds
    ``min_spread`` (a factor of e^0.45 = 1.57): a real Lambertian surface gives every
    position the same radiance, while rays through a window see the far field by direction.
    Inconsistent texels are gathered on a ``cell`` grid in the face's (s, t) parameters,
    opened and closed (3x3), and each connected region of at least ``min_area`` that fills
    ``min_fill`` of its bounding rectangle becomes a rectangular opening. (It cannot tell a
    window from a near object's parallax nor find a uniform sky: :func:`detect_openings`.)

    Returns
    -------
    dict mesh name -> list of (s0, s1, t0, t1)
    """
    from scipy import ndimage

    out: dict[str, list[tuple[float, float, float, float]]] = {}
    if geometry.room_min is None:
        return out
    for a, tex in zip(atlases, textures):
        if a.kind != "room":
            continue
        mask = a.chart & (tex.probes >= min_probes)
        if mask.sum() < MIN_JUDGED_TEXELS:
            continue
        st = room_face_params(geometry, a.name, a.texel_world[mask].astype(np.float64))
        if st is None:
            continue
        bad = tex.spread[mask] > min_spread
        o, u, v = face_frame(geometry.room_min, geometry.room_max, ROOM_FACE_OF[a.name], True)
        lu, lv = float(np.linalg.norm(u)), float(np.linalg.norm(v))
        nu, nv = max(2, int(math.ceil(lu / cell))), max(2, int(math.ceil(lv / cell)))
        iu = np.clip((st[:, 0] * nu).astype(int), 0, nu - 1)
        iv = np.clip((st[:, 1] * nv).astype(int), 0, nv - 1)
        tot = np.zeros((nv, nu))
        nbad = np.zeros((nv, nu))
        np.add.at(tot, (iv, iu), 1.0)
        np.add.at(nbad, (iv, iu), bad.astype(float))
        grid = (tot > 0) & (nbad > BAD_CELL_SHARE * tot)
        grid = ndimage.binary_opening(grid, structure=np.ones((3, 3)))
        grid = ndimage.binary_closing(grid, structure=np.ones((3, 3)))
        lab, nlab = ndimage.label(grid)
        holes = []
        for k, sl in enumerate(ndimage.find_objects(lab), start=1):
            if sl is None:
                continue
            region = lab[sl] == k
            area = float(region.sum()) * (lu / nu) * (lv / nv)
            if area < min_area or region.mean() < min_fill:
                continue
            tj, si = sl
            holes.append((si.start / nu, si.stop / nu, tj.start / nv, tj.stop / nv))
        if holes:
            out[a.name] = holes
            log.info("opening(s) in %s: %s", a.name, [tuple(round(x, 3) for x in h) for h in holes])
    return out


#: A light is a far source when at least this share of the samples it catches leave the model
#: through an opening once it is removed (0.5: most of what it explains is seen through a window).
FAR_LIGHT_ESCAPE = 0.5

#: ... and the directions it is seen in from all the capture positions together cover at most
#: this many times the directions one position sees it in (parallel rays: about 1; a local
#: light of size a seen from probes b apart: about min(N, b / a) times more). 2: half way.
FAR_LIGHT_FOOTPRINT = 2.0

#: Fewest samples a light must catch to be judged.
MIN_LIGHT_SAMPLES = 8


def direction_footprint(dirs: ArrayLike, probe: ArrayLike, *, width: int = DIR_WIDTH) -> float:
    """Direction bins of all the samples together over the mean per capture position (>= 1)."""
    keys = _dir_bins(np.asarray(dirs, dtype=np.float64).reshape(-1, 3), width)
    pr = np.asarray(probe, dtype=np.int64).ravel()
    if len(keys) == 0:
        return math.nan
    per = [len(np.unique(keys[pr == p])) for p in np.unique(pr)]
    return float(len(np.unique(keys)) / max(np.mean(per), 1.0))


def far_source_lights(lights: Sequence[Any], atlases: Sequence[MeshAtlas], samples: Any, hits: Hits
                      ) -> list[dict[str, Any]]:
    """Lights that are distant sources seen through an opening (the sun, a bright sky).

    Parallel rays converge nowhere in the room: a light fitted to them explains radiance that
    belongs to the far field. A light is judged far when, with it removed, at least
    ``FAR_LIGHT_ESCAPE`` of the samples it catches leave the model (through an opening) and all
    the capture positions see it in the same directions (footprint under
    ``FAR_LIGHT_FOOTPRINT``). Returns one record per far light: index, escape share, footprint.
    """
    from .caster import HIT_LIGHT, HIT_NONE, Caster

    out: list[dict[str, Any]] = []
    if not lights:
        return out
    caster = None
    for k in range(len(lights)):
        sel = (hits.kind == HIT_LIGHT) & (hits.target == k)
        if sel.sum() < MIN_LIGHT_SAMPLES:
            continue
        if caster is None:
            caster = Caster(atlases, [])
        o, d = np.asarray(samples.origins)[sel], np.asarray(samples.dirs)[sel]
        escape = float((caster.cast(o, d).kind == HIT_NONE).mean())
        if escape < FAR_LIGHT_ESCAPE:
            continue
        fp = direction_footprint(d, np.asarray(samples.frame)[sel])
        if fp <= FAR_LIGHT_FOOTPRINT:
            out.append({"index": k, "escape_share": escape, "footprint": fp, "samples": int(sel.sum())})
    return out


def unsure_summary(unsure_openings: Sequence[Mapping[str, Any]] = (), far_sources: Sequence[Mapping[str, Any]] = (),
                   lights: Sequence[Any] = ()) -> str:
    """The stage summary's clause for what it was unsure of and what it routed to the far field
    ("" when nothing): unsure opening regions, lights flagged by the extraction
    (``custom["unsure"]``), lights judged far sources."""
    parts = []
    for kind in dict.fromkeys(str(u.get("kind", "window_or_glossy_panel")) for u in unsure_openings):
        regions = [u for u in unsure_openings if str(u.get("kind", "window_or_glossy_panel")) == kind]
        parts.append(f"{len(regions)} region(s) unsure ({kind.replace('_', ' ')}: "
                     + ", ".join(f"{u['mesh']} {u.get('area', 0.0):.2f} m^2" for u in regions) + ")")
    flagged = [lt for lt in lights if (getattr(lt, "custom", None) or {}).get("unsure")]
    if flagged:
        parts.append(f"{len(flagged)} light(s) unsure (" + ", ".join(
            f"{lt.name or 'light'}: {'/'.join(lt.custom['unsure'])}" for lt in flagged) + ")")
    if far_sources:
        parts.append(f"{len(far_sources)} light(s) moved to the far field (parallel rays through an opening: "
                     + ", ".join(str(f.get("light", f["index"])) for f in far_sources) + ")")
    return "; " + "; ".join(parts) if parts else ""
