"""Config sections ``[sensor]``, ``[sensor.blur]`` and ``[video]`` (validated with the house schema).

Every default is derived from a published spec or from physics; the derivation sits next to the
constant. Units: SI (seconds, metres, electrons ``e-``, digital numbers ``DN``).

Sources
-------
- OmniVision OV5647 datasheet (1/4" 5 MP, 2592x1944, 1.4 um OmniBSI pixels, the sensor class of
  the Tello's 5 MP camera): well capacity 4.3 ke-, SNR(max) 36 dB, dynamic range 68 dB, 10-bit
  ADC, BGGR Bayer array, AEC/AGC in the sensor. Read noise = full well / 10^(68/20) = 1.7 e-
  (the dynamic range is full well over the noise floor). SNR(max) = sqrt(4300) = 36.3 dB, which
  confirms the shot-noise-limited reading of the same full well.
- Tello stream: 960x720 H.264 (yuv420p) at 30 fps over UDP; the SDK's ``setbitrate`` command
  selects 1-5 Mbit/s or auto. Community drivers (TelloPy, DJI Tello-Python) request an IDR frame
  (command 0x25) to resync, so the stream uses a short GOP; we assume 1 s (30 frames).
- Lens and pixels: f = 1.98 mm at f/2.2 (assumed from EXIF), native pitch 1.065 um, the stream a
  central crop binned 2.03x: 4.11 native pixels per stream pixel (``mirrorbench.config.tello``,
  derived from fx and the facts of real Tello photos).
- The Tello's sensor itself is not published; its pixels (1.065 um) are smaller than the
  OV5647's (1.4 um). ASSUMPTION: the OV5647's full well per unit area (4.3 ke- / 1.96 um^2 =
  2.19 ke-/um^2) and its read noise (1.7 e-) per native pixel: full well 2.48 ke-.

Radiometric unit: the renderer's linear value is an in-band radiance per colour channel,
W sr^-1 m^-2 (the sensor's electrons: :func:`mirrorbench.sensor.isp.radiometric_e_per_s`). For
white light with a flat spectrum within each ~100 nm channel band (ASSUMPTION), one unit in each
channel is a luminance of 683 lm/W x (106.7 nm / 100 nm) = 729 cd/m^2
(:data:`LUMINANCE_PER_UNIT_CD_M2`; 106.7 nm is the integral of the CIE photopic curve V over
400-700 nm), and an irradiance of one unit per channel is 729 lx.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from mirrorbench.config.schema import spec
from mirrorbench.config.tello import TELLO_NATIVE_PIXEL_PITCH_M, TELLO_NATIVE_PIXELS_PER_STREAM_PIXEL

#: cd/m^2 per linear render unit (per channel) for white light (see the module docstring).
LUMINANCE_PER_UNIT_CD_M2 = 683.0 * 106.7 / 100.0

OV5647_FULL_WELL_E = 4300.0
OV5647_PIXEL_PITCH_M = 1.4e-6
OV5647_READ_NOISE_E = 4300.0 / 10 ** (68.0 / 20.0)  # 1.7 e-
#: The Tello's native pixel: the OV5647's full well per area at the Tello's pitch (assumption).
TELLO_FULL_WELL_E = OV5647_FULL_WELL_E * (TELLO_NATIVE_PIXEL_PITCH_M / OV5647_PIXEL_PITCH_M) ** 2
TELLO_READ_NOISE_E = OV5647_READ_NOISE_E
OV5647_ADC_BITS = 10
#: Black-level (pedestal) target of OmniVision 10-bit sensors' BLC loop: 16 DN of 1023.
OV5647_BLACK_LEVEL_DN = 16.0


@dataclass(frozen=True)
class BlurConfig:
    """Drone motion and vibration during the exposure, and the rolling-shutter readout.

    Velocities and rates are in the body frame (FRD: x forward, y right, z down).
    """

    enabled: bool = spec(False, doc="integrate sub-frame poses over the exposure")
    subframes: int = spec(8, lo=1, hi=256, doc="sub-frame poses per exposure time")
    velocity_mps: list[float] = spec([0.0, 0.0, 0.0], length=3, lo=-20.0, hi=20.0,
                              doc="body-frame linear velocity during the frame, m/s")
    angular_rate_dps: list[float] = spec([0.0, 0.0, 0.0], length=3, lo=-720.0, hi=720.0,
                                  doc="body-frame angular rate (roll, pitch, yaw rates), deg/s")
    vibration_deg: float = spec(0.0, lo=0.0, hi=5.0,
                                doc="angular vibration amplitude per axis (sinusoid), deg")
    vibration_m: float = spec(0.0, lo=0.0, hi=0.05, doc="linear vibration amplitude per axis, m")
    vibration_hz: float = spec(200.0, lo=0.0, hi=2000.0,
                               doc="vibration frequency; ~ rotor rate of a hovering micro drone")
    rolling_shutter: bool = spec(False, doc="row-dependent pose (rows read top to bottom)")
    readout_time_s: float = spec(0.030, lo=0.0, hi=0.2,
                                 doc="top-to-bottom row readout; ~90% of the 1/30 s frame period")


#: Calibrated on the real Tello stream facts (docs/facts.md, "Facts from real Tello stream
#: frames"; ``mirrorbench realism stream scenes/table1_indoor.toml --fit``, its record in
#: ``reports/stream_realism/fit.json``): each value below with the fact it was fitted to, all measured
#: in the encoder's steady state (mirrorbench/bench/stream_fit.py).
#: Lens aberration blur, Gaussian sigma on the sensor (um): fitted to the edge 10-90 % width, median
#: of the four units' medians 2.21 px (2.04, 2.12, 2.30, 2.45). Diffraction at f/2.2, the native pixel
#: aperture, the demosaic and the encoder already give 2.29 px without it, so the fit ends at the
#: bracket's end: 0 (the lens is as sharp as physics lets it be; the real units spread 2.04-2.45).
FITTED_ABERRATION_SIGMA_UM = 0.0
#: The ISP's black offset (fraction of full scale subtracted after the sensor's black level:
#: flare compensation / the tone curve's toe): fitted to the black-square level, 15.5 DN
#: (14, 17, 16, 15 over the four units); without it toner on paper reads 34.6 DN.
FITTED_BLACK_OFFSET = 0.011953125
#: Spatial noise reduction strength (range sigma of the bilateral filter, in noise sigmas): not
#: fitted. With the link's bitrate free (below), the flat-area noise cannot tell noise reduction
#: from the encoder's quantisation; the bitrate alone matches it, so NR stays off (0).
FITTED_DENOISE_STRENGTH = 0.0
#: The link's bitrate: fitted to the 7x7 std inside white squares, 0.49 DN (0.49, 0.49, 0.50, 0.37).
#: libx264 (veryfast, zerolatency, CBR) quantises most of the sensor's flat-area noise away at
#: 3 Mbit/s (0.26 DN) and keeps 0.49 DN at 4.97 Mbit/s: near the top of the Tello's ``setbitrate``
#: range (1-5 Mbit/s; "auto" on a good link). The Tello's own encoder is not x264: this is the x264
#: rate that passes as much flat noise as the Tello's stream does. The std is not monotone in the
#: bitrate below 3 Mbit/s (blocking adds texture at 1 Mbit/s): the fit searches 3-5 Mbit/s.
FITTED_BITRATE_BPS = 4968750.0
#: Veiling glare: fraction of the light the lens spreads evenly over the frame. ASSUMPTION: 1 %, the
#: order of ISO 9358 veiling glare indices of small coated multi-element lenses (a fact of lens
#: design, not of this lens: its glare is not published and the stream facts cannot separate it
#: from the ISP's black offset, which is fitted with this value fixed).
VEILING_GLARE_FRACTION = 0.01


@dataclass(frozen=True)
class MtfConfig:
    """``[sensor.mtf]``: the lens and pixel transfer functions (:mod:`mirrorbench.sensor.mtf`)
    beyond the render's box filter (which is the ISP's area-averaging crop-and-scale)."""

    enabled: bool = spec(True, doc="blur the light by diffraction, aberration and the pixel aperture")
    diffraction: bool = spec(True, doc="Airy OTF at sensor.f_number and sensor.wavelength_m")
    aberration_sigma_um: float = spec(FITTED_ABERRATION_SIGMA_UM, lo=0.0, hi=20.0,
                                      doc="residual aberration, Gaussian sigma on the sensor (fitted: 0)")
    pixel_fill: float = spec(1.0, lo=0.0, hi=1.0,
                             doc="native pixel aperture side / pitch (microlenses: ~1); 0 = no term")


@dataclass(frozen=True)
class FlareConfig:
    """``[sensor.flare]``: veiling glare, a fraction of the frame's light spread evenly."""

    enabled: bool = spec(True)
    veiling_glare: float = spec(VEILING_GLARE_FRACTION, lo=0.0, hi=0.5,
                                doc="fraction of the light spread evenly over the frame (assumption)")


