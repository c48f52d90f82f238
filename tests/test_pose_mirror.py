"""Mirror virtual->real conversion: ground truth from the mirror model's own projection of the
real corners (points_in_views), both conversions (Householder D T G and the paper's virtual
camera, Eqs. 1-10), and solve_detection_pose on duck-typed detections."""

from types import SimpleNamespace

import numpy as np
import pytest

from mirrorbench.errors import InputError
from mirrorbench.markers import NestedMarker
from mirrorbench.optics import CameraModel, CameraMount, MirrorModel
from mirrorbench.optics.mirror import points_in_views
from mirrorbench.pose import (paper_mirror_frames, solve_detection_pose, solve_mirror_pose,
                              virtual_to_real_householder, virtual_to_real_paper)
from mirrorbench.transforms import apply_T, inv_T, make_T, rot_y, rot_z

CAM = CameraModel.tello()
MARKER = NestedMarker()
#: Marker flat on the floor below the drone: marker x = body y (right), marker y (printed top)
#: = body x (forward), marker z (face) = body -z (up).
R_BODY_MARKER_FLAT = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def rot_err(Ra, Rb):
    return 2 * np.arcsin(min(np.linalg.norm(Ra - Rb) / (2 * np.sqrt(2)), 1.0))


def scenario(mount=CameraMount(), mirror=MirrorModel(), ahead=1.0, down=1.5, side=0.05, yaw=0.3):
    geom = mirror.geometry(mount)
    T_body_marker = make_T(rot_z(yaw) @ R_BODY_MARKER_FLAT, [ahead, side, down])
    T_cam_marker = inv_T(mount.T_body_cam) @ T_body_marker
    return geom, T_cam_marker


def mirror_pixels(geom, T_cam_marker, which="outer", require_visible=True):
    X = MARKER.corners(which)
    v = points_in_views(CAM, geom, apply_T(T_cam_marker, X))["mirror"]
    if require_visible:
        assert v["visible"].all(), "test setup: the marker must be in the top view"
    assert np.isfinite(v["px"]).all()
    return X, v["px"]


@pytest.mark.parametrize("conversion", ["householder", "paper"])
@pytest.mark.parametrize("method", ["rpnp", "ippe_square", "sqpnp"])
@pytest.mark.parametrize("which", ["outer", "inner"])
def test_mirror_view_recovers_real_pose(conversion, method, which):
    geom, T_true = scenario()
    X, uv = mirror_pixels(geom, T_true, which)
    r = solve_mirror_pose(X, uv, CAM, geom, method, conversion=conversion)
    T = r.T_cam_marker
    assert r.view == "mirror"
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0, abs=1e-12)
    assert rot_err(T[:3, :3], T_true[:3, :3]) < 1e-6
    assert np.linalg.norm(T[:3, 3] - T_true[:3, 3]) < 1e-6
    assert r.reproj_error_px < 1e-4


@pytest.mark.parametrize("mount, mirror", [
    (CameraMount(), MirrorModel()),
    (CameraMount(tilt_down_deg=5.0, roll_deg=3.0, yaw_deg=-4.0), MirrorModel(tilt_deg=35.0, edge_height_m=0.004)),
    (CameraMount(tilt_down_deg=15.0, yaw_deg=6.0), MirrorModel(tilt_deg=25.0, edge_distance_m=0.015)),
])
def test_both_conversions_agree(mount, mirror):
    """Any proper virtual pose converts to the same real pose both ways, and the noise-free
    mirror-view corners give ground truth both ways, also for a rolled/yawed mount."""
    geom, T_true = scenario(mount, mirror, ahead=1.2, down=1.6, side=0.0, yaw=-0.2)
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.normal(size=3)
        T_v = make_T(rot_z(q[0]) @ rot_y(q[1]) @ rot_z(q[2]), rng.normal(size=3))
        assert np.allclose(virtual_to_real_householder(T_v, geom), virtual_to_real_paper(T_v, geom),
                           atol=1e-12)
    # (The plane-mirror projection D P; for the tilted mirrors the marker may extend past the
    # mirror's rectangle, which does not matter for the conversion algebra.)
    X, uv = mirror_pixels(geom, T_true, require_visible=False)
    for conversion in ("householder", "paper"):
        T = solve_mirror_pose(X, uv, CAM, geom, "rpnp", conversion=conversion).T_cam_marker
        assert rot_err(T[:3, :3], T_true[:3, :3]) < 1e-6
        assert np.linalg.norm(T[:3, 3] - T_true[:3, 3]) < 1e-6


