"""Sensor/ISP: clean encoding, switches, Poisson-Gaussian statistics, determinism, AE, vignetting."""

import dataclasses
import math

import numpy as np
import pytest

from mirrorbench.config import scene_from_dict
from mirrorbench.errors import InputError
from mirrorbench.optics.camera import CameraModel
from mirrorbench.sensor import SensorConfig, SensorPipeline, encode_srgb8, make_postprocess
from mirrorbench.sensor.isp import vignetting_map
from mirrorbench.config.sensor import FlareConfig, IspConfig, MtfConfig

#: Every effect off (the pipeline must then reproduce the clean encoding exactly).
ALL_OFF = SensorConfig(enabled=True, exposure="unit", shot_noise=False, read_noise_e=0.0, quantize=False,
                       vignetting="none", bayer=False, tone="srgb", mtf=MtfConfig(enabled=False),
                       flare=FlareConfig(enabled=False), isp=IspConfig(demosaic="none", black_offset=0.0,
                                                                       denoise_strength=0.0))


def _srgb_reference(x):
    """sRGB encoding written out independently (float64, IEC 61966-2-1)."""
    x = np.clip(np.asarray(x, dtype=np.float64), 0, 1)
    v = np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)
    return np.floor(v * 255 + 0.5)


def _scene_image(h=48, w=64, seed=1):
    rng = np.random.default_rng(seed)
    img = rng.uniform(0.0, 1.2, size=(h, w, 3)).astype(np.float32)
    img[:8] = 0.0
    return img


def test_clean_encoding_matches_the_srgb_standard():
    x = np.linspace(0, 1, 100001, dtype=np.float32)
    ours = encode_srgb8(x.reshape(1, -1)).ravel().astype(int)
    ref = _srgb_reference(x)
    assert np.max(np.abs(ours - ref)) <= 1 and np.mean(ours == ref) > 0.999
    # Anchors: black, white, middle grey (0.18 linear -> 0.4614 -> 118), out-of-range clipping.
    assert encode_srgb8(np.array([[0.0, 1.0, 0.18, -3.0, 7.0, np.nan]], np.float32)).tolist() == \
        [[0, 255, 118, 0, 255, 0]]
    with pytest.raises(InputError):
        encode_srgb8(np.zeros((4, 4, 3), np.uint8))


def test_master_switch_and_all_effects_off_give_the_clean_frame():
    img = _scene_image()
    clean = encode_srgb8(img)
    assert np.array_equal(SensorPipeline(SensorConfig())(img, 0), clean)  # default: disabled
    assert np.array_equal(SensorPipeline(ALL_OFF)(img, 3), clean)
    pp = make_postprocess(scene_from_dict({"camera": {"scale": 0.1}}))
    assert np.array_equal(pp(img, 0), clean)


@pytest.mark.parametrize("effect", [
    {"shot_noise": True}, {"read_noise_e": 2.0}, {"quantize": True}, {"vignetting": "cos4"},
    {"vignetting": "poly"}, {"bayer": True}, {"tone": "gamma"}, {"exposure": "unit", "exposure_scale": 0.5},
    {"exposure": "fixed"}, {"exposure": "auto"}, {"mtf": MtfConfig()}, {"flare": FlareConfig()},
    {"isp": IspConfig(demosaic="native_bilinear", black_offset=0.0, denoise_strength=0.0)},
    {"isp": IspConfig(demosaic="none", black_offset=0.02, denoise_strength=0.0)},
    {"isp": IspConfig(demosaic="none", black_offset=0.0, denoise_strength=0.0, sharpen_amount=0.5)},
])
def test_each_effect_alone_changes_the_frame(effect):
    img = _scene_image()
    out = SensorPipeline(dataclasses.replace(ALL_OFF, **effect), seed=0)(img, 0)
    assert out.shape == img.shape and out.dtype == np.uint8
    assert not np.array_equal(out, encode_srgb8(img))


@pytest.mark.parametrize("level,gain,quantize", [(0.02, 1.0, True), (0.3, 1.0, True), (0.6, 1.0, False),
                                                 (0.05, 8.0, True)])
def test_flat_patch_follows_the_poisson_gaussian_model(level, gain, quantize):
    """Photon transfer, as a sensor is characterised on the bench: from the DN statistics alone
    (no radiometric constant of the code), var(DN) - read - quantisation = g (mean(DN) - black)
    with g = DN per electron from the ADC spec, and the signal is linear in the exposure."""
    cfg = SensorConfig(enabled=True, exposure="fixed", exposure_time_s=0.004, analog_gain=gain, quantize=quantize)
    b = cfg.pixels_per_stream_pixel
    fw, read = cfg.full_well_e * b, cfg.read_noise_e * math.sqrt(b)
    g = gain * (2**cfg.adc_bits - 1 - cfg.black_level_dn) / fw     # DN per electron (ADC spec)
    q = 1 / 12 if quantize else 0.0
    dn = SensorPipeline(cfg, seed=7).expose(np.full((256, 256, 3), level, np.float32), 0).astype(np.float64)
    half = SensorPipeline(cfg, seed=8).expose(np.full((256, 256, 3), level / 2, np.float32), 0).astype(np.float64)
    n = dn.size
    signal = dn.mean() - cfg.black_level_dn
    assert signal > 20 * math.sqrt(dn.var() / n)                    # a real signal, not saturated
    assert dn.max() < 2**cfg.adc_bits - 1
    shot_var = dn.var() - g**2 * read**2 - q
    # var of the sample variance: 2 var^2 / n (Gaussian); allow 5 sigma
    assert shot_var == pytest.approx(g * signal, abs=5 * math.sqrt(2 / n) * dn.var())
    # linear: half the radiance, half the signal (to 5 standard errors of the two means)
    se = math.sqrt(dn.var() / n + half.var() / n)
    assert half.mean() - cfg.black_level_dn == pytest.approx(signal / 2, abs=5 * se)


