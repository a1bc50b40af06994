"""``usdibl preview STAGE -o sheet.png``: a contact sheet of what a stage holds, from its USD alone.

Rows, top to bottom, for what the stage has:

1. each dome light's first, middle and last texture over time (one exposure: the light's
   change over the shot shows);
2. the area lights with their textures (radiance = texture x intensity x 2^exposure x color;
   a light without a texture is a swatch of its colour, its aspect that of the light), each
   with its own exposure, beside it the focal volume's slice through its brightest voxel
   (the ``.vdb`` the stage's UsdVol references);
3. the reconstructed room, rendered by usdibl_hydra from the stage's first camera or, with
   none, from where the capture's probes stood (a spatial output's /World/Capture/Probes;
   level, wide), or else the renderer's default view (outside the bounds, three-quarter, see
   :meth:`usdibl_hydra.scene.Scene.default_camera`).

STAGE may be a USD file or a usdibl output folder (its ``spatial.usda``, or else its
``temporal.usda``, ``lights.usda`` and ``volume.usda`` together). The tone mapping is
:mod:`usdibl.preview.tone` (OCIO, ACES 2.0 SDR on an sRGB display).
"""
from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any

import numpy as np

from .outputs import check_output_file

__all__ = ["add_parsers", "preview_stage", "FOLDER_LAYERS", "RENDER_RES", "RENDER_SPP"]

log = logging.getLogger("usdibl.cli")

#: The layers of a usdibl output folder a preview reads: the spatial root composes the rest;
#: without it, the temporal dome and the focal stage's lights and volume.
FOLDER_LAYERS = (("spatial.usda",), ("temporal.usda", "lights.usda", "volume.usda"))
#: Render of the room: 192 x 128 pixels at 16 paths each, a few seconds on two cores (usdibl
#: bench render: 3.2e5 paths/s per core), enough to recognise walls, furniture and light.
RENDER_RES = (192, 128)
RENDER_SPP = 16
#: Lens of the view from the probes (36 mm aperture): 12 mm, 113 degrees across, most of a
#: room's far wall, floor and ceiling in one image.
INSIDE_FOCAL_MM = 12.0
#: Edge (pixels) of the swatch drawn for a light without a texture.
SWATCH = 32


def _layers(stage: str) -> list[Path]:
    from ..errors import StageError

    p = Path(stage)
    if p.is_file():
        return [p]
    if p.is_dir():
        for names in FOLDER_LAYERS:
            found = [p / n for n in names if (p / n).is_file()]
            if found:
                return found
        raise StageError(f"{p}: holds none of {', '.join(n for g in FOLDER_LAYERS for n in g)} to preview")
    raise StageError(f"{p}: no such USD file or output folder")


def _light_tile(light: dict[str, Any]) -> np.ndarray:
    from ..io.images import read_image

    scale = np.asarray(light["scale"], np.float32)
    if light["texture"] is not None:
        return read_image(light["texture"]) * scale
    w, h = float(light.get("width", 1.0)), float(light.get("height", 1.0))
    shape = (max(1, int(SWATCH * min(h / w, 1.0))), max(1, int(SWATCH * min(w / h, 1.0))), 3)
    return np.broadcast_to(scale, shape).astype(np.float32)


def _render(layer: Path, spp: int, res: tuple[int, int], probes: list,
            up_axis: str) -> tuple[np.ndarray, str] | None:
    """The room through the stage's first camera; with none, from inside where the probes
    stood (their centroid, looking level along -Z, or +Y on a Z-up stage: the room as the
    probe saw it), else the renderer's default view from outside."""
    import tempfile

    try:
        from usdibl_hydra import render
    except ImportError:  # the renderer is an optional package
        log.warning("preview: usdibl_hydra is not installed; the room is not rendered")
        return None
    from ..usd.preview_read import write_view_layer

    with tempfile.TemporaryDirectory(prefix="usdibl-preview-") as tmp:
        target, view = str(layer), "camera"
        if not _has_camera(layer):
            view = "default"
            if probes:
                forward = (0.0, 1.0, 0.0) if up_axis == "Z" else (0.0, 0.0, -1.0)
                target = write_view_layer(layer, Path(tmp) / "view.usda", np.mean(np.asarray(probes), axis=0),
                                          forward, up_axis, focal_mm=INSIDE_FOCAL_MM)
                view = "probes"
        return render(target, spp=spp, res=res, max_depth=3).image, view


