"""The interop wrapper stage: one camera, one grey sphere, and the usdibl layer as a sublayer.

Imported by all three interop scripts (Storm and Cycles run under the Python that ships in
Blender's ``bpy`` wheel, with its bundled USD 0.25; the comparison runs in the project's
``.venv`` with usd-core), so it uses only APIs present in both. Every script writes its own
copy into a temporary folder; the copies are identical.

The stage never changes the usdibl layer: it is sublayered by absolute path and the wrapper
copies its ``timeCodesPerSecond`` / ``framesPerSecond`` / range / ``upAxis`` /
``metersPerUnit``, so time code T in the wrapper is time code T of the layer (USD would retime
a sublayer whose rate differs, method.md section 6).

Scene (world +Y up, metres):

* ``/Interop/Camera``: at (0, 0, -4) looking down +Z (``rotateY`` 180), focal length 18 mm,
  aperture 36 x 18 mm (90 x 53.1 degrees, a 2:1 image). +Z is the best-resolved direction of
  the demo's mirror ball at the first frame (the ball's centre); world -Z is its blind cone,
  filled from the rim, and the probe yaws 48 degrees over the demo's 25 frames;
* ``/Interop/Sphere``: a UV-sphere mesh (radius 1, centre at the origin, 96 x 48 segments,
  vertex normals authored) bound to ``/Interop/Looks/Grey``, a UsdPreviewSurface with
  diffuseColor 0.8, roughness 1, metallic 0, ior 1 (no Fresnel reflection in a physical
  renderer: a Lambertian of albedo 0.8, exactly, in Cycles and in usdibl_hydra).

The dome is seen directly around the sphere (direct radiance, tests the texture lookup,
orientation, poleAxis and intensity) and through the sphere (irradiance, tests the lighting).

The room variant (``ROOM``, for the spatial stage's layers: emissive room meshes, RectLights,
a far-field dome through a window) puts the camera and the same grey sphere *inside* the room:

* ``/Interop/Camera``: at (-2.7, 1.6, 1.6), by the -X wall at eye height, looking across the
  room towards +X, 15 degrees towards -Z (``rotateY`` -75) and 12 degrees up (``rotateX`` 12),
  focal length 12 mm, aperture 36 x 18 mm (112 x 74 degrees, a 2:1 image): the floor, the far
  wall with the window, both ceiling lights and the side walls are in view, the sphere is
  left of the window (picked by rendering);
* ``/Interop/Sphere``: radius 0.4 at (0, 1, 0) (``translate``), same material: lit by the walls'
  emission, the RectLights and the far field through the window.

``Rig`` holds one variant's camera and sphere; ``DOME`` is the one above (the module constants),
``ROOM`` the interior one. ``room_views`` lists the spatial views (the layer as written, lights
only, flat lights, the rect-light encodings of method.md section 4 written next to the views
file, the focal volume shown), ``room_regions`` labels each pixel of a room image
(walls, rect lights, window, sphere) by casting the camera rays against the sphere, the layer's
RectLights and its PortalLights (the openings).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass

CAMERA = "/Interop/Camera"
SPHERE = "/Interop/Sphere"
CAMERA_POS = (0.0, 0.0, -4.0)  # looking down +Z (rotateY 180)
FOCAL_MM = 18.0
APERTURE_MM = (36.0, 18.0)
SPHERE_RADIUS = 1.0
ALBEDO = 0.8
SEGMENTS = (96, 48)


@dataclass(frozen=True)
class Rig:
    """Camera and sphere of one wrapper variant (camera ops: translate, rotateY, rotateX)."""

    name: str
    camera_pos: tuple
    yaw_deg: float          # rotateY: 180 looks down +Z, -90 down +X
    pitch_deg: float        # rotateX after the yaw (positive looks up); 0: no op authored
    focal_mm: float
    aperture_mm: tuple
    sphere_centre: tuple    # (0, 0, 0): no op authored
    sphere_radius: float
    clipping: tuple = (0.1, 10000.0)

    def height(self, width: int) -> int:
        return int(round(width * self.aperture_mm[1] / self.aperture_mm[0]))

    def world_from_camera(self):
        """3 x 3 rotation (numpy, column vectors) of the camera: Ry(yaw) Rx(pitch)."""
        import numpy as np

        a, b = math.radians(self.yaw_deg), math.radians(self.pitch_deg)
        ry = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
        rx = np.array([[1, 0, 0], [0, math.cos(b), -math.sin(b)], [0, math.sin(b), math.cos(b)]])
        return ry @ rx

    def describe(self) -> dict:
        return {"rig": self.name, "camera": CAMERA, "camera_pos": list(self.camera_pos),
                "rotate_y_deg": self.yaw_deg, "rotate_x_deg": self.pitch_deg, "focal_mm": self.focal_mm,
                "aperture_mm": list(self.aperture_mm), "sphere_centre": list(self.sphere_centre),
                "sphere_radius": self.sphere_radius, "albedo": ALBEDO}


DOME = Rig("dome", CAMERA_POS, 180.0, 0.0, FOCAL_MM, APERTURE_MM, (0.0, 0.0, 0.0), SPHERE_RADIUS)
ROOM = Rig("room", (-2.7, 1.6, 1.6), -75.0, 12.0, 12.0, (36.0, 18.0), (0.0, 1.0, 0.0), 0.4, (0.01, 1000.0))


def layer_timing(layer_path: str) -> dict:
    """Stage metadata of the usdibl layer that the wrapper copies."""
    from pxr import Sdf

    layer = Sdf.Layer.FindOrOpen(os.fspath(layer_path))
    if layer is None:
        raise FileNotFoundError(f"cannot open USD layer {layer_path}")
    tcps = layer.timeCodesPerSecond if layer.HasTimeCodesPerSecond() else 24.0
    fps = layer.framesPerSecond if layer.HasFramesPerSecond() else tcps
    info = {"tcps": tcps, "fps": fps,
            "start": layer.startTimeCode if layer.HasStartTimeCode() else None,
            "end": layer.endTimeCode if layer.HasEndTimeCode() else None,
            "upAxis": layer.pseudoRoot.GetInfo("upAxis") if layer.pseudoRoot.HasInfo("upAxis") else "Y",
            "metersPerUnit": (layer.pseudoRoot.GetInfo("metersPerUnit")
                              if layer.pseudoRoot.HasInfo("metersPerUnit") else 1.0)}
    return info


def _sphere_mesh(n_lon: int, n_lat: int, r: float):
    points, normals, counts, indices = [], [], [], []
    points.append((0.0, r, 0.0))
    normals.append((0.0, 1.0, 0.0))
    for j in range(1, n_lat):
        theta = math.pi * j / n_lat
        for i in range(n_lon):
            phi = 2.0 * math.pi * i / n_lon
            n = (math.sin(theta) * math.cos(phi), math.cos(theta), -math.sin(theta) * math.sin(phi))
            normals.append(n)
            points.append((r * n[0], r * n[1], r * n[2]))
    points.append((0.0, -r, 0.0))
    normals.append((0.0, -1.0, 0.0))
    south = len(points) - 1

    def ring(j, i):
        return 1 + (j - 1) * n_lon + (i % n_lon)

    for i in range(n_lon):  # counter-clockwise seen from outside (right-handed)
        counts.append(3)
        indices += [0, ring(1, i), ring(1, i + 1)]
    for j in range(1, n_lat - 1):
        for i in range(n_lon):
            counts.append(4)
            indices += [ring(j, i), ring(j + 1, i), ring(j + 1, i + 1), ring(j, i + 1)]
    for i in range(n_lon):
        counts.append(3)
        indices += [ring(n_lat - 1, i), south, ring(n_lat - 1, i + 1)]
    return points, normals, counts, indices


def write_wrapper(layer_path: str, out_path: str, overrides: dict | None = None, rig: Rig = DOME,
                  deactivate=()) -> dict:
    """Write the wrapper stage at ``out_path``; returns the copied timing metadata.

    ``rig`` picks the camera and sphere (``DOME``: the one above; ``ROOM``: inside the room);
    ``deactivate`` lists prim paths of the layer made inactive (``active = false``) in the wrapper.

    ``overrides`` maps ``"/prim/path.attribute"`` to a value authored as the *default* in the
    wrapper (a stronger layer: its default beats the sublayer's time samples at every time),
    for the probes that freeze or alter the dome. Values are (type name, value) pairs, e.g.
    ``("token", "Z")``, ``("float", 1.0)``, ``("asset", "/abs/probe.1025.exr")``,
    ``("quatf", (w, x, y, z))``; an asset value may be a dict ``{"default": path, T: path, ...}``
    (time samples and a default in the wrapper, for the time-probe of the Blender import).
    """
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt

    layer_path = os.path.abspath(os.fspath(layer_path))
    t = layer_timing(layer_path)
    stage = Usd.Stage.CreateNew(os.fspath(out_path))
    root = stage.GetRootLayer()
    root.subLayerPaths.append(layer_path)
    stage.SetTimeCodesPerSecond(t["tcps"])
    stage.SetFramesPerSecond(t["fps"])
    if t["start"] is not None:
        stage.SetStartTimeCode(t["start"])
        stage.SetEndTimeCode(t["end"])
    UsdGeom.SetStageUpAxis(stage, t["upAxis"])
    UsdGeom.SetStageMetersPerUnit(stage, t["metersPerUnit"])

    UsdGeom.Xform.Define(stage, "/Interop")
    cam = UsdGeom.Camera.Define(stage, CAMERA)
    cam.CreateFocalLengthAttr(rig.focal_mm)
    cam.CreateHorizontalApertureAttr(rig.aperture_mm[0])
    cam.CreateVerticalApertureAttr(rig.aperture_mm[1])
    cam.CreateClippingRangeAttr(Gf.Vec2f(*rig.clipping))
    cam.CreateProjectionAttr(UsdGeom.Tokens.perspective)
    cam.AddTranslateOp().Set(Gf.Vec3d(*rig.camera_pos))
    cam.AddRotateYOp().Set(rig.yaw_deg)
    if rig.pitch_deg:
        cam.AddRotateXOp().Set(rig.pitch_deg)

    mesh = UsdGeom.Mesh.Define(stage, SPHERE)
    radius = rig.sphere_radius
    pts, nrm, counts, idx = _sphere_mesh(*SEGMENTS, radius)
    mesh.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(*p) for p in pts]))
    mesh.CreateNormalsAttr(Vt.Vec3fArray([Gf.Vec3f(*n) for n in nrm]))
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray(counts))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray(idx))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(-radius), Gf.Vec3f(radius)]))
    if any(rig.sphere_centre):
        mesh.AddTranslateOp().Set(Gf.Vec3d(*rig.sphere_centre))

    mat = UsdShade.Material.Define(stage, "/Interop/Looks/Grey")
    shader = UsdShade.Shader.Define(stage, "/Interop/Looks/Grey/Surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(ALBEDO))
    shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
    shader.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    shader.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(1.0)
    shader.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(0)
    mat.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(mat)

    for path, (type_name, value) in (overrides or {}).items():
        prim_path, attr_name = path.rsplit(".", 1)
        prim = stage.OverridePrim(prim_path)
        vt = getattr(Sdf.ValueTypeNames, {"token": "Token", "float": "Float", "asset": "Asset",
                                          "quatf": "Quatf", "color3f": "Color3f", "bool": "Bool"}[type_name])
        if type_name == "quatf":
            value = Gf.Quatf(float(value[0]), Gf.Vec3f(*[float(v) for v in value[1:]]))
        elif type_name == "asset" and isinstance(value, dict):
            value = type("Samples", (), {"path": value})()
        elif type_name == "asset":
            value = Sdf.AssetPath(value)
        elif type_name == "color3f":
            value = Gf.Vec3f(*value)
        uniform = attr_name in ("poleAxis", "purpose")
        attr = prim.CreateAttribute(attr_name, vt, custom=False,
                                    variability=Sdf.VariabilityUniform if uniform else Sdf.VariabilityVarying)
        if type_name == "asset" and isinstance(value.path, dict):  # {"default": p, time: p, ...}
            for key, p in value.path.items():
                attr.Set(Sdf.AssetPath(p), Usd.TimeCode.Default() if key == "default" else Usd.TimeCode(float(key)))
        else:
            attr.Set(value)
    for prim_path in deactivate:
        stage.OverridePrim(prim_path).SetActive(False)

    stage.SetDefaultPrim(stage.GetPrimAtPath("/Interop"))
    root.customLayerData = {"usdibl_interop": {"layer": layer_path}}
    root.Save()
    return t


def camera_rays(width: int, height: int, rig: Rig = DOME):
    """Per-pixel-centre world directions of the interop camera (numpy), for masks."""
    return camera_rays_at(width, height, rig, 0.0, 0.0)


def camera_rays_at(width: int, height: int, rig: Rig, dx: float, dy: float):
    """World directions through the pixel centres shifted by (dx, dy) pixels."""
    import numpy as np

    ax, ay = rig.aperture_mm
    x = ((np.arange(width) + 0.5 + dx) / width - 0.5) * ax
    y = (0.5 - (np.arange(height) + 0.5 + dy) / height) * ay
    xx, yy = np.meshgrid(x, y)
    d = np.stack([xx, yy, np.full_like(xx, -rig.focal_mm)], axis=-1) @ rig.world_from_camera().T
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def sphere_masks(width: int, height: int, margin_px: float = 1.5, rig: Rig = DOME):
    """(sphere, background) boolean masks that leave out a band of ``margin_px`` at the silhouette."""
    import numpy as np

    d = camera_rays(width, height, rig)
    o = np.array(rig.camera_pos)
    c = np.array(rig.sphere_centre)
    # angle between the ray and the direction to the sphere centre vs the silhouette angle
    to_c = (c - o) / np.linalg.norm(c - o)
    ang = np.arccos(np.clip(d @ to_c, -1.0, 1.0))
    sil = math.asin(rig.sphere_radius / np.linalg.norm(c - o))
    px = math.atan(rig.aperture_mm[0] / 2 / rig.focal_mm) * 2 / width  # about one pixel's angle
    return ang < sil - margin_px * px, ang > sil + margin_px * px


ROOM_REGIONS = ("walls", "lights", "window", "sphere")


def room_emitters(layer_path: str) -> dict:
    """World rectangles of the layer's RectLights and PortalLights (the openings), for masks.

    Each is (centre, half-extent vector along local X, along local Y, emitting normal or None)
    from the composed stage at the default time (the spatial layer is static).
    """
    import numpy as np
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(os.fspath(layer_path))
    cache = UsdGeom.XformCache(Usd.TimeCode.Default())
    out = {"lights": [], "window": []}
    for prim in stage.Traverse():
        kind = {"RectLight": "lights", "PortalLight": "window"}.get(str(prim.GetTypeName()))
        if kind is None:
            continue
        m = np.array(cache.GetLocalToWorldTransform(prim), dtype=np.float64).T
        w = prim.GetAttribute("inputs:width").Get()
        h = prim.GetAttribute("inputs:height").Get()
        w, h = float(1.0 if w is None else w), float(1.0 if h is None else h)
        ex, ey = m[:3, :3] @ np.array([w / 2, 0, 0]), m[:3, :3] @ np.array([0, h / 2, 0])
        n = m[:3, :3] @ np.array([0.0, 0.0, -1.0])
        out[kind].append({"path": str(prim.GetPath()), "centre": m[:3, 3], "ex": ex, "ey": ey,
                          "n_emit": n / np.linalg.norm(n) if kind == "lights" else None})
    return out


def _rect_hit(o, d, r):
    """Distance along the rays ``d`` from ``o`` to rectangle ``r`` (inf where missed / back side)."""
    import numpy as np

    n = np.cross(r["ex"], r["ey"])
    n /= np.linalg.norm(n)
    den = d @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((r["centre"] - o) @ n) / den
    q = o + t[..., None] * d - r["centre"]
    a = (q @ r["ex"]) / (r["ex"] @ r["ex"])
    b = (q @ r["ey"]) / (r["ey"] @ r["ey"])
    ok = (t > 0) & (np.abs(a) <= 1) & (np.abs(b) <= 1)
    if r["n_emit"] is not None:
        ok &= d @ r["n_emit"] < 0  # one-sided: seen from the side it emits to
    return np.where(ok, t, np.inf)


def room_labels(width: int, height: int, emitters: dict, rig: Rig = ROOM, dx: float = 0.0, dy: float = 0.0):
    """Index into ROOM_REGIONS of what each pixel's centre ray sees first (walls where nothing else)."""
    import numpy as np

    d = camera_rays_at(width, height, rig, dx, dy)
    o = np.array(rig.camera_pos, dtype=np.float64)
    c = np.array(rig.sphere_centre, dtype=np.float64)
    oc = o - c
    b = d @ oc
    disc = b * b - (oc @ oc - rig.sphere_radius ** 2)
    t_sphere = np.where(disc > 0, -b - np.sqrt(np.maximum(disc, 0)), np.inf)
    t_sphere = np.where(t_sphere > 0, t_sphere, np.inf)
    best = np.full((height, width), np.inf)
    label = np.zeros((height, width), np.int64)
    for idx, key in ((1, "lights"), (2, "window")):
        for r in emitters[key]:
            t = _rect_hit(o, d, r)
            closer = t < best
            best = np.where(closer, t, best)
            label = np.where(closer, idx, label)
    return np.where(t_sphere < best, 3, label)


def room_regions(width: int, height: int, layer_path: str, rig: Rig = ROOM, margin_px: float = 1.5) -> dict:
    """Boolean masks per region of ROOM_REGIONS, without a band of ``margin_px`` at every edge
    between regions (a pixel counts when the rays at +-margin in x and y see the same region)."""
    import numpy as np

    em = room_emitters(layer_path)
    centre = room_labels(width, height, em, rig)
    same = np.ones_like(centre, bool)
    for dx, dy in ((margin_px, 0), (-margin_px, 0), (0, margin_px), (0, -margin_px),
                   (margin_px, margin_px), (-margin_px, -margin_px), (margin_px, -margin_px), (-margin_px, margin_px)):
        same &= room_labels(width, height, em, rig, dx, dy) == centre
    out = {name: (centre == i) & same for i, name in enumerate(ROOM_REGIONS)}
    out["background"] = (centre != 3) & same  # everything but the sphere: the room seen directly
    return out


def room_views(layer_path: str, work_dir: str | None = None) -> dict:
    """The spatial views (wrapper variants, ``ROOM`` rig), in the order they are rendered.

    ``room``: the layer as written. The next four isolate one light source each, by making the
    others inactive in the wrapper (and the PortalLights, which only guide sampling in UsdLux but
    which Blender imports as point lights): ``walls_only`` (the emissive room meshes),
    ``lights_only`` (the RectLights, as written; usdibl writes encoding A of method.md section 4,
    radiance in their textures, intensity 1), ``lights_flat`` (as lights_only, each texture replaced by its
    mean radiance in ``inputs:intensity`` x ``inputs:color``: what a consumer that drops light
    textures would need), ``farfield_only`` (the far-field dome with no room around the sphere).
    ``volume``: the layer with the focal volume's purpose set to default (it is guide in the layer).

    With ``work_dir`` (where the normalised light textures are written, ``<work_dir>/lights_B``)
    also the rect-light encoding variants (encoding B of method.md section 4: a normalised
    texture, the scale elsewhere; ``rect_encodings``; and ``lights_A``, encoding A made from the
    layer, where the layer is not written in A): ``lights_B_exposure`` and
    ``lights_B_intensity`` (the RectLights alone) and ``room_B_exposure`` / ``room_B_intensity``
    (the whole layer with its RectLights so encoded).
    """
    from pxr import Usd

    stage = Usd.Stage.Open(os.fspath(layer_path))
    lights, meshes, domes, portals, volumes = [], [], [], [], []
    for prim in stage.Traverse():
        t = str(prim.GetTypeName())
        if t == "RectLight":
            lights.append(prim)
        elif t in ("DomeLight", "DomeLight_1"):
            domes.append(str(prim.GetPath()))
        elif t == "PortalLight":
            portals.append(str(prim.GetPath()))
        elif t == "Volume":
            volumes.append(str(prim.GetPath()))
        elif t == "Mesh":
            meshes.append(str(prim.GetPath()))
    geometry = sorted({p.rsplit("/", 1)[0] for p in meshes})  # /World/Geometry in usdibl's layer
    light_paths = [str(p.GetPath()) for p in lights]
    enc = rect_encodings(lights, os.path.join(work_dir, "lights_B") if work_dir else None)
    kind = layer_encoding(enc)
    flat = {}
    for base, e in enc.items():
        if not e["textured"]:
            continue
        flat[f"{base}.inputs:texture:file"] = ("asset", "")
        flat[f"{base}.inputs:intensity"] = ("float", e["intensity_B"])
        flat[f"{base}.inputs:exposure"] = ("float", 0.0)
        flat[f"{base}.inputs:color"] = ("color3f", e["color"])

    def only(keep: str, off: list, tests: str, overrides=None, **extra) -> dict:
        return {"time": None, "overrides": overrides or {}, "deactivate": off, "only": keep, "tests": tests, **extra}

    views = {"room": {"time": None, "overrides": {}, "deactivate": [],
                      "tests": "the spatial stage as written: emissive room meshes, RectLights, far-field dome"},
             "walls_only": only("emissive meshes", light_paths + domes + portals,
                                "the emissive room meshes alone (RectLights, dome and portals deactivated)"),
             "lights_only": only("RectLights", geometry + domes + portals,
                                 f"the RectLights alone, as written: encoding {ENCODING_NAMES.get(kind, kind)}",
                                 encoding=kind)}
    if flat:
        views["lights_flat"] = only("RectLights", geometry + domes + portals,
                                    "the RectLights alone, each texture replaced by its mean radiance in "
                                    "inputs:intensity x inputs:color (no texture)", flat,
                                    encoding="flat (no texture)", written="lights_only")
    if enc and work_dir and kind != "A":  # encoding A made from the layer (lights_only is A where written so)
        a = {}
        for base, e in enc.items():
            a.update({f"{base}.inputs:texture:file": ("asset", e["texture_A"]),
                      f"{base}.inputs:intensity": ("float", 1.0), f"{base}.inputs:exposure": ("float", 0.0),
                      f"{base}.inputs:color": ("color3f", [1.0, 1.0, 1.0]), f"{base}.inputs:normalize": ("bool", False)})
        views["lights_A"] = only("RectLights", geometry + domes + portals,
                                 "the RectLights alone in encoding A: the radiance in inputs:texture:file (texture x "
                                 "intensity x 2^exposure x color as written), intensity 1, exposure 0, color 1", a,
                                 encoding="A", written="lights_only")
    if enc and work_dir:
        b_exp, b_int = {}, {}
        for base, e in enc.items():
            common = {f"{base}.inputs:texture:file": ("asset", e["texture_B"]),
                      f"{base}.inputs:color": ("color3f", e["color"]),
                      f"{base}.inputs:normalize": ("bool", False)}
            b_exp.update(common)
            b_exp[f"{base}.inputs:intensity"] = ("float", 1.0)
            b_exp[f"{base}.inputs:exposure"] = ("float", e["exposure_B"])
            b_int.update(common)
            b_int[f"{base}.inputs:intensity"] = ("float", e["intensity_B"])
            b_int[f"{base}.inputs:exposure"] = ("float", 0.0)
        desc_e = ("texture / its mean RGB, color = mean RGB / mean luminance, exposure = log2(mean luminance), "
                  "intensity 1")
        desc_i = "the same normalised texture and color, intensity = mean luminance, exposure 0"
        views["lights_B_exposure"] = only("RectLights", geometry + domes + portals,
                                          "the RectLights alone, encoding B with the scale in exposure: " + desc_e,
                                          b_exp, encoding="B, exposure", written="lights_only")
        views["lights_B_intensity"] = only("RectLights", geometry + domes + portals,
                                           "the RectLights alone, encoding B with the scale in intensity: " + desc_i,
                                           b_int, encoding="B, intensity", written="lights_only")
        views["room_B_exposure"] = {"time": None, "overrides": b_exp, "deactivate": [], "encoding": "B, exposure",
                                    "written": "room", "tests": "the whole layer with its RectLights in encoding B, "
                                                                "scale in exposure (as lights_B_exposure)"}
        views["room_B_intensity"] = {"time": None, "overrides": b_int, "deactivate": [], "encoding": "B, intensity",
                                     "written": "room", "tests": "the whole layer with its RectLights in encoding B, "
                                                                 "scale in intensity (as lights_B_intensity)"}
    if domes:
        views["farfield_only"] = only("far-field dome", geometry + light_paths + portals,
                                      "the far-field dome alone, no room around the sphere")
    if volumes:
        views["volume"] = {"time": None, "overrides": {f"{v}.purpose": ("token", "default") for v in volumes},
                           "deactivate": [],
                           "tests": "the layer as written with the focal volume (UsdVol Volume, OpenVDBAsset fields) "
                                    "made purpose default (it is guide in the layer)"}
    if enc:
        views["room"]["rect_encodings"] = enc  # what the variants were derived from (compare.py reports it)
        views["room"]["encoding"] = kind
    return views


def rect_encodings(lights, tex_dir: str | None) -> dict:
    """Per RectLight: its radiance as written and the encoding-B values derived from it.

    The light's mean radiance is intensity x 2^exposure x color x the mean RGB of its texture (UsdLux,
    normalize false; 1 where it has no texture). Encoding B keeps the texture's shape only: texture /
    its mean RGB (per channel; written as a float32 EXR in ``tex_dir``), color = mean radiance / its
    luminance (Rec.709), and the luminance either in exposure (log2) or in intensity.
    """
    import numpy as np

    out = {}
    for prim in lights:
        def get(name, default):
            a = prim.GetAttribute(name)
            v = a.Get() if a else None
            return default if v is None else v

        tex = get("inputs:texture:file", None)
        tex_path = (tex.resolvedPath or tex.path) if tex else ""
        scale = (float(get("inputs:intensity", 1.0)) * 2.0 ** float(get("inputs:exposure", 0.0)) *
                 np.array(get("inputs:color", (1.0, 1.0, 1.0)), dtype=np.float64))
        img = read_rgb(tex_path) if tex_path else np.ones((1, 1, 3))
        mean_tex = img.reshape(-1, 3).mean(axis=0)
        mean = scale * mean_tex
        y = float(np.dot(mean, LUMA709))
        yt = img @ LUMA709
        name = str(prim.GetName())
        e = {"textured": bool(tex_path), "texture": tex_path, "texture_size": [int(img.shape[1]), int(img.shape[0])],
             "texture_mean_rgb": [round(float(c), 6) for c in mean_tex],
             "texture_rel_std": round(float(yt.std() / max(abs(float(yt.mean())), 1e-30)), 6),
             "scale_as_written": [round(float(c), 6) for c in scale],
             "normalize_as_written": bool(get("inputs:normalize", False)),
             "mean_radiance": [round(float(c), 4) for c in mean], "mean_luminance": round(y, 4),
             "color": [round(float(c) / y, 6) for c in mean], "intensity_B": round(y, 4),
             "exposure_B": round(math.log2(y), 6)}
        e["as_written"] = written_kind(e, float(get("inputs:intensity", 1.0)), float(get("inputs:exposure", 0.0)))
        if tex_dir:
            os.makedirs(tex_dir, exist_ok=True)
            norm = np.where(mean_tex > 0, img / np.where(mean_tex > 0, mean_tex, 1.0), 0.0)
            e["texture_B"] = os.path.abspath(os.path.join(tex_dir, f"{name}.normalised.exr"))
            write_rgb(norm, e["texture_B"])
            if e["as_written"] != "A":  # encoding A made from it: the radiance in the texture
                e["texture_A"] = os.path.abspath(os.path.join(tex_dir, f"{name}.radiance.exr"))
                write_rgb(img * scale, e["texture_A"])
        out[str(prim.GetPath())] = e
    return out


LUMA709 = (0.2126, 0.7152, 0.0722)
ENCODING_NAMES = {"A": "A (radiance in the texture, intensity 1, exposure 0, color 1)",
                  "B, intensity": "B, intensity (normalised texture, intensity = mean luminance, exposure 0)",
                  "B, exposure": "B, exposure (normalised texture, exposure = log2(mean luminance), intensity 1)",
                  "flat": "flat (no texture, the radiance in intensity x color)"}


def written_kind(e: dict, intensity: float, exposure: float) -> str:
    """Which encoding of method.md section 4 a light is written in: 'A', 'B, intensity', 'B, exposure',
    'flat' (no texture) or 'other'."""
    if not e["textured"]:
        return "flat"
    if all(abs(c - 1.0) <= 1e-6 for c in e["scale_as_written"]):
        return "A"
    if all(abs(c - 1.0) <= 1e-3 for c in e["texture_mean_rgb"]):
        if exposure == 0.0:
            return "B, intensity"
        if intensity == 1.0:
            return "B, exposure"
    return "other"


def layer_encoding(enc: dict) -> str:
    """The encoding all the layer's RectLights are written in ('mixed' where they differ)."""
    kinds = {e["as_written"] for e in enc.values()}
    return kinds.pop() if len(kinds) == 1 else "mixed" if kinds else "none"


def read_rgb(path: str):
    """RGB float64 pixels (H x W x 3) of an image file (OpenImageIO: only in the project's venv)."""
    import numpy as np
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(os.fspath(path))
    if buf.has_error:
        raise FileNotFoundError(f"cannot read {path}: {buf.geterror()}")
    a = np.asarray(buf.get_pixels(oiio.FLOAT), dtype=np.float64)
    if a.shape[-1] == 1:
        a = np.repeat(a, 3, axis=-1)
    return a[..., :3]


def write_rgb(a, path: str) -> None:
    """A float32 RGB EXR (zip) of ``a`` (H x W x 3)."""
    import numpy as np
    import OpenImageIO as oiio

    h, w = a.shape[:2]
    spec = oiio.ImageSpec(w, h, 3, oiio.FLOAT)
    spec.attribute("compression", "zip")
    buf = oiio.ImageBuf(spec)
    buf.set_pixels(oiio.ROI(0, w, 0, h, 0, 1, 0, 3), np.ascontiguousarray(a.astype(np.float32)))
    if not buf.write(os.fspath(path)):
        raise OSError(f"cannot write {path}: {buf.geterror()}")


def mean_rgb(path: str):
    """Mean RGB of an image file (OpenImageIO: only in the project's venv)."""
    import numpy as np
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(os.fspath(path))
    if buf.has_error:
        raise FileNotFoundError(f"cannot read {path}: {buf.geterror()}")
    a = np.asarray(buf.get_pixels(oiio.FLOAT), dtype=np.float64)[..., :3]
    return a.reshape(-1, 3).mean(axis=0)


def save_views(views: dict, path: str) -> None:
    import json

    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        json.dump(views, f, indent=2)


def load_views(path: str) -> dict:
    """Views written by ``python scene.py room-views`` (the same overrides for every renderer)."""
    import json

    with open(path) as f:
        return json.load(f)


def _main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description="write the spatial (room) views of a layer as JSON")
    ap.add_argument("command", choices=["room-views"])
    ap.add_argument("--layer", required=True)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    views = room_views(os.path.abspath(args.layer), os.path.dirname(os.path.abspath(args.out)))
    save_views(views, args.out)
    print(f"scene: {len(views)} spatial views ({', '.join(views)}) -> {args.out}")
    return 0


