"""The native core's OpenVDB I/O: files that OpenVDB itself reads."""
import shutil
import subprocess

import numpy as np
import pytest

from usdibl import _native


def _grids():
    rng = np.random.default_rng(0)
    ijk = np.unique(rng.integers(-50, 50, size=(500, 3)).astype(np.int32), axis=0)
    density = rng.random(len(ijk)).astype(np.float32)
    radiance = (rng.random((len(ijk), 3)) * 1e5).astype(np.float32)
    return ijk, density, radiance


def _sort(coords, values):
    order = np.lexsort(coords.T[::-1])
    return coords[order], values[order]


def test_float_and_vec3_round_trip(tmp_path):
    ijk, density, radiance = _grids()
    path = str(tmp_path / "t.vdb")
    _native.write_grids(path, ["density", "radiance"], [ijk, ijk], [density, radiance], [{"units": "nits"}, {}],
                        0.05, (1.0, 2.0, 3.0), "fog volume", {"creator": "usdibl", "samples": 12345}, "blosc")
    data = _native.read_grids(path)
    assert data["metadata"]["creator"] == "usdibl" and data["metadata"]["samples"] == 12345
    by_name = {g["name"]: g for g in data["grids"]}
    a, b = by_name["density"], by_name["radiance"]
    assert a["type"] == "float" and b["type"] == "vec3s" and a["grid_class"] == "fog volume"
    np.testing.assert_allclose(a["voxel_size"], 0.05, rtol=1e-12)
    np.testing.assert_allclose(a["translation"], [1, 2, 3])
    ref_c, ref_d = _sort(ijk, density)
    c, d = _sort(a["coords"], a["values"])
    np.testing.assert_array_equal(c, ref_c)
    np.testing.assert_array_equal(d, ref_d)
    c, r = _sort(b["coords"], b["values"])
    np.testing.assert_array_equal(r, _sort(ijk, radiance)[1])   # float32 exact, above half's 65504
    assert a["metadata"]["units"] == "nits"


@pytest.mark.skipif(shutil.which("vdb_print") is None, reason="vdb_print (libopenvdb-tools) not installed")
def test_vdb_print_reads_the_file(tmp_path):
    ijk, density, radiance = _grids()
    path = str(tmp_path / "t.vdb")
    _native.write_grids(path, ["count", "radiance"], [ijk, ijk], [density, radiance], [{}, {}], 0.1, (0, 0, 0),
                        "fog volume", {}, "blosc")
    out = subprocess.run(["vdb_print", "-l", path], capture_output=True, text=True, check=True).stdout
    assert "Name: count" in out and "Name: radiance" in out and "Tree_vec3s_5_4_3" in out
    assert f"Number of active voxels:       {len(ijk)}" in out or f"active voxels: {len(ijk)}" in out.replace("  ", " ")
    assert "voxel size: 0.1" in out and "class: fog volume" in out


def test_bad_inputs():
    ijk, density, _ = _grids()
    with pytest.raises(ValueError, match="voxel_size"):
        _native.write_grids("/tmp/x.vdb", ["a"], [ijk], [density], [{}], 0.0, (0, 0, 0), "fog volume", {}, "blosc")
    with pytest.raises(ValueError, match="compression"):
        _native.write_grids("/tmp/x.vdb", ["a"], [ijk], [density], [{}], 1.0, (0, 0, 0), "fog volume", {}, "lzma")
    with pytest.raises(ValueError, match="values must be"):
        _native.write_grids("/tmp/x.vdb", ["a"], [ijk], [density[:3]], [{}], 1.0, (0, 0, 0), "fog volume", {}, "blosc")
    with pytest.raises(RuntimeError, match="not a readable OpenVDB file"):
        _native.read_grids("/nonexistent.vdb")


# ---------------------------------------------------------------------------------------------
# usdibl.io.vdb: the one room for .vdb files


def test_io_sparse_grids_round_trip_atomically(tmp_path):
    import os

    from usdibl.io.vdb import SparseGrid, read_sparse_grids, write_sparse_grids

    ijk, density, radiance = _grids()
    path = write_sparse_grids(tmp_path / "sub" / "g.vdb", [SparseGrid("density", ijk, density, {"units": "x"}),
                                                           SparseGrid("radiance", ijk, radiance)],
                              voxel_size=0.25, translation=(1.0, 0.0, 0.0), metadata={"creator": "t"})
    assert path.is_file() and sorted(os.listdir(path.parent)) == ["g.vdb"]    # no temp file left
    assert path.stat().st_mode & 0o777 == 0o666 & ~_umask()
    meta, grids = read_sparse_grids(path)
    assert meta["creator"] == "t" and set(grids) == {"density", "radiance"}
    c, d = _sort(grids["density"]["coords"], grids["density"]["values"])
    np.testing.assert_array_equal(d, _sort(ijk, density)[1])
    assert grids["density"]["metadata"]["units"] == "x"
    np.testing.assert_allclose(grids["radiance"]["voxel_size"], 0.25)


def _umask() -> int:
    import os

    u = os.umask(0o022)
    os.umask(u)
    return u


def test_io_errors_are_volume_errors_and_leave_nothing(tmp_path):
    import os

    from usdibl.errors import VolumeError
    from usdibl.io.vdb import SparseGrid, read_focal_vdb, read_sparse_grids, write_sparse_grids

    ijk, density, _ = _grids()
    with pytest.raises(VolumeError, match=r"bad\.vdb: could not write the grids \(.*compression"):
        write_sparse_grids(tmp_path / "bad.vdb", [SparseGrid("a", ijk, density)], voxel_size=1.0,
                           translation=(0, 0, 0), compression="lzma")
    assert os.listdir(tmp_path) == []
    with pytest.raises(VolumeError, match="no such focal-volume file"):
        read_sparse_grids(tmp_path / "missing.vdb")
    # a VDB that is not a focal volume: named as such, not a KeyError
    write_sparse_grids(tmp_path / "other.vdb", [SparseGrid("count", ijk, density)], voxel_size=1.0,
                       translation=(0, 0, 0))
    with pytest.raises(VolumeError, match="not a usdibl focal volume"):
        read_focal_vdb(tmp_path / "other.vdb")
