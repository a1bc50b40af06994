"""The evaluation's dome scene: what it authors, and that the consumer renders it right."""
from __future__ import annotations

import numpy as np
import pytest
from pxr import Usd, UsdShade

from usdibl.capture.frames import write_latlong_texture
from usdibl.errors import StageError
from usdibl.usd.evaluation_stage import DOME_PATH, PlainMesh, write_dome_scene
from usdibl.usd.stage import Provenance


def _quad(name: str, y: float, **kw) -> PlainMesh:
    pts = np.array([(-1, y, -1), (1, y, -1), (1, y, 1), (-1, y, 1)], float)
    return PlainMesh(name, pts, [4], [0, 3, 2, 1], **kw)


def test_dome_scene_authors_the_dome_meshes_and_materials(tmp_path):
    write_latlong_texture(tmp_path / "sky.exr", np.full((16, 32, 3), 2.0, np.float32))
    path = write_dome_scene(tmp_path / "scene.usda", "./sky.exr",
                            [_quad("Floor", 0.0, diffuse=(0.0, 0.0, 0.0), roughness=None, specular=False)],
                            Provenance(command="test"))
    stage = Usd.Stage.Open(str(path))
    assert stage.GetDefaultPrim().GetPath() == "/World"
    dome = stage.GetPrimAtPath(DOME_PATH)
    assert dome.GetTypeName() == "DomeLight_1"
    assert dome.GetAttribute("inputs:texture:file").Get().path == "./sky.exr"
    assert dome.GetAttribute("inputs:intensity").Get() == 1.0 and not dome.GetAttribute("inputs:normalize").Get()
    floor = stage.GetPrimAtPath("/World/Floor")
    assert np.allclose(np.array(floor.GetAttribute("points").Get()), _quad("F", 0.0).points)
    mat, _ = UsdShade.MaterialBindingAPI(floor).ComputeBoundMaterial()
    shader = stage.GetPrimAtPath(mat.GetPath().AppendChild("S"))
    assert tuple(shader.GetAttribute("inputs:specularColor").Get()) == (0, 0, 0)
    assert shader.GetAttribute("inputs:useSpecularWorkflow").Get() == 1
    assert not shader.GetAttribute("inputs:roughness").IsValid()


def test_a_constant_dome_gives_pi_times_its_radiance_above_a_black_floor(tmp_path):
    usdibl_hydra = pytest.importorskip("usdibl_hydra")
    write_latlong_texture(tmp_path / "sky.exr", np.full((16, 32, 3), 2.0, np.float32))
    path = write_dome_scene(tmp_path / "scene.usda", "./sky.exr",
                            [_quad("Floor", 0.0, diffuse=(0.0, 0.0, 0.0), roughness=None, specular=False)],
                            Provenance(command="test"))
    E = usdibl_hydra.irradiance_at(path, np.array([[0.0, 0.01, 0.0], [0.0, 0.01, 0.0]]),
                                   np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]]), spp=256, seed=0)
    assert np.allclose(E[0], 2.0 * np.pi, rtol=0.02)   # the whole upper hemisphere is sky
    assert np.all(E[1] < 0.05)                          # facing the black floor: nothing


def test_a_bad_mesh_name_is_refused(tmp_path):
    with pytest.raises(StageError):
        write_dome_scene(tmp_path / "scene.usda", "./sky.exr", [_quad("not a name", 0.0)], Provenance(command="t"))
