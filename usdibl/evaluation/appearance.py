"""Appearance under a lighting stage: a glossy sphere's pixels, and side-by-side renders.

The test objects (:class:`usdibl.usd.evaluation_stage.TestObject`: diffuse spheres at the
evaluation positions, one glossy metallic sphere) are put into an evaluation stage that
sublayers the lighting under test (truth, spatial or single probe) and rendered by
``usdibl_hydra``; the truth scene's pixels are the reference.

References
----------
Unger, J., Kronander, J., Larsson, P., Gustavson, S., Ynnerman, A. (2013). Temporally and
spatially varying image based lighting using HDR-video. EUSIPCO 2013, section 5 (renders under spatially varying and single-probe IBL).
"""
from __future__ import annotations

import math
import os
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..capture.colour import WORKING_SPACE, luminance_weights
from .irradiance import EVAL_POSITIONS

__all__ = ["GLOSSY", "look_at", "glossy_appearance", "tonemap", "render_side_by_side"]

#: the glossy test object: centre, radius, roughness (metallic 1, albedo 0.9)
GLOSSY = {"centre": (1.6, 1.2, -0.9), "radius": 0.25, "roughness": 0.25}
#: the glossy sphere's camera: its offset from the sphere's centre (m; 1.2 m away, a little above)
_GLOSSY_EYE_OFFSET = (-1.0, 0.3, 0.6)
#: half the horizontal field of view of the glossy sphere's camera (degrees): the sphere fills it
_GLOSSY_HALF_FOV_DEG = 12.0
#: the side-by-side view: eye and target (m) and half the horizontal field of view (degrees),
#: chosen so every test object of :data:`EVAL_POSITIONS` and the glossy sphere are in frame
_VIEW_EYE, _VIEW_TARGET, _VIEW_HALF_FOV_DEG = (0.3, 1.6, 2.3), (-0.6, 1.2, -1.0), 40.0
#: radius of the diffuse test spheres in the side-by-side view (m)
_DIFFUSE_RADIUS = 0.12
#: bounces the renders follow: the glossy lobe, then the room (more adds noise, not accuracy)
_MAX_DEPTH = 3
#: the exposure of the side-by-side images puts the truth's median luminance at this mid grey
_MID_GREY = 0.18
#: the camera's prim in an evaluation stage
_CAMERA = "/World/TestObjects/Camera"


