"""Camera model against OpenCV (an independent implementation)."""

import cv2
import numpy as np
import pytest

from mirrorbench.errors import InputError
from mirrorbench.optics import CameraModel


def _random_points(n=500, seed=0):
    rng = np.random.default_rng(seed)
    z = rng.uniform(0.3, 10.0, n)
    xy = rng.uniform(-0.55, 0.55, (n, 2)) * z[:, None]
    return np.column_stack([xy, z])


def test_project_matches_cv2_projectPoints():
    cam = CameraModel.tello()
    P = _random_points()
    uv_cv, _ = cv2.projectPoints(P, np.zeros(3), np.zeros(3), cam.K, cam.dist_array)
    assert np.abs(cam.project(P) - uv_cv.reshape(-1, 2)).max() < 1e-6


def test_principal_point_lands_on_cx_cy():
    cam = CameraModel.tello()
    uv = cam.project(np.array([[0.0, 0.0, 2.0]]))[0]
    assert uv == pytest.approx([cam.cx, cam.cy], abs=1e-12)


def test_undistort_roundtrip_over_the_image_and_vs_opencv():
    cam = CameraModel.tello()
    uv = cam.pixel_grid(11).reshape(-1, 2)
    xy = cam.pixels_to_normalized(uv)
    assert np.abs(cam.normalized_to_pixels(xy) - uv).max() < 1e-8
    xy_cv = cv2.undistortPoints(uv.reshape(-1, 1, 2), cam.K, cam.dist_array).reshape(-1, 2)
    # OpenCV's default 5 fixed-point iterations are less exact than ours; agree to 1e-3.
    assert np.abs(xy_cv - xy).max() < 1e-3


def test_behind_camera_is_nan():
    cam = CameraModel.tello()
    assert np.isnan(cam.project(np.array([[0.1, 0.0, -1.0]]))).all()


def test_yaml_roundtrip_readable_by_opencv(tmp_path):
    cam = CameraModel.tello()
    path = tmp_path / "cam.yaml"
    cam.to_yaml(path)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert np.allclose(fs.getNode("camera_matrix").mat(), cam.K)
    fs.release()
    back = CameraModel.from_yaml(path)
    assert np.allclose(back.K, cam.K) and np.allclose(back.dist, cam.dist)
    assert (back.width, back.height) == (960, 720)


def test_yaml_errors_name_the_file_and_field(tmp_path):
    with pytest.raises(InputError, match="not found"):
        CameraModel.from_yaml(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("%YAML:1.0\n---\nimage_width: 960\nimage_height: 720\n")
    with pytest.raises(Exception, match="camera_matrix"):
        CameraModel.from_yaml(bad)


def test_scaled_camera_keeps_pixel_centre_convention():
    cam = CameraModel.tello()
    small = cam.scaled(0.25)
    P = _random_points(50)
    uv = cam.project(P)
    uv_small = small.project(P)
    assert np.allclose((uv + 0.5) * 0.25 - 0.5, uv_small, atol=1e-9)


def test_defocus_zero_at_focus_distance():
    cam = CameraModel.tello()
    assert cam.defocus_blur_px(cam.focus_distance_m) == pytest.approx(0.0, abs=1e-9)
    # Independent thin-lens formula: blur = f_px * A * |1/z - 1/zf|, A = aperture diameter.
    z = 0.5
    expected = cam.fx * 2 * cam.aperture_radius_m * abs(1 / z - 1 / cam.focus_distance_m)
    assert cam.defocus_blur_px(z) == pytest.approx(expected)


def test_tello_lens_follows_from_the_calibration_and_the_photo_facts():
    """DESIGN.md's photo facts: f = 1.98 mm (EXIF), fx = 1860 px at 2592x1936, the stream a central
    crop of ~1950 x 1460 native pixels (~4 per stream pixel), 55 deg horizontal / 66 deg diagonal."""
    from mirrorbench.optics.camera import tello_lens_summary

    cam = CameraModel.tello()
    t = tello_lens_summary()
    assert t["native_pixel_pitch_m"] == pytest.approx(1.98e-3 / 1860)
    assert t["native_pixels_per_stream_pixel"] == pytest.approx((1860 / cam.fx) ** 2)
    assert 3.9 < t["native_pixels_per_stream_pixel"] < 4.3
    assert t["stream_crop_native_px"] == pytest.approx((1950, 1460), rel=0.01)
    assert t["hfov_deg"] == pytest.approx(55, abs=0.5) and t["dfov_deg"] == pytest.approx(66, abs=0.5)
    assert cam.aperture_radius_m == pytest.approx(1.98e-3 / (2 * 2.2))
    # focused at the hyperfocal distance for one stream pixel: infinity blurs to one stream pixel
    # (the circle of confusion, diameter in stream pixels, at z -> infinity)
    assert cam.defocus_blur_px(1e12) == pytest.approx(1.0, rel=0.01)
    assert cam.defocus_blur_px(cam.focus_distance_m / 2) == pytest.approx(1.0, rel=0.01)
    from mirrorbench.config.sensor import SensorConfig

    c = SensorConfig()
    assert c.pixels_per_stream_pixel == pytest.approx(t["native_pixels_per_stream_pixel"])
    assert c.pixel_pitch_m == pytest.approx(t["native_pixel_pitch_m"])
