"""The realistic dataset: the writer's frames through the scene's sensor/ISP, video link and motion
blur (what a Tello would stream); the clean writer (:func:`render_dataset`) is unchanged."""

from __future__ import annotations

from mirrorbench.config.sensor import SensorConfig
from mirrorbench.dataset.writer import render_dataset
from mirrorbench.sensor.pipeline import MotionRenderer, make_postprocess


def render_realistic_dataset(scene, out_dir, renderer=None, **kwargs):
    """``render_dataset`` with the scene's sensor/ISP + video link (postprocess) and motion blur
    (a :class:`MotionRenderer`). ``kwargs`` go to ``render_dataset``; returns its path."""
    own = renderer is None
    if own:
        from mirrorbench.render.renderer import Renderer

        renderer = Renderer(scene)
    pipeline = make_postprocess(scene, camera=renderer.camera)
    blur = (getattr(scene, "sensor", None) or SensorConfig()).blur
    wrapped = MotionRenderer(renderer, blur, lambda: pipeline.exposure_time_s)
    try:
        return render_dataset(scene, out_dir, postprocess=pipeline, renderer=wrapped, **kwargs)
    finally:
        pipeline.close()
        if own:
            renderer.close()
