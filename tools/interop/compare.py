"""Compare Storm's and Cycles' renders of usdibl's layers with usdibl_hydra's, and write the report.

Runs in the project's ``.venv`` (usdibl, usdibl_hydra, OpenImageIO, OpenColorIO)::

    .venv/bin/python tools/interop/compare.py --layer demo-out/temporal/temporal.usda \\
        --work build/interop --docs docs/interop --md docs/interop.md

It renders every view that Storm or Cycles rendered (``<work>/storm/storm.json``,
``<work>/cycles/cycles.json``) with ``usdibl_hydra.render`` on the same wrapper stage
(``scene.py``), plus the first view again with another seed (the Monte Carlo noise floor),
then compares each consumer's image with usdibl_hydra's:

* one scale factor s, fitted in log space on luminance (s = exp(mean(log Y_ref - log Y))),
  and its least-squares twin (s_ls = sum(ref . img) / sum(img . img), RGB) for reference;
* relative mean absolute error, rel_mae = sum|s img - ref| / sum|ref| over RGB, before
  (s = 1, "raw") and after the scale match, at full resolution and after 4 x 4 box
  averaging (which removes most of the pixel noise and the texel-filtering differences:
  usdibl_hydra looks textures up nearest-texel, Storm and Cycles filter);
* per region: the whole image, the background (the dome seen directly) and the sphere (the
  dome's irradiance), leaving out a 1.5-pixel band at the silhouette.

Writes ``<docs>/report.json`` (all numbers, what each consumer was given and what it read),
PNGs in ``<docs>`` (tone-mapped with OpenColorIO's built-in config, display "sRGB - Display",
view "ACES 2.0 - SDR 100 nits (Rec.709)", after one exposure per view that maps the
reference's median luminance to 0.18; and difference images) and ``<md>``.

With ``--room-views VIEWS.json`` it does the same for the spatial stage's views (``scene.ROOM``,
``scene.room_views``; Storm and Cycles results in ``<work>/storm``, ``<work>/cycles``)::

    .venv/bin/python tools/interop/compare.py --layer demo-out/spatial/spatial.usda \
        --room-views build/interop/spatial/views.json --work build/interop/spatial \
        --docs docs/interop/spatial --md docs/interop.md --spp 128

with regions walls / lights / window / sphere (``scene.room_regions``), the mean luminance
ratio per region beside the scale fit (a light source a consumer drops shows as a ratio, not
as a fit), Storm against Cycles per region, the sphere's luminance per light source (the
``*_only`` views), the rect-light encodings (``rect_encodings``: the sphere per encoding view and
consumer, usdibl_hydra's image of each re-encoded view against its image of the layer as written,
what each consumer honours on a RectLight, the recommendation), and it writes
``<docs>/report.json``, the PNGs and the "Spatial layers"
section of ``<md>`` (after the marker ``SPATIAL_MARK``; the temporal run keeps that section,
the spatial run keeps everything before it).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import scene  # noqa: E402

LUMA = np.array([0.2126, 0.7152, 0.0722])
OCIO_DISPLAY = "sRGB - Display"
OCIO_VIEW = "ACES 2.0 - SDR 100 nits (Rec.709)"
# verdict thresholds (see docs/interop.md, "How to read the numbers")
SCALE_TOL = 0.05          # |s - 1| for "same radiometry"
MATCH_4X4 = 0.06          # matched rel. MAE after 4x4 averaging for "same picture"


def read_exr(path: str) -> np.ndarray:
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(path)
    if buf.has_error:
        raise SystemExit(f"compare: cannot read {path}: {buf.geterror()}")
    a = buf.get_pixels(oiio.FLOAT)
    return np.asarray(a, dtype=np.float64)[..., :3]


def block4(a: np.ndarray) -> np.ndarray:
    h, w = (a.shape[0] // 4) * 4, (a.shape[1] // 4) * 4
    return a[:h, :w].reshape(h // 4, 4, w // 4, 4, -1).mean(axis=(1, 3))


def metrics(img: np.ndarray, ref: np.ndarray, mask: np.ndarray) -> dict:
    """Scale fit and relative MAE of ``img`` against ``ref`` over ``mask`` (H x W bool)."""
    yi, yr = img @ LUMA, ref @ LUMA
    tiny = 1e-6 * max(float(np.median(yr[mask])), 1e-12)
    ok = mask & (yi > tiny) & (yr > tiny)
    s_log = float(np.exp(np.mean(np.log(yr[ok]) - np.log(yi[ok])))) if ok.any() else float("nan")
    m3 = mask[..., None]
    den = float(np.sum(np.abs(ref) * m3))
    s_ls = float(np.sum(ref * img * m3) / max(np.sum(img * img * m3), 1e-30))
    raw = float(np.sum(np.abs(img - ref) * m3) / den)
    matched = float(np.sum(np.abs(s_log * img - ref) * m3) / den)
    # 4x4 averaging: a block counts when all 16 of its pixels are in the region
    mb = block4(mask[..., None].astype(np.float64))[..., 0] > 0.999
    ib, rb = block4(img), block4(ref)
    den4 = float(np.sum(np.abs(rb) * mb[..., None]))
    matched4 = float(np.sum(np.abs(s_log * ib - rb) * mb[..., None]) / den4) if den4 > 0 else float("nan")
    raw4 = float(np.sum(np.abs(ib - rb) * mb[..., None]) / den4) if den4 > 0 else float("nan")
    return {"pixels": int(mask.sum()), "scale_log": round(s_log, 5), "scale_ls": round(s_ls, 5),
            "rel_mae_raw": round(raw, 5), "rel_mae_matched": round(matched, 5),
            "rel_mae_raw_4x4": round(raw4, 5), "rel_mae_matched_4x4": round(matched4, 5),
            "mean_luminance": round(float(yi[mask].mean()), 5), "mean_luminance_ref": round(float(yr[mask].mean()), 5)}


def compare(img: np.ndarray, ref: np.ndarray) -> dict:
    h, w = ref.shape[:2]
    if img.shape != ref.shape:
        raise SystemExit(f"compare: image shape {img.shape} differs from the reference {ref.shape}")
    sphere, background = scene.sphere_masks(w, h)
    return {"all": metrics(img, ref, np.ones((h, w), bool)), "background": metrics(img, ref, background),
            "sphere": metrics(img, ref, sphere)}


class ToneMapper:
    def __init__(self):
        import PyOpenColorIO as ocio

        self.config = ocio.Config.CreateFromFile("ocio://default")
        self.src = "lin_rec709_scene"
        proc = self.config.getProcessor(self.src, OCIO_DISPLAY, OCIO_VIEW, ocio.TRANSFORM_DIR_FORWARD)
        self.cpu = proc.getDefaultCPUProcessor()
        self.name = f"{self.config.getName()}: {self.src} -> {OCIO_DISPLAY} / {OCIO_VIEW}"

    def png(self, img: np.ndarray, exposure: float, path: str) -> None:
        a = np.ascontiguousarray((img * exposure).astype(np.float32))
        flat = a.reshape(-1, 3).copy()
        self.cpu.applyRGB(flat)
        out = (np.clip(flat.reshape(a.shape), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
        write_png(out, path)


def write_png(u8: np.ndarray, path: str) -> None:
    import OpenImageIO as oiio

    h, w, c = u8.shape
    buf = oiio.ImageBuf(oiio.ImageSpec(w, h, c, oiio.UINT8))
    buf.set_pixels(oiio.ROI(0, w, 0, h, 0, 1, 0, c), np.ascontiguousarray(u8))
    tmp = path + ".tmp.png"
    if not buf.write(tmp):
        raise SystemExit(f"compare: cannot write {path}: {buf.geterror()}")
    os.replace(tmp, path)


def diff_png(img: np.ndarray, ref: np.ndarray, s: float, path: str) -> None:
    """|s img - ref| / mean luminance of ref, white at 25 %, upscaled x1."""
    d = np.abs(s * img - ref) @ LUMA / max(float((ref @ LUMA).mean()), 1e-12)
    g = (np.clip(d / 0.25, 0, 1) ** (1 / 2.2) * 255 + 0.5).astype(np.uint8)
    write_png(np.repeat(g[..., None], 3, axis=2), path)


def load_json(path):
    if not os.path.isfile(path):
        return None
    with open(path) as f:
        return json.load(f)


def load_consumers(work: str) -> dict:
    """The Storm and Cycles results (``<work>/<consumer>/<consumer>.json``) that exist."""
    consumers = {}
    for key in ("storm", "cycles"):
        info = load_json(os.path.join(work, key, f"{key}.json"))
        if info is None:
            print(f"compare: no {key} results in {work}/{key} (skipped)", flush=True)
            continue
        consumers[key] = info
    if not consumers:
        raise SystemExit("compare: no consumer results to compare")
    return consumers


def render_reference(layer, view, tmp, width, height, spp, seed, out_exr, rig=scene.DOME):
    import usdibl_hydra

    wrapper = os.path.join(tmp, f"interop_{view['view']}.usda")
    if os.path.exists(wrapper):
        os.remove(wrapper)
    scene.write_wrapper(layer, wrapper, view.get("overrides"), rig=rig, deactivate=view.get("deactivate") or ())
    t = time.perf_counter()
    res = usdibl_hydra.render(wrapper, camera=scene.CAMERA, time=view["time"], spp=spp, res=(width, height),
                              seed=seed)
    dt = time.perf_counter() - t
    usdibl_hydra.write_exr(out_exr, res.image)
    return res.image.astype(np.float64), {"seconds": round(dt, 2), "skipped": list(res.skipped),
                                          "paths_per_second": res.stats.get("paths_per_second")}


def verdict(m: dict) -> str:
    """'match', 'same picture, <consumer brightness>', or 'different picture'."""
    a, bg, sp = m["all"], m["background"], m["sphere"]
    if a["rel_mae_matched_4x4"] <= MATCH_4X4:
        if abs(a["scale_log"] - 1.0) <= SCALE_TOL:
            return "match"
        return f"same picture, consumer x{1 / a['scale_log']:.3g} as bright"
    if bg["rel_mae_matched_4x4"] <= MATCH_4X4 and sp["rel_mae_matched_4x4"] <= MATCH_4X4:
        return (f"same picture, consumer x{1 / bg['scale_log']:.3g} as bright in the background, "
                f"x{1 / sp['scale_log']:.3g} on the sphere")
    return "different picture"


def axis_rotations():
    """The 24 rotations that map axes to axes, as (name, 3x3 row-vector matrix, quaternion wxyz)."""
    import itertools

    from pxr import Gf

    axes = ["+X", "+Y", "+Z"]
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1, -1), repeat=3):
            m = np.zeros((3, 3))
            for i in range(3):
                m[i, perm[i]] = signs[i]
            if np.linalg.det(m) < 0:
                continue
            q = Gf.Matrix4d(Gf.Matrix3d(*m.flatten().tolist()), Gf.Vec3d(0)).ExtractRotationQuat()
            name = ", ".join(f"{axes[i]}->{'+-'[signs[i] < 0]}{'XYZ'[perm[i]]}" for i in range(3))
            out.append((name, m, (q.GetReal(), *q.GetImaginary())))
    return out


def diagnose_rotation(layer, view, img, tmp, width, height, base_overrides) -> dict:
    """Which axis-aligned dome rotation (poleAxis "Y") reproduces ``img``'s background best."""
    import usdibl_hydra

    dome = scene.find_dome(layer)
    best = None
    for name, m, q in axis_rotations():
        ov = {k: v for k, v in (base_overrides or {}).items() if not k.endswith(".poleAxis")}
        ov[f"{dome}.xformOp:orient"] = ("quatf", q)
        wrapper = os.path.join(tmp, "diagnose.usda")
        if os.path.exists(wrapper):
            os.remove(wrapper)
        scene.write_wrapper(layer, wrapper, ov)
        ref = usdibl_hydra.render(wrapper, camera=scene.CAMERA, time=view["time"], spp=16, res=(width, height),
                                  seed=0).image.astype(np.float64)
        r = compare(img, ref)["background"]
        if best is None or r["rel_mae_matched_4x4"] < best["background_rel_mae_matched_4x4"]:
            best = {"dome_texture_axes_to_world": name, "orient_wxyz": [round(x, 6) for x in q],
                    "background_rel_mae_matched_4x4": r["rel_mae_matched_4x4"], "background_scale": r["scale_log"]}
    return best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--layer", required=True)
    ap.add_argument("--work", required=True, help="folder with storm/ and cycles/ (EXRs and their json)")
    ap.add_argument("--docs", required=True, help="output folder for report.json and the PNGs")
    ap.add_argument("--md", required=True, help="markdown report to write")
    ap.add_argument("--spp", type=int, default=256, help="usdibl_hydra paths per pixel")
    ap.add_argument("--make-seconds", type=float, default=None, help="(informational) time of the make run so far")
    ap.add_argument("--room-views", help="JSON of scene.room_views: compare the spatial views (room camera); "
                                         "writes <docs>/report.json and the 'Spatial layers' section of <md>")
    args = ap.parse_args(argv)
    if args.room_views:
        return spatial_main(args)

    import tempfile

    import usdibl_hydra  # noqa: F401  (fail early, before any work, outside the project venv)

    t0 = time.perf_counter()
    layer = os.path.abspath(args.layer)
    os.makedirs(args.docs, exist_ok=True)
    hyd_dir = os.path.join(args.work, "hydra")
    os.makedirs(hyd_dir, exist_ok=True)
    consumers = load_consumers(args.work)

    views = {}
    for info in consumers.values():
        for v in info["views"]:
            views.setdefault(v["view"], {"view": v["view"], "time": v["time"], "overrides": v.get("overrides")})
    order = sorted(views, key=lambda n: (not n.startswith("t"), n))
    first = order[0]
    probes = scene.probes(layer)
    w0 = None
    for info in consumers.values():
        if "settings" in info and "width" in info["settings"]:
            w0 = w0 or info["settings"]["width"]
    width = w0 or 256
    height = int(round(width * scene.APERTURE_MM[1] / scene.APERTURE_MM[0]))

    tm = ToneMapper()
    report = {"layer": os.path.relpath(layer), "created_by": "tools/interop/compare.py",
              "platform": f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPUs",
              "reference": {"renderer": "usdibl_hydra.render", "spp": args.spp, "seed": 0, "max_depth": 5},
              "image": {"width": width, "height": height, "camera": scene.CAMERA,
                        "camera_pos": scene.CAMERA_POS, "focal_mm": scene.FOCAL_MM,
                        "aperture_mm": scene.APERTURE_MM, "sphere_radius": scene.SPHERE_RADIUS,
                        "albedo": scene.ALBEDO},
              "tone_mapping": tm.name + "; exposure per view: 0.18 / median reference luminance",
              "thresholds": {"scale_tol": SCALE_TOL, "match_rel_mae_4x4": MATCH_4X4},
              "views": {}, "consumers": consumers}
    with tempfile.TemporaryDirectory(prefix="usdibl-interop-hydra-") as tmp:
        refs = {}
        for name in order:
            v = views[name]
            ref, meta = render_reference(layer, v, tmp, width, height, args.spp, 0,
                                         os.path.join(hyd_dir, f"hydra.{name}.exr"))
            refs[name] = ref
            print(f"compare: usdibl_hydra {name} (time {v['time']:g}, {args.spp} spp): {meta['seconds']} s", flush=True)
            report["views"][name] = {"time": v["time"], "overrides": v.get("overrides"),
                                     "tests": (probes.get(name) or {}).get("tests",
                                                                         "the layer as written, at this time code"),
                                     "reference": meta, "consumers": {}}
        noise_img, meta = render_reference(layer, views[first], tmp, width, height, args.spp, 1,
                                           os.path.join(hyd_dir, f"hydra.{first}.seed1.exr"))
    report["noise_floor"] = {"view": first, "what": "usdibl_hydra seed 1 against seed 0",
                             **compare(noise_img, refs[first])}

    for name in order:
        ref = refs[name]
        yref = ref @ LUMA
        exposure = 0.18 / max(float(np.median(yref)), 1e-12)
        entry = report["views"][name]
        entry["exposure_png"] = round(exposure, 5)
        tm.png(ref, exposure, os.path.join(args.docs, f"hydra.{name}.png"))
        entry["png"] = {"usdibl_hydra": f"hydra.{name}.png"}
        for key, info in consumers.items():
            rec = next((v for v in info["views"] if v["view"] == name), None)
            if rec is None:
                continue
            img = read_exr(os.path.join(args.work, key, rec["exr"]))
            m = compare(img, ref)
            m["verdict"] = verdict(m)
            entry["consumers"][key] = m
            tm.png(img, exposure, os.path.join(args.docs, f"{key}.{name}.png"))
            diff_png(img, ref, m["all"]["scale_log"], os.path.join(args.docs, f"{key}.{name}.diff.png"))
            entry["png"][key] = f"{key}.{name}.png"
            entry["png"][key + "_diff"] = f"{key}.{name}.diff.png"
            a = m["all"]
            print(f"compare: {key:6s} {name:16s} scale {a['scale_log']:.4f} (ls {a['scale_ls']:.4f})  rel.MAE raw "
                  f"{a['rel_mae_raw']:.4f}  matched {a['rel_mae_matched']:.4f}  4x4 {a['rel_mae_matched_4x4']:.4f}  "
                  f"bg {m['background']['rel_mae_matched_4x4']:.4f}  sphere {m['sphere']['rel_mae_matched_4x4']:.4f}"
                  f"  -> {m['verdict']}", flush=True)

    # a consumer whose pole-axis probe shows another picture: which rotation did it apply?
    pole = "poleZ_exposure1"
    if pole in report["views"]:
        with tempfile.TemporaryDirectory(prefix="usdibl-interop-diag-") as tmp:
            for key, m in report["views"][pole]["consumers"].items():
                if m["background"]["rel_mae_matched_4x4"] <= MATCH_4X4:
                    continue
                rec = next(v for v in consumers[key]["views"] if v["view"] == pole)
                img = read_exr(os.path.join(args.work, key, rec["exr"]))
                m["diagnosis"] = diagnose_rotation(layer, views[pole], img, tmp, width, height, views[pole]["overrides"])
                print(f"compare: {key} {pole}: best axis-aligned dome rotation: {m['diagnosis']}", flush=True)

    rp = (consumers.get("cycles") or {}).get("rect_probe")
    if rp:
        report["rect_probe"] = rect_probe(args.work, rp, tm, args.docs)

    report["honours"] = honours(report)
    report["seconds"] = round(time.perf_counter() - t0, 2)
    tmp = os.path.join(args.docs, "report.json.tmp")
    with open(tmp, "w") as f:
        json.dump(report, f, indent=2)
    os.replace(tmp, os.path.join(args.docs, "report.json"))
    write_markdown(report, args.md, os.path.relpath(args.docs, os.path.dirname(os.path.abspath(args.md))))
    print_summary(report)
    return 0


