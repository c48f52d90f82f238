"""The image-formation stages beyond the render, each against an independent computation:
the MTF stage's edge spread against the analytic ESF of its PSF (Airy from the Bessel function,
Gaussian from erf), the demosaic transfer against OpenCV's bilinear demosaic of a native-pitch
mosaic, glare's energy, the Anscombe transform's variance, noise reduction's step position, the
temporal filter's variance gain, and the stream measurements on synthetic boards of known blur."""

import math

import numpy as np
import pytest
from scipy import integrate, special

from mirrorbench.bench.stream_metrics import BoardGeometry, edge_widths, rise_width_10_90, square_patches
from mirrorbench.sensor import denoise, flare, mtf


def _box_sampled_edge(n=96, x_edge=48.3, height=8):
    """A vertical step (0 -> 1 at x_edge) area-sampled by unit pixels centred on integers."""
    x = np.arange(n, dtype=float)
    row = np.clip(x - x_edge + 0.5, 0.0, 1.0)
    return np.tile(row, (height, 1)), x


def _esf_of_lsf(lsf, x_edge, xs, half=12.0, step=1 / 64):
    """ESF at pixel centres xs of (unit box) x (PSF with line spread ``lsf``), by quadrature."""
    t = np.arange(-half, half + step / 2, step)
    l = lsf(t)
    l = l / np.trapezoid(l, t)
    cum = np.concatenate([[0.0], np.cumsum((l[1:] + l[:-1]) / 2 * step)])  # ESF of the PSF alone
    esf = lambda u: np.interp(u, t, cum, left=0.0, right=1.0)
    # box of one pixel: average the ESF over [x - 0.5, x + 0.5]
    sub = (np.arange(64) + 0.5) / 64 - 0.5
    return np.array([np.mean(esf(x - x_edge + sub)) for x in xs])


def test_diffraction_stage_matches_the_airy_edge_spread():
    lam, N, pitch = 550e-9, 2.2, 2.157e-6
    img, x = _box_sampled_edge()
    out = mtf.apply_optics(img, f_number=N, wavelength_m=lam, stream_pitch_m=pitch, aberration_sigma_m=0.0,
                           pixel_side_m=0.0)
    # Airy PSF (stream pixels): I(r) = (2 J1(v) / v)^2, v = pi r p / (lambda N); LSF = integral over y
    k = math.pi * pitch / (lam * N)

    def airy(r):
        v = np.maximum(k * r, 1e-12)
        return (2 * special.j1(v) / v) ** 2

    lsf_vals = {}

    def lsf(t):
        out_ = []
        for ti in t:
            key = round(float(ti), 6)
            if key not in lsf_vals:
                lsf_vals[key] = integrate.quad(lambda y: airy(math.hypot(ti, y)), 0, 40, limit=400)[0]
            out_.append(lsf_vals[key])
        return np.array(out_)

    ref = _esf_of_lsf(lsf, 48.3, x[30:66], half=12.0, step=1 / 16)
    assert np.max(np.abs(out[4, 30:66] - ref)) < 0.01


@pytest.mark.parametrize("sigma_px", [0.3, 0.8])
def test_gaussian_aberration_matches_the_erf_edge(sigma_px):
    pitch = 2.157e-6
    img, x = _box_sampled_edge()
    out = mtf.apply_optics(img, f_number=2.2, wavelength_m=550e-9, stream_pitch_m=pitch,
                           aberration_sigma_m=sigma_px * pitch, pixel_side_m=0.0, diffraction=False)
    # ESF of box(1) x Gaussian(sigma): mean of Phi((x - e + s) / sigma) over s in [-0.5, 0.5], closed form
    def F(u):  # integral of Phi(u / sigma) du
        return u * special.ndtr(u / sigma_px) + sigma_px * np.exp(-u * u / (2 * sigma_px**2)) / math.sqrt(2 * math.pi)

    u = x - 48.3
    ref = F(u + 0.5) - F(u - 0.5)
    # the FFT stage ignores the box-sampled step's aliased content: ~1 % of the step at the edge
    assert np.max(np.abs(out[4] - ref)) < 0.015
    assert np.mean(np.abs(out[4] - ref)) < 1e-3


