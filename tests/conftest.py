"""Shared fixtures: the real CC0 HDR panoramas bundled with usdibl_samples (samples/usdibl_samples/data)."""
from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest

from usdibl_samples.panoramas import panorama_path


@lru_cache(maxsize=8)
def _load(name: str) -> np.ndarray:
    from usdibl.capture.frames import read_image

    img = read_image(panorama_path(name))
    img.setflags(write=False)
    return img


@pytest.fixture(scope="session")
def hdri():
    """hdri(name) -> (512, 1024, 3) float32 world lat-long (read-only)."""
    return _load


@pytest.fixture(scope="session")
def courtyard_small(hdri):
    """The courtyard panorama area-downsampled to 256 x 128 (a fast ground truth)."""
    from usdibl.probe.resample import resample_latlong

    img = resample_latlong(np.array(hdri("courtyard")), 256, supersample=4).image
    img.setflags(write=False)
    return img
