"""Scene geometry for spatial IBL: point clouds, RANSAC planes and boxes, remainder meshes.

Unger et al. (2013, section 5) model the real scene from a dense point cloud (structure from
motion on ordinary HDR frames) refined by hand with focal surfaces, then reproject the radiance
samples onto it. This module makes that model automatically, and only as detailed as the data
requires:

1. **Point clouds.** :func:`sfm_point_cloud` triangulates SIFT matches between the capture's
   ordinary HDR frames with COLMAP (pycolmap) *at the known camera poses* (no pose solving):
   frames are tone-mapped to 8 bit through OpenColorIO's built-in config, SIFT features are
   extracted by COLMAP, distinctive geometry-free matches measure how well the poses agree with
   the images (their Sampson epipolar distance under the known poses), features are matched
   *guided* by the known epipolar geometry, and ``pycolmap.triangulate_points`` triangulates
   the tracks with every frame held fixed.
   :func:`focal_point_cloud` finds points from the focal volume alone (depth from focus: along
   each sampled ray, the depth where the log-luminance variance of the samples crossing the
   voxel, the photo-consistency, is lowest); it is the only source when a capture has no
   ordinary frames, and fills in what the frames do not see (typically the ceiling).
2. **Surfaces.** :func:`fit_geometry` runs sequential RANSAC for planes on the merged cloud,
   snaps them to the Manhattan frame of the room (up axis from the capture, yaw from the
   vertical planes), takes the enclosing box of the extreme well-supported planes as the room,
   clusters the points the room does not explain and fits an axis-aligned box to each cluster
   that a box explains within the tolerance (tables, cabinets); a cluster that no box explains
   is meshed as the convex hull of its points (Qhull through scipy, facets merged at the
   tolerance).
3. **Photo-consistency.** Each planar face is swept along its normal through the focal volume
   (depth from focus, +-3 voxels): a face is *confirmed* where the sweep has a clear minimum
   and *moved* to it when the minimum is sharp and at least a voxel away (smaller corrections
   are below what the synthetic aperture resolves; the least-squares plane through thousands of
   points is better there). Openings (windows) are cut with :func:`with_openings` where the
   reprojected samples on a room face disagree (rays through an opening see the far field by
   direction, not one surface point; see :mod:`usdibl.spatial.reproject`).
4. **Manual edits.** :func:`user_geometry` validates meshes read from a user's USD layer
   (modelled or corrected), which replace or join the automatic result.

This module is the model's public face (every name is importable from here); the code lives in
:mod:`usdibl.spatial.geom`, one module per step:

- :mod:`~usdibl.spatial.geom.model`: the types (:class:`PointCloud`, :class:`Plane`,
  :class:`SurfaceMesh`, :class:`SceneGeometry`);
- :mod:`~usdibl.spatial.geom.features`, :mod:`~usdibl.spatial.geom.epipolar` and
  :mod:`~usdibl.spatial.geom.sfm`: tone mapping, the known poses' epipolar geometry and the
  pose check, structure from motion;
- :mod:`~usdibl.spatial.geom.depth_from_focus`: points from the focal volume;
- :mod:`~usdibl.spatial.geom.planes`: RANSAC planes and the Manhattan frame;
- :mod:`~usdibl.spatial.geom.meshes`: rectangles, boxes, hulls, the room's faces;
- :mod:`~usdibl.spatial.geom.fit`: :func:`fit_geometry` and its steps;
- :mod:`~usdibl.spatial.geom.room_faces`: which plane is the room's face on each side (the
  planes the capture positions see);
- :mod:`~usdibl.spatial.geom.face_sweep`: the sides the points leave unsure (walls beyond the
  focal grid), placed by a plane sweep straight on the probe images;
- :mod:`~usdibl.spatial.geom.photo_sweep`: a face confirmed or moved by the focal volume's
  photo-consistency;
- :mod:`~usdibl.spatial.geom.furniture` and :mod:`~usdibl.spatial.geom.carving`: boxes and hulls
  of the points the room does not explain, clipped to the space the capture saw through;
- :mod:`~usdibl.spatial.geom.emitter_faces`: a weak room face fitted in front of agreeing flush
  panels moved out to their plane (the stage applies it once the lights are extracted);
- :mod:`~usdibl.spatial.geom.openings`: :func:`with_openings`;
- :mod:`~usdibl.spatial.geom.user`: user geometry and mesh validation.

Notes
-----
All arrays are world coordinates in the capture's units (metres by default), +Y up unless the
capture says Z. COLMAP cameras look down +Z with +Y down; USD (and the manifest) cameras look
down -Z with +Y up, so ``cam_from_world = (world_from_camera @ diag(1, -1, -1, 1))^-1``.

References
----------
Unger, J., Kronander, J., Larsson, P., Gustavson, S., Ynnerman, A. (2013). Temporally and
spatially varying image based lighting using HDR-video. EUSIPCO 2013, section 5.

Schönberger, J. L., Frahm, J.-M. (2016). Structure-from-motion revisited. CVPR.

Fischler, M. A., Bolles, R. C. (1981). Random sample consensus. Comm. ACM 24(6), 381-395.

Barber, C. B., Dobkin, D. P., Huhdanpaa, H. (1996). The Quickhull algorithm for convex hulls.
ACM TOMS 22(4), 469-483.
"""
from __future__ import annotations

from ..errors import GeometryError
from .geom.depth_from_focus import focal_point_cloud
from .geom.epipolar import PoseCheck
from .geom.features import FEATURE_DISPLAY, tonemap_for_features
from .geom.fit import fit_geometry
from .geom.meshes import ROOM_FACE_NAMES, ROOM_FACE_OF, box_meshes, face_frame, rectangle_mesh
from .geom.model import SOURCE_FOCAL, SOURCE_SFM, Plane, PointCloud, SceneGeometry, SurfaceMesh, merge_point_clouds
from .geom.openings import room_face_params, with_openings
from .geom.planes import ransac_planes
from .geom.sfm import sfm_point_cloud
from .geom.user import user_geometry, validate_mesh

__all__ = [
    "GeometryError",
    "PointCloud",
    "SurfaceMesh",
    "SceneGeometry",
    "Plane",
    "PoseCheck",
    "merge_point_clouds",
    "tonemap_for_features",
    "sfm_point_cloud",
    "focal_point_cloud",
    "ransac_planes",
    "fit_geometry",
    "rectangle_mesh",
    "box_meshes",
    "user_geometry",
    "validate_mesh",
    "with_openings",
    "room_face_params",
    "face_frame",
    "ROOM_FACE_NAMES",
    "ROOM_FACE_OF",
    "SOURCE_SFM",
    "SOURCE_FOCAL",
    "FEATURE_DISPLAY",
]
