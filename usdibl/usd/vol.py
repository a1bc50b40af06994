"""UsdVol writer for focal volumes: a Volume prim with one OpenVDBAsset per grid.

Every field attribute is authored (filePath as an anchored relative asset path, fieldName =
the VDB grid name, fieldIndex, fieldDataType, fieldClass, vectorDataRoleHint), the Volume's
``field:<name>`` relationships point at the field prims, its extent is the grid's bounds, and
the codeless ``UsdIblFocalVolumeAPI`` records voxel size, sample count, ray stride and bounds.

Notes
-----
UsdVol's fieldDataType tokens follow USD value types: a VDB ``vec3s`` grid is ``float3``, a
``float`` grid ``float``. ``vectorDataRoleHint`` is "Color" for radiance and "None" otherwise.
One .vdb is shared by all fields (method notes, section 4).

References
----------
Pixar, UsdVol schema (Volume, OpenVDBAsset). Unger, J., Kronander, J., Larsson, P., Gustavson, S., Ynnerman, A. (2013). Temporally and
spatially varying image based lighting using HDR-video. EUSIPCO 2013, section 5.
"""
from __future__ import annotations

import json
import os
from typing import Any, Mapping, Sequence

from pxr import Gf, Sdf, Usd, UsdVol, Vt

from ..errors import StageError
from .stage import Provenance, new_stage, relative_asset_path, save_stage, validate_prim_path

__all__ = ["FOCAL_VOLUME_FIELDS", "FOCAL_VOLUME_PRIM", "define_focal_volume", "focal_volume_parameters",
           "write_focal_volume_layer"]

#: Where the focal stage's ``volume.usda`` puts its Volume prim.
FOCAL_VOLUME_PRIM = "/World/FocalVolume"

#: The fields of a usdibl focal-volume .vdb: (field / VDB grid name, fieldDataType, role hint).
FOCAL_VOLUME_FIELDS: tuple[tuple[str, str, str], ...] = (
    ("radiance", "float3", "Color"),
    ("count", "float", "None"),
    ("variance", "float", "None"),
    ("log_luminance_variance", "float", "None"),
)

_VDB_TYPE_ALIASES = {"vec3s": "float3", "vec3f": "float3", "vector3f": "float3", "float3": "float3",
                     "vec3d": "double3", "vector3d": "double3", "double3": "double3",
                     "float": "float", "double": "double", "half": "half", "int": "int", "int32": "int",
                     "int64": "int64", "uint": "uint", "bool": "bool", "mask": "mask", "half3": "half3",
                     "int3": "int3", "vec3i": "int3", "float2": "float2", "double2": "double2"}
_ROLE_ALIASES = {"none": "None", "color": "Color", "colour": "Color", "vector": "Vector",
                 "normal": "Normal", "point": "Point"}


def focal_volume_parameters(volume: Any, *, ray_stride: int = 1, **extra: Any) -> dict[str, Any]:
    """The ``parameters`` of :func:`define_focal_volume` for a :class:`FocalVolume`."""
    g = volume.grid
    out = {"voxel_size": g.voxel_size, "sample_count": volume.sample_count, "ray_stride": int(ray_stride),
           "bounds_min": g.bounds_min, "bounds_max": g.bounds_max}
    out.update(extra)
    return out


def _vec3(v: Any, what: str) -> Gf.Vec3f:
    try:
        x = [float(c) for c in v]
    except TypeError:
        raise StageError(f"focal volume parameter {what} must be 3 numbers, got {v!r}") from None
    if len(x) != 3:
        raise StageError(f"focal volume parameter {what} must be 3 numbers, got {v!r}")
    return Gf.Vec3f(*x)


