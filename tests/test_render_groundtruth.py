"""Rendered images agree with the analytic ground truth (``points_in_views``) in both views.

Full-resolution (960x720) pinhole renders with the Tello distortion: checkerboards facing the
camera (forward view) and facing the virtual camera (mirror view, seen through the real mirror
geometry), refined with ``cv2.cornerSubPix``; and the nested marker decoded by OpenCV ArUco in
each view (the mirror half flipped top-to-bottom first), whose corner order must match the
ground truth's (real corner i <-> image corner i; the mirror image's order is mirrored).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from mirrorbench.config.scene import scene_from_dict
from mirrorbench.optics.mirror import points_in_views
from mirrorbench.transforms import apply_T, inv_T, make_T, rot_x, rot_y
from mirrorbench.markers import marker_model
from mirrorbench.optics import camera_model, camera_mount, mirror_model

SQ_PX = 16          # texels per checker square
NX, NY = 7, 5       # squares across / down (inner corners: 6 x 4)
SQ_M = 0.03         # square side (m)
F_Y = np.diag([1.0, -1.0, 1.0, 1.0])

pytestmark = pytest.mark.render


def checkerboard():
    img = np.full(((NY + 2) * SQ_PX, (NX + 2) * SQ_PX), 255, np.uint8)
    for j in range(NY):
        for i in range(NX):
            if (i + j) % 2 == 0:
                img[(j + 1) * SQ_PX:(j + 2) * SQ_PX, (i + 1) * SQ_PX:(i + 2) * SQ_PX] = 0
    size = ((NX + 2) * SQ_M, (NY + 2) * SQ_M)
    xs = (np.arange(1, NX) - NX / 2) * SQ_M
    ys = (np.arange(1, NY) - NY / 2) * SQ_M
    X, Y = np.meshgrid(xs, ys)
    corners = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)
    return img, size, corners


def scene():
    return scene_from_dict({
        "camera": {"aperture_radius_m": 0.0},
        "rig": {"height_m": 1.5, "distance_m": 3.0},
        "floor": {"texture": "none", "roughness": 1.0, "color": [0.3, 0.3, 0.3]},
        "lighting": {"kind": "indoor", "ambient": 1.0, "panels": []},
        "render": {"spp": 64, "max_depth": 3},
    })


def pose_cam(camera, geom, uv, rng_m, R_tilt, view):
    """T_cam_object for an object centred on the chief ray of pixel ``uv`` at path length
    ``rng_m``, facing the (virtual, for ``view='mirror'``) camera, tilted by ``R_tilt``."""
    d = camera.pixel_rays(np.array([uv], float))[0]
    T_v = make_T(np.diag([1.0, -1.0, -1.0]) @ R_tilt, d * rng_m)  # faces the camera, y = image up
    if view == "forward":
        return T_v
    return geom.reflection_T @ T_v @ F_Y  # the real object whose mirror image is T_v (up to a y flip)


def signed_area(px):
    x, y = px[:, 0], px[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def to_gray(img):
    g = img[..., 1]
    g = g / np.percentile(g, 99.5)
    return (np.clip(g, 0, 1) ** (1 / 2.2) * 255).astype(np.uint8)


def detect_aruco(gray):
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_50),
                                  cv2.aruco.DetectorParameters())
    p = det.getDetectorParameters()
    p.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det.setDetectorParameters(p)
    corners, ids, _ = det.detectMarkers(gray)
    return {} if ids is None else {int(i): c.reshape(4, 2).astype(float) for i, c in zip(ids.ravel(), corners)}


LAYOUTS = [  # (forward board, mirror board, marker) as (pixel, path length m, tilt, view)
    {"boards": [((300, 560), 1.0, rot_y(np.radians(25)), "forward"),
                ((640, 130), 0.8, rot_x(np.radians(-20)), "mirror")],
     "marker": ((660, 560), 1.2, rot_x(np.radians(15)), "forward")},
    {"boards": [((650, 600), 1.2, rot_x(np.radians(-25)), "forward"),
                ((300, 110), 0.9, rot_y(np.radians(20)), "mirror")],
     "marker": ((640, 150), 1.1, rot_y(np.radians(-15)), "mirror")},
]


def test_corners_match_ground_truth_in_both_views():
    from mirrorbench.render.renderer import Renderer

    sc = scene()
    cam, mount = camera_model(sc), camera_mount(sc)
    geom = mirror_model(sc).geometry(mount)
    T_world_body = sc.T_world_body()
    T_world_cam = T_world_body @ mount.T_body_cam
    board_img, board_size, board_pts = checkerboard()
    marker = marker_model(sc)
    planes = [{"name": f"b{i}", "image": board_img, "size_m": board_size, "T_world_plane": np.eye(4)}
              for i in range(2)]
    r = Renderer(sc, textured_planes=planes)
    errors = {"forward": [], "mirror": []}
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    for k, lay in enumerate(LAYOUTS):
        poses, gts = {}, []
        for i, (uv, rng_m, R, view) in enumerate(lay["boards"]):
            T_cam_board = pose_cam(cam, geom, uv, rng_m, R, view)
            poses[f"b{i}"] = T_world_cam @ T_cam_board
            v = points_in_views(cam, geom, apply_T(T_cam_board, board_pts), margin_px=8)[view]
            assert v["visible"].all(), (k, i, view)
            gts.append((view, v["px"]))
        uv, rng_m, R, mview = lay["marker"]
        T_cam_marker = pose_cam(cam, geom, uv, rng_m, R, mview)
        img = r.render(T_world_body, T_world_cam @ T_cam_marker, spp=64, seed=k, plane_poses=poses)
        gray = to_gray(img)
        for view, gt in gts:
            start = (gt + 0.6).astype(np.float32).reshape(-1, 1, 2)  # 0.85 px off the truth
            found = cv2.cornerSubPix(gray, start, (5, 5), (-1, -1), crit).reshape(-1, 2)
            errors[view].append(found - gt)
        # ---- the nested marker: ArUco in that view, corner order vs ground truth
        gt_m = points_in_views(cam, geom, apply_T(T_cam_marker, marker.corners("outer")))[mview]
        assert gt_m["visible"].all()
        if mview == "forward":
            found = detect_aruco(gray)
        else:
            flipped = detect_aruco(gray[::-1].copy())
            found = {i: np.stack([c[:, 0], cam.height - 1 - c[:, 1]], 1) for i, c in flipped.items()}
        assert marker.outer_id in found, (mview, sorted(found))
        err = np.linalg.norm(found[marker.outer_id] - gt_m["px"], axis=1)
        print(f"marker {mview}: ArUco outer corners vs ground truth, max {err.max():.3f} px")
        assert err.max() < 1.0, (mview, err)
        area = signed_area(gt_m["px"])
        # OpenCV image axes (x right, y down): a marker facing the camera runs TL->TR->BR->BL with
        # positive signed area; its mirror image runs the other way.
        assert (area > 0) == (mview == "forward"), (mview, area)
    stats = dict(r.stats)
    r.close()
    for view, e in errors.items():
        e = np.concatenate(e)
        rms = float(np.sqrt((e ** 2).sum(axis=1).mean()))
        print(f"{view}: {len(e)} corners, RMS {rms:.3f} px, max {np.abs(e).max():.3f} px")
        assert rms < 0.15, (view, rms)
    assert stats["compilations_per_render"][1] == 0
