"""Calibration stage: camera-IMU hand-eye (rotation of the camera in the body) and the
mirror-mount plane from a known floor board seen in the top view, with their rendered study.
"""

from __future__ import annotations

from mirrorbench.lazy_api import lazy_api

#: The public API: {name: module that defines it}, imported on first use.
_API = {'HandEyeResult': 'mirrorbench.calib.handeye',
 'MirrorPlane': 'mirrorbench.calib.mirror_calib',
 'calibrate_handeye': 'mirrorbench.calib.handeye',
 'calibrate_mirror': 'mirrorbench.calib.mirror_calib',
 'run_handeye_folder': 'mirrorbench.calib.pipeline',
 'run_mirror_folder': 'mirrorbench.calib.pipeline'}

__all__, __getattr__, __dir__ = lazy_api(__name__, _API)
