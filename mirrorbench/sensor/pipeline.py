"""One frame's path from the linear render to what a detector receives: sensor/ISP, then the link.

``make_postprocess(scene)`` is the ``postprocess(linear_rgb, frame_index) -> uint8 RGB`` hook of
``render_dataset``; with ``sensor.enabled = false`` and ``video.codec = 'none'`` it returns
exactly :func:`mirrorbench.sensor.isp.encode_srgb8` of the render.
"""

from __future__ import annotations

import numpy as np

from mirrorbench.config.sensor import SensorConfig, VideoConfig
from mirrorbench.sensor.isp import SensorPipeline
from mirrorbench.sensor.motion import render_with_motion
from mirrorbench.sensor.video import make_link
from mirrorbench.optics import camera_model


class FramePipeline:
    """Sensor/ISP followed by the video link, stateful along one sequence (AE, GOP).

    Parameters
    ----------
    sensor, video : the config sections; ``camera`` is used for vignetting; ``seed`` seeds noise
    (per frame: ``(seed, frame_index)``).
    """

    def __init__(self, sensor: SensorConfig | None = None, video: VideoConfig | None = None,
                 camera=None, seed: int = 0):
        self.sensor = SensorPipeline(sensor or SensorConfig(), camera=camera, seed=seed)
        self.video_cfg = video or VideoConfig()
        self._link = None

    def __call__(self, linear_rgb: np.ndarray, frame_index: int = 0) -> np.ndarray:
        img = self.sensor(linear_rgb, frame_index)
        if self.video_cfg.codec == "none":
            return img
        if self._link is None:
            self._link = make_link(self.video_cfg, img.shape[1], img.shape[0])
        return self._link.send(img)

    @property
    def exposure_time_s(self) -> float:
        """Exposure time of the next frame (auto-exposure state), for motion blur."""
        return self.sensor.exposure_time_s

    def close(self) -> None:
        if self._link is not None:
            self._link.close()
            self._link = None


def make_postprocess(scene, camera=None) -> FramePipeline:
    """The ``postprocess`` hook for ``scene``: its ``sensor`` and ``video`` sections, seeded by
    ``render.seed``; ``camera`` defaults to ``camera_model(scene)``."""
    cam = camera if camera is not None else camera_model(scene)
    return FramePipeline(getattr(scene, "sensor", None), getattr(scene, "video", None), camera=cam,
                         seed=scene.render.seed)


class MotionRenderer:
    """Wraps a ``Renderer`` so that ``render()`` integrates the scene's motion blur / rolling
    shutter (``sensor.blur``); everything else passes through. Give it to
    ``render_dataset(..., renderer=MotionRenderer(...))``: the writer needs no change.

    ``exposure_time_s``: seconds, or a callable returning the next frame's exposure (e.g. the
    auto-exposure state ``FramePipeline.exposure_time_s``). The vibration phases are drawn from
    the render seed the caller passes (the writer's per-frame seed).
    """

    def __init__(self, renderer, blur, exposure_time_s):
        self._r, self.blur, self._exposure = renderer, blur, exposure_time_s

    def __getattr__(self, name):
        return getattr(self._r, name)

    def render(self, T_world_body, T_world_marker=None, spp=None, seed: int = 0, **kwargs):
        if kwargs or not self.blur.enabled:
            return self._r.render(T_world_body, T_world_marker, spp=spp, seed=seed, **kwargs)
        t = self._exposure() if callable(self._exposure) else float(self._exposure)
        rng = np.random.default_rng([int(seed), 0xB1])
        return render_with_motion(self._r, T_world_body, self.blur, t, T_world_marker=T_world_marker,
                                  spp=spp, seed=seed, rng=rng)

    def close(self) -> None:
        if hasattr(self._r, "close"):
            self._r.close()


def uses_image_pipeline(scene) -> bool:
    """True when the scene's images differ from the clean render: sensor, video link or blur on."""
    sensor = getattr(scene, "sensor", None) or SensorConfig()
    video = getattr(scene, "video", None) or VideoConfig()
    return bool(sensor.enabled or video.codec != "none" or sensor.blur.enabled)