@dataclass(frozen=True)
class IspConfig:
    """``[sensor.isp]``: what the ISP does to the raw signal before the tone curve and the encoder."""

    demosaic: str = spec("native_bilinear", choices=("none", "native_bilinear"),
                         doc="bilinear demosaic of the native BGGR mosaic (its mean transfer, after noise)")
    black_offset: float = spec(FITTED_BLACK_OFFSET, lo=0.0, hi=0.5,
                               doc="fraction of full scale subtracted after the black level (fitted)")
    denoise: str = spec("bilateral", choices=("none", "bilateral"),
                        doc="spatial noise reduction: bilateral on the variance-stabilised signal")
    denoise_strength: float = spec(FITTED_DENOISE_STRENGTH, lo=0.0, hi=20.0,
                                   doc="range sigma in noise sigmas (0 = off; fitted)")
    denoise_radius_px: float = spec(1.5, lo=0.5, hi=10.0, doc="spatial sigma, stream pixels")
    temporal_weight: float = spec(1.0, lo=0.01, hi=1.0,
                                  doc="temporal NR: weight of the new frame in the running mean (1 = off)")
    temporal_threshold: float = spec(3.0, lo=0.0, hi=100.0,
                                     doc="temporal NR: a pixel that changed by more noise sigmas restarts")
    sharpen_amount: float = spec(0.0, lo=0.0, hi=5.0,
                                 doc="unsharp mask on luma; 0 from the facts (no visible overshoot, < 1 %)")
    sharpen_sigma_px: float = spec(1.0, lo=0.3, hi=5.0, doc="unsharp mask Gaussian sigma, stream pixels")


