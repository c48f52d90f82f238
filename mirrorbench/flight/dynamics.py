"""A Tello flight model: velocity response to ``rc``, the drone's own position hold, the SDK's
motion primitives, battery and auto-landing, in simulated time.

Frames and units: world x forward (the heading at yaw 0), y left, z up, floor z = 0; SI units.
``p`` is the IMU (body origin) position in the world, ``v`` its ground velocity; ``yaw_rad`` is
the world heading (counter-clockwise positive, so the Tello's reported yaw is its negative);
``roll_rad``/``pitch_rad`` follow :mod:`mirrorbench.calib.imu` (pitch > 0 nose up, roll > 0 right
side down). The body pose is composed as :meth:`mirrorbench.config.scene.Scene.T_world_body`.

Model (integrated with semi-implicit Euler at ``dt_s``):

- rc channels below ``rc_deadband`` count as 0; the commanded velocity in the heading frame is
  ``(K_xy fb, -K_xy lr, K_z ud) / 100`` (``lr`` > 0 is to the right, i.e. world -y at yaw 0).
- When every rc channel has been 0 for ``hold_after_s`` the drone holds its position (the VPS):
  ``v_cmd = -k_hold (p - p_hold)``.
- The velocity loop is first order with time constant ``tau_v_s``: ``a_ctl = (v_cmd - v)/tau_v +
  v/tau_drag - d_hat``. The flight controller compensates the drag of its own motion through
  still air (it knows ``v``) and estimates the rest of the disturbance (wind drag, hover drift)
  with a first-order observer ``d_hat`` (time constant ``tau_i_s``), so in still air the step
  response is exactly first order and a constant wind is rejected with zero steady-state error.
- ``a_ctl`` is clamped to ``a_max_xy_mps2`` (horizontal, as a vector) and ``a_max_z_mps2``;
  the body then accelerates by ``a_ctl + (w - v)/tau_drag + n_drift`` (``w``: wind velocity,
  ``n_drift``: Gauss-Markov acceleration noise, the VPS hover drift); ``|v_xy| <= v_max_xy``.
- Tilt follows the thrust direction with a lag ``tau_att_s``: ``pitch* = -atan2(a_fwd, g + a_z)``,
  ``roll* = atan2(a_right, g + a_z)``.
- SDK primitives (``takeoff``, ``land``, moves, ``go``, ``cw``/``ccw``, ``stop``) fly a reference
  trajectory (trapezoidal speed profile) that the same velocity loop tracks; a move's end point
  carries an odometry error ~ N(0, (move_error_frac d + move_error_m)^2) per axis.
- Battery: linear drain of 100 % over ``battery_flight_s`` of motor-on time; the drone lands by
  itself at ``auto_land_battery_pct`` or ``auto_land_no_cmd_s`` after the last command.

Every parameter is a named field of :class:`TelloDynamicsParams` with its source; values marked
"assumption" have none.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mirrorbench.config.schema import spec
from mirrorbench.transforms import R_WORLD_BODY_LEVEL, make_T, rot_x, rot_y, rot_z  # noqa: F401

G = 9.80665

MODES = ("landed", "taking_off", "flying", "moving", "landing", "emergency")
#: Reply texts. ``ok`` is the SDK's; the error texts of a real Tello are not documented
#: (assumption: verify on the first real flight; anything but ``ok`` is treated as an error).
ERR_OUT_OF_RANGE = "out of range"
ERR_NOT_FLYING = "error Not flying"
ERR_FLYING = "error Already flying"
ERR_LOW_BATTERY = "error Low battery"
ERR_BUSY = "error Busy"
ERR_UNKNOWN = "unknown command: {}"


@dataclass(frozen=True)
class TelloDynamicsParams:
    """Parameters of :class:`TelloDynamics` (TOML section ``[dynamics]``); sources per field."""

    speed_mode: str = spec("slow", choices=("slow", "fast"),
                           doc="fast: rc 100 = 8 m/s (DJI spec maximum, tello_gazebo MAX_XY_V)")
    rc_gain_xy_mps: float = spec(
        0.75, lo=0.05, hi=8.0,
        doc="horizontal speed at |rc| = 100, slow mode. INFERRED (no source publishes it): "
            "infer_rc_gain_xy() finds the gain at which the authors' x law (rc = int(0.07 u), 30 above "
            "u = 350, 0 below 1.1 m, rc frozen through the blind spot) needs Table 2's mean Step 1 "
            "(16.42 s) from capture distances 3.0-4.0 m: 0.74 m/s (0.66 for 2.6-3.8 m); swept 0.5-1.5")
    rc_gain_z_ratio: float = spec(0.5, lo=0.05, hi=4.0,
                                  doc="vertical / horizontal rc gain: tello_gazebo's rc 100 = 4 m/s vertical "
                                      "vs 8 m/s horizontal")
    rc_gain_yaw_dps: float = spec(90.0, lo=1.0, hi=360.0, doc="yaw rate at |rc| = 100 (assumption)")
    rc_deadband: int = spec(5, lo=0, hi=50,
                            doc="|rc| below this is 0: inferred from the authors adding +/-5 to "
                                "every non-zero lateral command (assumption)")
    tau_v_s: float = spec(0.5, lo=0.01, hi=10.0, doc="velocity loop time constant: tello_gazebo "
                                                     "(P gain 2 on velocity)")
    tau_i_s: float = spec(1.5, lo=0.05, hi=60.0, doc="disturbance observer time constant (assumption)")
    a_max_xy_mps2: float = spec(8.0, lo=0.1, hi=50.0, doc="tello_gazebo MAX_XY_A")
    a_max_z_mps2: float = spec(4.0, lo=0.1, hi=50.0, doc="tello_gazebo MAX_Z_A")
    v_max_xy_mps: float = spec(8.0, lo=0.1, hi=20.0, doc="DJI spec / tello_gazebo MAX_XY_V")
    v_max_z_mps: float = spec(4.0, lo=0.1, hi=20.0, doc="tello_gazebo MAX_Z_V")
    tau_yaw_s: float = spec(0.3, lo=0.01, hi=10.0, doc="yaw-rate lag (assumption)")
    yaw_acc_max_dps2: float = spec(180.0, lo=1.0, hi=3600.0, doc="tello_gazebo MAX_ANG_A = pi rad/s^2")
    tau_att_s: float = spec(0.08, lo=0.001, hi=2.0, doc="roll/pitch lag behind the thrust (assumption)")
    hold_after_s: float = spec(0.3, lo=0.0, hi=10.0, doc="rc all zero this long -> VPS hold (assumption)")
    k_hold_per_s: float = spec(1.0, lo=0.0, hi=20.0, doc="VPS position-hold gain (assumption)")
    drift_sigma_mps2: float = spec(0.02, lo=0.0, hi=5.0,
                                   doc="hover-drift acceleration noise, 1 sigma (assumption; Figure 12a "
                                       "shows lateral deviations within +/-15 cm indoors)")
    drift_tau_s: float = spec(2.0, lo=0.01, hi=100.0, doc="hover-drift correlation time (assumption)")
    tau_drag_s: float = spec(2.0, lo=0.05, hi=100.0,
                             doc="linear drag time constant of the 80 g airframe (assumption): "
                                 "wind w accelerates it by (w - v)/tau_drag")
    takeoff_height_m: float = spec(1.0, lo=0.2, hi=3.0, doc="take-off height above the floor: "
                                                            "tello_gazebo TAKEOFF_Z")
    takeoff_speed_mps: float = spec(0.5, lo=0.05, hi=4.0, doc="tello_gazebo TAKEOFF_Z_V")
    takeoff_spool_s: float = spec(0.5, lo=0.0, hi=5.0, doc="motor spool-up before the climb (assumption)")
    takeoff_settle_s: float = spec(1.0, lo=0.0, hi=5.0, doc="hover after the climb before 'ok' (assumption)")
    land_speed_mps: float = spec(0.5, lo=0.05, hi=4.0, doc="tello_gazebo landing speed")
    motor_stop_s: float = spec(1.0, lo=0.0, hi=5.0, doc="touchdown to motors off and 'ok' (assumption)")
    move_speed_mps: float = spec(0.5, lo=0.1, hi=1.0, doc="SDK move speed until 'speed x' (assumption)")
    move_acc_mps2: float = spec(1.0, lo=0.05, hi=10.0, doc="move acceleration (assumption)")
    move_settle_s: float = spec(0.5, lo=0.0, hi=5.0, doc="hover at the end of a move before 'ok' (assumption)")
    move_error_frac: float = spec(0.03, lo=0.0, hi=0.5,
                                  doc="odometry error of a move, fraction of its length, 1 sigma per "
                                      "axis (assumption; swept)")
    move_error_m: float = spec(0.01, lo=0.0, hi=0.5, doc="odometry error of a move, constant part (assumption)")
    land_drift_sigma_m: float = spec(0.01, lo=0.0, hi=0.5, doc="horizontal drift during 'land', 1 sigma "
                                                               "per axis (assumption)")
    z_landed_m: float = spec(0.03, lo=0.0, hi=0.2, doc="IMU height above the floor when landed (assumption)")
    track_gain_per_s: float = spec(0.5, lo=0.05, hi=20.0,
                                   doc="primitive trajectory tracking gain: 1/(4 tau_v), critically "
                                       "damped with the velocity loop (design choice)")
    rc_link_delay_s: float = spec(0.02, lo=0.0, hi=1.0, doc="rc sent -> applied (assumption)")
    reply_latency_s: float = spec(0.02, lo=0.0, hi=2.0, doc="command reply latency (assumption)")
    battery_flight_s: float = spec(780.0, lo=10.0, hi=1e5, doc="100 % of battery: DJI spec 13 min flight")
    battery_start_pct: float = spec(90.0, lo=0.0, hi=100.0, doc="battery at the start of a simulation (assumption)")
    auto_land_battery_pct: float = spec(5.0, lo=0.0, hi=50.0, doc="the drone lands itself (assumption)")
    takeoff_min_battery_pct: float = spec(10.0, lo=0.0, hi=100.0,
                                          doc="takeoff is refused below this (assumption; DJITelloPy #60 "
                                              "saw takeoff 'error' at 5 %)")
    auto_land_no_cmd_s: float = spec(15.0, lo=1.0, hi=600.0, doc="SDK 3.0 guide, Safety Function: lands "
                                                                 "after 15 s without a command")
    crash_speed_mps: float = spec(1.0, lo=0.1, hi=10.0, doc="touchdown faster than this is a crash (assumption)")
    dt_s: float = spec(0.005, lo=0.0005, hi=0.05, doc="integration step")

    @property
    def gain_xy_mps(self) -> float:
        """Horizontal speed at |rc| = 100 in the current speed mode."""
        return 8.0 if self.speed_mode == "fast" else self.rc_gain_xy_mps

    @property
    def rc_gain_z_mps(self) -> float:
        """Vertical speed at |rc| = 100 (``rc_gain_z_ratio`` x the horizontal gain)."""
        return self.rc_gain_z_ratio * self.gain_xy_mps


@dataclass
class _Primitive:
    """A blocking SDK motion: a reference trajectory, then a settle, then its reply."""

    name: str
    t0: float
    p0: np.ndarray
    p1: np.ndarray
    speed: float
    acc: float
    settle_s: float
    yaw0: float = 0.0
    yaw1: float = 0.0
    phase: str = "move"  # takeoff: spool -> move; land: move -> stopped
    reply: str = "ok"
    spool_s: float = 0.0
    t_end: float | None = None

    def __post_init__(self):
        d = float(np.linalg.norm(self.p1 - self.p0))
        self.length = d
        v, a = max(self.speed, 1e-6), max(self.acc, 1e-6)
        if d < v * v / a:  # triangle profile
            self.t_acc = math.sqrt(d / a)
            self.v_peak = a * self.t_acc
            self.t_move = 2 * self.t_acc
        else:
            self.t_acc = v / a
            self.v_peak = v
            self.t_move = d / v + v / a
        dyaw = abs(self.yaw1 - self.yaw0)
        self.t_yaw = dyaw / max(self.speed, 1e-6) if self.name in ("cw", "ccw") else 0.0

    def s_of(self, t: float) -> tuple[float, float, float]:
        """Arc length (m), speed and acceleration along the path at time ``t`` since the start."""
        a, ta, tm, vp, d = self.acc, self.t_acc, self.t_move, self.v_peak, self.length
        if t <= 0:
            return 0.0, 0.0, 0.0
        if t >= tm:
            return d, 0.0, 0.0
        if t < ta:
            return 0.5 * a * t * t, a * t, a
        if t > tm - ta:
            r = tm - t
            return d - 0.5 * a * r * r, a * r, -a
        return 0.5 * a * ta * ta + vp * (t - ta), vp, 0.0


class TelloDynamics:
    """The simulated drone's physics and its SDK motion primitives (see the module docstring).

    Parameters
    ----------
    params : TelloDynamicsParams
    p0 : (3,) initial IMU position, world (m). ``yaw0_rad``: initial heading (world).
    airborne : start hovering (True) or landed with motors off (False; z is put on the floor).
    wind : object with ``velocity(t, p, v) -> (3,)`` (world m/s), or None for still air.
    seed : seeds the hover drift and the move / land errors.
    """

    def __init__(self, params: TelloDynamicsParams | None = None, p0=(0.0, 0.0, 1.0), yaw0_rad: float = 0.0,
                 airborne: bool = True, wind=None, seed: int = 0):
        self.P = params or TelloDynamicsParams()
        self.wind = wind
        self.t = 0.0
        self.p = np.asarray(p0, dtype=float).copy()
        if not airborne:
            self.p[2] = self.P.z_landed_m
        self.v = np.zeros(3)
        self.yaw = float(yaw0_rad)
        self.yaw_rate = 0.0
        self.roll = self.pitch = 0.0
        self.a_ctl = np.zeros(3)
        self.d_hat = np.zeros(3)
        self.drift = np.zeros(3)
        self.w_last = np.zeros(3)
        self.mode = "flying" if airborne else "landed"
        self.crashed = False
        self.battery_pct = float(self.P.battery_start_pct)
        self.motor_time_s = 0.0
        self.rc = (0, 0, 0, 0)
        self._rc_queue: list[tuple[float, tuple]] = []
        self._zero_since: float | None = 0.0
        self.p_hold = self.p.copy() if airborne else None
        self.last_cmd_t = 0.0
        self.speed_setting_mps = self.P.move_speed_mps
        self.prim: _Primitive | None = None
        self.replies: list[tuple[float, str]] = []  # (t_ready, text) of finished blocking commands
        self.events: list[tuple[float, str]] = []  # (t, text): auto-land, crash, ...
        self.z_takeoff = self.P.z_landed_m
        self._rng = np.random.default_rng([int(seed), 0x30])
        self._rng_drift = np.random.default_rng([int(seed), 0xD1])

    # ------------------------------------------------------------------ queries
    @property
    def airborne(self) -> bool:
        return self.mode in ("taking_off", "flying", "moving", "landing", "emergency")

    @property
    def busy(self) -> bool:
        """A blocking primitive (takeoff, land, move, go, turn, stop) is running."""
        return self.prim is not None

    def R_world_body(self) -> np.ndarray:
        return rot_z(self.yaw) @ R_WORLD_BODY_LEVEL @ rot_y(self.pitch) @ rot_x(self.roll)

    def T_world_body(self) -> np.ndarray:
        """Body (FRD, origin at the IMU) -> world, 4x4."""
        return make_T(self.R_world_body(), self.p)

    def v_body(self) -> np.ndarray:
        """Ground velocity in the body frame (FRD), m/s."""
        return self.R_world_body().T @ self.v

    def omega_body_dps(self) -> np.ndarray:
        """Body angular rates (roll, pitch, yaw rates, FRD), deg/s: yaw only (tilt rates are small)."""
        return np.array([0.0, 0.0, -math.degrees(self.yaw_rate)])

    def specific_force_body(self) -> np.ndarray:
        """What an accelerometer reads (m/s^2, body FRD): a - g; (0, 0, -9.81) at rest."""
        a = self.a_ctl if self.airborne and self.mode != "emergency" else np.zeros(3)
        f_world = a + np.array([0.0, 0.0, G])
        if self.mode == "emergency":
            f_world = np.zeros(3)
        return self.R_world_body().T @ f_world

    # ------------------------------------------------------------------ inputs
    def set_rc(self, lr: int, fb: int, ud: int, yaw: int, t_apply: float | None = None) -> None:
        """Queue ``rc lr fb ud yaw`` to take effect at ``t_apply`` (default: now + rc_link_delay_s)."""
        rc = tuple(int(max(-100, min(100, round(c)))) for c in (lr, fb, ud, yaw))
        t_apply = self.t + self.P.rc_link_delay_s if t_apply is None else float(t_apply)
        self._rc_queue.append((t_apply, rc))
        self.last_cmd_t = self.t

    def command(self, text: str) -> tuple[str | None, bool]:
        """Start an SDK command now. Returns ``(reply, blocking)``: ``reply`` is the immediate
        reply text (None for ``rc``, which gets none, and for blocking commands, whose reply
        appears in :attr:`replies` when they finish); ``blocking`` True when a primitive started.
        """
        parts = text.strip().split()
        if not parts:
            return ERR_UNKNOWN.format(text), False
        name, args = parts[0].lower(), parts[1:]
        self.last_cmd_t = self.t
        try:
            nums = [float(a) for a in args]
        except ValueError:
            return ERR_UNKNOWN.format(text), False
        if name == "rc":
            if len(nums) == 4:
                self.set_rc(*nums)
            return None, False
        if name == "emergency":
            if self.airborne:
                self.mode, self.prim = "emergency", None
                self.events.append((self.t, "emergency: motors off"))
            return None, False
        if name in ("command", "streamon", "streamoff", "keepalive", "motoron", "motoroff"):
            return "ok", False
        if self.busy and name not in ("stop",):
            return ERR_BUSY, False
        if name == "speed":
            if len(nums) != 1 or not 10 <= nums[0] <= 100:
                return ERR_OUT_OF_RANGE, False
            self.speed_setting_mps = nums[0] / 100.0
            return "ok", False
        if name == "takeoff":
            if self.airborne:
                return ERR_FLYING, False
            if self.battery_pct < self.P.takeoff_min_battery_pct:
                return ERR_LOW_BATTERY, False
            top = self.p.copy()
            top[2] = self.P.z_landed_m + self.P.takeoff_height_m
            self.z_takeoff = self.p[2]
            self.mode = "taking_off"
            self._start("takeoff", top, self.P.takeoff_speed_mps, self.P.a_max_z_mps2, self.P.takeoff_settle_s,
                        spool_s=self.P.takeoff_spool_s)
            return None, True
        if not self.airborne or self.mode == "emergency":
            return ERR_NOT_FLYING, False
        if name == "land":
            if self.mode == "landing":
                return ERR_BUSY, False
            self._start_land()
            return None, True
        if name == "stop":
            self.prim = None
            self._start("stop", self.p + self.v * np.abs(self.v) / (2 * self.P.a_max_xy_mps2), 0.0, 1.0, 0.5)
            return None, True
        if name in ("forward", "back", "left", "right", "up", "down"):
            if len(nums) != 1 or not 20 <= nums[0] <= 500:
                return ERR_OUT_OF_RANGE, False
            d = nums[0] / 100.0
            local = {"forward": (d, 0, 0), "back": (-d, 0, 0), "left": (0, d, 0), "right": (0, -d, 0),
                     "up": (0, 0, d), "down": (0, 0, -d)}[name]
            self._start_move(name, np.array(local, dtype=float), self.speed_setting_mps)
            return None, True
        if name == "go":
            if len(nums) != 4:
                return ERR_OUT_OF_RANGE, False
            x, y, z, s = nums
            if (max(abs(x), abs(y), abs(z)) > 500 or not 10 <= s <= 100
                    or (abs(x) <= 20 and abs(y) <= 20 and abs(z) <= 20)):
                return ERR_OUT_OF_RANGE, False
            self._start_move("go", np.array([x, y, z]) / 100.0, s / 100.0)
            return None, True
        if name in ("cw", "ccw"):
            if len(nums) != 1 or not 1 <= nums[0] <= 360:
                return ERR_OUT_OF_RANGE, False
            sign = -1.0 if name == "cw" else 1.0
            self.mode = "moving"
            self.prim = _Primitive(name, self.t, self.p.copy(), self.p.copy(), math.radians(self.P.rc_gain_yaw_dps),
                                   1.0, 0.3, yaw0=self.yaw, yaw1=self.yaw + sign * math.radians(nums[0]))
            return None, True
        return ERR_UNKNOWN.format(text), False

    def _start(self, name, p1, speed, acc, settle, spool_s=0.0):
        if name != "takeoff":
            self.mode = "moving"
        self.prim = _Primitive(name, self.t, self.p.copy(), np.asarray(p1, float), speed, acc, settle,
                               yaw0=self.yaw, yaw1=self.yaw, spool_s=spool_s,
                               phase="spool" if spool_s > 0 else "move")

    def _start_move(self, name, local, speed):
        d = float(np.linalg.norm(local))
        sigma = self.P.move_error_frac * d + self.P.move_error_m
        err = self._rng.normal(0.0, sigma, 3)
        err[np.abs(local) < 1e-9] *= 0.5  # axes the move does not drive still drift a little
        target = self.p + rot_z(self.yaw) @ local + err
        target[2] = max(target[2], self.P.z_landed_m + 0.1)
        self._start(name, target, speed, self.P.move_acc_mps2, self.P.move_settle_s)

    def _start_land(self):
        self.mode = "landing"
        drift = self._rng.normal(0.0, self.P.land_drift_sigma_m, 2)
        base = self.p_hold if self.p_hold is not None else self.p
        target = np.array([base[0] + drift[0], base[1] + drift[1], self.P.z_landed_m])
        self.prim = _Primitive("land", self.t, self.p.copy(), target, self.P.land_speed_mps, self.P.a_max_z_mps2,
                               self.P.motor_stop_s, yaw0=self.yaw, yaw1=self.yaw)

    # ------------------------------------------------------------------ integration
    def step_to(self, t_end: float) -> None:
        """Integrate up to time ``t_end`` (s) in steps of at most ``dt_s``."""
        while self.t < t_end - 1e-12:
            self._step(min(self.P.dt_s, t_end - self.t))

    def _apply_rc_queue(self):
        while self._rc_queue and self._rc_queue[0][0] <= self.t + 1e-12:
            _, rc = self._rc_queue.pop(0)
            self.rc = rc

    def _v_cmd_rc(self) -> tuple[np.ndarray, float]:
        P = self.P
        lr, fb, ud, yw = (0 if abs(c) < P.rc_deadband else c for c in self.rc)
        if lr == fb == ud == yw == 0:
            if self._zero_since is None:
                self._zero_since = self.t
            if self.t - self._zero_since >= P.hold_after_s:
                if self.p_hold is None:
                    self.p_hold = self.p.copy()
                return -P.k_hold_per_s * (self.p - self.p_hold), 0.0
            return np.zeros(3), 0.0
        self._zero_since, self.p_hold = None, None
        v_h = np.array([P.gain_xy_mps * fb / 100.0, -P.gain_xy_mps * lr / 100.0, P.rc_gain_z_mps * ud / 100.0])
        return rot_z(self.yaw) @ v_h, -math.radians(P.rc_gain_yaw_dps) * yw / 100.0

    def _v_cmd_prim(self, pr: _Primitive) -> tuple[np.ndarray, float, bool]:
        """Velocity and yaw-rate commands tracking the primitive's reference; True when finished."""
        P, t = self.P, self.t - pr.t0
        if pr.phase == "spool":
            if t >= pr.spool_s:
                pr.phase, pr.t0 = "move", self.t
            return np.zeros(3), 0.0, False
        if pr.name in ("cw", "ccw"):
            T = pr.t_yaw
            rate = (pr.yaw1 - pr.yaw0) / max(T, 1e-6)
            # the turn itself is kinematic (yaw is not used by the landing controllers)
            self.yaw = pr.yaw0 + rate * min(t, T)
            self.yaw_rate = rate if t < T else 0.0
            return -P.k_hold_per_s * (self.p - pr.p0), None, t >= T + pr.settle_s
        if pr.name == "land":
            if pr.t_end is None and t > 0.05 and self.p[2] <= P.z_landed_m + 1e-3:
                pr.t_end = self.t  # touchdown: the motors run down for motor_stop_s
            if pr.t_end is not None:
                return np.zeros(3), 0.0, self.t - pr.t_end >= pr.settle_s
            v_cmd = P.track_gain_per_s * (pr.p1 - self.p)
            v_cmd[2] = -P.land_speed_mps
            return v_cmd, 0.0, False
        s, sd, sdd = pr.s_of(t)
        u = (pr.p1 - pr.p0) / pr.length if pr.length > 1e-9 else np.zeros(3)
        p_ref, v_ref = pr.p0 + s * u, sd * u
        # feed-forward of the reference acceleration through the velocity loop's lag
        v_cmd = v_ref + P.tau_v_s * sdd * u + P.track_gain_per_s * (p_ref - self.p)
        return v_cmd, 0.0, t >= pr.t_move + pr.settle_s

    def _step(self, dt: float) -> None:
        P = self.P
        self._apply_rc_queue()
        if self.mode == "landed":
            self.v[:] = 0.0
            self.t += dt
            return
        # battery and the drone's own safety landings
        self.motor_time_s += dt
        self.battery_pct = max(0.0, self.battery_pct - 100.0 * dt / P.battery_flight_s)
        if self.mode in ("flying",) and self.prim is None:
            if self.t - self.last_cmd_t > P.auto_land_no_cmd_s:
                self.events.append((self.t, "auto_land: no command for %.0f s" % P.auto_land_no_cmd_s))
                self._start_land()
                self.prim.reply = ""  # nobody asked: no reply
            elif self.battery_pct <= P.auto_land_battery_pct:
                self.events.append((self.t, "auto_land: battery %.0f %%" % self.battery_pct))
                self._start_land()
                self.prim.reply = ""
        if self.mode == "emergency":
            self._free_fall(dt)
            return
        w = self.wind.velocity(self.t, self.p, self.v) if self.wind is not None else np.zeros(3)
        self.w_last = np.asarray(w, dtype=float)
        done = False
        if self.prim is not None and self.prim.name == "land" and self.prim.t_end is not None:
            self.v[:] = 0.0
            self.a_ctl = np.zeros(3)
            self.t += dt
            if self.t - self.prim.t_end >= self.prim.settle_s:
                self._finish_primitive()
            return
        if self.prim is not None:
            v_cmd, yaw_rate_cmd, done = self._v_cmd_prim(self.prim)
        else:
            v_cmd, yaw_rate_cmd = self._v_cmd_rc()
        # velocity loop with drag compensation and a disturbance observer
        a = (v_cmd - self.v) / P.tau_v_s + self.v / P.tau_drag_s - self.d_hat
        axy = float(np.hypot(a[0], a[1]))
        if axy > P.a_max_xy_mps2:
            a[:2] *= P.a_max_xy_mps2 / axy
        a[2] = float(np.clip(a[2], -P.a_max_z_mps2, P.a_max_z_mps2))
        self.a_ctl = a
        # Gauss-Markov hover drift (horizontal)
        k = math.exp(-dt / P.drift_tau_s)
        self.drift[:2] = k * self.drift[:2] + P.drift_sigma_mps2 * math.sqrt(1 - k * k) * self._rng_drift.normal(0, 1, 2)
        dist = (self.w_last - 0.0) / P.tau_drag_s + self.drift
        acc = a - self.v / P.tau_drag_s + dist
        self.d_hat += (dist - self.d_hat) * (dt / P.tau_i_s)
        self.v = self.v + acc * dt
        vxy = float(np.hypot(self.v[0], self.v[1]))
        if vxy > P.v_max_xy_mps:
            self.v[:2] *= P.v_max_xy_mps / vxy
        self.v[2] = float(np.clip(self.v[2], -P.v_max_z_mps, P.v_max_z_mps))
        self.p = self.p + self.v * dt
        if self.p[2] < P.z_landed_m:
            self.p[2] = P.z_landed_m
            self.v[2] = max(self.v[2], 0.0)
        # yaw (None: set kinematically by a turn primitive)
        if yaw_rate_cmd is not None:
            dyr = (yaw_rate_cmd - self.yaw_rate) / P.tau_yaw_s
            lim = math.radians(P.yaw_acc_max_dps2)
            self.yaw_rate += float(np.clip(dyr, -lim, lim)) * dt
            self.yaw += self.yaw_rate * dt
        # tilt from the thrust direction (heading frame)
        a_h = rot_z(-self.yaw) @ a
        den = G + a_h[2]
        pitch_t, roll_t = -math.atan2(a_h[0], den), math.atan2(-a_h[1], den)
        ka = min(1.0, dt / P.tau_att_s)
        self.pitch += (pitch_t - self.pitch) * ka
        self.roll += (roll_t - self.roll) * ka
        self.t += dt
        if done:
            self._finish_primitive()

    def _finish_primitive(self):
        pr, self.prim = self.prim, None
        if pr.name == "land":
            self.mode = "landed"
            self.v[:] = 0.0
            self.a_ctl[:] = 0.0
            self.roll = self.pitch = 0.0
            self.yaw_rate = 0.0
            self.d_hat[:] = 0.0
        else:
            self.mode = "flying"
            self.rc = (0, 0, 0, 0)
            self._rc_queue.clear()
            self._zero_since = self.t - self.P.hold_after_s
            self.p_hold = pr.p1.copy() if pr.name not in ("cw", "ccw", "stop") else self.p.copy()
        if pr.reply:
            self.replies.append((self.t + self.P.reply_latency_s, pr.reply))

    def _free_fall(self, dt):
        P = self.P
        self.a_ctl = np.zeros(3)
        acc = np.array([0.0, 0.0, -G]) + (self.w_last - self.v) / P.tau_drag_s
        self.v = self.v + acc * dt
        self.p = self.p + self.v * dt
        self.t += dt
        if self.p[2] <= P.z_landed_m:
            if -self.v[2] > P.crash_speed_mps:
                self.crashed = True
                self.events.append((self.t, "crash: touchdown at %.1f m/s" % -self.v[2]))
            self.p[2] = P.z_landed_m
            self.v[:] = 0.0
            self.mode = "landed"
            self.roll = self.pitch = 0.0

    def pop_reply(self, t_now: float | None = None) -> str | None:
        """The reply of a finished blocking command once it is due (``t_ready <= t_now``)."""
        t_now = self.t if t_now is None else t_now
        if self.replies and self.replies[0][0] <= t_now + 1e-12:
            return self.replies.pop(0)[1]
        return None


