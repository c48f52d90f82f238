"""Calibration stage: camera-IMU hand-eye (rotation of the camera in the body) and the
mirror-mount plane from a known floor board seen in the top view, with their rendered study.
"""

from __future__ import annotations

import importlib

#: The public API: {name: module that defines it}. Imported on first use (PEP 562), so
#: ``import mirrorbench.calib`` stays cheap and no import cycle can form through this file.
_API = {'HandEyeResult': 'mirrorbench.calib.handeye',
 'MirrorPlane': 'mirrorbench.calib.mirror_calib',
 'calibrate_handeye': 'mirrorbench.calib.handeye',
 'calibrate_mirror': 'mirrorbench.calib.mirror_calib',
 'run_handeye_folder': 'mirrorbench.calib.pipeline',
 'run_mirror_folder': 'mirrorbench.calib.pipeline'}

__all__ = sorted(_API)


def __getattr__(name):
    if name in _API:
        return getattr(importlib.import_module(_API[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + __all__)
