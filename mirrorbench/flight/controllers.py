"""Landing controllers behind one interface: the paper's PID (``paper``, its text variants
``paper_text``, the authors' code exactly ``paper_authors``) and a faster one of our design
(``cascade``).

A controller turns marker estimates into ``rc`` commands for the strategy's phases
(:mod:`mirrorbench.flight.strategy`): ``approach`` (forward view, blind transit, top view),
``descend``, ``settle``, then one final blind ``displacement`` before ``land``.

Axes. Estimates are the marker centre relative to the drone (:class:`MarkerEstimate`): body FRD
(``p_body_m``: x forward, y right, z down) or levelled (``p_level_m``). ``rc`` is the SDK's
``(lr, fb, ud, yaw)``: right, forward, up, clockwise positive, integers in [-100, 100].

``paper`` -- Eqs. 15-17 of the paper with the rules the authors flew (FSlxf/micro-UAV-landing-
strategy cd31bda; every constant a field of :class:`PaperParams`):

- discrete positional PID per axis on millimetres, ``u_k = Kp e_k + Ki sum_{j<=k} e_j + Kd (e_k -
  e_{k-1})`` with ``e_{-1} = 0`` (the first tick's derivative kick); x = |forward distance|,
  y = lateral (right positive), z = |height|; Kp 0.1, Ki 0.001 (x only: the authors left Ki out
  of y and z), Kd 0.1;
- integral reset (Eq. 16): a flag ``delta`` takes the error, and the sum is zeroed when
  ``e < delta - 100`` (x), ``|e - delta| > 150`` (y), ``e < delta - 150`` (z). The authors set
  ``delta`` only while their counter ``i`` satisfies ``i == 1 or i // 10 == 0`` (ticks 1-9, then
  frozen); the text says every ten frames (``reset_rule = "paper"``). Per tick: sum += e,
  compute u, then the reset test (its effect shows from the next tick), then e_prev = e;
- outputs: x ``30 if u >= 350 else int(0.07 u)`` (text, Eq. 17: ``35 if u >= 350 else 0.1 u``),
  0 below 1100 mm; y ``int(0.5 u)`` capped at 15, 0 if below 4 in magnitude else +/-5 added;
  any lateral command zeroes the forward one; z ``-int(0.35 u)``. (The authors cap y at 15 only
  when ``u >= 350``, and ``int(0.5 u)`` unbounded otherwise: ``paper_authors``,
  :mod:`.paper_rules`);
- through the blind spot the last rc is kept (Section 4.2);
- hover until both horizontal commands have been 0 for 230 frames (7.67 s at 30 fps; the authors
  count 230 loop iterations with both 0, cumulatively: ``paper_authors``), then
  descend with the z law while a pixel bang-bang keeps the top-view marker at (476.5, 177.5) of
  their flipped top half (= (476.5, 181.5) in original 960x720 pixels): lateral +/-13 beyond
  110 px, 0 inside 80 px; longitudinal +/-10 beyond 70 px, 0 inside 50 px, only while the lateral
  one is 0; vertical only while the longitudinal one is 0;
- below |z| = 700 mm with no lateral command: pause 0.5 s, ``forward |x|/10`` cm (at least the
  SDK's 20 cm), pause 0.5 s, ``land``. The text's variant also moves laterally. (``paper``
  averages the pause's estimates; the authors take the last estimate before it: ``paper_authors``.)

``cascade`` -- ours, aimed at the paper's future work (faster landings): a marker filter in a
level odometry frame that survives the blind spot; both horizontal axes at once with a
square-root (time-optimal under a deceleration limit) velocity law toward the centre of the
top-view footprint; descent inside a cone while centred; a final height derived from the
geometry (the lowest at which the whole outer marker still fits in the top view with a margin);
a short settle; one ``go x y z`` to above the marker at ``go_final_height_m``; ``land``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from mirrorbench.config.schema import spec
from mirrorbench.config.tello import REFERENCE_WIDTH_PX
from mirrorbench.flight.paper_rules import (FINAL_ESTIMATES, SETTLE_COUNTERS, Y_CAP_RULES, SettleCounter,
                                            final_move_cm, lateral_rc)
from mirrorbench.optics import camera_model, camera_mount, mirror_model

Rc = tuple  # (lr, fb, ud, yaw) ints
ZERO: Rc = (0, 0, 0, 0)


@dataclass
class ControlContext:
    """What a controller sees each tick. ``est``: a NEW usable estimate this tick, or None.
    ``last_est``: the latest estimate (any age). ``state``: the latest TelloState (or None)."""

    t_s: float
    dt_s: float
    phase: str
    time_in_phase_s: float
    state: object = None
    est: object = None
    last_est: object = None
    rc_prev: tuple = (0, 0, 0, 0)  # the rc actually sent on the previous tick


@dataclass(frozen=True)
class Displacement:
    """The final blind displacement: SDK ``commands`` to send in order, and the same displacement
    as a vector (heading frame: x forward, y left, z up, m) for the rc fallback."""

    commands: tuple
    dx_m: float = 0.0
    dy_m: float = 0.0
    dz_m: float = 0.0


def _sgn(x: float) -> int:
    return 1 if x > 0 else -1 if x < 0 else 0


def _clamp(x: float, lim: float) -> float:
    return max(-lim, min(lim, x))


# ============================================================================ the paper's PID
@dataclass(frozen=True)
class PaperParams:
    """``[controller.paper]``: the authors' flown constants (defaults) and the text's variants."""

    kp_x: float = spec(0.1, lo=0.0, hi=10.0)
    ki_x: float = spec(0.001, lo=0.0, hi=1.0)
    kd_x: float = spec(0.1, lo=0.0, hi=10.0)
    kp_y: float = spec(0.1, lo=0.0, hi=10.0)
    ki_y: float = spec(0.0, lo=0.0, hi=1.0, doc="authors: none; text: 0.001")
    kd_y: float = spec(0.1, lo=0.0, hi=10.0)
    kp_z: float = spec(0.1, lo=0.0, hi=10.0)
    ki_z: float = spec(0.0, lo=0.0, hi=1.0, doc="authors: none; text: 0.001")
    kd_z: float = spec(0.1, lo=0.0, hi=10.0)
    derivative_first_step: str = spec("zero_prev", choices=("zero_prev", "skip"),
                                      doc="first tick: e_prev = 0 (the authors' kick) or no derivative")
    reset_rule: str = spec("authors", choices=("authors", "paper"),
                           doc="authors: delta = e on ticks 1-9 then frozen; paper: delta = e every 10 ticks")
    reset_flag_ticks: int = spec(9, lo=1, hi=1000, doc="authors: i == 1 or i // 10 == 0 -> ticks 1..9")
    reset_every: int = spec(10, lo=1, hi=1000, doc="paper text: every ten frames")
    reset_x_mm: float = spec(100.0, lo=0.0, hi=1e4)
    reset_y_mm: float = spec(150.0, lo=0.0, hi=1e4)
    reset_z_mm: float = spec(150.0, lo=0.0, hi=1e4)
    output_map: str = spec("authors", choices=("authors", "paper"),
                           doc="x: authors 30 if u >= 350 else int(0.07 u); paper (Eq. 17) 35 else 0.1 u")
    x_sat_u: float = spec(350.0, lo=0.0, hi=1e5)
    arrive_x_mm: float = spec(1100.0, lo=0.0, hi=1e4, doc="forward rc forced to 0 below this")
    y_gain: float = spec(0.5, lo=0.0, hi=10.0)
    y_cap: int = spec(15, lo=0, hi=100)
    y_cap_rule: str = spec("clamp", choices=Y_CAP_RULES,
                           doc="clamp: int(0.5 u) clamped to +/-y_cap; authors: y_cap if u >= y_sat_u else int(0.5 u)")
    y_sat_u: float = spec(350.0, lo=0.0, hi=1e5, doc="the authors' lateral threshold (pid.py)")
    y_deadband: int = spec(4, lo=0, hi=100)
    y_offset: int = spec(5, lo=0, hi=100)
    z_gain: float = spec(0.35, lo=0.0, hi=10.0)
    lateral_priority: bool = spec(True, doc="any lateral rc zeroes the forward rc")
    settle_s: float = spec(230 / 30.0, lo=0.0, hi=60.0, doc="230 frames of x = y = 0 at 30 fps")
    settle_counter: str = spec("consecutive_s", choices=SETTLE_COUNTERS,
                               doc="consecutive_s: settle_s since x = y = 0; cumulative_frames (authors: j never "
                                   "reset) / consecutive_frames: settle_frames ticks")
    settle_frames: int = spec(230, lo=1, hi=100000, doc="the authors' j >= 230")
    align_target_px: list = spec([476.5, 181.5], length=2, lo=0.0, hi=2000.0,
                                 doc="top-view target, original 960x720 pixels (scaled with the width)")
    align_lat_on_px: float = spec(110.0, lo=0.0, hi=1000.0)
    align_lat_off_px: float = spec(80.0, lo=0.0, hi=1000.0)
    align_lat_rc: int = spec(13, lo=0, hi=100)
    align_lon_on_px: float = spec(70.0, lo=0.0, hi=1000.0)
    align_lon_off_px: float = spec(50.0, lo=0.0, hi=1000.0)
    align_lon_rc: int = spec(10, lo=0, hi=100)
    final_alt_mm: float = spec(700.0, lo=100.0, hi=5000.0)
    pause_s: float = spec(0.5, lo=0.0, hi=10.0, doc="hover before and after the final move")
    final_move: str = spec("forward", choices=("forward", "xy"),
                           doc="authors: forward only (their lateral move is commented out); text: x and y")
    min_move_cm: int = spec(20, lo=0, hi=500, doc="SDK minimum move")
    exact_final: bool = spec(False, doc="send round(|x|/10) even below 20 cm (exercises 'out of range')")
    final_estimate: str = spec("pause_mean", choices=FINAL_ESTIMATES,
                               doc="pause_mean: the pause's mean, rounded; trigger: the authors' last estimate "
                                   "before the pause, truncated")


#: Named variants: ``paper`` = our first reading of the authors' code; ``paper_text`` = the paper's
#: text; ``paper_authors`` = ``paper`` with the lateral cap, the settle counter and the final
#: estimate as the authors' code has them (:mod:`.paper_rules`, with the source).
PAPER_VARIANTS = {
    "paper": {},
    "paper_text": {"ki_y": 0.001, "ki_z": 0.001, "reset_rule": "paper", "output_map": "paper",
                   "final_move": "xy"},
    "paper_authors": {"y_cap_rule": "authors", "settle_counter": "cumulative_frames", "final_estimate": "trigger"},
}


class _PID:
    """The discrete positional PID of Eq. 15 with the integral reset of Eq. 16 (one axis)."""

    def __init__(self, kp, ki, kd, reset_test, rule: str, flag_ticks: int, every: int, first: str):
        self.kp, self.ki, self.kd = kp, ki, kd
        self.reset_test, self.rule, self.flag_ticks, self.every, self.first = reset_test, rule, flag_ticks, every, first
        self.reset()

    def reset(self):
        self.sum = 0.0
        self.prev = None
        self.delta = None
        self.i = 0
        self.resets = 0

    def update(self, e: float) -> float:
        self.i += 1
        self.sum += e
        prev = self.prev if self.prev is not None else (0.0 if self.first == "zero_prev" else e)
        u = self.kp * e + self.ki * self.sum + self.kd * (e - prev)
        # the flag delta: authors on ticks 1..flag_ticks (i == 1 or i // 10 == 0), text every `every` ticks
        if self.rule == "authors":
            if self.i <= self.flag_ticks:
                self.delta = e
        elif (self.i - 1) % self.every == 0:
            self.delta = e
        if self.delta is not None and self.reset_test(e, self.delta):
            self.sum = 0.0
            self.resets += 1
        self.prev = e
        return u


class PaperController:
    """The paper's landing controller (see the module docstring); ``params`` a PaperParams.

    ``camera``, ``mirror_geometry``, ``T_body_cam`` (the flight camera) are used once to derive the
    signs of the pixel alignment from the geometry (which way the top-view marker moves in the
    image when the drone moves forward / right).
    """

    name = "paper"

    def __init__(self, params: PaperParams | None = None, camera=None, mirror_geometry=None, T_body_cam=None,
                 name: str = "paper"):
        self.P = params or PaperParams()
        self.name = name
        self.camera = camera
        self.scale_px = (camera.width / REFERENCE_WIDTH_PX) if camera is not None else 1.0
        self.sign_lon, self.sign_lat = _alignment_signs(camera, mirror_geometry, T_body_cam)
        P = self.P
        self.pid_x = _PID(P.kp_x, P.ki_x, P.kd_x, lambda e, d: e < d - P.reset_x_mm, P.reset_rule,
                          P.reset_flag_ticks, P.reset_every, P.derivative_first_step)
        self.pid_y = _PID(P.kp_y, P.ki_y, P.kd_y, lambda e, d: abs(e - d) > P.reset_y_mm, P.reset_rule,
                          P.reset_flag_ticks, P.reset_every, P.derivative_first_step)
        self.pid_z = _PID(P.kp_z, P.ki_z, P.kd_z, lambda e, d: e < d - P.reset_z_mm, P.reset_rule,
                          P.reset_flag_ticks, P.reset_every, P.derivative_first_step)
        self.reset()

    # the settle/displace timing the strategy reads
    @property
    def settle_before_s(self) -> float:
        return self.P.pause_s

    @property
    def pause_after_s(self) -> float:
        return self.P.pause_s

    def reset(self) -> None:
        for p in (self.pid_x, self.pid_y, self.pid_z):
            p.reset()
        self.last_rc = ZERO
        self.settle_count = SettleCounter(self.P.settle_counter, self.P.settle_frames, self.P.settle_s,
                                          self.P.y_deadband)
        self.lat = self.lon = 0
        self.rc_z = 0
        self._settle_samples: list = []
        self._trigger_est = None

    # ---------------------------------------------------------------- output maps (Eq. 17 + rules)
    def map_x(self, u: float, x_mm: float) -> int:
        P = self.P
        if x_mm < P.arrive_x_mm:
            return 0
        if P.output_map == "authors":
            return 30 if u >= P.x_sat_u else int(0.07 * u)
        return 35 if u >= P.x_sat_u else int(0.1 * u)

    def map_y(self, u: float) -> int:
        P = self.P
        return lateral_rc(u, P.y_cap_rule, P.y_gain, P.y_cap, P.y_sat_u, P.y_deadband, P.y_offset)

    def map_z(self, u: float) -> int:
        return -int(self.P.z_gain * u)

    # ---------------------------------------------------------------- phases
    def approach(self, ctx: ControlContext) -> Rc:
        est = ctx.est
        if est is None:  # blind spot / lost frame: keep the last command (Section 4.2)
            self.settle_count.tick(ctx.t_s, self.last_rc[0], self.last_rc[1], fresh=False)
            return self.last_rc
        p = est.p_body_m
        x_mm, y_mm = abs(1000.0 * p[0]), 1000.0 * p[1]
        ux, uy = self.pid_x.update(x_mm), self.pid_y.update(y_mm)
        fb, lr = self.map_x(ux, x_mm), self.map_y(uy)
        if self.P.lateral_priority and lr != 0:
            fb = 0
        self.last_rc = (lr, fb, 0, 0)
        self.settle_count.tick(ctx.t_s, lr, fb, fresh=True)
        return self.last_rc

    def arrived(self, ctx: ControlContext) -> bool:
        return ctx.last_est is not None and ctx.last_est.view == "mirror" and self.settle_count.done(ctx.t_s)

    def descend(self, ctx: ControlContext) -> Rc:
        est = ctx.est
        if est is None:
            self.last_rc = ZERO
            return ZERO
        P, s = self.P, self.scale_px
        z_mm = abs(1000.0 * est.p_body_m[2])
        self.rc_z = self.map_z(self.pid_z.update(z_mm))
        if est.view == "mirror":
            du = est.centre_px[0] - P.align_target_px[0] * s
            dv = est.centre_px[1] - P.align_target_px[1] * s
            if abs(du) > P.align_lat_on_px * s:
                self.lat = P.align_lat_rc * _sgn(du) * self.sign_lat
            elif abs(du) < P.align_lat_off_px * s:
                self.lat = 0
            if self.lat == 0:
                if abs(dv) > P.align_lon_on_px * s:
                    self.lon = P.align_lon_rc * _sgn(dv) * self.sign_lon
                elif abs(dv) < P.align_lon_off_px * s:
                    self.lon = 0
            else:
                self.lon = 0
        ud = self.rc_z if self.lon == 0 else 0
        self.last_rc = (self.lat, self.lon, ud, 0)
        return self.last_rc

    def at_final_height(self, ctx: ControlContext) -> bool:
        est = ctx.last_est
        hit = est is not None and abs(1000.0 * est.p_body_m[2]) < self.P.final_alt_mm and self.lat == 0
        if hit:
            self._trigger_est = est  # the authors' tvec3 of this iteration (final_estimate = "trigger")
        return hit

    def settle(self, ctx: ControlContext) -> Rc:
        if ctx.est is not None:
            self._settle_samples.append(np.asarray(ctx.est.p_body_m, float))
        return ZERO

    def settled(self, ctx: ControlContext) -> bool:
        return ctx.time_in_phase_s >= self.P.pause_s

    def final_displacement(self, ctx: ControlContext) -> Displacement:
        """``pause_mean``: the mean of the pause's estimates (the text's 'average X and Y during
        hovering'), falling back to the last estimate; ``trigger``: the authors' estimate of the tick
        that ended the descent, truncated to cm (:func:`.paper_rules.final_move_cm`)."""
        P = self.P
        if P.final_estimate == "trigger" and (self._trigger_est is not None or ctx.last_est is not None):
            p = np.asarray((self._trigger_est if self._trigger_est is not None else ctx.last_est).p_body_m, float)
        elif self._settle_samples:
            p = np.mean(self._settle_samples, axis=0)
        else:
            p = np.asarray(ctx.last_est.p_body_m, float)
        x_cm, y_cm = final_move_cm(p, P.final_estimate)
        cmds, dx, dy = [], 0.0, 0.0
        fwd = x_cm if P.exact_final else max(P.min_move_cm, x_cm)
        if fwd > 0:
            cmds.append(f"forward {fwd}")
            dx = fwd / 100.0
        if P.final_move == "xy":
            if abs(y_cm) >= P.min_move_cm or (P.exact_final and y_cm != 0):
                cmds.append(f"{'right' if y_cm > 0 else 'left'} {abs(y_cm)}")
                dy = -y_cm / 100.0
        return Displacement(tuple(cmds), dx, dy, 0.0)


def _alignment_signs(camera, mirror_geometry, T_body_cam) -> tuple[int, int]:
    """(sign_lon, sign_lat): which rc sign moves the top-view marker toward a pixel that is
    below / right of it. Derived by projecting floor points ahead of a hovering drone through
    the mirror: if the image row grows with the distance ahead, a marker below the target row is
    farther than wanted (fly forward: +1)."""
    if camera is None or mirror_geometry is None or T_body_cam is None:
        return 1, 1
    from mirrorbench.transforms import apply_T, inv_T, make_T

    h = 1.0
    R = np.diag([1.0, -1.0, -1.0])
    T_world_body = make_T(R, [0.0, 0.0, h])
    T_cam_world = inv_T(T_world_body @ np.asarray(T_body_cam, float))
    pts = np.array([[0.5 * h, 0.0, 0.0], [0.7 * h, 0.0, 0.0], [0.6 * h, 0.1, 0.0]])  # world: ahead, left
    uv = camera.project(apply_T(mirror_geometry.reflection_T @ T_cam_world, pts))
    dv_dx = uv[1, 1] - uv[0, 1]
    du_dleft = uv[2, 0] - 0.5 * (uv[0, 0] + uv[1, 0])
    return _sgn(dv_dx) or 1, -(_sgn(du_dleft) or -1)


# ============================================================================ ours: cascade
@dataclass(frozen=True)
class CascadeParams:
    """``[controller.cascade]``: our controller's constants (design choices unless a source is given)."""

    v_max_mps: float = spec(0.6, lo=0.05, hi=3.0, doc="horizontal speed limit")
    k_p_per_s: float = spec(1.0, lo=0.05, hi=10.0, doc="proportional gain near the target")
    a_dec_mps2: float = spec(0.6, lo=0.05, hi=8.0, doc="planned deceleration of the square-root law")
    e_db_m: float = spec(0.01, lo=0.0, hi=0.5, doc="position deadband")
    vz_max_mps: float = spec(0.4, lo=0.05, hi=2.0)
    k_z_per_s: float = spec(0.8, lo=0.05, hi=10.0)
    cone_min_m: float = spec(0.06, lo=0.0, hi=1.0, doc="descend only while |e_xy| < max(cone_min, cone_frac h)")
    cone_frac: float = spec(0.15, lo=0.0, hi=1.0)
    h_final_m: float = spec(0.0, lo=0.0, hi=3.0, doc="0: derived from the geometry (see final_height_m)")
    final_margin_m: float = spec(0.06, lo=0.0, hi=0.5,
                                 doc="the whole outer marker must stay in the top view when off by this")
    settle_tol_m: float = spec(0.03, lo=0.001, hi=0.5)
    settle_v_mps: float = spec(0.05, lo=0.001, hi=1.0)
    settle_hold_s: float = spec(0.4, lo=0.0, hi=5.0)
    settle_timeout_s: float = spec(3.0, lo=0.1, hi=30.0)
    go_speed_cms: int = spec(50, lo=10, hi=100, doc="SDK go speed")
    go_final_height_m: float = spec(0.2, lo=0.05, hi=1.0, doc="the go ends this high above the floor; land from there")
    rc_max: int = spec(60, lo=5, hi=100)
    rc_max_xy: int = spec(0, lo=0, hi=100,
                          doc="cap of the two horizontal channels (0: rc_max); the landing experiment's equal-caps "
                              "comparison sets the paper controller's (experiments/landing.toml [compare])")
    latency_est_s: float = spec(0.3, lo=0.0, hi=3.0, doc="assumed video latency (DJITelloPy #77: 0.3-1 s)")
    sigma_forward_m: list = spec([0.03, 0.05], length=2, lo=0.0, hi=5.0,
                                 doc="forward-view measurement sigma = a + b d (d: distance, m)")
    sigma_top_m: list = spec([0.005, 0.01], length=2, lo=0.0, hi=5.0, doc="top-view sigma = a + b d")
    odometry_sigma_mps: float = spec(0.03, lo=0.0, hi=5.0, doc="random walk of the odometry, m/sqrt(s)")
    gate_chi2: float = spec(9.21, lo=0.0, hi=1e6, doc="99 % chi-square gate, 2 dof")
    ratio_min_mps: float = spec(0.15, lo=0.0, hi=5.0,
                                doc="gain-ratio fit: only samples with a predicted speed above this (the "
                                    "state reports whole dm/s)")
    rc_gain_xy_mps: float = spec(0.0, lo=0.0, hi=10.0,
                                 doc="the rc gain the controller assumes (0: the dynamics' nominal value)")
    rc_gain_z_mps: float = spec(0.0, lo=0.0, hi=10.0, doc="as above, vertical")
    rc_deadband: int = spec(5, lo=0, hi=50, doc="the drone's rc deadband the controller compensates")


