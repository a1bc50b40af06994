"""Precomputed radiance transfer (PRT) for diffuse meshes under dome lights.

Transfer
--------
For a vertex at ``x`` with normal ``n`` and albedo ``rho`` the outgoing
radiance under distant lighting ``L(w) = sum_k c_k Y_k(w)`` is
``L_o(x) = sum_k T_k(x) c_k`` with

``T_k(x) = (rho / pi) * integral_H V(x, w) max(n.w, 0) Y_k(w) dw``,

estimated once per vertex by Monte Carlo: stratified (jittered grid,
Malley's method) cosine-weighted directions, Embree occlusion rays for
``V``, so ``T_k ~= (rho / N) sum_i V(w_i) Y_k(w_i)``.  Transfer vectors are
stored in the WORLD frame; the dome's coefficients (stored in the dome's
lat-long texture frame, i.e. its local frame, plus the DomeLight_1 pole
rotation) are rotated into world by :func:`usdibl_hydra.sh.sh_rotation`, so
shading a frame is one ``(V, K) @ (K, 3)`` product.

Coefficients come from the dome prim's ``float3[] usdibl:sh:coefficients``
(time-sampled, with ``int usdibl:sh:order``), multiplied like the texture by
``intensity * 2^exposure * color``; a dome without them is projected from its
texture (or constant colour).  Only dome lights are represented (other
lights are ignored by PRT); only the diffuse lobe is shaded.

References
----------
.. [1] P.-P. Sloan, J. Kautz, J. Snyder, "Precomputed Radiance Transfer for
   Real-Time Rendering in Dynamic, Low-Frequency Lighting Environments",
   SIGGRAPH 2002.
.. [2] R. Ramamoorthi, P. Hanrahan, "An Efficient Representation for
   Irradiance Environment Maps", SIGGRAPH 2001.
"""

from __future__ import annotations

import logging
import math
import os
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from .errors import RenderError
from .files import default_file_mode
from .sampling import cosine_hemisphere, normalize, orthonormal_basis
from .scene import Scene, load_scene
from .sh import cosine_lobe, n_coeffs, order_from_count, project_latlong, sh_eval, sh_rotation

__all__ = ["bake_transfer", "shade", "prt_bake", "render_prt", "dome_sh_world",
           "DEFAULT_DIRS"]

_LOG = logging.getLogger(__name__)
DEFAULT_DIRS = 256
_RAYS_PER_CHUNK = 1 << 17


def _strata(n_dirs: int) -> tuple[int, int]:
    gx = max(1, int(math.ceil(math.sqrt(n_dirs))))
    gy = max(1, int(math.ceil(n_dirs / gx)))
    return gx, gy


