"""Benchmark hook for the lead's ``usdibl bench``: :func:`bench_render`.

Measures, on a small self-built test scene (textured dome, ground plane,
analytic sphere with a GGX lobe, cube, rect light):

* path-tracing throughput (paths/s), thread pool vs process pool vs 1 thread;
* image RMSE against a high-spp reference rendered in the same run at
  spp 1, 4, 16, 64 (quick: 1, 4, 16) and the fitted slope of
  ``log(RMSE)`` vs ``log(spp)`` (Monte Carlo predicts -0.5);
* PRT: transfer bake time and shade-only frames per second (the
  ``(V, K) @ (K, 3)`` product) on a ~10k-vertex mesh at SH order 2 and 4.

Writes ``render.json`` and ``render.md`` to ``out_dir``.
"""

from __future__ import annotations

import json
import os
import pathlib
import platform
import time

import numpy as np

__all__ = ["bench_render", "build_bench_scene"]


def _sky(width: int, height: int) -> np.ndarray:
    from .sh import latlong_directions

    dirs, _ = latlong_directions(width, height)
    sun = np.array([0.5, 0.7, 0.5])
    sun /= np.linalg.norm(sun)
    y = dirs[..., 1:2]
    base = np.where(y > 0, 0.6 + 0.6 * y, 0.25) * np.array([0.6, 0.75, 1.0])
    lobe = 6.0 * np.exp(12.0 * (dirs @ sun - 1.0))[..., None] * np.array([1.0, 0.9, 0.7])
    return (base + lobe).astype(np.float32)


def _uv_sphere(stage, path: str, radius: float, n_lat: int, n_lon: int, center=(0, 0, 0)):
    from pxr import Gf, UsdGeom, Vt

    th = np.pi * np.arange(1, n_lat) / n_lat
    ph = 2 * np.pi * np.arange(n_lon) / n_lon
    t, p = np.meshgrid(th, ph, indexing="ij")
    ring = np.stack([np.sin(t) * np.sin(p), np.cos(t), np.sin(t) * np.cos(p)], -1).reshape(-1, 3)
    pts = np.concatenate([[[0, 1, 0]], ring, [[0, -1, 0]]]) * radius
    south = pts.shape[0] - 1

    def r(i, j):
        return 1 + (i - 1) * n_lon + (j % n_lon)

    counts, idx = [], []
    for j in range(n_lon):
        counts.append(3)
        idx += [0, r(1, j), r(1, j + 1)]
    for i in range(1, n_lat - 1):
        for j in range(n_lon):
            counts.append(4)
            idx += [r(i, j), r(i + 1, j), r(i + 1, j + 1), r(i, j + 1)]
    for j in range(n_lon):
        counts.append(3)
        idx += [r(n_lat - 1, j), south, r(n_lat - 1, j + 1)]
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(counts)
    mesh.CreateFaceVertexIndicesAttr(idx)
    mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy((pts / radius).astype(np.float32)))
    mesh.SetNormalsInterpolation("vertex")
    mesh.AddTranslateOp().Set(Gf.Vec3d(*center))
    return mesh