# ----------------------------------------------------------------------------- identification
def fit_rc_response(t_s, rc, v_mps) -> tuple[float, float]:
    """Fit the first-order rc response ``tau dv/dt = K rc/100 - v`` to a logged rc-step session.

    ``t_s`` (N,) sample times, ``rc`` (N,) the channel's value in force at each sample, ``v_mps``
    (N,) the measured speed along that channel (e.g. ``vgx`` / 10 from the state). Only samples
    inside runs of a constant NON-zero rc are used (with every channel at 0 the drone's position
    hold, not the rc response, acts); each run is simulated from its measured initial speed.
    Returns ``(K_mps, tau_s)`` by least squares (scipy.optimize.least_squares).
    """
    from scipy.optimize import least_squares

    t = np.asarray(t_s, float)
    u = np.asarray(rc, float) / 100.0
    v = np.asarray(v_mps, float)
    runs, start = [], 0
    for i in range(1, len(t) + 1):
        if i == len(t) or u[i] != u[start]:
            if u[start] != 0.0 and i - start >= 3:
                runs.append((start, i))
            start = i

    def residuals(x):
        K, tau = x
        out = []
        for a, b in runs:
            sim = v[a]
            for i in range(a + 1, b):
                dt = t[i] - t[i - 1]
                sim = K * u[a] + (sim - K * u[a]) * math.exp(-dt / tau)
                out.append(sim - v[i])
        return np.asarray(out)

    if not runs:
        raise ValueError("fit_rc_response: no run of >= 3 samples at a constant non-zero rc")
    res = least_squares(residuals, x0=[1.0, 0.5], bounds=([1e-3, 1e-3], [20.0, 20.0]))
    return float(res.x[0]), float(res.x[1])