def test_paper_virtual_camera_is_the_reflected_camera():
    """Independent of D: the virtual camera centre is the lens mirrored in the plane
    (2 * offset * n), its optical axis is the reflected axis, and it is a proper frame."""
    geom = MirrorModel().geometry(CameraMount())
    f = paper_mirror_frames(geom)
    n, d = geom.normal_cam, geom.offset_m
    T = f.T_cam_vcam
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    assert np.allclose(T[:3, 3], 2 * d * n, atol=1e-15)
    z = np.array([0.0, 0.0, 1.0])
    assert np.allclose(T[:3, 2], z - 2 * (z @ n) * n, atol=1e-12)
    # Eq. 1: R0 is the 180 deg rotation about Y_MC; Eqs. 3-5 as built.
    assert np.allclose(f.T_mc_mv[:3, :3], np.diag([-1.0, 1.0, -1.0]))
    assert np.allclose(f.T_mv_vcam, f.T_mc_cam)
    # Nominal mount: U is the reflected camera with its x axis reversed.
    assert np.allclose(f.T_reflected_cam_vcam, np.diag([-1.0, 1.0, 1.0, 1.0]), atol=1e-12)


def test_mirror_pose_with_noise_is_close():
    geom, T_true = scenario()
    X, uv = mirror_pixels(geom, T_true)
    rng = np.random.default_rng(8)
    r = solve_mirror_pose(X, uv + rng.normal(0, 0.5, uv.shape), CAM, geom, "rpnp")
    assert np.linalg.norm(r.T_cam_marker[:3, 3] - T_true[:3, 3]) < 0.05
    assert 0.05 < r.reproj_error_px < 1.5


def test_detection_pose_forward_and_mirror_views():
    mount = CameraMount()
    geom = MirrorModel().geometry(mount)
    # Mirror view: below the drone.
    _, T_true_m = scenario()
    X, uv = mirror_pixels(geom, T_true_m)
    det = SimpleNamespace(view="mirror", marker="unknown", id=None, corners_px=uv)
    r = solve_detection_pose(det, CAM, geom, MARKER)
    assert r.view == "mirror" and np.allclose(r.T_cam_marker, T_true_m, atol=1e-6)
    # Forward view: 4 m ahead on the floor, inner marker.
    T_true_f = inv_T(mount.T_body_cam) @ make_T(R_BODY_MARKER_FLAT, [4.0, 0.0, 1.0])
    Xi = MARKER.corners("inner")
    v = points_in_views(CAM, geom, apply_T(T_true_f, Xi))["forward"]
    assert v["visible"].all()
    det = SimpleNamespace(view="forward", marker="inner", id=18, corners_px=v["px"])
    for method in ("rpnp", "ippe_square"):
        r = solve_detection_pose(det, CAM, geom, MARKER, method=method)
        assert r.view == "forward" and np.allclose(r.T_cam_marker, T_true_f, atol=1e-6)


def test_detection_pose_bad_input():
    geom = MirrorModel().geometry(CameraMount())
    uv = np.array([[400, 100], [500, 100], [500, 200], [400, 200.0]])
    with pytest.raises(InputError, match="mirror geometry"):
        solve_detection_pose(SimpleNamespace(view="mirror", marker="outer", corners_px=uv), CAM, None, MARKER)
    with pytest.raises(InputError, match="view"):
        solve_detection_pose(SimpleNamespace(view="top", marker="outer", corners_px=uv), CAM, geom, MARKER)
    with pytest.raises(InputError, match="shape"):
        solve_detection_pose(SimpleNamespace(view="forward", marker="outer", corners_px=uv[:3]), CAM, geom, MARKER)
    with pytest.raises(InputError, match="corners_px"):
        solve_detection_pose(SimpleNamespace(view="forward", marker="outer"), CAM, geom, MARKER)
    with pytest.raises(InputError, match="conversion"):
        solve_mirror_pose(MARKER.corners(), uv, CAM, geom, conversion="magic")