def build_bench_scene(directory: pathlib.Path, prt_mesh: bool = False) -> pathlib.Path:
    """Write the benchmark stage (and its sky EXR) into ``directory``."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade

    from .pathtracer import write_exr

    directory.mkdir(parents=True, exist_ok=True)
    sky = directory / "bench_sky.exr"
    write_exr(sky, _sky(128, 64))
    name = "bench_prt.usda" if prt_mesh else "bench_scene.usda"
    path = directory / name
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, "Y")
    cam = UsdGeom.Camera.Define(stage, "/Camera")
    view = Gf.Matrix4d().SetLookAt(Gf.Vec3d(0, 1.4, 4.2), Gf.Vec3d(0.3, 0.4, 0), Gf.Vec3d(0, 1, 0))
    cam.AddTransformOp().Set(view.GetInverse())
    cam.GetFocalLengthAttr().Set(35)
    cam.GetHorizontalApertureAttr().Set(36)
    cam.GetVerticalApertureAttr().Set(27)
    dome = UsdLux.DomeLight.Define(stage, "/Dome")
    dome.GetTextureFileAttr().Set(sky.name)

    def material(p, diffuse, rough=1.0, lambert=True):
        mat = UsdShade.Material.Define(stage, p)
        sh = UsdShade.Shader.Define(stage, p + "/Surface")
        sh.CreateIdAttr("UsdPreviewSurface")
        sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*diffuse))
        sh.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(rough)
        if lambert:
            sh.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
            sh.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0, 0, 0))
        mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
        return mat

    ground = UsdGeom.Plane.Define(stage, "/Ground")
    ground.GetAxisAttr().Set("Y")
    ground.GetWidthAttr().Set(20)
    ground.GetLengthAttr().Set(20)
    UsdShade.MaterialBindingAPI.Apply(ground.GetPrim()).Bind(material("/Mat/Ground",
                                                                      (0.5, 0.5, 0.5)))
    if prt_mesh:
        ball = _uv_sphere(stage, "/Ball", 0.5, 70, 142, (0, 0.5, 0))
        UsdShade.MaterialBindingAPI.Apply(ball.GetPrim()).Bind(material("/Mat/Ball",
                                                                        (0.7, 0.7, 0.7)))
    else:
        ball = UsdGeom.Sphere.Define(stage, "/Ball")
        ball.GetRadiusAttr().Set(0.5)
        ball.AddTranslateOp().Set(Gf.Vec3d(0, 0.5, 0))
        UsdShade.MaterialBindingAPI.Apply(ball.GetPrim()).Bind(
            material("/Mat/Ball", (0.8, 0.3, 0.2), rough=0.35, lambert=False))
        cube = UsdGeom.Cube.Define(stage, "/Box")
        cube.GetSizeAttr().Set(0.7)
        cube.AddTranslateOp().Set(Gf.Vec3d(1.1, 0.35, -0.3))
        UsdShade.MaterialBindingAPI.Apply(cube.GetPrim()).Bind(material("/Mat/Box",
                                                                        (0.2, 0.6, 0.3)))
        rect = UsdLux.RectLight.Define(stage, "/Key")
        rect.AddTranslateOp().Set(Gf.Vec3d(-1.0, 2.0, 1.0))
        rect.AddRotateXYZOp().Set(Gf.Vec3f(-60, -30, 0))
        rect.GetWidthAttr().Set(1.0)
        rect.GetHeightAttr().Set(1.0)
        rect.GetIntensityAttr().Set(4.0)
    stage.GetRootLayer().Save()
    return path


def _machine() -> dict:
    return {"processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version(), "numpy": np.__version__}


def bench_render(out_dir: pathlib.Path, quick: bool = False) -> dict:
    """Run the renderer benchmarks; write ``render.json`` and ``render.md``.

    Parameters
    ----------
    out_dir : pathlib.Path
        Output folder (created); the test scenes are written there too.
    quick : bool
        Smaller workloads (CI smoke run).

    Returns
    -------
    dict (JSON-serialisable) with keys ``machine``, ``throughput``,
    ``convergence``, ``prt``.
    """
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    scene_path = build_bench_scene(out_dir)
    result: dict = {"machine": _machine()}
    result["throughput"] = _bench_throughput(scene_path, quick)
    result["convergence"] = _bench_convergence(scene_path, quick)
    result["prt"] = _bench_prt(build_bench_scene(out_dir, prt_mesh=True), quick)
    (out_dir / "render.json").write_text(json.dumps(result, indent=2))
    (out_dir / "render.md").write_text(_markdown(result))
    return result


def _bench_throughput(scene_path: pathlib.Path, quick: bool) -> dict:
    """Paths per second on 1 thread, ``cpu_count`` threads and (full runs) processes."""
    from .pathtracer import render

    ncpu = os.cpu_count() or 1
    res = (48, 36) if quick else (128, 96)
    spp = 4 if quick else 16
    render(scene_path, res=(8, 8), spp=1)  # load + warm caches
    thr = {}
    for label, kw in (("threads_1", {"threads": 1}), (f"threads_{ncpu}", {"threads": ncpu}),
                      (f"processes_{ncpu}", {"threads": ncpu, "executor": "process"})):
        if label.startswith("processes") and (quick or ncpu == 1):
            continue
        t0 = time.perf_counter()
        render(scene_path, res=res, spp=spp, seed=1, **kw)
        dt = time.perf_counter() - t0
        thr[label] = {"seconds": dt, "paths_per_second": res[0] * res[1] * spp / dt}
    best = max(thr.values(), key=lambda v: v["paths_per_second"])
    return {"scene": scene_path.name, "res": list(res), "spp": spp, "max_depth": 5, "runs": thr,
            "paths_per_second": best["paths_per_second"]}


def _bench_convergence(scene_path: pathlib.Path, quick: bool) -> dict:
    """Image RMSE against a high-spp reference, and the slope of log RMSE vs log spp."""
    from .pathtracer import render

    cres = (24, 18) if quick else (32, 24)
    spps = [1, 4, 16] if quick else [1, 4, 16, 64]
    ref_spp = 256 if quick else 1024
    t0 = time.perf_counter()
    ref = render(scene_path, res=cres, spp=ref_spp, seed=12345).image.astype(np.float64)
    t_ref = time.perf_counter() - t0
    errs = []
    for s in spps:
        img = render(scene_path, res=cres, spp=s, seed=7 + s).image.astype(np.float64)
        errs.append(float(np.sqrt(np.mean((img - ref) ** 2))))
    slope = float(np.polyfit(np.log(spps), np.log(errs), 1)[0])
    return {"res": list(cres), "spp": spps, "rmse": errs, "reference_spp": ref_spp,
            "reference_seconds": t_ref, "slope_log_rmse_vs_log_spp": slope,
            "note": "RMSE includes the reference's own noise (factor sqrt(1 + spp/ref_spp))"}


def _bench_prt(prt_path: pathlib.Path, quick: bool) -> dict:
    """Transfer bake time and shade-only frames per second of the PRT mesh at SH order 2, 4."""
    from . import prt as prt_mod
    from .scene import load_scene

    scene = load_scene(prt_path)
    s, e = scene.prim_vertex_slice["/Ball"]
    n_dirs = 64 if quick else 128
    prt = {"vertices": int(e - s), "n_dirs": n_dirs, "orders": {}}
    reps = 50 if quick else 200
    for order in (2, 4):
        t0 = time.perf_counter()
        transfer = prt_mod.bake_transfer(prt_path, "/Ball", order, n_dirs, 0)
        t_bake = time.perf_counter() - t0
        coeffs = prt_mod.dome_sh_world(scene, order)
        prt["orders"][str(order)] = {"coefficients": (order + 1) ** 2, "bake_seconds": t_bake,
                                     **_shade_rates(prt_mod.shade, transfer, coeffs, reps)}
    return prt


def _shade_rates(shade, transfer: np.ndarray, coeffs: np.ndarray, reps: int) -> dict:
    """Frames per second of ``shade`` (after one warm-up call), without and with an SH rotation
    (identity, so only its cost is measured)."""
    shade(transfer, coeffs)
    t0 = time.perf_counter()
    for _ in range(reps):
        shade(transfer, coeffs)
    fps = reps / (time.perf_counter() - t0)
    rot = np.eye(3)
    t0 = time.perf_counter()
    for _ in range(max(5, reps // 10)):
        shade(transfer, coeffs, rot)
    fps_rot = max(5, reps // 10) / (time.perf_counter() - t0)
    return {"shade_fps": fps, "shade_fps_with_sh_rotation": fps_rot}


def _markdown(r: dict) -> str:
    m = r["machine"]
    t = r["throughput"]
    c = r["convergence"]
    p = r["prt"]
    lines = [
        "# usdibl_hydra render benchmark", "",
        f"Machine: `{m['processor']}`, {m['cpu_count']} CPUs, {m['platform']}, "
        f"Python {m['python']}, numpy {m['numpy']}", "",
        f"## Path tracing throughput ({t['scene']}, {t['res'][0]}x{t['res'][1]}, "
        f"{t['spp']} spp, max depth {t['max_depth']})", "",
        "| run | seconds | paths/s |", "|---|---:|---:|"]
    for k, v in t["runs"].items():
        lines.append(f"| {k} | {v['seconds']:.2f} | {v['paths_per_second']:.0f} |")
    lines += ["", f"## Convergence ({c['res'][0]}x{c['res'][1]}, reference "
                  f"{c['reference_spp']} spp)", "", "| spp | RMSE |", "|---:|---:|"]
    for s, e in zip(c["spp"], c["rmse"]):
        lines.append(f"| {s} | {e:.5f} |")
    lines += ["", f"Fitted slope of log(RMSE) vs log(spp): "
                  f"**{c['slope_log_rmse_vs_log_spp']:.3f}** (Monte Carlo: -0.5)", "",
              f"## PRT ({p['vertices']} vertices, {p['n_dirs']} directions per vertex)", "",
              "| SH order | K | bake s | shade fps | shade fps (with SH rotation) |",
              "|---:|---:|---:|---:|---:|"]
    for o, v in p["orders"].items():
        lines.append(f"| {o} | {v['coefficients']} | {v['bake_seconds']:.2f} | "
                     f"{v['shade_fps']:.0f} | {v['shade_fps_with_sh_rotation']:.0f} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":  # pragma: no cover
    import sys
    print(json.dumps(bench_render(pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else "bench"),
                                  quick="--quick" in sys.argv), indent=2))