def _has_camera(layer: Path) -> bool:
    from ..usd.preview_read import has_camera

    return has_camera(layer)


def preview_stage(stage: str, *, render_room: bool = True, spp: int = RENDER_SPP,
                  res: tuple[int, int] = RENDER_RES) -> tuple[np.ndarray, dict[str, Any]]:
    """The contact sheet of ``stage`` (display RGB in [0, 1]) and what it shows."""
    from ..errors import StageError
    from ..preview import lights_sheet, row, stack, temporal_sheet, to_display, volume_tile
    from ..preview.stages import read_tiles
    from ..usd.preview_read import read_preview_inputs

    rows, shown = [], {"layers": [], "dome_frames": [], "lights": [], "volume": None, "render": None}
    volume = None
    for layer in _layers(stage):
        rec = read_preview_inputs(layer)
        shown["layers"].append(str(layer))
        for dome in rec["domes"]:
            if dome["frames"]:
                rows.append(temporal_sheet(read_tiles([f for _, f in dome["frames"]])))
                shown["dome_frames"].append({"prim": dome["prim"], "times": [t for t, _ in dome["frames"]]})
        tiles = [_light_tile(x) for x in rec["lights"]]
        shown["lights"] += [x["prim"] for x in rec["lights"]]
        if rec["volume_vdb"] and volume is None:
            from ..spatial.focal_volume import read_focal_volume_vdb

            volume = volume_tile(read_focal_volume_vdb(rec["volume_vdb"]), rec["up_axis"])
            shown["volume"] = rec["volume_vdb"]
        if tiles:
            rows.append(lights_sheet(tiles))
        if render_room and rec["geometry"] and shown["render"] is None:
            done = _render(layer, spp, res, rec["probes"], rec["up_axis"])
            if done is not None:
                rows.append(row([to_display(done[0])], res[1]))
                shown["render"] = {"layer": str(layer), "spp": spp, "res": list(res), "view": done[1]}
    if volume is not None:
        rows.append(lights_sheet([], volume=volume))
    if not rows:
        raise StageError(f"{stage}: nothing to preview (no dome texture, light, focal volume or geometry)")
    return stack(rows), shown


def _cmd_preview(args: argparse.Namespace) -> int:
    from ..preview import write_png

    out = check_output_file(args.output, suffixes=(".png",), inputs=_layers(args.stage))
    sheet, shown = preview_stage(args.stage, render_room=not args.no_render, spp=args.spp)
    write_png(out, sheet)
    print(f"wrote {out} ({sheet.shape[1]}x{sheet.shape[0]}: {len(shown['dome_frames'])} dome(s), "
          f"{len(shown['lights'])} light(s), {'a' if shown['volume'] else 'no'} focal-volume slice, "
          f"{'a' if shown['render'] else 'no'} render)")
    args.json_summary = {"output": str(out.absolute()), "width": sheet.shape[1], "height": sheet.shape[0], **shown}
    return 0


def add_parsers(sub: Any) -> None:
    """Add ``preview`` to the ``usdibl`` sub-command parser."""
    from .args import positive_int

    p = sub.add_parser("preview", help="contact sheet PNG of a stage: dome over time, lights, room, volume slice",
                       description="Draw what a stage holds, read from its USD only: each dome's first, middle and "
                                   "last frame, the area lights with their textures, the focal-volume slice, and "
                                   "the room rendered by usdibl_hydra from the stage's camera or a default view. "
                                   "Tone-mapped through OpenColorIO (ACES 2.0 SDR, sRGB display).")
    p.add_argument("stage", help="USD file, or a usdibl output folder")
    p.add_argument("-o", "--output", required=True, help="the PNG to write")
    p.add_argument("--spp", type=positive_int, default=RENDER_SPP, help=f"paths per pixel of the render; default "
                                                                         f"{RENDER_SPP}")
    p.add_argument("--no-render", action="store_true", help="leave the room render out (fast)")
    p.set_defaults(func=_cmd_preview)
