"""The geometry layer (reprojected, emissive meshes) and the point-cloud layer.

Reading meshes and lights back from a user's (edited) USD layer lives in
:mod:`usdibl.usd.read` (:func:`read_meshes` and :func:`read_lights` are re-exported here).

Each mesh is a UsdGeomMesh under ``/World/Geometry/<name>`` (triangles, ``subdivisionScheme``
none, double-sided, ``primvars:st`` vertex-interpolated texCoord2f) bound to its own
material ``/World/Geometry/Materials/<name>``: a UsdPreviewSurface with black
``diffuseColor``, ``useSpecularWorkflow`` 1 and black ``specularColor`` (it reflects nothing),
and ``emissiveColor`` from a UsdUVTexture reading the radiance texture (``sourceColorSpace``
raw, ``wrapS``/``wrapT`` clamp, ``st`` from a UsdPrimvarReader_float2 whose ``inputs:varname``
is the *string* "st"), as in the method notes, section 4: the texture is the outgoing
radiance in nits. ``UsdIblReprojectedSurfaceAPI`` records the texel size, the number of
samples that landed on the mesh and the confidence texture.

**Surfaces** (``surfaces``): ``emissive`` (the default, as above), ``reflectance`` (each mesh
bound to ``/World/Geometry/ReflectanceMaterials/<name>``: a Lambertian UsdPreviewSurface whose
``diffuseColor`` is the estimated albedo texture, :mod:`usdibl.spatial.reflectance`, black
emission and no specular lobe, so any path tracer lit by the lights and far field computes the
bounce itself and CG objects shadow the set; texels whose radiance no modelled light explains
keep that residual as ``emissiveColor`` from a texture) or ``both``: the group carries a variant set
``surfaces`` with variants ``emissive`` and ``reflectance`` that switch every mesh's material
binding (selection ``emissive``; a TD switches it in usdview or a DCC). Each mesh then also
carries ``usdibl:reflectance:confidenceFile`` (asset) and ``usdibl:reflectance`` customData (its
out-of-range counts).

The point cloud is a UsdGeomPoints (purpose ``guide``: it is evidence, not something to
render) with ``primvars:displayColor`` (tone-mapped radiance), ``primvars:usdibl:radiance``
(nits), ``primvars:usdibl:source`` (0 SfM, 1 focal volume) and ``primvars:usdibl:error``.

References
----------
Pixar, UsdGeomMesh, UsdGeomPoints, UsdPreviewSurface specification. Unger, J., Kronander, J., Larsson, P., Gustavson, S., Ynnerman, A. (2013). Temporally and
spatially varying image based lighting using HDR-video. EUSIPCO 2013, section 5.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt

from ..capture.colour import WORKING_SPACE
from ..errors import StageError
from ..spatial.reflectance import SURFACE_MODES
from .read import read_lights, read_meshes
from .stage import (
    Provenance,
    new_stage,
    relative_asset_path,
    save_stage,
    validate_prim_path,
)

__all__ = ["TexturedMeshSpec", "GEOMETRY_PATH", "POINT_CLOUD_PRIM", "write_geometry_layer",
           "write_point_cloud_layer", "read_meshes", "read_lights", "define_radiance_material",
           "define_reflectance_material", "SURFACE_MODES", "SURFACES_VARIANT_SET", "REFLECTANCE_MATERIALS"]

GEOMETRY_PATH = "/World/Geometry"
POINT_CLOUD_PRIM = "PointCloud"
#: The variant set on the geometry group that switches the materials (``surfaces`` = both).
SURFACES_VARIANT_SET = "surfaces"
#: The scope, beside ``Materials``, holding the reflectance materials.
REFLECTANCE_MATERIALS = "ReflectanceMaterials"


@dataclass(frozen=True)
class TexturedMeshSpec:
    """One reprojected mesh as the writer needs it.

    ``points`` (V, 3) world, ``faces`` (F, 3) triangles, ``st`` (V, 2) texture coordinates
    (UsdPreviewSurface convention, (0, 0) = bottom-left of the image); ``texture`` and
    ``confidence`` anchored relative asset paths ("./textures/floor.exr") or file paths (made
    relative to the layer).
    """

    name: str
    points: np.ndarray
    faces: np.ndarray
    st: np.ndarray
    texture: str
    confidence: str | None = None
    texel_size: float = 0.0
    sample_count: int = 0
    kind: str = "room"
    custom: Mapping[str, Any] = field(default_factory=dict)
    reflectance: str | None = None
    reflectance_confidence: str | None = None
    reflectance_stats: Mapping[str, Any] = field(default_factory=dict)
    reflectance_emission: str | None = None


def _asset(path: str | os.PathLike, layer_path: str | os.PathLike) -> str:
    p = os.fspath(path)
    if p.startswith("./") or p.startswith("../"):
        return p
    return relative_asset_path(p, layer_path)


def _uv_texture(stage: Usd.Stage, path: Sdf.Path, name: str, texture: str) -> UsdShade.Shader:
    """A raw (linear), clamped UsdUVTexture ``path/name`` of ``texture`` read at the mesh's
    ``st`` primvar (through ``path/StReader``)."""
    reader = UsdShade.Shader.Define(stage, path.AppendChild("StReader"))
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
    tex = UsdShade.Shader.Define(stage, path.AppendChild(name))
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(texture))
    tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("raw")
    tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("clamp")
    tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set("clamp")
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
    tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    return tex


def define_radiance_material(stage: Usd.Stage, path: Sdf.Path, texture: str) -> UsdShade.Material:
    """An emissive UsdPreviewSurface whose emissiveColor is the radiance texture (reflects nothing)."""
    mat = UsdShade.Material.Define(stage, path)
    tex = _uv_texture(stage, path, "Radiance", texture)
    pbr = UsdShade.Shader.Define(stage, path.AppendChild("PreviewSurface"))
    pbr.CreateIdAttr("UsdPreviewSurface")
    pbr.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.0, 0.0, 0.0))
    pbr.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
    pbr.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.0, 0.0, 0.0))
    # the same "reflects nothing" for consumers that ignore the specular workflow (Blender's
    # import keeps its default IOR 1.5 / roughness 0.5 lobe and reflected the lights off the
    # walls, +11% in docs/interop.md): ior 1 has no Fresnel reflection in the metallic workflow
    pbr.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(1.0)
    pbr.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
    pbr.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    pbr.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
    pbr.CreateOutput("surface", Sdf.ValueTypeNames.Token)
    mat.CreateSurfaceOutput().ConnectToSource(pbr.ConnectableAPI(), "surface")
    return mat


def define_reflectance_material(stage: Usd.Stage, path: Sdf.Path, texture: str,
                                emission: str | None = None) -> UsdShade.Material:
    """A Lambertian UsdPreviewSurface whose diffuseColor is the albedo texture (no specular lobe:
    specular workflow with black specularColor, and ior 1, roughness 1, metallic 0 for consumers
    that ignore that workflow); emissiveColor black, or the residual-emission texture (texels
    whose radiance no modelled light explains) when ``emission`` is given."""
    mat = UsdShade.Material.Define(stage, path)
    tex = _uv_texture(stage, path, "Reflectance", texture)
    pbr = UsdShade.Shader.Define(stage, path.AppendChild("PreviewSurface"))
    pbr.CreateIdAttr("UsdPreviewSurface")
    pbr.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
    emissive = pbr.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f)
    if emission is None:
        emissive.Set(Gf.Vec3f(0.0, 0.0, 0.0))
    else:
        etex = _uv_texture(stage, path, "ResidualEmission", emission)  # the same StReader
        emissive.ConnectToSource(etex.ConnectableAPI(), "rgb")
    pbr.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
    pbr.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.0, 0.0, 0.0))
    pbr.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(1.0)
    pbr.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
    pbr.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    pbr.CreateOutput("surface", Sdf.ValueTypeNames.Token)
    mat.CreateSurfaceOutput().ConnectToSource(pbr.ConnectableAPI(), "surface")
    return mat


def _check_mesh(spec: TexturedMeshSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if not Sdf.Path.IsValidIdentifier(spec.name):
        raise StageError(f"mesh name {spec.name!r} is not a valid USD identifier")
    p = np.asarray(spec.points, dtype=np.float64)
    f = np.asarray(spec.faces, dtype=np.int64)
    st = np.asarray(spec.st, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or not len(p) or not np.all(np.isfinite(p)):
        raise StageError(f"mesh {spec.name}: points must be finite (V, 3), got {p.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or not len(f) or f.min() < 0 or f.max() >= len(p):
        raise StageError(f"mesh {spec.name}: faces must be (F, 3) indices into the points")
    if st.shape != (len(p), 2) or not np.all(np.isfinite(st)):
        raise StageError(f"mesh {spec.name}: st must be finite (V, 2), got {st.shape}")
    return p, f, st


def write_geometry_layer(path: str | os.PathLike, meshes: Sequence[TexturedMeshSpec], provenance: Provenance, *,
                         up_axis: str = "Y", meters_per_unit: float = 1.0,
                         color_space: str | None = WORKING_SPACE, parent: str = GEOMETRY_PATH,
                         surfaces: str = "emissive") -> Path:
    """Write the reprojected meshes and their materials (usdc or usda), atomically.

    Parameters
    ----------
    path : path-like
        ``.usdc`` (default for this heavy layer) or ``.usda``; texture paths are anchored here.
    meshes : sequence of TexturedMeshSpec
    provenance : Provenance
    parent : str
        Group under ``/World`` holding the meshes (and ``Materials``).
    surfaces : {"emissive", "reflectance", "both"}
        Which materials the meshes get (module notes); reflectance needs every spec's
        ``reflectance`` texture.

    Raises
    ------
    StageError
        A bad mesh (names it), a parent outside /World, an unknown ``surfaces`` or a mesh
        without its reflectance texture where one is needed.
    """
    path = Path(path)
    group = validate_prim_path(parent)
    if not str(group).startswith("/World/"):
        raise StageError(f"{group}: the geometry group must lie under /World")
    if surfaces not in SURFACE_MODES:
        raise StageError(f"surfaces must be one of {', '.join(SURFACE_MODES)}, got {surfaces!r}")
    stage = new_stage(default_prim="World", provenance=provenance, up_axis=up_axis,
                      meters_per_unit=meters_per_unit)
    for p in group.GetPrefixes()[1:]:
        UsdGeom.Xform.Define(stage, p)
    gprim = stage.GetPrimAtPath(group)
    if color_space:
        Usd.ColorSpaceAPI.Apply(gprim).CreateColorSpaceNameAttr(color_space)
    UsdGeom.Scope.Define(stage, group.AppendChild("Materials"))
    if surfaces != "emissive":
        UsdGeom.Scope.Define(stage, group.AppendChild(REFLECTANCE_MATERIALS))
    names: set[str] = set()
    bindings: dict[str, list[tuple[Usd.Prim, UsdShade.Material]]] = {"emissive": [], "reflectance": []}
    for spec in meshes:
        if spec.name in names or spec.name in ("Materials", REFLECTANCE_MATERIALS):
            raise StageError(f"mesh name {spec.name!r} is used twice")
        names.add(spec.name)
        prim = _define_mesh(stage, group, spec, path)
        if surfaces != "reflectance":
            mat = define_radiance_material(stage, group.AppendChild("Materials").AppendChild(spec.name),
                                           _asset(spec.texture, path))
            bindings["emissive"].append((prim, mat))
        if surfaces != "emissive":
            bindings["reflectance"].append((prim, _reflectance_material(stage, group, spec, path, prim)))
    _bind(gprim, bindings, surfaces)
    return save_stage(stage, path)


def _reflectance_material(stage: Usd.Stage, group: Sdf.Path, spec: TexturedMeshSpec, path: Path,
                          prim: Usd.Prim) -> UsdShade.Material:
    """The mesh's reflectance material; its confidence file and counts on the mesh."""
    if not spec.reflectance:
        raise StageError(f"mesh {spec.name}: no reflectance texture for the reflectance surfaces")
    mat = define_reflectance_material(stage, group.AppendChild(REFLECTANCE_MATERIALS).AppendChild(spec.name),
                                      _asset(spec.reflectance, path),
                                      _asset(spec.reflectance_emission, path) if spec.reflectance_emission else None)
    if spec.reflectance_confidence:
        prim.CreateAttribute("usdibl:reflectance:confidenceFile", Sdf.ValueTypeNames.Asset, custom=True).Set(
            Sdf.AssetPath(_asset(spec.reflectance_confidence, path)))
    if spec.reflectance_stats:
        prim.SetCustomDataByKey("usdibl:reflectance", json.dumps(dict(spec.reflectance_stats), sort_keys=True,
                                                                 default=str))
    return mat