def visibility_transfer(scene: Scene, points: np.ndarray, normals: np.ndarray, order: int,
                        n_dirs: int = DEFAULT_DIRS, seed: int = 0,
                        threads: int | None = None) -> np.ndarray:
    """Albedo-free transfer ``(1/pi) int V max(n.w,0) Y_k dw`` per point, ``(V, K)``.

    ``n_dirs`` is rounded up to a ``gx x gy`` jittered grid.  Deterministic
    for a given ``seed`` (one generator per chunk of points).
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    normals = normalize(np.asarray(normals, dtype=np.float64).reshape(-1, 3))
    nv = points.shape[0]
    k = n_coeffs(order)
    out = np.zeros((nv, k))
    if nv == 0:
        return out
    gx, gy = _strata(n_dirs)
    nd = gx * gy
    gi, gj = np.meshgrid(np.arange(gx), np.arange(gy), indexing="ij")
    grid = np.stack([gi.ravel(), gj.ravel()], axis=1).astype(np.float64)
    per_chunk = max(1, _RAYS_PER_CHUNK // nd)
    chunks = [(c, s, min(s + per_chunk, nv)) for c, s in enumerate(range(0, nv, per_chunk))]

    def run(chunk):
        c, s, e = chunk
        rng = np.random.default_rng([int(seed), int(c)])
        m = e - s
        u = (grid[None, :, :] + rng.random((m, nd, 2))) / np.array([gx, gy])
        local = cosine_hemisphere(u.reshape(-1, 2))
        nrm = np.repeat(normals[s:e], nd, axis=0)
        t, b = orthonormal_basis(nrm)
        dirs = local[:, 0:1] * t + local[:, 1:2] * b + local[:, 2:3] * nrm
        orig = np.repeat(points[s:e] + normals[s:e] * scene.eps, nd, axis=0)
        vis = ~scene.occluded(orig, dirs, np.full(dirs.shape[0], np.inf))
        y = sh_eval(dirs, order) * vis[:, None]
        return s, e, y.reshape(m, nd, k).mean(axis=1)

    workers = max(1, min(int(threads) if threads else (os.cpu_count() or 1), len(chunks)))
    if workers == 1:
        results = [run(c) for c in chunks]
    else:
        with ThreadPoolExecutor(workers) as pool:
            results = list(pool.map(run, chunks))
    for s, e, v in results:
        out[s:e] = v
    return out


def _vertex_albedo(scene: Scene, start: int, stop: int) -> np.ndarray:
    alb = np.zeros((stop - start, 3))
    mats = scene.vertex_mat[start:stop]
    st = scene.vertex_st[start:stop]
    for m in np.unique(mats):
        sel = mats == m
        alb[sel] = scene.materials[int(m)].albedo(st[sel])
    return alb


def bake_transfer(stage_path: str | os.PathLike, mesh_prim: str, order: int,
                  n_dirs: int = DEFAULT_DIRS, seed: int = 0, time: float | None = None
                  ) -> np.ndarray:
    """Per-vertex diffuse transfer of one mesh (world frame).

    Parameters
    ----------
    stage_path : path-like
    mesh_prim : str
        Path of a UsdGeomMesh (or Cube/Plane) prim; vertices are its points.
    order : int
        SH order ``L`` (``K = (L+1)^2`` coefficients).
    n_dirs : int
        Directions per vertex (rounded up to a jittered ``gx x gy`` grid).
    seed : int
    time : float, optional
        Time code of the geometry.

    Returns
    -------
    (V, K) float64, including ``albedo / pi``; when the albedo is coloured
    (channels differ at some vertex) the result is ``(V, K, 3)``.
    """
    scene = load_scene(os.fspath(stage_path), time)
    if mesh_prim not in scene.prim_vertex_slice:
        raise RenderError(f"mesh prim not found (or not renderable) in {stage_path}: "
                          f"{mesh_prim}")
    s, e = scene.prim_vertex_slice[mesh_prim]
    transfer = visibility_transfer(scene, scene.vertex_p[s:e], scene.vertex_n[s:e], order,
                                   n_dirs, seed)
    albedo = _vertex_albedo(scene, s, e)
    if np.allclose(albedo, albedo[:, :1]):
        return transfer * albedo[:, :1]
    return transfer[:, :, None] * albedo[:, None, :]


def _fit_coeffs(coeffs: np.ndarray, k: int) -> np.ndarray:
    c = np.asarray(coeffs, dtype=np.float64).reshape(-1, 3)
    if c.shape[0] >= k:
        return c[:k]
    return np.concatenate([c, np.zeros((k - c.shape[0], 3))], axis=0)


def shade(transfer: np.ndarray, coeffs: np.ndarray,
          light_frame_rotation: np.ndarray | None = None) -> np.ndarray:
    """Outgoing radiance ``sum_k T_k c_k`` per vertex and channel.

    Parameters
    ----------
    transfer : (V, K) or (V, K, 3)
        From :func:`bake_transfer` (world frame).
    coeffs : (K', 3)
        Lighting SH coefficients in the light's frame (truncated / zero
        padded to ``K``).
    light_frame_rotation : (3, 3), optional
        ``world_from_light`` rotation of that frame (columns = the light
        frame's axes in world); identity if omitted.

    Returns
    -------
    (V, 3) float64.
    """
    t = np.asarray(transfer, dtype=np.float64)
    k = t.shape[1]
    c = _fit_coeffs(coeffs, k)
    if light_frame_rotation is not None:
        c = sh_rotation(light_frame_rotation, order_from_count(k)) @ c
    if t.ndim == 2:
        return t @ c
    return np.einsum("vkc,kc->vc", t, c)


def _dome_coeffs_texture_frame(dome, order: int) -> np.ndarray:
    """SH of one dome in its texture frame, already scaled by the light's colour."""
    k = n_coeffs(order)
    if dome.sh_coefficients is not None:
        c = _fit_coeffs(dome.sh_coefficients, k)
    elif dome.image is not None:
        c = project_latlong(dome.image, order)
    else:
        c = np.zeros((k, 3))
        c[0] = math.sqrt(4.0 * math.pi)  # constant radiance 1
    return c * dome.scale[None, :]


def dome_sh_world(scene: Scene, order: int) -> np.ndarray:
    """World-frame SH ``(K, 3)`` of all dome lights of a scene."""
    k = n_coeffs(order)
    total = np.zeros((k, 3))
    for dome in scene.domes:
        c = _dome_coeffs_texture_frame(dome, order)
        total += sh_rotation(dome.world_from_texture, order) @ c
    return total


def _default_order(scene: Scene) -> int:
    orders = [d.sh_order for d in scene.domes if d.sh_order is not None]
    return max(orders) if orders else 3


def render_prt(scene: Scene, cam, width: int, height: int, spp: int = 1, seed: int = 0,
               order: int | None = None, n_dirs: int = 128) -> np.ndarray:
    """Real-time style image: PRT-shaded triangles, SH-lit spheres, dome background.

    Triangle hits interpolate the per-vertex (unit-albedo) PRT radiance and
    multiply by the albedo at the hit; analytic spheres use the unshadowed
    irradiance ``sum A_l c_lm Y_lm(n)`` (Ramamoorthi-Hanrahan); emission is
    added; escaping rays see the dome texture (or its SH reconstruction when
    the dome has coefficients but no texture).
    """
    if not scene.domes:
        scene.note("<stage>", "PRT render: no DomeLight, image is emission only")
    order = _default_order(scene) if order is None else int(order)
    c_world = dome_sh_world(scene, order)
    key = (order, int(n_dirs), int(seed))
    cache = getattr(scene, "_prt_cache", None)
    if cache is None:
        cache = {}
        scene._prt_cache = cache
    if key not in cache:
        cache[key] = visibility_transfer(scene, scene.vertex_p, scene.vertex_n, order, n_dirs,
                                         seed)
    vertex_radiance = cache[key] @ c_world
    lobe = np.repeat(cosine_lobe(order), [2 * l + 1 for l in range(order + 1)])
    rng = np.random.default_rng([int(seed), 0x9e37])
    yy, xx = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
    xx = xx.ravel().astype(np.float64)
    yy = yy.ravel().astype(np.float64)
    acc = np.zeros((xx.size, 3))
    for _ in range(spp):
        jit = rng.random((xx.size, 2)) if spp > 1 else np.full((xx.size, 2), 0.5)
        o, d = cam.rays(xx + jit[:, 0], yy + jit[:, 1], width, height)
        hit = scene.intersect(o, d)
        col = np.zeros((xx.size, 3))
        esc = ~hit.valid
        for dome in scene.domes:
            if dome.image is None and dome.sh_coefficients is not None:
                c = sh_rotation(dome.world_from_texture, order) @ _dome_coeffs_texture_frame(
                    dome, order)
                col[esc] += sh_eval(d[esc], order) @ c
            else:
                col[esc] += dome.radiance(d[esc])
        if np.any(hit.valid):
            h = hit.take(hit.valid)
            vi = np.nonzero(hit.valid)[0]
            params = scene.surface_params(h)
            lo = np.zeros((vi.size, 3))
            tri = h.tri >= 0
            if np.any(tri):
                tv = scene.tri_v[h.tri[tri]]
                u = h.bary[tri, 0:1]
                v = h.bary[tri, 1:2]
                lo[tri] = ((1 - u - v) * vertex_radiance[tv[:, 0]] + u * vertex_radiance[tv[:, 1]]
                           + v * vertex_radiance[tv[:, 2]])
            sph = ~tri
            if np.any(sph):
                n = h.ns[sph]
                lo[sph] = (sh_eval(n, order) * lobe) @ c_world / math.pi
            col[vi] = params.kd * lo + params.emission
        acc += col
    return (acc / spp).reshape(height, width, 3)


# ---------------------------------------------------------------------------
# prt_bake: author time-sampled displayColor in a new layer
# ---------------------------------------------------------------------------

def _dome_prims(stage, time) -> list:
    from pxr import Usd, UsdGeom, UsdLux

    out = []
    for prim in Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies()):
        if prim.IsA(UsdLux.DomeLight) or prim.IsA(UsdLux.DomeLight_1):
            if UsdGeom.Imageable(prim).ComputeVisibility(time) != UsdGeom.Tokens.invisible:
                out.append(prim)
    return out


