"""What the spatial stage is measured against: the single-probe dome, and its input variants.

:func:`single_probe_stage` is traditional IBL, one dome from the capture's panorama nearest the
centre (the baseline of the paper's comparison); :func:`no_frames_copy` is the same capture
without its ordinary HDR frames (geometry then comes from the focal volume alone).

References
----------
Unger, J., Kronander, J., Larsson, P., Gustavson, S., Ynnerman, A. (2013). Temporally and
spatially varying image based lighting using HDR-video. EUSIPCO 2013, section 5.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import CaptureError

__all__ = ["single_probe_stage", "no_frames_copy"]


def single_probe_stage(capture, out_dir: str | os.PathLike, centre: Sequence[float] | None = None) -> Path:
    """Traditional IBL: a dome from the capture's single panorama nearest ``centre``.

    ``centre`` defaults to the centre of the probe positions (the room centre for the sample
    captures). Writes ``out_dir/single_probe.usda`` whose dome reads the panorama in place.

    Raises
    ------
    CaptureError
        When the capture's probe images are not lat-long panoramas.
    """
    from ..usd.spatial_layer import write_single_probe_layer
    from ..usd.stage import Provenance, file_digest, relative_asset_path

    poses = np.asarray(capture.probe.world_from_probe(), dtype=np.float64)
    pos = poses[:, :3, 3]
    c = pos.mean(axis=0) if centre is None else np.asarray(centre, dtype=np.float64)
    k = int(np.argmin(np.linalg.norm(pos - c, axis=1)))
    if capture.probe.projection != "latlong":
        raise CaptureError("the single-probe baseline needs lat-long panoramas")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "single_probe.usda"
    img = capture.probe.images[k]
    prov = Provenance(command="usdibl bench spatial (single-probe baseline)",
                      parameters={"frame": int(capture.probe.frames[k]), "position": pos[k].tolist()},
                      inputs={str(img.name): file_digest(img)})
    return write_single_probe_layer(path, relative_asset_path(img, path), poses[k], prov,
                                    up_axis=capture.up_axis, meters_per_unit=capture.meters_per_unit)


def no_frames_copy(capture_dir: str | os.PathLike, out_dir: str | os.PathLike) -> Path:
    """A copy of a capture manifest with the ordinary frames removed (images referenced in place).

    Returns the new ``out_dir/capture.json``.
    """
    capture_dir, out_dir = Path(capture_dir), Path(out_dir)
    data = json.loads((capture_dir / "capture.json").read_text())
    data["cameras"] = []
    pr = data["probe"]
    pr["images"] = os.path.relpath(capture_dir / pr["images"], out_dir) if isinstance(pr["images"], str) else [
        os.path.relpath(capture_dir / p, out_dir) for p in pr["images"]]
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "capture.json").write_text(json.dumps(data, indent=1))
    return out_dir / "capture.json"