def paper_x_rc(x_mm: float) -> int:
    """The authors' forward law on the proportional term alone: 30 when u >= 350, else int(0.07 u),
    with u = Kp x = 0.1 x_mm; 0 below 1100 mm (their stop)."""
    if x_mm < 1100:
        return 0
    u = 0.1 * x_mm
    return 30 if u >= 350 else int(0.07 * u)


def step1_time_s(gain_mps: float, start_m: float, top_view_far_m: float = 1.27,
                 forward_near_m: float = 2.43, tau_s: float = 0.5, dt: float = 0.01) -> float:
    """Time (s) for the authors' x law to carry the drone from ``start_m`` (ground distance to the
    marker, m) to the far edge of the top view, with the rc frozen through the blind spot (their
    rule) and the first-order velocity response. ``forward_near_m``: where the forward view ends."""
    x, v, t = start_m, 0.0, 0.0
    rc = paper_x_rc(1000 * x)
    while x > top_view_far_m and t < 300:
        if x >= forward_near_m:
            rc = paper_x_rc(1000 * x)
        v += (gain_mps * rc / 100.0 - v) * dt / tau_s
        x -= v * dt
        t += dt
    return t


def infer_rc_gain_xy(step1_mean_s: float = 16.42, starts_m=(3.0, 3.25, 3.5, 3.75, 4.0), **kw) -> float:
    """The slow-mode rc gain (m/s at rc 100) for which the authors' x law needs ``step1_mean_s``
    on average from the given capture distances (bisection on :func:`step1_time_s`). Table 2's
    Step 1 mean is 16.42 s. Capture distances (assumption): the pilot flew toward the marker until
    it was captured, i.e. near the far end of the paper's Table 1 detection range (OpenCV + CRA
    above 40 fps up to 3.8 m, 17 fps at 4.0 m): 3.0-4.0 m. Lateral corrections (which stop the
    forward motion) are left out, so the true gain is if anything higher."""
    lo, hi = 0.05, 8.0
    f = lambda g: float(np.mean([step1_time_s(g, s, **kw) for s in starts_m])) - step1_mean_s  # noqa: E731
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if f(mid) > 0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)