def _bake_times(domes) -> list[float] | None:
    times: set[float] = set()
    for prim in domes:
        a = prim.GetAttribute("usdibl:sh:coefficients")
        if a and a.HasValue():
            times.update(a.GetTimeSamples())
    if not times:
        from pxr import UsdLux
        for prim in domes:
            d = UsdLux.DomeLight_1(prim) if prim.IsA(UsdLux.DomeLight_1) else UsdLux.DomeLight(
                prim)
            times.update(d.GetTextureFileAttr().GetTimeSamples())
    return sorted(times) if times else None


def _dome_world_sh_at(stage, domes, time, order: int, up_axis: str, note) -> np.ndarray:
    from pxr import UsdGeom

    from .scene import _matrix, read_dome

    xf = UsdGeom.XformCache(time)
    total = np.zeros((n_coeffs(order), 3))
    for prim in domes:
        light = read_dome(prim, time, _matrix(xf.GetLocalToWorldTransform(prim)), up_axis, note)
        total += sh_rotation(light.world_from_texture, order) @ _dome_coeffs_texture_frame(
            light, order)
    return total


def _author_preview_material(stage, root: str):
    from pxr import Sdf, UsdShade

    mat = UsdShade.Material.Define(stage, f"{root}/PrtPreview")
    sh = UsdShade.Shader.Define(stage, f"{root}/PrtPreview/Surface")
    sh.CreateIdAttr("UsdPreviewSurface")
    reader = UsdShade.Shader.Define(stage, f"{root}/PrtPreview/DisplayColor")
    reader.CreateIdAttr("UsdPrimvarReader_float3")
    reader.CreateInput("varname", Sdf.ValueTypeNames.Token).Set("displayColor")
    out = reader.CreateOutput("result", Sdf.ValueTypeNames.Float3)
    sh.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(out)
    sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set((0.0, 0.0, 0.0))
    sh.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
    sh.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).Set((0.0, 0.0, 0.0))
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    return mat


