"""The one area-light type, from extraction to the lights writer.

:class:`AreaLight` is what light extraction (:func:`usdibl.spatial.lights.extract_lights`)
returns, what the reprojection casts against and finds on the textures
(:func:`usdibl.spatial.reproject.lights_from_textures`), what an edited stage's lights are read
back as (:func:`light_from_record`) and what the lights writer
(:func:`usdibl.usd.lights_layer.write_lights_layer`) authors. It knows nothing of how a
texture is encoded in a file (that is the writer's business,
:func:`usdibl.usd.lights_layer.encode_light`).

Notes
-----
Frame: ``world_from_light`` is a 4x4 matrix acting on column vectors; its columns are the
light's local X axis (spans ``width``), local Y axis (spans ``height``), local Z axis and the
centre, world metres. The light emits along its local -Z (``normal`` is the emission
direction, towards the capture positions). A RectLight's radiance texture is laid out in the
UsdLux orientation: row 0 at local +Y, column 0 at local +X.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
from numpy.typing import NDArray

__all__ = ["AreaLight", "LIGHT_SHAPES", "PROVENANCES", "light_from_record"]

#: Light shapes, in the extraction's tie-break order.
LIGHT_SHAPES = ("rect", "disk", "sphere")

#: Where a light came from (``AreaLight.provenance``); the strings are written into the lights
#: layer's customData ``source`` by the spatial stage, so they are kept as they were.
PROVENANCES = {
    "extracted": "found in the focal volume by extract_lights",
    "focal volume": "an extracted light handed to the spatial stage",
    "texture": "an emitter found on the reprojected textures",
    "lights layer": "read from a lights layer",
    "edited stage <prim>": "read back from a user's edited stage (the prim path follows)",
}

#: Segments of the disk fan and of the sphere's longitude rings in :meth:`AreaLight.triangles`
#: (24: the tessellated outline is within 1 - cos(pi / 24) = 0.9 % of the true radius).
TRIANGLE_SEGMENTS = 24


def _identity() -> NDArray[np.float64]:
    return np.eye(4)


@dataclass(frozen=True, eq=False)
class AreaLight:
    """One area light: its shape and place, its radiance, and why it exists.

    Attributes
    ----------
    shape : {"rect", "disk", "sphere"}
    world_from_light : (4, 4) float64
        Column-vector transform: local X (width), Y (height), Z (the light emits along -Z) and
        the centre, world metres.
    width, height : float
        Rect: full extents along local X / Y; an extracted disk or sphere: its diameter.
    radius : float
        Disk and sphere radius; an extracted rect: half its diagonal.
    radiance : (3,) array, optional
        Mean RGB radiance, nits (an extracted light: its texture's mean). None: unknown (a
        user-added light with default radiometry: the samples that hit it tell).
    texture : (H, W, 3) float32, optional
        Radiance texture (nits) in the UsdLux RectLight orientation; disk and sphere: 1 x 1.
    name : str
        Prim name (``Light_<n>``) or a descriptive name (texture emitters).
    flags : tuple of str
        ``point-like``, ``border``, ``window-limited``, ``few-samples``, ``volume-only``,
        ``merged`` (coplanar fragments joined into one light), ``plane-facing-view`` (the plane
        search was degenerate; the plane faces the mean view).
    residuals : mapping
        Fit residual of every shape tried.
    stats : mapping
        Free-form facts of the stage that holds the light (seating, texture sources, ...).
    provenance : str
        Where it came from (:data:`PROVENANCES`).
    seed : (3,)
        World centre of the seed voxel.
    threshold : float
        Luminance threshold of the region growing, nits.
    eigenvalues : (3,)
        PCA eigenvalues of the region (m^2, descending; voxel-aware).
    cone_axis : (3,)
        The region's strongest principal component.
    sample_count : int
        Radiance samples that hit the emitter.
    energy_share : float
        Share of the captured energy it carries.
    fit_residual : float
        Misclassified rays / bright rays of the chosen shape.
    merged_seeds : tuple of (3,) tuples
        Seeds of candidates merged into this light.
    region_voxels : int
    texture_file : str or path-like, optional
        The written texture, as the writer references it (an anchored relative asset path such
        as ``./lights/Light_1.exr``, or a filesystem path).
    texture_scale : (3,), optional
        RGB the file's texture is multiplied by (set by the writer's encoding): None, the file
        holds the radiance.
    custom : mapping
        Extra JSON-able facts the writer stores in customData ``usdibl:light``.
    """

    shape: str = "rect"
    world_from_light: Any = field(default_factory=_identity)
    width: float = 0.0
    height: float = 0.0
    radius: float = 0.0
    radiance: Any = None
    texture: Any = None
    name: str = ""
    flags: tuple[str, ...] = ()
    residuals: Mapping[str, float] = field(default_factory=dict)
    stats: Mapping[str, Any] = field(default_factory=dict)
    provenance: str = "extracted"
    seed: Any = (0.0, 0.0, 0.0)
    threshold: float = 0.0
    eigenvalues: Any = (0.0, 0.0, 0.0)
    cone_axis: Any = (0.0, 0.0, 0.0)
    sample_count: int = 0
    energy_share: float = 0.0
    fit_residual: float = 0.0
    merged_seeds: tuple[tuple[float, float, float], ...] = ()
    region_voxels: int = 0
    texture_file: str | os.PathLike | None = None
    texture_scale: Any = None
    custom: Mapping[str, Any] = field(default_factory=dict)

    # -- frame --------------------------------------------------------------------------------
    @property
    def _m(self) -> NDArray[np.float64]:
        return np.asarray(self.world_from_light, dtype=np.float64)

    @property
    def centre(self) -> NDArray[np.float64]:
        """(3,) world centre (the transform's translation)."""
        return self._m[:3, 3].copy()

    @property
    def x_axis(self) -> NDArray[np.float64]:
        """(3,) world direction of local +X (width), as stored (unit for extracted lights)."""
        return self._m[:3, 0].copy()

    @property
    def y_axis(self) -> NDArray[np.float64]:
        """(3,) world direction of local +Y (height), as stored."""
        return self._m[:3, 1].copy()

    @property
    def normal(self) -> NDArray[np.float64]:
        """(3,) emission direction as stored: local -Z."""
        return -self._m[:3, 2]

    @property
    def emission_direction(self) -> NDArray[np.float64]:
        """(3,) unit emission direction (local -Z, normalised)."""
        z = self._m[:3, 2]
        return -z / np.linalg.norm(z)

    # -- geometry -----------------------------------------------------------------------------
    @property
    def corners(self) -> NDArray[np.float64]:
        """(4, 3) world corners of a rect, counter-clockwise seen from the emitting side."""
        m = self._m
        hw, hh = 0.5 * self.width, 0.5 * self.height
        local = np.array([[-hw, -hh, 0.0], [-hw, hh, 0.0], [hw, hh, 0.0], [hw, -hh, 0.0]])
        return local @ m[:3, :3].T + m[:3, 3]

    @property
    def area(self) -> float:
        """Emitting area in world units^2 (the transform's scale included; sphere: its surface)."""
        m = self._m
        sx, sy = float(np.linalg.norm(m[:3, 0])), float(np.linalg.norm(m[:3, 1]))
        if self.shape == "rect":
            return float(self.width * self.height * sx * sy)
        if self.shape == "disk":
            return math.pi * self.radius ** 2 * sx * sy
        return 4.0 * math.pi * self.radius ** 2

    def triangles(self, segments: int = TRIANGLE_SEGMENTS) -> NDArray[np.float64]:
        """(T, 3, 3) world triangles of the emitter: a rectangle, a disk (fan) or a UV sphere."""
        m = self._m
        if self.shape == "rect":
            c = self.corners
            return np.stack([c[[0, 1, 2]], c[[0, 2, 3]]])
        if self.shape == "disk":
            a = np.linspace(0.0, 2.0 * np.pi, segments + 1)
            ring = np.stack([self.radius * np.cos(a), self.radius * np.sin(a), np.zeros_like(a)], axis=1)
            ring = ring @ m[:3, :3].T + m[:3, 3]
            centre = np.broadcast_to(m[:3, 3], (segments, 3))
            return np.stack([centre, ring[:-1], ring[1:]], axis=1)
        th = np.linspace(0.0, np.pi, segments // 2 + 1)
        ph = np.linspace(0.0, 2.0 * np.pi, segments + 1)
        p = self.radius * np.stack([np.sin(th)[:, None] * np.cos(ph)[None],
                                    np.cos(th)[:, None] * np.ones_like(ph)[None],
                                    np.sin(th)[:, None] * np.sin(ph)[None]], axis=-1) + m[:3, 3]
        tris = []
        for i in range(len(th) - 1):
            for j in range(len(ph) - 1):
                a, b, c, d = p[i, j], p[i, j + 1], p[i + 1, j + 1], p[i + 1, j]
                tris += [(a, b, c), (a, c, d)]
        return np.asarray(tris)

    # -- reporting ----------------------------------------------------------------------------
    def describe(self) -> str:
        """One line: shape, size, centre and energy share."""
        size = (f"{self.width:.3f}x{self.height:.3f} m" if self.shape == "rect"
                else f"r {self.radius:.3f} m")
        c = ", ".join(f"{x:.3f}" for x in self.centre)
        return f"{self.shape} {size} at ({c}), {self.energy_share:.1%} of the energy"

    def as_dict(self) -> dict[str, Any]:
        """The extraction's record of the light (JSON-able; the texture by its size)."""
        tex = np.asarray(self.texture) if self.texture is not None else np.zeros((0, 0, 3))
        radiance = None if self.radiance is None else np.asarray(self.radiance).tolist()

        def lst(v: Any) -> list:
            return np.asarray(v).tolist()

        return {"shape": self.shape, "centre": self.centre.tolist(), "normal": self.normal.tolist(),
                "x_axis": self.x_axis.tolist(), "y_axis": self.y_axis.tolist(), "width": self.width,
                "height": self.height, "radius": self.radius, "radiance": radiance,
                "texture_size": [int(tex.shape[1]), int(tex.shape[0])],
                "seed": lst(self.seed), "threshold": self.threshold, "eigenvalues": lst(self.eigenvalues),
                "cone_axis": lst(self.cone_axis), "sample_count": self.sample_count,
                "energy_share": self.energy_share, "fit_residual": self.fit_residual,
                "residuals": dict(self.residuals), "flags": list(self.flags),
                "merged_seeds": [list(s) for s in self.merged_seeds], "region_voxels": self.region_voxels}


def light_from_record(record: Mapping[str, Any]) -> AreaLight:
    """An edited stage's light (a record of :func:`usdibl.usd.read.read_lights`).

    The radiance is the prim's scale (intensity x 2^exposure x color) times its texture's mean
    RGB (float32), or None for a light with default radiometry (the samples that hit it tell).
    ``stats`` holds ``prim`` and, for a textured light, ``texture_source`` (the resolved file)
    and ``texture_source_scale`` (the scale, RGB): radiance = scale x texture, usdibl's
    normalised encoding or a user's texture with scale 1.

    Parameters
    ----------
    record : mapping
        ``name``, ``prim``, ``shape``, ``world_from_light``, ``width``, ``height``, ``radius``,
        ``texture``, ``scale``, ``default_radiometry``.

    Returns
    -------
    AreaLight
        ``provenance`` is ``"edited stage <prim>"``.
    """
    from ..capture.frames import read_image

    r = record
    radiance = None
    if not r["default_radiometry"]:
        scale = np.asarray(r["scale"], dtype=np.float64)
        tex_mean = np.ones(3)
        if r.get("texture"):
            tex_mean = read_image(r["texture"]).reshape(-1, 3).mean(axis=0)
        radiance = (scale * tex_mean).astype(np.float32)
    st: dict[str, Any] = {"prim": r["prim"]}
    if r.get("texture"):
        st["texture_source"] = r["texture"]
        st["texture_source_scale"] = [float(c) for c in np.asarray(r["scale"], dtype=np.float64)]
    return AreaLight(shape=r["shape"], world_from_light=np.asarray(r["world_from_light"]),
                     width=float(r.get("width", 0.0)), height=float(r.get("height", 0.0)),
                     radius=float(r.get("radius", 0.0)), radiance=radiance, name=r["name"],
                     provenance=f"edited stage {r['prim']}", stats=st)
