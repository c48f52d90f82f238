"""Sensor/ISP, video link and motion effects applied around the renderer.

Flat public API::

    encode_srgb8(linear_rgb)                 # THE clean encoding of a linear render -> uint8
    SensorPipeline(cfg, camera, seed)        # exposure/AE, Poisson-Gaussian noise, ADC, tone
    H264Link / JPEGLink / make_link / roundtrip / psnr     # the video link
    subframe_times / subframe_poses / row_weights / composite_rows / render_with_motion
    FramePipeline / make_postprocess(scene)  # render_dataset's postprocess hook
    MotionRenderer(renderer, blur, exposure)  # + motion blur / rolling shutter around a renderer
"""

from mirrorbench.config.sensor import BlurConfig, SensorConfig, VideoConfig
from mirrorbench.sensor.isp import SensorPipeline, encode_srgb8, srgb_eotf, srgb_oetf
from mirrorbench.sensor.motion import (composite_rows, render_with_motion, row_weights, subframe_poses,
                                       subframe_times)
from mirrorbench.sensor.pipeline import FramePipeline, MotionRenderer, make_postprocess
from mirrorbench.sensor.video import H264Link, JPEGLink, make_link, psnr, roundtrip

__all__ = ["BlurConfig", "SensorConfig", "VideoConfig", "SensorPipeline", "encode_srgb8", "srgb_oetf",
           "srgb_eotf", "composite_rows", "render_with_motion", "row_weights", "subframe_poses",
           "subframe_times", "FramePipeline", "MotionRenderer", "make_postprocess", "H264Link", "JPEGLink",
           "make_link", "psnr", "roundtrip"]