def _volume_parameters(path: Sdf.Path, parameters: Mapping[str, Any] | None):
    """(voxel, samples, stride, bounds_min, bounds_max, the other parameters), checked."""
    params = dict(parameters or {})
    missing = [k for k in ("voxel_size", "sample_count", "bounds_min", "bounds_max") if k not in params]
    if missing:
        raise StageError(f"{path}: focal volume parameters lack {', '.join(missing)}")
    voxel = float(params.pop("voxel_size"))
    if not voxel > 0:
        raise StageError(f"{path}: voxel_size must be > 0, got {voxel!r}")
    samples = int(params.pop("sample_count"))
    stride = int(params.pop("ray_stride", 1))
    bmin = _vec3(params.pop("bounds_min"), "bounds_min")
    bmax = _vec3(params.pop("bounds_max"), "bounds_max")
    if any(bmax[i] < bmin[i] for i in range(3)):
        raise StageError(f"{path}: bounds_max {tuple(bmax)} is below bounds_min {tuple(bmin)}")
    return voxel, samples, stride, bmin, bmax, params


def _anchored_asset(stage: Usd.Stage, path: Sdf.Path, vdb_asset_path: str | os.PathLike,
                    layer_path: str | os.PathLike | None) -> str:
    asset = os.fspath(vdb_asset_path)
    if not (asset.startswith("./") or asset.startswith("../")):
        anchor = os.fspath(layer_path) if layer_path is not None else None
        if anchor is None:
            root = stage.GetRootLayer()
            if root.anonymous or not root.realPath:
                raise StageError(f"{path}: {asset!r} is not an anchored relative path and the stage has no "
                                 "file to anchor it to; pass layer_path")
            anchor = root.realPath
        asset = relative_asset_path(asset, anchor)
    return asset


def _grid_specs(path: Sdf.Path, grids: Sequence[tuple[str, str, str]]) -> list[tuple[str, str, str]]:
    specs: list[tuple[str, str, str]] = []
    seen: set[str] = set()
    for item in grids:
        try:
            name, dtype, role = item
        except (TypeError, ValueError):
            raise StageError(f"{path}: grid spec must be (field_name, data_type, role_hint), got {item!r}") from None
        if not Sdf.Path.IsValidIdentifier(str(name)):
            raise StageError(f"{path}: field name {name!r} is not a valid identifier")
        if name in seen:
            raise StageError(f"{path}: field {name!r} given twice")
        seen.add(name)
        dt = _VDB_TYPE_ALIASES.get(str(dtype).lower())
        if dt is None:
            raise StageError(f"{path}: field {name!r}: unknown data type {dtype!r}")
        rh = _ROLE_ALIASES.get(str(role).lower()) if role is not None else "None"
        if rh is None:
            raise StageError(f"{path}: field {name!r}: unknown vectorDataRoleHint {role!r}")
        specs.append((str(name), dt, rh))
    if not specs:
        raise StageError(f"{path}: a focal volume needs at least one grid")
    return specs


