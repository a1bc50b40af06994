"""Small USD scenes the evaluation and the benchmarks render.

:func:`write_dome_scene` writes a lat-long radiance dome (intensity 1, exposure 0, color 1,
normalize false: the texture is the radiance) and meshes with UsdPreviewSurface materials, with
the hygiene of :func:`usdibl.usd.stage.new_stage` (upAxis, metersPerUnit, defaultPrim
``World``, provenance). ``usdibl bench tradeoff`` renders its PRT scene from it.

:func:`write_evaluation_stage` sublayers a lighting stage under test (the truth, a spatial
result or a single-probe dome, :func:`usdibl.usd.spatial_layer.write_single_probe_layer`) and
adds the evaluation's test spheres (:class:`TestObject`) and a camera
(:mod:`usdibl.evaluation.appearance` renders them).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
from pxr import Gf, Sdf, UsdGeom, UsdShade, Vt

from ..errors import StageError
from .spatial_layer import CameraSpec, _define_camera, _dome, _save_with_composition_arcs
from .stage import Provenance, new_stage, save_stage

__all__ = ["PlainMesh", "TestObject", "write_dome_scene", "write_evaluation_stage", "DOME_PATH"]

DOME_PATH = "/World/Dome"


@dataclass(frozen=True)
class PlainMesh:
    """A mesh with one UsdPreviewSurface material.

    ``counts`` / ``indices`` are the face vertex counts and indices; ``normals`` (optional) are
    per vertex. ``roughness`` None leaves it unauthored; ``specular`` False authors the specular
    workflow with a black specular colour (with a black ``diffuse``: a surface that reflects
    nothing).
    """

    name: str
    points: np.ndarray
    counts: Sequence[int]
    indices: Sequence[int]
    normals: np.ndarray | None = None
    diffuse: tuple[float, float, float] = (0.8, 0.8, 0.8)
    roughness: float | None = 1.0
    specular: bool = True


@dataclass(frozen=True)
class TestObject:
    """A test object of the evaluation: a sphere with a UsdPreviewSurface.

    ``roughness`` 1 and ``metallic`` 0 is the diffuse object; a low roughness with ``metallic``
    1 the glossy one.
    """

    name: str
    centre: tuple[float, float, float]
    radius: float
    albedo: tuple[float, float, float] = (0.8, 0.8, 0.8)
    roughness: float = 1.0
    metallic: float = 0.0



def _material(stage, path: Sdf.Path, mesh: PlainMesh) -> UsdShade.Material:
    mat = UsdShade.Material.Define(stage, path)
    sh = UsdShade.Shader.Define(stage, path.AppendChild("S"))
    sh.CreateIdAttr("UsdPreviewSurface")
    sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*mesh.diffuse))
    if mesh.roughness is not None:
        sh.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(float(mesh.roughness))
    if not mesh.specular:
        sh.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0, 0, 0))
        sh.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    return mat


def _mesh(stage, path: Sdf.Path, mesh: PlainMesh) -> UsdGeom.Mesh:
    pts = np.asarray(mesh.points, dtype=np.float32).reshape(-1, 3)
    if not np.all(np.isfinite(pts)):
        raise StageError(f"{path}: mesh points must be finite")
    m = UsdGeom.Mesh.Define(stage, path)
    m.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
    m.CreateFaceVertexCountsAttr([int(c) for c in mesh.counts])
    m.CreateFaceVertexIndicesAttr([int(i) for i in mesh.indices])
    if mesh.normals is not None:
        m.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(mesh.normals, dtype=np.float32).reshape(-1, 3)))
        m.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    return m


def write_dome_scene(path: str | os.PathLike, texture: str, meshes: Sequence[PlainMesh], provenance: Provenance, *,
                     up_axis: str = "Y", meters_per_unit: float = 1.0) -> Path:
    """A radiance dome (``texture``: an anchored relative lat-long path) over ``meshes``.

    The dome is :data:`DOME_PATH`; each mesh is ``/World/<name>`` bound to
    ``/World/Materials/<name>``.
    """
    stage = new_stage(default_prim="World", provenance=provenance, up_axis=up_axis, meters_per_unit=meters_per_unit)
    _dome(stage, DOME_PATH, texture)
    mats = Sdf.Path("/World/Materials")
    UsdGeom.Scope.Define(stage, mats)
    for mesh in meshes:
        if not Sdf.Path.IsValidIdentifier(mesh.name):
            raise StageError(f"mesh name {mesh.name!r} is not a valid prim name")
        m = _mesh(stage, Sdf.Path("/World").AppendChild(mesh.name), mesh)
        UsdShade.MaterialBindingAPI.Apply(m.GetPrim()).Bind(_material(stage, mats.AppendChild(mesh.name), mesh))
    return save_stage(stage, path)


def write_evaluation_stage(path: str | os.PathLike, base_layer: str, objects: Sequence[TestObject],
                           camera: CameraSpec | None, provenance: Provenance, *, up_axis: str = "Y",
                           meters_per_unit: float = 1.0) -> Path:
    """A stage sublayering a lighting stage and adding test spheres and a camera.

    ``base_layer`` is an anchored relative path to the stage under test (truth, spatial or
    single probe). Objects go under ``/World/TestObjects`` with UsdPreviewSurface materials;
    the camera is ``/World/TestObjects/Camera``.
    """
    path = Path(path)
    stage = new_stage(default_prim="World", provenance=provenance, up_axis=up_axis, meters_per_unit=meters_per_unit)
    root = Sdf.Path("/World/TestObjects")
    UsdGeom.Xform.Define(stage, root)
    mats = root.AppendChild("Materials")
    UsdGeom.Scope.Define(stage, mats)
    for ob in objects:
        mat = UsdShade.Material.Define(stage, mats.AppendChild(ob.name))
        pbr = UsdShade.Shader.Define(stage, mat.GetPath().AppendChild("PreviewSurface"))
        pbr.CreateIdAttr("UsdPreviewSurface")
        pbr.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*ob.albedo))
        pbr.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(float(ob.roughness))
        pbr.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(float(ob.metallic))
        pbr.CreateOutput("surface", Sdf.ValueTypeNames.Token)
        mat.CreateSurfaceOutput().ConnectToSource(pbr.ConnectableAPI(), "surface")
        sph = UsdGeom.Sphere.Define(stage, root.AppendChild(ob.name))
        sph.CreateRadiusAttr(float(ob.radius))
        sph.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(-ob.radius, -ob.radius, -ob.radius),
                                            Gf.Vec3f(ob.radius, ob.radius, ob.radius)]))
        sph.AddTranslateOp().Set(Gf.Vec3d(*[float(c) for c in ob.centre]))
        UsdShade.MaterialBindingAPI.Apply(sph.GetPrim()).Bind(mat)
    if camera is not None:
        _define_camera(stage, root.AppendChild("Camera"), camera)
    return _save_with_composition_arcs(stage, path, [base_layer])
