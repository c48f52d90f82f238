"""Camera-IMU hand-eye calibration (rotation only) with ``cv2.calibrateHandEye``.

Per stationary interval i we have the IMU attitude ``R_nav_body_i`` and the board pose
``T_cam_board_i``. In OpenCV's names: gripper = body, base = nav, target = board, and the result
``cam2gripper`` is ``R_body_cam``.

Translation is unobservable: the Tello's IMU gives attitude only, no position. We therefore
feed OpenCV a translation-consistent *pure-rotation* problem: the board at the camera centre
(``t_target2cam = 0``) and the body turning about it (``t_gripper2base_i = -R_nav_body_i c``
for a fixed lever ``c``), whose exact solution is ``(R_body_cam, c)`` for any true rotation.
(All-zero translations would make ANDREFF and DANIILIDIS return a null matrix: their linear
systems are driven by the translations.) We report the rotation only and take the
translation from the nominal mount.

OpenCV returns a result for any input, so :func:`check_motions` refuses degenerate motion sets
(too few intervals, rotations too small, a single rotation axis, inconsistent pairs) and
:func:`calibrate_handeye` refuses a solution whose residuals are too large.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from mirrorbench.errors import InputError
from mirrorbench.transforms import make_T, rotation_angle

METHODS = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
DEFAULT_METHOD = "park"


class DegenerateCalibration(InputError):
    """The motion set cannot determine the camera-body rotation; the message says why."""


@dataclass(frozen=True)
class MotionCheck:
    """Thresholds for :func:`check_motions` (degrees; spread is a ratio of singular values).

    - ``min_intervals``: stationary intervals (images) needed (3 give 2 motions, the minimum).
    - ``min_motion_deg``: motions smaller than this are not counted (their axis is noise).
    - ``min_axis_spread``: s2 / s1 of the angle-weighted stacked motion axes; 0 for a single
      axis, 1 for two equally used orthogonal axes.
    - ``max_angle_mismatch_deg``: |angle(A) - angle(B)| per motion (the rotation angle is the
      same seen by the IMU and by the camera, whatever the mount): larger means mismatched
      pairs or a broken board pose.
    - ``max_residual_deg``: RMS of ``angle(R_A X, X R_B)`` over motions after the solve.
    """

    min_intervals: int = 3
    min_motion_deg: float = 3.0
    min_axis_spread: float = 0.15
    max_angle_mismatch_deg: float = 3.0
    max_residual_deg: float = 2.0


@dataclass
class HandEyeResult:
    """``T_body_cam`` (4x4: rotation estimated, translation from the nominal mount)."""

    method: str
    T_body_cam: np.ndarray
    residual_rms_deg: float
    per_method: dict = field(default_factory=dict)  # name -> {"R_body_cam", "residual_rms_deg"}
    motions: dict = field(default_factory=dict)  # check_motions summary

    def to_dict(self) -> dict:
        return {"method": self.method, "T_body_cam": self.T_body_cam.tolist(),
                "residual_rms_deg": self.residual_rms_deg,
                "per_method": {k: {"R_body_cam": np.asarray(v["R_body_cam"]).tolist(),
                                   "residual_rms_deg": v["residual_rms_deg"], "error": v.get("error")}
                               for k, v in self.per_method.items()},
                "motions": self.motions}


def relative_motions(R_nav_body: list, R_cam_board: list, pairs: str = "consecutive") -> tuple[list, list]:
    """Body motions ``A = R_body_i^T R_body_j`` (body frame) and camera motions
    ``B = R_cam_board_i R_cam_board_j^T`` (camera frame), so that ``A X = X B`` with
    ``X = R_body_cam``. ``pairs``: 'consecutive' or 'all'."""
    n = len(R_nav_body)
    idx = [(i, i + 1) for i in range(n - 1)] if pairs == "consecutive" else \
        [(i, j) for i in range(n) for j in range(i + 1, n)]
    A = [R_nav_body[i].T @ R_nav_body[j] for i, j in idx]
    B = [R_cam_board[i] @ R_cam_board[j].T for i, j in idx]
    return A, B


def _axis_angle(R: np.ndarray) -> tuple[np.ndarray, float]:
    rv = cv2.Rodrigues(np.asarray(R, float))[0].ravel()
    a = float(np.linalg.norm(rv))
    return (rv / a if a > 0 else np.zeros(3)), a


def check_motions(R_nav_body: list, R_cam_board: list, check: MotionCheck = MotionCheck(),
                  check_angles: bool = True) -> dict:
    """Refuse a degenerate motion set (raises :class:`DegenerateCalibration`); else a summary:
    ``n_intervals``, ``n_motions`` (used), ``axis_singular_values``, ``axis_spread``,
    ``max_motion_deg``, ``angle_mismatch_deg`` (max)."""
    n = len(R_nav_body)
    if n != len(R_cam_board):
        raise InputError(f"hand-eye: {n} IMU attitudes but {len(R_cam_board)} board poses")
    if n < check.min_intervals:
        raise DegenerateCalibration(
            f"hand-eye refused: only {n} stationary interval(s) with a board image; need at least "
            f"{check.min_intervals} (two motions about different axes)")
    A, B = relative_motions(R_nav_body, R_cam_board, "all")
    axes, angles, mism = [], [], []
    for a_, b_ in zip(A, B):
        ax, ang = _axis_angle(a_)
        _, angb = _axis_angle(b_)
        mism.append(abs(math.degrees(ang - angb)))
        if math.degrees(ang) >= check.min_motion_deg:
            axes.append(ax * ang)
            angles.append(math.degrees(ang))
    if len(axes) < 2:
        raise DegenerateCalibration(
            f"hand-eye refused: {len(axes)} motion(s) rotate by >= {check.min_motion_deg} deg "
            f"(largest {max([math.degrees(_axis_angle(a)[1]) for a in A] or [0]):.2f} deg); "
            "rotate the rig between holds")
    s = np.linalg.svd(np.asarray(axes), compute_uv=False)
    spread = float(s[1] / s[0]) if s[0] > 0 else 0.0
    summary = {"n_intervals": n, "n_motions": len(axes), "axis_singular_values": [float(x) for x in s],
               "axis_spread": spread, "max_motion_deg": float(max(angles)),
               "angle_mismatch_deg": float(max(mism))}
    if spread < check.min_axis_spread:
        raise DegenerateCalibration(
            f"hand-eye refused: the motions rotate about one axis only (axis spread s2/s1 = {spread:.3f} "
            f"< {check.min_axis_spread}); the rotation about that axis is unobservable -- add motions "
            "about a second axis (the paper's 4-5-4-6-4)")
    if check_angles and max(mism) > check.max_angle_mismatch_deg:
        raise DegenerateCalibration(
            f"hand-eye refused: IMU and camera disagree on a motion's rotation angle by {max(mism):.2f} deg "
            f"(> {check.max_angle_mismatch_deg}); images and IMU intervals are probably mispaired")
    return summary


def residual_rms_deg(R_body_cam: np.ndarray, R_nav_body: list, R_cam_board: list) -> float:
    """RMS over consecutive motions of ``angle(A X, X B)`` (degrees)."""
    A, B = relative_motions(R_nav_body, R_cam_board, "consecutive")
    r = [rotation_angle(a @ R_body_cam, R_body_cam @ b) for a, b in zip(A, B)]
    return float(math.degrees(math.sqrt(np.mean(np.square(r)))))


#: The fixed lever ``c`` (body frame, m) of the pure-rotation problem given to OpenCV.
LEVER_M = np.array([0.05, 0.02, 0.03])


def _cv_handeye(Rg, tg, Rc, tc, method):
    R, _ = cv2.calibrateHandEye(Rg, [np.asarray(t, float).reshape(3, 1) for t in tg], Rc,
                                [np.asarray(t, float).reshape(3, 1) for t in tc], method=METHODS[method])
    return np.asarray(R, float)


def solve_rotation(R_nav_body: list, R_cam_board: list, method: str = DEFAULT_METHOD,
                   R_body_cam_prior: np.ndarray | None = None, andreff_iterations: int = 12) -> np.ndarray:
    """``R_body_cam`` by one ``cv2.calibrateHandEye`` method on the pure-rotation problem.

    ANDREFF solves rotation and translation in one linear system whose rotation rows are
    homogeneous: without translations that tell a rotation from zero it returns a null
    matrix. It gets synthetic board translations ``u_i`` (fixed, 0.1 m scale, spread in all
    directions; smaller converges faster, too small lets noise null the scale) and gripper translations consistent with them for the current rotation
    estimate, ``t_i = -R_i (R_k u_i + c)``, iterated ``andreff_iterations`` times from
    ``R_body_cam_prior`` (the nominal mount) to a fixed point. Every other method gets
    ``u_i = 0`` and ``t_i = -R_i c`` (exact for any rotation).
    """
    if method not in METHODS:
        raise InputError(f"hand-eye method '{method}' unknown; allowed: {', '.join(METHODS)}")
    Rg = [np.asarray(r, float) for r in R_nav_body]
    Rc = [np.asarray(r, float) for r in R_cam_board]
    if method != "andreff":
        return _cv_handeye(Rg, [-r @ LEVER_M for r in Rg], Rc, [np.zeros(3)] * len(Rg), method)
    Rk = np.eye(3) if R_body_cam_prior is None else np.asarray(R_body_cam_prior, float)
    u = np.random.default_rng(12345).normal(0.0, 0.1, (len(Rg), 3))
    for _ in range(andreff_iterations):
        tg = [-r @ (Rk @ ui + LEVER_M) for r, ui in zip(Rg, u)]
        Rk = _cv_handeye(Rg, tg, Rc, list(u), method)
    return Rk


def estimate_yaw_drift(R_nav_body: list, times_s, R_cam_board: list, R_body_cam0: np.ndarray) -> tuple[float, np.ndarray]:
    """Yaw drift rate (rad/s) of the nav frame, fitted jointly with ``R_body_cam``.

    Model: the reported attitude is ``Rz(d (t_i - t_0)) @ R_nav_body_true_i`` (a gyro heading
    drifting at a constant rate d about the nav z axis). Minimises, over all interval pairs,
    the rotation vectors of ``(X B X^T)^T A(d)`` (scipy least squares, start ``R_body_cam0``,
    d = 0). Returns (d, X). The returns to a pose (1-2-1-3-1) make d observable.
    """
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    t = np.asarray(times_s, float) - float(times_s[0])
    n = len(R_nav_body)
    idx = [(i, j) for i in range(n) for j in range(i + 1, n)]
    Rb = np.asarray(R_nav_body, float)
    Rc = np.asarray(R_cam_board, float)

    def fun(p):
        X = R_body_cam0 @ Rotation.from_rotvec(p[:3]).as_matrix()
        Z = Rotation.from_rotvec(np.outer(-p[3] * t, [0.0, 0.0, 1.0])).as_matrix()  # undo drift
        Rcorr = Z @ Rb
        E = [(X @ (Rc[i] @ Rc[j].T) @ X.T).T @ (Rcorr[i].T @ Rcorr[j]) for i, j in idx]
        return Rotation.from_matrix(np.stack(E)).as_rotvec().ravel()  # one call: scipy's per-call cost

    sol = least_squares(fun, np.zeros(4), method="lm")
    return float(sol.x[3]), R_body_cam0 @ Rotation.from_rotvec(sol.x[:3]).as_matrix()


def remove_yaw_drift(R_nav_body: list, times_s, drift_rad_s: float) -> list:
    """Attitudes with a constant yaw drift ``drift_rad_s`` about the nav z axis removed."""
    from mirrorbench.transforms import rot_z

    t0 = float(times_s[0])
    return [rot_z(-drift_rad_s * (float(t) - t0)) @ np.asarray(R, float) for R, t in zip(R_nav_body, times_s)]


def calibrate_handeye(R_nav_body: list, T_cam_board: list, T_body_cam_nominal: np.ndarray,
                      method: str = DEFAULT_METHOD, check: MotionCheck = MotionCheck(),
                      times_s=None) -> HandEyeResult:
    """Check the motion set, run all five methods, return ``method``'s ``T_body_cam``.

    ``R_nav_body``: IMU attitudes (3x3) per stationary interval; ``T_cam_board``: board poses
    (4x4) from the paired images. With ``times_s`` (interval mid-times, s) a constant yaw drift
    of the IMU heading is first fitted and removed (:func:`estimate_yaw_drift`); every method
    then runs on the corrected attitudes. A method that OpenCV fails on is reported with its
    error and NaN residual.

    The translation of the result is ``T_body_cam_nominal``'s (unobservable here).
    """
    R_cam_board = [np.asarray(T)[:3, :3] for T in T_cam_board]
    if method not in METHODS:
        raise InputError(f"hand-eye method '{method}' unknown; allowed: {', '.join(METHODS)}")
    # The angle test runs after the drift is removed: a drift adds to long-separated pairs.
    summary = check_motions(R_nav_body, R_cam_board, check, check_angles=times_s is None)
    R_prior = np.asarray(T_body_cam_nominal)[:3, :3]
    if times_s is not None:
        R0 = solve_rotation(R_nav_body, R_cam_board, "tsai")
        drift, _ = estimate_yaw_drift(R_nav_body, times_s, R_cam_board, R0)
        R_nav_body = remove_yaw_drift(R_nav_body, times_s, drift)
        summary = check_motions(R_nav_body, R_cam_board, check)
        summary["yaw_drift_deg_per_min"] = math.degrees(drift) * 60.0
    per = {}
    for name in METHODS:
        try:
            R = solve_rotation(R_nav_body, R_cam_board, name, R_prior)
            per[name] = {"R_body_cam": R, "residual_rms_deg": residual_rms_deg(R, R_nav_body, R_cam_board)}
        except cv2.error as e:
            per[name] = {"R_body_cam": np.full((3, 3), np.nan), "residual_rms_deg": float("nan"),
                         "error": str(e).strip().splitlines()[-1]}
    res = per[method]["residual_rms_deg"]
    if not math.isfinite(res) or res > check.max_residual_deg:
        raise DegenerateCalibration(
            f"hand-eye refused: residual RMS {res:.2f} deg with method '{method}' exceeds "
            f"{check.max_residual_deg} deg; the data are inconsistent")
    T = make_T(per[method]["R_body_cam"], np.asarray(T_body_cam_nominal)[:3, 3])
    return HandEyeResult(method, T, res, per, summary)
