"""Small USD scenes the evaluation and the benchmarks render: a dome over plain meshes.

:func:`write_dome_scene` writes a lat-long radiance dome (intensity 1, exposure 0, color 1,
normalize false: the texture is the radiance) and meshes with UsdPreviewSurface materials, with
the hygiene of :func:`usdibl.usd.stage.new_stage` (upAxis, metersPerUnit, defaultPrim
``World``, provenance). ``usdibl bench tradeoff`` renders its PRT scene from it.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
from pxr import Gf, Sdf, UsdGeom, UsdLux, UsdShade, Vt

from ..errors import StageError
from .lux import author_unit_radiometry
from .stage import Provenance, new_stage, save_stage

__all__ = ["PlainMesh", "write_dome_scene", "DOME_PATH"]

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
    dome = UsdLux.DomeLight_1.Define(stage, DOME_PATH)
    author_unit_radiometry(UsdLux.LightAPI(dome))
    dome.CreateTextureFileAttr(Sdf.AssetPath(texture))
    dome.CreateTextureFormatAttr(UsdLux.Tokens.latlong)
    dome.CreatePoleAxisAttr(UsdLux.Tokens.Y)
    mats = Sdf.Path("/World/Materials")
    UsdGeom.Scope.Define(stage, mats)
    for mesh in meshes:
        if not Sdf.Path.IsValidIdentifier(mesh.name):
            raise StageError(f"mesh name {mesh.name!r} is not a valid prim name")
        m = _mesh(stage, Sdf.Path("/World").AppendChild(mesh.name), mesh)
        UsdShade.MaterialBindingAPI.Apply(m.GetPrim()).Bind(_material(stage, mats.AppendChild(mesh.name), mesh))
    return save_stage(stage, path)
