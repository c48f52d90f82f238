"""Rigid transforms: the rotation angle against rotations built from a known angle."""

import math

import numpy as np
import pytest

from mirrorbench.transforms import rot_x, rot_y, rot_z, rotation_angle


def axis_angle(axis, angle):
    """Rotation by ``angle`` about ``axis`` via the matrix exponential series (independent of
    the Rodrigues formula and of the function under test)."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]]) * angle
    R, term = np.eye(3), np.eye(3)
    for k in range(1, 40):
        term = term @ K / k
        R = R + term
    return R


@pytest.mark.parametrize("angle", [1e-12, 3e-9, 1e-6, 0.01, 1.0, 2.5, math.pi - 1e-7])
def test_rotation_angle_is_accurate_at_every_scale(angle):
    rng = np.random.default_rng(int(angle * 1e6) % 1000)
    R_a = rot_z(0.3) @ rot_y(-1.1) @ rot_x(0.7)
    R_b = R_a @ axis_angle(rng.normal(size=3), angle)
    assert rotation_angle(R_a, R_b) == pytest.approx(angle, rel=1e-7, abs=1e-15)


def test_rotation_angle_is_symmetric_and_zero_for_identity():
    R = rot_x(0.2) @ rot_z(-0.4)
    assert rotation_angle(R, R) == 0.0
    assert rotation_angle(np.eye(3), R) == pytest.approx(rotation_angle(R, np.eye(3)), abs=1e-16)