def define_focal_volume(
    stage: Usd.Stage,
    prim_path: str | Sdf.Path,
    vdb_asset_path: str | os.PathLike,
    grids: Sequence[tuple[str, str, str]] = FOCAL_VOLUME_FIELDS,
    parameters: Mapping[str, Any] | None = None,
    *,
    layer_path: str | os.PathLike | None = None,
) -> UsdVol.Volume:
    """Author a UsdVol Volume whose fields are the grids of one focal-volume .vdb.

    Parameters
    ----------
    stage : Usd.Stage
    prim_path : str or Sdf.Path
        Absolute prim path of the Volume; its parent must exist; nothing may be there yet.
    vdb_asset_path : str or path-like
        The .vdb. An anchored relative path ("./volumes/focal.vdb") is authored as it is; a
        filesystem path is made relative to ``layer_path`` (or the stage's root layer file).
    grids : sequence of (field_name, data_type, role_hint)
        One OpenVDBAsset child per grid: field_name is the prim name, the ``field:`` name and
        the VDB grid name; data_type a UsdVol fieldDataType (``float``, ``float3``; VDB names
        such as ``vec3s`` are accepted); role_hint a vectorDataRoleHint (``Color``, ``None``).
    parameters : mapping
        ``voxel_size``, ``sample_count``, ``bounds_min``, ``bounds_max`` (required) and
        ``ray_stride`` (default 1): the UsdIblFocalVolumeAPI values. Other keys are kept as
        JSON in the prim's customData ``usdibl:parameters``.
    layer_path : path-like, optional
        Where the layer will be saved, to anchor a filesystem ``vdb_asset_path``.

    Returns
    -------
    UsdVol.Volume

    Raises
    ------
    StageError
        Invalid prim path, existing prim, missing parent, bad grid spec or parameters.
    """
    path = validate_prim_path(prim_path)
    if stage.GetPrimAtPath(path):
        raise StageError(f"{path}: a prim already exists there")
    parent = path.GetParentPath()
    if parent != Sdf.Path.absoluteRootPath and not stage.GetPrimAtPath(parent):
        raise StageError(f"{path}: parent prim does not exist")
    voxel, samples, stride, bmin, bmax, params = _volume_parameters(path, parameters)
    asset = _anchored_asset(stage, path, vdb_asset_path, layer_path)
    specs = _grid_specs(path, grids)

    volume = UsdVol.Volume.Define(stage, path)
    volume.CreateExtentAttr(Vt.Vec3fArray([bmin, bmax]))
    for name, dt, rh in specs:
        fpath = path.AppendChild(name)
        f = UsdVol.OpenVDBAsset.Define(stage, fpath)
        f.CreateFilePathAttr(Sdf.AssetPath(asset))
        f.CreateFieldNameAttr(name)
        f.CreateFieldIndexAttr(0)
        f.CreateFieldDataTypeAttr(dt)
        f.CreateFieldClassAttr(UsdVol.Tokens.fogVolume)
        f.CreateVectorDataRoleHintAttr(rh)
        volume.CreateFieldRelationship(name, fpath)

    prim = volume.GetPrim()
    if not prim.ApplyAPI("UsdIblFocalVolumeAPI"):
        raise StageError(f"{path}: UsdIblFocalVolumeAPI is not registered (import usdibl before opening stages)")
    values = {
        "usdibl:volume:voxelSize": voxel,
        "usdibl:volume:sampleCount": samples,
        "usdibl:volume:rayStride": stride,
        "usdibl:volume:boundsMin": bmin,
        "usdibl:volume:boundsMax": bmax,
    }
    for attr_name, value in values.items():
        attr = prim.GetAttribute(attr_name)
        if not attr or not attr.Set(value):
            raise StageError(f"{path}: could not author {attr_name}")
    if params:
        prim.SetCustomDataByKey("usdibl:parameters", json.dumps(params, sort_keys=True, default=str))
    return volume


def write_focal_volume_layer(path: str | os.PathLike, vdb_asset_path: str, parameters: Mapping[str, Any],
                             provenance: Provenance, *, prim_path: str = FOCAL_VOLUME_PRIM, up_axis: str = "Y",
                             meters_per_unit: float = 1.0) -> os.PathLike:
    """Write a layer (defaultPrim ``World``) holding one focal Volume, and validate it.

    Parameters
    ----------
    path : path-like
        The ``.usda`` to write (atomically, by :func:`usdibl.usd.stage.save_stage`).
    vdb_asset_path : str
        The .vdb as an anchored relative path ("./volume.vdb") or a file path.
    parameters : mapping
        As :func:`define_focal_volume` (see :func:`focal_volume_parameters`).
    provenance : Provenance
    prim_path : str
        The Volume prim (default :data:`FOCAL_VOLUME_PRIM`).

    Raises
    ------
    StageError
        Bad parameters, or the written layer fails UsdValidation.
    """
    from .validate import require_valid

    stage = new_stage(default_prim="World", provenance=provenance, up_axis=up_axis, meters_per_unit=meters_per_unit)
    define_focal_volume(stage, prim_path, vdb_asset_path, FOCAL_VOLUME_FIELDS, parameters, layer_path=path)
    out = save_stage(stage, path)
    require_valid(Usd.Stage.Open(str(path)), str(path))
    return out