def prt_bake(stage_path: str | os.PathLike, out_path: str | os.PathLike | None = None, *,
             order: int | None = None, n_dirs: int = DEFAULT_DIRS,
             mesh_prims: list[str] | None = None, seed: int = 0,
             preview_material: bool = True) -> Path:
    """Bake PRT-relit ``primvars:displayColor`` into a new layer.

    Parameters
    ----------
    stage_path : path-like
        Input stage (left untouched).
    out_path : path-like, optional
        Output ``.usda``; default ``<stem>.prt.usda`` next to the input.  The
        output sublayers the input (relative path) and copies its stage
        metadata (upAxis, metersPerUnit, time range, defaultPrim).
    order : int, optional
        SH order; default the domes' ``usdibl:sh:order`` (else 3).
    n_dirs : int
        Transfer directions per vertex.
    mesh_prims : list of str, optional
        Meshes to bake; default every visible diffuse, non-emissive
        UsdGeomMesh.
    seed : int
    preview_material : bool
        Also bind (material purpose ``preview``, ignored by this path tracer,
        picked by usdview/Storm) an unlit material showing displayColor, so
        the viewport displays the baked radiance without relighting it.

    Returns
    -------
    pathlib.Path of the written layer (written atomically).

    Notes
    -----
    One ``displayColor`` time sample (vertex interpolation, clamped at 0) is
    written per time sample of the domes' ``usdibl:sh:coefficients`` (or of
    their texture files when no coefficients are authored; a single default
    value when nothing is time-sampled).  Transfer is baked once, at the
    stage's start time.
    """
    from pxr import Usd

    # inputs: the stage, its domes, the SH order and the output path
    stage_path = os.path.abspath(os.fspath(stage_path))
    scene = load_scene(stage_path, None)
    stage = Usd.Stage.Open(stage_path)
    domes = _dome_prims(stage, scene.time)
    if not domes:
        raise RenderError(f"no DomeLight in {stage_path}: nothing to bake")
    if order is None:
        order = _default_order(scene)
    out_path = _bake_output_path(stage_path, out_path)
    # transfer of every target mesh, once, at the stage's start time
    targets = _bake_targets(scene, mesh_prims, stage_path)
    transfers = {}
    for p in targets:
        s, e = scene.prim_vertex_slice[p]
        t = visibility_transfer(scene, scene.vertex_p[s:e], scene.vertex_n[s:e], order, n_dirs,
                                seed)
        transfers[p] = (t, _vertex_albedo(scene, s, e))
    # the layer: displayColor per dome time sample, sublayering the input
    times = _bake_times(domes)
    sample_times = times if times is not None else [None]
    notes: list[str] = []
    final = _bake_layer(stage, stage_path, os.path.dirname(out_path), domes, sample_times, order,
                        scene.up_axis, targets, transfers, preview_material and bool(targets),
                        notes)
    for msg in notes:
        _LOG.warning("prt_bake: %s", msg)
    _export_layer_atomic(final, out_path)
    _LOG.info("prt_bake: wrote %s (%d meshes, %d samples, order %d)", out_path, len(targets),
              len(sample_times), order)
    return Path(out_path)