def test_pixel_aperture_is_a_box_of_its_side():
    pitch = 2.0e-6
    img, x = _box_sampled_edge()
    out = mtf.apply_optics(img, f_number=2.2, wavelength_m=550e-9, stream_pitch_m=pitch, aberration_sigma_m=0.0,
                           pixel_side_m=0.5 * pitch, diffraction=False)
    ref = _esf_of_lsf(lambda t: (np.abs(t) <= 0.25).astype(float), 48.3, x[30:66], half=2.0, step=1 / 256)
    assert np.max(np.abs(out[4, 30:66] - ref)) < 0.02


@pytest.mark.parametrize("f_native", [0.05, 0.12, 0.2])
def test_demosaic_transfer_matches_opencv_bilinear_at_native_pitch(f_native):
    """A sinusoid along x at native pitch, BGGR-mosaicked, demosaiced by OpenCV's bilinear
    interpolation; its amplitude in each channel (projected on the sinusoid: the mean over sites)
    against the model's mean transfer."""
    import cv2

    H, W = 128, 400
    x = np.arange(W)
    wave = 0.5 + 0.3 * np.cos(2 * np.pi * f_native * x)
    rgb = np.repeat(np.tile(wave, (H, 1))[..., None], 3, axis=2)
    from mirrorbench.sensor.isp import mosaic_bggr

    m = np.rint(mosaic_bggr(rgb) * 60000).astype(np.uint16)
    dem = cv2.cvtColor(m, cv2.COLOR_BayerRG2RGB).astype(float) / 60000
    crop = dem[8:-8, 16:-16]
    xs = x[16:-16]
    basis = np.cos(2 * np.pi * f_native * xs)
    amp = [(crop[..., c] - crop[..., c].mean()).mean(axis=0) @ basis / (basis @ basis) / 0.3 for c in range(3)]
    g, rb = mtf.demosaic_otf(np.array(f_native * 2.0), np.array(0.0), binning=2.0)  # 2 native px per stream px
    assert amp[1] == pytest.approx(float(g), abs=0.01)
    assert amp[0] == pytest.approx(float(rb), abs=0.01) and amp[2] == pytest.approx(float(rb), abs=0.01)


def test_demosaic_of_a_flat_field_is_flat():
    flat = np.full((40, 50, 3), [0.2, 0.5, 0.7], np.float32)
    out = mtf.apply_demosaic(flat, binning=2.03)
    assert np.max(np.abs(out - flat)) < 1e-5


def test_veiling_glare_conserves_light_and_lifts_the_blacks_by_its_share():
    rng = np.random.default_rng(0)
    img = rng.uniform(0, 1, (30, 40, 3)).astype(np.float32)
    img[:10] = 0.0
    out = flare.veiling_glare(img, 0.02)
    assert out.mean(axis=(0, 1)) == pytest.approx(img.mean(axis=(0, 1)), rel=1e-5)
    assert out[:10].mean(axis=(0, 1)) == pytest.approx(0.02 * img.mean(axis=(0, 1)), rel=1e-4)


def test_anscombe_makes_poisson_gaussian_noise_unit_variance():
    rng = np.random.default_rng(1)
    a, read = 1 / 4000, 3.0  # s = electrons / 4000
    b = (read * a) ** 2
    for level in (0.02, 0.2, 0.8):
        e = rng.poisson(level / a, 200000) + rng.normal(0, read, 200000)
        t = denoise.anscombe(e * a, a, b)
        assert t.std() == pytest.approx(1.0, abs=0.03)
        assert denoise.inverse_anscombe(denoise.anscombe(np.array(level), a, b), a, b) == pytest.approx(level)


