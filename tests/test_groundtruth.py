"""Ground truth vs independent computations: cv2.projectPoints, a mirrored object built in the
world frame, the virtual camera, and the coverage intervals."""

import dataclasses

import cv2
import numpy as np
import pytest

from mirrorbench.config.scene import load_scene
from mirrorbench.dataset.groundtruth import COLUMNS, frame_ground_truth
from mirrorbench.optics.coverage import scene_coverage
from mirrorbench.transforms import apply_T, inv_T, make_T, rot_x, rot_y
from mirrorbench.markers import marker_model
from mirrorbench.optics import camera_model, camera_mount, mirror_model


@pytest.fixture(scope="module")
def scene():
    return load_scene("scenes/table1_indoor.toml")


def rows(recs, marker, view):
    (r,) = [x for x in recs if x["marker"] == marker and x["view"] == view]
    return r


def world_corners(scene, T_world_marker, part):
    return apply_T(T_world_marker, marker_model(scene).corners(part))


def project_cv(cam, T_cam_world, P_world):
    rvec, _ = cv2.Rodrigues(T_cam_world[:3, :3])
    uv, _ = cv2.projectPoints(P_world.reshape(-1, 1, 3), rvec, T_cam_world[:3, 3], cam.K, cam.dist_array)
    return uv.reshape(-1, 2)


def signed_area(px):
    x, y = px[:, 0], px[:, 1]
    return 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)


POSES = [(1.0, 0.0, 0.0), (1.1, 0.05, 10.0), (3.0, 0.0, 0.0), (3.6, -0.2, -20.0), (2.0, 0.1, 45.0)]


@pytest.mark.parametrize("dist,lat,yaw", POSES)
def test_columns_and_forward_corners_match_opencv(scene, dist, lat, yaw):
    s = scene.with_overrides({"rig.distance_m": dist, "rig.lateral_m": lat, "marker.yaw_deg": yaw})
    T_wb, T_wm = s.T_world_body(), s.T_world_marker()
    recs = frame_ground_truth(s, T_wb, T_wm)
    assert len(recs) == 4 and all(set(COLUMNS) <= set(r) for r in recs)
    cam = camera_model(s)
    T_cam_world = inv_T(T_wb @ camera_mount(s).T_body_cam)
    for part in ("outer", "inner"):
        r = rows(recs, part, "forward")
        P = world_corners(s, T_wm, part)
        expect = project_cv(cam, T_cam_world, P)
        ok = np.isfinite(r["corners_px"]).all(axis=1) & (np.abs(expect) < 1e4).all(axis=1)
        assert ok.any()
        assert np.allclose(r["corners_px"][ok], expect[ok], atol=1e-6)
        assert np.allclose(r["T_world_cam"] @ r["T_cam_marker"], T_wm)
        assert np.allclose(r["T_world_body"] @ r["T_body_marker"], T_wm)
        assert r["side_m"] == pytest.approx(s.marker.side_m if part == "outer" else s.marker.side_m / 7)


@pytest.mark.parametrize("dist,lat,yaw", POSES)
def test_mirror_corners_are_the_reflected_object(scene, dist, lat, yaw):
    """Reflect the marker's world corners in the mirror plane (built here in the world frame
    from three points of the mirror rectangle) and project with OpenCV."""
    s = scene.with_overrides({"rig.distance_m": dist, "rig.lateral_m": lat, "marker.yaw_deg": yaw})
    T_wb, T_wm = s.T_world_body(), s.T_world_marker()
    recs = frame_ground_truth(s, T_wb, T_wm)
    cam = camera_model(s)
    T_wc = T_wb @ camera_mount(s).T_body_cam
    g = mirror_model(s).geometry(camera_mount(s))
    a, b, c = apply_T(T_wc, g.corners_cam[:3])
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n)
    for part in ("outer", "inner"):
        P = world_corners(s, T_wm, part)
        mirrored = P - 2.0 * ((P - a) @ n)[:, None] * n  # the mirrored object point set
        expect = project_cv(cam, inv_T(T_wc), mirrored)
        r = rows(recs, part, "mirror")
        assert np.allclose(r["corners_px"], expect, atol=1e-6)
        # optical path = distance from the lens to the mirrored centre
        centre = T_wm[:3, 3] - 2.0 * ((T_wm[:3, 3] - a) @ n) * n
        assert r["distance_m"] == pytest.approx(np.linalg.norm(centre - T_wc[:3, 3]), abs=1e-9)
        rf = rows(recs, part, "forward")
        assert rf["distance_m"] == pytest.approx(np.linalg.norm(T_wm[:3, 3] - T_wc[:3, 3]), abs=1e-9)


@pytest.mark.parametrize("dist", [1.0, 3.0, 2.0])
def test_corner_order_is_mirrored_between_views(scene, dist):
    s = scene.with_overrides({"rig.distance_m": dist})
    recs = frame_ground_truth(s, s.T_world_body())
    for part in ("outer", "inner"):
        af, am = signed_area(rows(recs, part, "forward")["corners_px"]), signed_area(rows(recs, part, "mirror")["corners_px"])
        assert af * am < 0


def test_visibility_follows_coverage(scene):
    cov = scene_coverage(scene)
    mid = lambda iv: 0.5 * (iv[0] + iv[1])
    for d, expect in ((mid(cov.mirror[0]), (False, True)), (mid(cov.blind[0]), (False, False)),
                      (cov.forward[0][0] + 1.0, (True, False))):
        s = scene.with_overrides({"rig.distance_m": d})
        recs = frame_ground_truth(s, s.T_world_body())
        for part in ("outer", "inner"):
            got = (rows(recs, part, "forward")["in_view"], rows(recs, part, "mirror")["in_view"])
            assert got == expect, (d, part)
            for v in ("forward", "mirror"):
                r = rows(recs, part, v)
                assert r["in_view"] == bool(r["corner_visible"].all())