class MarkerFilter:
    """The marker's horizontal position in a level odometry frame (nav: x forward at start, y
    right), a 2-D Kalman filter with a static-target model.

    Odometry: the drone's velocity is predicted from the rc actually sent through the first-order
    response with the nominal gain (smooth, unlike the state's whole dm/s), scaled by a gain
    ratio estimated online from the state's ``vgx``/``vgy`` (least squares over the samples
    with a predicted speed above ``ratio_min_mps``), which absorbs an unknown rc gain. A
    measurement ``p_level`` (level FRD, the marker relative to the drone) taken at the capture
    time ``t_received - latency`` is rotated by the state's yaw and added to the drone's
    odometry position THEN (a history buffer): the video latency is compensated. Measurements
    failing a chi-square gate are dropped (three in a row re-initialise the filter); the first
    top-view estimate after forward-view ones re-initialises it (an order of magnitude more precise).
    """

    def __init__(self, P: CascadeParams, gain_xy_mps: float = 1.0, tau_s: float = 0.5, deadband: int = 5):
        self.P = P
        self.K, self.tau, self.deadband = float(gain_xy_mps), float(tau_s), int(deadband)
        self.reset()

    def reset(self):
        self.m = None
        self.cov = None
        self.p_drone = np.zeros(2)
        self.v_model = np.zeros(2)  # level heading frame, nominal gain
        self.t = None
        self.hist: deque = deque(maxlen=200)
        self.rejected = 0
        self.n_updates = 0
        self.last_view = None
        self._sxy = 0.0
        self._sxx = 0.0

    @property
    def gain_ratio(self) -> float:
        """Estimated true / nominal rc gain (1 until enough motion was seen)."""
        if self._sxx < 0.5:
            return 1.0
        return float(np.clip(self._sxy / self._sxx, 0.3, 3.0))

    def _yaw(self, state) -> float:
        return math.radians(float(state.yaw)) if state is not None else 0.0

    def predict(self, t: float, state, rc_prev) -> None:
        """Advance the odometry to ``t``: the rc sent over the last interval drives the model."""
        if self.t is None:
            self.t = t
        dt = max(0.0, t - self.t)
        lr, fb = (0 if abs(c) < self.deadband else c for c in rc_prev[:2])
        v_cmd = np.array([fb, lr], float) * self.K / 100.0
        a = math.exp(-dt / self.tau) if self.tau > 0 else 0.0
        self.v_model = v_cmd + (self.v_model - v_cmd) * a
        yaw = self._yaw(state)
        c, s = math.cos(yaw), math.sin(yaw)
        R = np.array([[c, -s], [s, c]])
        v_nav_model = R @ self.v_model
        if state is not None and state.age_s < 0.5:
            v_meas = np.array([state.vgx, state.vgy], float) / 10.0
            for k in range(2):
                if abs(v_nav_model[k]) > self.P.ratio_min_mps:
                    self._sxy += v_meas[k] * v_nav_model[k]
                    self._sxx += v_nav_model[k] ** 2
        self.p_drone = self.p_drone + self.gain_ratio * v_nav_model * dt
        if self.cov is not None:
            self.cov = self.cov + np.eye(2) * (self.P.odometry_sigma_mps ** 2) * dt
        self.t = t
        self.hist.append((t, self.p_drone.copy(), yaw))

    def _at(self, t: float):
        best = None
        for rec in self.hist:
            if rec[0] <= t + 1e-9:
                best = rec
            else:
                break
        return best or (self.hist[0] if self.hist else (t, self.p_drone, 0.0))

    def update(self, est) -> bool:
        """Fuse one estimate; True when accepted."""
        P = self.P
        if est.view == "mirror" and self.last_view == "forward":
            self.m = None
        self.last_view = est.view
        t_cap = est.t_received_s - P.latency_est_s
        _, p_dr, yaw = self._at(t_cap)
        c, s = math.cos(yaw), math.sin(yaw)
        R = np.array([[c, -s], [s, c]])
        z = p_dr + R @ np.asarray(est.p_level_m[:2], float)
        d = float(np.linalg.norm(est.p_level_m))
        a, b = (P.sigma_top_m if est.view == "mirror" else P.sigma_forward_m)
        Rm = np.eye(2) * (a + b * d) ** 2
        if self.m is None or self.rejected >= 3:
            self.m, self.cov, self.rejected = z, Rm.copy(), 0
            self.n_updates += 1
            return True
        S = self.cov + Rm
        r = z - self.m
        if float(r @ np.linalg.solve(S, r)) > P.gate_chi2 and self.n_updates >= 2:
            self.rejected += 1
            return False
        K = self.cov @ np.linalg.inv(S)
        self.m = self.m + K @ r
        self.cov = (np.eye(2) - K) @ self.cov
        self.rejected = 0
        self.n_updates += 1
        return True

    def relative(self, state) -> np.ndarray | None:
        """The marker relative to the drone now, level heading frame (x forward, y right), m."""
        if self.m is None:
            return None
        c, s = math.cos(self._yaw(state)), math.sin(self._yaw(state))
        R = np.array([[c, -s], [s, c]])
        return R.T @ (self.m - self.p_drone)


