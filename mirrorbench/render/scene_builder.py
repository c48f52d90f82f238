"""Turn a :class:`mirrorbench.config.scene.Scene` into a Mitsuba scene dictionary (world frame).

World frame: x forward, y left, z up, floor z = 0 (see ``mirrorbench.config.scene``). Every
movable object is a Mitsuba ``rectangle`` whose ``to_world`` the renderer rewrites per frame, so
the scene is loaded once:

- ``floor``: a ``size_m`` square at z = 0, diffuse (``roughness`` = 1) or a rough dielectric
  coating over the diffuse base (``roughplastic``, GGX alpha = ``roughness``), plain colour or a
  tiled texture (procedural ``carpet``/``concrete``/``grass`` or an image; one tile =
  :data:`mirrorbench.render.textures.TILE_SIZE_M`).
- ``marker``: the nested marker's printed sheet (quiet zone included), ``texture_extent_m`` wide,
  centred in the marker frame (x right, y = printed top, z out of the face), diffuse with
  reflectance :data:`INK_REFLECTANCE` (black) .. :data:`PAPER_REFLECTANCE` (white), nearest
  texel filtering (a print has sharp edges; the edge sits exactly on a texel boundary).
- ``mirror_front`` (+ ``mirror_back`` for glass): real geometry attached to the camera
  (``T_world_mirror = T_world_cam @ T_cam_mirror``). Aluminium: a smooth ``conductor`` (Al) on the
  plane of :class:`~mirrorbench.optics.mirror.MirrorGeometry`. Glass: a smooth ``dielectric``
  front face and a silver (Ag) ``conductor`` back ``glass_thickness_m`` behind it, placed so that
  the paraxial apparent reflector (t / n behind the front face) is the geometry's plane; the
  front face gives the weak ghost reflection. The slab's side faces are not modelled (the
  backing is widened instead). At the mirror's oblique incidence the paraxial plane is only an
  approximation: the main top-view image of a glass mirror is displaced from the ground truth by
  ~1 px per mm of glass at full resolution; the ground truth is exact for aluminium.
- indoor ``panels``: one mesh of area emitters facing down; outdoor ``sun``: a ``directional``
  emitter; ``environment``: a ``constant`` emitter (``ambient``, plus ``sky_radiance`` outdoors).
  (The default integrator, :mod:`mirrorbench.render.integrator`, samples these lights itself
  from the scene config; Mitsuba's emitters give their emission where a path hits them.)
- ``room`` enabled: ``wall_x0``, ``wall_x1``, ``wall_y0``, ``wall_y1`` and ``ceiling``, diffuse
  rectangles facing into the room (reflectances ``room.wall_reflectance`` /
  ``room.ceiling_reflectance``).
- ``box_i``: distractor cubes (diffuse), ``plane_<name>``: extra textured rectangles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mirrorbench.errors import InputError
from mirrorbench.render import textures
from mirrorbench.transforms import make_T, rot_x, rot_z
from mirrorbench.markers import marker_model
from mirrorbench.optics import mirror_model

#: Linear diffuse reflectance of laser-printer toner and of office paper (typical measured
#: values: toner ~3-5 %, 80 g/m^2 paper ~80-85 %).
INK_REFLECTANCE = 0.04
PAPER_REFLECTANCE = 0.80
#: Glass mirrors are silvered (Ag); first-surface mirrors are evaporated aluminium.
FIRST_SURFACE_MATERIAL = "Al"
SECOND_SURFACE_MATERIAL = "Ag"
#: Path depth the second-surface mirror needs for direct light through the mirror
#: (camera -> glass -> silver -> glass -> floor -> light).
GLASS_MIN_DEPTH = 6
#: Russian roulette (Mitsuba's ``rr_depth``; its default is 5) for the aluminium mirror and the
#: no-mirror case; a glass mirror adds its 2 extra specular vertices. Roulette is unbiased (the
#: expected image is unchanged). 3 leaves every path of direct light -- in the mirror view too,
#: including the BSDF-sampled, MIS-weighted half -- without roulette (2 already roulettes the
#: mirror view's BSDF-sampled direct light: ambient-lit scenes get fireflies in dark marker cells),
#: so only the weak last bounce is rouletted. Measured on the Table 1 scene: RMSE at 16 spp vs a
#: 256-spp reference unchanged (0.01822 at 480x360), image mean unchanged; steady state 1.06x at
#: 960x720 (18 frames each, interleaved, ~1 of 2 cores), 1.04x in CPU time at 480x360. Few paths
#: of this open scene (no walls or ceiling) live past the 2nd bounce, hence the small gain.
RR_DEPTH = 3


@dataclass
class Movable:
    """A rectangle the renderer moves each frame: ``to_world = T_world_<frame> @ T_frame_rect``.

    ``frame`` is ``"marker"``, ``"camera"`` or ``"plane:<name>"``.
    """

    key: str
    frame: str
    T_frame_rect: np.ndarray
    #: Compensate Mitsuba's spawn offset (see :func:`compensate_spawn_offset`): mirror faces.
    compensate_spawn: bool = False


@dataclass
class SceneSpec:
    """What :func:`build_scene_dict` returns: the Mitsuba dict and how to update it."""

    mi_dict: dict
    movables: list = field(default_factory=list)
    emitters: dict = field(default_factory=dict)  # params key -> base (unscaled) value
    max_depth: int = 4
    rr_depth: int = RR_DEPTH


def compensate_spawn_offset(T_world_rect: np.ndarray, ray_epsilon: float, lens_world) -> np.ndarray:
    """Move a specular rectangle by half Mitsuba's ray-spawn offset away from its front (+z).

    Mitsuba starts a reflected ray at ``p + eps n`` with ``eps = (1 + max|p|) RayEpsilon`` (world
    coordinates; ~0.36 mm at 3 m from the origin), which displaces the reflected ray by ``eps n`` and
    the top view by ~0.4 px at 1 m. Moving the surface's plane by ``-eps/2`` along ``n`` makes the
    spawned reflected ray coincide with the ideal one for every direction (the later hit moves the
    origin by ``-eps n / 2`` modulo the ray direction). The move is a scaling about the lens centre
    ``lens_world``, so every chief ray still meets the rectangle's outline where it met the ideal
    one: the split between the views stays where the ground truth puts it.
    """
    T = np.array(T_world_rect, dtype=float)
    lens = np.asarray(lens_world, dtype=float).reshape(3)
    n = T[:3, 2] / np.linalg.norm(T[:3, 2])
    eps = (1.0 + float(np.abs(T[:3, 3]).max())) * float(ray_epsilon)
    dist = abs(float(n @ (T[:3, 3] - lens)))
    if dist < 1e-9:
        return T
    k = (dist + 0.5 * eps) / dist
    T[:3, :2] *= k
    T[:3, 3] = lens + k * (T[:3, 3] - lens)
    return T


def _rect_T(T_world_frame: np.ndarray, half_w: float, half_h: float) -> np.ndarray:
    """A rectangle's ``to_world``: Mitsuba's [-1, 1]^2 rectangle scaled to (2 half_w, 2 half_h)."""
    return np.asarray(T_world_frame, dtype=float) @ np.diag([half_w, half_h, 1.0, 1.0])


def _xf(T: np.ndarray):
    import mitsuba as mi

    return mi.ScalarTransform4f(np.asarray(T, dtype=float).tolist())


def _bitmap(image_linear: np.ndarray, filter_type: str = "bilinear", to_uv=None, wrap: str = "repeat") -> dict:
    """A ``bitmap`` texture from an (H, W, 3) float32 linear array; image row 0 = texture top.

    Mitsuba's rectangle has uv = ((x + 1) / 2, (y + 1) / 2) and its bitmap row 0 sits at v = 0,
    so the image is flipped vertically here to put the image's top row at local +y.
    """
    import mitsuba as mi

    arr = np.ascontiguousarray(np.flipud(np.asarray(image_linear, dtype=np.float32)))
    d = {"type": "bitmap", "bitmap": mi.Bitmap(arr, mi.Bitmap.PixelFormat.RGB), "raw": True,
         "filter_type": filter_type, "wrap_mode": wrap}
    if to_uv is not None:
        d["to_uv"] = to_uv
    return d


def marker_reflectance(texture_u8: np.ndarray) -> np.ndarray:
    """uint8 marker texture (0 = ink, 255 = paper) -> (H, W, 3) float32 linear reflectance."""
    t = np.asarray(texture_u8, dtype=np.float32) / 255.0
    r = INK_REFLECTANCE + (PAPER_REFLECTANCE - INK_REFLECTANCE) * t
    return np.repeat(r[..., None], 3, axis=-1).astype(np.float32)


def _plane_reflectance(p: dict) -> np.ndarray:
    """A textured plane's linear diffuse reflectance (H, W, 3): its ``reflectance`` (linear floats
    in [0, 1], e.g. a print's ink and paper) when given, else its sRGB ``image`` decoded as is."""
    if p.get("reflectance") is not None:
        r = np.asarray(p["reflectance"], dtype=np.float32)
        if r.ndim == 2:
            r = np.repeat(r[..., None], 3, axis=-1)
        if r.ndim != 3 or r.shape[2] != 3 or not np.all((r >= 0) & (r <= 1)):
            raise InputError(f"textured plane {p.get('name')!r}: reflectance must be (H, W[, 3]) in [0, 1]")
        return np.ascontiguousarray(r)
    return textures.image_to_linear_rgb(p["image"])


