"""Import usdibl's layers with Blender's USD importer and render them with Cycles (CPU).

Runs under the Python of the ``.venv-interop`` virtualenv (Blender's ``bpy`` wheel)::

    .venv-interop/bin/python tools/interop/cycles.py --layer demo-out/temporal/temporal.usda \\
        --out build/interop/cycles --width 256 --spp 64

For every view (the two time codes, then the probes of ``scene.probes``) the script starts
from an empty Blender file with a new World (the importer writes a dome into the scene's
world and silently drops it when the scene has none), sets the scene frame to the time code,
runs ``bpy.ops.wm.usd_import`` with default options on the wrapper stage, and renders with
Cycles: CPU, fixed samples, seed 0, no adaptive sampling, no denoising, a 1-pixel box pixel
filter (as usdibl_hydra), "Standard" view transform, float32 EXR (scene-linear, Blender does
not apply the view transform to float outputs).

It also records what the importer made of the dome (texture file, mapping rotation, strength,
scene frame range and fps) for each view, and what it made of a textured RectLight and a UsdVol
volume on a small synthetic stage (``importer_probe``), in ``<out>/cycles.json``.

With ``--room-views VIEWS.json`` (written by ``scene.py room-views``) it renders the spatial
stage's views instead, through the room camera (``scene.ROOM``), same import and render
settings, and records per view what the import made of the stage (``describe_import``: the
materials' node graphs, the lights, the World, volumes, what was not imported)::

    .venv-interop/bin/python tools/interop/cycles.py --layer demo-out/spatial/spatial.usda \
        --room-views build/interop/spatial/views.json --out build/interop/spatial/cycles --width 384 --spp 64
"""
from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import tempfile
import time

# This file is named like Blender's Cycles add-on (module ``cycles``): keep its folder off the
# front of sys.path while bpy enables its add-ons on import (or Blender would import this
# script as the add-on), then put it back for the helpers.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _HERE]
import bpy as _bpy  # noqa: E402,F401
sys.path.append(_HERE)
import bpy_env  # noqa: E402
import scene  # noqa: E402



def _light_images(li) -> list:
    """Image files a Blender light's node tree reads (none: the import dropped the texture)."""
    if not (getattr(li, "use_nodes", False) and li.node_tree):
        return []
    return [n.image.filepath for n in li.node_tree.nodes if n.bl_idname == "ShaderNodeTexImage" and n.image]


def _value(sock):
    v = getattr(sock, "default_value", None)
    if v is None:
        return None
    try:
        return [round(float(x), 6) for x in v]
    except TypeError:
        return round(float(v), 6) if isinstance(v, (int, float)) else str(v)


def describe_world(bpy) -> dict:
    w = bpy.context.scene.world
    if w is None or w.node_tree is None:
        return {"world": None}
    out = {"nodes": []}
    for n in w.node_tree.nodes:
        d = {"type": n.bl_idname}
        if n.bl_idname == "ShaderNodeTexEnvironment" and n.image:
            d.update(image=os.path.basename(n.image.filepath), source=n.image.source,
                     projection=n.projection, interpolation=n.interpolation,
                     colorspace=n.image.colorspace_settings.name)
            out["texture"] = os.path.basename(n.image.filepath)
        elif n.bl_idname == "ShaderNodeMapping":
            rot = _value(n.inputs["Rotation"])
            d["rotation_deg"] = [round(math.degrees(r), 3) for r in rot]
            out["mapping_rotation_deg"] = d["rotation_deg"]
        elif n.bl_idname == "ShaderNodeBackground":
            d["strength"] = _value(n.inputs["Strength"])
            d["color_linked"] = n.inputs["Color"].is_linked
            out["background_strength"] = d["strength"]
        elif n.bl_idname == "ShaderNodeVectorMath":
            d["operation"] = n.operation
            d["inputs"] = [_value(s) for s in n.inputs if not s.is_linked][:2]
        out["nodes"].append(d)
    animated = [t for t in (w.animation_data, w.node_tree.animation_data) if t and t.action]
    out["animated"] = bool(animated)
    return out