class CascadeController:
    """Our faster landing controller (see the module docstring); ``params`` a CascadeParams.

    ``scene`` gives the rig for the top-view footprint (:func:`mirrorbench.optics.coverage.
    scene_coverage`); ``gain_xy_mps``, ``gain_z_mps`` the rc gains it assumes (the dynamics'
    nominal values when the params leave them 0).
    """

    name = "cascade"

    def __init__(self, params: CascadeParams | None = None, scene=None, gain_xy_mps: float = 1.0,
                 gain_z_mps: float = 1.0, name: str = "cascade"):
        self.P = params or CascadeParams()
        self.name = name
        self.scene = scene
        self.K_xy = self.P.rc_gain_xy_mps or gain_xy_mps
        self.K_z = self.P.rc_gain_z_mps or gain_z_mps
        self.footprints = ViewFootprints(scene) if scene is not None else None
        self.h_final = self.P.h_final_m or (final_height_m(scene, self.P.final_margin_m, footprints=self.footprints)
                                            if scene is not None else 0.7)
        self.filter = MarkerFilter(self.P, gain_xy_mps=self.K_xy, deadband=self.P.rc_deadband)
        self.reset()

    settle_before_s = 0.0
    pause_after_s = 0.0

    def reset(self) -> None:
        self.filter.reset()
        self.v_cmd = np.zeros(3)
        self.settle_ok_since = None
        self.h = None
        self.last_rc = ZERO

    # ---------------------------------------------------------------- geometry
    def x_ref(self, h: float) -> float:
        """Where the marker should be (m ahead of the IMU) at height ``h``: mid top view."""
        m = self.footprints.mirror(h) if self.footprints is not None else None
        if m is None:
            return 0.6 * h
        return 0.5 * (m[0] + m[1])

    # ---------------------------------------------------------------- the laws
    def _height(self, ctx) -> float:
        est = ctx.est or ctx.last_est
        if est is not None and ctx.t_s - est.t_received_s < 1.0:
            self.h = float(est.p_level_m[2])
        elif ctx.state is not None:
            self.h = ctx.state.tof / 100.0
        return self.h if self.h is not None else 1.5

    def _track(self, ctx) -> np.ndarray | None:
        self.filter.predict(ctx.t_s, ctx.state, ctx.rc_prev)
        if ctx.est is not None:
            self.filter.update(ctx.est)
        return self.filter.relative(ctx.state)

    def _horizontal(self, e: np.ndarray) -> np.ndarray:
        P = self.P
        n = float(np.linalg.norm(e))
        if n <= P.e_db_m:
            return np.zeros(2)
        speed = min(P.v_max_mps, P.k_p_per_s * n, math.sqrt(2.0 * P.a_dec_mps2 * max(n - P.e_db_m, 0.0)))
        return e / n * speed

    def _rc(self, v_level: np.ndarray) -> Rc:
        """Velocity (level: x forward, y right, z down) -> rc, with deadband compensation."""
        P = self.P

        def ch(v, K, cap):
            if abs(v) < 1e-3:
                return 0
            r = 100.0 * v / K
            if abs(r) < P.rc_deadband:
                r = P.rc_deadband * _sgn(r)
            return int(round(_clamp(r, cap)))

        cap_xy = min(P.rc_max, P.rc_max_xy) if P.rc_max_xy > 0 else P.rc_max
        return (ch(v_level[1], self.K_xy, cap_xy), ch(v_level[0], self.K_xy, cap_xy),
                ch(-v_level[2], self.K_z, P.rc_max), 0)

    def _law(self, ctx, descend: bool) -> Rc:
        rel = self._track(ctx)
        if rel is None:
            self.v_cmd = np.zeros(3)
            return ZERO
        h = self._height(ctx)
        e = np.array([rel[0] - self.x_ref(h), rel[1]])
        v = np.zeros(3)
        v[:2] = self._horizontal(e)
        if descend:
            cone = max(self.P.cone_min_m, self.P.cone_frac * h)
            if float(np.linalg.norm(e)) < cone and h > self.h_final:
                v[2] = min(self.P.vz_max_mps, self.P.k_z_per_s * (h - self.h_final) + 0.05)  # down
                # the reference moves toward the drone as it descends: feed that motion forward
                v[0] += (self.x_ref(h) - self.x_ref(h - 0.1)) / 0.1 * v[2]
        self.v_cmd = v
        self.last_rc = self._rc(v)
        return self.last_rc

    # ---------------------------------------------------------------- phases
    def approach(self, ctx: ControlContext) -> Rc:
        return self._law(ctx, descend=False)

    def arrived(self, ctx: ControlContext) -> bool:
        return ctx.last_est is not None and ctx.last_est.view == "mirror"

    def descend(self, ctx: ControlContext) -> Rc:
        return self._law(ctx, descend=True)

    def at_final_height(self, ctx: ControlContext) -> bool:
        return self.h is not None and self.h <= self.h_final + 0.03

    def settle(self, ctx: ControlContext) -> Rc:
        rc = self._law(ctx, descend=False)
        rel = self.filter.relative(ctx.state)
        v = np.array([ctx.state.vgx, ctx.state.vgy], float) / 10.0 if ctx.state is not None else np.zeros(2)
        if rel is not None:
            e = np.hypot(rel[0] - self.x_ref(self.h or self.h_final), rel[1])
            if e < self.P.settle_tol_m and float(np.linalg.norm(v)) < self.P.settle_v_mps:
                self.settle_ok_since = ctx.t_s if self.settle_ok_since is None else self.settle_ok_since
            else:
                self.settle_ok_since = None
        return rc

    def settled(self, ctx: ControlContext) -> bool:
        if ctx.time_in_phase_s >= self.P.settle_timeout_s:
            return True
        return self.settle_ok_since is not None and ctx.t_s - self.settle_ok_since >= self.P.settle_hold_s

    def final_displacement(self, ctx: ControlContext) -> Displacement:
        rel = self.filter.relative(ctx.state)
        if rel is None:
            rel = np.asarray(ctx.last_est.p_level_m[:2], float)
        h = self.h if self.h is not None else self.h_final
        x_cm, y_left_cm = int(round(100 * rel[0])), int(round(-100 * rel[1]))
        z_cm = -int(round(100 * max(h - self.P.go_final_height_m, 0.21)))
        z_cm = min(z_cm, -21)  # |z| > 20: the SDK's "not all within +/-20" never rejects the go
        cmd = f"go {x_cm} {y_left_cm} {z_cm} {self.P.go_speed_cms}"
        return Displacement((cmd,), x_cm / 100.0, y_left_cm / 100.0, z_cm / 100.0)