def test_full_well_clips_and_kills_the_noise():
    cfg = SensorConfig(enabled=True, exposure="unit", exposure_scale=1.0)
    dn = SensorPipeline(cfg, seed=0).expose(np.full((64, 64, 3), 3.0, np.float32), 0)
    white = 2**cfg.adc_bits - 1
    # Above full well the charge saturates; only read noise (a few DN) remains below white.
    assert dn.max() == white and dn.mean() > white - 3


def test_determinism_seeded_by_seed_and_frame_index():
    cfg = SensorConfig(enabled=True, exposure="unit", exposure_scale=0.3)
    img = _scene_image()
    a = SensorPipeline(cfg, seed=5)(img, 4)
    assert np.array_equal(a, SensorPipeline(cfg, seed=5)(img, 4))
    assert not np.array_equal(a, SensorPipeline(cfg, seed=5)(img, 5))
    assert not np.array_equal(a, SensorPipeline(cfg, seed=6)(img, 4))


def test_auto_exposure_reaches_the_target_and_lags_a_step():
    tau = 3.0
    cfg = SensorConfig(enabled=True, exposure="auto", ae_time_constant_frames=tau, shot_noise=False,
                       read_noise_e=0.0, quantize=False, ae_target=0.18)
    pipe = SensorPipeline(cfg)
    dim = np.full((16, 16, 3), 0.05, np.float32)
    dn0 = pipe.expose(dim, 0)
    s0 = (dn0 - cfg.black_level_dn) / (2**cfg.adc_bits - 1 - cfg.black_level_dn)
    assert s0.mean() == pytest.approx(0.18, rel=1e-4)  # converged on the first frame
    E = [pipe.last_info["e_per_unit"] * pipe.last_info["analog_gain"]]
    for i in range(1, 8):  # the light gets 4x brighter from frame 1 on
        pipe.expose(4 * dim, i)
        E.append(pipe.last_info["e_per_unit"] * pipe.last_info["analog_gain"])
    # log-exposure error decays by exp(-1/tau) per frame toward E0 / 4; frame 1 still used E0.
    err = np.log(np.array(E)) - math.log(E[0] / 4)
    assert err[1] == pytest.approx(math.log(4))
    assert np.allclose(err[2:] / err[1:-1], math.exp(-1 / tau), rtol=1e-6)
    # A very dark scene drives exposure time and gain to their ceilings.
    pipe.reset()
    pipe.expose(np.full((8, 8, 3), 1e-6, np.float32), 0)
    assert pipe.last_info["exposure_time_s"] == pytest.approx(cfg.ae_max_exposure_s)
    assert pipe.last_info["analog_gain"] == pytest.approx(cfg.ae_max_gain)


def test_gain_amplifies_noise_but_exposure_time_improves_snr():
    """Same output level two ways: long exposure at gain 1 vs short exposure at gain 4."""
    flat = np.full((128, 128, 3), 0.2, np.float32)
    out = {}
    for t, g in [(0.008, 1.0), (0.002, 4.0)]:
        cfg = SensorConfig(enabled=True, exposure="fixed", exposure_time_s=t, analog_gain=g, quantize=False)
        dn = SensorPipeline(cfg, seed=1).expose(flat, 0)
        out[g] = (dn.mean(), dn.std())
    assert out[1.0][0] == pytest.approx(out[4.0][0], rel=0.01)
    # Shot-noise-limited: 4x fewer electrons -> 2x the relative noise.
    assert out[4.0][1] / out[1.0][1] == pytest.approx(2.0, rel=0.05)


def test_cos4_vignetting_matches_the_ray_angle():
    cam = CameraModel(width=81, height=61, fx=50.0, fy=50.0, cx=40.0, cy=30.0)
    V = vignetting_map(SensorConfig(vignetting="cos4"), 61, 81, cam)
    assert V[30, 40] == pytest.approx(1.0)
    theta = math.atan(math.hypot(40, 30) / 50.0)  # corner pixel (0, 0), pinhole
    assert V[0, 0] == pytest.approx(math.cos(theta) ** 4, rel=1e-5)
    # Applied in the chain: the corner of a flat frame is darker by V in linear signal.
    cfg = dataclasses.replace(ALL_OFF, vignetting="cos4", tone="linear")
    out = SensorPipeline(cfg, camera=cam)(np.full((61, 81, 3), 0.8, np.float32), 0)
    assert out[0, 0, 0] == pytest.approx(0.8 * V[0, 0] * 255, abs=1.0)


def test_bayer_mosaic_and_demosaic_keep_a_flat_colour():
    cfg = dataclasses.replace(ALL_OFF, bayer=True, quantize=True, tone="linear")
    rgb = np.zeros((32, 32, 3), np.float32) + np.array([0.8, 0.4, 0.1], np.float32)
    out = SensorPipeline(cfg)(rgb, 0).astype(float)
    inner = out[4:-4, 4:-4].reshape(-1, 3)
    assert np.allclose(inner, np.array([0.8, 0.4, 0.1]) * 255, atol=1.5)  # channels not swapped


def test_bad_image_is_a_clear_error():
    with pytest.raises(InputError, match="H, W, 3"):
        SensorPipeline(SensorConfig(enabled=True)).expose(np.zeros((4, 4), np.float32), 0)


def test_the_writer_uses_the_same_clean_encoding():
    from mirrorbench.dataset import writer

    img = _scene_image(64, 80, seed=9) * np.float32(1.1)
    assert np.array_equal(writer.linear_to_srgb8(img), encode_srgb8(img))
