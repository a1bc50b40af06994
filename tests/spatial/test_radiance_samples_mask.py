"""probe.mask in the spatial stage's radiance samples: a held-out pixel gives no ray."""
from __future__ import annotations

import json

import numpy as np
import OpenImageIO as oiio
import pytest

from usdibl.capture.manifest import load_capture
from usdibl.spatial.radiance_samples import radiance_samples
from usdibl_samples.environment import write_environment_capture


def _write_mask(path, mask: np.ndarray) -> None:
    spec = oiio.ImageSpec(mask.shape[1], mask.shape[0], 1, oiio.UINT8)
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), spec)
    out.write_image((mask * 255).astype(np.uint8)[..., None])
    out.close()


@pytest.mark.parametrize("projection", ["mirrorball", "latlong"])
def test_masked_half_gives_no_rays(tmp_path, projection):
    # a world brighter towards +x; the mask hides the image's left half (columns < W/2)
    rng = np.random.default_rng(3)
    env = (1.0 + rng.random((32, 64, 3))).astype(np.float32)
    cap = write_environment_capture(env, tmp_path / "cap", frames=range(1, 2), size=64, projection=projection,
                                    poses=False)
    full = radiance_samples(load_capture(cap.manifest))
    data = json.loads(cap.manifest.read_text())
    h = 64 if projection == "mirrorball" else 32
    mask = np.zeros((h, 64))
    mask[:, :32] = 1.0
    _write_mask(tmp_path / "cap" / "mask.png", mask)
    data["probe"]["mask"] = "mask.png"
    cap.manifest.write_text(json.dumps(data))
    held = radiance_samples(load_capture(cap.manifest))
    # exactly the right half's rays remain: the same rays as the unmasked run, a subset
    assert 0.45 < len(held) / len(full) < 0.55
    full_rows = {tuple(np.round(d, 6)) for d in full.dirs}
    assert all(tuple(np.round(d, 6)) in full_rows for d in held.dirs)
    # none comes from the hidden half: the image's halves see the two x hemispheres (lat-long:
    # u < 0.5 is +x; mirror ball: the disc's left half reflects -x), so every kept ray lies on
    # one side and the dropped ones on the other
    held_rows = {tuple(np.round(d, 6)) for d in held.dirs}
    dropped = np.array([d for d in full.dirs if tuple(np.round(d, 6)) not in held_rows])
    side = -1.0 if projection == "latlong" else 1.0
    assert len(dropped) == len(full) - len(held) > 0
    assert np.all(side * held.dirs[:, 0] > -1e-6)
    assert np.mean(side * dropped[:, 0] < 1e-6) > 0.97
    assert float(held.solid_angle.sum()) < 0.6 * float(full.solid_angle.sum())