class ViewFootprints:
    """Ground intervals of the views along the heading vs height, for a scene's rig.

    Each interval end is where one fixed chief ray (an image edge, the mirror's edge) meets the
    floor, so it is affine in the height: two :func:`mirrorbench.optics.coverage.scene_coverage`
    calls (at 1 m and 2 m) give it exactly for a level drone. Distances are from the point below
    the IMU (the lens sits ``lens_x_m`` ahead of it), metres.
    """

    def __init__(self, scene, h1: float = 1.0, h2: float = 2.0):
        from mirrorbench.optics.coverage import scene_coverage

        self.lens_x_m = float(camera_mount(scene).lens_position_m[0])
        c1, c2 = scene_coverage(scene, height_m=h1), scene_coverage(scene, height_m=h2)

        def affine(a, b):
            k = (b - a) / (h2 - h1)
            return (a - k * h1, k)

        self._mirror = [affine(c1.mirror[0][i], c2.mirror[0][i]) for i in (0, 1)] if c1.mirror and c2.mirror else None
        self._forward = affine(c1.forward[0][0], c2.forward[0][0]) if c1.forward and c2.forward else None

    def mirror(self, h: float) -> tuple[float, float] | None:
        """(near, far) of the top view at IMU height ``h`` (m ahead of the IMU)."""
        if self._mirror is None:
            return None
        return tuple(a + k * h + self.lens_x_m for a, k in self._mirror)

    def forward_near(self, h: float) -> float | None:
        """Where the forward view starts (m ahead of the IMU)."""
        return None if self._forward is None else self._forward[0] + self._forward[1] * h + self.lens_x_m

    def blind(self, h: float) -> tuple[float, float] | None:
        m, f = self.mirror(h), self.forward_near(h)
        return (m[1], f) if m is not None and f is not None and f > m[1] else None


