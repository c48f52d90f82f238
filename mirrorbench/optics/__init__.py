"""Camera, mirror and coverage models (pure numpy; no renderer).

Flat public API::

    CameraModel, CameraMount, MirrorModel, MirrorGeometry
    camera_model(scene) / camera_mount(scene) / mirror_model(scene)   # a scene config's models
"""

from mirrorbench.optics.camera import CameraModel
from mirrorbench.optics.mirror import MirrorModel, MirrorGeometry, CameraMount
from mirrorbench.optics.scene_models import camera_model, camera_mount, mirror_model

__all__ = ["CameraModel", "MirrorModel", "MirrorGeometry", "CameraMount", "camera_model", "camera_mount",
           "mirror_model"]