def test_bilateral_nr_smooths_flat_noise_and_keeps_a_step_where_it_was():
    rng = np.random.default_rng(2)
    a, b = 1 / 4000, (2 * (1 / 4000)) ** 2
    H, W, x_edge = 64, 80, 40.3
    x = np.arange(W)
    clean = 0.05 + 0.3 * np.clip(x - x_edge + 0.5, 0, 1)
    img = np.tile(clean, (H, 1))
    noisy = img + rng.normal(0, 1, img.shape) * np.sqrt(a * img + b)
    out = denoise.bilateral(noisy.astype(np.float32), a, b, strength=2.0, radius_px=1.5)
    assert out[:, 5:30].std() < 0.6 * noisy[:, 5:30].std()

    def crossing(rows):
        prof = rows.mean(axis=0)
        lo, hi = prof[25:35].mean(), prof[46:56].mean()
        s = (prof - lo) / (hi - lo)
        i = np.nonzero((s[:-1] < 0.5) & (s[1:] >= 0.5))[0][0]
        return i + (0.5 - s[i]) / (s[i + 1] - s[i])

    assert abs(crossing(out) - crossing(img)) < 0.05


def test_temporal_nr_variance_gain_and_reset_on_motion():
    rng = np.random.default_rng(3)
    a, b = 1 / 4000, 0.0
    w = 0.25
    tnr = denoise.TemporalNR(weight=w, threshold=4.0)
    level = np.full((64, 64), 0.3)
    outs = []
    for _ in range(60):
        noisy = level + rng.normal(0, 1, level.shape) * np.sqrt(a * level)
        outs.append(tnr(noisy, a, b))
    # steady-state variance of y = y + w (x - y): w / (2 - w) of the input's (over the pixels of
    # one late frame: they are independent, successive frames are not)
    var_in = a * 0.3
    assert np.var(outs[-1]) / var_in == pytest.approx(w / (2 - w), rel=0.1)
    moved = np.full((64, 64), 0.6)
    out = tnr(moved, a, b)  # a jump of ~ 0.3 / sqrt(a 0.3) = 35 sigma: every pixel restarts
    assert np.allclose(out, moved, atol=1e-6)


def test_unsharp_mask_off_is_identity_and_on_overshoots():
    img, _ = _box_sampled_edge()
    rgb = np.repeat(img[..., None], 3, axis=2).astype(np.float32) * 0.6 + 0.2
    assert np.array_equal(denoise.unsharp_luma(rgb, 0.0, 1.0), rgb)
    sharp = denoise.unsharp_luma(rgb, 0.8, 1.0)
    assert sharp.max() > 0.8 + 0.01 and sharp.min() < 0.2 - 0.01


# ------------------------------------------------------------------------ stream measurements
def test_rise_width_of_a_finely_sampled_gaussian_edge():
    for sigma in (0.6, 0.9, 1.3):
        x = np.arange(-60, 61, dtype=float) / 10  # 0.1 px steps
        prof = special.ndtr(x / sigma) * 120 + 20
        assert rise_width_10_90(prof) / 10 == pytest.approx(2.5631 * sigma, abs=0.01)
        assert rise_width_10_90(prof[::-1]) / 10 == pytest.approx(2.5631 * sigma, abs=0.01)


def _synthetic_board(sigma_px, noise_dn, seed=0, square=30.0, origin=(60.3, 50.6), squares=(10, 8)):
    """A board of known geometry, blurred by a Gaussian (area-sampled), with white noise."""
    from scipy.ndimage import gaussian_filter

    ss = 8
    H, W = int(origin[1] + (squares[1] + 2) * square), int(origin[0] + (squares[0] + 2) * square)
    v, u = np.mgrid[0:H * ss, 0:W * ss]
    uu, vv = (u + 0.5) / ss - 0.5, (v + 0.5) / ss - 0.5
    ci = np.floor((uu - origin[0]) / square).astype(int)
    ri = np.floor((vv - origin[1]) / square).astype(int)
    inside = (ci >= 0) & (ci < squares[0]) & (ri >= 0) & (ri < squares[1])
    black = inside & ((ci + ri) % 2 == 0)
    hi = np.where(black, 20.0, 150.0)
    img = hi.reshape(H, ss, W, ss).mean(axis=(1, 3))
    img = gaussian_filter(img, sigma_px, mode="nearest") if sigma_px > 0 else img
    img = img + np.random.default_rng(seed).normal(0, noise_dn, img.shape)
    cols = origin[0] + square * np.arange(1, squares[0])
    rows = origin[1] + square * np.arange(1, squares[1])
    U, V = np.meshgrid(cols, rows)
    return img, BoardGeometry(np.stack([U, V], axis=-1), first_square_black=True)


