"""Rendered calibration sessions with known ground truth, written as calibration folders.

Hand-eye folder (``write_handeye_session``)::

    DIR/calib.json    camera (CameraModel.to_dict), board, T_body_cam_nominal
    DIR/imu.csv       t_s, roll_deg, pitch_deg, yaw_deg  (the Tello attitude stream)
    DIR/images.csv    file, t_s                           (one image per stationary hold)
    DIR/hold_XX.png   8-bit sRGB renders
    DIR/truth.json    T_body_cam_true, the holds' true poses (simulation only)

Mirror folder (``write_mirror_session``)::

    DIR/calib.json    camera, board, T_body_cam, T_world_board, mirror_nominal (MirrorModel
                      fields), views [{file, T_world_body}]  (the tripod poses, measured)
    DIR/view_XX.png   renders with the mirror at its true tilt
    DIR/truth.json    mirror_true (fields), normal_cam, offset_m, tilt_deg (simulation only)

The camera-IMU session is rendered without the mirror (the board is seen in the full frame,
as with the mirror support taken off); the mirror session has the mirror at its true tilt and a
checkerboard flat on the floor, seen in the top view.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from mirrorbench.calib.board import Checkerboard
from mirrorbench.calib.imu import write_imu_csv
from mirrorbench.calib.sequence import CalibrationSequence, SequenceConfig, generate_sequence
from mirrorbench.config.scene import load_scene
from mirrorbench.errors import InputError
from mirrorbench.optics.mirror import MirrorModel, points_in_views
from mirrorbench.transforms import apply_T, inv_T, make_T
from mirrorbench.optics import camera_model, camera_mount, mirror_model

DEFAULT_SCENE = Path(__file__).resolve().parents[2] / "scenes" / "table1_indoor.toml"
#: Under the floor, out of sight (the scene's landing marker is not wanted here); the rig keeps
#: its place (it is positioned from the marker's x, y), inside the Table 1 room.
MARKER_AWAY = "marker.position_m=[0.0, 0.0, -5.0]"
#: A board flat on the floor: plane x = world -y, plane y = world +x (away from the drone), z up.
R_WORLD_BOARD_FLAT = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def _write_png(path: Path, rgb_linear: np.ndarray) -> None:
    from mirrorbench.dataset.writer import linear_to_srgb8

    img = linear_to_srgb8(rgb_linear)
    if not cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
        raise InputError(f"{path}: could not write image")


def _board_dict(b: Checkerboard) -> dict:
    return dataclasses.asdict(b)


def write_handeye_session(out_dir, cfg: SequenceConfig = SequenceConfig(), seed: int = 0, scale: float = 0.25,
                          spp: int = 16, scene_path=DEFAULT_SCENE, px_per_square: int = 24) -> CalibrationSequence:
    """Render a hand-eye session (true mount ``cfg.mount_true``) into ``out_dir``."""
    from mirrorbench.render.renderer import Renderer

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    seq = generate_sequence(cfg, seed=seed)
    m = cfg.mount_true
    scene = load_scene(scene_path, [f"camera.scale={scale}", "mirror.enabled=false", MARKER_AWAY,
                                    f"mount.tilt_down_deg={m.tilt_down_deg}", f"mount.roll_deg={m.roll_deg}",
                                    f"mount.yaw_deg={m.yaw_deg}",
                                    "mount.lens_position_m=[%r, %r, %r]" % tuple(float(x) for x in m.lens_position_m)])
    if not np.allclose(camera_mount(scene).T_body_cam, seq.T_body_cam_true):
        raise InputError("hand-eye simulation: scene mount and sequence mount disagree")
    b = cfg.board
    planes = [{"name": "board", "image": b.image(px_per_square), "size_m": b.size_m, "T_world_plane": seq.T_world_board}]
    rows = []
    r = Renderer(scene, textured_planes=planes)
    try:
        for h in seq.holds:
            img = r.render(h["T_world_body"], spp=spp, seed=seed * 1000 + h["index"])
            name = f"hold_{h['index']:02d}.png"
            _write_png(out / name, img)
            rows.append({"file": name, "t_s": h["t_image_s"]})
        camera = r.camera
    finally:
        r.close()
    pd.DataFrame(rows).to_csv(out / "images.csv", index=False)
    write_imu_csv(seq.imu, out / "imu.csv")
    calib = {"kind": "handeye", "camera": camera.to_dict(), "board": _board_dict(b),
             "T_body_cam_nominal": seq.T_body_cam_nominal.tolist()}
    (out / "calib.json").write_text(json.dumps(calib, indent=1))
    truth = {"T_body_cam_true": seq.T_body_cam_true.tolist(), "seed": seed,
             "imu_model": dataclasses.asdict(cfg.imu),
             "holds": [{"index": h["index"], "pose": h["pose"], "t_start_s": h["t_start_s"],
                        "t_stop_s": h["t_stop_s"], "T_world_body": h["T_world_body"].tolist()} for h in seq.holds]}
    (out / "truth.json").write_text(json.dumps(truth, indent=1))
    return seq


# ---------------------------------------------------------------------------------- mirror
@dataclasses.dataclass(frozen=True)
class MirrorSessionConfig:
    """Views of a floor checkerboard through the mirror.

    ``views``: (lens height m, heading deg, body pitch deg, where the board centre sits in the
    top view as a fraction of the split row) per view; the tripod is placed so that the board
    centre is seen there (aimed with the nominal mirror).
    """

    tilt_true_deg: float = 31.5
    tilt_nominal_deg: float = 30.0
    board: Checkerboard = Checkerboard(cols=7, rows=4, square_m=0.035, margin_squares=0.7)
    views: tuple = ((0.8, 0.0, 0.0, 0.5), (0.9, 20.0, 3.0, 0.45), (1.0, -20.0, -3.0, 0.55),
                    (0.85, 10.0, 5.0, 0.5), (0.95, -10.0, -5.0, 0.45), (0.75, 30.0, 0.0, 0.55),
                    (1.05, -30.0, 2.0, 0.5), (0.9, 0.0, -2.0, 0.4))
    margin_px: float = 4.0


def _aim_mirror_view(scene, camera, T_body_cam, geom_nominal, height_m, yaw_deg, pitch_deg, v_frac, target_w):
    from mirrorbench.transforms import R_WORLD_BODY_LEVEL
    from mirrorbench.transforms import rot_y, rot_z

    R_wb = rot_z(math.radians(yaw_deg)) @ R_WORLD_BODY_LEVEL @ rot_y(math.radians(pitch_deg))
    split = np.nanmedian(geom_nominal.split_rows(camera))
    uv = np.array([[camera.cx, v_frac * split]])
    d = camera.pixel_rays(uv)[0]
    hit, t, p = geom_nominal.ray_hits(np.zeros((1, 3)), d[None])
    if not hit[0]:
        raise InputError("mirror simulation: aiming ray misses the mirror")
    n = geom_nominal.normal_cam
    dr = d - 2 * (d @ n) * n
    R_wc = R_wb @ T_body_cam[:3, :3]
    p_rel, dw = R_wc @ p[0], R_wc @ dr
    s = (target_w[2] - height_m - p_rel[2]) / dw[2]
    lens = target_w - p_rel - s * dw
    return make_T(R_wb, lens - R_wb @ T_body_cam[:3, 3])


def write_mirror_session(out_dir, cfg: MirrorSessionConfig = MirrorSessionConfig(), seed: int = 0,
                         scale: float = 0.5, spp: int = 16, scene_path=DEFAULT_SCENE, px_per_square: int = 24,
                         n_views: int | None = None) -> dict:
    """Render views of a floor board through a mirror at ``cfg.tilt_true_deg`` into ``out_dir``."""
    from mirrorbench.render.renderer import Renderer

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scene = load_scene(scene_path, [f"camera.scale={scale}", f"mirror.tilt_deg={cfg.tilt_true_deg}", MARKER_AWAY])
    camera = camera_model(scene)
    mount = camera_mount(scene)
    T_bc = mount.T_body_cam
    mir_true = mirror_model(scene)
    mir_nom = dataclasses.replace(mir_true, tilt_deg=cfg.tilt_nominal_deg)
    g_true, g_nom = mir_true.geometry(mount), mir_nom.geometry(mount)
    b = cfg.board
    target = np.array([0.0, 0.0, 0.0])
    T_world_board = make_T(R_WORLD_BOARD_FLAT, target)
    views = list(cfg.views)[: n_views or len(cfg.views)]
    poses = []
    for h, yaw, pitch, vf in views:
        T_wb = _aim_mirror_view(scene, camera, T_bc, g_nom, h, yaw, pitch, vf, target)
        P = apply_T(inv_T(T_wb @ T_bc) @ T_world_board, b.corners())
        vis = points_in_views(camera, g_true, P, margin_px=cfg.margin_px)
        vis_n = points_in_views(camera, g_nom, P, margin_px=cfg.margin_px)
        if not (vis["mirror"]["visible"].all() and vis_n["mirror"]["visible"].all()):
            raise InputError(f"mirror simulation: view (h={h}, yaw={yaw}, pitch={pitch}) does not show the "
                             "whole board in the top view; change MirrorSessionConfig.views")
        poses.append(T_wb)
    planes = [{"name": "board", "image": b.image(px_per_square), "size_m": b.size_m, "T_world_plane": T_world_board}]
    r = Renderer(scene, textured_planes=planes)
    rec = []
    try:
        for i, T_wb in enumerate(poses):
            _write_png(out / f"view_{i:02d}.png", r.render(T_wb, spp=spp, seed=seed * 1000 + i))
            rec.append({"file": f"view_{i:02d}.png", "T_world_body": T_wb.tolist()})
    finally:
        r.close()
    calib = {"kind": "mirror", "camera": camera.to_dict(), "board": _board_dict(b), "T_body_cam": T_bc.tolist(),
             "T_world_board": T_world_board.tolist(), "mirror_nominal": dataclasses.asdict(mir_nom), "views": rec}
    (out / "calib.json").write_text(json.dumps(calib, indent=1))
    truth = {"mirror_true": dataclasses.asdict(mir_true), "tilt_deg": cfg.tilt_true_deg,
             "normal_cam": g_true.normal_cam.tolist(), "offset_m": g_true.offset_m}
    (out / "truth.json").write_text(json.dumps(truth, indent=1))
    return {"calib": calib, "truth": truth}
