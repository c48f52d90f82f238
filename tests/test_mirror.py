"""Mirror geometry: reflection properties and view classification, checked independently."""

import numpy as np
import pytest

from mirrorbench.optics import CameraModel, CameraMount, MirrorModel
from mirrorbench.optics.mirror import points_in_views
from mirrorbench.transforms import apply_T, inv_T


@pytest.fixture
def setup():
    cam = CameraModel.tello()
    mount = CameraMount()
    geom = MirrorModel().geometry(mount)
    return cam, mount, geom


def test_reflection_is_involution_and_improper(setup):
    _, _, g = setup
    D = g.reflection_T
    assert np.allclose(D @ D, np.eye(4))
    assert np.linalg.det(D[:3, :3]) == pytest.approx(-1.0)
    # Points on the plane are fixed.
    p = g.edge_centre_cam + 0.01 * g.lateral_cam + 0.005 * g.up_slope_cam
    assert np.allclose(apply_T(D, p), p)


def test_mirror_tilt_in_body_frame_is_30_degrees(setup):
    _, mount, g = setup
    n_body = mount.T_body_cam[:3, :3] @ g.normal_cam
    # Angle between mirror plane and horizontal = angle between its normal and body z.
    ang = np.degrees(np.arccos(abs(n_body @ np.array([0, 0, 1.0]))))
    assert ang == pytest.approx(30.0, abs=1e-9)


def test_virtual_camera_is_proper_and_reflects_the_centre(setup):
    _, _, g = setup
    T = g.T_cam_vcam
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    # The virtual camera centre is the real centre reflected: distance to plane equal, opposite side.
    c = T[:3, 3]
    assert (c @ g.normal_cam - g.offset_m) == pytest.approx(-(0.0 - g.offset_m))


def test_law_of_reflection_on_a_traced_ray(setup):
    """A point seen through the mirror: trace the chief ray to the mirror, reflect the direction
    with the law of reflection, and check it passes through the real point."""
    cam, _, g = setup
    P = np.array([0.0, 1.2, 0.9])  # below and ahead of the camera (camera frame, y down)
    vis = points_in_views(cam, g, P[None])
    assert vis["mirror"]["visible"][0]
    ray = cam.pixel_rays(vis["mirror"]["px"])[0]
    hit, t, q = g.ray_hits(np.zeros((1, 3)), ray[None])
    assert hit[0]
    n = g.normal_cam
    r = ray - 2 * (ray @ n) * n
    to_p = P - q[0]
    assert np.allclose(np.cross(r, to_p / np.linalg.norm(to_p)), 0, atol=1e-9)
    assert r @ to_p > 0


def test_upper_rows_see_mirror_and_split_near_centre(setup):
    cam, _, g = setup
    mask = g.mirror_mask(cam, step=20)
    assert mask[0].all() and not mask[-1].any()
    split = g.split_rows(cam)
    # Edge on the optical axis: the chief-ray split runs through the principal point row.
    assert split[int(round(cam.cx))] == pytest.approx(cam.cy, abs=0.5)


def test_disabled_mirror_sees_nothing():
    cam = CameraModel.tello()
    g = MirrorModel(enabled=False).geometry(CameraMount())
    assert not g.mirror_mask(cam, step=40).any()


def test_forward_point_above_split_is_blocked(setup):
    """A point straight ahead but in the upper half of the image is hidden behind the mirror."""
    cam, _, g = setup
    P = np.array([[0.0, -0.5, 3.0]])
    v = points_in_views(cam, g, P)
    assert not v["forward"]["visible"][0]
    P2 = np.array([[0.0, 0.5, 3.0]])
    assert points_in_views(cam, g, P2)["forward"]["visible"][0]
