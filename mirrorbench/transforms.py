"""Rigid transforms and reflections as 4x4 homogeneous matrices (metres, radians).

``T_a_b`` maps coordinates in frame ``b`` to frame ``a``: ``p_a = T_a_b @ p_b``.
"""

from __future__ import annotations

import math

import numpy as np

#: Body FRD axes (x forward, y right, z down) in the world (x forward, y left, z up) at zero
#: attitude: y and z flip. ``R_world_body`` of a level drone heading along world +x.
R_WORLD_BODY_LEVEL = np.diag([1.0, -1.0, -1.0])

#: OpenCV camera axes expressed in the body frame for a level, forward-looking camera:
#: camera x (right) = body y, camera y (down) = body z, camera z (forward) = body x.
R_BODY_CAM_LEVEL = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def make_T(R: np.ndarray, t) -> np.ndarray:
    """4x4 transform from a 3x3 rotation (or reflection) ``R`` and translation ``t`` (3,)."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=float)
    T[:3, 3] = np.asarray(t, dtype=float).reshape(3)
    return T


def inv_T(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid (or rigid-with-reflection, orthogonal R) 4x4 transform."""
    R = T[:3, :3]
    Ti = np.eye(4)
    Ti[:3, :3] = R.T
    Ti[:3, 3] = -R.T @ T[:3, 3]
    return Ti


def apply_T(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply ``T`` (4x4) to points (N, 3) or (3,); returns the same shape."""
    p = np.asarray(points, dtype=float)
    return p @ T[:3, :3].T + T[:3, 3]


def rot_x(a: float) -> np.ndarray:
    """Rotation by ``a`` radians about x (right-handed)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=float)


def rot_y(a: float) -> np.ndarray:
    """Rotation by ``a`` radians about y (right-handed)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=float)


def rot_z(a: float) -> np.ndarray:
    """Rotation by ``a`` radians about z (right-handed)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=float)


def reflection_T(normal, offset: float) -> np.ndarray:
    """Householder reflection in the plane {x : n.x = offset} (n normalised here).

    x -> (I - 2 n n^T) x + 2 offset n. An involution with det(R) = -1: it flips handedness.
    """
    n = np.asarray(normal, dtype=float).reshape(3)
    n = n / np.linalg.norm(n)
    return make_T(np.eye(3) - 2.0 * np.outer(n, n), 2.0 * offset * n)


def rotation_angle(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle (radians, in [0, pi]) of the relative rotation R_a^T R_b (geodesic distance on SO(3)).

    ``atan2(|axis part|, cos part)`` of the relative rotation: accurate to machine precision near
    0 and near pi, where ``arccos((trace - 1) / 2)`` loses half the digits (it returns ~1e-8 rad
    for any angle below that).
    """
    R = np.asarray(R_a, dtype=float).T @ np.asarray(R_b, dtype=float)
    sin_part = 0.5 * np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    cos_part = 0.5 * (np.trace(R) - 1.0)
    return float(np.arctan2(sin_part, cos_part))


def project_to_so3(M: np.ndarray) -> np.ndarray:
    """Nearest proper rotation (Frobenius) to a 3x3 matrix, via SVD."""
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def T_body_cam_mounted(lens_position_m, tilt_down_deg: float, roll_deg: float = 0.0,
                       yaw_deg: float = 0.0) -> np.ndarray:
    """4x4 ``T_body_cam`` of a camera mounted at ``lens_position_m`` (body FRD, m) whose optical
    axis is turned ``tilt_down_deg`` down from the body x axis (then rolled and yawed, degrees)."""
    R = (rot_z(math.radians(yaw_deg)) @ rot_y(-math.radians(tilt_down_deg))
         @ rot_x(math.radians(roll_deg)) @ R_BODY_CAM_LEVEL)
    return make_T(R, lens_position_m)