def rect_probe(work: str, rp: dict, tm, docs: str) -> dict:
    """usdibl_hydra on Cycles' rect-light probe stage; radiance inside each light, both renderers."""
    import usdibl_hydra

    stage = os.path.join(work, "cycles", rp["stage"])
    w, h = scene.RECT_PROBE_RES
    ref = usdibl_hydra.render(stage, camera=scene.RECT_PROBE_CAMERA, spp=16, res=(w, h), seed=0).image
    ref = ref.astype(np.float64)
    img = read_exr(os.path.join(work, "cycles", rp["exr"]))
    out = {"what": "two 0.5 x 0.5 m RectLights, intensity 1, exposure 0, normalize false, seen directly: "
                   "UsdLux radiance 1 (plain) and 1 x texture (textured)", "lights": rp["lights"], "boxes": {}}
    for name, (x0, x1, y0, y1) in rp["boxes"].items():
        a, b = img[y0:y1, x0:x1] @ LUMA, ref[y0:y1, x0:x1] @ LUMA
        out["boxes"][name] = {"cycles_mean": round(float(a.mean()), 5), "hydra_mean": round(float(b.mean()), 5),
                              "cycles_rel_std": round(float(a.std() / max(a.mean(), 1e-12)), 5),
                              "hydra_rel_std": round(float(b.std() / max(b.mean(), 1e-12)), 5)}
    exposure = 0.18 / max(float(np.median(ref @ LUMA)), 1e-3)
    exposure = 0.5  # the lights' radiance is 1: a fixed exposure shows them mid-grey
    tm.png(ref, exposure, os.path.join(docs, "hydra.rect_probe.png"))
    tm.png(img, exposure, os.path.join(docs, "cycles.rect_probe.png"))
    out["png"] = {"usdibl_hydra": "hydra.rect_probe.png", "cycles": "cycles.rect_probe.png"}
    p, t = out["boxes"]["plain"], out["boxes"]["textured"]
    print(f"compare: rect-light probe: plain light radiance cycles {p['cycles_mean']:.4f} / hydra "
          f"{p['hydra_mean']:.4f}; textured: relative std cycles {t['cycles_rel_std']:.3f}, hydra "
          f"{t['hydra_rel_std']:.3f}", flush=True)
    return out


def _m(report, view, key):
    return ((report["views"].get(view) or {}).get("consumers") or {}).get(key)


ROWS = [
    "time-sampled dome texture (inputs:texture:file)",
    "dome orientation (xformOp:orient)",
    "poleAxis",
    "inputs:intensity / inputs:color",
    "inputs:exposure",
    "radiometry as usdibl writes it (texture in nits, intensity 1, exposure 0)",
    "RectLight inputs:texture:file",
    "RectLight radiance (intensity 1, normalize false)",
    "UsdVol Volume + OpenVDBAsset",
    "UsdIblProbeAPI attributes (usdibl:sh:*, usdibl:filter:*, ...)",
    "timeCodesPerSecond / framesPerSecond",
]


def _num(x) -> str:
    return "?" if x is None else f"{x:g}"


