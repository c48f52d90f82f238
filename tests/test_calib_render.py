"""Calibration on RENDERED images (Mitsuba), through the ``mirrorbench calibrate`` CLI.

Hand-eye: tiny frames (camera.scale 0.25, 16 spp), the paper's motion set 1-2-1-3-1 / 4-5-4-6-4,
a mount 0.7 deg pitch / 0.5 deg roll off nominal. Mirror: a 31.5 deg mirror (nominal 30), a
floor checkerboard in the top view, half-size frames, 4 views.
"""

import json
import math
import shutil

import cv2
import numpy as np
import pandas as pd
import pytest

from mirrorbench.calib.board import Checkerboard, board_pose, detect_corners
from mirrorbench.calib.mirror_calib import top_view_error_m
from mirrorbench.calib.pipeline import run_handeye_folder
from mirrorbench.cli import main
from mirrorbench.errors import InputError
from mirrorbench.optics.camera import CameraModel
from mirrorbench.optics.mirror import CameraMount, MirrorModel
from mirrorbench.transforms import apply_T, inv_T, reflection_T

pytestmark = pytest.mark.render


@pytest.fixture(scope="module")
def handeye_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("handeye")
    assert main(["calibrate", "handeye", "--simulate", "--out", str(d), "--seed", "3"]) == 0
    return d


@pytest.fixture(scope="module")
def mirror_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("mirror")
    assert main(["calibrate", "mirror", "--simulate", "--tilt-deg", "31.5", "--out", str(d), "--views", "4"]) == 0
    return d


def test_rendered_board_corners_match_the_projection(handeye_dir):
    # the renders are what the ground truth says (independent path: CameraModel.project)
    calib = json.loads((handeye_dir / "calib.json").read_text())
    truth = json.loads((handeye_dir / "truth.json").read_text())
    cam = CameraModel.from_dict(calib["camera"])
    board = Checkerboard(**calib["board"])
    from mirrorbench.calib.sequence import R_WORLD_BOARD_UPRIGHT
    from mirrorbench.transforms import make_T

    T_wboard = make_T(R_WORLD_BOARD_UPRIGHT, (0.0, 0.0, 1.2))
    T_bc = np.asarray(truth["T_body_cam_true"])
    for h in truth["holds"][:3]:
        img = cv2.imread(str(handeye_dir / f"hold_{h['index']:02d}.png"), cv2.IMREAD_GRAYSCALE)
        c = detect_corners(img, board)
        P = apply_T(inv_T(np.asarray(h["T_world_body"]) @ T_bc) @ T_wboard, board.corners())
        rms = np.sqrt(np.mean(np.sum((c - cam.project(P)) ** 2, axis=1)))
        assert rms < 0.3


def test_handeye_default_method_within_1deg_and_all_methods_reported(handeye_dir):
    out = json.loads((handeye_dir / "handeye.json").read_text())
    assert out["method"] == "park"
    assert out["rotation_error_deg"] < 1.0
    assert out["rotation_error_deg"] < out["nominal_rotation_error_deg"]
    assert set(out["per_method"]) == {"tsai", "park", "horaud", "andreff", "daniilidis"}
    for name, v in out["per_method"].items():
        assert v["rotation_error_deg"] is not None and v["rotation_error_deg"] < 1.5, name
    T = np.asarray(out["T_body_cam"])
    R_true = np.asarray(out["T_body_cam_true"])[:3, :3]
    assert math.degrees(math.acos((np.trace(T[:3, :3].T @ R_true) - 1) / 2)) == pytest.approx(
        out["rotation_error_deg"], abs=1e-6)
    fs = cv2.FileStorage(str(handeye_dir / "T_body_cam.yaml"), cv2.FILE_STORAGE_READ)
    assert np.allclose(fs.getNode("T_body_cam").mat(), T)
    fs.release()


def test_missing_image_is_refused(handeye_dir, tmp_path):
    d = tmp_path / "h"
    shutil.copytree(handeye_dir, d)
    im = pd.read_csv(d / "images.csv")
    im.drop(index=4).to_csv(d / "images.csv", index=False)
    with pytest.raises(InputError, match="has no image"):
        run_handeye_folder(d)
    assert main(["calibrate", "handeye", str(d)]) == 2
    # a blank frame (board not visible) is refused by name
    im.to_csv(d / "images.csv", index=False)
    cv2.imwrite(str(d / "hold_04.png"), np.full((180, 240), 128, np.uint8))
    with pytest.raises(InputError, match="hold_04.png"):
        run_handeye_folder(d)
    # ... unless skipped explicitly, which leaves a valid set
    out = run_handeye_folder(d, skip_missing=True, out_dir=tmp_path / "o")
    assert len(out["skipped"]) == 1 and out["rotation_error_deg"] < 1.0


def test_mirror_tilt_recovered_within_0p2deg(mirror_dir):
    out = json.loads((mirror_dir / "mirror.json").read_text())
    assert out["tilt_deg_true"] == 31.5
    assert abs(out["tilt_deg"] - 31.5) < 0.2
    assert out["offset_m"] < 0 and np.linalg.norm(out["normal_cam"]) == pytest.approx(1.0)


def test_nominal_mirror_misplaces_the_board_as_the_optics_model_predicts(mirror_dir):
    # Pose of the floor board from the top view, assuming the nominal 30 deg mirror, vs its
    # true place: the error must match top_view_error_m (the optics model), and vanish with
    # the calibrated plane.
    calib = json.loads((mirror_dir / "calib.json").read_text())
    res = json.loads((mirror_dir / "mirror.json").read_text())
    cam = CameraModel.from_dict(calib["camera"])
    board = Checkerboard(**calib["board"])
    T_bc = np.asarray(calib["T_body_cam"])
    mount = CameraMount.from_T(T_bc)
    g_nom = MirrorModel(**calib["mirror_nominal"]).geometry(mount)
    g_true = MirrorModel(**{**calib["mirror_nominal"], "tilt_deg": 31.5}).geometry(mount)
    D_cal = reflection_T(res["normal_cam"], res["offset_m"])
    mask = g_nom.mirror_mask(cam)
    for v in calib["views"][:2]:
        P = apply_T(inv_T(np.asarray(v["T_world_body"]) @ T_bc) @ np.asarray(calib["T_world_board"]), board.corners())
        img = cv2.imread(str(mirror_dir / v["file"]), cv2.IMREAD_GRAYSCALE)
        uv = detect_corners(img, board, mask=mask, predicted_px=cam.project(apply_T(g_nom.reflection_T, P)))
        T_v, _ = board_pose(uv, board, cam, mirrored=True)
        centre_v = T_v[:3, 3]  # the virtual board centre, as measured
        true_c = P.mean(axis=0)
        err_nom = np.linalg.norm(apply_T(g_nom.reflection_T, centre_v) - true_c)
        err_cal = np.linalg.norm(apply_T(D_cal, centre_v) - true_c)
        predicted = top_view_error_m(g_true.reflection_T, g_nom.reflection_T, true_c[None])[0]
        assert err_nom == pytest.approx(predicted, rel=0.15)
        assert err_cal < 0.25 * err_nom