def find_dome(layer_path: str) -> str:
    """Path of the first DomeLight / DomeLight_1 on the layer's stage."""
    from pxr import Usd

    stage = Usd.Stage.Open(os.fspath(layer_path))
    for prim in stage.Traverse():
        if prim.GetTypeName() in ("DomeLight", "DomeLight_1"):
            return str(prim.GetPath())
    raise ValueError(f"no DomeLight in {layer_path}")


def default_times(layer_path: str) -> list[float]:
    """The first and last time code of the layer (its dome's texture samples, else its range)."""
    from pxr import Usd

    stage = Usd.Stage.Open(os.fspath(layer_path))
    attr = stage.GetPrimAtPath(find_dome(layer_path)).GetAttribute("inputs:texture:file")
    ts = attr.GetTimeSamples() if attr else []
    if ts:
        return [float(ts[0]), float(ts[-1])]
    t = layer_timing(layer_path)
    return [t["start"], t["end"]] if t["start"] is not None else [0.0]


def probes(layer_path: str) -> dict:
    """Variants of the wrapper that isolate one attribute each (see docs/interop.md).

    ``frozen<T>``: the dome's texture and orientation at the last time code T, authored as
    constant defaults: a consumer that reads one frame of the animation still sees frame T,
    so its image at T tests the orientation (the first frame's orient is the identity).
    ``poleZ_exposure1``: at the first time code, ``poleAxis`` "Z" and ``inputs:exposure`` 1:
    the fitted scale should be 2 and the pole rotation should match.
    """
    from pxr import Usd

    dome = find_dome(layer_path)
    t0, t1 = default_times(layer_path)[0], default_times(layer_path)[-1]
    stage = Usd.Stage.Open(os.fspath(layer_path))
    prim = stage.GetPrimAtPath(dome)
    tex = prim.GetAttribute("inputs:texture:file").Get(t1)
    orient = prim.GetAttribute("xformOp:orient")
    out = {}
    frozen = {f"{dome}.inputs:texture:file": ("asset", tex.resolvedPath or tex.path)}
    if orient and orient.HasAuthoredValue():
        q = orient.Get(t1)
        frozen[f"{dome}.xformOp:orient"] = ("quatf", (q.GetReal(), *q.GetImaginary()))
    out[f"frozen{int(t1)}"] = {"time": t1, "overrides": frozen,
                               "tests": "dome orientation (xformOp:orient at the last frame, as a constant)"}
    out["poleZ_exposure1"] = {"time": t0, "overrides": {f"{dome}.poleAxis": ("token", "Z"),
                                                         f"{dome}.inputs:exposure": ("float", 1.0)},
                              "tests": "poleAxis 'Z' (texture +Y pole onto +Z) and inputs:exposure 1 (x2)"}
    return out


