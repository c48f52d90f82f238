"""Motion blur and rolling shutter on tiny Mitsuba renders: a vertical black/white edge on a plane
facing the camera at depth Z; the drone moves sideways (body y = camera x) at v during the
exposure, so the edge moves fx * v * T / Z pixels: the blur must have that length."""

from __future__ import annotations

import numpy as np
import pytest

from mirrorbench.config.scene import scene_from_dict
from mirrorbench.sensor import BlurConfig
from mirrorbench.sensor.motion import render_with_motion
from mirrorbench.transforms import make_T
from mirrorbench.optics import camera_model, camera_mount

pytestmark = pytest.mark.render

Z_M = 1.0          # plane depth along the optical axis
ROW_OFFSET = 40    # rows below the principal point (forward view)


@pytest.fixture(scope="module")
def rig():
    from mirrorbench.render.renderer import Renderer

    s = scene_from_dict({
        "camera": {"scale": 0.25, "aperture_radius_m": 0.0},
        "floor": {"texture": "none", "color": [0.3, 0.3, 0.3]},
        "lighting": {"kind": "indoor", "ambient": 1.0, "panels": []},
        "render": {"spp": 128, "max_depth": 2},
    })
    cam = camera_model(s)
    T_wb = s.T_world_body()
    T_wc = T_wb @ camera_mount(s).T_body_cam
    d = cam.pixel_rays(np.array([[cam.cx, cam.cy + ROW_OFFSET]]))[0]
    T_cam_plane = make_T(np.diag([1.0, -1.0, -1.0]), d * Z_M / d[2])  # faces the camera
    tex = np.zeros((64, 64), np.uint8)
    tex[:, 32:] = 255
    r = Renderer(s, textured_planes=[{"name": "edge", "image": tex, "size_m": (0.4, 0.4),
                                      "T_world_plane": T_wc @ T_cam_plane}])
    yield r, cam, T_wb
    r.close()


def _rows(cam, half=20):
    v0 = int(round(cam.cy + ROW_OFFSET))
    return slice(v0 - half, v0 + half)


def ramp_length_px(profile, lo=0.2, hi=0.8):
    """Length (px) of a box-blurred edge from its normalised profile: 1 / the slope of the ramp's
    central part. Edge = step * PSF * box(L); where the box covers the whole PSF the slope is
    exactly 1/L, whatever the pixel filter or the sharp PSF is."""
    p = np.asarray(profile, dtype=float)
    idx = np.nonzero((p > lo) & (p < hi))[0]
    if len(idx) < 3:
        raise AssertionError(f"ramp too short to measure: {np.round(p, 3)}")
    return float(1.0 / abs(np.polyfit(idx, p[idx], 1)[0]))


def test_rendered_blur_has_the_predicted_length(rig):
    r, cam, T_wb = rig
    v, T = 2.0, 0.02
    cfg = BlurConfig(enabled=True, subframes=32, velocity_mps=[0.0, v, 0.0])
    sharp = render_with_motion(r, T_wb, BlurConfig(), T, spp=128)
    blurred = render_with_motion(r, T_wb, cfg, T, spp=256, seed=1)
    rows, cols = _rows(cam), slice(int(cam.cx) - 30, int(cam.cx) + 40)
    a, b = sharp[rows, cols, 1].mean(axis=0), blurred[rows, cols, 1].mean(axis=0)
    a, b = a / a[-10:].mean(), b / b[-10:].mean()
    expected = cam.fx * v * T / Z_M  # 9.2 px at 240x180
    measured = ramp_length_px(b)
    assert np.sum((a > 0.05) & (a < 0.95)) <= 2  # the sharp edge is about one pixel wide
    # The blur is centred on the nominal pose: the edge's mean position (dark area) is kept.
    assert np.sum(1 - b) == pytest.approx(np.sum(1 - a), abs=0.3)
    print(f"\nmotion blur: expected {expected:.2f} px, measured {measured:.2f} px")
    assert measured == pytest.approx(expected, rel=0.03)


def test_rendered_rolling_shutter_shears_the_edge(rig):
    r, cam, T_wb = rig
    v, readout = 2.0, 0.03
    cfg = BlurConfig(enabled=True, subframes=2, velocity_mps=[0.0, v, 0.0], rolling_shutter=True,
                     readout_time_s=readout)
    img = render_with_motion(r, T_wb, cfg, 0.002, spp=64)
    rows = np.arange(cam.height)[_rows(cam, 35)]
    cols = slice(int(cam.cx) - 30, int(cam.cx) + 40)
    prof = img[rows, cols, 1]
    prof = prof / prof[:, -10:].mean(axis=1, keepdims=True)
    edge = [float(np.sum(1.0 - np.clip(p, 0, 1))) for p in prof]  # edge column (dark area)
    slope = np.polyfit(rows, edge, 1)[0]
    expected = -cam.fx * v * readout / ((cam.height - 1) * Z_M)  # px per row
    print(f"\nrolling shutter: expected {expected:.4f} px/row, measured {slope:.4f} px/row")
    assert slope == pytest.approx(expected, rel=0.05)
