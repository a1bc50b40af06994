"""``make demo``: the main job on built-in sample data, no arguments needed.

A synthetic HDR-video light probe is rendered from the built-in CC0 panorama (a mirror ball
yawing slowly while the light flickers), then the temporal stage turns it into a time-sampled
USD dome light; then the synthetic room's translation-stage capture goes through the focal
volume to extracted area lights, compared with the room's truth, and (full demo only) through the
whole spatial stage: room geometry with reprojected HDR textures, the lights and the far field in
``OUT/spatial/spatial.usda``; then (full demo only) the joined spatio-temporal model of a take
during which the practicals change, ``OUT/spatiotemporal/spatiotemporal.usda``. The demo reports where the
layers are and what they hold (``say`` receives each
line as it is made; the CLI prints them).
"""
from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Callable

import numpy as np

__all__ = ["run_demo", "sample_panorama_path"]

log = logging.getLogger(__name__)

#: The demo's sub-folders in OUT that hold a stage's output, and that stage (OUT's ownership
#: record reserves them, so a rerun's stages may write there and nothing else may).
DEMO_OUTPUTS = {"temporal": "temporal", "focal": "focal", "spatial": "spatial", "spatiotemporal": "spatial"}
#: Every top-level name the demo writes in OUT (its ownership record lists them).
DEMO_ENTRIES = ("capture", "room", "take", *DEMO_OUTPUTS)
#: Probe-video frames of the demo's time-varying take (usdibl_samples.lit_room_video): a light
#: switched off for the middle third, one dimmed, one changing colour.
TAKE_FRAMES = 24
#: Paths per pixel of the take's interreflecting truth (path traced by usdibl_hydra): 8 keeps the
#: demo's take near a minute on the shared 2-vCPU machine (docs/reflectance.md has the cost and noise).
TAKE_TRUTH_SPP = 8


def sample_panorama_path(name: str = "courtyard.exr") -> Path:
    """The built-in CC0 panorama (shipped in usdibl_samples)."""
    import usdibl_samples

    here = Path(usdibl_samples.__file__).resolve().parent
    for candidate in (here / "data" / name,):
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(f"built-in sample panorama {name} not found next to {here}")