RECT_PROBE_CAMERA = "/RectProbe/Camera"
RECT_PROBE_RES = (128, 64)
RECT_CENTRES_X = (-0.3, 0.3)
RECT_SIZE = 0.5
RECT_DISTANCE = 1.5


def write_rect_probe(out_path: str, texture: str) -> dict:
    """Two 0.5 x 0.5 m RectLights facing a camera 1.5 m away: left untextured, right textured.

    intensity 1, exposure 0, normalize false: UsdLux says both emit radiance = 1 x texture,
    whatever their area. Returns pixel boxes (x0, x1, y0, y1) inside each light's image.
    """
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux

    st = Usd.Stage.CreateNew(os.fspath(out_path))
    UsdGeom.SetStageUpAxis(st, "Y")
    UsdGeom.SetStageMetersPerUnit(st, 1.0)
    UsdGeom.Xform.Define(st, "/RectProbe")
    cam = UsdGeom.Camera.Define(st, RECT_PROBE_CAMERA)
    cam.CreateFocalLengthAttr(FOCAL_MM)
    cam.CreateHorizontalApertureAttr(APERTURE_MM[0])
    cam.CreateVerticalApertureAttr(APERTURE_MM[1])
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.1, 1000.0))
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 0, RECT_DISTANCE))
    for name, x, tex in (("Plain", RECT_CENTRES_X[0], None), ("Textured", RECT_CENTRES_X[1], texture)):
        li = UsdLux.RectLight.Define(st, f"/RectProbe/{name}")
        li.CreateWidthAttr(RECT_SIZE)
        li.CreateHeightAttr(RECT_SIZE)
        li.CreateIntensityAttr(1.0)
        li.CreateExposureAttr(0.0)
        li.CreateNormalizeAttr(False)
        if tex:
            li.CreateTextureFileAttr(Sdf.AssetPath(tex))
        li.AddTranslateOp().Set(Gf.Vec3d(x, 0, 0))
        li.AddRotateYOp().Set(180.0)  # emit along +Z, towards the camera
    st.SetDefaultPrim(st.GetPrimAtPath("/RectProbe"))
    st.GetRootLayer().Save()
    w, h = RECT_PROBE_RES
    boxes = {}
    for name, x in (("plain", RECT_CENTRES_X[0]), ("textured", RECT_CENTRES_X[1])):
        def px(v):
            return w / 2 + v / RECT_DISTANCE * FOCAL_MM / (APERTURE_MM[0] / 2) * (w / 2)
        half = 0.3 * RECT_SIZE / RECT_DISTANCE * FOCAL_MM / (APERTURE_MM[0] / 2) * (w / 2)  # inner 60 %
        cx, cy = px(x), h / 2
        boxes[name] = (int(round(cx - half)), int(round(cx + half)), int(round(cy - half)), int(round(cy + half)))
    return boxes


if __name__ == "__main__":
    import sys

    sys.exit(_main())
