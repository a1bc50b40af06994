"""probe.mask: the hold-out matte read from the manifest, and a moving probe's masked
photographer filled from the other frames of the temporal window (numbers against the truth)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

from usdibl.capture.manifest import load_capture
from usdibl.capture.mask import probe_keep, read_mask
from usdibl.errors import CaptureError
from usdibl.io.images import read_image, write_exr

LUM = np.array([0.2126, 0.7152, 0.0722])


def _write_png(path: Path, grey: np.ndarray) -> None:
    spec = oiio.ImageSpec(grey.shape[1], grey.shape[0], 1, oiio.UINT8)
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), spec)
    out.write_image(np.round(np.clip(grey, 0, 1) * 255).astype(np.uint8)[..., None])
    out.close()


def test_read_mask_png_and_errors(tmp_path):
    m = np.zeros((6, 8))
    m[2:4, 3:6] = 1.0
    m[0, 0] = 0.5
    _write_png(tmp_path / "m.png", m)
    keep = read_mask(tmp_path / "m.png", (6, 8))
    assert keep.dtype == np.float32 and keep[2, 3] == 0 and keep[5, 7] == 1 and abs(keep[0, 0] - 0.498) < 0.003
    with pytest.raises(CaptureError, match=r"m.png: the mask is 8x6 but the frames are 9x6 \(field probe.mask in x.json"):
        read_mask(tmp_path / "m.png", (6, 9), "x.json")
    with pytest.raises(CaptureError, match="nope.png: mask not found"):
        read_mask(tmp_path / "nope.png")
    (tmp_path / "bad.png").write_bytes(b"not a png")
    with pytest.raises(CaptureError, match="bad.png: cannot read the mask"):
        read_mask(tmp_path / "bad.png")


PHOT_DEG, MARGIN_DEG, SIZE, WIDTH, YAW_DEG = 15.0, 3.0, 128, 64, 40.0


def _moving_capture(root: Path, truth: np.ndarray, masked: bool) -> Path:
    """Five frames of a probe turning 40 degrees a frame, the photographer (fixed to the
    camera, so at every frame's disc centre) painted in; the mask hides a cone 3 degrees wider."""
    from usdibl.probe.latlong import latlong_directions
    from usdibl.probe.mirrorball import mirrorball_to_world, pixel_to_disc
    from usdibl_samples.environment import render_mirrorball, yaw_matrix

    (root / "probe").mkdir(parents=True)
    d = latlong_directions(truth.shape[1], dtype=np.float64)
    poses = []
    for i in range(5):
        m = yaw_matrix(YAW_DEG * i)
        env = np.array(truth)
        env[d @ (m[:3, :3] @ [0.0, 0.0, 1.0]) > np.cos(np.radians(PHOT_DEG))] = (0.3, 0.25, 0.2)
        write_exr(root / "probe" / f"probe.{i + 1:04d}.exr", render_mirrorball(env, SIZE, world_from_probe=m,
                                                                               supersample=2))
        poses.append({"frame": i + 1, "world_from_probe": m.tolist()})
    col, row = np.meshgrid(np.arange(SIZE), np.arange(SIZE))
    w = np.nan_to_num(mirrorball_to_world(*pixel_to_disc(col, row, (SIZE / 2, SIZE / 2), SIZE / 2)), nan=0.0)
    _write_png(root / "mask.png", (w[..., 2] > np.cos(np.radians(PHOT_DEG + MARGIN_DEG))).astype(float))
    probe = {"projection": "mirrorball", "images": "probe/probe.####.exr", "frames": [1, 5], "poses": poses,
             "mirrorball": {"center_px": [SIZE / 2, SIZE / 2], "radius_px": SIZE / 2, "reflectance": [1, 1, 1]}}
    if masked:
        probe["mask"] = "mask.png"
    manifest = {"usdibl_capture": 1, "name": "moving", "fps": 25, "color_space": "lin_rec709_scene", "probe": probe}
    (root / "capture.json").write_text(json.dumps(manifest))
    return root / "capture.json"


def test_temporal_fills_the_masked_photographer_from_the_window(tmp_path, courtyard_small):
    from usdibl.cli import main
    from usdibl.probe.latlong import latlong_directions, latlong_solid_angles
    from usdibl.probe.resample import resample_latlong
    from usdibl_samples.environment import yaw_matrix

    truth = np.array(courtyard_small)
    errs = {}
    region = latlong_directions(WIDTH, dtype=np.float64) @ [0.0, 0.0, 1.0] > np.cos(np.radians(PHOT_DEG))
    sa = np.broadcast_to(latlong_solid_angles(WIDTH), region.shape)
    for masked in (False, True):
        cap = _moving_capture(tmp_path / f"cap{int(masked)}", truth, masked)
        if masked:
            assert probe_keep(load_capture(cap), (SIZE, SIZE)).min() == 0
        out = tmp_path / f"out{int(masked)}"
        assert main(["temporal", str(cap), "-o", str(out), "--width", str(WIDTH), "--filter", "gaussian",
                     "--filter-width", "3", "-q"]) == 0
        tex = read_image(out / "textures" / "probe.0003.exr")            # in frame 3's probe frame
        gt = resample_latlong(truth, WIDTH, source_from_target=yaw_matrix(2 * YAW_DEG), supersample=2).image
        errs[masked] = float((np.abs(tex @ LUM - gt @ LUM) * sa)[region].sum() / ((gt @ LUM) * sa)[region].sum())
    # measured (128 px ball, 64 x 32, courtyard, gaussian over 3 frames 40 degrees apart):
    # photographer left in 0.614, masked and filled from frames 2 and 4 0.029
    assert errs[False] > 0.4 and errs[True] < 0.06 and errs[True] < 0.1 * errs[False], errs
