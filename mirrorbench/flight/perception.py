"""From a video frame to the marker's position in the body frame: the project's own detector,
pose solver, mirror conversion and camera extrinsic, nothing forked.

Per frame: :class:`mirrorbench.detect.FusedDetector` (OpenCV ArUco, CRA where it failed, ROI
tracking) -> :meth:`FusedDetector.best` (outer before inner) ->
:func:`mirrorbench.pose.solve_detection_pose` (R-PnP; mirror view: virtual -> real marker) ->
:func:`mirrorbench.pose.T_body_marker` with the extrinsic ``T_body_cam``. Then the estimate is
levelled with the IMU's roll and pitch (integer degrees from the state):
``p_level = R(roll, pitch) p_body`` (:func:`mirrorbench.calib.imu.euler_to_R` with yaw 0), a frame
with x forward along the heading, y right, z down (the level FRD frame).

Frames and units: body FRD (x forward, y right, z down, origin at the IMU), metres; pixels in
the original frame (mirror view above the split).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mirrorbench.calib.imu import euler_to_R
from mirrorbench.config.tello import REFERENCE_WIDTH_PX
from mirrorbench.errors import InputError


@dataclass(frozen=True)
class MarkerEstimate:
    """The landing marker's centre relative to the drone, from one frame.

    ``p_body_m``: marker centre in the body frame (FRD, m); ``p_level_m``: the same, levelled
    with the state's roll/pitch (x forward along the heading, y right, z down). ``view``
    ('forward' | 'mirror'), ``part`` ('outer' | 'inner'), ``method`` ('opencv' | 'cra'),
    ``reproj_error_px``, ``ambiguous`` (planar flip possible), ``centre_px`` (2,), ``corners_px``
    (4, 2), ``side_px``. Times: ``t_received_s`` (drone clock), ``t_capture_s`` (sim only).
    """

    frame_index: int
    t_received_s: float
    t_capture_s: float | None
    view: str
    part: str
    method: str
    p_body_m: np.ndarray
    p_level_m: np.ndarray
    reproj_error_px: float
    ambiguous: bool
    centre_px: np.ndarray
    corners_px: np.ndarray = field(repr=False)
    side_px: float = 0.0

    @property
    def horizontal_m(self) -> float:
        """Horizontal distance body -> marker centre (m), level frame."""
        return float(np.hypot(self.p_level_m[0], self.p_level_m[1]))


class Perception:
    """Frame -> :class:`MarkerEstimate` (or None) with the project's detector and pose solver.

    Parameters
    ----------
    camera : CameraModel of the frames (the flight resolution).
    mirror_geometry : MirrorGeometry (camera frame) or None.
    marker : NestedMarker. ``T_body_cam`` : 4x4 extrinsic (camera OpenCV -> body FRD).
    use_cra, tracking : FusedDetector options (CRA where OpenCV failed; ROI tracking).
    solver : pose method (``rpnp`` default; see :data:`mirrorbench.pose.METHODS`).
    max_reproj_px : reject a pose whose RMS reprojection error exceeds this at 960 px width
        (scaled with the frame width).
    min_below_m : reject a marker not at least this far below the body (z_body, m): the marker
        lies on the floor.
    ambiguity_m : when the solver flags a planar flip and the alternatives differ by more than
        this, keep the alternative nearest the previous estimate (within ``memory_s``), else reject.
    height_tol_m, height_tol_frac : the marker lies on the floor, so its depth below the level
        body must agree with the state's time-of-flight height (``tof``) within
        ``max(height_tol_m, height_tol_frac * tof)``; rejects wrong quads (e.g. CRA on a marker cut
        by the view split) and flipped poses. Skipped without a state.
    """

    def __init__(self, camera, mirror_geometry, marker, T_body_cam, use_cra: bool = True, tracking: bool = True,
                 solver: str = "rpnp", max_reproj_px: float = 3.0, min_below_m: float = 0.05,
                 ambiguity_m: float = 0.10, memory_s: float = 1.0, height_tol_m: float = 0.25,
                 height_tol_frac: float = 0.25):
        from mirrorbench.detect import FusedDetector

        self.camera, self.mirror_geometry, self.marker = camera, mirror_geometry, marker
        self.T_body_cam = np.asarray(T_body_cam, dtype=float)
        self.detector = FusedDetector(camera, mirror_geometry, use_cra=use_cra, tracking=tracking, marker=marker)
        self.solver = solver
        self.max_reproj_px = float(max_reproj_px) * max(camera.width, 1) / REFERENCE_WIDTH_PX
        self.min_below_m = float(min_below_m)
        self.ambiguity_m = float(ambiguity_m)
        self.memory_s = float(memory_s)
        self.height_tol_m, self.height_tol_frac = float(height_tol_m), float(height_tol_frac)
        self.last_detections: list = []
        self.last_rejection: str = ""
        self._prev: MarkerEstimate | None = None

    def reset(self) -> None:
        """Forget the tracking ROI and the previous estimate (start of a landing, after a search)."""
        self.detector.reset()
        self._prev = None

    def estimate(self, frame, state=None) -> MarkerEstimate | None:
        """The marker in ``frame`` (a :class:`mirrorbench.flight.drone.Frame`), levelled with
        ``state`` (a TelloState; None: level). None when nothing usable was found
        (``last_rejection`` says why)."""
        from mirrorbench.pose import T_body_marker, solve_detection_pose

        img = frame.image
        if img.shape[1] != self.camera.width or img.shape[0] != self.camera.height:
            raise InputError(f"perception: frame is {img.shape[1]}x{img.shape[0]}, the camera model "
                             f"{self.camera.width}x{self.camera.height}")
        dets = self.detector.detect(img)
        self.last_detections = dets
        best = self.detector.best(dets)
        self.last_rejection = ""
        if best is None:
            self.last_rejection = "no_detection"
            return None
        res = solve_detection_pose(best, self.camera, self.mirror_geometry, self.marker, method=self.solver)
        cands = [(T_body_marker(self.T_body_cam, T)[:3, 3], e) for T, e in
                 zip(res.alternatives, res.alternative_errors_px)]
        p, err = cands[0]
        if res.ambiguous and len(cands) > 1:
            below = [(q, e) for q, e in cands if q[2] > self.min_below_m]
            spread = max(float(np.linalg.norm(q - below[0][0])) for q, _ in below) if below else 0.0
            if below and spread > self.ambiguity_m:
                prev = self._prev
                if prev is None or frame.t_received_s - prev.t_received_s > self.memory_s:
                    self.last_rejection = "ambiguous"
                    return None
                p, err = min(below, key=lambda qe: float(np.linalg.norm(qe[0] - prev.p_body_m)))
            elif below:
                p, err = below[0]
        if not np.isfinite(p).all() or not np.isfinite(err):
            self.last_rejection = "non_finite"
            return None
        if err > self.max_reproj_px:
            self.last_rejection = "reprojection"
            return None
        if p[2] <= self.min_below_m:
            self.last_rejection = "not_below"
            return None
        roll = float(state.roll) if state is not None else 0.0
        pitch = float(state.pitch) if state is not None else 0.0
        p_level = euler_to_R(roll, pitch, 0.0) @ p
        if state is not None and state.tof > 0:
            tof = state.tof / 100.0
            if abs(p_level[2] - tof) > max(self.height_tol_m, self.height_tol_frac * tof):
                self.last_rejection = "height_mismatch"
                return None
        c = best.corners_px
        side = float(np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1).mean())
        est = MarkerEstimate(frame_index=int(frame.index), t_received_s=float(frame.t_received_s),
                             t_capture_s=frame.t_capture_s, view=best.view,
                             part="inner" if best.marker == "inner" else "outer", method=best.method,
                             p_body_m=np.asarray(p, float), p_level_m=np.asarray(p_level, float),
                             reproj_error_px=float(err), ambiguous=bool(res.ambiguous),
                             centre_px=best.centre_px.astype(float), corners_px=c.astype(float), side_px=side)
        self._prev = est
        return est
