"""The optics models a scene config describes: its camera, camera mount and mirror.

Stage functions (the config stays pure data): each reads the validated ``Scene`` sections and
builds the model of this stage. Frames and units as in :mod:`mirrorbench.optics.camera` and
:mod:`mirrorbench.optics.mirror`.
"""

from __future__ import annotations

import dataclasses

from mirrorbench.optics.camera import CameraModel
from mirrorbench.optics.mirror import CameraMount, MirrorModel


def camera_model(scene) -> CameraModel:
    """``[camera]``: the Tello preset or an OpenCV YAML calibration (resolved next to the scene
    file), with the thin-lens overrides and the render scale applied."""
    c = scene.camera
    cam = CameraModel.from_yaml(scene.resolve_path(c.calibration)) if c.calibration else CameraModel.tello()
    over = {}
    if c.aperture_radius_m is not None:
        over["aperture_radius_m"] = c.aperture_radius_m
    if c.focus_distance_m is not None:
        over["focus_distance_m"] = c.focus_distance_m
    if over:
        cam = dataclasses.replace(cam, **over)
    return cam.scaled(c.scale) if c.scale != 1.0 else cam


def camera_mount(scene) -> CameraMount:
    """``[mount]``: where the camera sits on the body and how it is tilted."""
    return mount_from_config(scene.mount)


def mount_from_config(m) -> CameraMount:
    """The :class:`CameraMount` of a ``[mount]`` table (a scene's, or an extrinsics file's)."""
    return CameraMount(lens_position_m=tuple(m.lens_position_m), tilt_down_deg=m.tilt_down_deg,
                       roll_deg=m.roll_deg, yaw_deg=m.yaw_deg)


def mirror_model(scene) -> MirrorModel:
    """``[mirror]``: the planar mirror in front of the lens."""
    m = scene.mirror
    return MirrorModel(tilt_deg=m.tilt_deg, edge_distance_m=m.edge_distance_m,
                       edge_height_m=m.edge_height_m, length_m=m.length_m, width_m=m.width_m,
                       surface=m.surface, glass_thickness_m=m.glass_thickness_m,
                       glass_ior=m.glass_ior, enabled=m.enabled)