def _bake_output_path(stage_path: str, out_path: str | os.PathLike | None) -> str:
    """Absolute output path (default ``<stem>.prt.usda``), in a folder that exists."""
    if out_path is None:
        stem = os.path.splitext(stage_path)[0]
        out_path = stem + ".prt.usda"
    out_path = os.path.abspath(os.fspath(out_path))
    out_dir = os.path.dirname(out_path)
    if not os.path.isdir(out_dir):
        raise RenderError(f"output directory does not exist: {out_dir}")
    return out_path


def _bake_targets(scene: Scene, mesh_prims: list[str] | None, stage_path: str) -> list[str]:
    """The meshes to bake: those named (each must be a renderable UsdGeomMesh) or, by default,
    every diffuse, non-emissive one."""
    if mesh_prims is None:
        targets = [p for p, kind in scene.prim_kind.items() if kind == "Mesh"]
        return [p for p in targets if _is_diffuse_mesh(scene, p)]
    targets = list(mesh_prims)
    for p in targets:
        if scene.prim_kind.get(p) != "Mesh":
            raise RenderError(f"not a renderable UsdGeomMesh in {stage_path}: {p}")
    return targets


def _override_layer(stage, stage_path: str):
    """Anonymous layer sublayering ``stage_path`` with the root layer's stage metadata, and a
    stage on it whose edit target is that layer."""
    from pxr import Sdf, Usd

    layer = Sdf.Layer.CreateAnonymous(".usda")
    layer.subLayerPaths.append(stage_path)
    root_layer = stage.GetRootLayer()
    for key in ("upAxis", "metersPerUnit", "startTimeCode", "endTimeCode",
                "timeCodesPerSecond", "framesPerSecond", "defaultPrim"):
        if root_layer.pseudoRoot.HasInfo(key):
            layer.pseudoRoot.SetInfo(key, root_layer.pseudoRoot.GetInfo(key))
    out_stage = Usd.Stage.Open(layer)
    out_stage.SetEditTarget(Usd.EditTarget(layer))
    return layer, out_stage


