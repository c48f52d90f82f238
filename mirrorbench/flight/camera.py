"""The simulated Tello camera in the control loop: a frame from the drone's true pose.

Two frame sources behind one :class:`CameraLoop`:

- ``render`` (the default): the project's renderer at the flight resolution
  (:class:`mirrorbench.render.renderer.Renderer` of the scene at ``camera.scale = scale``), motion
  blur from the drone's own velocity and rates plus rotor vibration
  (:func:`mirrorbench.sensor.motion.render_with_motion`), then the sensor/ISP and the video link
  (:class:`mirrorbench.sensor.pipeline.FramePipeline`, H.264 by default). Output: BGR uint8.
- ``synthetic`` (fast tests, no Mitsuba): the exact ground truth
  (:func:`mirrorbench.dataset.groundtruth.frame_ground_truth`) tells where the marker's outer
  corners fall in each view; every view that sees the whole marker gets the marker texture
  warped onto a textured background (:mod:`mirrorbench.detect.synthetic`) plus Gaussian noise.
  Output: gray uint8. Perfectly sharp and lit: it tests the loop, not the perception.

The latency FIFO (frames delivered ``latency_s`` + jitter after capture) lives in
:class:`mirrorbench.flight.sim.SimTello`; this module only makes images.

Frames: ``T_world_body`` body FRD -> world; velocities in the body frame (FRD, m/s), rates in
deg/s (roll, pitch, yaw rates).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np

from mirrorbench.config.schema import spec
from mirrorbench.errors import ConfigError
from mirrorbench.markers import marker_model
from mirrorbench.optics import camera_model, camera_mount, mirror_model

FRAME_SOURCES = ("render", "synthetic")


@dataclass(frozen=True)
class CameraLoopConfig:
    """``[fidelity]``: how the simulated camera renders and streams (defaults: module docstring)."""

    frames: str = spec("render", choices=FRAME_SOURCES, doc="render (Mitsuba) or synthetic (pasted marker)")
    scale: float = spec(0.5, lo=0.05, hi=1.0,
                        doc="camera.scale: 0.5 = 480x360. Chosen so a landing costs ~2 min of CPU on 2 cores")
    spp: int = spec(4, lo=1, hi=1024, doc="samples per pixel of a flight frame")
    control_hz: float = spec(10.0, lo=1.0, hi=30.0,
                             doc="control ticks per second; one frame is captured per tick (the Tello "
                                 "streams 30 fps; the authors' loop rate is unpublished)")
    blur: bool = spec(True, doc="motion blur from the drone's velocity/rates and rotor vibration")
    blur_subframes: int = spec(2, lo=1, hi=64, doc="sub-frame poses per exposure (each gets spp/n samples)")
    vibration_deg: float = spec(0.05, lo=0.0, hi=5.0,
                                doc="rotor vibration, angular amplitude: the realism experiment's all-effects value")
    vibration_m: float = spec(0.001, lo=0.0, hi=0.05, doc="rotor vibration, linear amplitude (as above)")
    vibration_hz: float = spec(200.0, lo=0.0, hi=2000.0, doc="rotor rate of a hovering micro drone")
    sensor: bool = spec(True, doc="the sensor/ISP model (auto exposure, noise, ADC) of the scene's [sensor]")
    video: str = spec("h264", choices=("h264", "jpeg", "none"), doc="the video link")
    latency_s: float = spec(0.3, lo=0.0, hi=5.0, doc="capture -> ground station; DJITelloPy #77 reports 0.3-1 s")
    latency_jitter_s: float = spec(0.05, lo=0.0, hi=2.0, doc="uniform extra latency (assumption)")
    blocking_frame_hz: float = spec(2.0, lo=0.1, hi=30.0,
                                    doc="frames captured while a blocking SDK command runs (the strategy "
                                        "does not consume them; they keep the stream alive)")
    processing_s: float = spec(0.03, lo=0.0, hi=1.0,
                               doc="ground-station detect+control time before the rc goes out (assumption)")
    synthetic_noise: float = spec(3.0, lo=0.0, hi=50.0, doc="synthetic frames: Gaussian noise, gray levels")


class CameraLoop:
    """Makes the frame the Tello's camera would stream at a body pose (see the module docstring).

    Parameters
    ----------
    scene : Scene (full resolution; ``cfg.scale`` is applied here).
    cfg : CameraLoopConfig
    seed : seeds the sensor noise, the vibration phases and the renders.
    renderer : an existing Renderer of ``flight_scene(scene, cfg)`` to reuse (Monte Carlo).
    """

    def __init__(self, scene, cfg: CameraLoopConfig | None = None, seed: int = 0, renderer=None):
        self.cfg = cfg or CameraLoopConfig()
        self.seed = int(seed)
        self.scene = flight_scene(scene, self.cfg)
        self.camera = camera_model(self.scene)
        self.mirror_geometry = mirror_model(self.scene).geometry(camera_mount(self.scene))
        self.marker = marker_model(self.scene)
        self.renderer = None
        self._own_renderer = False
        self.pipeline = None
        if self.cfg.frames == "render":
            from mirrorbench.config.sensor import VideoConfig
            from mirrorbench.sensor.pipeline import FramePipeline

            if renderer is None:
                from mirrorbench.render.renderer import Renderer

                renderer, self._own_renderer = Renderer(self.scene), True
            if (renderer.camera.width, renderer.camera.height) != (self.camera.width, self.camera.height):
                raise ConfigError("fidelity", "scale", self.cfg.scale,
                                  f"the reused renderer's resolution {renderer.camera.width}x{renderer.camera.height}")
            self.renderer = renderer
            v = self.scene.video
            gop = max(1, int(round(self.cfg.control_hz)))
            # bits per frame as the real 30 fps stream (fps 30), an IDR every second of flight
            video = VideoConfig(codec=self.cfg.video, bitrate_bps=v.bitrate_bps, scale_bitrate=True,
                                gop_frames=gop, fps=30, preset=v.preset, profile=v.profile,
                                jpeg_quality=v.jpeg_quality)
            sensor = dataclasses.replace(self.scene.sensor, enabled=self.cfg.sensor)
            self.pipeline = FramePipeline(sensor, video, camera=self.camera, seed=self.seed)
        else:
            from mirrorbench.detect.synthetic import background

            self._bg = background(self.camera.width, self.camera.height, level=140, noise=0.0,
                                  seed=self.seed, gradient=25.0).astype(np.float32)
            self._rng = np.random.default_rng([self.seed, 0x5F])

    # ------------------------------------------------------------------ frames
    def capture(self, T_world_body, index: int, v_body_mps=(0.0, 0.0, 0.0), rates_dps=(0.0, 0.0, 0.0),
                T_world_marker=None) -> np.ndarray:
        """The streamed image at this pose: BGR uint8 (render) or gray uint8 (synthetic)."""
        if self.cfg.frames == "synthetic":
            return self._synthetic(T_world_body, T_world_marker)
        from mirrorbench.dataset.writer import _render_seed
        from mirrorbench.config.sensor import BlurConfig
        from mirrorbench.sensor.motion import render_with_motion

        c = self.cfg
        seed = _render_seed(self.seed, index)
        if c.blur:
            blur = BlurConfig(enabled=True, subframes=c.blur_subframes,
                              velocity_mps=[float(x) for x in v_body_mps],
                              angular_rate_dps=[float(x) for x in rates_dps], vibration_deg=c.vibration_deg,
                              vibration_m=c.vibration_m, vibration_hz=c.vibration_hz)
            rng = np.random.default_rng([int(seed), 0xB1])
            rgb = render_with_motion(self.renderer, T_world_body, blur, self.pipeline.exposure_time_s,
                                     T_world_marker=T_world_marker, spp=c.spp, seed=seed, rng=rng)
        else:
            rgb = self.renderer.render(T_world_body, T_world_marker, spp=c.spp, seed=seed)
        img = self.pipeline(rgb, index)
        return cv2.cvtColor(img, cv2.COLOR_RGB2BGR)

    def _synthetic(self, T_world_body, T_world_marker=None) -> np.ndarray:
        from mirrorbench.dataset.groundtruth import frame_ground_truth
        from mirrorbench.detect.synthetic import paste_marker

        img = self._bg + self._rng.normal(0.0, self.cfg.synthetic_noise, self._bg.shape).astype(np.float32)
        img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
        recs = frame_ground_truth(self.scene, T_world_body, T_world_marker, camera=self.camera)
        for view in ("mirror", "forward"):
            outer = next(r for r in recs if r["view"] == view and r["marker"] == "outer")
            inner = next((r for r in recs if r["view"] == view and r["marker"] == "inner"), None)
            seen = outer["in_view"] or (inner is not None and inner["in_view"])
            if not seen or not np.isfinite(outer["corners_px"]).all():
                continue
            pasted = paste_marker(img, outer["corners_px"], self.marker, supersample=2)
            img = np.where(self._view_mask[view], pasted, img)  # the marker only where this view images
        return img

    @property
    def _view_mask(self) -> dict:
        if not hasattr(self, "_masks"):
            h, w = self.camera.height, self.camera.width
            if self.mirror_geometry is not None and self.mirror_geometry.enabled:
                rows = self.mirror_geometry.split_rows(self.camera)
                rows = np.where(np.isfinite(rows), rows, -1.0)
            else:
                rows = np.full(w, -1.0)
            vv = np.arange(h, dtype=float)[:, None]
            mirror = vv < rows[None, :]
            self._masks = {"mirror": mirror, "forward": ~mirror}
        return self._masks

    def close(self) -> None:
        if self.pipeline is not None:
            self.pipeline.close()
        if self._own_renderer and self.renderer is not None:
            self.renderer.close()
        self.renderer = None


def flight_scene(scene, cfg: CameraLoopConfig):
    """The scene as flown: ``camera.scale`` set; the marker's motion jitter off (the dynamics move
    the drone). The sensor and link are switched by ``cfg`` in :class:`CameraLoop`."""
    return scene.with_overrides({"camera.scale": float(cfg.scale), "motion.jitter_position_m": 0.0,
                                 "motion.jitter_angle_deg": 0.0})