def _bind(gprim: Usd.Prim, bindings: Mapping[str, Sequence[tuple[Usd.Prim, UsdShade.Material]]],
          surfaces: str) -> None:
    """Bind each mesh's material: directly, or in the group's ``surfaces`` variants (both)."""
    if surfaces != "both":
        for prim, mat in bindings[surfaces]:
            UsdShade.MaterialBindingAPI.Apply(prim).Bind(mat)
        return
    vset = gprim.GetVariantSets().AddVariantSet(SURFACES_VARIANT_SET)
    for mode in ("emissive", "reflectance"):
        vset.AddVariant(mode)
        vset.SetVariantSelection(mode)
        with vset.GetVariantEditContext():
            for prim, mat in bindings[mode]:
                UsdShade.MaterialBindingAPI.Apply(prim).Bind(mat)
    vset.SetVariantSelection("emissive")


def _define_mesh(stage: Usd.Stage, group: Sdf.Path, spec: TexturedMeshSpec, path: Path) -> Usd.Prim:
    """The UsdGeomMesh with its st primvar and UsdIblReprojectedSurfaceAPI (no binding)."""
    pts, faces, st = _check_mesh(spec)
    mesh = UsdGeom.Mesh.Define(stage, group.AppendChild(spec.name))
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.astype(np.int32).reshape(-1)))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateDoubleSidedAttr(True)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*lo.tolist()), Gf.Vec3f(*hi.tolist())]))
    pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                 UsdGeom.Tokens.vertex)
    pv.Set(Vt.Vec2fArray.FromNumpy(st.astype(np.float32)))
    prim = mesh.GetPrim()
    if not prim.ApplyAPI("UsdIblReprojectedSurfaceAPI"):
        raise StageError(f"{prim.GetPath()}: UsdIblReprojectedSurfaceAPI is not registered "
                         "(import usdibl before opening stages)")
    prim.GetAttribute("usdibl:surface:texelSize").Set(float(spec.texel_size))
    prim.GetAttribute("usdibl:surface:sampleCount").Set(int(spec.sample_count))
    if spec.confidence:
        prim.GetAttribute("usdibl:surface:confidenceFile").Set(Sdf.AssetPath(_asset(spec.confidence, path)))
    prim.SetCustomDataByKey("usdibl:kind", str(spec.kind))
    if spec.custom:
        prim.SetCustomDataByKey("usdibl:surface", json.dumps(dict(spec.custom), sort_keys=True, default=str))
    return prim