def T_cam_mirror_rect(geom) -> tuple[np.ndarray, np.ndarray]:
    """(T_cam_rect, normal_cam): the mirror rectangle's transform in the camera frame (local +z =
    the mirror normal toward the lens, the reflective side) and that normal."""
    n = np.asarray(geom.normal_cam, dtype=float)
    s = np.asarray(geom.up_slope_cam, dtype=float)
    w = np.asarray(geom.lateral_cam, dtype=float)
    if np.dot(np.cross(w, s), n) < 0:
        w = -w
    centre = np.asarray(geom.edge_centre_cam, dtype=float) + 0.5 * geom.length_m * s
    R = np.stack([w * (geom.width_m / 2), s * (geom.length_m / 2), n], axis=1)
    return make_T(R, centre), n


def mirror_faces(mirror, geom) -> list[tuple[str, np.ndarray, dict]]:
    """``[(key, T_cam_rect, bsdf_dict)]`` for the mirror (empty when disabled)."""
    if not geom.enabled:
        return []
    T, n = T_cam_mirror_rect(geom)
    if mirror.surface == "aluminium":
        return [("mirror_front", T, {"type": "conductor", "material": FIRST_SURFACE_MATERIAL})]
    t, ior = mirror.glass_thickness_m, mirror.glass_ior
    if geom.offset_m + t / ior >= 0:  # the lens would sit inside the glass
        raise InputError(f"mirror.glass_thickness_m = {t}: the glass front face would pass the lens (the "
                         f"mirror plane is {-geom.offset_m * 1000:.2f} mm from it); allowed < "
                         f"{-geom.offset_m * ior:.4f} m for this geometry")
    front = T.copy()
    front[:3, 3] += n * (t / ior)
    back = T.copy()
    back[:3, 3] -= n * (t - t / ior)
    # The slab's side faces are not modelled: widen the silver backing by the largest lateral walk
    # of a refracted ray inside the glass (t tan(asin(1 / n))) so no ray leaks out through the back.
    m = t * math.tan(math.asin(1.0 / ior))
    back[:3, 0] *= (geom.width_m + 2 * m) / geom.width_m
    back[:3, 1] *= (geom.length_m + 2 * m) / geom.length_m
    return [("mirror_front", front, {"type": "dielectric", "int_ior": float(ior), "ext_ior": 1.0}),
            ("mirror_back", back, {"type": "conductor", "material": SECOND_SURFACE_MATERIAL})]