def final_height_m(scene, margin_m: float = 0.06, h_max: float = 2.5, step: float = 0.05,
                   footprints: ViewFootprints | None = None) -> float:
    """The lowest IMU height (m) at which the whole outer marker, displaced by ``margin_m`` in x or
    y from the centre of the top-view footprint, is still entirely inside the top view (optics
    model, :func:`mirrorbench.optics.coverage.marker_fully_seen`), and the lens's defocus blur at
    the mirror-view path length stays below a quarter of one of its cells (side / 7). Scanned
    upward from 0.2 m in ``step``; ``h_max`` when no lower height works."""
    from mirrorbench.optics.coverage import marker_fully_seen
    from mirrorbench.transforms import inv_T, make_T

    fp = footprints or ViewFootprints(scene)
    cam = camera_model(scene)
    mount = camera_mount(scene)
    geom = mirror_model(scene).geometry(mount)
    side = scene.marker.side_m
    T_body_cam = mount.T_body_cam
    R_wb = np.diag([1.0, -1.0, -1.0])
    R_wm = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # flat, printed top away

    def fits(h: float) -> bool:
        m = fp.mirror(h)
        if m is None:
            return False
        xc = 0.5 * (m[0] + m[1])
        T_wb = make_T(R_wb, [0.0, 0.0, h])
        for dx, dy in ((margin_m, 0), (-margin_m, 0), (0, margin_m), (0, -margin_m)):
            T_cam_marker = inv_T(T_wb @ T_body_cam) @ make_T(R_wm, [xc + dx, dy, 0.0])
            if not marker_fully_seen(cam, geom, T_cam_marker, side)["mirror"]:
                return False
            path = float(np.linalg.norm((inv_T(geom.T_cam_vcam) @ T_cam_marker)[:3, 3]))
            if float(np.max(cam.defocus_blur_px(path))) > 0.25 * side / 7.0 * cam.fx / path:
                return False
        return True

    for h in np.arange(0.2, h_max + 1e-9, step):
        if fits(float(h)) and fits(float(h) + step):
            return round(float(h), 3)
    return float(h_max)