def honours(report) -> dict:
    """What each consumer honours and drops (rows of ROWS), from the measurements and the import record."""
    views = list(report["views"])
    tviews = [v for v in views if v.startswith("t")]
    t_first, t_last = tviews[0], tviews[-1]
    frozen = next((v for v in views if v.startswith("frozen")), None)
    pole = "poleZ_exposure1" if "poleZ_exposure1" in views else None
    out = {}
    for key, info in report["consumers"].items():
        h = {}
        rec_views = {v["view"]: v for v in info["views"]}
        imp = {n: (v.get("imported") or {}).get("world") or {} for n, v in rec_views.items()}
        ip = info.get("importer_probe") or {}
        m0, m1 = _m(report, t_first, key), _m(report, t_last, key)
        mo = _m(report, frozen, key) if frozen else None
        mp = _m(report, pole, key) if pole else None

        row = ROWS[0]
        if m1:
            s1 = m1["all"]["scale_log"]
            if m1["verdict"] == "match":
                h[row] = f"honoured: {t_last} matches (scale {s1:.4f}, 4x4 error {m1['all']['rel_mae_matched_4x4']:.3f})"
            else:
                h[row] = (f"dropped: {t_last} needs scale {s1:.4f} (the layer's light is x1.25 by then), then "
                          f"matches to {m1['all']['rel_mae_matched_4x4']:.3f} (4x4): it shows the first frame")
            tr = ip.get("time_read")
            if key == "cycles" and tr:
                h[row] += (f". The importer reads the earliest time sample, whatever the scene frame: with samples "
                           f"{', '.join(f'{k}: {v}' for k, v in tr['authored'].items())} and the scene at frame "
                           f"{tr['scene_frame']:g} it loaded {tr['imported']} ({tr['which']}), as a still image")
        row = ROWS[1]
        if key == "storm" and m1:
            h[row] = ("honoured" if m1["verdict"] == "match" else "see the images") + \
                f", time-sampled: {t_last} (48 deg yaw) matches"
        elif mo:
            ok = mo["all"]["rel_mae_matched_4x4"] <= MATCH_4X4
            h[row] = (f"{'honoured' if ok else 'misread'}, one value (the earliest sample): {frozen} matches to "
                      f"{mo['all']['rel_mae_matched_4x4']:.3f} (4x4), scale {mo['all']['scale_log']:.4f}")
            if imp.get(frozen):
                h[row] += (f"; World Mapping node rotation {imp[frozen].get('mapping_rotation_deg')} deg "
                           f"(identity orient: {imp.get(t_first, {}).get('mapping_rotation_deg')})")
        row = ROWS[2]
        if mp:
            bg = mp["background"]
            diag = mp.get("diagnosis")
            if bg["rel_mae_matched_4x4"] <= MATCH_4X4:
                h[row] = (f'"Y" honoured (every view); "Z" honoured: the probe\'s background matches to '
                          f"{bg['rel_mae_matched_4x4']:.3f} (4x4)")
            else:
                h[row] = (f'"Y" honoured (every view); "Z" misread: the probe\'s background differs by '
                          f"{bg['rel_mae_matched_4x4']:.3f} (4x4). Expected (UsdImaging, 90 deg about X) texture "
                          f"axes +X->+X, +Y->+Z, +Z->-Y")
                if diag:
                    h[row] += (f"; seen {diag['dome_texture_axes_to_world']} (that rotation matches to "
                               f"{diag['background_rel_mae_matched_4x4']:.3f}): the sky lands at -Z")
                if imp.get(pole):
                    h[row] += f"; World Mapping node rotation {imp[pole].get('mapping_rotation_deg')} deg"
        row = ROWS[3]
        di = ip.get("dome_inputs") or {}
        if key == "cycles" and di:
            col = next((d for n, d in di.items() if "color" in n), {})
            h[row] = (f"honoured (import): intensity 2 -> World Background strength "
                      f"{di.get('intensity 2', {}).get('background_strength')}; color (0.25, 0.5, 1) -> texture "
                      f"multiplier {col.get('color_multiplier')}")
        else:
            h[row] = "not probed separately (1 and (1, 1, 1) in the layer: see the radiometry row)"
        row = ROWS[4]
        if mp:
            bg, sp, diag = mp["background"], mp["sphere"], mp.get("diagnosis")
            same = bg["rel_mae_matched_4x4"] <= MATCH_4X4
            s_bg = bg["scale_log"] if same else (diag or {}).get("background_scale")
            parts = []
            if same:
                parts.append(f"lighting {'honoured' if abs(sp['scale_log'] - 1) <= SCALE_TOL else 'dropped'} "
                             f"(sphere scale {sp['scale_log']:.3f})")
            if s_bg is not None:
                parts.append(f"{'honoured' if abs(s_bg - 1) <= SCALE_TOL else 'dropped'} for the dome seen by the "
                             f"camera (background scale {s_bg:.3f}; 2 = ignored)")
            h[row] = "; ".join(parts) if parts else "not measured"
            if di.get("exposure 1"):
                h[row] += f"; exposure 1 imports as World Background strength {di['exposure 1']['background_strength']}"
        row = ROWS[5]
        if m0:
            a = m0["all"]
            h[row] = (f"{'honoured' if abs(a['scale_log'] - 1) <= SCALE_TOL else 'differs'}: {t_first} scale "
                      f"{a['scale_log']:.4f} (least squares {a['scale_ls']:.4f}), background "
                      f"{m0['background']['scale_log']:.4f}, sphere {m0['sphere']['scale_log']:.4f}")
        rp = report.get("rect_probe") if key == "cycles" else None
        if rp:
            p, t = rp["boxes"]["plain"], rp["boxes"]["textured"]
            lt = rp["lights"].get("Textured", {})
            dropped = t["cycles_rel_std"] < 0.02 < t["hydra_rel_std"]
            h[ROWS[6]] = (f"{'dropped' if dropped else 'honoured'}: the textured light renders flat (relative std "
                          f"{t['cycles_rel_std']:.3f}; usdibl_hydra {t['hydra_rel_std']:.3f}) at radiance "
                          f"{t['cycles_mean']:.3f}; imported as a Blender {lt.get('blender_type')} "
                          f"{lt.get('shape')} light, use_nodes={lt.get('use_nodes')}, no image node")
            pl = rp["lights"].get("Plain", {})
            h[ROWS[7]] = (f"{p['cycles_mean']:.4f} (usdibl_hydra {p['hydra_mean']:.4f}, UsdLux 1) for a 0.25 m^2 "
                          f"light; imported as {pl.get('energy_W')} W, Blender normalize={pl.get('normalize')}")
        else:
            h[ROWS[6]] = "not measured (no textured RectLight in the demo layer; Storm does not show lights to the camera)"
            h[ROWS[7]] = "not measured"
        vol = ip.get("volume")
        if key == "cycles":
            h[ROWS[8]] = (f"imported as a Blender Volume object ({vol.get('filepath')}, grids {vol.get('grids')}, "
                          f"material: {', '.join(vol.get('material') or []) or 'none'}); not rendered here"
                          if vol else "not imported")
        else:
            h[ROWS[8]] = "not measured (no volume in the demo layer)"
        h[ROWS[9]] = ("ignored, harmless: the schema is not registered in the bpy wheel's USD; no warning, no effect "
                      "on the image")
        lt = info.get("layer_timing") or {}
        if key == "cycles":
            fr = (rec_views.get(t_first) or {}).get("imported") or {}
            h[ROWS[10]] = (f"frame range set to {fr.get('frame_range')}, but the scene's fps stays {fr.get('fps')} "
                           f"(the layer: {_num(lt.get('fps'))}); frame numbers = time codes")
        else:
            h[ROWS[10]] = (f"the wrapper copies the layer's {_num(lt.get('tcps'))} tcps; FrameRecorder takes the time "
                           f"code itself")
        out[key] = {r: h[r] for r in ROWS if r in h}
    return out


def _fmt(x, nd=4):
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{nd}f}"