def _temporal_demo(out: Path, quick: bool, emit: Callable[[str], None]) -> None:
    """A yawing, flickering mirror-ball capture of the built-in panorama -> the temporal stage."""
    from .capture.frames import read_image
    from .capture.manifest import load_capture
    from .temporal import TemporalSettings, run_temporal
    from .usd.summary import summarize_dome_stage
    from usdibl_samples.environment import write_environment_capture

    pano = read_image(sample_panorama_path())
    n = 8 if quick else 25
    gains = 1.0 + 0.25 * (np.arange(n) >= n // 2)  # a light switched on half-way
    cap = write_environment_capture(pano, out / "capture", frames=range(1001, 1001 + n), size=256 if quick else 512,
                                    yaw_per_frame_deg=2.0, gains=gains, supersample=2, name="demo_probe")
    emit(f"capture: {cap.manifest} ({n} mirror-ball frames, {256 if quick else 512} px, yawing 2 deg/frame, "
         f"light +25% from frame {1001 + n // 2})")
    res = run_temporal(load_capture(cap.manifest), out / "temporal", TemporalSettings(width=256 if quick else 512),
                       command="usdibl demo", show_progress=True)
    d = summarize_dome_stage(res.layer)
    emit(f"USD: {res.layer}")
    emit(f"  {d.prim_path} ({d.type_name}, API schemas {list(d.api_schemas)})")
    emit(f"  inputs:texture:file: {d.texture_samples} time samples "
         f"({res.frames[0]}..{res.frames[-1]} at {d.time_codes_per_second:g} fps), textures in "
         f"{res.layer.parent / 'textures'}")
    emit(f"  usdibl:sh:coefficients: order {d.sh_order}, {d.sh_samples} time samples; "
         f"xformOp:orient follows the probe's yaw")
    emit(f"  UsdValidation: {d.errors} errors, {d.warnings} warnings; "
         f"pixel policy repaired {res.pixel_report.total} values; {res.wall_seconds:.1f} s")
    emit(f"look at it: usdview {res.layer}")


def _focal_demo(out: Path, quick: bool, emit: Callable[[str], None]):
    """The synthetic room's translation-stage capture -> focal volume + extracted lights,
    compared with the room's truth; returns the room's capture."""
    from .capture.manifest import load_capture
    from .spatial.focal_stage import FocalSettings, run_focal
    from usdibl_samples import captures

    room = captures.spatial(out / "room", res=128 if quick else 256)
    room_cap = load_capture(room if room.name == "capture.json" else room / "capture.json")
    emit(f"capture: {room_cap.path} ({len(room_cap.probe.frames)} lat-long panoramas on a 1.5 m grid in a "
         f"6 x 3 x 5 m room with two area lights and a window)")
    fres = run_focal(room_cap, out / "focal", FocalSettings(stride=2 if quick else 1), command="usdibl demo")
    truths = json.loads((room_cap.root / "truth.json").read_text())["lights"]
    emit(f"USD: {fres.volume_layer} (focal volume, {fres.voxels} voxels, OpenVDB {fres.volume_vdb.name}) and "
         f"{fres.lights_layer}")
    for light in fres.extraction.lights:
        err = min(float(np.linalg.norm(light.centre - np.asarray(t["centre"]))) for t in truths)
        emit(f"  {light.describe()}; {err * 1000:.1f} mm from the nearest true light")
    emit(f"  {len(fres.extraction.lights)} light(s) extracted of {len(truths)} in the truth; {fres.wall_seconds:.1f} s")
    return room_cap


def _spatial_demo(out: Path, room_cap, emit: Callable[[str], None]) -> None:
    """The whole spatial stage on the room: geometry, reprojected radiance textures, far field."""
    from .spatial.spatial_stage import SpatialSettings, run_spatial
    from .usd.summary import summarize_layer

    sres = run_spatial(room_cap, out / "spatial", SpatialSettings(), command="usdibl demo")
    layer = summarize_layer(sres.layer)
    emit(f"USD: {sres.layer} ({sres.summary.split('(', 1)[1].rsplit(';', 1)[0]})")
    emit(f"  sublayers {', '.join(layer.sublayers)}; UsdValidation: {layer.errors} errors; {sres.wall_seconds:.1f} s")
    emit(f"look at it: usdview {sres.layer}")


def _spatiotemporal_demo(out: Path, emit: Callable[[str], None]) -> None:
    """Issue 15's joined model: a static spatial capture of a room plus a probe video of the
    same set during a take (a light switched off and on, a dimmer ramp, a colour change) ->
    the spatial stage, then each extracted light's intensity and colour tracked per frame."""
    from .capture.manifest import load_capture
    from .spatial.spatial_stage import SpatialSettings, run_spatial
    from .usd.light_tracks import track_lights
    from usdibl_samples.lit_room_video import lit_room_video

    static, take = lit_room_video(out / "take", frames=TAKE_FRAMES, truth="interreflecting", spp=TAKE_TRUTH_SPP)
    emit(f"capture: {static} (static) and {take} ({TAKE_FRAMES}-frame probe video of the take: one light off for "
         f"a third of it, one dimmed, one changing colour, the sky dimming; a reflectance room path traced by "
         f"usdibl_hydra, so the walls respond to the lights)")
    sres = run_spatial(load_capture(static), out / "spatiotemporal", SpatialSettings(surfaces="both"),
                       command="usdibl demo")
    tracking, entry = track_lights(out / "spatiotemporal", take, surfaces="both")
    varying = tracking.varying
    emit(f"USD: {entry} (the tracks over {sres.layer.name}: {len(tracking.tracks)} light(s) tracked over "
         f"{len(tracking.frames)} frames, {len(varying)} varying{': ' + ', '.join(varying) if varying else ''})")
    truth = json.loads((Path(take).parent / "truth.json").read_text())
    true_centres = {t["name"]: np.asarray(t["centre"]) for t in truth["lights"]}
    true_scale = {k: np.asarray(v["scale"], dtype=np.float64) for k, v in truth["light_tracks"]["lights"].items()}
    centres = {light.name: np.asarray(light.centre) for light in sres.lights}
    for track in tracking.tracks:
        if track.name not in centres:
            continue
        name = min(true_centres, key=lambda k: float(np.linalg.norm(true_centres[k] - centres[track.name])))
        err = float(np.max(np.abs(track.scale - true_scale[name])))
        emit(f"  {track.name} = {name} ({truth['light_tracks']['lights'][name]['role']}): intensity scale "
             f"{track.scale.min():.2f}..{track.scale.max():.2f}, worst error {err:.3f} against the truth"
             f"{'' if track.varies else ' (constant: no time samples)'}")
    emit(f"  {len(truth['lights']) - len(tracking.tracks)} of the take's {len(truth['lights'])} lights were not "
         f"extracted by the spatial stage (issue 12's detection), so they are not tracked")
    emit(f"look at it: usdview {entry} (variant set 'surfaces' on /World/Geometry: reflectance lets the "
         f"renderer bounce the changing lights, emissive keeps the captured radiance)")


def run_demo(out: Path, quick: bool = False, say: Callable[[str], None] | None = None) -> list[str]:
    """Run the demo into ``out``; returns its report lines (each also given to ``say``).

    ``quick``: smaller captures, and the whole spatial stage is skipped. OUT must be new, empty
    or an earlier demo output (its ownership record says so), and must not lie inside another
    run's output: the demo overwrites its captures in place.

    Raises
    ------
    OutputError
        Before any work, when OUT is not the demo's to write.
    """
    lines: list[str] = []

    def emit(text: str) -> None:
        lines.append(text)
        if say is not None:
            say(text)

    from .io.staging import check_own_folder, write_folder_record

    out = Path(out)
    check_own_folder(out, stage="demo")
    write_folder_record(out, stage="demo", entries=DEMO_ENTRIES, outputs=DEMO_OUTPUTS)
    _temporal_demo(out, quick, emit)
    room_cap = _focal_demo(out, quick, emit)
    if not quick:
        _spatial_demo(out, room_cap, emit)
        _spatiotemporal_demo(out, emit)
    return lines
