"""Sensor + ISP model applied to a linear render: exposure, Poisson-Gaussian noise, ADC, tone curve.

Signal chain (per output pixel and colour channel)::

    linear render L  --vignetting V(u,v)-->  irradiance E = L * V
    optics           E -> lens and pixel MTF ([sensor.mtf], mtf.py) -> veiling glare ([sensor.flare])
    electrons        e = E * k_e      (k_e: e- per unit L)
    shot noise       e ~ Poisson(e), then clipped at the full well FW
    read noise       e += N(0, r^2)
    ADC              DN = e * g + black,   g = gain * (2^bits - 1 - black) / FW   [DN/e-]
                     rounded to integers and clipped to [0, 2^bits - 1]
    ISP              s = (DN - black) / (2^bits - 1 - black)  ->  demosaic transfer  ->  temporal and
                     spatial NR  ->  black offset s' = (s - o) / (1 - o)  ->  tone curve  ->
                     sharpening  ->  uint8                                   ([sensor.isp], denoise.py)

so in DN the noise variance is ``g^2 (mean_e + r^2)`` (+ 1/12 from rounding).

Exposure ``k_e`` (electrons per unit linear render value):

- ``unit``: ``k_e = exposure_scale * FW`` at gain 1: a linear value of 1.0 (x exposure_scale) is
  exactly full scale, as in the clean encoding.
- ``fixed`` / ``auto``: ``k_e = K_rad * t`` with the radiometric constant (camera equation for
  an on-axis pixel, Mitsuba radiance per channel taken as in-band W sr^-1 m^-2)
  ``K_rad = pi * tau / (4 N^2) * A_pix * QE * lambda / (h c)``  [e- s^-1 per unit radiance],
  ``A_pix`` the native pixel area times the native pixels averaged per output pixel. Default
  Tello values give K_rad = 9.4e5 e-/s and an effective full well of 10.2 ke-: at 10 ms a
  radiance of 1.0 is ~0.9 of full scale.

Native pixels averaged per output pixel (``b``) act as one pixel with full well ``b * FW`` and
read noise ``sqrt(b) * r``. Noise is seeded by ``(seed, frame_index)`` (numpy Generator).

The clean encoding of a render is :func:`encode_srgb8` (the ONE place that defines it); with
every effect off, :class:`SensorPipeline` returns exactly that.
"""

from __future__ import annotations

import math

import numpy as np

from mirrorbench import colour as _colour
from mirrorbench.errors import InputError
from mirrorbench.config.sensor import SensorConfig
from mirrorbench.sensor.denoise import TemporalNR, bilateral, unsharp_luma
from mirrorbench.sensor.flare import veiling_glare
from mirrorbench.sensor.mtf import apply_demosaic, apply_optics, demosaic_otf

PLANCK_J_S = 6.62607015e-34
LIGHT_SPEED_M_S = 299792458.0
#: Rec. 709 / sRGB luma weights on linear RGB (AE metering).
LUMA_WEIGHTS = np.array([0.2126, 0.7152, 0.0722])


# --------------------------------------------------------------------------- tone curves
def srgb_oetf(x: np.ndarray) -> np.ndarray:
    """sRGB transfer function (IEC 61966-2-1) of linear values in [0, 1] -> encoded [0, 1]."""
    x = np.clip(np.asarray(x, dtype=np.float32), 0.0, 1.0)
    return _colour.srgb_oetf(x).astype(np.float32)


def srgb_eotf(v: np.ndarray) -> np.ndarray:
    """Inverse of :func:`srgb_oetf`: encoded [0, 1] -> linear [0, 1]."""
    v = np.clip(np.asarray(v, dtype=np.float32), 0.0, 1.0)
    return _colour.srgb_eotf(v).astype(np.float32)


def _to_uint8(v: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(v * 255.0), 0, 255).astype(np.uint8)


