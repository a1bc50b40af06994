"""Render usdibl's temporal layer with Hydra Storm (usdview's renderer), headless.

Runs under the Python of the ``.venv-interop`` virtualenv (Blender's ``bpy`` wheel, whose
bundled USD includes Storm, ``UsdImagingGL`` and ``UsdAppUtils.FrameRecorder``)::

    .venv-interop/bin/python tools/interop/storm.py --layer demo-out/temporal/temporal.usda \\
        --out build/interop/storm --width 256

The GL context is Mesa's llvmpipe through EGL (``egl_context.py``, ctypes only): OpenGL 4.5,
compatibility profile, no X server. ``FrameRecorder`` is usdrecord's engine: the camera
light is off, the dome is visible to the camera, colour correction is disabled, so the
colour AOV holds linear radiance. Storm's colour AOV is half float; the EXR it writes is
therefore half float (enough here: the demo's textures peak under 40 nits, far from 65504).
Views: the layer's first and last time code, then the ``poleZ_exposure1`` probe of
``scene.probes``. Writes ``<out>/storm.<view>.exr`` and ``<out>/storm.json`` (GL/USD
versions, timings, what the stage held at each time: the resolved dome texture and
orientation).

With ``--room-views VIEWS.json`` (written by ``scene.py room-views``) it renders the spatial
stage's views instead, through the room camera (``scene.ROOM``), at the default time code (the
spatial layer is static), with the same settings; ``storm.json`` then also records what the
stage holds that Storm is handed (lights, meshes, volumes, payloads, purposes)::

    .venv-interop/bin/python tools/interop/storm.py --layer demo-out/spatial/spatial.usda \
        --room-views build/interop/spatial/views.json --out build/interop/spatial/storm --width 384
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

# This folder holds cycles.py, named like Blender's Cycles add-on (module ``cycles``): keep it
# off the front of sys.path while bpy enables its add-ons on import, then put it back.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _HERE]
import bpy as _bpy  # noqa: E402,F401
sys.path.append(_HERE)
import bpy_env  # noqa: E402
import scene  # noqa: E402


INCLUDED_PURPOSES = ["default", "render"]


def make_recorder(width: int, info: dict):
    """usdrecord's engine with the interop settings (camera light off, dome visible, no colour
    correction). One FrameRecorder per stage: its UsdImagingGL engine populates from the first
    stage it records and keeps showing that stage when Record is handed another one."""
    from pxr import UsdAppUtils

    rec = UsdAppUtils.FrameRecorder("HdStormRendererPlugin", True)
    rec.SetImageWidth(width)
    rec.SetComplexity(1.0)
    rec.SetColorCorrectionMode("disabled")
    rec.SetCameraLightEnabled(False)
    rec.SetDomeLightVisibility(True)
    rec.SetIncludedPurposes(INCLUDED_PURPOSES)
    info["renderer"] = str(rec.GetCurrentRendererId())
    return rec


def record_view(layer: str, tmp: str, out_dir: str, name: str, t, overrides, width: int, info: dict,
                rig=None, deactivate=()):
    """Write the wrapper for one view, record it with a fresh recorder; returns (stage, seconds, exr)."""
    from pxr import Usd, UsdGeom

    wrapper = os.path.join(tmp, f"interop_{name}.usda")
    scene.write_wrapper(layer, wrapper, overrides, rig=rig or scene.DOME, deactivate=deactivate)
    stage = Usd.Stage.Open(wrapper)
    cam = UsdGeom.Camera(stage.GetPrimAtPath(scene.CAMERA))
    out = os.path.join(os.path.abspath(out_dir), f"storm.{name}.exr")
    t1 = time.perf_counter()
    rec = make_recorder(width, info)
    ok = rec.Record(stage, cam, Usd.TimeCode.Default() if t is None else Usd.TimeCode(t), out)
    dt = time.perf_counter() - t1
    if not ok or not os.path.isfile(out):
        raise SystemExit(f"storm: FrameRecorder.Record failed for {name} at time {t} ({out})")
    del rec
    return stage, dt, out


def stage_contents(stage) -> dict:
    """What the composed wrapper holds that Storm is handed (counted with the purposes it draws)."""
    from pxr import Usd, UsdGeom

    out = {"by_type": {}, "not_drawn_purpose": [], "payloads": [], "inactive": [], "unregistered_api_schemas": []}
    for prim in Usd.PrimRange.Stage(stage, Usd.PrimAllPrimsPredicate):
        if not prim.IsActive():
            out["inactive"].append(str(prim.GetPath()))
            continue
        authored = prim.GetMetadata("apiSchemas")
        if authored:
            applied = set(prim.GetAppliedSchemas())
            for name in authored.ApplyOperations([]):
                if name not in applied and name not in out["unregistered_api_schemas"]:
                    out["unregistered_api_schemas"].append(str(name))
        if prim.HasAuthoredPayloads():
            out["payloads"].append({"path": str(prim.GetPath()), "loaded": prim.IsLoaded(),
                                    "type": str(prim.GetTypeName())})
        t = str(prim.GetTypeName())
        if not t:
            continue
        img = UsdGeom.Imageable(prim)
        purpose = str(img.ComputePurpose()) if img else "default"
        if purpose not in INCLUDED_PURPOSES and (prim.IsA(UsdGeom.Gprim) or t == "Volume"):
            out["not_drawn_purpose"].append(f"{prim.GetPath()} ({t}, purpose {purpose})")
        out["by_type"][t] = out["by_type"].get(t, 0) + 1
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--layer", required=True, help="usdibl layer to sublayer (e.g. demo-out/temporal/temporal.usda)")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--times", type=float, nargs="*", help="default: the layer's first and last time code")
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--probes", nargs="*", default=["poleZ_exposure1"],
                    help="probe views of scene.probes to render too (default: poleZ_exposure1)")
    ap.add_argument("--room-views", help="JSON of scene.room_views: render the spatial views (room camera)")
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    bpy_env.import_bpy_and_pxr()
    from egl_context import EGLContext
    from pxr import UsdGeom, UsdImagingGL

    layer = os.path.abspath(args.layer)
    os.makedirs(args.out, exist_ok=True)
    ctx = EGLContext(4, 5)
    info = {"consumer": "Hydra Storm (UsdAppUtils.FrameRecorder, usdrecord's engine)",
            "usd": bpy_env.usd_version(), "gl": ctx.describe(),
            "renderer_plugins": [str(p) for p in UsdImagingGL.Engine.GetRendererPlugins()],
            "settings": {"camera_light": False, "dome_light_visible": True, "color_correction": "disabled",
                         "complexity": 1.0, "width": args.width, "aov": "color (half float)"},
            "layer_timing": scene.layer_timing(layer), "views": []}
    print(f"storm: USD {info['usd']}, EGL {ctx.platform}: {ctx.renderer}, GL {ctx.version}", flush=True)
    if args.room_views:
        info["settings"]["included_purposes"] = INCLUDED_PURPOSES
        info["rig"] = scene.ROOM.describe()
        with tempfile.TemporaryDirectory(prefix="usdibl-interop-storm-") as tmp:
            for name, v in scene.load_views(args.room_views).items():
                stage, dt, out = record_view(layer, tmp, args.out, name, v["time"], v["overrides"], args.width,
                                             info, scene.ROOM, v.get("deactivate", ()))
                info["views"].append({"view": name, "time": v["time"], "exr": os.path.basename(out),
                                      "seconds": round(dt, 2), "overrides": v["overrides"],
                                      "deactivate": v.get("deactivate", []), "stage": stage_contents(stage)})
                print(f"storm: {name} -> {out} ({dt:.1f} s)", flush=True)
                del stage
        return _finish(ctx, info, args.out, t0)

    times = args.times or scene.default_times(layer)
    views = [(f"t{int(t)}", t, None) for t in times]
    probes = scene.probes(layer)
    views += [(name, probes[name]["time"], probes[name]["overrides"]) for name in args.probes]

    dome = scene.find_dome(layer)
    with tempfile.TemporaryDirectory(prefix="usdibl-interop-storm-") as tmp:
        for name, t, overrides in views:
            stage, dt, out = record_view(layer, tmp, args.out, name, t, overrides, args.width, info)
            d = stage.GetPrimAtPath(dome)
            tex = d.GetAttribute("inputs:texture:file").Get(t)
            q = UsdGeom.Xformable(d).ComputeLocalToWorldTransform(t).ExtractRotationQuat()
            info["views"].append({"view": name, "time": t, "exr": os.path.basename(out), "seconds": round(dt, 2),
                                  "overrides": overrides,
                                  "stage_at_time": {"texture": os.path.basename(tex.resolvedPath or tex.path),
                                                    "world_from_dome_quat_wxyz": [q.GetReal(), *q.GetImaginary()]}})
            print(f"storm: {name} (time {t:g}) -> {out} ({dt:.1f} s)", flush=True)
            del stage
    return _finish(ctx, info, args.out, t0)


def _finish(ctx, info: dict, out_dir: str, t0: float) -> int:
    ctx.close()
    info["seconds"] = round(time.perf_counter() - t0, 2)
    with open(os.path.join(out_dir, "storm.json"), "w") as f:
        json.dump(info, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
