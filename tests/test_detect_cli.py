"""``mirrorbench detect`` end to end on synthetic frames made from known poses.

The marker corners are projected from a chosen ``T_cam_marker`` (forward view) or its mirror
image ``D @ T_cam_marker`` (mirror view) with the camera model, and the texture is warped onto
them; the CLI must return that pose (real marker in the real camera) and those corners.
"""

import json

import cv2
import numpy as np
import pytest

from mirrorbench.cli import main
from mirrorbench.pose.commands import load_detections
from mirrorbench.detect.synthetic import background, paste_marker
from mirrorbench.markers.nested import NestedMarker
from mirrorbench.optics import CameraModel, CameraMount, MirrorModel
from mirrorbench.transforms import apply_T, make_T, rot_x, rotation_angle
from mirrorbench.optics import camera_model, camera_mount, mirror_model


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    cam = CameraModel.tello()
    geom = MirrorModel().geometry(CameraMount())
    marker = NestedMarker()
    X = marker.corners("outer")
    # forward: 1.3 m ahead, below the axis, tilted back 60 deg (a floor-ish view)
    T_fwd = make_T(rot_x(np.radians(-120)), [0.05, 0.35, 1.3])
    uv_fwd = cam.project(apply_T(T_fwd, X))
    # mirror: choose the virtual marker pose in view, then the real one is its reflection
    T_virt = make_T(rot_x(np.radians(-130)), [-0.03, -0.25, 1.6])
    T_mir = geom.reflection_T @ T_virt @ np.diag([1.0, -1.0, 1.0, 1.0])  # real marker: proper rotation
    assert np.linalg.det(T_mir[:3, :3]) > 0
    uv_mir = cam.project(apply_T(geom.reflection_T @ T_mir, X))
    d = tmp_path_factory.mktemp("frames")
    bg = background()
    cv2.imwrite(str(d / "f0.png"), paste_marker(bg, uv_fwd))
    cv2.imwrite(str(d / "f1.png"), paste_marker(bg, uv_mir))
    cv2.imwrite(str(d / "f2.png"), bg)
    return d, {"f0.png": ("forward", T_fwd, uv_fwd), "f1.png": ("mirror", T_mir, uv_mir)}


def test_cli_writes_detections_with_real_poses(frames, tmp_path, capsys):
    d, truth = frames
    out = tmp_path / "res.parquet"
    ann = tmp_path / "ann"
    assert main(["detect", str(d), "--camera", "tello", "--out", str(out), "--annotate", str(ann)]) == 0
    df = load_detections(out)
    assert set(df["image"]) == {"f0.png", "f1.png"}      # nothing in the empty frame
    for name, (view, T, uv) in truth.items():
        r = df[(df.image == name) & (df.marker == "outer")]
        assert len(r) == 1
        r = r.iloc[0]
        assert r.view == view and r.id == 35 and r.method == "opencv"
        assert np.abs(r.corners_px - uv).max() < 0.6
        T_est = r.T_cam_marker
        assert np.linalg.det(T_est[:3, :3]) == pytest.approx(1.0, abs=1e-6)
        assert np.linalg.norm(T_est[:3, 3] - T[:3, 3]) < 0.02                    # < 2 cm
        assert np.degrees(rotation_angle(T_est[:3, :3], T[:3, :3])) < 2.0     # < 2 deg
    assert sorted(p.name for p in ann.iterdir()) == ["f0.png", "f1.png", "f2.png"]
    assert "marker found in 2" in capsys.readouterr().out


def test_cli_camera_from_manifest(frames, tmp_path):
    from mirrorbench.config.scene import load_scene

    d, truth = frames
    scene = load_scene("scenes/table1_indoor.toml")
    cam, mount = camera_model(scene), camera_mount(scene)
    geom = mirror_model(scene).geometry(mount)
    man = {"format": "mirrorbench-dataset", "camera": cam.to_dict(), "scene": scene.to_dict(),
           "mirror_plane_cam": {"normal": geom.normal_cam.tolist(), "offset_m": geom.offset_m},
           "T_body_cam": mount.T_body_cam.tolist(),
           "markers": {"outer": {"name": "outer", "id": 35, "side_m": 0.25},
                       "inner": {"name": "inner", "id": 18, "side_m": 0.25 / 7}}}
    (tmp_path / "manifest.json").write_text(json.dumps(man))
    out = tmp_path / "r.parquet"
    assert main(["detect", str(d / "f1.png"), "--camera-from", str(tmp_path / "manifest.json"),
                 "--out", str(out)]) == 0
    r = load_detections(out).iloc[0]
    assert r.view == "mirror" and np.linalg.norm(r.T_cam_marker[:3, 3] - truth["f1.png"][1][:3, 3]) < 0.02


def test_cli_bad_inputs_fail_cleanly(frames, tmp_path, capsys):
    d, _ = frames
    bad = tmp_path / "in"
    bad.mkdir()
    (bad / "a.png").write_bytes((d / "f0.png").read_bytes())
    (bad / "b.png").write_bytes(b"garbage")
    out = tmp_path / "res.parquet"
    assert main(["detect", str(bad), "--camera", "tello", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "b.png" in err and "corrupt" in err
    assert not out.exists() and not list(tmp_path.glob(".tmp-*"))
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((360, 480), np.uint8))
    assert main(["detect", str(small), "--camera", "tello"]) == 2
    assert "960x720" in capsys.readouterr().err
    assert main(["detect", str(d)]) == 2                      # no camera given
    assert main(["detect", str(tmp_path / "nope"), "--camera", "tello"]) == 2
    assert main(["detect", str(d), "--camera", str(tmp_path / "cam.yaml")]) == 2
