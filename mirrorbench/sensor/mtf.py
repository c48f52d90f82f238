"""The lens, pixel and demosaic transfer functions of the Tello camera, applied in frequency space.

A rendered pixel is the scene radiance integrated over one stream pixel (the render's box
reconstruction filter): the area average of the ~2.03 x 2.03 native pixels that the ISP's
crop-and-scale merges into one stream pixel. What the box does not model is multiplied onto the
image's spectrum here (frequencies ``f`` in cycles per stream pixel, ``rho = |f|``):

- diffraction of the circular pupil at f-number ``N`` (incoherent, aberration-free):
  ``OTF = 2/pi (acos(v) - v sqrt(1 - v^2))``, ``v = rho / rho_c``, cutoff
  ``rho_c = p / (lambda N)`` (``p`` the stream pixel pitch on the sensor) -- Goodman,
  *Introduction to Fourier Optics*, 3rd ed., eq. 6-31;
- the lens's residual aberrations as a Gaussian PSF of standard deviation ``sigma``:
  ``exp(-2 pi^2 sigma^2 rho^2)``;
- the native pixel's aperture, a square of side ``a = fill x native pitch``:
  ``sinc(a f_x) sinc(a f_y)``;
- bilinear demosaicing of the BGGR mosaic at native pitch, averaged over the sites one stream
  pixel merges (green: half the sites measured, half the mean of their 4 neighbours; red/blue: a
  quarter measured, a quarter the mean of the 2 horizontal, a quarter of the 2 vertical and a
  quarter of the 4 diagonal neighbours): with ``c_x = cos(2 pi f_x / b)``, ``b`` native pixels per
  stream pixel (linear), ``G = 1/2 + (c_x + c_y) / 4`` and ``R = B = (1 + c_x)(1 + c_y) / 4``.

Multiplying the spectrum of a box-sampled image by a continuous OTF ignores the image's aliased
content above Nyquist (the render's box filter leaves some): against the exact convolution of a
sampled step this errs by up to ~1 % of the step at the edge (tests/test_image_formation.py).

The first three act on light before it becomes charge (:func:`apply_optics`, before the noise);
demosaicing acts on the noisy raw signal (:func:`apply_demosaic`, after it). Images are float
(H, W) or (H, W, C); they are padded by reflection (:data:`PAD_PX`) so the FFT's periodic
boundary does not wrap one edge of the frame onto the other.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy import fft as sp_fft

#: Reflection padding (stream pixels) around the frame before the FFT: wider than any PSF here.
PAD_PX = 16


def _freq_grid(h: int, w: int):
    fy = np.fft.fftfreq(h)[:, None]
    fx = np.fft.rfftfreq(w)[None, :]
    return fx, fy


def diffraction_otf(rho: np.ndarray, cutoff: float) -> np.ndarray:
    """Diffraction-limited OTF of a circular pupil; ``rho`` and ``cutoff`` in the same units."""
    v = np.clip(np.asarray(rho, dtype=float) / cutoff, 0.0, 1.0)
    return (2.0 / np.pi) * (np.arccos(v) - v * np.sqrt(1.0 - v * v))


def gaussian_otf(rho: np.ndarray, sigma: float) -> np.ndarray:
    """OTF of a Gaussian PSF of standard deviation ``sigma`` (length units of 1 / ``rho``)."""
    return np.exp(-2.0 * np.pi**2 * sigma**2 * np.asarray(rho, dtype=float) ** 2)


def pixel_aperture_otf(fx: np.ndarray, fy: np.ndarray, side: float) -> np.ndarray:
    """OTF of a square pixel aperture of ``side`` (stream pixels): ``sinc(a fx) sinc(a fy)``."""
    return np.sinc(side * fx) * np.sinc(side * fy)


def demosaic_otf(fx: np.ndarray, fy: np.ndarray, binning: float) -> tuple[np.ndarray, np.ndarray]:
    """(green, red/blue) mean transfer of bilinear BGGR demosaicing at native pitch, frequencies in
    cycles per stream pixel, ``binning`` native pixels per stream pixel (linear)."""
    cx = np.cos(2 * np.pi * fx / binning)
    cy = np.cos(2 * np.pi * fy / binning)
    g = 0.5 + (cx + cy) / 4.0
    rb = (1.0 + cx) * (1.0 + cy) / 4.0
    return g, rb


def optics_otf(h: int, w: int, *, f_number: float, wavelength_m: float, stream_pitch_m: float,
               aberration_sigma_m: float, pixel_side_m: float, diffraction: bool = True) -> np.ndarray:
    """(h, w // 2 + 1) OTF of diffraction x aberration x pixel aperture on an h x w grid."""
    fx, fy = _freq_grid(h, w)
    rho = np.hypot(fx, fy)
    otf = np.ones((h, w // 2 + 1))
    if diffraction:
        otf = otf * diffraction_otf(rho, stream_pitch_m / (wavelength_m * f_number))
    if aberration_sigma_m > 0:
        otf = otf * gaussian_otf(rho, aberration_sigma_m / stream_pitch_m)
    if pixel_side_m > 0:
        otf = otf * pixel_aperture_otf(fx, fy, pixel_side_m / stream_pitch_m)
    return otf


def filter_image(img: np.ndarray, otfs) -> np.ndarray:
    """Multiply each channel's spectrum by its OTF. ``otfs``: a callable ``(h, w) -> OTF or list
    of per-channel OTFs`` evaluated on the padded grid. Returns float32 of ``img``'s shape."""
    a = np.asarray(img, dtype=np.float32)
    squeeze = a.ndim == 2
    if squeeze:
        a = a[..., None]
    pad = min(PAD_PX, a.shape[0] - 1, a.shape[1] - 1)
    p = np.pad(a, ((pad, pad), (pad, pad), (0, 0)), mode="reflect") if pad > 0 else a
    h, w = p.shape[:2]
    o = otfs(h, w)
    per_channel = isinstance(o, (list, tuple))
    out = np.empty_like(a)
    # float32 FFTs over the two image axes of all channels at once (scipy's pocketfft)
    f = sp_fft.rfft2(np.ascontiguousarray(np.moveaxis(p, 2, 0)), axes=(1, 2))
    f *= np.stack([np.asarray(oc, dtype=np.float32) for oc in o]) if per_channel else np.asarray(o, np.float32)
    r = sp_fft.irfft2(f, s=(h, w), axes=(1, 2))
    out[...] = np.moveaxis(r[:, pad:pad + a.shape[0], pad:pad + a.shape[1]], 0, 2)
    return out[..., 0] if squeeze else out


@lru_cache(maxsize=16)
def _optics_otf_cached(h, w, items):
    return optics_otf(h, w, **dict(items)).astype(np.float32)


@lru_cache(maxsize=16)
def _demosaic_otfs_cached(h, w, binning):
    fx, fy = _freq_grid(h, w)
    g, rb = demosaic_otf(fx, fy, binning)
    return [rb.astype(np.float32), g.astype(np.float32), rb.astype(np.float32)]


def apply_optics(img: np.ndarray, **otf_kwargs) -> np.ndarray:
    """Linear image (irradiance at the sensor) blurred by diffraction, aberration and the native
    pixel aperture (keyword arguments of :func:`optics_otf`)."""
    items = tuple(sorted(otf_kwargs.items()))
    return filter_image(img, lambda h, w: _optics_otf_cached(h, w, items))


def apply_demosaic(img: np.ndarray, binning: float) -> np.ndarray:
    """Raw RGB (H, W, 3) after bilinear demosaicing at native pitch (per-channel mean transfer)."""
    return filter_image(img, lambda h, w: _demosaic_otfs_cached(h, w, float(binning)))
