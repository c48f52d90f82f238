"""The realistic dataset: the writer's frames through the scene's sensor/ISP, video link and motion
blur (what a Tello would stream); the clean writer (:func:`render_dataset`) is unchanged."""

from __future__ import annotations

from mirrorbench.dataset.sources import SENSOR, frame_source
from mirrorbench.dataset.writer import render_dataset


def render_realistic_dataset(scene, out_dir, renderer=None, **kwargs):
    """``render_dataset`` with the scene's sensor/ISP + video link (postprocess) and motion blur
    (a :class:`~mirrorbench.sensor.pipeline.MotionRenderer`), as the distributed path builds
    them (:func:`~mirrorbench.dataset.sources.frame_source`). ``kwargs`` go to
    ``render_dataset``; returns its path."""
    own = renderer is None
    if own:
        from mirrorbench.render.renderer import Renderer

        renderer = Renderer(scene)
    wrapped, pipeline, close = frame_source(SENSOR, scene, renderer)
    try:
        return render_dataset(scene, out_dir, postprocess=pipeline, renderer=wrapped, **kwargs)
    finally:
        close()
        if own:
            renderer.close()