# ============================================================================ registry
CONTROLLERS = ("paper", "paper_text", "paper_authors", "cascade")


def make_controller(name: str, params: dict | None = None, scene=None, camera=None, mirror_geometry=None,
                    T_body_cam=None, gain_xy_mps: float = 1.0, gain_z_mps: float = 1.0, source: str = "--controller"):
    """Build a controller by name (:data:`CONTROLLERS`) with ``params`` (a ``[controller.<name>]``
    table; for ``paper_text`` and ``paper_authors`` the table is ``[controller.paper]``).

    A variant's values replace the table's where the table holds ``PaperParams``' default: the
    flight parameters hand over the whole built table (every field, defaults included), so only a
    value that differs from the default says that someone set it, and it wins over the variant."""
    import dataclasses

    from mirrorbench.config.schema import build
    from mirrorbench.errors import ConfigError

    params = dict(params or {})
    if name in PAPER_VARIANTS:
        defaults = dataclasses.asdict(PaperParams())
        data = {**PAPER_VARIANTS[name], **{k: v for k, v in params.items() if k not in defaults or v != defaults[k]}}
        return PaperController(build(PaperParams, data, source, "controller.paper."), camera, mirror_geometry,
                               T_body_cam, name=name)
    if name == "cascade":
        return CascadeController(build(CascadeParams, params, source, "controller.cascade."), scene,
                                 gain_xy_mps=gain_xy_mps, gain_z_mps=gain_z_mps)
    raise ConfigError(source, "controller", name, "one of " + ", ".join(CONTROLLERS))