def encode_srgb8(linear_rgb: np.ndarray) -> np.ndarray:
    """THE clean encoding of a linear render: clip to [0, 1], sRGB OETF, round to uint8.

    Parameters
    ----------
    linear_rgb : (H, W, 3) or (H, W) float array, linear RGB (1.0 = white).

    Returns
    -------
    uint8 array of the same shape, channel order unchanged (RGB in, RGB out).
    """
    a = np.asarray(linear_rgb)
    if a.ndim not in (2, 3) or not np.issubdtype(a.dtype, np.floating):
        raise InputError(f"encode_srgb8: expected a float (H, W[, 3]) image, got {a.dtype} {a.shape}")
    return _to_uint8(srgb_oetf(np.nan_to_num(a, nan=0.0, posinf=1.0, neginf=0.0)))


def tone_curve(s: np.ndarray, cfg: SensorConfig) -> np.ndarray:
    """Normalised sensor signal s in [0, 1] -> encoded [0, 1] float32 (the configured tone curve)."""
    if cfg.tone == "srgb":
        return srgb_oetf(s)
    s = np.clip(np.asarray(s, dtype=np.float32), 0.0, 1.0)
    if cfg.tone == "gamma":
        return np.power(s, np.float32(1.0 / cfg.gamma))
    return s


def apply_tone(s: np.ndarray, cfg: SensorConfig) -> np.ndarray:
    """Normalised sensor signal s in [0, 1] -> uint8 through the configured tone curve."""
    return _to_uint8(tone_curve(s, cfg))


# --------------------------------------------------------------------------- physics helpers
def radiometric_e_per_s(cfg: SensorConfig) -> float:
    """Electrons per second per unit linear render value (per output pixel, on axis)."""
    photon_j = PLANCK_J_S * LIGHT_SPEED_M_S / cfg.wavelength_m
    area = cfg.pixel_pitch_m**2 * cfg.pixels_per_stream_pixel
    return math.pi * cfg.lens_transmission / (4.0 * cfg.f_number**2) * area * cfg.quantum_efficiency / photon_j


def effective_full_well_e(cfg: SensorConfig) -> float:
    """Full well of one output pixel (native full well x native pixels averaged), e-."""
    return cfg.full_well_e * cfg.pixels_per_stream_pixel


def effective_read_noise_e(cfg: SensorConfig) -> float:
    """Read noise of one output pixel, e- rms (adds in quadrature over averaged pixels)."""
    return cfg.read_noise_e * math.sqrt(cfg.pixels_per_stream_pixel)


def dn_per_electron(cfg: SensorConfig, gain: float) -> float:
    """Conversion gain at analog ``gain``: DN per electron of one output pixel."""
    return gain * (2**cfg.adc_bits - 1 - cfg.black_level_dn) / effective_full_well_e(cfg)


def vignetting_map(cfg: SensorConfig, height: int, width: int, camera=None) -> np.ndarray | None:
    """Relative illumination V (H, W) float32 in (0, 1], or None for ``vignetting = 'none'``.

    ``cos4``: natural vignetting cos^4(theta) of the ray angle theta from the optical axis
    (the camera's distortion included); ``poly``: 1 + a2 r^2 + a4 r^4, r = distance from the
    principal point over the half-diagonal. ``camera`` defaults to the Tello scaled to the image.
    """
    if cfg.vignetting == "none":
        return None
    if camera is None or (camera.width, camera.height) != (width, height):
        from mirrorbench.optics.camera import CameraModel

        base = camera if camera is not None else CameraModel.tello()
        camera = base.scaled(width / base.width) if (base.width, base.height) != (width, height) else base
    vs, us = np.mgrid[0:height, 0:width].astype(float)
    if cfg.vignetting == "cos4":
        rays = camera.pixel_rays(np.stack([us.ravel(), vs.ravel()], axis=1))
        V = rays[:, 2].reshape(height, width) ** 4
    else:
        a2, a4 = cfg.vignetting_poly
        r2 = ((us - camera.cx) ** 2 + (vs - camera.cy) ** 2) / ((width / 2.0) ** 2 + (height / 2.0) ** 2)
        V = 1.0 + a2 * r2 + a4 * r2**2
    return np.clip(V, 1e-6, 1.0).astype(np.float32)