def write_point_cloud_layer(path: str | os.PathLike, points: np.ndarray, radiance: np.ndarray, source: np.ndarray,
                            error: np.ndarray, provenance: Provenance, *, up_axis: str = "Y",
                            meters_per_unit: float = 1.0, width: float = 0.01) -> Path:
    """Write the point cloud as a UsdGeomPoints layer (defaultPrim ``PointCloud``), for a payload.

    ``primvars:displayColor`` holds radiance / (1 + radiance) (a display aid);
    ``primvars:usdibl:radiance`` the radiance (nits), ``primvars:usdibl:source`` 0 (SfM) or 1
    (focal volume) and ``primvars:usdibl:error`` px (SfM) or log-luminance variance (focal).
    An empty cloud writes a Points prim with no points.
    """
    path = Path(path)
    stage = new_stage(default_prim=POINT_CLOUD_PRIM, provenance=provenance, up_axis=up_axis,
                      meters_per_unit=meters_per_unit, default_prim_type="Points", kind=None)
    pts = UsdGeom.Points(stage.GetPrimAtPath(f"/{POINT_CLOUD_PRIM}"))
    p = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    r = np.asarray(radiance, dtype=np.float32).reshape(-1, 3)
    if len(p) and not np.all(np.isfinite(p)):
        raise StageError(f"{path}: point cloud has non-finite points")
    pts.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(p))
    pts.CreateWidthsAttr(Vt.FloatArray.FromNumpy(np.full(len(p), float(width), np.float32)))
    pts.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
    pts.CreatePurposeAttr(UsdGeom.Tokens.guide)
    if len(p):
        pts.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*p.min(axis=0).tolist()), Gf.Vec3f(*p.max(axis=0).tolist())]))
    else:
        pts.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(0, 0, 0), Gf.Vec3f(0, 0, 0)]))
    pv = UsdGeom.PrimvarsAPI(pts)
    disp = np.clip(r / (1.0 + r), 0.0, 1.0).astype(np.float32)
    pv.CreatePrimvar("displayColor", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.vertex).Set(
        Vt.Vec3fArray.FromNumpy(disp))
    pv.CreatePrimvar("usdibl:radiance", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.vertex).Set(
        Vt.Vec3fArray.FromNumpy(np.nan_to_num(r)))
    pv.CreatePrimvar("usdibl:source", Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.vertex).Set(
        Vt.IntArray.FromNumpy(np.asarray(source, dtype=np.int32).reshape(-1)))
    pv.CreatePrimvar("usdibl:error", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex).Set(
        Vt.FloatArray.FromNumpy(np.nan_to_num(np.asarray(error, dtype=np.float32).reshape(-1))))
    return save_stage(stage, path)
