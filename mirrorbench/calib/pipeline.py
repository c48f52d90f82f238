"""Calibration folders -> results: hand-eye (images + IMU CSV) and mirror plane (images + poses).

Folder layouts: see :mod:`mirrorbench.calib.simulate` (the same layout serves real data: a
``calib.json`` with the camera, board and nominal mount, the images, and for hand-eye the IMU
CSV and ``images.csv`` with each image's timestamp on the IMU clock).

Outputs (what the pose stage reads):

- ``handeye.json``: ``T_body_cam`` (4x4 list, row-major; rotation estimated, translation the
  nominal mount's), ``method``, ``rotation_error_deg`` (vs ``T_body_cam_true`` when the folder
  has a ``truth.json``, else null), ``per_method`` errors/residuals, motion-set summary; plus
  ``T_body_cam.yaml``: the same matrix as an OpenCV FileStorage node ``T_body_cam``.
- ``mirror.json``: ``normal_cam``, ``offset_m`` (plane n.x = offset, camera frame, metres),
  ``tilt_deg`` (estimated), ``tilt_deg_true`` (when known), ``roll_deg``, ``rms_px``. A full
  ``MirrorGeometry`` for the pose stage: ``calibrated_geometry(MirrorModel(...).geometry(mount),
  MirrorPlane(normal_cam, offset_m))`` (:mod:`mirrorbench.calib.mirror_calib`).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from mirrorbench.calib.board import Checkerboard, board_pose, detect_corners
from mirrorbench.calib.handeye import DEFAULT_METHOD, MotionCheck, calibrate_handeye
from mirrorbench.calib.imu import read_imu_csv
from mirrorbench.calib.mirror_calib import calibrate_mirror
from mirrorbench.calib.stationary import detect_stationary, pair_images
from mirrorbench.errors import InputError
from mirrorbench.optics.camera import CameraModel
from mirrorbench.optics.mirror import CameraMount, MirrorModel
from mirrorbench.transforms import apply_T, inv_T, rotation_angle


def _read_calib(d: Path, kind: str) -> dict:
    p = d / "calib.json"
    if not p.is_file():
        raise InputError(f"{p}: not found (a {kind} calibration folder needs calib.json)")
    try:
        c = json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise InputError(f"{p}: not valid JSON ({e})") from None
    for k in ("camera", "board"):
        if k not in c:
            raise InputError(f"{p}: missing key '{k}'")
    return c


def _read_image(path: Path) -> np.ndarray:
    if not path.is_file():
        raise InputError(f"{path}: image missing")
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise InputError(f"{path}: not a readable image")
    return img


def _truth(d: Path) -> dict | None:
    p = d / "truth.json"
    return json.loads(p.read_text()) if p.is_file() else None


def write_T_yaml(path: Path, T: np.ndarray, name: str = "T_body_cam") -> None:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write(name, np.asarray(T, float))
    fs.release()


def run_handeye_folder(folder, method: str = DEFAULT_METHOD, out_dir=None, check: MotionCheck = MotionCheck(),
                       skip_missing: bool = False, drift: bool = True) -> dict:
    """Calibrate ``T_body_cam`` from a hand-eye folder; writes ``handeye.json`` (+ YAML) in
    ``out_dir`` (default: the folder) and returns the same dict.

    Every stationary interval must have an image (``images.csv``) whose board is detected,
    unless ``skip_missing`` (then such intervals are dropped and reported).
    """
    d = Path(folder)
    c = _read_calib(d, "hand-eye")
    camera = CameraModel.from_dict(c["camera"])
    board = Checkerboard(**c["board"])
    T_nom = np.asarray(c.get("T_body_cam_nominal", CameraMount().T_body_cam), float)
    imu = read_imu_csv(d / "imu.csv")
    ipath = d / "images.csv"
    if not ipath.is_file():
        raise InputError(f"{ipath}: not found (columns file, t_s)")
    images = pd.read_csv(ipath)
    if not {"file", "t_s"} <= set(images.columns):
        raise InputError(f"{ipath}: needs columns file, t_s")
    intervals = detect_stationary(imu)
    pairs = pair_images(intervals, images["t_s"].to_numpy(float))
    R_nav_body, T_cam_board, times, used, skipped = [], [], [], [], []
    for iv, k in zip(intervals, pairs):
        if k is None:
            msg = f"stationary interval {iv.index} (t = {iv.t_start_s:.1f}-{iv.t_stop_s:.1f} s) has no image"
            if not skip_missing:
                raise InputError(f"hand-eye refused: {msg}; capture one per hold (or --skip-missing)")
            skipped.append(msg)
            continue
        f = d / str(images["file"].iloc[k])
        corners = detect_corners(_read_image(f), board)
        if corners is None:
            msg = f"{f.name}: checkerboard {board.cols}x{board.rows} not found"
            if not skip_missing:
                raise InputError(f"hand-eye refused: {msg} (or --skip-missing)")
            skipped.append(msg)
            continue
        T, _ = board_pose(corners, board, camera)
        R_nav_body.append(iv.R_nav_body)
        T_cam_board.append(T)
        times.append(0.5 * (iv.t_start_s + iv.t_stop_s))
        used.append(f.name)
    res = calibrate_handeye(R_nav_body, T_cam_board, T_nom, method=method, check=check,
                            times_s=times if drift else None)
    truth = _truth(d)
    out = {"T_body_cam": res.T_body_cam.tolist(), "method": res.method, "translation": "nominal (unobservable: the "
           "IMU gives attitude only)", "residual_rms_deg": res.residual_rms_deg, "motions": res.motions,
           "n_stationary_intervals": len(intervals), "images_used": used, "skipped": skipped,
           "T_body_cam_true": None, "rotation_error_deg": None, "per_method": {}}
    R_true = None
    if truth is not None:
        T_true = np.asarray(truth["T_body_cam_true"], float)
        out["T_body_cam_true"] = T_true.tolist()
        R_true = T_true[:3, :3]
        out["rotation_error_deg"] = math.degrees(rotation_angle(res.T_body_cam[:3, :3], R_true))
        out["nominal_rotation_error_deg"] = math.degrees(rotation_angle(T_nom[:3, :3], R_true))
    for name, v in res.per_method.items():
        R = np.asarray(v["R_body_cam"])
        e = None
        if R_true is not None and np.isfinite(R).all():
            e = math.degrees(rotation_angle(R, R_true))
        out["per_method"][name] = {"R_body_cam": R.tolist(), "residual_rms_deg": v["residual_rms_deg"],
                                   "rotation_error_deg": e, "error": v.get("error")}
    o = Path(out_dir) if out_dir else d
    o.mkdir(parents=True, exist_ok=True)
    (o / "handeye.json").write_text(json.dumps(out, indent=1))
    write_T_yaml(o / "T_body_cam.yaml", res.T_body_cam)
    return out


def load_mirror_observations(folder) -> dict:
    """Detected top-view corners and the known real corners of every view of a mirror folder:
    ``{"camera", "board", "T_body_cam", "mirror_nominal", "P_views" (camera frame, m),
    "uv_views" (px), "files", "calib"}``."""
    d = Path(folder)
    c = _read_calib(d, "mirror")
    for k in ("T_body_cam", "T_world_board", "mirror_nominal", "views"):
        if k not in c:
            raise InputError(f"{d / 'calib.json'}: missing key '{k}'")
    camera = CameraModel.from_dict(c["camera"])
    board = Checkerboard(**c["board"])
    T_bc = np.asarray(c["T_body_cam"], float)
    T_wboard = np.asarray(c["T_world_board"], float)
    mir_nom = MirrorModel(**c["mirror_nominal"])
    g_nom = mir_nom.geometry(CameraMount.from_T(T_bc))
    mask = g_nom.mirror_mask(camera)
    P_views, uv_views, used = [], [], []
    for v in c["views"]:
        f = d / v["file"]
        P = apply_T(inv_T(np.asarray(v["T_world_body"], float) @ T_bc) @ T_wboard, board.corners())
        pred = camera.project(apply_T(g_nom.reflection_T, P))
        corners = detect_corners(_read_image(f), board, mask=mask, predicted_px=pred)
        if corners is None:
            raise InputError(f"{f}: checkerboard {board.cols}x{board.rows} not found in the top view")
        P_views.append(P)
        uv_views.append(corners)
        used.append(f.name)
    return {"camera": camera, "board": board, "T_body_cam": T_bc, "mirror_nominal": mir_nom,
            "P_views": P_views, "uv_views": uv_views, "files": used, "calib": c}


def run_mirror_folder(folder, out_dir=None, min_views: int = 1) -> dict:
    """Estimate the mirror plane from a mirror folder; writes ``mirror.json`` and returns it."""
    d = Path(folder)
    obs = load_mirror_observations(d)
    camera, board, T_bc, mir_nom = obs["camera"], obs["board"], obs["T_body_cam"], obs["mirror_nominal"]
    P_views, uv_views, used = obs["P_views"], obs["uv_views"], obs["files"]
    if len(P_views) < min_views:
        raise InputError(f"mirror calibration: {len(P_views)} view(s), need {min_views}")
    plane = calibrate_mirror(P_views, uv_views, camera, board)
    out = plane.to_dict(T_bc)
    out.update({"tilt_deg_nominal": mir_nom.tilt_deg, "images_used": used, "tilt_deg_true": None,
                "tilt_error_deg": None})
    truth = _truth(d)
    if truth is not None:
        out["tilt_deg_true"] = float(truth["tilt_deg"])
        out["tilt_error_deg"] = out["tilt_deg"] - out["tilt_deg_true"]
        n_t = np.asarray(truth["normal_cam"], float)
        out["normal_error_deg"] = math.degrees(math.acos(float(np.clip(n_t @ plane.normal_cam, -1, 1))))
        out["offset_error_m"] = plane.offset_m - float(truth["offset_m"])
    o = Path(out_dir) if out_dir else d
    o.mkdir(parents=True, exist_ok=True)
    (o / "mirror.json").write_text(json.dumps(out, indent=1))
    return out
