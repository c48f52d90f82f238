"""Mirror-mount calibration: the mirror plane (camera frame) from images of a known target.

The plane is {x : n . x = d} in the camera frame (OpenCV), ``n`` toward the lens (d < 0), as in
:class:`~mirrorbench.optics.mirror.MirrorGeometry`. A real point P seen in the mirror images as
the virtual point ``V = (I - 2 n n^T) P + 2 d n``: the plane bisects every pair (P, V).

Two estimators, chained:

1. :func:`plane_from_point_pairs` -- closed form. ``P - V = 2 (n.P - d) n`` is parallel to n for
   every pair: n is the dominant singular vector of the stacked differences, d the mean of
   ``n . (P + V) / 2``. P comes from the target's known placement (tripod pose + mount), or from
   the forward view's PnP when the target is seen directly too; V from the mirror view's PnP of
   the handedness-flipped target (:func:`virtual_board_points`).
2. :func:`refine_plane` -- least squares on the mirror-view reprojection of ``D(n, d) P`` over
   all views (scipy), started from (1) or the nominal plane.

Tilt: the angle between the mirror plane and the body's x-y plane, from ``n_body = R_body_cam n``
(nominal normal (-sin t, 0, cos t) in FRD): ``tilt = atan2(-n_x, n_z)``; the normal's lateral
component gives the roll of the mirror about the body x axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mirrorbench.calib.board import Checkerboard, board_pose
from mirrorbench.errors import InputError
from mirrorbench.optics.camera import CameraModel
from mirrorbench.transforms import apply_T, reflection_T


@dataclass
class MirrorPlane:
    """A mirror plane in the camera frame and the fit quality."""

    normal_cam: np.ndarray
    offset_m: float
    rms_px: float = float("nan")
    n_views: int = 0
    n_points: int = 0

    @property
    def reflection_T(self) -> np.ndarray:
        """4x4 reflection in this plane (camera frame)."""
        return reflection_T(self.normal_cam, self.offset_m)

    def tilt_deg(self, T_body_cam: np.ndarray) -> float:
        """Mirror tilt to the body's horizontal plane, degrees."""
        n = np.asarray(T_body_cam)[:3, :3] @ self.normal_cam
        return math.degrees(math.atan2(-n[0], n[2]))

    def roll_deg(self, T_body_cam: np.ndarray) -> float:
        """Lateral tilt of the mirror (its normal's rotation about body x), degrees."""
        n = np.asarray(T_body_cam)[:3, :3] @ self.normal_cam
        return math.degrees(math.asin(float(np.clip(n[1], -1.0, 1.0))))

    def to_dict(self, T_body_cam: np.ndarray) -> dict:
        return {"normal_cam": [float(x) for x in self.normal_cam], "offset_m": float(self.offset_m),
                "tilt_deg": self.tilt_deg(T_body_cam), "roll_deg": self.roll_deg(T_body_cam),
                "rms_px": self.rms_px, "n_views": self.n_views, "n_points": self.n_points}


def plane_from_point_pairs(P_real: np.ndarray, P_virtual: np.ndarray) -> MirrorPlane:
    """Closed-form plane bisecting corresponding real/virtual points (N, 3), camera frame."""
    P = np.asarray(P_real, float).reshape(-1, 3)
    V = np.asarray(P_virtual, float).reshape(-1, 3)
    if len(P) < 3 or P.shape != V.shape:
        raise InputError(f"mirror plane: need >= 3 matching real/virtual points, got {len(P)} and {len(V)}")
    diff = P - V
    _, _, vt = np.linalg.svd(diff, full_matrices=False)
    n = vt[0]
    mid = 0.5 * (P + V)
    d = float(np.mean(mid @ n))
    if d > 0:  # orient toward the lens (the origin lies on the reflective side)
        n, d = -n, -d
    return MirrorPlane(n, d, n_points=len(P))


def virtual_board_points(corners_px: np.ndarray, board: Checkerboard, camera: CameraModel) -> tuple[np.ndarray, float]:
    """Virtual (mirror-image) board corners (N, 3) in the camera frame from a mirror-view
    detection: PnP of the handedness-flipped board (:func:`board_pose` ``mirrored=True``)."""
    T_v, rms = board_pose(corners_px, board, camera, mirrored=True)
    return apply_T(T_v, board.corners() * np.array([1.0, -1.0, 1.0])), rms


