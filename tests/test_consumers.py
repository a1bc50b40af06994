"""Two independent paths to the same radiance: what usdibl writes, read back by a renderer that
reads only USD (usdibl_hydra), against the truth it came from."""

import numpy as np
import pytest
from pxr import Usd, UsdGeom

from usdibl.capture.frames import read_image
from usdibl.capture.manifest import load_capture
from usdibl.probe.latlong import latlong_directions
from usdibl.temporal import TemporalSettings, run_temporal
from usdibl_hydra import radiance_along, render
from usdibl_samples import captures
from usdibl_samples.environment import lookup_latlong, write_environment_capture


def test_room_truth_usda_reproduces_the_generators_panorama(tmp_path):
    # the generator's own panorama at a probe position (1 ray per pixel centre), and the same rays
    # through its truth.usda in the path tracer: emissive textures, rect lights, the far field
    # seen through the window
    cap_path = captures.spatial(tmp_path / "room", grid=(1, 1, 1), res=128, supersample=1)
    cap = load_capture(cap_path if cap_path.name == "capture.json" else cap_path / "capture.json")
    pano = read_image(cap.probe.images[0])
    pos = cap.probe.world_from_probe()[0][:3, 3]
    dirs = latlong_directions(128, 64, np.float64).reshape(-1, 3)
    truth_usda = cap.root / "truth.usda"
    seen = radiance_along(truth_usda, np.tile(pos, (len(dirs), 1)), dirs, spp=1, max_depth=1).reshape(pano.shape)
    rel = np.abs(seen - pano) / np.maximum(pano, 1e-3)
    # identical on the vast majority of pixels; edges of lights and of the window (sub-texel
    # coverage differences between two intersectors) make the rest
    assert np.median(rel) < 1e-4 and np.mean(rel < 0.01) > 0.97, (np.median(rel), np.mean(rel < 0.01))
    # energy: within 0.5%
    assert seen.sum() == pytest.approx(float(pano.sum()), rel=0.005)


def test_temporal_layer_seen_through_a_camera_matches_the_truth(tmp_path, hdri):
    pano = np.array(hdri("courtyard"))
    cap = write_environment_capture(pano, tmp_path / "cap", frames=range(1, 4), size=256, yaw_per_frame_deg=40.0,
                                    gains=[1.0, 2.0, 1.0], supersample=3)
    run_temporal(load_capture(cap.manifest), tmp_path / "out", TemporalSettings(width=256, filter_kind="none"))
    # a wrapper stage: the temporal layer sublayered, plus a camera looking along world +X
    wrapper = Usd.Stage.CreateNew(str(tmp_path / "out" / "shot.usda"))
    wrapper.GetRootLayer().subLayerPaths.append("./temporal.usda")
    wrapper.SetTimeCodesPerSecond(25)
    UsdGeom.SetStageUpAxis(wrapper, "Y")
    cam = UsdGeom.Camera.Define(wrapper, "/Cam")
    cam.CreateFocalLengthAttr(20.0)
    cam.CreateHorizontalApertureAttr(20.0)
    cam.CreateVerticalApertureAttr(20.0)
    UsdGeom.Xformable(cam).AddRotateYOp().Set(-90.0)   # -Z view axis turned to +X
    wrapper.GetRootLayer().Save()
    w, h = 32, 32
    # pixel directions of that camera (looks down -Z, rotated -90 deg about Y)
    px = (np.arange(w) + 0.5) / w * 2 - 1
    py = 1 - (np.arange(h) + 0.5) / h * 2
    xx, yy = np.meshgrid(px, py)
    d_cam = np.stack([xx * 0.5, yy * 0.5, -np.ones_like(xx)], -1)   # tan(half fov) = 10 / 20
    a = np.radians(-90.0)
    rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    d_world = d_cam @ rot.T
    d_world /= np.linalg.norm(d_world, axis=-1, keepdims=True)
    # truth: the panorama area-averaged to the texture's resolution, looked up per pixel
    from usdibl.probe.resample import resample_latlong
    pano256 = resample_latlong(pano, 256, supersample=4).image
    for frame, gain in ((1, 1.0), (2, 2.0), (3, 1.0)):
        img = render(tmp_path / "out" / "shot.usda", camera="/Cam", time=frame, spp=64, res=(w, h)).image
        truth = gain * lookup_latlong(pano256, d_world)
        rel = float(np.abs(img - truth).mean() / truth.mean())
        # the dome's texture, turned by its time-sampled orient (40 deg of yaw per frame), shows the
        # world as it was at each time. Measured 4.1% at frame 1: 3.2% unwarp error (256 px ball) plus
        # the renderer's pixel-footprint averaging against point lookups (2.4% at 64 spp); a wrong
        # axis or a stale texture gives > 100%
        assert rel < 0.07, (frame, rel)
        assert img.mean() == pytest.approx(truth.mean(), rel=0.03)