def import_stage(bpy, path: str, frame: float, black_world: bool = False) -> dict:
    """Import ``path`` into an empty file with a new World, scene at ``frame``.

    ``black_world``: make the new World's background black first (a new World is grey 0.05,
    which lights the scene wherever the importer writes no dome: the spatial views that
    deactivate the far field)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    sc.world = bpy.data.worlds.new("World")
    if black_world:
        sc.world.color = (0.0, 0.0, 0.0)
        for n in sc.world.node_tree.nodes if sc.world.node_tree else []:
            if n.bl_idname == "ShaderNodeBackground":
                n.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
    sc.frame_set(int(round(frame)))
    t = time.perf_counter()
    res = bpy.ops.wm.usd_import(filepath=path)
    dt = time.perf_counter() - t
    if "FINISHED" not in res:
        raise SystemExit(f"cycles: usd_import failed on {path}: {res}")
    sc.frame_set(int(round(frame)))
    cams = [o for o in bpy.data.objects if o.type == "CAMERA"]
    if not cams:
        raise SystemExit("cycles: the importer made no camera")
    sc.camera = cams[0]
    return {"import_seconds": round(dt, 3), "frame_range": [sc.frame_start, sc.frame_end], "fps": sc.render.fps,
            "frame": sc.frame_current, "camera": {"lens": cams[0].data.lens, "sensor": [cams[0].data.sensor_width,
                                                                                      cams[0].data.sensor_height],
                                                  "fit": cams[0].data.sensor_fit},
            "objects": sorted(f"{o.name}:{o.type}" for o in bpy.data.objects), "world": describe_world(bpy)}


@contextlib.contextmanager
def _blender_log(path: str):
    """Send what Blender's C code prints on stdout (per-tile progress) to ``path``."""
    sys.stdout.flush()
    saved = os.dup(1)
    with open(path, "w") as log:
        os.dup2(log.fileno(), 1)
        try:
            yield
        finally:
            sys.stdout.flush()
            os.dup2(saved, 1)
            os.close(saved)


def render(bpy, out_exr: str, width: int, height: int, spp: int, threads: int) -> float:
    sc = bpy.context.scene
    sc.render.engine = "CYCLES"
    cy = sc.cycles
    cy.device = "CPU"
    cy.samples = spp
    cy.use_adaptive_sampling = False
    cy.use_denoising = False
    cy.seed = 0
    cy.use_animated_seed = False
    cy.pixel_filter_type = "BOX"
    cy.filter_width = 1.0
    cy.max_bounces = 8
    sc.render.threads_mode = "FIXED" if threads else "AUTO"
    if threads:
        sc.render.threads = threads
    sc.render.resolution_x, sc.render.resolution_y = width, height
    sc.render.resolution_percentage = 100
    sc.render.film_transparent = False
    sc.view_settings.view_transform = "Standard"
    sc.view_settings.look = "None"
    sc.view_settings.exposure = 0.0
    sc.view_settings.gamma = 1.0
    im = sc.render.image_settings
    im.file_format = "OPEN_EXR"
    im.color_depth = "32"
    im.color_mode = "RGB"
    im.exr_codec = "ZIP"
    sc.render.filepath = out_exr
    sc.render.use_file_extension = False
    t = time.perf_counter()
    with _blender_log(out_exr + ".log"):
        bpy.ops.render.render(write_still=True)
    if not os.path.isfile(out_exr):
        raise SystemExit(f"cycles: render wrote no {out_exr}")
    return time.perf_counter() - t


def rect_probe(bpy, out_dir: str, texture: str, spp: int, threads: int) -> dict:
    """Render ``scene.write_rect_probe``'s two RectLights (plain, textured) as Cycles sees them.

    The stage is kept in ``out_dir`` so that compare.py renders the very same file with
    usdibl_hydra. Blender's imported lights are invisible to camera rays by default; the
    probe turns camera visibility on (a render setting, not an import result).
    """
    stage = os.path.join(out_dir, "rect_probe.usda")
    if os.path.exists(stage):
        os.remove(stage)
    boxes = scene.write_rect_probe(stage, texture)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    sc.world = bpy.data.worlds.new("World")
    bpy.ops.wm.usd_import(filepath=stage)
    lights = {}
    for o in bpy.data.objects:
        if o.type == "LIGHT":
            o.visible_camera = True
            li = o.data
            lights[o.name] = {"blender_type": li.type, "shape": li.shape, "size": [li.size, li.size_y],
                              "energy_W": round(li.energy, 6), "normalize": bool(getattr(li, "normalize", False)),
                              "exposure": getattr(li, "exposure", None), "use_nodes": bool(li.use_nodes),
                              "texture_images": [n.image.filepath for n in (li.node_tree.nodes if li.node_tree else [])
                                                 if n.bl_idname == "ShaderNodeTexImage" and n.image]}
        elif o.type == "CAMERA":
            sc.camera = o
    exr = os.path.join(out_dir, "cycles.rect_probe.exr")
    render(bpy, exr, scene.RECT_PROBE_RES[0], scene.RECT_PROBE_RES[1], spp, threads)
    return {"stage": os.path.basename(stage), "exr": os.path.basename(exr), "boxes": boxes, "lights": lights}


