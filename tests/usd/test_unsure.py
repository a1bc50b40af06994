"""UsdIblUnsureAPI (issue 12): what the spatial stage is unsure of is said on the prim and read
back by the summary; an extracted light carries its threshold's provenance."""
from __future__ import annotations

import numpy as np
import pytest
from pxr import Usd

from usdibl.errors import StageError
from usdibl.spatial.light import AreaLight
from usdibl.usd.lights_layer import define_extracted_light, threshold_provenance_words
from usdibl.usd.summary import unsure_lines
from usdibl.usd.unsure import UNSURE_API, author_unsure, unsure_prims


def _light(**custom) -> AreaLight:
    m = np.eye(4)
    m[:3, 3] = (0.0, 2.9, 0.0)
    return AreaLight("disk", m, 0.3, 0.3, 0.15, radiance=np.array([100.0, 90.0, 80.0], np.float32), custom=custom)


def test_flags_round_trip_and_append():
    stage = Usd.Stage.CreateInMemory()
    prim = stage.DefinePrim("/World/Lighting/FarField", "DomeLight_1")
    author_unsure(prim, ["window_or_glossy_panel"], ["wall_xpos at s 0.2-0.4: only partly direction-consistent"])
    author_unsure(prim, ["far_source"], ["Light_3 moved to the far field"])
    assert prim.HasAPI(UNSURE_API)
    ((path, flags, reason),) = unsure_prims(stage)
    assert path == "/World/Lighting/FarField" and flags == ("window_or_glossy_panel", "far_source")
    assert reason == "wall_xpos at s 0.2-0.4: only partly direction-consistent; Light_3 moved to the far field"
    (line,) = unsure_lines(stage)
    assert line.startswith("/World/Lighting/FarField: unsure window_or_glossy_panel, far_source: wall_xpos")


@pytest.mark.parametrize("flags,reasons", [(["Not A Token"], ["x"]), (["light_or_bright_wall"], []),
                                           (["light_or_bright_wall"], ["  "])])
def test_bad_flags_are_refused(flags, reasons):
    prim = Usd.Stage.CreateInMemory().DefinePrim("/P")
    with pytest.raises(StageError, match="/P"):
        author_unsure(prim, flags, reasons)


def test_extracted_light_carries_unsure_flags_and_threshold_provenance():
    stage = Usd.Stage.CreateInMemory()
    stage.DefinePrim("/World", "Xform")
    words = threshold_provenance_words({"method": "energy_share", "value": 123.456,
                                        "statistics": {"p90": 1.5, "share": 0.8, "rays": 4}})
    assert words == "energy_share: 123.5 nits (p90=1.5, rays=4, share=0.8)"
    light = define_extracted_light(stage, "/World/Light_1", _light(
        unsure=["light_or_bright_wall"], unsure_reason="a compact region 20x the walls", threshold_provenance=words))
    prim = light.GetPrim()
    assert prim.GetAttribute("usdibl:light:thresholdProvenance").Get() == words
    assert list(prim.GetAttribute("usdibl:unsure").Get()) == ["light_or_bright_wall"]
    assert prim.GetAttribute("usdibl:unsure:reason").Get() == "a compact region 20x the walls"
    plain = define_extracted_light(stage, "/World/Light_2", _light()).GetPrim()
    assert not plain.HasAPI(UNSURE_API) and unsure_prims(stage)[0][0] == "/World/Light_1"


def test_lights_layer_gives_every_light_the_threshold_provenance(tmp_path):
    from usdibl.usd.lights_layer import write_lights_layer
    from usdibl.usd.stage import Provenance

    path = write_lights_layer(tmp_path / "lights.usda", [_light(), _light(threshold_provenance="given: 5 nits")],
                              Provenance(command="test"), threshold_provenance="energy_share: 12 nits")
    stage = Usd.Stage.Open(str(path))
    got = [p.GetAttribute("usdibl:light:thresholdProvenance").Get() for p in stage.Traverse()
           if p.HasAPI("UsdIblExtractedLightAPI")]
    assert got == ["energy_share: 12 nits", "given: 5 nits"]