def frame_rng(seed: int, frame_index: int) -> np.random.Generator:
    """The noise generator of one frame: deterministic in (seed, frame_index)."""
    return np.random.default_rng([int(seed), int(frame_index), 0x5E5])


def mosaic_bggr(rgb: np.ndarray) -> np.ndarray:
    """BGGR Bayer mosaic (H, W) of an (H, W, 3) RGB array: B at (0, 0), R at (1, 1)."""
    m = np.empty(rgb.shape[:2], dtype=rgb.dtype)
    m[0::2, 0::2] = rgb[0::2, 0::2, 2]
    m[0::2, 1::2] = rgb[0::2, 1::2, 1]
    m[1::2, 0::2] = rgb[1::2, 0::2, 1]
    m[1::2, 1::2] = rgb[1::2, 1::2, 0]
    return m


def demosaic_bggr(mosaic_u16: np.ndarray) -> np.ndarray:
    """OpenCV bilinear demosaic of a BGGR uint16 mosaic -> (H, W, 3) RGB uint16.

    OpenCV names Bayer patterns by a shifted 2x2 tile: a BGGR sensor is ``COLOR_BayerRG2RGB``.
    """
    import cv2

    return cv2.cvtColor(mosaic_u16, cv2.COLOR_BayerRG2RGB)


