"""How a process turns a scene into dataset frames: which renderer it reuses and whether the
frames form a stateful sequence.

- :func:`effects_enabled`: the sensor/link/motion effects a scene switches on. None: a *clean*
  dataset, whose frame f depends only on (config, seed, f), so any frames can render anywhere in
  any order (frame batches). Any: a *sequence* (auto-exposure state, the H.264 GOP carry from
  frame to frame), rendered in order by one process from frame 0.
- :func:`frame_source`: ``(renderer to call, postprocess or None, close)`` for a scene: the bare
  renderer (clean), or the sensor/ISP + link pipeline and the motion-blur renderer wrapper exactly
  as :func:`mirrorbench.dataset.realistic.render_realistic_dataset` builds them (sequence).
- :class:`RendererCache`: one live :class:`~mirrorbench.render.renderer.Renderer` per process,
  reused for every scene with the same :func:`render_signature` (poses, motion, spp and seed are
  per-frame inputs and the sensor/ISP and link act after the render, so its kernels compile once),
  optionally behind a :class:`~mirrorbench.dataset.frame_store.LinearFrameStore`.
"""

from __future__ import annotations

import hashlib
import json

CLEAN, SENSOR = "clean", "sensor"


def effects_enabled(scene) -> list[str]:
    """The sensor/link/motion effects ``scene`` enables: any of 'sensor', 'video', 'motion'
    (empty: the clean sRGB encoding of the render)."""
    sensor = getattr(scene, "sensor", None)
    video = getattr(scene, "video", None)
    out = []
    if sensor is not None and sensor.enabled:
        out.append("sensor")
    if video is not None and video.codec != "none":
        out.append("video")
    if sensor is not None and sensor.blur.enabled:
        out.append("motion")
    return out


def source_kind(scene) -> str:
    """``"sensor"`` (a stateful sequence) when the scene enables an effect, else ``"clean"``."""
    return SENSOR if effects_enabled(scene) else CLEAN


def postprocess_name(kind: str):
    """The postprocess name a dataset of this kind records in its config (as the in-process
    path, which passes the pipeline object, records its class)."""
    if kind == CLEAN:
        return None
    from mirrorbench.sensor.pipeline import FramePipeline

    return FramePipeline.__qualname__


def render_signature(scene) -> str:
    """Hash of what a :class:`Renderer` bakes into its Mitsuba scene. Poses (rig, marker placement),
    motion and render settings are per-frame inputs, so sweep points differing only in those share
    one renderer (its kernels compile once)."""
    d = scene.to_dict()
    # the sensor/ISP and the video link act after the render; spp and seed are per-frame inputs,
    # the sampler, integrator and path depth are built into the Mitsuba scene
    for k in ("rig", "motion", "name", "description", "sensor", "video"):
        d.pop(k, None)
    d["render"] = {k: v for k, v in d.get("render", {}).items() if k not in ("spp", "seed", "frames", "exr")}
    for k in ("position_m", "yaw_deg", "tilt_deg"):
        d["marker"].pop(k, None)
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


class RendererCache:
    """Keeps the last Renderer and reuses it for a render-compatible scene (one live Mitsuba scene
    per process: building a second one while another lives makes the live one recompile).

    ``frame_store``: a directory; the renderer is then wrapped in a
    :class:`~mirrorbench.dataset.frame_store.LinearFrameStore` there, so scenes that differ only
    after the render (sensor/ISP, video link) share their frames across points and runs."""

    def __init__(self, frame_store=None):
        self.sig, self.renderer = None, None
        self.frame_store = frame_store

    def get(self, scene):
        sig = render_signature(scene)
        if sig != self.sig:
            self.close()
            from mirrorbench.render.renderer import Renderer

            r = Renderer(scene)
            if self.frame_store is not None:
                from mirrorbench.dataset.frame_store import LinearFrameStore

                r = LinearFrameStore(r, self.frame_store)
            self.renderer, self.sig = r, sig
        return self.renderer

    def close(self):
        if self.renderer is not None and hasattr(self.renderer, "close"):
            self.renderer.close()
        self.sig, self.renderer = None, None


def frame_source(kind: str, scene, renderer):
    """``(renderer_like, postprocess, close)`` for rendering ``scene``'s frames with ``renderer``.

    ``kind``: ``"clean"`` (the renderer itself, no postprocess) or ``"sensor"`` (the scene's
    sensor/ISP + video link as postprocess, and motion blur / rolling shutter through a
    :class:`~mirrorbench.sensor.pipeline.MotionRenderer` fed by the auto-exposure state).
    """
    if kind == CLEAN:
        return renderer, None, lambda: None
    if kind != SENSOR:
        raise ValueError(f"unknown frame source {kind!r}")
    from mirrorbench.config.sensor import SensorConfig
    from mirrorbench.sensor.pipeline import MotionRenderer, make_postprocess

    pipeline = make_postprocess(scene, camera=renderer.camera)
    blur = (getattr(scene, "sensor", None) or SensorConfig()).blur
    return MotionRenderer(renderer, blur, lambda: pipeline.exposure_time_s), pipeline, pipeline.close