def importer_probe(bpy, tmp: str, layer: str) -> dict:
    """What the importer makes of a textured RectLight and a UsdVol volume (no render)."""
    import numpy as np
    import openvdb
    from pxr import Sdf, Usd, UsdGeom, UsdLux, UsdVol

    vdb = os.path.join(tmp, "probe_density.1001.vdb")
    g = openvdb.FloatGrid()
    g.name = "density"
    g.copyFromArray(np.ones((4, 4, 4), dtype=np.float32))
    openvdb.write(vdb, grids=[g])
    dome = scene.find_dome(layer)
    src = Usd.Stage.Open(layer)
    tex = src.GetPrimAtPath(dome).GetAttribute("inputs:texture:file").Get(scene.default_times(layer)[0])
    path = os.path.join(tmp, "importer_probe.usda")
    st = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(st, "Y")
    UsdGeom.SetStageMetersPerUnit(st, 1.0)
    rect = UsdLux.RectLight.Define(st, "/Probe/Rect")
    rect.CreateWidthAttr(2.0)
    rect.CreateHeightAttr(1.0)
    rect.CreateIntensityAttr(1.0)
    rect.CreateExposureAttr(0.0)
    rect.CreateNormalizeAttr(False)
    rect.CreateTextureFileAttr(Sdf.AssetPath(tex.resolvedPath or tex.path))
    vol = UsdVol.Volume.Define(st, "/Probe/Volume")
    field = UsdVol.OpenVDBAsset.Define(st, "/Probe/Volume/density")
    field.CreateFilePathAttr(Sdf.AssetPath(vdb))
    field.CreateFieldNameAttr("density")
    field.CreateFieldIndexAttr(0)
    field.CreateFieldDataTypeAttr("float")
    vol.CreateFieldRelationship("density", field.GetPath())
    st.SetDefaultPrim(st.GetPrimAtPath("/Probe"))
    st.GetRootLayer().Save()

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.context.scene.world = bpy.data.worlds.new("World")
    bpy.ops.wm.usd_import(filepath=path)
    out = {"rect_light": None, "volume": None}
    for o in bpy.data.objects:
        if o.type == "LIGHT":
            li = o.data
            images = _light_images(li)
            out["rect_light"] = {"blender_type": li.type, "shape": getattr(li, "shape", None),
                                 "size": [getattr(li, "size", None), getattr(li, "size_y", None)],
                                 "energy_W": round(li.energy, 6), "use_nodes": bool(getattr(li, "use_nodes", False)),
                                 "texture_images": images}
        elif o.type == "VOLUME":
            v = o.data
            try:
                v.grids.load()
            except Exception:  # noqa: BLE001  (report, do not fail)
                pass
            out["volume"] = {"filepath": os.path.basename(bpy.path.abspath(v.filepath)),
                             "grids": [gr.name for gr in v.grids],
                             "is_sequence": bool(v.is_sequence),
                             "material": [m.name for m in v.materials if m]}
    # the dome's radiometric inputs, one at a time (import only: the World nodes tell)
    out["dome_inputs"] = {}
    for name, ov in (("intensity 2", ("inputs:intensity", ("float", 2.0))),
                     ("exposure 1", ("inputs:exposure", ("float", 1.0))),
                     ("color (0.25, 0.5, 1)", ("inputs:color", ("color3f", (0.25, 0.5, 1.0))))):
        wrapper = os.path.join(tmp, "importer_probe_dome.usda")
        if os.path.exists(wrapper):
            os.remove(wrapper)
        scene.write_wrapper(layer, wrapper, {f"{dome}.{ov[0]}": ov[1]})
        w = import_stage(bpy, wrapper, scene.default_times(layer)[0])["world"]
        vm = next((n for n in w.get("nodes", []) if n["type"] == "ShaderNodeVectorMath"), {})
        out["dome_inputs"][name] = {"background_strength": w.get("background_strength"),
                                    "color_multiplier": (vm.get("inputs") or [None])[0]}
    # which time does the importer read a time-sampled dome texture at? Samples at the second
    # and last time codes, a default of another frame, the scene at the last frame.
    ts = src.GetPrimAtPath(dome).GetAttribute("inputs:texture:file").GetTimeSamples()
    if len(ts) >= 3:
        def tex_at(t):
            a = src.GetPrimAtPath(dome).GetAttribute("inputs:texture:file").Get(t)
            return a.resolvedPath or a.path
        samples = {"default": tex_at(ts[len(ts) // 2]), ts[1]: tex_at(ts[1]), ts[-1]: tex_at(ts[-1])}
        wrapper = os.path.join(tmp, "importer_probe_time.usda")
        scene.write_wrapper(layer, wrapper, {f"{dome}.inputs:texture:file": ("asset", samples)})
        got = import_stage(bpy, wrapper, ts[-1])["world"].get("texture")
        names = {os.path.basename(v): ("default" if k == "default" else f"sample at {k:g}") for k, v in samples.items()}
        out["time_read"] = {"authored": {(k if k == "default" else f"{k:g}"): os.path.basename(v)
                                         for k, v in samples.items()},
                            "scene_frame": ts[-1], "imported": got, "which": names.get(got, "other")}
    return out


def probes_texture(layer: str) -> str:
    from pxr import Usd

    st = Usd.Stage.Open(layer)
    tex = st.GetPrimAtPath(scene.find_dome(layer)).GetAttribute("inputs:texture:file").Get(
        scene.default_times(layer)[0])
    return tex.resolvedPath or tex.path


def _principled(mat) -> dict:
    """The Principled BSDF inputs the UsdPreviewSurface import sets, and what feeds each."""
    if not mat or not mat.node_tree:
        return {"material": mat.name if mat else None, "nodes": None}
    out = {"material": mat.name, "nodes": sorted({n.bl_idname for n in mat.node_tree.nodes})}
    bsdf = next((n for n in mat.node_tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled"), None)
    if bsdf is None:
        return out
    for name in ("Base Color", "Emission Color", "Emission Strength", "Roughness", "Metallic",
                 "Specular IOR Level", "Specular Tint", "IOR"):
        sock = bsdf.inputs.get(name)
        if sock is None:
            continue
        if sock.is_linked:
            src = sock.links[0].from_node
            d = {"linked": src.bl_idname}
            if src.bl_idname == "ShaderNodeTexImage" and src.image:
                d.update(image=os.path.basename(src.image.filepath), colorspace=src.image.colorspace_settings.name,
                         extension=src.extension, interpolation=src.interpolation,
                         float_buffer=bool(src.image.is_float))
            out[name] = d
        else:
            out[name] = _value(sock)
    return out


def describe_import(bpy) -> dict:
    """What the USD import made of a spatial stage: meshes and their materials, lights, the World,
    volumes (grids, material), other objects."""
    out = {"meshes": {}, "lights": {}, "volumes": {}, "other": [], "world": describe_world(bpy)}
    for o in bpy.data.objects:
        if o.type == "MESH":
            mats = [s.material for s in o.material_slots]
            out["meshes"][o.name] = {"polygons": len(o.data.polygons),
                                     "uv_layers": [u.name for u in o.data.uv_layers],
                                     "materials": [_principled(m) for m in mats]}
        elif o.type == "LIGHT":
            li = o.data
            images = _light_images(li)
            out["lights"][o.name] = {"blender_type": li.type, "shape": getattr(li, "shape", None),
                                     "size": [round(getattr(li, "size", 0.0), 5), round(getattr(li, "size_y", 0.0), 5)],
                                     "energy_W": round(li.energy, 6), "color": [round(c, 5) for c in li.color],
                                     "exposure": round(float(getattr(li, "exposure", 0.0)), 6),
                                     "normalize": bool(getattr(li, "normalize", False)),
                                     "use_nodes": bool(getattr(li, "use_nodes", False)), "texture_images": images,
                                     "is_portal": bool(getattr(getattr(li, "cycles", None), "is_portal", False)),
                                     "visible_camera": bool(o.visible_camera)}
        elif o.type == "VOLUME":
            v = o.data
            try:
                v.grids.load()
            except Exception:  # noqa: BLE001  (report, do not fail)
                pass
            out["volumes"][o.name] = {"filepath": os.path.basename(bpy.path.abspath(v.filepath)),
                                      "grids": [gr.name for gr in v.grids],
                                      "materials": [_principled(m) for m in v.materials if m]}
        elif o.type != "CAMERA":
            out["other"].append(f"{o.name}:{o.type}")
    return out


def room_main(args, bpy, layer: str, t0: float) -> int:
    """The spatial views (scene.room_views) through the room camera."""
    rig = scene.ROOM
    width, height = args.width, rig.height(args.width)
    info = {"consumer": f"Blender {bpy.app.version_string} USD import + Cycles (CPU)", "usd": bpy_env.usd_version(),
            "settings": {"width": width, "height": height, "spp": args.spp, "seed": 0, "pixel_filter": "box 1px",
                         "denoise": False, "adaptive": False, "import_options": "defaults", "max_bounces": 8,
                         "world": "new World, background black before the import"},
            "rig": rig.describe(), "layer_timing": scene.layer_timing(layer), "views": []}
    with tempfile.TemporaryDirectory(prefix="usdibl-interop-cycles-") as tmp:
        for name, v in scene.load_views(args.room_views).items():
            wrapper = os.path.join(tmp, f"interop_{name}.usda")
            scene.write_wrapper(layer, wrapper, v["overrides"], rig=rig, deactivate=v.get("deactivate", ()))
            frame = 1 if v["time"] is None else v["time"]
            imported = import_stage(bpy, wrapper, frame, black_world=True)
            imported["scene"] = describe_import(bpy)
            exr = os.path.join(os.path.abspath(args.out), f"cycles.{name}.exr")
            dt = render(bpy, exr, width, height, args.spp, args.threads)
            info["views"].append({"view": name, "time": v["time"], "exr": os.path.basename(exr), "seconds": round(dt, 2),
                                  "overrides": v["overrides"], "deactivate": v.get("deactivate", []),
                                  "imported": imported})
            sc = imported["scene"]
            print(f"cycles: {name} -> {exr} ({dt:.1f} s; {len(sc['meshes'])} meshes, lights "
                  f"{ {k: (li['energy_W'], li['texture_images']) for k, li in sc['lights'].items()} }, volumes "
                  f"{ {k: vo['grids'] for k, vo in sc['volumes'].items()} }, world texture "
                  f"{sc['world'].get('texture')})", flush=True)
    info["seconds"] = round(time.perf_counter() - t0, 2)
    with open(os.path.join(args.out, "cycles.json"), "w") as f:
        json.dump(info, f, indent=2)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--layer", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--times", type=float, nargs="*", help="default: the layer's first and last time code")
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--spp", type=int, default=256)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--no-probes", action="store_true")
    ap.add_argument("--room-views", help="JSON of scene.room_views: render the spatial views (room camera)")
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    bpy = bpy_env.import_bpy_and_pxr()
    layer = os.path.abspath(args.layer)
    os.makedirs(args.out, exist_ok=True)
    if args.room_views:
        return room_main(args, bpy, layer, t0)
    width = args.width
    height = int(round(width * scene.APERTURE_MM[1] / scene.APERTURE_MM[0]))
    times = args.times or scene.default_times(layer)
    info = {"consumer": f"Blender {bpy.app.version_string} USD import + Cycles (CPU)", "usd": bpy_env.usd_version(),
            "settings": {"width": width, "height": height, "spp": args.spp, "seed": 0, "pixel_filter": "box 1px",
                         "denoise": False, "adaptive": False, "import_options": "defaults"},
            "layer_timing": scene.layer_timing(layer), "views": []}
    views = [(f"t{int(t)}", t, None) for t in times]
    if not args.no_probes:
        views += [(name, p["time"], p["overrides"]) for name, p in scene.probes(layer).items()]
    with tempfile.TemporaryDirectory(prefix="usdibl-interop-cycles-") as tmp:
        for name, t, overrides in views:
            wrapper = os.path.join(tmp, f"interop_{name}.usda")
            scene.write_wrapper(layer, wrapper, overrides)
            imported = import_stage(bpy, wrapper, t)
            exr = os.path.join(os.path.abspath(args.out), f"cycles.{name}.exr")
            dt = render(bpy, exr, width, height, args.spp, args.threads)
            info["views"].append({"view": name, "time": t, "exr": os.path.basename(exr), "seconds": round(dt, 2),
                                  "overrides": overrides, "imported": imported})
            print(f"cycles: {name} (time {t:g}) -> {exr} ({dt:.1f} s; dome texture "
                  f"{imported['world'].get('texture')}, mapping {imported['world'].get('mapping_rotation_deg')})",
                  flush=True)
        if not args.no_probes:
            info["importer_probe"] = importer_probe(bpy, tmp, layer)
            tex = probes_texture(layer)
            info["rect_probe"] = rect_probe(bpy, os.path.abspath(args.out), tex, 16, args.threads)
            print(f"cycles: rect-light probe: {json.dumps(info['rect_probe']['lights'])}", flush=True)
            print(f"cycles: importer probe: {json.dumps(info['importer_probe'])}", flush=True)
    info["seconds"] = round(time.perf_counter() - t0, 2)
    with open(os.path.join(args.out, "cycles.json"), "w") as f:
        json.dump(info, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
