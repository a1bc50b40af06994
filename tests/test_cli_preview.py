"""``usdibl preview STAGE -o sheet.png``: the contact sheet drawn from the USD files alone."""
from __future__ import annotations

import json

import numpy as np
import OpenImageIO as oiio
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux

from usdibl.cli import main
from usdibl.io.images import write_exr
from usdibl.preview.layout import PAD
from usdibl.preview.stages import TILE_HEIGHT


def _png(path):
    buf = oiio.ImageBuf(str(path))
    return buf.get_pixels(oiio.UINT8)


def test_preview_of_a_temporal_output_shows_first_middle_last(tmp_path, capsys):
    from usdibl_samples.environment import write_environment_capture

    cap = write_environment_capture(np.ones((16, 32, 3), np.float32), tmp_path / "cap", frames=range(1, 6), size=32,
                                    supersample=1)
    assert main(["temporal", str(cap.manifest), "-o", str(tmp_path / "out"), "--width", "16", "-q"]) == 0
    capsys.readouterr()
    assert main(["preview", str(tmp_path / "out"), "-o", str(tmp_path / "sheet.png"), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)["summary"]
    assert s["layers"] == [str(tmp_path / "out" / "temporal.usda")]
    assert [d["times"] for d in s["dome_frames"]] == [[1.0, 3.0, 5.0]]
    px = _png(tmp_path / "sheet.png")
    assert px.shape == (TILE_HEIGHT + 2 * PAD, 3 * 2 * TILE_HEIGHT + 4 * PAD, 3)
    # a constant white dome: every tile one grey, the same in all three (one exposure)
    tiles = [px[PAD + 5, PAD + i * (2 * TILE_HEIGHT + PAD) + 5] for i in range(3)]
    assert all(np.array_equal(t, tiles[0]) for t in tiles) and 80 < int(tiles[0][1]) < 100  # 0.18 -> ~0.35


def _room_stage(tmp_path):
    stage = Usd.Stage.CreateNew(str(tmp_path / "room.usda"))
    UsdGeom.SetStageUpAxis(stage, "Y")
    floor = UsdGeom.Mesh.Define(stage, "/World/Floor")
    floor.CreatePointsAttr([(-2, 0, -2), (2, 0, -2), (2, 0, 2), (-2, 0, 2)])
    floor.CreateFaceVertexCountsAttr([4])
    floor.CreateFaceVertexIndicesAttr([0, 3, 2, 1])
    red = UsdLux.RectLight.Define(stage, "/World/Red")
    red.CreateColorAttr(Gf.Vec3f(1, 0.05, 0.05))
    red.CreateIntensityAttr(20.0)
    red.CreateWidthAttr(1.0)
    red.CreateHeightAttr(0.5)
    red.AddTranslateOp().Set(Gf.Vec3d(0, 2, 0))
    red.AddRotateXOp().Set(-90.0)
    write_exr(tmp_path / "tex.exr", np.linspace(0.1, 4, 8 * 16 * 3, dtype=np.float32).reshape(8, 16, 3))
    tex = UsdLux.RectLight.Define(stage, "/World/Textured")
    tex.CreateTextureFileAttr(Sdf.AssetPath("./tex.exr"))
    tex.AddTranslateOp().Set(Gf.Vec3d(1, 2, 0))
    stage.GetRootLayer().Save()
    return tmp_path / "room.usda"


def test_preview_of_a_room_has_the_lights_and_a_render(tmp_path, capsys):
    stage = _room_stage(tmp_path)
    assert main(["preview", str(stage), "-o", str(tmp_path / "s.png"), "--spp", "2", "--json", "-q"]) == 0
    s = json.loads(capsys.readouterr().out)["summary"]
    assert s["lights"] == ["/World/Red", "/World/Textured"] and s["render"]["res"] == [192, 128]
    px = _png(tmp_path / "s.png")
    assert px.shape[0] == 2 * (TILE_HEIGHT + 2 * PAD)       # the lights' row and the render's row
    swatch = px[PAD + TILE_HEIGHT // 4, PAD + TILE_HEIGHT // 2].astype(int)   # the 2:1 red light
    assert swatch[0] > 150 and swatch[0] > 2 * swatch[1], swatch
    assert main(["preview", str(stage), "-o", str(tmp_path / "n.png"), "--no-render"]) == 0
    assert _png(tmp_path / "n.png").shape[0] == TILE_HEIGHT + 2 * PAD


def test_preview_refuses_what_it_cannot_draw(tmp_path, capsys):
    empty = Usd.Stage.CreateNew(str(tmp_path / "e.usda"))
    empty.GetRootLayer().Save()
    assert main(["preview", str(tmp_path / "e.usda"), "-o", str(tmp_path / "x.png")]) == 2
    assert "nothing to preview" in capsys.readouterr().err
    assert main(["preview", str(tmp_path), "-o", str(tmp_path / "x.png")]) == 2   # a folder without usdibl layers
    assert "holds none of spatial.usda" in capsys.readouterr().err
    assert main(["preview", str(tmp_path / "e.usda"), "-o", str(tmp_path / "x.exr")]) == 2
    assert "must end in .png" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


def test_a_room_with_probes_is_seen_from_where_they_stood(tmp_path, capsys):
    stage = Usd.Stage.Open(str(_room_stage(tmp_path)))
    pts = UsdGeom.Points.Define(stage, "/World/Capture/Probes")
    pts.CreatePointsAttr([(0.5, 1.0, 0.5), (-0.5, 1.0, -0.5)])
    UsdGeom.Imageable(pts).CreatePurposeAttr(UsdGeom.Tokens.guide)
    stage.GetRootLayer().Save()
    before = (tmp_path / "room.usda").read_bytes()
    assert main(["preview", str(tmp_path / "room.usda"), "-o", str(tmp_path / "s.png"), "--spp", "1", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)["summary"]
    assert s["render"]["view"] == "probes"
    assert (tmp_path / "room.usda").read_bytes() == before            # the stage is not touched
    from usdibl.usd.preview_read import write_view_layer

    layer = write_view_layer(tmp_path / "room.usda", tmp_path / "v.usda", (0.0, 1.0, 0.0), (0.0, 0.0, -1.0))
    view = Usd.Stage.Open(layer)
    cam = UsdGeom.Camera(view.GetPrimAtPath("/PreviewCamera"))
    m = cam.ComputeLocalToWorldTransform(Usd.TimeCode.Default())
    assert np.allclose(m.ExtractTranslation(), (0, 1, 0))
    assert np.allclose(m.TransformDir(Gf.Vec3d(0, 0, -1)), (0, 0, -1))