def write_markdown(report: dict, path: str, rel: str) -> None:
    c = report["consumers"]
    storm, cyc = c.get("storm", {}), c.get("cycles", {})
    lines = ["# Interop: real renderers consume usdibl's layers", "",
             "Generated by `make interop` (`tools/interop/`); numbers in "
             f"[`{rel}/report.json`]({rel}/report.json). Do not edit by hand.", "",
             f"Layer: `{report['layer']}` (the temporal demo, `make demo`). Reference: "
             f"`usdibl_hydra.render`, {report['reference']['spp']} spp. Platform: {report['platform']}, no GPU. "
             "The spatial stage's layers (room meshes, RectLights, far field, volume): "
             "[Spatial layers](#spatial-layers) below.", "",
             "## Consumers", ""]
    if storm:
        g = storm.get("gl", {})
        lines.append(f"- **Hydra Storm** (usdview's renderer), USD {storm.get('usd')} from Blender's `bpy` wheel, "
                     f"`UsdAppUtils.FrameRecorder` (usdrecord's engine): camera light off, dome visible, colour "
                     f"correction disabled, half-float colour AOV. GL: {g.get('gl_renderer')}, "
                     f"{g.get('gl_version')}, EGL platform `{g.get('egl_platform')}` (context made with ctypes).")
    if cyc:
        s = cyc.get("settings", {})
        lines.append(f"- **{cyc.get('consumer')}**, USD {cyc.get('usd')}: `bpy.ops.wm.usd_import` with default "
                     f"options into an empty file with a World, then Cycles CPU, {s.get('spp')} samples, seed 0, "
                     f"box 1 px filter, no denoising, float EXR.")
    lines += ["", "Scene (`tools/interop/scene.py`): a wrapper stage that sublayers the layer unchanged (same "
              "timeCodesPerSecond), a camera at (0, 0, -4) looking down +Z (90 x 53 degrees), and a grey sphere "
              "(UsdPreviewSurface diffuse 0.8, roughness 1, ior 1) at the origin. The background is the dome seen "
              "directly; the sphere shows its irradiance.", "",
              "## How to read the numbers", "",
              "For each consumer image and each view: **scale** s = exp(mean(log Y_hydra - log Y_consumer)) over "
              "luminance (how much the consumer's image must be multiplied by to match; 1 = same radiometry), and "
              "the **relative mean absolute error** sum|s img - ref| / sum|ref| (RGB): *raw* (s = 1), *matched* "
              "(after s), and *4x4* (matched, after 4 x 4 box averaging, which removes most of the Monte Carlo "
              "noise and the texture-filtering difference: usdibl_hydra looks textures up nearest-texel, Storm "
              "and Cycles filter). Regions: background (dome seen directly) and sphere, without a 1.5 px band at "
              "the silhouette.",
              f"Verdict *match*: |s - 1| <= {SCALE_TOL} and 4x4 matched error <= {MATCH_4X4}.", ""]
    nf = report["noise_floor"]
    lines.append(f"Noise floor (usdibl_hydra seed 1 vs seed 0, view {nf['view']}): matched "
                 f"{_fmt(nf['all']['rel_mae_matched'])} full-res, {_fmt(nf['all']['rel_mae_matched_4x4'])} 4x4 "
                 f"(sphere {_fmt(nf['sphere']['rel_mae_matched'])} / {_fmt(nf['sphere']['rel_mae_matched_4x4'])}).")
    lines += ["", "## Results", "",
              "| view | time | consumer | scale s | s (least sq.) | rel. MAE raw | matched | matched 4x4 | "
              "background 4x4 | sphere 4x4 | verdict |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, v in report["views"].items():
        for key, m in v["consumers"].items():
            a = m["all"]
            lines.append(f"| {name} | {v['time']:g} | {key} | {_fmt(a['scale_log'])} | {_fmt(a['scale_ls'])} | "
                         f"{_fmt(a['rel_mae_raw'])} | {_fmt(a['rel_mae_matched'])} | "
                         f"{_fmt(a['rel_mae_matched_4x4'])} | {_fmt(m['background']['rel_mae_matched_4x4'])} | "
                         f"{_fmt(m['sphere']['rel_mae_matched_4x4'])} | {m['verdict']} |")
    lines += ["", "Views: " + "; ".join(f"**{n}**: {v['tests']}" for n, v in report["views"].items()) + ".", "",
              "## Images", "",
              f"Tone-mapped with {report['tone_mapping']}. Difference images: |s img - ref| / mean reference "
              "luminance, white at 25 %.", ""]
    keys = [k for k in ("storm", "cycles") if k in c]
    lines.append("| view | usdibl_hydra (reference) | " + " | ".join(keys) + " | " +
                 " | ".join(f"{k} difference" for k in keys) + " |")
    lines.append("|---" * (2 + 2 * len(keys)) + "|")
    for name, v in report["views"].items():
        p = v["png"]
        cells = [f"![]({rel}/{p['usdibl_hydra']})"]
        cells += [f"![]({rel}/{p[k]})" if k in p else "(not rendered)" for k in keys]
        cells += [f"![]({rel}/{p[k + '_diff']})" if k in p else "" for k in keys]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    rp = report.get("rect_probe")
    if rp:
        p, t = rp["boxes"]["plain"], rp["boxes"]["textured"]
        lines += ["", f"Rect-light probe ({rp['what']}; Cycles only, Storm does not draw lights to the camera):", "",
                  "| usdibl_hydra | Cycles | plain light radiance (hydra / Cycles) | textured light relative std "
                  "(hydra / Cycles) |", "|---|---|---|---|",
                  f"| ![]({rel}/{rp['png']['usdibl_hydra']}) | ![]({rel}/{rp['png']['cycles']}) | "
                  f"{p['hydra_mean']:.4f} / {p['cycles_mean']:.4f} | {t['hydra_rel_std']:.3f} / "
                  f"{t['cycles_rel_std']:.3f} |"]
    lines += ["", "## What each consumer honours and drops", "",
              "| attribute | " + " | ".join(keys) + " |", "|---" * (1 + len(keys)) + "|"]
    attrs = [r for r in ROWS if any(r in report["honours"].get(k, {}) for k in keys)]
    for a in attrs:
        lines.append(f"| {a} | " + " | ".join(report["honours"].get(k, {}).get(a, "") for k in keys) + " |")
    st = ", ".join(f"{v['view']} {v['seconds']:.0f} s" for v in storm.get("views", []))
    cy = ", ".join(f"{v['view']} {v['seconds']:.1f} s" for v in cyc.get("views", []))
    lines += ["", "## What this means for usdibl's layers", ""] + CONSEQUENCES
    lines += ["", "## Notes", ""] + [n.format(storm_seconds=st or "n/a") for n in NOTES]
    lines += [f"- Cycles renders ({cyc.get('settings', {}).get('spp')} samples, {width_of(report)}): {cy or 'n/a'}. "
              f"usdibl_hydra: " + ", ".join(f"{n} {v['reference']['seconds']:.0f} s"
                                            for n, v in report["views"].items()) + ".",
              "- Regenerate: `make interop` (idempotent; the first run creates `.venv-interop`, "
              "about 400 MB of downloads). Another layer with a dome light: `make interop INTEROP_LAYER=path/to/layer.usda`."]
    _, spatial = split_markdown(path)  # keep the spatial section (written by --room-views)
    write_parts(path, "\n".join(lines) + "\n", spatial)


CONSEQUENCES = [
    "Measured with Blender 5.0.1 (USD 0.25.8 inside the bpy wheel); see the table for the numbers.",
    "",
    "- **Storm (usdview) plays the layer as written**: the per-frame texture and the per-frame `xformOp:orient` "
    "both follow the time code, and the texture-in-nits / intensity 1 / exposure 0 convention comes out at the "
    "right brightness.",
    "- **Blender's USD import gives a still**: the earliest time sample of the dome's texture and orientation "
    "(not the scene frame, not the authored default), as a plain image in the World. Everything usdibl authors "
    "for that one frame is read correctly (latlong, poleAxis \"Y\", orientation, intensity, color). To animate it "
    "in Blender, a script has to switch the Environment Texture to an image sequence (the textures are named "
    "`probe.<time code>.exr`, so frame = time code) and keyframe the Mapping node's rotation from "
    "`xformOp:orient`; the import does not.",
    "- **Keep `inputs:exposure` at 0 and the radiance in the texture** (as usdibl does): Blender's importer "
    "drops a dome's exposure, and Storm applies it to the lighting but not to the dome it draws behind the "
    "scene. The alternative in method.md section 4 (a normalised texture with log2(scale) in exposure) would "
    "come out 2^exposure too dark in Blender and in Storm's background.",
    "- **Keep `poleAxis` \"Y\"**: Blender rotates a \"Z\" pole the wrong way (sky at -Z on a Y-up stage); "
    "Storm and usdibl_hydra agree on \"Z\".",
    "- **Rect-light textures** (the spatial stage's lights) do not survive the Blender import: the light "
    "keeps its size and intensity x color (about 5 % bright in Cycles) but renders flat, without the texture's "
    "radiance; for the spatial stage's lights, whose radiance is in the texture, that is 3 orders of magnitude "
    "(see [Spatial layers](#spatial-layers)).",
]


NOTES = [
    "- The bpy wheel's USD is exposed by `import bpy` and then putting "
    "`bpy.utils.resource_path('LOCAL')/python/lib/python3.11/site-packages` on `sys.path` "
    "(`tools/interop/bpy_env.py`); `from pxr import UsdImagingGL, UsdAppUtils` then uses the same monolithic "
    "USD library as Blender's importer. Its only renderer plugin is `HdStormRendererPlugin`.",
    "- Storm runs on Mesa's llvmpipe through EGL's surfaceless platform with a 16 x 16 pbuffer "
    "(`tools/interop/egl_context.py`, ctypes only): OpenGL 4.5 compatibility profile. A view takes 30-80 s on "
    "2 cores (this run: {storm_seconds}), mostly shader compilation and Storm's dome-light prefiltering on the "
    "CPU; the image size hardly matters. Storm's colour AOV is half float, so its EXRs are half float.",
    "- `UsdAppUtils.FrameRecorder` keeps the stage it first recorded: handed another stage with the same prim "
    "paths, it renders the first one again. The script makes one recorder per stage.",
    "- Storm prints `mip level 10 does not exist` for every texture: the textures carry the complete mip chain "
    "(512 x 256 down to 1 x 1 = 10 levels, 0-9) and Storm's reader asks for one more. Harmless.",
    "- Blender's importer writes the dome into the scene's World and drops it silently when the scene has none "
    "(e.g. after `read_factory_settings(use_empty=True)`); the script creates a World first.",
    "- Blender imports the camera with focal length and apertures x100 (18 mm -> 1800 mm, 36 mm -> 3600 mm: "
    "USD's \"tenths of a scene unit\" at metersPerUnit 1), so the field of view is unchanged; it converts the "
    "Y-up stage to Z-up by rotating the root prims 90 degrees about X, dome included.",
    "- The script is named `cycles.py` like Blender's Cycles add-on (module `cycles`); it keeps its own folder "
    "off the front of `sys.path` until `bpy` has loaded its add-ons.",
]


def width_of(report: dict) -> str:
    return f"{report['image']['width']} x {report['image']['height']}"


def print_summary(report: dict) -> None:
    print("\ninterop summary (scale s to match usdibl_hydra; relative MAE after s, 4x4-averaged):")
    for name, v in report["views"].items():
        for key, m in v["consumers"].items():
            a = m["all"]
            print(f"  {name:16s} {key:6s} s={a['scale_log']:.4f}  rel.MAE raw {a['rel_mae_raw']:.4f}, matched "
                  f"{a['rel_mae_matched']:.4f}, 4x4 {a['rel_mae_matched_4x4']:.4f}  {m['verdict']}")
    nf = report["noise_floor"]["all"]
    print(f"  noise floor (hydra seed 1 vs 0): matched {nf['rel_mae_matched']:.4f}, 4x4 {nf['rel_mae_matched_4x4']:.4f}")
    for key, h in report["honours"].items():
        print(f"  {key}:")
        for a, s in h.items():
            print(f"    {a}: {s}")


# ---------------------------------------------------------------------------------------------
# Spatial layers (``--room-views``): the room camera, regions walls / lights / window / sphere
# ---------------------------------------------------------------------------------------------

SPATIAL_REGIONS = ("walls", "lights", "window", "sphere")


def region_metrics(img: np.ndarray, ref: np.ndarray, mask: np.ndarray) -> dict:
    """``metrics`` where the region has signal; for a black reference region (a light source
    switched off in the view) only the mean luminances."""
    yi, yr = img @ LUMA, ref @ LUMA
    if not mask.any():
        return {"pixels": 0}
    mean_i, mean_r = float(yi[mask].mean()), float(yr[mask].mean())
    if mean_r <= 1e-9 or float(np.median(yr[mask])) <= 0.0:
        return {"pixels": int(mask.sum()), "mean_luminance": round(mean_i, 6), "mean_luminance_ref": round(mean_r, 6),
                "reference_black": True}
    if mean_i <= 1e-6 * mean_r:  # nothing there: no scale to fit
        return {"pixels": int(mask.sum()), "mean_luminance": round(mean_i, 6), "mean_luminance_ref": round(mean_r, 6),
                "mean_ratio": round(mean_i / mean_r, 5), "consumer_black": True}
    m = metrics(img, ref, mask)
    m["mean_ratio"] = round(mean_i / mean_r, 5)  # consumer / reference mean luminance
    return m


def _no_nan(x):
    """NaN / inf -> None, recursively (strict JSON)."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _no_nan(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_no_nan(v) for v in x]
    return x


def room_compare(img: np.ndarray, ref: np.ndarray, regions: dict) -> dict:
    if img.shape != ref.shape:
        raise SystemExit(f"compare: image shape {img.shape} differs from the reference {ref.shape}")
    out = {"all": region_metrics(img, ref, np.ones(ref.shape[:2], bool))}
    for name in ("background",) + SPATIAL_REGIONS:
        out[name] = region_metrics(img, ref, regions[name])
    sp = regions["sphere"]
    if sp.any():  # the sphere's colour: is a light's inputs:color honoured (luminance hides it)
        out["sphere"]["mean_rgb"] = [round(float(c), 6) for c in img[sp].mean(axis=0)]
        out["sphere"]["mean_rgb_ref"] = [round(float(c), 6) for c in ref[sp].mean(axis=0)]
    return out


def region_verdict(m: dict) -> str:
    """One region: 'match', 'same picture, xK as bright', 'different picture', 'black (reference has light)',
    or 'black, as the reference' / 'not black (reference black)'."""
    if not m.get("pixels"):
        return "not in view"
    if m.get("reference_black"):
        return "black, as the reference" if m["mean_luminance"] <= 1e-6 else \
            f"lit ({m['mean_luminance']:.3g}) where the reference is black"
    if m.get("consumer_black"):
        return "black (the reference is lit)"
    if m["rel_mae_matched_4x4"] <= MATCH_4X4:
        if abs(m["scale_log"] - 1.0) <= SCALE_TOL:
            return "match"
        return f"same picture, x{1 / m['scale_log']:.3g} as bright"
    return f"different picture (x{1 / m['scale_log']:.3g} as bright)"


def read_consumer_exr(path: str) -> tuple[np.ndarray, int]:
    """The EXR with non-finite pixels set to 0, and their count."""
    img = read_exr(path)
    bad = ~np.isfinite(img).all(axis=-1)
    if bad.any():
        img = np.where(bad[..., None], 0.0, img)
    return img, int(bad.sum())


def spatial_main(args) -> int:
    import tempfile

    import usdibl_hydra  # noqa: F401  (fail early, outside the project venv)

    t0 = time.perf_counter()
    rig = scene.ROOM
    layer = os.path.abspath(args.layer)
    views = scene.load_views(args.room_views)
    os.makedirs(args.docs, exist_ok=True)
    hyd_dir = os.path.join(args.work, "hydra")
    os.makedirs(hyd_dir, exist_ok=True)
    consumers = load_consumers(args.work)
    width = next(iter(consumers.values()))["settings"]["width"]
    height = rig.height(width)
    regions = scene.room_regions(width, height, layer, rig)
    tm = ToneMapper()
    report = {"layer": os.path.relpath(layer), "created_by": "tools/interop/compare.py --room-views",
              "platform": f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPUs",
              "reference": {"renderer": "usdibl_hydra.render", "spp": args.spp, "seed": 0, "max_depth": 5},
              "image": {"width": width, "height": height, **rig.describe()},
              "regions": {k: int(v.sum()) for k, v in regions.items()},
              "emitters": {k: [e["path"] for e in v] for k, v in scene.room_emitters(layer).items()},
              "tone_mapping": tm.name + "; exposure per view: 0.18 / median reference luminance of its lit pixels "
                                        "outside the lights region",
              "thresholds": {"scale_tol": SCALE_TOL, "match_rel_mae_4x4": MATCH_4X4},
              "views": {}, "consumers": consumers}
    refs = {}
    with tempfile.TemporaryDirectory(prefix="usdibl-interop-hydra-") as tmp:
        for name, v in views.items():
            view = dict(v, view=name)
            ref, meta = render_reference(layer, view, tmp, width, height, args.spp, 0,
                                         os.path.join(hyd_dir, f"hydra.{name}.exr"), rig)
            refs[name] = ref
            print(f"compare: usdibl_hydra {name} ({args.spp} spp): {meta['seconds']} s; skipped {meta['skipped']}",
                  flush=True)
            report["views"][name] = {"tests": v["tests"], "overrides": v["overrides"], "deactivate": v["deactivate"],
                                     "only": v.get("only"), "reference": meta, "consumers": {}}
        first = next(iter(views))
        noise, _ = render_reference(layer, dict(views[first], view=first), tmp, width, height, args.spp, 1,
                                    os.path.join(hyd_dir, f"hydra.{first}.seed1.exr"), rig)
    report["noise_floor"] = {"view": first, "what": "usdibl_hydra seed 1 against seed 0",
                             **room_compare(noise, refs[first], regions)}

    own = {}  # each consumer's images, for the volume view against its own room view
    for name in views:
        ref = refs[name]
        entry = report["views"][name]
        yref = ref @ LUMA
        lit = yref[(yref > 0) & ~regions["lights"]]  # the lights seen directly are 1000x the rest
        exposure = 0.18 / max(float(np.median(lit)) if lit.size else 1.0, 1e-12)
        entry["exposure_png"] = round(exposure, 5)
        tm.png(ref, exposure, os.path.join(args.docs, f"hydra.{name}.png"))
        entry["png"] = {"usdibl_hydra": f"hydra.{name}.png"}
        for key, info in consumers.items():
            rec = next((r for r in info["views"] if r["view"] == name), None)
            if rec is None:
                continue
            img, nonfinite = read_consumer_exr(os.path.join(args.work, key, rec["exr"]))
            own.setdefault(key, {})[name] = img
            m = room_compare(img, ref, regions)
            m["nonfinite_pixels"] = nonfinite
            m["verdict"] = {r: region_verdict(m[r]) for r in ("walls", "lights", "window", "sphere")}
            entry["consumers"][key] = m
            tm.png(img, exposure, os.path.join(args.docs, f"{key}.{name}.png"))
            s_diff = m["walls"].get("scale_log") or m["sphere"].get("scale_log") or 1.0
            if not np.isfinite(s_diff):
                s_diff = 1.0
            diff_png(img, ref, s_diff, os.path.join(args.docs, f"{key}.{name}.diff.png"))
            entry["png"][key] = f"{key}.{name}.png"
            entry["png"][key + "_diff"] = f"{key}.{name}.diff.png"
            print(f"compare: {key:6s} {name:14s} " + "  ".join(
                f"{r} s {_fmt(m[r].get('scale_log'), 3)} 4x4 {_fmt(m[r].get('rel_mae_matched_4x4'), 3)} "
                f"Y {_fmt(m[r].get('mean_luminance'), 4)}/{_fmt(m[r].get('mean_luminance_ref'), 4)}"
                for r in ("walls", "lights", "window", "sphere")) + f"  nonfinite {nonfinite}", flush=True)
    # Storm against Cycles, region by region: where both differ from usdibl_hydra alike, the
    # difference is the reference's (e.g. its nearest-texel texture lookups)
    if "storm" in consumers and "cycles" in consumers:
        for name in views:
            if "storm" in own and "cycles" in own and name in own["storm"] and name in own["cycles"]:
                x = room_compare(own["storm"][name], own["cycles"][name], regions)
                report["views"][name]["storm_vs_cycles"] = {
                    r: {k: x[r].get(k) for k in ("scale_log", "rel_mae_matched_4x4", "mean_ratio", "reference_black")
                        if k in x[r]} for r in ("walls", "window", "sphere")}
    # the volume view against the consumer's own room view: what drawing the volume changed
    if "volume" in views and "room" in views:
        for key, imgs in own.items():
            if "volume" in imgs and "room" in imgs:
                a, b = imgs["volume"], imgs["room"]
                d = float(np.sum(np.abs(a - b)) / max(float(np.sum(np.abs(b))), 1e-30))
                report["views"]["volume"]["consumers"][key]["against_own_room"] = {
                    "rel_mae": round(d, 5), "mean_luminance_ratio": round(float((a @ LUMA).mean() / (b @ LUMA).mean()), 5)}
        ra, rb = refs["volume"], refs["room"]
        report["views"]["volume"]["reference"]["against_own_room"] = {
            "rel_mae": round(float(np.sum(np.abs(ra - rb)) / np.sum(np.abs(rb))), 5)}
    # usdibl_hydra on each re-encoded view against the view it re-encodes (the layer as written):
    # does the reference honour the encoding (then its image of the view is the captured lights)?
    for name, v in views.items():
        w = v.get("written")
        if w and w in refs:
            x = room_compare(refs[name], refs[w], regions)
            report["views"][name]["reference"]["against_written"] = {
                "view": w, **{r: x[r] for r in ("all", "walls", "lights", "sphere")}}
    report["sphere_budget"] = sphere_budget(report)
    report["rect_encodings"] = rect_encodings(report, views, temporal_dome_exposure(args.docs))
    report["honours"] = spatial_honours(report)
    report["seconds"] = round(time.perf_counter() - t0, 2)
    report = _no_nan(report)
    tmpf = os.path.join(args.docs, "report.json.tmp")
    with open(tmpf, "w") as f:
        json.dump(report, f, indent=2, allow_nan=False)
    os.replace(tmpf, os.path.join(args.docs, "report.json"))
    write_spatial_markdown(report, args.md, os.path.relpath(args.docs, os.path.dirname(os.path.abspath(args.md))))
    print_spatial_summary(report)
    return 0


ENCODING_VIEWS = ("lights_only", "lights_A", "lights_flat", "lights_B_exposure", "lights_B_intensity",
                  "room", "room_B_exposure", "room_B_intensity")
CHROMA_TOL = 0.01  # max |consumer chromaticity / reference chromaticity - 1| on the sphere for "colour honoured"


def _chroma(rgb):
    """RGB / luminance (1, 1, 1 for a neutral colour)."""
    if not rgb:
        return None
    y = float(np.dot(rgb, LUMA))
    return [float(c) / y for c in rgb] if y > 0 else None


def _ratio(m):
    if not m or "mean_luminance" not in m:
        return None
    return m["mean_luminance"] / max(m["mean_luminance_ref"], 1e-30)


def _enc_row(name, v, who, m, against):
    c, cr = _chroma(m.get("mean_rgb")), _chroma(m.get("mean_rgb_ref"))
    cdev = max(abs(a / b - 1) for a, b in zip(c, cr)) if c and cr else None
    enc = v.get("encoding") or "?"
    return {"view": name, "encoding": f"{enc} (as written)" if name in ("lights_only", "room") else enc, "setup": "lights only" if name.startswith("lights") else
            "whole layer", "consumer": who, "against": against, "sphere_mean_ratio": _r(_ratio(m)),
            "sphere_scale": m.get("scale_log"), "sphere_matched_4x4": m.get("rel_mae_matched_4x4"),
            "sphere_matched": m.get("rel_mae_matched"),
            "sphere_chroma": [round(x, 4) for x in c] if c else None,
            "sphere_chroma_ref": [round(x, 4) for x in cr] if cr else None,
            "sphere_chroma_dev": _r(cdev), "verdict": region_verdict(m)}


def _same(r) -> bool:
    """An encoding row's sphere matches its reference (where the sphere is too small for 4x4 blocks:
    the mean within the scale tolerance and the full-resolution matched error under the 4x4 one)."""
    if not r:
        return False
    if r["verdict"] == "match":
        return True
    m4 = r.get("sphere_matched_4x4")
    return (m4 is None or (isinstance(m4, float) and math.isnan(m4))) and r.get("sphere_mean_ratio") is not None \
        and abs(r["sphere_mean_ratio"] - 1) <= SCALE_TOL and r.get("sphere_matched") is not None \
        and r["sphere_matched"] <= MATCH_4X4


def _r(x, nd=5):
    return None if x is None else round(float(x), nd)


def rect_encodings(report: dict, views: dict, dome_exposure: str | None = None) -> dict:
    """The rect-light encodings (scene.room_views: as written, A, flat, B exposure, B intensity), per
    consumer: the sphere against usdibl_hydra's image of the same view, usdibl_hydra's image against
    its image of the layer as written, what each consumer honours on a RectLight (intensity,
    exposure, color, texture), and the encoding that every consumer reproduces."""
    rv = report["views"]
    if "lights_B_exposure" not in rv or "lights_B_intensity" not in rv:
        return {}
    written = (views.get("room") or {}).get("encoding") or "?"
    av = "lights_A" if "lights_A" in rv else "lights_only" if written == "A" else None  # encoding A, lights only
    enc = (views.get("room") or {}).get("rect_encodings") or {}
    lights = {}
    for path, e in enc.items():
        d = dict(e)
        for k in ("texture", "texture_A", "texture_B"):
            if d.get(k):
                d[k] = os.path.relpath(d[k])
        lights[path.rsplit("/", 1)[-1]] = d
    rows = []
    for name in ENCODING_VIEWS:
        v = rv.get(name)
        if not v:
            continue
        aw = v["reference"].get("against_written")
        if aw:
            rows.append(_enc_row(name, views[name], "usdibl_hydra", aw["sphere"], f"usdibl_hydra {aw['view']}"))
        for key, m in v["consumers"].items():
            rows.append(_enc_row(name, views[name], key, m["sphere"], f"usdibl_hydra {name}"))
    by = {(r["view"], r["consumer"]): r for r in rows}
    ys = ", ".join(f"{n} {e['mean_luminance']:g}" for n, e in lights.items())
    xs = ", ".join(f"{n} {e['exposure_B']:.3f}" for n, e in lights.items())
    tex_std = max((e.get("texture_rel_std") or 0.0) for e in lights.values()) if lights else 0.0
    ckeys = [k for k in ("storm", "cycles") if k in report["consumers"]]

    def cycles_lights(view):
        rec = next((x for x in report["consumers"].get("cycles", {}).get("views", []) if x["view"] == view), {})
        li = rec.get("imported", {}).get("scene", {}).get("lights", {})
        return {n: d for n, d in li.items() if n in lights}

    honours = {}
    for key in ckeys + ["usdibl_hydra"]:
        def rr(view):
            return (by.get((view, key)) or {}).get("sphere_mean_ratio")
        h = {}
        ra, rf, re_, ri = (rr(av) if av else None), rr("lights_flat"), rr("lights_B_exposure"), rr("lights_B_intensity")
        if key == "usdibl_hydra":
            # its own images of the re-encoded views against its image of the layer as written
            def aw(view):
                return ((rv.get(view) or {}).get("reference") or {}).get("against_written", {}).get("sphere")

            def ok(view):
                return _same(by.get((view, key)))
            for a, view, what in (("inputs:intensity", "lights_B_intensity", f"intensity = mean luminance, {ys}"),
                                  ("inputs:exposure", "lights_B_exposure", f"exposure = log2(mean luminance), {xs}")):
                if aw(view):
                    h[a] = (f"{'honoured' if ok(view) else 'differs'}: {view} ({what}) against lights_only "
                            f"(as written): sphere x{rr(view):.4f}, {_sm(aw(view))}")
            cdev = (by.get(("lights_B_intensity", key)) or {}).get("sphere_chroma_dev")
            if cdev is not None:
                h["inputs:color"] = (f"{'honoured' if cdev <= CHROMA_TOL else 'differs'}: the sphere's chromaticity "
                                     f"in lights_B_intensity (colour in inputs:color) is lights_only's to {cdev:.4f}")
            lit = next((m["lights"] for m in rv["lights_only"]["consumers"].values() if "lights" in m), {})
            tv = "lights_flat" if written == "A" else av
            if tv and rr(tv) is not None:
                h["inputs:texture:file"] = (
                    f"{'honoured' if ok(tv) else 'differs'}: "
                    + ("lights_flat (mean radiance in intensity x color, no texture) against lights_only (radiance in "
                       "the texture, intensity 1)" if tv == "lights_flat" else
                       "lights_A (radiance in the texture, intensity 1) against lights_only (as written)")
                    + f": sphere x{rr(tv):.4f}" +
                    (f"; the lights seen directly at {lit['mean_luminance_ref']:.0f} nits (mean luminance of the "
                     f"lights region)" if "mean_luminance_ref" in lit else "") +
                    "; looked up per texel (usdibl_hydra multiplies intensity x 2^exposure x color x texture)")
            honours[key] = h
            continue
        if ri is not None and rf is not None:
            h["inputs:intensity"] = (f"{'honoured' if abs(ri / rf - 1) <= SCALE_TOL and (ra is None or ri / ra > 10) else 'differs'}: "
                                     f"intensity = mean luminance ({ys}) gives sphere x{ri:.3f} (lights_B_intensity), "
                                     f"as the untextured lights_flat x{rf:.3f}" +
                                     (f"; intensity 1 ({av}) x{ra:.3g}" if ra is not None else ""))
        if re_ is not None and ri is not None:
            g = re_ / ri
            if abs(g - 1) <= SCALE_TOL:
                h["inputs:exposure"] = (f"honoured: exposure = log2(mean luminance) ({xs}) gives sphere x{re_:.3f} "
                                        f"(lights_B_exposure), the same as intensity = mean luminance (x{ri:.3f})")
            else:
                h["inputs:exposure"] = (f"{'dropped' if g < 0.01 else 'partly applied'}: lights_B_exposure (exposure "
                                        f"{xs}, intensity 1) gives sphere x{re_:.3g}, x{g:.3g} that of "
                                        f"lights_B_intensity (2^-exposure = 1 / the mean luminance)")
            if key == "cycles":
                h["inputs:exposure"] += "; imported as Blender light exposure " + ", ".join(
                    f"{n} {d.get('exposure')}" for n, d in cycles_lights("lights_B_exposure").items())
        rI = by.get(("lights_B_intensity", key)) or {}
        cdev = rI.get("sphere_chroma_dev")
        c, cr = rI.get("sphere_chroma"), rI.get("sphere_chroma_ref")
        if cdev is not None and c and cr:
            neutral = max(abs(x - 1) for x in c)
            verdict_c = "honoured" if cdev <= CHROMA_TOL else ("dropped" if neutral < cdev else "differs")
            h["inputs:color"] = (f"{verdict_c}: the sphere's chromaticity RGB/Y in lights_B_intensity (colour in "
                                 f"inputs:color, texture normalised) is ({', '.join(f'{x:.3f}' for x in c)}), "
                                 f"usdibl_hydra ({', '.join(f'{x:.3f}' for x in cr)}): off by {cdev:.4f} (a neutral "
                                 f"light would be off by {max(abs(x - 1) for x in cr):.3f})")
            if key == "cycles":
                h["inputs:color"] += "; imported as Blender light colour " + ", ".join(
                    f"{n} {tuple(round(x, 4) for x in d['color'])}" for n, d in cycles_lights("lights_B_intensity").items())
        if ra is not None:
            h["inputs:texture:file"] = (f"{'dropped' if ra < 0.01 else 'read'}: radiance in the texture with intensity "
                                        f"1 ({av}) gives sphere x{ra:.3g} (the light emits intensity x color = 1, not "
                                        f"the texture's {ys} nits)")
        else:
            h["inputs:texture:file"] = "not measured (no encoding-A view)"
        if key == "storm":
            h["inputs:texture:file"] += ("; Storm approximates each area light by a point light of intensity x "
                                         "2^exposure x color x area (HdStLight), no texture lookup")
        else:
            h["inputs:texture:file"] += "; the imported lights have no image node (lights_B_intensity: " + ", ".join(
                f"{n}: {d['blender_type']} {d['shape']}, {d['energy_W']:.5g} W, texture images "
                f"{d['texture_images'] or 'none'}" for n, d in cycles_lights("lights_B_intensity").items()) + ")"
        honours[key] = h
    # which encoding every consumer reproduces: as well as an untextured light of the same mean
    # radiance (lights_flat: each consumer's own light model) and usdibl_hydra as written
    works = {}
    for name in [n for n in (av, "lights_B_exposure", "lights_B_intensity") if n]:
        ok = {}
        for key in ckeys:
            r, f = (by.get((name, key)) or {}).get("sphere_mean_ratio"), (by.get(("lights_flat", key)) or
                                                                           {}).get("sphere_mean_ratio")
            ok[key] = r is not None and f is not None and abs(r / f - 1) <= SCALE_TOL
        hy = by.get((name, "usdibl_hydra"))
        ok["usdibl_hydra"] = True if name == "lights_only" else _same(hy)
        works[name] = ok
    return {"what": "RectLight encodings of method.md section 4: A (radiance in the texture, intensity 1, exposure 0, "
                    "color 1, normalize false), flat (no texture, mean radiance in intensity x color), B (texture / "
                    "its mean RGB, color = mean RGB / mean luminance, the mean luminance in exposure as log2, or in "
                    "intensity); consumers against usdibl_hydra's image of the same view, usdibl_hydra against its "
                    "image of the view as written",
            "written": written, "a_view": av,
            "lights": lights, "texture_rel_std_max": _r(tex_std, 6), "rows": rows, "honours": honours,
            "reproduced": works,
            "recommendation": encoding_recommendation(report, by, works, tex_std, written, av, dome_exposure)}


def encoding_recommendation(report, by, works, tex_std, written, av, dome_exposure=None) -> list:
    """The recommendation lines, from the measurements (``dome_exposure``: the temporal part's
    findings on a DomeLight's inputs:exposure per consumer, where that report exists)."""
    keys = [k for k in ("storm", "cycles") if k in report["consumers"]]
    good = [n for n in ("lights_B_intensity", "lights_B_exposure", av) if n and all(works.get(n, {}).values())]
    label = {av: "A (radiance in the texture, intensity 1)",
             "lights_B_exposure": "B with the scale in exposure (log2 of the mean luminance, intensity 1)",
             "lights_B_intensity": "B with the scale in intensity (intensity = mean luminance, exposure 0)"}

    def rat(view, key):
        r = (by.get((view, key)) or {}).get("sphere_mean_ratio")
        return "n/a" if r is None else (f"x{r:.3g}" if r < 0.01 else f"x{r:.3f}")

    def room_of(n):
        return ("room" if written == "A" else None) if n == av else "room_B_" + n.split("_")[-1]

    def whole(n):
        r = room_of(n)
        return f"{r}: " + ", ".join(f"{k} {rat(r, k)}" for k in keys) if r else "not rendered"

    out = []
    if good:
        best = good[0]
        bs = [n for n in good if n != av]
        how = ("inputs:intensity = the mean luminance, inputs:exposure 0" if best == "lights_B_intensity" else
               "inputs:exposure = log2(mean luminance), inputs:intensity 1" if best == "lights_B_exposure" else
               "intensity 1, exposure 0")
        txt = f"**Write rect lights in encoding {label[best]}**: "
        txt += ("the texture divided by its mean RGB, inputs:color = the mean RGB / its luminance, " if best != av
                else "the radiance in the texture, color 1, ") + f"{how}, normalize false. "
        if len(bs) > 1:
            txt += ("Both B encodings are reproduced by every consumer measured, with the same numbers: sphere "
                    "(lights only) " + "; ".join(f"{n}: " + ", ".join(f"{k} {rat(n, k)}" for k in keys) +
                                                 f", usdibl_hydra against the layer as written {rat(n, 'usdibl_hydra')}"
                                                 for n in bs) +
                    "; whole layer " + "; ".join(whole(n) for n in bs) +
                    ". The intensity form is preferred because it keeps inputs:exposure at 0 on every light: "
                    "a RectLight's exposure is honoured by all three")
            txt += (f", a DomeLight's is not everywhere (the temporal part: {dome_exposure})." if dome_exposure else
                    ", a DomeLight's is not everywhere (see the temporal part above).")
        else:
            txt += ("It is the only encoding measured here that every consumer reproduces as well as its light model "
                    "allows: sphere (lights only) " + ", ".join(f"{k} {rat(best, k)}" for k in keys) +
                    f", usdibl_hydra against the layer as written {rat(best, 'usdibl_hydra')}; whole layer "
                    f"{whole(best)}.")
        if best != "lights_only" or written != "A":
            txt += (f" As written (encoding {written}), the room's sphere is " +
                    ", ".join(f"{k} {rat('room', k)}" for k in keys) + ".")
        out.append(txt)
    else:
        out.append("No encoding measured here is reproduced by every consumer (see the table).")
    for n in [x for x in (av, "lights_B_exposure", "lights_B_intensity") if x]:
        bad = [k for k, v in works.get(n, {}).items() if not v]
        if bad:
            out.append(f"Encoding {label[n]} ({n}) fails in {', '.join(bad)}: sphere " +
                       ", ".join(f"{k} {rat(n, k)}" for k in keys) +
                       (" (the texture is dropped and the radiance was in it)." if n == av else "."))
    out.append(f"What is lost where the texture is dropped (Storm, Blender/Cycles): its spatial variation, the light "
               f"emitting its mean radiance uniformly over its rectangle. The demo's light textures are "
               + (f"uniform (relative std of their luminance {tex_std:.3g}), so nothing is lost here"
                  if tex_std < 1e-3 else f"not uniform (relative std of their luminance up to {tex_std:.3g})") +
               "; with encoding B a non-uniform light keeps its power and colour there but not its pattern "
               f"(usdibl_hydra keeps it). Storm also approximates each area light by a point light (lights_flat "
               f"sphere {rat('lights_flat', 'storm')}, the same with B), and neither draws the lights to the camera.")
    rv = report["views"]
    wb = {k: ((rv.get("room_B_intensity") or {}).get("consumers", {}).get(k) or {}).get("walls", {}) for k in keys}
    wa = {k: ((rv.get("room") or {}).get("consumers", {}).get(k) or {}).get("walls", {}) for k in keys}
    hw = (((rv.get("room_B_intensity") or {}).get("reference") or {}).get("against_written") or {}).get("walls", {})
    if written == "A" and all("mean_ratio" in wb[k] and "mean_ratio" in wa[k] for k in keys) and "mean_ratio" in hw:
        out.append("With the lights at their captured radiance the walls seen directly change in the consumers: "
                   "room walls " + ", ".join(f"{k} x{wa[k]['mean_ratio']:.3f} -> x{wb[k]['mean_ratio']:.3f} "
                                             f"(4x4 {wb[k]['rel_mae_matched_4x4']:.3f})" for k in keys) +
                   f" as written -> B, usdibl_hydra's walls unchanged (x{hw['mean_ratio']:.4f}): both keep a specular "
                   "lobe on the walls' UsdPreviewSurface (specularColor 0 is not honoured, see the table below) and "
                   "reflect the ceiling lights, which were too dark to show before (diffuse is black). A material "
                   "matter of the emissive meshes, not of the lights' encoding.")
    return out


def temporal_dome_exposure(docs: str) -> str | None:
    """What the temporal part found for a DomeLight's inputs:exposure, per consumer (its report.json)."""
    rep = load_json(os.path.join(docs, os.pardir, "report.json"))
    if not rep:
        return None
    parts = []
    for k, h in (rep.get("honours") or {}).items():
        t = h.get("inputs:exposure")
        if t:
            parts.append(f"{k}: {t}")
    return "; ".join(parts) or None


def sphere_budget(report: dict) -> dict:
    """Mean sphere luminance per light source (the *_only views) and in the room, per renderer."""
    out = {}
    for name, v in report["views"].items():
        sp = {"usdibl_hydra": None}
        for key, m in v["consumers"].items():
            sp[key] = m["sphere"].get("mean_luminance")
            sp["usdibl_hydra"] = m["sphere"].get("mean_luminance_ref")
        out[name] = sp
    return out


SPATIAL_ROWS = [
    "emissive UsdPreviewSurface (emissiveColor from a float32 EXR UsdUVTexture) seen by the camera",
    "emissive meshes as light sources (they light the sphere)",
    "diffuse and specular black (the meshes only emit)",
    "RectLight radiance in inputs:texture:file (intensity 1)",
    "RectLight inputs:intensity x inputs:color, size, normalize false (no texture)",
    "RectLights seen by the camera",
    "far-field DomeLight_1 (latlong, poleAxis Y) seen directly",
    "far-field dome occluded by the room",
    "PortalLight (the window)",
    "UsdVol Volume + OpenVDBAsset fields",
    "purpose guide (focal volume, probe points, point cloud)",
    "payload (the point cloud on /World/PointCloud)",
    "usdibl API schemas (UsdIblExtractedLightAPI, UsdIblReprojectedSurfaceAPI, ...)",
]


def _sv(report, view, key, region=None):
    m = ((report["views"].get(view) or {}).get("consumers") or {}).get(key)
    return m if region is None or m is None else m.get(region)


def _x(m) -> str:
    """'x<mean ratio>' of a region's metrics (consumer / reference mean luminance)."""
    if not m or "mean_luminance" not in m:
        return "n/a"
    r = m["mean_luminance"] / max(m["mean_luminance_ref"], 1e-30)
    return f"x{r:.3g}" if r < 0.01 else f"x{r:.3f}"


def _sm(m) -> str:
    """'s <scale>, 4x4 <matched error>' of a region's metrics."""
    if not m or "scale_log" not in m:
        return "n/a"
    return f"s {m['scale_log']:.3f}, 4x4 {m['rel_mae_matched_4x4']:.3f}"


def _ok(m) -> bool:
    return bool(m) and "scale_log" in m and abs(m["scale_log"] - 1) <= SCALE_TOL and \
        m["rel_mae_matched_4x4"] <= MATCH_4X4


def spatial_honours(report: dict) -> dict:
    """What each consumer honours and drops of the spatial layers (rows of SPATIAL_ROWS), from the
    measurements and from what each consumer recorded (Storm: the stage it was handed; Cycles: the
    import's node graphs, lights, volumes)."""
    out = {}
    views = report["views"]
    for key, info in report["consumers"].items():
        h = {}
        rec = {v["view"]: v for v in info["views"]}
        imp = (rec.get("room") or {}).get("imported", {}).get("scene", {})
        w_room, w_only = _sv(report, "room", key, "walls"), _sv(report, "walls_only", key, "walls")
        r = SPATIAL_ROWS
        # emission seen directly
        txt = (f"{'honoured' if _ok(w_only) else 'differs'}: walls {_sm(w_only)} with the meshes alone "
               f"(walls_only), {_sm(w_room)} in the room")
        if key == "cycles":
            mat = next(iter(imp.get("meshes", {}).values()), {}).get("materials", [{}])[0] if imp else {}
            ec = mat.get("Emission Color") or {}
            if isinstance(ec, dict) and ec.get("linked"):
                txt += (f"; imported as Principled BSDF Emission Color <- Image Texture ({ec.get('colorspace')}, "
                        f"{ec.get('extension')}, {ec.get('interpolation')}, float {ec.get('float_buffer')}), "
                        f"Emission Strength {mat.get('Emission Strength')}")
        h[r[0]] = txt
        # emissive meshes light the sphere
        sp = _sv(report, "walls_only", key, "sphere")
        ref_y = (sp or {}).get("mean_luminance_ref")
        if sp and sp.get("mean_luminance", 0) <= 1e-6 * max(ref_y or 0, 1e-12):
            h[r[1]] = (f"dropped: in walls_only the sphere is black (usdibl_hydra: mean luminance {ref_y:.3f}). "
                       f"A rasteriser: emission is drawn where the mesh is seen, it lights nothing")
        elif sp:
            h[r[1]] = (f"{'honoured' if _ok(sp) else 'differs'}: walls_only sphere {_sm(sp)}, mean {_x(sp)} "
                       f"({sp['mean_luminance']:.4f} vs {ref_y:.4f})")
        # black diffuse / specular
        if key == "storm" and w_room and w_only and "mean_luminance" in w_room:
            extra = w_room["mean_luminance"] / max(w_only["mean_luminance"], 1e-30) - 1
            h[r[2]] = (f"not quite: the walls are {100 * extra:.1f} % brighter in the room than with the meshes alone "
                       f"(walls_only): Storm's UsdPreviewSurface keeps a Fresnel term with specularColor 0 "
                       f"(F0 = specularColor, F90 = 1 in the specular workflow) and reflects the dome and the "
                       f"lights at grazing angles")
        elif key == "cycles" and imp:
            mat = next(iter(imp.get("meshes", {}).values()), {}).get("materials", [{}])[0]
            h[r[2]] = (f"diffuse black honoured (Base Color {mat.get('Base Color')}); specularColor 0 dropped: the "
                       f"Principled BSDF keeps Specular IOR Level {mat.get('Specular IOR Level')}, IOR "
                       f"{mat.get('IOR')}, Roughness {mat.get('Roughness')}, so the walls reflect the room: "
                       f"walls_only walls {_x(w_only)} as bright")
        # textured rect lights
        av = "lights_A" if "lights_A" in views else "lights_only"
        lo = _sv(report, av, key, "sphere")
        if lo:
            h[r[3]] = (f"dropped: {av} sphere {_x(lo)} ({lo['mean_luminance']:.4f} vs "
                       f"{lo['mean_luminance_ref']:.3f}): the lights come out at radiance intensity x color = 1 "
                       f"instead of the texture's (1e2-1e3 nits)")
            if key == "storm":
                h[r[3]] += ("; Storm approximates every area light by a point light of intensity x color x area "
                            "(HdStLight::_ApproximateAreaLight) and never reads the texture")
            else:
                lights = (rec.get(av) or {}).get("imported", {}).get("scene", {}).get("lights", {})
                d = [f"{n}: {li['blender_type']} {li['shape']} {li['size'][0]:.3f} x {li['size'][1]:.3f} m, "
                     f"{li['energy_W']:.4g} W, texture images {li['texture_images'] or 'none'}"
                     for n, li in lights.items()]
                h[r[3]] += "; imported as " + "; ".join(d)
        lf = _sv(report, "lights_flat", key, "sphere")
        if lf:
            h[r[4]] = (f"{'honoured' if _ok(lf) else 'approximated'}: lights_flat sphere {_sm(lf)}, mean {_x(lf)}")
            if key == "storm":
                h[r[4]] += (" (a point light at the light's centre: no cosine falloff at the light, spot cutoff "
                            "90 degrees, no shadows)")
            else:
                lights = (rec.get("lights_flat") or {}).get("imported", {}).get("scene", {}).get("lights", {})
                h[r[4]] += ("; energy " + ", ".join(f"{n} {li['energy_W']:.6g} W" for n, li in lights.items()) +
                            " = pi x intensity (normalize false)")
        li = _sv(report, "room", key, "lights")
        if li and "mean_luminance_ref" in li:
            why = ("Storm does not draw lights" if key == "storm" else
                   "the importer turns camera visibility off (visible_camera " +
                   ", ".join(str(v.get("visible_camera")) for v in imp.get("lights", {}).values()) + ")")
            h[r[5]] = (f"not drawn ({why}): the camera sees the ceiling behind them, {_x(li)} of usdibl_hydra's "
                       f"{li['mean_luminance_ref']:.0f} nits")
        # far field seen
        ff_w, ff_win = _sv(report, "farfield_only", key, "walls"), _sv(report, "room", key, "window")
        sc = (views.get("room") or {}).get("storm_vs_cycles", {}).get("window", {})
        txt = f"farfield_only (the dome all around): {_sm(ff_w)}; through the window in the room: {_sm(ff_win)}, mean {_x(ff_win)}"
        if sc.get("rel_mae_matched_4x4") is not None:
            txt += (f"; Storm and Cycles agree on the window to {sc['rel_mae_matched_4x4']:.3f} (4x4): the difference "
                    f"is usdibl_hydra's nearest-texel lookup of the {_farfield_res(report)} far field")
        if key == "cycles":
            wd = imp.get("world", {})
            txt += f"; imported into the World ({wd.get('texture')}, mapping {wd.get('mapping_rotation_deg')} deg)"
        h[r[6]] = txt
        # dome occlusion
        b = report.get("sphere_budget", {})
        try:
            room, walls, lights, ff = (b[v][key] for v in ("room", "walls_only", "lights_only", "farfield_only"))
            rref = [b[v]["usdibl_hydra"] for v in ("room", "walls_only", "lights_only", "farfield_only")]
            through = rref[0] - rref[1] - rref[2]
            if key == "storm":
                h[r[7]] = (f"not occluded: the room's sphere {room:.4f} = lights_only {lights:.4f} + farfield_only "
                           f"{ff:.4f} (+ walls_only {walls:.4f}): Storm's dome lighting has no shadows, the sphere gets "
                           f"the whole dome ({ff:.3f}) where usdibl_hydra gets {through:+.4f} through the window "
                           f"(room - walls_only - lights_only: nothing within noise)")
            else:
                rest = room - walls - lights
                h[r[7]] = (f"occluded: the room's sphere {room:.4f} = walls_only {walls:.4f} + lights_only {lights:.4f} "
                           f"{'+' if rest >= 0 else '-'} {abs(rest):.4f} through the window and from the imported "
                           f"portal light (usdibl_hydra: {through:+.4f}, nothing within noise; the dome alone, no "
                           f"room, gives {ff:.3f})")
        except (KeyError, TypeError):
            pass
        # portal
        if key == "storm":
            h[r[8]] = "ignored: UsdImaging warns 'Selected hydra renderer doesn't support prim type PortalLight'"
        else:
            po = {n: li for n, li in imp.get("lights", {}).items()
                  if n not in ("Light_1", "Light_2") and li.get("blender_type") == "POINT"}
            h[r[8]] = ("imported as a light that emits: " + "; ".join(
                f"{n}: {li['blender_type']}, {li['energy_W']:.4g} W, is_portal {li['is_portal']}" for n, li in po.items())
                + " (UsdLux: a portal only guides the dome's sampling)") if po else "not imported"
        # volume
        vo = (views.get("volume") or {}).get("consumers", {}).get(key)
        if vo:
            own_room = vo.get("against_own_room", {})
            if key == "storm":
                h[r[9]] = (f"drawn, wrongly: the volume view is corrupt on this GL (Mesa llvmpipe): "
                           f"{vo['nonfinite_pixels']} of {report['image']['width'] * report['image']['height']} pixels "
                           f"NaN/inf, rectangular blocks of garbage over the whole image, mean luminance "
                           f"x{own_room.get('mean_luminance_ratio', 0):.3g} that of its own room view, different "
                           f"from run to run; not conclusive for Storm on a GPU")
            else:
                vols = (rec.get("volume") or {}).get("imported", {}).get("scene", {}).get("volumes", {})
                d = "; ".join(f"{n}: {v['filepath']}, grids {v['grids']}, material "
                              f"{[m.get('material') for m in v['materials']] or 'none'}" for n, v in vols.items())
                h[r[9]] = (f"imported, not rendered: a Volume object ({d}); the image is "
                           f"{'identical to' if own_room.get('rel_mae', 1) == 0 else 'different from'} the room view "
                           f"(rel. MAE {own_room.get('rel_mae')}): the import makes no volume material and no grid "
                           f"is named density, Cycles draws nothing")
        # guides
        stg = (rec.get("room") or {}).get("stage", {})
        if key == "storm":
            h[r[10]] = ("not drawn (included purposes default, render): " + ", ".join(stg.get("not_drawn_purpose", [])))
            pl = stg.get("payloads") or []
            h[r[11]] = ("loaded with the stage (" + ", ".join(f"{p['path']} loaded {p['loaded']}, composed type "
                                                         f"{p['type']}" for p in pl) +
                        "): not drawable whatever the purpose, the root's 'def Xform' is stronger than the payload's "
                        "'def Points'") if pl else "no payload"
        else:
            others = imp.get("other", [])
            h[r[10]] = ("not imported (import_guide is off by default): no Volume, Points or point-cloud object; "
                        f"non-mesh objects made: {', '.join(others)}")
            h[r[11]] = ("nothing imported for /World/PointCloud (guide, and composed as an Xform: see the Storm "
                        "column)")
        unreg = ((report["consumers"].get("storm") or {}).get("views") or [{}])[0].get("stage", {}).get(
            "unregistered_api_schemas") or []
        h[r[12]] = ("ignored, harmless: not registered in the bpy wheel's USD (" + ", ".join(unreg) +
                    " are dropped from the prims' applied schemas); no warning, no effect") if unreg else \
            "ignored (not registered in the bpy wheel's USD)"
        out[key] = h
    return out


def _farfield_res(report: dict) -> str:
    try:
        from pxr import Usd

        st = Usd.Stage.Open(os.path.join(os.getcwd(), report["layer"]))
        for prim in st.Traverse():
            if prim.GetTypeName() in ("DomeLight", "DomeLight_1"):
                a = prim.GetAttribute("inputs:texture:file").Get()
                import OpenImageIO as oiio

                sp = oiio.ImageInput.open(a.resolvedPath)
                w, hh = sp.spec().width, sp.spec().height
                sp.close()
                return f"{w} x {hh}"
    except Exception:  # noqa: BLE001  (a label only)
        pass
    return "lat-long"


SPATIAL_MARK = "<!-- interop:spatial (generated by tools/interop/compare.py --room-views; do not edit) -->"


def split_markdown(path: str) -> tuple[str, str]:
    """(temporal part, spatial part) of the report, split at SPATIAL_MARK ('' where missing)."""
    if not os.path.isfile(path):
        return "", ""
    with open(path) as f:
        text = f.read()
    i = text.find(SPATIAL_MARK)
    return (text, "") if i < 0 else (text[:i].rstrip("\n") + "\n", text[i:])


def write_parts(path: str, temporal: str, spatial: str) -> None:
    text = temporal.rstrip("\n") + "\n"
    if spatial:
        text += "\n" + spatial.rstrip("\n") + "\n"
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def write_spatial_markdown(report: dict, path: str, rel: str) -> None:
    c = report["consumers"]
    keys = [k for k in ("storm", "cycles") if k in c]
    im = report["image"]
    st, cy = c.get("storm", {}), c.get("cycles", {})
    lines = [SPATIAL_MARK, "", "## Spatial layers", "",
             f"Layer: `{report['layer']}` (`usdibl spatial`: room meshes with emissive textures, extracted "
             f"RectLights, a far-field dome through the window, the focal volume; `make demo`). Numbers in "
             f"[`{rel}/report.json`]({rel}/report.json). Reference: `usdibl_hydra.render`, "
             f"{report['reference']['spp']} spp, max depth {report['reference']['max_depth']}; "
             f"Storm as above, width {st.get('settings', {}).get('width')}; Cycles "
             f"{cy.get('settings', {}).get('spp')} samples, max bounces {cy.get('settings', {}).get('max_bounces')}; "
             f"all {im['width']} x {im['height']}, at the default time code (the layer is static).", "",
             f"Scene (`scene.ROOM`): the wrapper sublayers the layer unchanged; a camera inside the room at "
             f"{tuple(im['camera_pos'])} (rotateY {im['rotate_y_deg']:g}, rotateX {im['rotate_x_deg']:g}, "
             f"{im['focal_mm']:g} mm on {im['aperture_mm'][0]:g} x {im['aperture_mm'][1]:g} mm: 112 x 74 degrees) "
             f"looking across the room at the window, and the grey sphere (albedo {im['albedo']}) of radius "
             f"{im['sphere_radius']} at {tuple(im['sphere_centre'])}. The camera sees the room meshes' emission "
             f"directly; the sphere shows what lights it.", "",
             "Regions (cast from the camera against the sphere, the layer's RectLights and its PortalLight, "
             "without a 1.5 px band at every edge): **walls** (room meshes seen directly), **lights** (the "
             "RectLights seen directly), **window** (the far field through the opening), **sphere**. Pixels: " +
             ", ".join(f"{k} {v}" for k, v in report["regions"].items() if k != "background") + ".",
             "Metrics as above (s, matched 4x4 per region); *mean* = consumer / reference mean luminance of the "
             "region, which is what counts when a light source is missing. Views: " +
             "; ".join(f"**{n}**: {v['tests']}" for n, v in report["views"].items()) + ".", ""]
    nf = report["noise_floor"]
    lines.append(f"Noise floor (usdibl_hydra seed 1 vs 0, {nf['view']}): walls {_fmt(nf['walls'].get('rel_mae_matched_4x4'))}, "
                 f"sphere {_fmt(nf['sphere'].get('rel_mae_matched_4x4'))} (4x4).")
    lines += ["", "### Results", "",
              "| view | consumer | walls s | walls 4x4 | window mean | window 4x4 | sphere s | sphere 4x4 | sphere mean "
              "(consumer / hydra) | verdict (walls; sphere) |", "|---|---|---|---|---|---|---|---|---|---|"]
    for name, v in report["views"].items():
        for key, m in v["consumers"].items():
            w, win, sp = m["walls"], m["window"], m["sphere"]
            y = (f"{_x(sp)} ({sp['mean_luminance']:.4g} / {sp['mean_luminance_ref']:.4g})"
                 if "mean_luminance" in sp else "n/a")
            extra = f"; {m['nonfinite_pixels']} non-finite pixels" if m.get("nonfinite_pixels") else ""
            lines.append(f"| {name} | {key} | {_fmt(w.get('scale_log'))} | {_fmt(w.get('rel_mae_matched_4x4'))} | "
                         f"{_x(win) if 'scale_log' in win else 'n/a'} | {_fmt(win.get('rel_mae_matched_4x4'))} | "
                         f"{_fmt(sp.get('scale_log'))} | {_fmt(sp.get('rel_mae_matched_4x4'))} | {y} | "
                         f"{m['verdict']['walls']}; {m['verdict']['sphere']}{extra} |")
    xs = [(n, v["storm_vs_cycles"]) for n, v in report["views"].items() if v.get("storm_vs_cycles")]
    if xs:
        lines += ["", "Storm against Cycles, matched 4x4 (where both differ from usdibl_hydra alike, the difference is "
                      "the reference's): " + "; ".join(
                          f"{n}: " + ", ".join(f"{r} {_fmt(x[r].get('rel_mae_matched_4x4'), 3)}" for r in x
                                               if x[r].get("rel_mae_matched_4x4") is not None) for n, x in xs) + "."]
    b = report["sphere_budget"]
    lines += ["", "Sphere mean luminance by light source (the *_only views isolate one each):", "",
              "| view | usdibl_hydra | " + " | ".join(keys) + " |", "|---" * (2 + len(keys)) + "|"]
    for name, row in b.items():
        lines.append(f"| {name} | {_fmt(row.get('usdibl_hydra'))} | " +
                     " | ".join(_fmt(row.get(k)) for k in keys) + " |")
    lines += rect_encoding_markdown(report)
    lines += ["", "### Images", "",
              "Tone-mapped as above, one exposure per view: 0.18 / the median reference luminance of its lit "
              "pixels outside the lights region. "
              "Differences: |s img - ref| / mean reference luminance, white at 25 %, s of the walls.", "",
              "| view | usdibl_hydra (reference) | " + " | ".join(keys) + " | " +
              " | ".join(f"{k} difference" for k in keys) + " |", "|---" * (2 + 2 * len(keys)) + "|"]
    for name, v in report["views"].items():
        p = v["png"]
        cells = [f"![]({rel}/{p['usdibl_hydra']})"] + [f"![]({rel}/{p[k]})" if k in p else "(not rendered)"
                                                       for k in keys]
        cells += [f"![]({rel}/{p[k + '_diff']})" if k in p else "" for k in keys]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", "### What each consumer honours and drops (spatial layers)", "",
              "| attribute | " + " | ".join(keys) + " |", "|---" * (1 + len(keys)) + "|"]
    for a in SPATIAL_ROWS:
        if any(a in report["honours"].get(k, {}) for k in keys):
            lines.append(f"| {a} | " + " | ".join(report["honours"].get(k, {}).get(a, "") for k in keys) + " |")
    lines += ["", "### What this means for usdibl's spatial layers", ""] + spatial_consequences(report)
    sv = ", ".join(f"{v['view']} {v['seconds']:.1f} s" for v in st.get("views", []))
    cv = ", ".join(f"{v['view']} {v['seconds']:.1f} s" for v in cy.get("views", []))
    hv = ", ".join(f"{n} {v['reference']['seconds']:.0f} s" for n, v in report["views"].items())
    lines += ["", "### Notes", "",
              f"- Render times (2 cores): Storm {sv or 'n/a'}; Cycles {cv or 'n/a'}; usdibl_hydra {hv}.",
              "- usdibl_hydra skips " + "; ".join(sorted({s for v in report["views"].values()
                                                           for s in v["reference"]["skipped"]})) + ".",
              "- Cycles renders into a new World whose background is made black first: a new World is grey "
              "(0.05), which would light the views that deactivate the far field.",
              "- Regenerate: `make interop` (both parts) or `make interop-spatial` (this part only); another spatial "
              "layer: `make interop INTEROP_SPATIAL_LAYER=path/to/spatial.usda`."]
    temporal, _ = split_markdown(path)
    if not temporal:
        temporal = ("# Interop: real renderers consume usdibl's layers\n\n(The temporal part is written by "
                    "`make interop`.)\n")
    write_parts(path, temporal, "\n".join(lines) + "\n")


