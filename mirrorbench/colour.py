"""The sRGB transfer curve (IEC 61966-2-1), defined once for every stage.

Values are relative: linear 1.0 = diffuse white, encoded in [0, 1]. Both functions keep the
input's float dtype (callers pick float32 or float64) and do not clip: callers clip as they need.
"""

from __future__ import annotations

import numpy as np


def srgb_oetf(x: np.ndarray) -> np.ndarray:
    """Linear [0, 1] -> sRGB-encoded [0, 1] (the camera-side transfer curve)."""
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def srgb_eotf(v: np.ndarray) -> np.ndarray:
    """sRGB-encoded [0, 1] -> linear [0, 1] (inverse of :func:`srgb_oetf`)."""
    return np.where(v <= 0.04045, v / 12.92, np.power((v + 0.055) / 1.055, 2.4))
