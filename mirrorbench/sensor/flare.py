"""Veiling glare: light the lens scatters (inter-reflections, the barrel, haze on the elements) that
lands far from where it should, fogging the shadows (ISO 9358 calls its integral the veiling glare
index). Modelled as its far tail: a fraction ``g`` of the frame's light spread evenly,
``E' = (1 - g) E + g mean(E)`` per colour channel, which conserves the light. Linear images.
"""

from __future__ import annotations

import numpy as np


def veiling_glare(linear: np.ndarray, fraction: float) -> np.ndarray:
    """Linear (H, W[, C]) irradiance with a fraction ``fraction`` of each channel's light spread
    evenly over the frame; float32."""
    a = np.asarray(linear, dtype=np.float32)
    if fraction <= 0:
        return a
    mean = a.reshape(-1, a.shape[2]).mean(axis=0) if a.ndim == 3 else a.mean()
    return ((1.0 - fraction) * a + fraction * mean).astype(np.float32)