def rect_encoding_markdown(report: dict) -> list:
    e = report.get("rect_encodings")
    if not e:
        return []
    lines = ["", "### RectLight encodings", "",
             "Which way of writing the extracted lights' radiance each consumer reproduces (method.md section 4). "
             "**A**: radiance in `inputs:texture:file`, intensity 1, exposure 0, color 1, normalize false. "
             f"The layer is written in **{e['written']}** (lights_only, room)" +
             (f"; {e['a_view']} is A made from it" if e.get("a_view") not in (None, "lights_only") else "") +
             ". **flat** (lights_flat): no texture, the mean radiance in intensity x color. "
             "**B**: the texture divided by its mean RGB (per channel, a new float32 EXR in the work folder), "
             "`inputs:color` = mean RGB / mean luminance (Rec.709), normalize false, and the mean luminance either "
             "in `inputs:exposure` as log2 with intensity 1 (**B, exposure**: lights_B_exposure, room_B_exposure) "
             "or in `inputs:intensity` with exposure 0 (**B, intensity**: lights_B_intensity, room_B_intensity). "
             "UsdLux gives all of them the same radiance. Consumers are compared with usdibl_hydra's image of the "
             "same view; usdibl_hydra's image of each re-encoded view with its image of the view as written "
             "(against). *RGB/Y*: the sphere's mean colour over its luminance (the lights' colour; luminance does "
             "not show inputs:color).", "",
             "| light | mean radiance (RGB) | mean luminance | color (B) | exposure (B) | texture | texture rel. std |",
             "|---|---|---|---|---|---|---|"]
    for n, d in e["lights"].items():
        lines.append(f"| {n} | {tuple(d['mean_radiance'])} | {d['mean_luminance']:g} | {tuple(d['color'])} | "
                     f"{d['exposure_B']:.4f} | {d['texture_size'][0]} x {d['texture_size'][1]} | "
                     f"{d['texture_rel_std']:.3g} |")
    lines += ["", "| view | encoding | setup | consumer | against | sphere mean (consumer / ref) | sphere s | "
                  "sphere 4x4 | sphere RGB/Y (consumer; ref) | verdict (sphere) |", "|---" * 10 + "|"]
    for r in e["rows"]:
        mr = r["sphere_mean_ratio"]
        mrs = "n/a" if mr is None else (f"x{mr:.3g}" if mr < 0.01 else f"x{mr:.4f}")
        ch = (f"({', '.join(f'{x:.3f}' for x in r['sphere_chroma'])}); "
              f"({', '.join(f'{x:.3f}' for x in r['sphere_chroma_ref'])})") if r["sphere_chroma"] else "n/a"
        lines.append(f"| {r['view']} | {r['encoding']} | {r['setup']} | {r['consumer']} | "
                     f"{r['against']} | {mrs} | {_fmt(r['sphere_scale'])} | {_fmt(r['sphere_matched_4x4'])} | {ch} | "
                     f"{r['verdict']} |")
    keys = [k for k in ("storm", "cycles", "usdibl_hydra") if k in e["honours"]]
    lines += ["", "What each consumer honours on a RectLight (from the views above):", "",
              "| input | " + " | ".join(keys) + " |", "|---" * (1 + len(keys)) + "|"]
    for a in ("inputs:intensity", "inputs:exposure", "inputs:color", "inputs:texture:file"):
        lines.append(f"| {a} | " + " | ".join(e["honours"][k].get(a, "") for k in keys) + " |")
    lines += ["", "Reproduced (sphere within " + f"{100 * SCALE_TOL:.0f} % of what the consumer gives an untextured "
              "light of the same mean radiance, lights_flat; usdibl_hydra: matches the layer as written): " +
              "; ".join(f"{n}: " + ", ".join(f"{k} {'yes' if ok else 'no'}" for k, ok in w.items())
                        for n, w in e["reproduced"].items()) + ".", "",
              "**Recommendation.**", ""] + [f"- {x}" for x in e["recommendation"]]
    return lines


