"""The ISP's noise reduction and sharpening, on the normalised raw signal ``s`` in [0, 1].

Noise model (the sensor's, :mod:`mirrorbench.sensor.isp`): ``var(s) = a s + b`` with
``a`` = full-scale fraction per electron and ``b`` the read and quantisation noise (in s units^2),
times the noise gain of whatever filtered the raw signal before (demosaicing). The generalised
Anscombe transform ``T(s) = 2 / a sqrt(a s + 3/8 a^2 + b)`` makes it unit-variance noise
(Starck, Murtagh & Bijaoui 1998; Makitalo & Foi 2013 for its inverse), so one range sigma serves
every grey level -- as an ISP's noise profile per gain does.

- spatial: a bilateral filter (OpenCV) on ``T(s)`` with range sigma ``strength`` (noise sigmas)
  and spatial sigma ``radius`` (pixels): flat areas are averaged, a step of many sigmas is kept;
- temporal: a running mean ``y_t = y_{t-1} + w (x_t - y_{t-1})`` on ``T(s)``, reset per pixel where
  the frame changed by more than ``threshold`` noise sigmas (motion);
- sharpening: an unsharp mask on luma after the tone curve.
"""

from __future__ import annotations

import numpy as np


def anscombe(s: np.ndarray, a: float, b: float) -> np.ndarray:
    """Generalised Anscombe transform of ``s`` (var(s) = a s + b) -> unit-variance noise."""
    return (2.0 / a) * np.sqrt(np.maximum(a * s + 0.375 * a * a + b, 0.0))


def inverse_anscombe(t: np.ndarray, a: float, b: float) -> np.ndarray:
    """Algebraic inverse of :func:`anscombe`."""
    return ((a * t / 2.0) ** 2 - 0.375 * a * a - b) / a


def bilateral(s: np.ndarray, a: float, b: float, strength: float, radius_px: float) -> np.ndarray:
    """Spatial NR of ``s`` (H, W[, C]) float: bilateral filter on the variance-stabilised signal,
    per channel; float32."""
    import cv2

    if strength <= 0:
        return np.asarray(s, dtype=np.float32)
    t = anscombe(np.asarray(s, dtype=np.float64), a, b).astype(np.float32)
    d = int(2 * np.ceil(2 * radius_px) + 1)
    chans = [t] if t.ndim == 2 else [t[..., c] for c in range(t.shape[2])]
    out = [cv2.bilateralFilter(np.ascontiguousarray(c), d, float(strength), float(radius_px),
                               borderType=cv2.BORDER_REFLECT) for c in chans]
    r = out[0] if t.ndim == 2 else np.stack(out, axis=-1)
    return inverse_anscombe(r.astype(np.float64), a, b).astype(np.float32)


class TemporalNR:
    """Recursive temporal noise reduction along one sequence (state: the previous output)."""

    def __init__(self, weight: float, threshold: float):
        self.weight, self.threshold = float(weight), float(threshold)
        self.reset()

    def reset(self) -> None:
        self._prev = None

    def __call__(self, s: np.ndarray, a: float, b: float) -> np.ndarray:
        if self.weight >= 1.0:
            return np.asarray(s, dtype=np.float32)
        t = anscombe(np.asarray(s, dtype=np.float64), a, b)
        if self._prev is None or self._prev.shape != t.shape:
            y = t
        else:
            step = t - self._prev
            y = np.where(np.abs(step) > self.threshold, t, self._prev + self.weight * step)
        self._prev = y
        return inverse_anscombe(y, a, b).astype(np.float32)


def unsharp_luma(rgb: np.ndarray, amount: float, sigma_px: float) -> np.ndarray:
    """Unsharp mask on the BT.601 luma of encoded RGB in [0, 1] (chroma untouched); float32."""
    import cv2

    x = np.asarray(rgb, dtype=np.float32)
    if amount <= 0:
        return x
    y = x @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
    detail = y - cv2.GaussianBlur(y, (0, 0), float(sigma_px), borderType=cv2.BORDER_REFLECT)
    return x + amount * detail[..., None]