def _normal_from_params(n0: np.ndarray, p: np.ndarray) -> np.ndarray:
    # two tangent directions of the unit sphere at n0
    a = np.cross(n0, [1.0, 0.0, 0.0])
    if np.linalg.norm(a) < 0.1:
        a = np.cross(n0, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n0, a)
    n = n0 + p[0] * a + p[1] * b
    return n / np.linalg.norm(n)


def refine_plane(init: MirrorPlane, P_real_views: list, uv_views: list, camera: CameraModel) -> MirrorPlane:
    """Least-squares plane: minimise the pixel distance between each detected mirror-view corner
    ``uv`` (N_i, 2) and ``camera.project(D(n, d) P_real)`` (P_real (N_i, 3), camera frame)."""
    from scipy.optimize import least_squares

    if len(P_real_views) != len(uv_views) or not P_real_views:
        raise InputError("refine_plane: need one detected corner set per real-point set (>= 1 view)")
    P = np.concatenate([np.asarray(p, float).reshape(-1, 3) for p in P_real_views])
    uv = np.concatenate([np.asarray(u, float).reshape(-1, 2) for u in uv_views])
    n0 = np.asarray(init.normal_cam, float) / np.linalg.norm(init.normal_cam)

    def fun(x):
        n = _normal_from_params(n0, x[:2])
        V = apply_T(reflection_T(n, init.offset_m + x[2]), P)
        r = camera.project(V) - uv
        return np.nan_to_num(r, nan=1e3).ravel()

    sol = least_squares(fun, np.zeros(3), x_scale=np.array([1e-3, 1e-3, 1e-3]), method="lm")
    n = _normal_from_params(n0, sol.x[:2])
    rms = float(np.sqrt(np.mean(sol.fun.reshape(-1, 2) ** 2 * 2)))
    return MirrorPlane(n, float(init.offset_m + sol.x[2]), rms, len(P_real_views), len(P))


def calibrate_mirror(P_real_views: list, uv_views: list, camera: CameraModel, board: Checkerboard,
                     init: MirrorPlane | None = None) -> MirrorPlane:
    """Mirror plane from views of a known target seen in the mirror.

    ``P_real_views``: per view, the target's corners (N, 3) in the camera frame (known placement
    or forward-view PnP); ``uv_views``: the same corners detected in the mirror view (N, 2) px.
    Starts from the closed-form bisector of (P, virtual PnP points) unless ``init`` is given.
    """
    if len(P_real_views) < 1 or len(P_real_views) != len(uv_views):
        raise InputError(f"mirror calibration: need >= 1 view with both real points and detections, "
                         f"got {len(P_real_views)} and {len(uv_views)}")
    if init is None:
        V = [virtual_board_points(uv, board, camera)[0] for uv in uv_views]
        init = plane_from_point_pairs(np.concatenate(P_real_views), np.concatenate(V))
    return refine_plane(init, P_real_views, uv_views, camera)


def top_view_error_m(D_true: np.ndarray, D_assumed: np.ndarray, points_cam: np.ndarray) -> np.ndarray:
    """Position error (N,) metres of real points recovered from the mirror view with the
    assumed reflection when the true one differs: ``|D_assumed D_true P - P|`` (the virtual
    point ``D_true P`` is what the camera measures exactly; mapping it back with the wrong
    mirror misplaces it)."""
    P = np.asarray(points_cam, float).reshape(-1, 3)
    return np.linalg.norm(apply_T(D_assumed @ D_true, P) - P, axis=1)


def calibrated_geometry(nominal, plane: MirrorPlane):
    """A :class:`~mirrorbench.optics.mirror.MirrorGeometry` with the calibrated plane: the
    nominal rectangle (size, edge position) moved onto the plane -- its edge centre projected
    onto it, its slope/lateral axes re-orthogonalised against the new normal. Its ``D``,
    ``normal_cam`` and ``offset_m`` are the calibration's."""
    import dataclasses

    n = np.asarray(plane.normal_cam, float) / np.linalg.norm(plane.normal_cam)
    e = nominal.edge_centre_cam - (n @ nominal.edge_centre_cam - plane.offset_m) * n
    lat = nominal.lateral_cam - (nominal.lateral_cam @ n) * n
    lat /= np.linalg.norm(lat)
    up = np.cross(lat, n)
    if up @ nominal.up_slope_cam < 0:
        up = -up
    return dataclasses.replace(nominal, normal_cam=n, edge_centre_cam=e, up_slope_cam=up, lateral_cam=lat)