def look_at(eye: Sequence[float], target: Sequence[float], up: Sequence[float] = (0.0, 1.0, 0.0)) -> np.ndarray:
    """world_from_camera (4, 4) of a camera at ``eye`` looking at ``target`` (down its -Z)."""
    e, t_, u = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    z = e - t_
    z /= np.linalg.norm(z)
    x = np.cross(u, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, z, e
    return m


def _eval_stage(base: Path, work: Path, name: str, objects, camera) -> Path:
    from ..usd.evaluation_stage import write_evaluation_stage
    from ..usd.stage import Provenance, relative_asset_path

    path = work / f"{name}.usda"
    return write_evaluation_stage(path, relative_asset_path(base, path), objects, camera,
                                  Provenance(command="usdibl bench spatial (evaluation stage)"))


def _render_three(stages: dict[str, str | os.PathLike], work: Path, prefix: str, objects, camera, *,
                  spp: int, res: tuple[int, int], seed: int, threads: int | None) -> dict[str, np.ndarray]:
    """The objects under each lighting stage (``key -> stage``), rendered from ``camera``."""
    from usdibl_hydra import render

    images = {}
    for key, base in stages.items():
        st = _eval_stage(Path(base).resolve(), work, f"{prefix}_{key}", objects, camera)
        images[key] = render(st, camera=_CAMERA, spp=spp, res=res, seed=seed, threads=threads,
                             max_depth=_MAX_DEPTH).image
    return images


def _sphere_mask(cam, eye: np.ndarray, centre: np.ndarray, radius: float, res: int, f: float) -> np.ndarray:
    """Pixels whose camera ray hits the sphere, eroded by one pixel (no silhouette pixels)."""
    from scipy import ndimage

    m = cam.world_from_camera
    yy, xx = np.mgrid[0:res, 0:res] + 0.5
    d_cam = np.stack([(xx - res / 2) / f, -(yy - res / 2) / f, -np.ones_like(xx)], axis=-1).reshape(-1, 3)
    d = d_cam @ m[:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    oc = eye - centre
    b = d @ oc
    disc = b * b - (oc @ oc - radius ** 2)
    mask = (disc > 0).reshape(res, res)
    # keep away from the silhouette (pixel footprint straddles sphere and background)
    return ndimage.binary_erosion(mask, iterations=1)


def glossy_appearance(truth_stage: str | os.PathLike, spatial_stage_path: str | os.PathLike,
                      single_stage_path: str | os.PathLike, work_dir: str | os.PathLike, *, res: int = 64,
                      spp: int = 64, seed: int = 0, threads: int | None = None,
                      working_space: str = WORKING_SPACE) -> dict[str, Any]:
    """Appearance of a glossy sphere (metallic, roughness 0.25): rendered pixels vs the truth scene.

    A camera 1.2 m from the sphere looks at it; the error is the mean relative luminance
    difference over the pixels that see the sphere (the same in the three renders), and the
    relative error of the sphere's mean luminance.
    """
    from ..usd.evaluation_stage import TestObject
    from ..usd.spatial_layer import CameraSpec

    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    c = np.asarray(GLOSSY["centre"], dtype=np.float64)
    eye = c + np.array(_GLOSSY_EYE_OFFSET)
    f = res / (2.0 * math.tan(math.radians(_GLOSSY_HALF_FOV_DEG)))
    cam = CameraSpec("Camera", res, res, f, f, res / 2, res / 2, look_at(eye, c))
    ob = TestObject("glossy", tuple(c.tolist()), GLOSSY["radius"], (0.9, 0.9, 0.9), GLOSSY["roughness"], 1.0)
    imgs = _render_three({"truth": truth_stage, "spatial": spatial_stage_path, "single": single_stage_path},
                         work, "glossy", [ob], cam, spp=spp, res=(res, res), seed=seed, threads=threads)
    mask = _sphere_mask(cam, eye, c, GLOSSY["radius"], res, f)
    w = luminance_weights(working_space)
    ya = imgs["truth"][mask] @ w
    out: dict[str, Any] = {"pixels": int(mask.sum()), "res": res, "spp": spp, **GLOSSY}
    for key in ("spatial", "single"):
        yb = imgs[key][mask] @ w
        out[f"{key}_pixel_error"] = float(np.mean(np.abs(yb - ya) / np.maximum(ya, 1e-6)))
        out[f"{key}_mean_error"] = float(abs(yb.mean() - ya.mean()) / max(ya.mean(), 1e-9))
    out["images"] = {k: v for k, v in imgs.items()}
    return out


def tonemap(image: np.ndarray, exposure: float = 0.0, working_space: str = WORKING_SPACE) -> np.ndarray:
    """8-bit sRGB of a linear image through OpenColorIO (built-in CG config, ACES 2.0 SDR view)."""
    import PyOpenColorIO as ocio

    from ..capture.colour import builtin_config, canonical_name

    t = ocio.DisplayViewTransform(src=canonical_name(working_space), display="sRGB - Display",
                                  view="ACES 2.0 - SDR 100 nits (Rec.709)")
    proc = builtin_config().getProcessor(t).getDefaultCPUProcessor()
    x = np.ascontiguousarray(np.clip(np.nan_to_num(image[..., :3]) * 2.0 ** exposure, 0, 1e4), dtype=np.float32)
    proc.applyRGB(x.reshape(-1, 3))
    return (np.clip(x, 0, 1) * 255 + 0.5).astype(np.uint8)


def _write_png(path: Path, rgb8: np.ndarray) -> None:
    import OpenImageIO as oiio

    path.parent.mkdir(parents=True, exist_ok=True)
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(rgb8.shape[1], rgb8.shape[0], 3, "uint8"))
    out.write_image(np.ascontiguousarray(rgb8))
    out.close()


def render_side_by_side(truth_stage: str | os.PathLike, spatial_stage_path: str | os.PathLike,
                        single_stage_path: str | os.PathLike, work_dir: str | os.PathLike, out_png: str | os.PathLike,
                        *, res: tuple[int, int] = (320, 240), spp: int = 64, seed: int = 0,
                        threads: int | None = None, working_space: str = WORKING_SPACE) -> dict[str, Any]:
    """Render the test objects lit by the truth, spatial and single-probe stages from one camera.

    Diffuse spheres at the evaluation positions and the glossy sphere; the three images are
    tone-mapped through OpenColorIO with one exposure and written side by side (truth | spatial
    | single probe) to ``out_png``.
    """
    from ..usd.evaluation_stage import TestObject
    from ..usd.spatial_layer import CameraSpec

    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    w, h = res
    f = w / (2.0 * math.tan(math.radians(_VIEW_HALF_FOV_DEG)))
    cam = CameraSpec("Camera", w, h, f, f, w / 2, h / 2, look_at(_VIEW_EYE, _VIEW_TARGET))
    objs = [TestObject(f"diffuse_{n}", tuple(p), _DIFFUSE_RADIUS) for n, (p, _) in EVAL_POSITIONS.items()]
    objs.append(TestObject("glossy", GLOSSY["centre"], GLOSSY["radius"], (0.9, 0.9, 0.9), GLOSSY["roughness"], 1.0))
    t = time.perf_counter()
    images = _render_three({"truth": truth_stage, "spatial": spatial_stage_path, "single": single_stage_path},
                           work, "view", objs, cam, spp=spp, res=res, seed=seed, threads=threads)
    # one exposure for all three: the truth's median luminance to mid grey
    y = images["truth"] @ luminance_weights(working_space)
    exposure = float(np.log2(_MID_GREY / max(np.median(y), 1e-6)))
    strip = np.concatenate([tonemap(images[k], exposure, working_space) for k in ("truth", "spatial", "single")],
                           axis=1)
    _write_png(Path(out_png), strip)
    return {"png": str(out_png), "res": list(res), "spp": spp, "exposure": exposure,
            "seconds": time.perf_counter() - t}
