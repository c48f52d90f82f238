"""Body frame: T_body_marker composition, the nominal extrinsic, extrinsic files (OpenCV YAML
and TOML) and their errors."""

import math

import cv2
import numpy as np
import pytest

from mirrorbench.errors import ConfigError, InputError
from mirrorbench.optics import CameraMount
from mirrorbench.pose import T_body_marker, load_extrinsic, save_extrinsic
from mirrorbench.transforms import make_T, rot_x, rot_y, rot_z


def test_composition_maps_marker_centre_into_body():
    T_bc = make_T(rot_y(-0.2) @ rot_z(0.1), [0.04, 0.01, -0.02])
    T_cm = make_T(rot_x(2.5), [0.1, 0.8, 1.4])
    p_body = T_bc[:3, :3] @ T_cm[:3, 3] + T_bc[:3, 3]  # the marker origin, composed by hand
    assert np.allclose(T_body_marker(T_bc, T_cm)[:3, 3], p_body)
    with pytest.raises(InputError):
        T_body_marker(np.eye(3), T_cm)


def test_default_is_nominal_mount_pitched_ten_degrees_down():
    T = load_extrinsic()
    assert np.allclose(T, CameraMount().T_body_cam)
    axis_body = T[:3, :3] @ np.array([0.0, 0.0, 1.0])  # optical axis in FRD
    assert math.degrees(math.atan2(axis_body[2], axis_body[0])) == pytest.approx(10.0)
    # Camera x (image right) is body y (right).
    assert np.allclose(T[:3, :3] @ np.array([1.0, 0.0, 0.0]), [0.0, 1.0, 0.0])


@pytest.mark.parametrize("suffix", [".yaml", ".xml", ".toml"])
def test_save_load_roundtrip(tmp_path, suffix):
    T = make_T(rot_y(-0.15) @ rot_x(0.02), [0.05, -0.003, 0.01])
    p = save_extrinsic(tmp_path / f"ext{suffix}", T)
    assert np.allclose(load_extrinsic(p), T, atol=1e-12)
    assert [f.name for f in tmp_path.iterdir()] == [p.name]  # no temporary left behind


def test_yaml_with_R_and_t(tmp_path):
    R = rot_y(-0.3) @ CameraMount(tilt_down_deg=0).T_body_cam[:3, :3]
    t = np.array([[0.03], [0.0], [0.01]])
    p = tmp_path / "cam_imu.yaml"
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
    fs.write("R", R)
    fs.write("t", t)
    fs.release()
    T = load_extrinsic(p)
    assert np.allclose(T[:3, :3], R) and np.allclose(T[:3, 3], t.ravel())


def test_toml_mount_fields(tmp_path):
    p = tmp_path / "mount.toml"
    p.write_text("[mount]\ntilt_down_deg = 12.0\nlens_position_m = [0.05, 0.0, 0.01]\n")
    T = load_extrinsic(p)
    axis_body = T[:3, :3] @ np.array([0.0, 0.0, 1.0])
    assert math.degrees(math.atan2(axis_body[2], axis_body[0])) == pytest.approx(12.0)
    assert np.allclose(T[:3, 3], [0.05, 0.0, 0.01])
    p.write_text("tilt_down_deg = 8.0\n")  # top-level fields work too
    assert np.allclose(load_extrinsic(p), CameraMount(tilt_down_deg=8.0).T_body_cam)


@pytest.mark.parametrize("name, text, field", [
    ("a.toml", "T_body_cam = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n", "T_body_cam"),
    ("b.toml", "T_body_cam = [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n", "T_body_cam"),
    ("c.toml", "[mount]\ntilt_down_deg = 120.0\n", "mount.tilt_down_deg"),
    ("c2.toml", "[mount]\npitch_deg = 12.0\n", "mount.pitch_deg"),  # the old name: refused, naming the new one
    ("d.toml", "[mount]\ntilt = 1.0\n", "mount.tilt"),
    ("e.toml", "x = = 1\n", "(syntax)"),
    ("f.toml", "", "T_body_cam"),
    ("g.yaml", "%YAML:1.0\n---\nfoo: 1\n", "T_body_cam"),
    ("h.txt", "1 0 0 0\n", "(suffix)"),
])
def test_bad_files_name_file_and_field(tmp_path, name, text, field):
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_extrinsic(p)
    assert e.value.field == field and str(p) in str(e.value)


def test_missing_file_and_bad_save(tmp_path):
    with pytest.raises(ConfigError, match="nope.yaml"):
        load_extrinsic(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match="proper rotation"):
        save_extrinsic(tmp_path / "x.yaml", np.diag([1.0, 1.0, -1.0, 1.0]))
    assert list(tmp_path.iterdir()) == []