def _panel_radiance(panels) -> np.ndarray:
    """(1, n, 3) float32 radiance texture: texel i is panel i's radiance."""
    return np.array([[[float(p.radiance)] * 3 for p in panels]], dtype=np.float32)


def _panel_mesh(panels, scale: float) -> dict:
    """One triangle mesh holding every LED panel (facing down, -z) as a single area emitter.

    The mesh is written to a temporary PLY and loaded by Mitsuba's ``ply`` plugin, so the
    emitter's sampling tables are built from the real triangles (a Python-built ``mi.Mesh``
    edited after construction keeps stale ones and its emitter sampling silently fails).
    """
    import os
    import tempfile

    import mitsuba as mi

    n = len(panels)
    V, F, UV = [], [], []
    for i, p in enumerate(panels):
        c = np.asarray(p.position_m, dtype=float)
        hw, hh = p.size_m[0] / 2.0, p.size_m[1] / 2.0
        # Winding (v1 - v0) x (v2 - v0) = -z: the emitting side faces the floor.
        V += [c + [-hw, -hh, 0.0], c + [-hw, hh, 0.0], c + [hw, hh, 0.0], c + [hw, -hh, 0.0]]
        F += [[4 * i, 4 * i + 1, 4 * i + 2], [4 * i, 4 * i + 2, 4 * i + 3]]
        # Panel i covers texel i's whole square: Mitsuba importance-samples a textured area
        # emitter in uv space and maps uv back to the surface, so uv must not be degenerate.
        UV += [[i / n, 0.0], [i / n, 1.0], [(i + 1) / n, 1.0], [(i + 1) / n, 0.0]]
    mesh = mi.Mesh("panels", 4 * n, 2 * n, has_vertex_texcoords=True)
    params = mi.traverse(mesh)
    for key, arr, dtype in (("vertex_positions", V, np.float32), ("faces", F, np.uint32),
                            ("vertex_texcoords", UV, np.float32)):
        params[key] = type(params[key])(np.ascontiguousarray(arr, dtype=dtype).ravel())  # flat, any variant
    params.update()
    fd, path = tempfile.mkstemp(prefix="mirrorbench_panels_", suffix=".ply")
    os.close(fd)
    try:
        mesh.write_ply(path)
        rad = _panel_radiance(panels) * float(scale)
        if np.all(rad == rad.flat[0]):  # the usual case: plain radiance, uniform area sampling
            radiance = {"type": "rgb", "value": float(rad.flat[0])}
        else:
            radiance = {"type": "bitmap", "bitmap": mi.Bitmap(rad), "filter_type": "nearest", "raw": True,
                        "wrap_mode": "clamp"}
        return mi.load_dict({
            "type": "ply", "filename": path, "face_normals": True,
            # Weight n: the panels keep the share of light samples that n separate emitters had.
            "emitter": {"type": "area", "radiance": radiance, "sampling_weight": float(n)},
            "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.8}}})
    finally:
        os.remove(path)


def _floor(scene) -> dict:
    f = scene.floor
    base_dir = None if scene.source == "<dict>" else str(__import__("pathlib").Path(scene.source).parent)
    tex = textures.floor_texture(f.texture, f.color, seed=0, base_dir=base_dir)
    if tex is None:
        refl = {"type": "rgb", "value": [float(c) for c in f.color]}
    else:
        import mitsuba as mi

        reps = f.size_m / textures.TILE_SIZE_M
        refl = _bitmap(tex, "bilinear", to_uv=mi.ScalarTransform4f().scale([reps, reps, 1.0]))
    if f.roughness >= 1.0:
        bsdf = {"type": "diffuse", "reflectance": refl}
    else:
        bsdf = {"type": "roughplastic", "diffuse_reflectance": refl, "alpha": float(max(f.roughness, 1e-3)),
                "distribution": "ggx", "int_ior": 1.5, "ext_ior": 1.0}
    return {"type": "rectangle", "to_world": _xf(_rect_T(np.eye(4), f.size_m / 2, f.size_m / 2)), "bsdf": bsdf}


def _diffuse(reflectance) -> dict:
    return {"type": "diffuse", "reflectance": {"type": "rgb", "value": reflectance}}


def _room(room) -> dict:
    """The room's inner faces: ``wall_x0``/``wall_x1``/``wall_y0``/``wall_y1`` (normals into the
    room) and ``ceiling`` (normal down), diffuse rectangles."""
    (x0, x1), (y0, y1) = ((room.centre_m[0] - room.size_m[0] / 2, room.centre_m[0] + room.size_m[0] / 2),
                          (room.centre_m[1] - room.size_m[1] / 2, room.centre_m[1] + room.size_m[1] / 2))
    h, cx, cy = room.height_m, room.centre_m[0], room.centre_m[1]
    ex, ey, ez = np.eye(3)
    faces = {  # name: (centre, u axis, v axis, normal, half u, half v); u x v = normal
        "wall_x0": ([x0, cy, h / 2], ey, ez, ex, room.size_m[1] / 2, h / 2),
        "wall_x1": ([x1, cy, h / 2], ez, ey, -ex, h / 2, room.size_m[1] / 2),
        "wall_y0": ([cx, y0, h / 2], ez, ex, ey, h / 2, room.size_m[0] / 2),
        "wall_y1": ([cx, y1, h / 2], ex, ez, -ey, room.size_m[0] / 2, h / 2),
        "ceiling": ([cx, cy, h], ey, ex, -ez, room.size_m[1] / 2, room.size_m[0] / 2),
    }
    out = {}
    for name, (c, u, v, n, hu, hv) in faces.items():
        assert np.allclose(np.cross(u, v), n)
        T = make_T(np.stack([u, v, n], axis=1), c) @ np.diag([hu, hv, 1.0, 1.0])
        refl = room.ceiling_reflectance if name == "ceiling" else room.wall_reflectance
        out[name] = {"type": "rectangle", "to_world": _xf(T), "bsdf": _diffuse(float(refl))}
    return out


def _box(d) -> dict:
    sx, sy, sz = d.size_m
    T = make_T(rot_z(math.radians(d.yaw_deg)), [d.position_m[0], d.position_m[1], d.position_m[2] + sz / 2])
    return {"type": "cube", "to_world": _xf(T @ np.diag([sx / 2, sy / 2, sz / 2, 1.0])),
            "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [float(c) for c in d.color]}}}


def build_scene_dict(scene, camera, geom, T_world_cam: np.ndarray, T_world_marker: np.ndarray,
                     sensor: dict, textured_planes=None) -> SceneSpec:
    """The Mitsuba dict of ``scene`` with the camera at ``T_world_cam`` (OpenCV, world) and the marker
    at ``T_world_marker``; ``sensor`` is the sensor entry (see :mod:`mirrorbench.render.camera_plugin`).

    ``textured_planes``: ``[{"name", "image" (uint8 HxW or HxWx3, sRGB), "size_m": (w, h),
    "T_world_plane": 4x4, optional "filter": "nearest"|"bilinear", optional "reflectance": linear
    (H, W[, 3]) floats instead of the image}]`` (plane frame: x right, y up =
    image top, z out of the face, centred). The image is decoded from sRGB to a linear diffuse
    reflectance as is (255 -> 1.0), unlike the marker's print reflectances.
    """
    lit = scene.lighting
    spec = SceneSpec(mi_dict={}, max_depth=int(scene.render.max_depth))
    d = spec.mi_dict
    d["type"] = "scene"
    d["sensor"] = sensor
    d["floor"] = _floor(scene)

    # ---- marker
    marker = marker_model(scene)
    ppc = int(scene.marker.px_per_inner_cell)
    half = marker.texture_extent_m(ppc) / 2
    T_marker_rect = _rect_T(np.eye(4), half, half)
    T_marker_rect[:3, 3] = [0.0, 0.0, 1e-5]  # 10 um above the floor: no z-fighting
    d["marker"] = {"type": "rectangle", "to_world": _xf(T_world_marker @ T_marker_rect),
                   "bsdf": {"type": "diffuse",
                            "reflectance": _bitmap(marker_reflectance(marker.texture(ppc)), "nearest",
                                                   wrap="clamp")}}
    spec.movables.append(Movable("marker", "marker", T_marker_rect))

    # ---- mirror (attached to the camera)
    mm = mirror_model(scene)
    for key, T_cam_rect, bsdf in mirror_faces(mm, geom):
        d[key] = {"type": "rectangle", "to_world": _xf(T_world_cam @ T_cam_rect), "bsdf": bsdf}
        spec.movables.append(Movable(key, "camera", T_cam_rect, compensate_spawn=True))
    if geom.enabled and mm.surface == "glass":
        spec.max_depth = max(spec.max_depth, GLASS_MIN_DEPTH)
        spec.rr_depth = RR_DEPTH + 2  # glass front + silver back + glass front again

    # ---- lights
    s = float(lit.scale)
    if lit.kind == "indoor":
        if lit.panels:
            # All panels are ONE mesh emitter (per-panel radiance from a 1 x n texture): Mitsuba's
            # scene loading orders shapes differently from run to run, and with several emitter
            # shapes the same seed would sample a different panel -> different noise. One emitter
            # keeps "same config + seed => same image" across processes.
            d["panels"] = _panel_mesh(lit.panels, s)
            rad = _panel_radiance(lit.panels)
            if np.all(rad == rad.flat[0]):
                spec.emitters["panels.emitter.radiance.value"] = float(rad.flat[0])
            else:
                spec.emitters["panels.emitter.radiance.data"] = rad
        env = float(lit.ambient)
    else:
        el, az = math.radians(lit.sun_elevation_deg), math.radians(lit.sun_azimuth_deg)
        to_sun = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        d["sun"] = {"type": "directional", "direction": (-to_sun).tolist(),
                    "irradiance": {"type": "rgb", "value": lit.sun_irradiance * s}}
        spec.emitters["sun.irradiance.value"] = float(lit.sun_irradiance)
        env = float(lit.ambient) + float(lit.sky_radiance)
    if env > 0:
        d["environment"] = {"type": "constant", "radiance": {"type": "rgb", "value": env * s}}
        spec.emitters["environment.radiance.value"] = env

    # ---- room (walls and ceiling)
    room = getattr(scene, "room", None)
    if room is not None and room.enabled:
        d.update(_room(room))

    # ---- distractors
    for i, b in enumerate(scene.distractors):
        d[f"box_{i}"] = _box(b)

    # ---- extra textured planes (calibration targets)
    for p in textured_planes or []:
        name = str(p.get("name", ""))
        if not name.replace("_", "").isalnum():
            raise InputError(f"textured plane name must be alphanumeric/underscore, got {name!r}")
        w, h = (float(v) for v in p["size_m"])
        if not (w > 0 and h > 0):
            raise InputError(f"textured plane {name!r}: size_m must be positive, got {p['size_m']}")
        T_plane_rect = _rect_T(np.eye(4), w / 2, h / 2)
        key = f"plane_{name}"
        if key in d:
            raise InputError(f"textured plane name {name!r} is used twice")
        T0 = np.asarray(p.get("T_world_plane", np.eye(4)), dtype=float)
        d[key] = {"type": "rectangle", "to_world": _xf(T0 @ T_plane_rect),
                  "bsdf": {"type": "diffuse",
                           "reflectance": _bitmap(_plane_reflectance(p), p.get("filter", "nearest"),
                                                  wrap="clamp")}}
        spec.movables.append(Movable(key, f"plane:{name}", T_plane_rect))

    d["integrator"] = {"type": "path", "max_depth": int(spec.max_depth), "rr_depth": int(spec.rr_depth)}
    return spec
