"""Load a USD stage into a render :class:`Scene` (the single loading path).

Everything the path tracer, the probes (:func:`irradiance_at`,
:func:`radiance_along`) and the PRT path need is read here, once per
``(stage file, time code)``, the way a Hydra render delegate would see it:
only USD (pxr) and the files it references.

Supported prims: UsdGeomCamera, UsdGeomMesh (fan-triangulated, holes
skipped, vertex / varying / faceVarying / uniform / constant primvars, per-face
materials through ``materialBind`` GeomSubsets), UsdGeomSphere (analytic),
UsdGeomCube, UsdGeomPlane, UsdLux DomeLight / DomeLight_1 / RectLight /
DiskLight / SphereLight / DistantLight and MeshLightAPI meshes.  Other gprims,
lights and unknown prim types are listed in :attr:`Scene.skipped`.
"""

from __future__ import annotations

import logging
import math
import os
import threading
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from .errors import RenderError
from .lights import (DiskLight, DistantLight, DomeLight, Light, PointLight, Portal, PortalDome, RectLight,
                     SphereLight)
from .materials import Material, asset_path, default_material, material_from_usd
from .sampling import normalize
from .textures import load_image, rgb_of

__all__ = ["Scene", "Camera", "Hit", "load_scene", "resolve_time", "clear_scene_cache", "DEFAULT_CAMERA"]

#: The camera name a render reports (and its workers are given) when the stage has none.
DEFAULT_CAMERA = "<default view>"
#: Direction from the scene's centre to the default camera (Y up; the Z-up form swaps Y and Z):
#: right, above and in front, a three-quarter view that shows two walls and the floor of a room.
DEFAULT_VIEW_DIRECTION = np.array([0.6, 0.5, 1.0])
#: Default camera: a 36 mm square aperture behind a 35 mm lens (54 degrees across, a common
#: establishing-shot lens); for domes only, 12 mm (113 degrees, most of the probe's view ahead).
DEFAULT_APERTURE_MM, DEFAULT_FOCAL_MM, DEFAULT_DOME_FOCAL_MM = 36.0, 35.0, 12.0
#: The bounding sphere fills 1 / margin of the narrower image edge.
DEFAULT_FRAMING_MARGIN = 1.15

_LOG = logging.getLogger(__name__)

SUPPORTED_GPRIMS = ("Mesh", "Sphere", "Cube", "Plane")
#: rotation from the lat-long texture frame (+Y pole) to a +Z-pole dome frame
#: (UsdImaging applies GfRotation((1, 0, 0), 90) for DomeLight_1 poleAxis Z)
POLE_Z_FROM_Y = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def resolve_time(stage, time: float | None):
    """``Usd.TimeCode`` for ``time``; ``None`` = the stage's start time code
    when it authors a time range, else the default time."""
    from pxr import Usd

    if time is None:
        if stage.HasAuthoredTimeCodeRange():
            return Usd.TimeCode(stage.GetStartTimeCode())
        return Usd.TimeCode.Default()
    return Usd.TimeCode(float(time))


def _matrix(gf_matrix) -> np.ndarray:
    """Gf (row-vector) matrix -> numpy column-vector ``world_from_local``."""
    return np.array(gf_matrix, dtype=np.float64).T


