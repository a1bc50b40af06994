"""Fixtures shared by the evaluation tests."""
from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def sample_member(tmp_path_factory):
    """The room family's member 0 (the sample room) at 16 px without frames, rendered once: its
    folder, its room and its truth."""
    from usdibl_samples import room_family as rf

    d = tmp_path_factory.mktemp("member0") / "m"
    rf.make_member(d, 0, res=16, supersample=1, views=0, texels_per_m=8.0)
    room, truth = rf.load_member(d)
    return d, room, truth
