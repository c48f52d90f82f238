"""Scene configs (``scenes/*.toml``) as validated dataclasses, and the world poses they imply.

World frame: x forward (the drone's heading at yaw 0, toward the marker), y left, z up; the
floor is z = 0. A scene is data; the renderer turns it into frames, the writer owns the files.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import ClassVar
from pathlib import Path

import numpy as np

from mirrorbench.config.schema import apply_overrides, build, read_toml, spec, to_dict, upgrade_renamed
from mirrorbench.errors import ConfigError
from mirrorbench.config.marker_facts import AUTHORS_QUIET_ZONE_CELLS
from mirrorbench.config.sensor import SensorConfig, VideoConfig
from mirrorbench.transforms import R_WORLD_BODY_LEVEL, T_body_cam_mounted, make_T, rot_x, rot_y, rot_z


@dataclass(frozen=True)
class CameraConfig:
    preset: str = spec("tello", choices=("tello",), doc="built-in camera")
    calibration: str = spec("", doc="OpenCV YAML path; overrides the preset's intrinsics")
    scale: float = spec(1.0, lo=0.01, hi=4.0, doc="render resolution factor (tiny test frames)")
    aperture_radius_m: float | None = spec(None, lo=0.0, hi=0.01, doc="thin-lens aperture radius")
    focus_distance_m: float | None = spec(None, lo=0.01, hi=1e4, doc="focus distance")


@dataclass(frozen=True)
class MountConfig:
    """Where the camera sits on the body (FRD, m) and how it is turned (degrees)."""

    RENAMED_FIELDS: ClassVar[dict] = {
        "pitch_deg": ("tilt_down_deg", "positive turns the optical axis down; pitch_deg means nose up elsewhere")}

    lens_position_m: list = spec([0.04, 0.0, 0.0], length=3, lo=-1.0, hi=1.0)
    tilt_down_deg: float = spec(10.0, lo=-90.0, hi=90.0, doc="optical axis below the body x axis")
    roll_deg: float = spec(0.0, lo=-45.0, hi=45.0)
    yaw_deg: float = spec(0.0, lo=-45.0, hi=45.0)


@dataclass(frozen=True)
class MirrorConfig:
    enabled: bool = spec(True)
    tilt_deg: float = spec(30.0, lo=5.0, hi=85.0)
    edge_distance_m: float = spec(0.010, lo=0.001, hi=0.2)
    edge_height_m: float = spec(0.0, lo=-0.05, hi=0.05)
    length_m: float = spec(0.025, lo=0.001, hi=0.5)
    width_m: float = spec(0.035, lo=0.001, hi=0.5)
    surface: str = spec("aluminium", choices=("aluminium", "glass"))
    glass_thickness_m: float = spec(0.001, lo=0.0001, hi=0.01)
    glass_ior: float = spec(1.5, lo=1.0, hi=2.5)


@dataclass(frozen=True)
class RigConfig:
    height_m: float = spec(1.5, lo=0.05, hi=100.0, doc="camera (lens centre) above the floor")
    distance_m: float = spec(2.0, lo=0.0, hi=100.0, doc="horizontal camera -> marker centre, along heading")
    lateral_m: float = spec(0.0, lo=-50.0, hi=50.0, doc="marker offset to the drone's left (world y)")
    yaw_deg: float = spec(0.0, lo=-180.0, hi=180.0, doc="drone heading (world z), 0 faces +x")
    pitch_deg: float = spec(0.0, lo=-45.0, hi=45.0, doc="body pitch, nose up positive")
    roll_deg: float = spec(0.0, lo=-45.0, hi=45.0, doc="body roll, right wing down positive")


@dataclass(frozen=True)
class MarkerConfig:
    side_m: float = spec(0.25, lo=0.01, hi=10.0, doc="outer black square side")
    outer_id: int = spec(35, lo=0, hi=49)
    inner_id: int | None = spec(18, lo=0, hi=49)
    quiet_zone_cells: float = spec(AUTHORS_QUIET_ZONE_CELLS, lo=0.0, hi=5.0)
    position_m: list = spec([0.0, 0.0, 0.0], length=3, lo=-100.0, hi=100.0, doc="centre, world")
    yaw_deg: float = spec(0.0, lo=-180.0, hi=180.0, doc="rotation about the world z axis")
    tilt_deg: float = spec(0.0, lo=0.0, hi=90.0, doc="0 = flat on the floor, 90 = upright facing -x")
    px_per_inner_cell: int = spec(8, lo=1, hi=64, doc="texture resolution")


@dataclass(frozen=True)
class FloorConfig:
    """The floor. ``roughness = 1``: Lambertian (Mitsuba ``diffuse``), its effective albedo is
    ``color``. ``roughness < 1``: ``roughplastic`` (a 1.5-index coating, GGX alpha = roughness,
    over a diffuse base of ``color``): the coating lets out only ~0.44 of the base's light (1 / n^2
    and the Fresnel losses), so its directional-hemispherical albedo at normal incidence is
    ~0.44 x ``color`` (0.13 for 0.30 at alpha 0.8, specular included; measured with Mitsuba's BSDF
    sampling)."""

    color: list = spec([0.35, 0.35, 0.35], length=3, lo=0.0, hi=1.0, doc="linear diffuse reflectance (base colour)")
    texture: str = spec("none", doc="none, carpet, concrete, grass, or an image path")
    roughness: float = spec(0.8, lo=0.0, hi=1.0, doc="1: Lambertian; < 1: roughplastic (GGX alpha)")
    size_m: float = spec(40.0, lo=1.0, hi=1000.0)


@dataclass(frozen=True)
class RoomConfig:
    """A closed room around the floor: four walls and a ceiling, diffuse (Lambertian), facing in.

    Reflectances are linear diffuse albedos; the defaults follow EN 12464-1 practice for offices
    (ceiling 0.7-0.9, walls 0.5-0.8). The floor is the scene's ``[floor]``.
    """

    enabled: bool = spec(False, doc="false: an open floor (no walls, no ceiling)")
    size_m: list = spec([8.0, 5.0], length=2, lo=0.5, hi=200.0, doc="inner floor extent along world x, y")
    centre_m: list = spec([-1.0, 0.0], length=2, lo=-100.0, hi=100.0, doc="floor centre, world x, y")
    height_m: float = spec(2.8, lo=0.5, hi=50.0, doc="floor to ceiling")
    wall_reflectance: float = spec(0.6, lo=0.0, hi=1.0, doc="EN 12464-1 practice: 0.5-0.8")
    ceiling_reflectance: float = spec(0.8, lo=0.0, hi=1.0, doc="EN 12464-1 practice: 0.7-0.9")


@dataclass(frozen=True)
class PanelConfig:
    position_m: list = spec([0.0, 0.0, 2.8], length=3, lo=-100.0, hi=100.0, doc="centre, world")
    size_m: list = spec([0.6, 0.6], length=2, lo=0.01, hi=20.0)
    radiance: float = spec(30.0, lo=0.0, hi=1e6, doc="W sr^-1 m^-2 (linear, per channel)")


@dataclass(frozen=True)
class LightingConfig:
    kind: str = spec("indoor", choices=("indoor", "outdoor"))
    panels: list[PanelConfig] = field(default_factory=lambda: [
        PanelConfig(position_m=[-1.2, 0.0, 2.8]), PanelConfig(position_m=[1.2, 0.0, 2.8])])
    ambient: float = spec(0.05, lo=0.0, hi=1e4, doc="uniform environment radiance")
    sun_elevation_deg: float = spec(45.0, lo=0.0, hi=90.0)
    sun_azimuth_deg: float = spec(135.0, lo=-360.0, hi=360.0, doc="from world +x toward +y")
    sun_irradiance: float = spec(800.0, lo=0.0, hi=1e5, doc="W m^-2 on a surface facing the sun")
    sky_radiance: float = spec(30.0, lo=0.0, hi=1e5)
    scale: float = spec(1.0, lo=0.0, hi=1e3, doc="global multiplier on every emitter")


@dataclass(frozen=True)
class DistractorConfig:
    kind: str = spec("box", choices=("box",))
    position_m: list = spec([1.0, 1.0, 0.0], length=3, lo=-100.0, hi=100.0, doc="bottom centre, world")
    size_m: list = spec([0.4, 0.4, 0.4], length=3, lo=0.001, hi=50.0)
    yaw_deg: float = spec(0.0, lo=-180.0, hi=180.0)
    color: list = spec([0.6, 0.55, 0.5], length=3, lo=0.0, hi=1.0)


@dataclass(frozen=True)
class RenderConfig:
    spp: int = spec(64, lo=1, hi=65536, doc="samples per pixel; 64: render noise below the sensor's shot "
                                            "noise on the Table 1 floor (mirrorbench doctor)")
    sampler: str = spec("multijitter", choices=("independent", "stratified", "multijitter", "orthogonal", "ldsampler"),
                        doc="Mitsuba sampler; multijitter: the least noise at equal time (measured); images "
                            "are identical across Dr.Jit thread counts at spp = 4^k (1, 4, 16, 64, 256, 1024)")
    seed: int = spec(0, lo=0, hi=2**31 - 1)
    frames: int = spec(1, lo=1, hi=1_000_000)
    max_depth: int = spec(4, lo=1, hi=64)
    integrator: str = spec("nee", choices=("nee", "path"),
                           doc="nee: light sampling by each light's expected contribution at the shading "
                               "point (mirrorbench.render.integrator); path: Mitsuba's path tracer")
    exr: bool = spec(False, doc="also write linear EXR")


@dataclass(frozen=True)
class MotionConfig:
    jitter_position_m: float = spec(0.0, lo=0.0, hi=1.0, doc="per-frame hover jitter (1 sigma)")
    jitter_angle_deg: float = spec(0.0, lo=0.0, hi=30.0, doc="per-frame attitude jitter (1 sigma)")


@dataclass(frozen=True)
class Scene:
    name: str = spec("scene")
    description: str = spec("")
    camera: CameraConfig = field(default_factory=CameraConfig)
    mount: MountConfig = field(default_factory=MountConfig)
    mirror: MirrorConfig = field(default_factory=MirrorConfig)
    rig: RigConfig = field(default_factory=RigConfig)
    marker: MarkerConfig = field(default_factory=MarkerConfig)
    floor: FloorConfig = field(default_factory=FloorConfig)
    lighting: LightingConfig = field(default_factory=LightingConfig)
    room: RoomConfig = field(default_factory=RoomConfig)
    distractors: list[DistractorConfig] = field(default_factory=list)
    render: RenderConfig = field(default_factory=RenderConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    video: VideoConfig = field(default_factory=VideoConfig)
    source: str = field(default="<dict>", compare=False, metadata={"internal": True})

    # The models each stage builds from these sections: optics.camera_model / camera_mount /
    # mirror_model(scene) and markers.marker_model(scene).

    # ----------------------------------------------------------------- poses
    def T_world_marker(self) -> np.ndarray:
        """Marker frame -> world. Flat (tilt 0): marker z = world up, marker y (printed top) =
        world +x (away from a drone at yaw 0); tilt rotates the top edge up toward +z."""
        m = self.marker
        R_flat = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
        # tilt about the marker's x axis: 90 deg stands it up facing the drone (-x).
        R = rot_z(math.radians(m.yaw_deg)) @ R_flat @ rot_x(math.radians(m.tilt_deg))
        return make_T(R, m.position_m)

    def T_body_cam(self) -> np.ndarray:
        """4x4 camera (OpenCV) -> body (FRD) of ``[mount]`` (what ``optics.camera_mount`` builds)."""
        m = self.mount
        return T_body_cam_mounted(m.lens_position_m, m.tilt_down_deg, m.roll_deg, m.yaw_deg)

    def T_world_body(self, T_body_cam: np.ndarray | None = None) -> np.ndarray:
        """Body (FRD) -> world, such that the lens centre sits ``rig.height_m`` above the floor
        and ``rig.distance_m`` behind the marker centre along the heading (``lateral_m`` to the
        side)."""
        r = self.rig
        if T_body_cam is None:
            T_body_cam = self.T_body_cam()
        yaw = math.radians(r.yaw_deg)
        R = (rot_z(yaw) @ R_WORLD_BODY_LEVEL @ rot_y(math.radians(r.pitch_deg))
             @ rot_x(math.radians(r.roll_deg)))
        heading = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        left = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
        marker = np.asarray(self.marker.position_m, dtype=float)
        lens_world = np.array([marker[0], marker[1], 0.0]) - r.distance_m * heading - r.lateral_m * left
        lens_world[2] = r.height_m
        origin = lens_world - R @ T_body_cam[:3, 3]
        return make_T(R, origin)

    # ----------------------------------------------------------------- I/O
    def to_dict(self) -> dict:
        d = to_dict(self)
        d.pop("source", None)
        return d

    def with_overrides(self, overrides) -> "Scene":
        return scene_from_dict(apply_overrides(self.to_dict(), overrides), self.source)

    def resolve_path(self, path: str) -> Path:
        """A path from the scene file: relative ones next to the file when found there."""
        p = Path(path)
        if not p.is_absolute() and self.source not in ("<dict>",):
            cand = Path(self.source).parent / p
            if cand.exists():
                return cand
        return p


def scene_from_dict(data: dict, source: str = "<dict>") -> Scene:
    data = dict(data)
    data.pop("source", None)
    s = build(Scene, data, source)
    s = dataclasses.replace(s, source=source)
    _cross_check(s)
    return s


def stored_scene(data: dict, source: str = "<dict>") -> Scene:
    """A scene mirrorbench itself wrote (a dataset manifest, a report's ``run.json``, a flight's
    ``scene.toml``), perhaps by an earlier version: fields renamed since are read under their new
    names (a user's scene file is not: :func:`load_scene` refuses an old name with the new one)."""
    return scene_from_dict(upgrade_renamed(Scene, data), source)


def load_scene(path, overrides=None) -> Scene:
    """Load and validate ``scenes/NAME.toml``; ``overrides`` are ``key=value`` strings (``--set``)."""
    data = read_toml(path)
    if overrides:
        data = apply_overrides(data, overrides)
    return scene_from_dict(data, str(path))


def _cross_check(s: Scene) -> None:
    if s.camera.calibration:
        p = s.resolve_path(s.camera.calibration)
        if not p.is_file():
            raise ConfigError(s.source, "camera.calibration", s.camera.calibration, "an existing OpenCV YAML file")
    if s.marker.inner_id is not None and s.marker.inner_id == s.marker.outer_id:
        raise ConfigError(s.source, "marker.inner_id", s.marker.inner_id, "an ID different from marker.outer_id")
    if s.room.enabled:
        _check_room(s)
    tex = s.floor.texture
    if tex not in ("none", "carpet", "concrete", "grass") and not s.resolve_path(tex).is_file():
        raise ConfigError(s.source, "floor.texture", tex, "none, carpet, concrete, grass, or an existing image")


def _check_room(s: Scene) -> None:
    """The lights and the camera of a closed room lie inside it (a marker outside is hidden)."""
    r = s.room
    (x0, x1), (y0, y1) = ((r.centre_m[0] - r.size_m[0] / 2, r.centre_m[0] + r.size_m[0] / 2),
                          (r.centre_m[1] - r.size_m[1] / 2, r.centre_m[1] + r.size_m[1] / 2))
    inside = lambda p: x0 < p[0] < x1 and y0 < p[1] < y1  # noqa: E731
    where = f"inside the room (x in ({x0:g}, {x1:g}), y in ({y0:g}, {y1:g}), z below room.height_m = {r.height_m:g})"
    for i, p in enumerate(s.lighting.panels if s.lighting.kind == "indoor" else []):
        if not inside(p.position_m) or not p.position_m[2] < r.height_m:
            raise ConfigError(s.source, f"lighting.panels[{i}].position_m", p.position_m,
                              where + " (a panel on the ceiling sits a little below it)")
    lens = (s.T_world_body() @ s.T_body_cam())[:3, 3]
    if not inside(lens) or not 0 < lens[2] < r.height_m:
        raise ConfigError(s.source, "rig.distance_m", s.rig.distance_m,
                          f"a camera position {where}; the lens would be at {np.round(lens, 3).tolist()}")