def _transform_points(m: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ m[:3, :3].T + m[:3, 3]


@dataclass
class Camera:
    """A UsdGeomCamera at one time code.

    Film coordinates follow UsdGeomCamera/GfCamera: the aperture (in the same
    units as the focal length, nominally mm) is conformed to the image aspect
    with the "fit" policy (the window grows so the whole aperture is
    visible), the camera looks down local -Z with +Y up.
    """

    path: str
    world_from_camera: np.ndarray
    projection: str
    focal_length: float
    h_aperture: float
    v_aperture: float
    h_offset: float
    v_offset: float

    def rays(self, px: np.ndarray, py: np.ndarray, width: int, height: int
             ) -> tuple[np.ndarray, np.ndarray]:
        """World rays through continuous pixel coordinates (0..W, 0..H, row 0 = top)."""
        aspect = width / height
        hap, vap = self.h_aperture, self.v_aperture
        if hap / vap > aspect:
            vap = hap / aspect
        else:
            hap = vap * aspect
        sx = (px / width - 0.5) * hap + self.h_offset
        sy = (0.5 - py / height) * vap + self.v_offset
        n = px.shape[0]
        m = self.world_from_camera
        if self.projection == "orthographic":
            o_cam = np.stack([sx * 0.1, sy * 0.1, np.zeros(n)], axis=1)
            d_cam = np.broadcast_to(np.array([0.0, 0.0, -1.0]), (n, 3))
        else:
            o_cam = np.zeros((n, 3))
            d_cam = np.stack([sx, sy, np.full(n, -self.focal_length)], axis=1)
        o = _transform_points(m, o_cam)
        d = normalize(d_cam @ m[:3, :3].T)
        return o, d


class Hit:
    """Structure of arrays describing ray hits (``valid`` marks real hits)."""

    __slots__ = ("valid", "t", "p", "ng", "ns", "st", "mat", "tri", "bary", "sphere")

    def __init__(self, n: int) -> None:
        self.valid = np.zeros(n, bool)
        self.t = np.full(n, np.inf)
        self.p = np.zeros((n, 3))
        self.ng = np.zeros((n, 3))
        self.ns = np.zeros((n, 3))
        self.st = np.zeros((n, 2))
        self.mat = np.zeros(n, np.int64)
        self.tri = np.full(n, -1, np.int64)
        self.bary = np.zeros((n, 2))
        self.sphere = np.full(n, -1, np.int64)

    def take(self, mask: np.ndarray) -> "Hit":
        """Rows selected by ``mask`` (bool or index array)."""
        out = Hit.__new__(Hit)
        for name in Hit.__slots__:
            setattr(out, name, getattr(self, name)[mask])
        return out


class _GeometryBuilder:
    """Accumulates triangle geometry of all prims before the Embree build."""

    def __init__(self) -> None:
        self.vertex_p: list[np.ndarray] = []
        self.vertex_n: list[np.ndarray] = []
        self.vertex_st: list[np.ndarray] = []
        self.tri_v: list[np.ndarray] = []
        self.tri_ns: list[np.ndarray] = []
        self.tri_st: list[np.ndarray] = []
        self.tri_mat: list[np.ndarray] = []
        self.prim_vertex_slice: dict[str, tuple[int, int]] = {}
        self.prim_tri_slice: dict[str, tuple[int, int]] = {}
        self.prim_kind: dict[str, str] = {}
        self.n_vertices = 0
        self.n_tris = 0

    def add(self, path: str, kind: str, points: np.ndarray, tris: np.ndarray,
            vertex_normals: np.ndarray, vertex_st: np.ndarray, corner_ns: np.ndarray,
            corner_st: np.ndarray, tri_mat: np.ndarray) -> None:
        v0, t0 = self.n_vertices, self.n_tris
        self.vertex_p.append(points)
        self.vertex_n.append(vertex_normals)
        self.vertex_st.append(vertex_st)
        self.tri_v.append(tris + v0)
        self.tri_ns.append(corner_ns)
        self.tri_st.append(corner_st)
        self.tri_mat.append(tri_mat)
        self.n_vertices += points.shape[0]
        self.n_tris += tris.shape[0]
        self.prim_vertex_slice[path] = (v0, self.n_vertices)
        self.prim_tri_slice[path] = (t0, self.n_tris)
        self.prim_kind[path] = kind


@dataclass(frozen=True)
class _MeshTriangles:
    """Fan triangulation of a UsdGeomMesh (local frame)."""

    points: np.ndarray  #: (P, 3) float64 mesh points
    n_faces: int  #: authored faces
    n_fv: int  #: face-vertices (length of faceVertexIndices)
    face: np.ndarray  #: (T,) authored face of each triangle
    fv: np.ndarray  #: (T, 3) face-vertex index of each corner
    pidx: np.ndarray  #: (T, 3) point index of each corner


def _corner_values(values: np.ndarray, interp: str, fv: np.ndarray, pidx: np.ndarray,
                   face: np.ndarray, n_points: int, n_faces: int, n_fv: int) -> np.ndarray | None:
    """Per-triangle-corner ``(T, 3, C)`` values of a primvar, or None on size mismatch."""
    if values.ndim == 1:
        values = values[:, None]
    if interp == "constant":
        if values.shape[0] < 1:
            return None
        return np.broadcast_to(values[0], fv.shape + values.shape[1:]).copy()
    if interp == "uniform":
        if values.shape[0] != n_faces:
            return None
        return np.repeat(values[face][:, None, :], 3, axis=1)
    if interp in ("vertex", "varying"):
        if values.shape[0] < n_points:
            return None
        return values[pidx]
    if interp == "faceVarying":
        if values.shape[0] != n_fv:
            return None
        return values[fv]
    return None


def _triangle_normals(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit geometric normals (right-handed winding) and areas of ``(T, 3, 3)`` triangles."""
    c = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    a = np.linalg.norm(c, axis=1)
    return c / np.where(a > 0, a, 1.0)[:, None], 0.5 * a


def _vertex_normals(points: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Area-weighted per-point normals."""
    c = np.cross(points[tris[:, 1]] - points[tris[:, 0]], points[tris[:, 2]] - points[tris[:, 0]])
    acc = np.zeros_like(points)
    for k in range(3):
        np.add.at(acc, tris[:, k], c)
    return normalize(acc)


def light_scale(prim, time) -> tuple[np.ndarray, bool]:
    """``(intensity * 2^exposure * color * blackbody, normalize)`` of a UsdLux light.

    The blackbody colour is ``UsdLux.BlackbodyTemperatureAsRgb`` (the UsdLux
    reference implementation, normalised to luminance 1).
    """
    from pxr import UsdLux

    api = UsdLux.LightAPI(prim)

    def get(attr, default):
        v = attr.Get(time) if attr else None
        return default if v is None else v

    intensity = float(get(api.GetIntensityAttr(), 1.0))
    exposure = float(get(api.GetExposureAttr(), 0.0))
    color = np.array(get(api.GetColorAttr(), (1.0, 1.0, 1.0)), dtype=np.float64)
    scale = intensity * 2.0 ** exposure * color
    if bool(get(api.GetEnableColorTemperatureAttr(), False)):
        temp = float(get(api.GetColorTemperatureAttr(), 6500.0))
        scale = scale * np.array(UsdLux.BlackbodyTemperatureAsRgb(temp), dtype=np.float64)
    return scale, bool(get(api.GetNormalizeAttr(), False))


def light_texture(prim, attr, time, note) -> np.ndarray | None:
    """RGB float image of a light's ``inputs:texture:file`` at ``time`` (held sample).

    A missing file logs a warning naming the path, is reported through
    ``note`` and returns ``None``.
    """
    if not attr:
        return None
    resolved, display = asset_path(attr, time)
    if resolved is None:
        if display:
            _LOG.warning("texture file not found: %s (light %s)", display, prim.GetPath())
            note(str(prim.GetPath()), f"missing texture file {display}; rendered without texture")
        return None
    loaded = load_image(resolved, "auto")
    if loaded is None:
        note(str(prim.GetPath()), f"unreadable texture file {resolved}")
        return None
    return rgb_of(loaded[0])


def dome_world_from_texture(prim, world_from_light: np.ndarray, up_axis: str) -> np.ndarray:
    """Rotation from a dome's lat-long texture frame to world.

    DomeLight: the light's xform.  DomeLight_1: xform times the pole-axis
    rotation (``Z``, or ``scene`` on a Z-up stage, rotates the +Y texture pole
    to +Z, as UsdImaging does with ``GfRotation((1, 0, 0), 90)``).
    """
    from pxr import UsdLux

    rot = np.asarray(world_from_light, dtype=np.float64)[:3, :3].copy()
    if prim.IsA(UsdLux.DomeLight_1):
        pole = UsdLux.DomeLight_1(prim).GetPoleAxisAttr().Get() or "scene"
        if pole == "Z" or (pole == "scene" and up_axis == "Z"):
            rot = rot @ POLE_Z_FROM_Y
    return rot


def read_dome(prim, time, world_from_light: np.ndarray, up_axis: str, note) -> DomeLight:
    """Build a :class:`DomeLight` (with its ``usdibl:sh:*`` data) at ``time``."""
    from pxr import UsdLux

    path = str(prim.GetPath())
    dome = UsdLux.DomeLight_1(prim) if prim.IsA(UsdLux.DomeLight_1) else UsdLux.DomeLight(prim)
    scale, _ = light_scale(prim, time)
    world_from_texture = dome_world_from_texture(prim, world_from_light, up_axis)
    fmt = dome.GetTextureFormatAttr().Get(time) or "automatic"
    image = light_texture(prim, dome.GetTextureFileAttr(), time, note)
    if image is not None and fmt not in ("automatic", "latlong"):
        note(path, f"texture format '{fmt}' is not supported; read as latlong")
    light = DomeLight(path, scale, world_from_texture, image)
    sh_attr = prim.GetAttribute("usdibl:sh:coefficients")
    if sh_attr and sh_attr.HasValue():
        coeffs = sh_attr.Get(time)
        if coeffs is not None and len(coeffs) > 0:
            light.sh_coefficients = np.asarray(coeffs, dtype=np.float64).reshape(-1, 3)
            order_attr = prim.GetAttribute("usdibl:sh:order")
            order = order_attr.Get(time) if order_attr and order_attr.HasValue() else None
            light.sh_order = int(order) if order is not None else int(
                round(math.sqrt(light.sh_coefficients.shape[0]))) - 1
    return light


class Scene:
    """Everything needed to render one stage at one time code.

    Attributes
    ----------
    cameras : dict[str, Camera]
        By prim path, in traversal order.
    lights : list[Light]
        Sampled/visible lights (area, dome, distant, point).
    domes : list[DomeLight]
        The dome lights (also in ``lights``), with ``sh_coefficients`` when
        the prim carries ``usdibl:sh:coefficients``.
    materials : list[Material]
        Index 0 is the default grey 0.18 Lambert.
    skipped : list[str]
        ``"<prim path>: <why>"`` for everything that could not be rendered
        faithfully.
    """

    def __init__(self, stage_path: str, time: float | None = None) -> None:
        from pxr import Usd, UsdGeom

        self.stage_path = os.path.abspath(stage_path)
        if not os.path.exists(self.stage_path):
            raise RenderError(f"stage file not found: {stage_path}")
        try:
            stage = Usd.Stage.Open(self.stage_path)
        except Exception as exc:  # Tf.ErrorException on parse errors
            raise RenderError(f"cannot open stage {stage_path}: {exc}") from exc
        if stage is None:
            raise RenderError(f"cannot open stage {stage_path}")
        self.time = resolve_time(stage, time)
        self.up_axis = str(UsdGeom.GetStageUpAxis(stage))
        self.cameras: dict[str, Camera] = {}
        self.lights: list[Light] = []
        self.domes: list[DomeLight] = []
        self.materials: list[Material] = [default_material()]
        self.skipped: list[str] = []
        self._material_index: dict[tuple, int] = {}
        self._xf = UsdGeom.XformCache(self.time)
        self._geo = _GeometryBuilder()
        self._spheres: list[tuple[str, np.ndarray, float, int]] = []
        self._portals: dict[str, Portal] = {}
        self._dome_portals: list[tuple[DomeLight, list[str]]] = []
        self._traverse(stage)
        self._apply_portals()
        self._finalize()

    # ------------------------------------------------------------------ notes
    def note(self, path: str, why: str) -> None:
        """Record a prim that could not be rendered (faithfully)."""
        msg = f"{path}: {why}"
        if msg not in self.skipped:
            self.skipped.append(msg)
            _LOG.info("skipped %s", msg)

    # -------------------------------------------------------------- traversal
    def _traverse(self, stage) -> None:
        from pxr import Usd, UsdGeom, UsdLux

        t = self.time
        rng = iter(Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies()))
        for prim in rng:
            path = str(prim.GetPath())
            tname = str(prim.GetTypeName())
            if tname and prim.GetPrimTypeInfo().GetSchemaType().isUnknown:
                self.note(path, f"unknown prim type '{tname}'")
                continue
            imageable = UsdGeom.Imageable(prim)
            if imageable:
                vis = imageable.GetVisibilityAttr().Get(t)
                if vis == UsdGeom.Tokens.invisible:
                    rng.PruneChildren()
                    continue
            if prim.IsA(UsdGeom.Camera):
                self.cameras[path] = self._camera(prim)
                continue
            is_light = prim.HasAPI(UsdLux.LightAPI)
            is_gprim = prim.IsA(UsdGeom.Gprim)
            if not (is_light or is_gprim or prim.IsA(UsdGeom.PointInstancer)):
                continue
            if imageable and imageable.ComputePurpose() not in (UsdGeom.Tokens.default_,
                                                                UsdGeom.Tokens.render):
                continue
            if prim.IsA(UsdGeom.PointInstancer):
                self.note(path, "PointInstancer is not supported")
                rng.PruneChildren()
                continue
            try:
                if is_gprim:
                    self._gprim(prim, tname)
                elif is_light:
                    self._light(prim, tname)
            except RenderError:
                raise
            except Exception as exc:  # keep rendering what we can
                _LOG.warning("cannot load %s: %s", path, exc)
                self.note(path, f"failed to load ({exc})")

    def _camera(self, prim) -> Camera:
        from pxr import UsdGeom

        cam = UsdGeom.Camera(prim)
        t = self.time

        def get(attr, default):
            v = attr.Get(t)
            return default if v is None else float(v)

        return Camera(
            path=str(prim.GetPath()),
            world_from_camera=_matrix(self._xf.GetLocalToWorldTransform(prim)),
            projection=str(cam.GetProjectionAttr().Get(t) or "perspective"),
            focal_length=get(cam.GetFocalLengthAttr(), 50.0),
            h_aperture=get(cam.GetHorizontalApertureAttr(), 20.955),
            v_aperture=get(cam.GetVerticalApertureAttr(), 15.2908),
            h_offset=get(cam.GetHorizontalApertureOffsetAttr(), 0.0),
            v_offset=get(cam.GetVerticalApertureOffsetAttr(), 0.0),
        )

    # -------------------------------------------------------------- materials
    def _material_for(self, prim, emission_scale: np.ndarray | None = None,
                      emission_override: np.ndarray | None = None) -> int:
        from pxr import UsdShade

        mat, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial(UsdShade.Tokens.full)
        key = (str(mat.GetPath()) if mat else None,
               None if emission_scale is None else tuple(emission_scale),
               None if emission_override is None else tuple(emission_override))
        if key in self._material_index:
            return self._material_index[key]
        if mat:
            m = material_from_usd(mat, self.time, self.note)
        else:
            m = default_material()
        if emission_scale is not None or emission_override is not None:
            from dataclasses import replace
            m = replace(m, emission_scale=np.ones(3) if emission_scale is None else emission_scale,
                        emission_override=emission_override)
        self.materials.append(m)
        self._material_index[key] = len(self.materials) - 1
        return len(self.materials) - 1

    def _mesh_light_emission(self, prim) -> tuple[np.ndarray | None, np.ndarray | None, bool]:
        """(emission_scale, emission_override, normalize) of a MeshLightAPI mesh."""
        from pxr import UsdLux

        scale, normalize_power = self._light_scale(prim)
        mode = UsdLux.LightAPI(prim).GetMaterialSyncModeAttr().Get() or "materialGlowTintsLight"
        if mode == "independent":
            return None, scale, normalize_power
        if mode == "noMaterialResponse":
            return None, scale, normalize_power
        return scale, None, normalize_power

    # ------------------------------------------------------------------ gprims
    def _gprim(self, prim, tname: str) -> None:
        from pxr import UsdGeom, UsdLux

        path = str(prim.GetPath())
        world = _matrix(self._xf.GetLocalToWorldTransform(prim))
        if tname == "Mesh":
            self._mesh(prim, world)
        elif tname == "Sphere":
            if prim.HasAPI(UsdLux.LightAPI):
                self.note(path, "LightAPI on a Sphere gprim is ignored")
            r = UsdGeom.Sphere(prim).GetRadiusAttr().Get(self.time)
            self._spheres.append((path, world, float(1.0 if r is None else r),
                                  self._material_for(prim)))
        elif tname == "Cube":
            s = UsdGeom.Cube(prim).GetSizeAttr().Get(self.time)
            self._cube(prim, world, float(2.0 if s is None else s))
        elif tname == "Plane":
            pl = UsdGeom.Plane(prim)
            w = pl.GetWidthAttr().Get(self.time)
            ln = pl.GetLengthAttr().Get(self.time)
            axis = pl.GetAxisAttr().Get(self.time) or "Z"
            self._plane(prim, world, float(2.0 if w is None else w),
                        float(2.0 if ln is None else ln), str(axis))
        else:
            self.note(path, f"unsupported gprim type '{tname}'")

    def _face_materials(self, prim, n_faces: int, base: int) -> np.ndarray:
        from pxr import UsdGeom, UsdShade

        face_mat = np.full(n_faces, base, np.int64)
        subsets = UsdShade.MaterialBindingAPI(prim).GetMaterialBindSubsets()
        for sub in subsets:
            idx = np.asarray(sub.GetIndicesAttr().Get(self.time) or [], dtype=np.int64)
            if sub.GetElementTypeAttr().Get() != UsdGeom.Tokens.face:
                continue
            idx = idx[(idx >= 0) & (idx < n_faces)]
            face_mat[idx] = self._material_for(sub.GetPrim())
        return face_mat

    def _mesh(self, prim, world: np.ndarray) -> None:
        """Add a UsdGeomMesh: fan triangulation, shading normals, materials and st.

        Meshes without points or faces, with inconsistent topology or with no triangle are
        noted in :attr:`skipped` and left out.
        """
        from pxr import UsdGeom

        path = str(prim.GetPath())
        mesh = UsdGeom.Mesh(prim)
        topo = self._mesh_triangles(mesh, path)
        if topo is None:
            return
        world_pts = _transform_points(world, topo.points)
        tris_world = world_pts[topo.pidx]
        # shading normals (world frame)
        corner_ns, vertex_n = self._mesh_normals(mesh, path, topo, world, world_pts, tris_world)
        # materials: the mesh's own (emissive for MeshLightAPI), GeomSubsets per face
        base_mat = self._mesh_material(prim, tris_world)
        face_mat = self._face_materials(prim, topo.n_faces, base_mat)
        tri_mat = face_mat[topo.face]
        # texture coordinates of the material's uv set
        corner_st, vertex_st = self._mesh_st(mesh, path, topo, base_mat, tri_mat)
        self._geo.add(path, "Mesh", world_pts, topo.pidx, vertex_n, vertex_st, corner_ns,
                      corner_st, tri_mat)

    def _mesh_triangles(self, mesh, path: str) -> _MeshTriangles | None:
        """Fan-triangulate the mesh's faces (holes and faces under 3 vertices skipped, winding
        flipped for leftHanded), or None (noted) when it has nothing to render."""
        t = self.time
        pts = mesh.GetPointsAttr().Get(t)
        counts = mesh.GetFaceVertexCountsAttr().Get(t)
        indices = mesh.GetFaceVertexIndicesAttr().Get(t)
        if not pts or not counts or not indices:
            self.note(path, "mesh has no points or faces")
            return None
        pts = np.asarray(pts, dtype=np.float64)
        counts = np.asarray(counts, dtype=np.int64)
        indices = np.asarray(indices, dtype=np.int64)
        if counts.sum() != indices.size or indices.max() >= pts.shape[0] or indices.min() < 0:
            self.note(path, "inconsistent faceVertexCounts / faceVertexIndices")
            return None
        n_faces = counts.size
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        keep = counts >= 3
        holes = mesh.GetHoleIndicesAttr().Get(t)
        if holes:
            h = np.asarray(holes, dtype=np.int64)
            keep[h[(h >= 0) & (h < n_faces)]] = False
        ntri = np.where(keep, counts - 2, 0)
        face = np.repeat(np.arange(n_faces), ntri)
        if face.size == 0:
            self.note(path, "mesh has no triangles")
            return None
        first = np.concatenate([[0], np.cumsum(ntri)[:-1]])
        k = np.arange(face.size) - first[face] + 1
        fv = np.stack([starts[face], starts[face] + k, starts[face] + k + 1], axis=1)
        if (mesh.GetOrientationAttr().Get(t) or "rightHanded") == "leftHanded":
            fv = fv[:, [0, 2, 1]]
        return _MeshTriangles(pts, n_faces, indices.size, face, fv, indices[fv])

    def _mesh_normals(self, mesh, path: str, topo: _MeshTriangles, world: np.ndarray,
                      world_pts: np.ndarray, tris_world: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
        """World-frame ``(corner normals (T, 3, 3), vertex normals (P, 3))``.

        Authored normals (``primvars:normals`` first, else ``normals``) when their size fits
        their interpolation; otherwise flat normals (subdivisionScheme "none") or area-weighted
        smooth ones (which approximate the limit surface of the cage).
        """
        from pxr import UsdGeom

        t = self.time
        n_points = topo.points.shape[0]
        normal_xf = np.linalg.inv(world[:3, :3]).T
        corner_ns = None
        vertex_n = None
        npv = UsdGeom.PrimvarsAPI(mesh.GetPrim()).GetPrimvar("normals")
        if npv and npv.HasAuthoredValue():
            nvals, ninterp = npv.ComputeFlattened(t), npv.GetInterpolation()
        else:
            nvals, ninterp = mesh.GetNormalsAttr().Get(t), mesh.GetNormalsInterpolation()
        if nvals is not None and len(nvals) > 0:
            nv = normalize(np.asarray(nvals, dtype=np.float64) @ normal_xf.T)
            corner_ns = _corner_values(nv, str(ninterp), topo.fv, topo.pidx, topo.face, n_points,
                                       topo.n_faces, topo.n_fv)
            if corner_ns is None:
                self.note(path, f"normals size does not match interpolation '{ninterp}'")
            elif str(ninterp) in ("vertex", "varying"):
                vertex_n = nv[:n_points]
        ng, _ = _triangle_normals(tris_world)
        if vertex_n is None:
            vertex_n = _vertex_normals(world_pts, topo.pidx)
            if corner_ns is not None:  # faceVarying/uniform authored normals: average per point
                acc = np.zeros_like(world_pts)
                for c in range(3):
                    np.add.at(acc, topo.pidx[:, c], corner_ns[:, c])
                vertex_n = np.where(np.linalg.norm(acc, axis=1, keepdims=True) > 0,
                                    normalize(acc), vertex_n)
        if corner_ns is None:
            scheme = mesh.GetSubdivisionSchemeAttr().Get() or "catmullClark"
            if scheme == "none":
                corner_ns = np.repeat(ng[:, None, :], 3, axis=1)
            else:  # smooth normals approximate the limit surface of the cage
                corner_ns = vertex_n[topo.pidx]
        return corner_ns, vertex_n

    def _mesh_material(self, prim, tris_world: np.ndarray) -> int:
        """Index of the mesh's bound material; a MeshLightAPI mesh emits its light's radiance
        (divided by its world area when the light normalizes)."""
        from pxr import UsdLux

        if not prim.HasAPI(UsdLux.MeshLightAPI):
            return self._material_for(prim)
        scale, override, normalize_power = self._mesh_light_emission(prim)
        if normalize_power:
            _, areas = _triangle_normals(tris_world)
            area = float(areas.sum())
            if area > 0:
                scale = None if scale is None else scale / area
                override = None if override is None else override / area
        return self._material_for(prim, scale, override)

    def _mesh_st(self, mesh, path: str, topo: _MeshTriangles, base_mat: int,
                 tri_mat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(corner st (T, 3, 2), vertex st (P, 2))`` of the base material's uv set (zeros,
        noted when a textured material needs it, if the mesh lacks it); vertex st is the mean
        of the corners at each point."""
        from pxr import UsdGeom

        n_points = topo.points.shape[0]
        uv_set = self.materials[base_mat].uv_set
        corner_st = np.zeros((topo.face.size, 3, 2))
        vertex_st = np.zeros((n_points, 2))
        stpv = UsdGeom.PrimvarsAPI(mesh.GetPrim()).GetPrimvar(uv_set)
        if stpv and stpv.HasValue():
            sv = np.asarray(stpv.ComputeFlattened(self.time), dtype=np.float64).reshape(-1, 2)
            cs = _corner_values(sv, str(stpv.GetInterpolation()), topo.fv, topo.pidx, topo.face,
                                n_points, topo.n_faces, topo.n_fv)
            if cs is None:
                self.note(path, f"primvar '{uv_set}' size does not match its interpolation")
            else:
                corner_st = cs
                acc = np.zeros((n_points, 2))
                cnt = np.zeros(n_points)
                for c in range(3):
                    np.add.at(acc, topo.pidx[:, c], cs[:, c])
                    np.add.at(cnt, topo.pidx[:, c], 1.0)
                vertex_st = acc / np.maximum(cnt, 1.0)[:, None]
        elif any(self._material_uses_texture(m) for m in np.unique(tri_mat)):
            self.note(path, f"material reads primvar '{uv_set}' which the mesh lacks")
        return corner_st, vertex_st

    def _material_uses_texture(self, index: int) -> bool:
        from .materials import TextureInput
        m = self.materials[int(index)]
        return any(isinstance(x, TextureInput) for x in (m.diffuse, m.emissive, m.roughness,
                                                         m.metallic, m.specular))

    def _add_flat(self, prim, kind: str, world: np.ndarray, quads: list[np.ndarray],
                  quad_st: np.ndarray) -> None:
        """Add flat quads (each (4, 3) local corners, CCW seen from outside)."""
        path = str(prim.GetPath())
        pts = np.concatenate(quads, axis=0)
        world_pts = _transform_points(world, pts)
        nq = len(quads)
        base = np.arange(nq)[:, None] * 4
        tris = np.concatenate([base + np.array([0, 1, 2]), base + np.array([0, 2, 3])], axis=0)
        ng, _ = _triangle_normals(world_pts[tris])
        corner_ns = np.repeat(ng[:, None, :], 3, axis=1)
        vertex_n = np.zeros_like(world_pts)
        vertex_n[tris[:, 0]] = ng
        vertex_n[tris[:, 1]] = ng
        vertex_n[tris[:, 2]] = ng
        vst = np.tile(quad_st, (nq, 1))
        mat = self._material_for(prim)
        self._geo.add(path, kind, world_pts, tris, vertex_n, vst, corner_ns, vst[tris],
                      np.full(tris.shape[0], mat, np.int64))

    def _cube(self, prim, world: np.ndarray, size: float) -> None:
        h = 0.5 * size
        quads = []
        for axis in range(3):
            for sign in (1.0, -1.0):
                n = np.zeros(3)
                n[axis] = sign
                u = np.zeros(3)
                u[(axis + 1) % 3] = 1.0
                v = np.cross(n, u)
                c = n * h
                quads.append(np.array([c - h * u - h * v, c + h * u - h * v,
                                       c + h * u + h * v, c - h * u + h * v]))
        st = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
        self._add_flat(prim, "Cube", world, quads, st)

    def _plane(self, prim, world: np.ndarray, width: float, length: float, axis: str) -> None:
        # UsdGeomPlane: width along X (Z when axis is X), length along Y (Z when axis is Y)
        e = np.eye(3)
        normal_axis, width_axis, length_axis = {"X": (0, 2, 1), "Y": (1, 0, 2)}.get(axis,
                                                                               (2, 0, 1))
        n, u, v = e[normal_axis], e[width_axis] * width, e[length_axis] * length
        if np.cross(u, v) @ n < 0:
            u, v = v, u
        q = np.array([-0.5 * u - 0.5 * v, 0.5 * u - 0.5 * v, 0.5 * u + 0.5 * v,
                      -0.5 * u + 0.5 * v])
        st = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
        self._add_flat(prim, "Plane", world, [q], st)

    # ------------------------------------------------------------------ lights
    def _light_scale(self, prim) -> tuple[np.ndarray, bool]:
        return light_scale(prim, self.time)

    def _light(self, prim, tname: str) -> None:
        from pxr import UsdLux

        path = str(prim.GetPath())
        t = self.time
        world = _matrix(self._xf.GetLocalToWorldTransform(prim))
        if prim.HasAPI(UsdLux.ShapingAPI):
            self.note(path, "ShapingAPI (cone / focus / IES) is ignored")
        if tname == "PortalLight":
            pl = UsdLux.PortalLight(prim)
            w, h = pl.GetWidthAttr().Get(t), pl.GetHeightAttr().Get(t)
            self._portals[path] = Portal(path, world, float(1.0 if w is None else w), float(1.0 if h is None else h))
            return
        if tname not in ("DomeLight", "DomeLight_1", "RectLight", "DiskLight", "SphereLight",
                         "DistantLight"):
            self.note(path, f"unsupported light type '{tname or 'LightAPI'}'")
            return
        scale, normalize_power = self._light_scale(prim)
        if tname in ("DomeLight", "DomeLight_1"):
            self._dome(prim, tname, world, scale)
        elif tname == "RectLight":
            rl = UsdLux.RectLight(prim)
            w = rl.GetWidthAttr().Get(t)
            h = rl.GetHeightAttr().Get(t)
            image = self._light_texture(prim, rl.GetTextureFileAttr())
            self.lights.append(RectLight(path, scale, world, float(1.0 if w is None else w),
                                         float(1.0 if h is None else h), normalize_power, image))
        elif tname == "DiskLight":
            r = UsdLux.DiskLight(prim).GetRadiusAttr().Get(t)
            self.lights.append(DiskLight(path, scale, world, float(0.5 if r is None else r),
                                         normalize_power))
        elif tname == "SphereLight":
            sl = UsdLux.SphereLight(prim)
            r = sl.GetRadiusAttr().Get(t)
            r = float(0.5 if r is None else r)
            if bool(sl.GetTreatAsPointAttr().Get(t)):
                sphere = SphereLight(path, scale, world, r, normalize_power)
                intensity = sphere.radiance_scale * math.pi * sphere.radius ** 2
                self.lights.append(PointLight(path, world[:3, 3], intensity))
            else:
                self.lights.append(SphereLight(path, scale, world, r, normalize_power))
        elif tname == "DistantLight":
            a = UsdLux.DistantLight(prim).GetAngleAttr().Get(t)
            self.lights.append(DistantLight(path, scale, world, float(0.53 if a is None else a),
                                            normalize_power))

    def _light_texture(self, prim, attr) -> np.ndarray | None:
        return light_texture(prim, attr, self.time, self.note)

    def _dome(self, prim, tname: str, world: np.ndarray, scale: np.ndarray) -> None:
        from pxr import UsdLux

        light = read_dome(prim, self.time, world, self.up_axis, self.note)
        self.lights.append(light)
        self.domes.append(light)
        rel = UsdLux.DomeLight_1(prim).GetPortalsRel() if prim.IsA(UsdLux.DomeLight_1) else \
            UsdLux.DomeLight(prim).GetPortalsRel()
        targets = [str(t) for t in rel.GetTargets()] if rel else []
        if targets:
            self._dome_portals.append((light, targets))

    def _apply_portals(self) -> None:
        """Replace each dome that names portals by a :class:`PortalDome` (path tracing; PRT
        keeps the plain dome's SH, which has no notion of openings: noted)."""
        used: set[str] = set()
        for dome, targets in self._dome_portals:
            found = [self._portals[t] for t in targets if t in self._portals]
            for t in targets:
                if t not in self._portals:
                    self.note(dome.path, f"portal {t} is not a PortalLight of this stage (ignored)")
            if not found:
                continue
            used.update(p.path for p in found)
            self.lights[self.lights.index(dome)] = PortalDome(dome, found)
            if dome.sh_coefficients is not None:
                self.note(dome.path, "PRT shading uses the whole dome's SH; its portals apply to path tracing only")
        for path in self._portals:
            if path not in used:
                self.note(path, "PortalLight that no DomeLight's portals relationship names (ignored)")

    # ---------------------------------------------------------------- finalize
    def _finalize(self) -> None:
        from embreex import rtcore as rtc
        from embreex import rtcore_scene as rtcs
        from embreex.mesh_construction import TriangleMesh

        g = self._geo
        if g.n_tris:
            self.vertex_p = np.concatenate(g.vertex_p)
            self.vertex_n = np.concatenate(g.vertex_n)
            self.vertex_st = np.concatenate(g.vertex_st)
            self.tri_v = np.concatenate(g.tri_v)
            self.tri_ns = np.concatenate(g.tri_ns)
            self.tri_st = np.concatenate(g.tri_st)
            self.tri_mat = np.concatenate(g.tri_mat)
        else:
            self.vertex_p = np.zeros((0, 3))
            self.vertex_n = np.zeros((0, 3))
            self.vertex_st = np.zeros((0, 2))
            self.tri_v = np.zeros((0, 3), np.int64)
            self.tri_ns = np.zeros((0, 3, 3))
            self.tri_st = np.zeros((0, 3, 2))
            self.tri_mat = np.zeros(0, np.int64)
        self.prim_vertex_slice = g.prim_vertex_slice
        self.prim_tri_slice = g.prim_tri_slice
        self.prim_kind = g.prim_kind
        self.tri_p = self.vertex_p[self.tri_v]
        self.tri_ng, self.tri_area = _triangle_normals(self.tri_p)
        # vertex -> material (first incident triangle) for PRT albedo
        self.vertex_mat = np.zeros(self.vertex_p.shape[0], np.int64)
        for c in (2, 1, 0):
            self.vertex_mat[self.tri_v[:, c]] = self.tri_mat
        # spheres
        self.sphere_paths = [s[0] for s in self._spheres]
        self.sphere_world = np.array([s[1] for s in self._spheres]).reshape(-1, 4, 4)
        self.sphere_obj = np.array([np.linalg.inv(s[1]) for s in self._spheres]).reshape(-1, 4, 4)
        self.sphere_radius = np.array([s[2] for s in self._spheres], dtype=np.float64)
        self.sphere_mat = np.array([s[3] for s in self._spheres], dtype=np.int64)
        # scale for ray offsets
        pts = [self.vertex_p] + [s[1][:3, 3][None] for s in self._spheres]
        allp = np.concatenate(pts) if any(p.size for p in pts) else np.zeros((1, 3))
        ext = np.ptp(allp, axis=0) if allp.shape[0] > 1 else np.zeros(3)
        rmax = float(np.max(self.sphere_radius * np.array(
            [np.max(np.linalg.norm(w[:3, :3], axis=0)) for w in self.sphere_world]))) \
            if self._spheres else 0.0
        self.extent = float(max(np.linalg.norm(ext), 2.0 * rmax, 1e-3))
        self.eps = 1e-4 * self.extent
        self._device = rtc.EmbreeDevice()
        self._embree = None
        if g.n_tris:
            self._embree = rtcs.EmbreeScene(self._device)
            TriangleMesh(self._embree, self.tri_p.astype(np.float32))
        self.emissive_materials = np.array([m.emits for m in self.materials])
        del self._geo, self._xf

    # ----------------------------------------------------------------- queries
    def camera(self, path: str | None) -> Camera:
        """The camera at ``path`` (or the first camera, or with none in the stage the
        :meth:`default_camera`); raises :class:`RenderError` for a path that is not a camera."""
        if path == DEFAULT_CAMERA or (path is None and not self.cameras):
            return self.default_camera()
        if path is None:
            return next(iter(self.cameras.values()))
        if path not in self.cameras:
            raise RenderError(f"camera prim not found (or not a UsdGeomCamera): {path} "
                              f"in {self.stage_path}")
        return self.cameras[path]

    def bounds(self) -> tuple[np.ndarray, np.ndarray] | None:
        """World bounds ``(lo, hi)`` of the geometry, the spheres and the area lights' centres
        (None for a stage of infinite lights only)."""
        pts = [self.vertex_p]
        if len(self.sphere_radius):
            r = (self.sphere_radius * np.max(np.linalg.norm(self.sphere_world[:, :3, :3], axis=1), axis=1))[:, None]
            pts += [self.sphere_world[:, :3, 3] - r, self.sphere_world[:, :3, 3] + r]
        pts += [np.asarray(lt.center, float)[None] for lt in self.lights if getattr(lt, "center", None) is not None]
        allp = np.concatenate([p.reshape(-1, 3) for p in pts])
        return None if allp.shape[0] == 0 else (allp.min(axis=0), allp.max(axis=0))

    def default_camera(self) -> Camera:
        """The view ``render`` uses when the stage has no camera (logged as a warning).

        A stage with geometry or area lights: a perspective camera outside their bounds, seen
        from the front, above and to the right along :data:`DEFAULT_VIEW_DIRECTION` (in the
        stage's up axis), framing the bounding sphere with :data:`DEFAULT_FRAMING_MARGIN`. A
        stage of domes and distant lights only: a wide camera at the origin, looking along the
        horizon (-Z on a Y-up stage, +Y on a Z-up one), the view a probe had.
        """
        up = np.array([0.0, 0.0, 1.0]) if self.up_axis == "Z" else np.array([0.0, 1.0, 0.0])
        b = self.bounds()
        if b is None:
            fwd = np.array([0.0, 1.0, 0.0]) if self.up_axis == "Z" else np.array([0.0, 0.0, -1.0])
            eye, focal, what = np.zeros(3), DEFAULT_DOME_FOCAL_MM, "from the origin along the horizon (no geometry)"
        else:
            centre, radius = 0.5 * (b[0] + b[1]), max(0.5 * float(np.linalg.norm(b[1] - b[0])), 1e-3)
            v = DEFAULT_VIEW_DIRECTION if self.up_axis != "Z" else DEFAULT_VIEW_DIRECTION[[0, 2, 1]] * [1, -1, 1]
            v = v / np.linalg.norm(v)
            half = math.atan(0.5 * DEFAULT_APERTURE_MM / DEFAULT_FOCAL_MM)
            eye = centre + v * radius * DEFAULT_FRAMING_MARGIN / math.sin(half)
            fwd, focal = -v, DEFAULT_FOCAL_MM
            what = f"framing the bounds {np.round(b[0], 3).tolist()} .. {np.round(b[1], 3).tolist()} from outside"
        z = -fwd / np.linalg.norm(fwd)
        x = np.cross(up, z)
        x = x / np.linalg.norm(x)
        m = np.eye(4)
        m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, np.cross(z, x), z, eye
        _LOG.warning("no UsdGeomCamera in %s: rendering from a default view at %s, %s", self.stage_path,
                     np.round(eye, 3).tolist(), what)
        return Camera(path=DEFAULT_CAMERA, world_from_camera=m, projection="perspective", focal_length=focal,
                      h_aperture=DEFAULT_APERTURE_MM, v_aperture=DEFAULT_APERTURE_MM, h_offset=0.0, v_offset=0.0)

    def _sphere_t(self, o: np.ndarray, d: np.ndarray, k: int) -> np.ndarray:
        """Nearest positive ray parameter to analytic sphere ``k`` (inf on miss)."""
        a_m = self.sphere_obj[k]
        oo = o @ a_m[:3, :3].T + a_m[:3, 3]
        dd = d @ a_m[:3, :3].T
        r = self.sphere_radius[k]
        a = np.einsum("ij,ij->i", dd, dd)
        b = 2.0 * np.einsum("ij,ij->i", oo, dd)
        c = np.einsum("ij,ij->i", oo, oo) - r * r
        disc = b * b - 4.0 * a * c
        hit = disc >= 0.0
        sq = np.sqrt(np.where(hit, disc, 0.0))
        q = -0.5 * (b + np.where(b >= 0.0, sq, -sq))
        safe_q = np.where(q != 0.0, q, 1e-300)
        t0 = q / np.where(a > 0, a, 1.0)
        t1 = c / safe_q
        lo = np.minimum(t0, t1)
        hi = np.maximum(t0, t1)
        tmin = 1e-9 * self.extent
        t = np.where(lo > tmin, lo, np.where(hi > tmin, hi, np.inf))
        return np.where(hit, t, np.inf)

    def intersect(self, o: np.ndarray, d: np.ndarray, t_max: np.ndarray | None = None) -> Hit:
        """Nearest surface hits of rays ``o + t d`` (``d`` unit), ``0 < t < t_max``."""
        n = o.shape[0]
        hit = Hit(n)
        if n == 0:
            return hit
        t = np.full(n, np.inf) if t_max is None else np.array(t_max, dtype=np.float64)
        prim = np.full(n, -1, np.int64)
        if self._embree is not None:
            dists = np.minimum(t, 1e30).astype(np.float32)
            res = self._embree.run(np.ascontiguousarray(o, np.float32),
                                   np.ascontiguousarray(d, np.float32), dists=dists, output=1)
            tri = res["primID"].astype(np.int64)
            ok = tri >= 0
            t = np.where(ok, res["tfar"].astype(np.float64), t)
            prim = tri
            hit.bary = np.stack([res["u"], res["v"]], axis=1).astype(np.float64)
        sph = np.full(n, -1, np.int64)
        for k in range(self.sphere_radius.size):
            ts = self._sphere_t(o, d, k)
            closer = ts < t
            t = np.where(closer, ts, t)
            sph = np.where(closer, k, sph)
            prim = np.where(closer, -1, prim)
        hit.t = t
        hit.tri = prim
        hit.sphere = sph
        is_tri = prim >= 0
        is_sph = sph >= 0
        hit.valid = is_tri | is_sph
        if np.any(is_tri):
            ti = prim[is_tri]
            u = hit.bary[is_tri, 0:1]
            v = hit.bary[is_tri, 1:2]
            w = 1.0 - u - v
            pp = self.tri_p[ti]
            hit.p[is_tri] = w * pp[:, 0] + u * pp[:, 1] + v * pp[:, 2]
            hit.ng[is_tri] = self.tri_ng[ti]
            nn = self.tri_ns[ti]
            hit.ns[is_tri] = normalize(w * nn[:, 0] + u * nn[:, 1] + v * nn[:, 2])
            ss = self.tri_st[ti]
            hit.st[is_tri] = w * ss[:, 0] + u * ss[:, 1] + v * ss[:, 2]
            hit.mat[is_tri] = self.tri_mat[ti]
        if np.any(is_sph):
            for k in np.unique(sph[is_sph]):
                sel = sph == k
                p = o[sel] + t[sel, None] * d[sel]
                a_m = self.sphere_obj[k]
                po = p @ a_m[:3, :3].T + a_m[:3, 3]
                n_obj = normalize(po)
                ng = normalize(n_obj @ a_m[:3, :3])  # inverse-transpose of world_from_obj
                hit.p[sel] = p
                hit.ng[sel] = ng
                hit.ns[sel] = ng
                hit.st[sel] = np.stack([
                    0.5 + np.arctan2(n_obj[:, 0], n_obj[:, 2]) / (2.0 * math.pi),
                    0.5 + np.arcsin(np.clip(n_obj[:, 1], -1, 1)) / math.pi], axis=1)
                hit.mat[sel] = self.sphere_mat[k]
        return hit

    def occluded(self, o: np.ndarray, d: np.ndarray, t_max: np.ndarray) -> np.ndarray:
        """True where a surface lies on ``o + t d`` for ``0 < t < t_max``."""
        n = o.shape[0]
        occ = np.zeros(n, bool)
        if n == 0:
            return occ
        if self._embree is not None:
            dists = np.minimum(t_max, 1e30).astype(np.float32)
            res = self._embree.run(np.ascontiguousarray(o, np.float32),
                                   np.ascontiguousarray(d, np.float32), dists=dists,
                                   query="OCCLUDED")
            occ |= np.asarray(res) != -1
        for k in range(self.sphere_radius.size):
            occ |= self._sphere_t(o, d, k) < t_max
        return occ

    def surface_params(self, hit: Hit):
        """BSDF parameters (and emission) at hits, grouped by material."""
        from .bsdf import SurfaceParams

        n = hit.mat.shape[0]
        kd = np.zeros((n, 3))
        f0 = np.zeros((n, 3))
        f90 = np.zeros((n, 3))
        alpha = np.ones(n)
        em = np.zeros((n, 3))
        for m in np.unique(hit.mat):
            sel = hit.mat == m
            sp = self.materials[int(m)].params(hit.st[sel])
            kd[sel], f0[sel], f90[sel], alpha[sel], em[sel] = (sp.kd, sp.f0, sp.f90, sp.alpha,
                                                                sp.emission)
        return SurfaceParams(kd, f0, f90, alpha, em)


_SCENE_CACHE: "OrderedDict[tuple, Scene]" = OrderedDict()
_SCENE_LOCK = threading.Lock()
_CACHE_SIZE = 4


def _cache_key(stage_path: str, time: float | None) -> tuple:
    path = os.path.realpath(stage_path)
    try:
        mtime = os.stat(path).st_mtime_ns
    except OSError:
        raise RenderError(f"stage file not found: {stage_path}") from None
    return path, None if time is None else float(time), mtime


def load_scene(stage_path: str | os.PathLike, time: float | None = None) -> Scene:
    """Load (or fetch from the per-``(path, time, mtime)`` cache) the scene of a stage."""
    key = _cache_key(os.fspath(stage_path), time)
    with _SCENE_LOCK:
        if key in _SCENE_CACHE:
            _SCENE_CACHE.move_to_end(key)
            return _SCENE_CACHE[key]
    scene = Scene(os.fspath(stage_path), time)
    with _SCENE_LOCK:
        _SCENE_CACHE[key] = scene
        while len(_SCENE_CACHE) > _CACHE_SIZE:
            _SCENE_CACHE.popitem(last=False)
    return scene


def clear_scene_cache() -> None:
    """Drop all cached scenes (and textures)."""
    from .textures import clear_cache

    with _SCENE_LOCK:
        _SCENE_CACHE.clear()
    clear_cache()