def spatial_consequences(report: dict) -> list:
    b = report["sphere_budget"]
    out = []
    try:
        share = b["lights_only"]["usdibl_hydra"] / b["room"]["usdibl_hydra"]
        walls = b["walls_only"]["usdibl_hydra"] / b["room"]["usdibl_hydra"]
        written = (report.get("rect_encodings") or {}).get("written", "A")
        room_x = ", ".join(f"{_x({'mean_luminance': b['room'][k], 'mean_luminance_ref': b['room']['usdibl_hydra']})}"
                           f" ({k})" for k in ("storm", "cycles") if b["room"].get(k) is not None)
        out.append(f"- **The RectLights carry {100 * share:.0f} % of the light on the sphere** (usdibl_hydra: "
                   f"lights_only / room), the emissive walls {100 * walls:.0f} %. " +
                   ("Both consumers drop RectLight textures, and usdibl puts the lights' radiance in the texture "
                    "(intensity 1): in Storm and in Blender the lights come out 3 orders of magnitude too dark, and the "
                    f"room's sphere is {room_x}." if written == "A" else
                    f"The layer's lights are written in encoding {written}; the room's sphere is {room_x}."))
        lf = {k: b["lights_flat"].get(k) for k in ("storm", "cycles")}
        out.append("- **The same lights without a texture, their mean radiance in inputs:intensity x inputs:color**, "
                   "come out right in Cycles and close in Storm (lights_flat sphere: " +
                   ", ".join(f"{k} x{v / b['lights_flat']['usdibl_hydra']:.3f}" for k, v in lf.items() if v is not None)
                   + ").")
        e = report.get("rect_encodings") or {}
        if e.get("recommendation"):
            out.append("- **Rect-light encoding** (measured in [RectLight encodings](#rectlight-encodings)): " +
                       e["recommendation"][0])
    except (KeyError, TypeError, ZeroDivisionError):
        pass
    out += [
        "- **The emissive room meshes come through everywhere**: the float32 EXR emissiveColor textures are read "
        "and drawn at the right radiance by Storm and by Blender's import. Only path tracers let them light other "
        "objects: Storm is a rasteriser, its sphere gets no light from the walls (walls_only: black) and its dome "
        "lighting is not shadowed by them; the spatial stage is meant for path tracers, a rasteriser sees a "
        "painted room lit by the far field.",
        "- **The far-field dome** is read right by both (latlong, poleAxis Y, radiance as written).",
        "- **The PortalLight** is harmless in Storm and usdibl_hydra (ignored) but Blender imports it as a "
        "point light (3.14 W, from intensity 1) at the window: an extra emitter, too weak to measure here.",
        "- **The focal volume** (UsdVol + OpenVDB) is data, not something to render: guide purpose keeps it out of "
        "every render; made visible, Blender imports its grids as a Volume without material (renders nothing) and "
        "Storm on llvmpipe draws garbage.",
    ]
    return out


def print_spatial_summary(report: dict) -> None:
    print("\ninterop spatial summary (scale s to match usdibl_hydra; matched rel. MAE 4x4; mean luminance consumer/ref):")
    for name, v in report["views"].items():
        for key, m in v["consumers"].items():
            print(f"  {name:14s} {key:6s} " + "; ".join(f"{r}: {m['verdict'][r]}" for r in m["verdict"]))
    print("  sphere mean luminance: " + json.dumps(report["sphere_budget"]))
    e = report.get("rect_encodings") or {}
    for r in e.get("rows", []):
        print(f"  encoding {r['view']:18s} {r['consumer']:12s} vs {r['against']:30s} sphere x{r['sphere_mean_ratio']}  "
              f"4x4 {r['sphere_matched_4x4']}  chroma dev {r['sphere_chroma_dev']}  {r['verdict']}")
    for k, h in e.get("honours", {}).items():
        for a, t in h.items():
            print(f"  {k} {a}: {t}")
    for x in e.get("recommendation", []):
        print(f"  recommendation: {x}")


if __name__ == "__main__":
    sys.exit(main())