@dataclass(frozen=True)
class SensorConfig:
    """Exposure, Poisson-Gaussian noise, black level, ADC and tone curve of the Tello-class sensor.

    ``enabled = false`` (the default; experiments switch it on) gives the clean encoding
    :func:`mirrorbench.sensor.isp.encode_srgb8` of the linear render.
    """

    enabled: bool = spec(False, doc="master switch; false = clean sRGB encoding of the render")
    exposure: str = spec("auto", choices=("unit", "fixed", "auto"),
                         doc="unit: linear 1.0 x exposure_scale = full scale; fixed: exposure_time_s "
                             "and analog_gain; auto: AE toward ae_target with a first-order lag")
    exposure_scale: float = spec(1.0, lo=1e-6, hi=1e6, doc="'unit' mode: full-scale fraction per linear unit")
    exposure_time_s: float = spec(0.010, lo=1e-5, hi=1.0,
                                  doc="'fixed' mode exposure (10 ms: flicker-free under 50 Hz mains)")
    analog_gain: float = spec(1.0, lo=1.0, hi=64.0, doc="'fixed' mode analog gain (ISO / base ISO)")
    ae_target: float = spec(0.18, lo=0.001, hi=1.0,
                            doc="AE target: mean linear luma as a fraction of full scale (middle grey)")
    ae_time_constant_frames: float = spec(4.0, lo=0.0, hi=1000.0,
                                          doc="first-order AE lag, frames (0 = instant)")
    ae_max_exposure_s: float = spec(1.0 / 30.0, lo=1e-5, hi=1.0, doc="AE ceiling = frame period")
    ae_min_exposure_s: float = spec(1e-4, lo=1e-6, hi=1.0)
    ae_max_gain: float = spec(16.0, lo=1.0, hi=64.0, doc="AE analog-gain ceiling")
    full_well_e: float = spec(TELLO_FULL_WELL_E, lo=1.0, hi=1e7,
                              doc="native pixel, e- (assumption: the OV5647's per area at 1.065 um)")
    read_noise_e: float = spec(TELLO_READ_NOISE_E, lo=0.0, hi=1e4, doc="native pixel, e- rms (assumption: OV5647)")
    pixels_per_stream_pixel: float = spec(TELLO_NATIVE_PIXELS_PER_STREAM_PIXEL, lo=1.0, hi=1e4,
                                          doc="native pixels averaged into one output pixel")
    adc_bits: int = spec(OV5647_ADC_BITS, lo=6, hi=16)
    black_level_dn: float = spec(OV5647_BLACK_LEVEL_DN, lo=0.0, hi=4096.0)
    shot_noise: bool = spec(True, doc="Poisson photon noise")
    quantize: bool = spec(True, doc="round to integer DN (ADC)")
    vignetting: str = spec("none", choices=("none", "cos4", "poly"),
                           doc="none: the ISP's lens-shading correction is perfect")
    vignetting_poly: list[float] = spec([-0.3, 0.0], length=2, lo=-1.0, hi=1.0,
                                 doc="'poly': V = 1 + a2 r^2 + a4 r^4, r = radius / half-diagonal")
    bayer: bool = spec(False, doc="BGGR mosaic (as the OV5647) + OpenCV demosaic")
    tone: str = spec("srgb", choices=("srgb", "gamma", "linear"))
    gamma: float = spec(2.2, lo=0.1, hi=5.0, doc="'gamma' tone curve exponent")
    # Radiometry (fixed/auto exposure): electrons per second per unit linear render value.
    f_number: float = spec(2.2, lo=0.5, hi=32.0)
    lens_transmission: float = spec(0.9, lo=0.01, hi=1.0)
    quantum_efficiency: float = spec(0.5, lo=0.01, hi=1.0, doc="incl. the colour filter")
    pixel_pitch_m: float = spec(TELLO_NATIVE_PIXEL_PITCH_M, lo=1e-7, hi=1e-4,
                                doc="native pixel pitch (1.98 mm / 1860 px, config.tello)")
    wavelength_m: float = spec(550e-9, lo=300e-9, hi=1100e-9, doc="photon energy hc/lambda per channel")
    blur: BlurConfig = field(default_factory=BlurConfig)
    mtf: MtfConfig = field(default_factory=MtfConfig)
    flare: FlareConfig = field(default_factory=FlareConfig)
    isp: IspConfig = field(default_factory=IspConfig)


@dataclass(frozen=True)
class VideoConfig:
    """The Tello's video link: H.264 (libx264 via PyAV) or JPEG, or none (lossless)."""

    codec: str = spec("none", choices=("none", "h264", "jpeg"))
    bitrate_bps: float = spec(FITTED_BITRATE_BPS, lo=1e4, hi=1e9,
                              doc="at 960x720; SDK setbitrate offers 1-5 Mbit/s (fitted: 4.97)")
    scale_bitrate: bool = spec(True, doc="scale bitrate by frame area / (960*720) (tiny test frames)")
    gop_frames: int = spec(30, lo=1, hi=10000, doc="IDR interval (1 s at 30 fps)")
    fps: int = spec(30, lo=1, hi=240)
    preset: str = spec("veryfast", choices=("ultrafast", "superfast", "veryfast", "faster", "fast", "medium"))
    profile: str = spec("main", choices=("baseline", "main", "high"))
    jpeg_quality: int = spec(90, lo=1, hi=100, doc="cv2.IMWRITE_JPEG_QUALITY")