def test_edge_margin_is_distance_to_the_split(scene):
    """The mirror edge sits on the optical axis, so the split is the row v = cy (to 0.05 px, see
    test_mirror); the margin is then min(v - cy) for the forward view and min(cy - v) above."""
    cam = camera_model(scene)
    for d in (1.0, 3.0, 2.0):
        s = scene.with_overrides({"rig.distance_m": d})
        for r in frame_ground_truth(s, s.T_world_body()):
            v = r["corners_px"][:, 1]
            expect = np.min(v - cam.cy) if r["view"] == "forward" else np.min(cam.cy - v)
            assert r["edge_margin_px"] == pytest.approx(expect, abs=0.1)
            # thin-lens circle of confusion of the edge: fx * 2a * |1/z - 1/z_focus|
            z = 0.010
            blur = cam.fx * 2 * cam.aperture_radius_m * abs(1 / z - 1 / cam.focus_distance_m)
            assert r["edge_blur_px"] == pytest.approx(blur, rel=1e-3)


def test_virtual_camera_pose_sees_the_flipped_mirror_image(scene):
    """With no distortion, the real marker projected by the virtual camera is the mirror-view
    image flipped top-to-bottom about cy: v_virtual = 2 cy - v_mirror."""
    s = scene.with_overrides({"rig.distance_m": 1.0})
    cam = dataclasses.replace(camera_model(s), dist=(0, 0, 0, 0, 0))
    recs = frame_ground_truth(s, s.T_world_body(), camera=cam)
    for part in ("outer", "inner"):
        r = rows(recs, part, "mirror")
        P = apply_T(r["T_vcam_marker"], marker_model(s).corners(part))
        uv = cam.project(P)
        assert np.allclose(uv[:, 0], r["corners_px"][:, 0], atol=1e-6)
        assert np.allclose(uv[:, 1], 2 * cam.cy - r["corners_px"][:, 1], atol=1e-6)
        assert np.linalg.det(r["T_vcam_marker"][:3, :3]) == pytest.approx(1.0)
        # a proper pose: the virtual image of the real marker keeps the printed order
        assert signed_area(uv) * signed_area(rows(recs, part, "forward")["corners_px"]) > 0


def test_side_px_of_a_fronto_parallel_marker(scene):
    cam = dataclasses.replace(camera_model(scene), dist=(0, 0, 0, 0, 0), fy=camera_model(scene).fx)
    T_wb = scene.T_world_body()
    T_wc = T_wb @ camera_mount(scene).T_body_cam
    for z in (1.5, 3.0):
        T_cam_marker = make_T(rot_x(np.pi), [0.0, 0.3, z])  # facing the camera, below the axis
        recs = frame_ground_truth(scene, T_wb, T_wc @ T_cam_marker, camera=cam)
        r = rows(recs, "outer", "forward")
        assert r["side_px"] == pytest.approx(cam.fx * 0.25 / z, rel=1e-9)
        assert r["in_view"] and not rows(recs, "outer", "mirror")["in_view"]
        assert r["distance_m"] == pytest.approx(np.hypot(0.3, z))


def test_jittered_body_pose_is_used(scene):
    scene = scene.with_overrides({"rig.distance_m": 4.0})
    T_wb = scene.T_world_body()
    T2 = T_wb.copy()
    T2[:3, :3] = T_wb[:3, :3] @ rot_y(np.radians(2.0))
    a = rows(frame_ground_truth(scene, T_wb), "outer", "forward")
    b = rows(frame_ground_truth(scene, T2), "outer", "forward")
    assert np.allclose(b["T_world_body"], T2)
    # nose up 2 deg: the marker (about 12 deg below the axis) moves down by ~ f * tan(2 deg),
    # more by perspective (sec^2) and the barrel/pincushion terms; certainly not up
    dv = np.mean(b["corners_px"][:, 1] - a["corners_px"][:, 1])
    assert 0.9 * 917 * np.tan(np.radians(2)) < dv < 1.4 * 917 * np.tan(np.radians(2))


def test_disabled_mirror_rows(scene):
    s = scene.with_overrides({"mirror.enabled": False, "rig.distance_m": 1.0})
    recs = frame_ground_truth(s, s.T_world_body())
    assert not any(r["in_view"] for r in recs if r["view"] == "mirror")


def test_marker_seen_from_behind_is_not_in_view():
    """An upright marker 3 m ahead: in view when its face is toward the drone, not when turned away."""
    from mirrorbench.config import load_scene
    from mirrorbench.dataset.groundtruth import frame_ground_truth

    base = ["marker.tilt_deg=90", "marker.position_m=[0, 0, 1.0]", "rig.height_m=1.0", "rig.pitch_deg=21",
            "rig.distance_m=3.0"]
    toward = load_scene("scenes/table1_indoor.toml", base)
    away = load_scene("scenes/table1_indoor.toml", base + ["marker.yaw_deg=180"])
    fwd = lambda s: [r for r in frame_ground_truth(s, s.T_world_body()) if r["view"] == "forward"
                     and r["marker"] == "outer"][0]
    assert fwd(toward)["in_view"]
    r = fwd(away)
    assert not r["in_view"] and not r["corner_visible"].any()
    # The corners still project inside the image: only the facing test rejects them.
    cam = camera_model(toward)
    assert ((r["corners_px"] >= 0) & (r["corners_px"] < [cam.width, cam.height])).all()