def _bake_layer(stage, stage_path: str, out_dir: str, domes, sample_times: list, order: int,
                up_axis: str, targets: list[str], transfers: dict, with_preview: bool,
                notes: list[str]):
    """The baked layer (not yet saved), its sublayer path relative to ``out_dir``.

    ``transfers`` maps each target to its ``(transfer (V, K), albedo (V, 3))``.

    ``notes`` collects ``"<prim>: <why>"`` for domes read with problems.
    """
    from pxr import Sdf, Usd, UsdGeom

    def note(path: str, why: str) -> None:
        notes.append(f"{path}: {why}")

    layer, out_stage = _override_layer(stage, stage_path)
    preview = None
    if with_preview:
        root = "/UsdiblPrt"
        UsdGeom.Scope.Define(out_stage, root)
        preview = _author_preview_material(out_stage, root)
    coeffs_at = {}
    for tc in sample_times:
        utc = Usd.TimeCode.Default() if tc is None else Usd.TimeCode(tc)
        coeffs_at[tc] = _dome_world_sh_at(stage, domes, utc, order, up_axis, note)
    for p in targets:
        t, albedo = transfers[p]
        _author_display_color(out_stage.OverridePrim(p), t, albedo, coeffs_at, sample_times,
                              preview)
    # copy into a layer no stage is using, so re-anchoring the sublayer does not recompose
    final = Sdf.Layer.CreateAnonymous(".usda")
    final.TransferContent(layer)
    del out_stage
    final.subLayerPaths[0] = os.path.relpath(stage_path, out_dir)
    return final


def _author_display_color(prim, transfer: np.ndarray, albedo: np.ndarray, coeffs_at: dict,
                          sample_times: list, preview) -> None:
    """Vertex ``primvars:displayColor`` = ``albedo (T @ c_world)`` clamped at 0, one sample per
    time (``None``: the default value), and the preview-purpose binding when ``preview``."""
    from pxr import Sdf, Usd, UsdGeom, UsdShade, Vt

    pv = UsdGeom.PrimvarsAPI(prim).CreatePrimvar("displayColor",
                                                 Sdf.ValueTypeNames.Color3fArray,
                                                 UsdGeom.Tokens.vertex)
    for tc in sample_times:
        colors = np.clip(albedo * (transfer @ coeffs_at[tc]), 0.0, None).astype(np.float32)
        value = Vt.Vec3fArray.FromNumpy(colors)
        if tc is None:
            pv.Set(value)
        else:
            pv.Set(value, Usd.TimeCode(tc))
    if preview is not None:
        binding = UsdShade.MaterialBindingAPI.Apply(prim)
        binding.Bind(preview, UsdShade.Tokens.weakerThanDescendants,
                     UsdShade.Tokens.preview)


def _export_layer_atomic(layer, out_path: str) -> None:
    """Export ``layer`` to a temporary file beside ``out_path`` (mode 0666 & ~umask), rename it
    into place, and reload a layer already open at that path."""
    from pxr import Sdf

    fd, tmp = tempfile.mkstemp(suffix=".usda", prefix=".tmp-prt-", dir=os.path.dirname(out_path))
    os.close(fd)
    try:
        if not layer.Export(tmp):
            raise RenderError(f"cannot write {out_path}")
        os.chmod(tmp, default_file_mode())
        os.replace(tmp, out_path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    existing = Sdf.Layer.Find(out_path)
    if existing:
        existing.Reload(True)


def _is_diffuse_mesh(scene: Scene, path: str) -> bool:
    s, e = scene.prim_tri_slice[path]
    mats = np.unique(scene.tri_mat[s:e])
    return all(scene.materials[int(m)].is_diffuse and not scene.materials[int(m)].emits
               for m in mats)