# --------------------------------------------------------------------------- the pipeline
class SensorPipeline:
    """Stateful sensor + ISP for one sequence (auto-exposure carries state between frames).

    Parameters
    ----------
    cfg : SensorConfig
    camera : CameraModel, optional; used for vignetting (cos^4 through the real lens model).
    seed : int; noise is drawn from ``frame_rng(seed, frame_index)``.

    Call ``pipeline(linear_rgb, frame_index) -> uint8 RGB`` (the ``postprocess`` hook of
    ``render_dataset``). Frames of a sequence must arrive in order; a frame index that does not
    follow the previous one restarts the auto-exposure (converged on that frame).
    """

    def __init__(self, cfg: SensorConfig | None = None, camera=None, seed: int = 0):
        self.cfg = cfg or SensorConfig()
        self.camera = camera
        self.seed = int(seed)
        self.k_rad = radiometric_e_per_s(self.cfg)
        self.fw_e = effective_full_well_e(self.cfg)
        self.read_e = effective_read_noise_e(self.cfg)
        self.binning = math.sqrt(self.cfg.pixels_per_stream_pixel)
        self._vmap = {}
        self._noise_gain = None
        self._temporal = TemporalNR(self.cfg.isp.temporal_weight, self.cfg.isp.temporal_threshold)
        self.reset()

    # ------------------------------------------------------------------ exposure state
    def reset(self) -> None:
        """Forget the auto-exposure state and the frame order."""
        self._last_index = None
        self._log_E = None       # log of the normalised exposure of the next frame (fraction of FS per unit L)
        self.last_info: dict = {}
        self._temporal.reset()

    def _split_exposure(self, E: float) -> tuple[float, float]:
        """Normalised exposure E (full-scale fraction per unit L) -> (exposure time s, analog gain)."""
        c = self.cfg
        need = E * self.fw_e / self.k_rad  # seconds at gain 1
        t = min(max(need, c.ae_min_exposure_s), c.ae_max_exposure_s)
        gain = min(max(need / t, 1.0), c.ae_max_gain)
        return t, gain

    def _exposure_bounds(self) -> tuple[float, float]:
        c = self.cfg
        return (c.ae_min_exposure_s * self.k_rad / self.fw_e,
                c.ae_max_exposure_s * c.ae_max_gain * self.k_rad / self.fw_e)

    def _metered(self, linear: np.ndarray, V) -> float:
        lum = linear @ LUMA_WEIGHTS.astype(np.float32) if linear.ndim == 3 else linear
        if V is not None:
            lum = lum * V
        return float(np.mean(lum))

    def current_exposure(self, linear=None, V=None) -> tuple[float, float, float]:
        """(k_e electrons per unit L, exposure time s, analog gain) for the next frame."""
        c = self.cfg
        if c.exposure == "unit":
            return c.exposure_scale * self.fw_e, float("nan"), 1.0
        if c.exposure == "fixed":
            return self.k_rad * c.exposure_time_s, c.exposure_time_s, c.analog_gain
        if self._log_E is None:  # AE converged on this frame before recording started
            lo, hi = self._exposure_bounds()
            m = self._metered(linear, V) if linear is not None else c.ae_target
            self._log_E = math.log(min(max(c.ae_target / max(m, 1e-12), lo), hi))
        t, gain = self._split_exposure(math.exp(self._log_E))
        return self.k_rad * t, t, gain

    @property
    def exposure_time_s(self) -> float:
        """Exposure time of the next frame (for motion blur); the fixed value before any frame."""
        c = self.cfg
        if c.exposure == "auto" and self._log_E is not None:
            return self._split_exposure(math.exp(self._log_E))[0]
        return c.exposure_time_s

    def _ae_update(self, metered: float) -> None:
        c = self.cfg
        lo, hi = self._exposure_bounds()
        target = math.log(min(max(c.ae_target / max(metered, 1e-12), lo), hi))
        alpha = 1.0 if c.ae_time_constant_frames == 0 else 1.0 - math.exp(-1.0 / c.ae_time_constant_frames)
        self._log_E = self._log_E + alpha * (target - self._log_E)

    # ------------------------------------------------------------------ the chain
    def _vignetting(self, h: int, w: int):
        if (h, w) not in self._vmap:
            self._vmap[(h, w)] = vignetting_map(self.cfg, h, w, self.camera)
        return self._vmap[(h, w)]

    def expose(self, linear_rgb: np.ndarray, frame_index: int = 0) -> np.ndarray:
        """Linear render (H, W, 3) -> raw sensor signal in DN, float64 (H, W, 3).

        With ``bayer = true`` the noise is drawn on the BGGR mosaic and the result is the OpenCV
        demosaic. ``self.last_info`` records the exposure used (k_e, t, gain, DN per e-).
        """
        c = self.cfg
        L = np.asarray(linear_rgb, dtype=np.float32)
        if L.ndim != 3 or L.shape[2] != 3:
            raise InputError(f"sensor: expected a linear RGB image (H, W, 3), got shape {L.shape}")
        L = np.nan_to_num(np.maximum(L, 0.0), nan=0.0, posinf=0.0)
        if self._last_index is not None and frame_index != self._last_index + 1:
            self._log_E = None  # out-of-order frame: the AE and the temporal NR restart on it
            self._temporal.reset()
        V = self._vignetting(*L.shape[:2])
        k_e, t, gain = self.current_exposure(L, V)
        rng = frame_rng(self.seed, frame_index)
        E = self.optics(L * V[..., None] if V is not None else L)
        e = E.astype(np.float64) * k_e
        if c.bayer:
            e = mosaic_bggr(e)
        if c.shot_noise:
            e = rng.poisson(e).astype(np.float64)
        e = np.minimum(e, self.fw_e)
        if self.read_e > 0:
            e = e + rng.normal(0.0, self.read_e, size=e.shape)
        g = dn_per_electron(c, gain)
        white = 2**c.adc_bits - 1
        dn = e * g + c.black_level_dn
        if c.quantize:
            dn = np.rint(dn)
        dn = np.clip(dn, 0.0, white)
        if c.bayer:  # demosaic on integer DN (x64 sub-LSB steps when not quantised)
            sub = 1 if c.quantize else 64
            dn = demosaic_bggr(np.rint(dn * sub).astype(np.uint16)).astype(np.float64) / sub
        self.last_info = {"frame_index": int(frame_index), "e_per_unit": k_e, "exposure_time_s": t,
                          "analog_gain": gain, "dn_per_e": g, "black_level_dn": c.black_level_dn,
                          "white_dn": white}
        if c.exposure == "auto":
            self._ae_update(self._metered(L, V))
        self._last_index = int(frame_index)
        return dn

    def optics(self, irradiance: np.ndarray) -> np.ndarray:
        """Linear irradiance (H, W, 3) at the sensor after the lens and pixel transfer functions
        (``[sensor.mtf]``) and veiling glare (``[sensor.flare]``); the render is the scene's."""
        c = self.cfg
        E = np.asarray(irradiance, dtype=np.float32)
        if c.mtf.enabled:
            native = c.pixel_pitch_m
            E = apply_optics(E, f_number=c.f_number, wavelength_m=c.wavelength_m,
                             stream_pitch_m=native * self.binning,
                             aberration_sigma_m=c.mtf.aberration_sigma_um * 1e-6,
                             pixel_side_m=c.mtf.pixel_fill * native, diffraction=c.mtf.diffraction)
            E = np.maximum(E, 0.0)
        if c.flare.enabled:
            E = veiling_glare(E, c.flare.veiling_glare)
        return E

    def noise_model(self) -> tuple[float, float]:
        """(a, b) of ``var(s) = a s + b`` for the normalised raw signal s of the last frame, after
        demosaicing (its noise gain included)."""
        c = self.cfg
        g = self.last_info.get("dn_per_e", dn_per_electron(c, 1.0))
        fs = 2**c.adc_bits - 1 - c.black_level_dn
        a = g / fs
        b = (g * self.read_e / fs) ** 2 + (1.0 / 12.0 if c.quantize else 0.0) / fs**2
        k = self._demosaic_noise_gain() if c.isp.demosaic == "native_bilinear" and not c.bayer else 1.0
        return a * k, b * k

    def _demosaic_noise_gain(self) -> float:
        """Mean |OTF|^2 of the green demosaic transfer: the factor it leaves of white noise's variance."""
        if self._noise_gain is None:
            fx, fy = np.meshgrid(np.fft.fftfreq(64), np.fft.fftfreq(64))
            g, _ = demosaic_otf(fx, fy, self.binning)
            self._noise_gain = float(np.mean(g**2))
        return self._noise_gain

    def develop(self, dn: np.ndarray) -> np.ndarray:
        """Raw DN -> uint8 RGB: black-level subtraction, normalisation, demosaic, temporal and
        spatial noise reduction, the ISP's black offset, tone curve, sharpening (``[sensor.isp]``)."""
        c, isp = self.cfg, self.cfg.isp
        s = ((dn - c.black_level_dn) / (2**c.adc_bits - 1 - c.black_level_dn)).astype(np.float32)
        if isp.demosaic == "native_bilinear" and not c.bayer:
            s = apply_demosaic(s, self.binning)
        if isp.temporal_weight < 1.0 or (isp.denoise == "bilateral" and isp.denoise_strength > 0):
            a, b = self.noise_model()
            s = self._temporal(s, a, b)
            if isp.denoise == "bilateral":
                s = bilateral(s, a, b, isp.denoise_strength, isp.denoise_radius_px)
        if isp.black_offset > 0:
            s = (s - np.float32(isp.black_offset)) / np.float32(1.0 - isp.black_offset)
        v = tone_curve(s, c)
        if isp.sharpen_amount > 0:
            v = unsharp_luma(v, isp.sharpen_amount, isp.sharpen_sigma_px)
        return _to_uint8(v)

    def _is_identity(self) -> bool:
        c, isp = self.cfg, self.cfg.isp
        return (c.exposure == "unit" and c.exposure_scale == 1.0 and not c.shot_noise
                and self.read_e == 0 and not c.quantize and c.vignetting == "none" and not c.bayer
                and c.tone == "srgb" and not c.mtf.enabled
                and not (c.flare.enabled and c.flare.veiling_glare > 0) and isp.demosaic == "none"
                and isp.black_offset == 0 and isp.temporal_weight >= 1.0
                and not (isp.denoise == "bilateral" and isp.denoise_strength > 0) and isp.sharpen_amount == 0)

    def __call__(self, linear_rgb: np.ndarray, frame_index: int = 0) -> np.ndarray:
        """Linear render -> uint8 RGB as the sensor would deliver it (clean when disabled)."""
        if not self.cfg.enabled or self._is_identity():
            self._last_index = int(frame_index)
            return encode_srgb8(np.asarray(linear_rgb, dtype=np.float32))
        return self.develop(self.expose(linear_rgb, frame_index))