def test_edge_widths_and_patches_on_a_board_of_known_blur_and_noise():
    # a wide blur, where sampling the profile at whole pixels biases the interpolated crossings little
    img, g = _synthetic_board(sigma_px=1.5, noise_dn=0.0)
    w = edge_widths(img, g)
    assert len(w) == 142  # 10 x 7 + 9 x 8 inner edges
    # box (area sampling) x Gaussian 1.5: 10-90 % of the combined edge, from the closed-form ESF
    s = 1.5
    u = np.linspace(-5, 5, 20001)
    F = lambda t: t * special.ndtr(t / s) + s * np.exp(-t * t / (2 * s * s)) / math.sqrt(2 * math.pi)
    esf = F(u + 0.5) - F(u - 0.5)
    expected = u[np.searchsorted(esf, 0.9)] - u[np.searchsorted(esf, 0.1)]
    # interpolating the crossings between whole-pixel samples widens the edge by 0 to ~0.2 px
    # depending on its sub-pixel phase (the real frames were measured the same way)
    assert expected - 0.02 <= np.median(w) <= expected + 0.25
    noisy, g = _synthetic_board(sigma_px=0.8, noise_dn=1.5, seed=4)
    bm, wm, ws = square_patches(noisy, g)
    assert len(bm) == len(wm) == 40  # the board's 10 x 8 squares
    assert np.median(bm) == pytest.approx(20.0, abs=0.5) and np.median(wm) == pytest.approx(150.0, abs=0.5)
    assert np.median(ws) == pytest.approx(1.5, rel=0.1)


def test_the_calibrated_pipeline_is_deterministic_in_seed_and_frame():
    """The whole stream (MTF, glare, noise, demosaic, black offset, H.264) gives the same bytes for
    the same render, seed and frame order, and other bytes for another seed."""
    from mirrorbench.config import scene_from_dict
    from mirrorbench.sensor.pipeline import make_postprocess

    rng = np.random.default_rng(5)
    img = rng.uniform(0.0, 0.6, (72, 96, 3)).astype(np.float32)
    over = {"camera": {"scale": 0.1}, "sensor": {"enabled": True}, "video": {"codec": "h264"}}

    def run(seed):
        pp = make_postprocess(scene_from_dict({**over, "render": {"seed": seed}}))
        try:
            return [pp(img, i) for i in range(3)]
        finally:
            pp.close()

    a, b, c = run(1), run(1), run(2)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[2], c[2])


def test_the_committed_stream_report_is_inside_the_accepted_ranges_and_current():
    """reports/stream_realism/: the calibrated stream of scenes/table1_indoor.toml meets the issue's
    ranges at 0.55 and 0.75 m, and was made by the current rendering/sensor code (a change of that
    code must regenerate it: `mirrorbench realism stream scenes/table1_indoor.toml`)."""
    import csv
    import json
    from pathlib import Path

    from mirrorbench.bench.stream_realism import ACCEPT
    from mirrorbench.dataset.provenance import dataset_code_hash

    d = Path(__file__).resolve().parents[1] / "reports" / "stream_realism"
    info = json.loads((d / "run.json").read_text())
    assert info["dataset_code_hash"] == dataset_code_hash()[:8], "reports/stream_realism is stale"
    rows = list(csv.DictReader(open(d / "stream_realism.csv")))
    assert sorted(float(r["distance_m"]) for r in rows) == [0.55, 0.75]
    for r in rows:
        for q, (lo, hi) in ACCEPT.items():
            assert lo <= float(r[q]) <= hi, (r["distance_m"], q, r[q])
