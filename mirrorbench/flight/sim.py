"""``SimTello``: a simulated Tello implementing :class:`mirrorbench.flight.drone.Drone` in
lock-step simulated time, with the camera in the loop.

There is no wall clock: :meth:`SimTello.now` is simulated time, so a slow render makes a run
slower, never different. One call of :meth:`SimTello.next_frame` is one control tick
(``1 / control_hz``):

1. the dynamics (:class:`~mirrorbench.flight.dynamics.TelloDynamics`, with wind) are integrated
   to the tick time ``t_k``; the 10 Hz state is sampled on the way (IMU attitude in integer
   degrees with the noise and yaw drift of :class:`mirrorbench.calib.imu.TelloImuModel`);
2. a frame is captured at ``t_k`` from the TRUE pose (:class:`~mirrorbench.flight.camera.CameraLoop`)
   and queued with delivery time ``t_k + latency_s + U(0, latency_jitter_s)`` (a FIFO: frames
   never overtake each other);
3. the newest frame delivered by ``t_k`` is returned (None if no new one arrived).

``rc`` sent after processing a tick takes effect ``processing_s + rc_link_delay_s`` later. Blocking
SDK commands (takeoff, land, moves, go) advance the clock until their reply, capturing frames at
``blocking_frame_hz`` meanwhile (the stream keeps running on a real Tello).

Frames: world x forward, y left, z up; the marker frame of the scene (x right, y to the printed
top, z out of the face). :meth:`truth` gives the true state for the log (simulation only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mirrorbench.calib.imu import R_to_euler, TelloImuModel
from mirrorbench.flight.drone import Frame, Reply, TelloState, clamp_rc, default_timeout_s
from mirrorbench.flight.dynamics import G, TelloDynamics, TelloDynamicsParams
from mirrorbench.transforms import inv_T, rot_z

#: Where a hidden (occluded) marker is moved: far below the floor, out of every view.
_HIDDEN = np.array([0.0, 0.0, -1000.0])


@dataclass(frozen=True)
class FaultPlan:
    """Faults injected into a simulated flight. Windows are ``(start_s, duration_s)`` in
    simulated time; command faults hit the FIRST command with that name (e.g. ``"forward"``).

    - ``drop_reply``: the command runs, its reply is lost (the caller times out).
    - ``error_reply``: ``{name: text}``: the command is refused with this reply text.
    - ``freeze_video``: the same image keeps arriving (new indices). ``stop_video``: no frames.
    - ``stop_state``: no state samples arrive. ``hide_marker``: the marker is occluded.
    """

    drop_reply: tuple = ()
    error_reply: dict = field(default_factory=dict)
    freeze_video: tuple | None = None
    stop_video: tuple | None = None
    stop_state: tuple | None = None
    hide_marker: tuple | None = None


def _in(window, t: float) -> bool:
    return window is not None and window[0] <= t < window[0] + window[1]


class SimTello:
    """A simulated Tello (see the module docstring).

    Parameters
    ----------
    scene : Scene (full resolution; the camera loop scales it).
    T_world_body0 : (4, 4) start pose (body FRD -> world); only its position and heading are used.
    dynamics : TelloDynamicsParams. ``wind`` : WindModel or None.
    camera_cfg : CameraLoopConfig. ``seed`` : seeds everything random (dynamics, wind is seeded by
        its own model, camera noise, latency, IMU noise).
    airborne : start hovering (default) or landed on the floor below the start pose.
    faults : FaultPlan. ``renderer`` : a Renderer to reuse (Monte Carlo).
    imu : TelloImuModel (attitude noise, yaw drift, integer degrees).
    """

    def __init__(self, scene, T_world_body0, dynamics: TelloDynamicsParams | None = None, wind=None,
                 camera_cfg=None, seed: int = 0, airborne: bool = True, faults: FaultPlan | None = None,
                 renderer=None, imu: TelloImuModel | None = None):
        from mirrorbench.flight.camera import CameraLoop, CameraLoopConfig

        self.cfg = camera_cfg or CameraLoopConfig()
        self.seed = int(seed)
        self.faults = faults or FaultPlan()
        self.imu = imu or TelloImuModel()
        T0 = np.asarray(T_world_body0, dtype=float)
        yaw0 = math.atan2(T0[1, 0], T0[0, 0])
        self.dyn = TelloDynamics(dynamics or TelloDynamicsParams(), p0=T0[:3, 3], yaw0_rad=yaw0,
                                 airborne=airborne, wind=wind, seed=self.seed)
        self.wind = wind
        self.camera_loop = CameraLoop(scene, self.cfg, seed=self.seed, renderer=renderer)
        self.camera = self.camera_loop.camera
        self.scene = self.camera_loop.scene
        self.T_world_marker = self.scene.T_world_marker()
        self.R_world_nav = rot_z(yaw0) @ np.diag([1.0, -1.0, -1.0])
        self._rng_lat = np.random.default_rng([self.seed, 0x1A])
        self._rng_imu = np.random.default_rng([self.seed, 0x1B])
        self._fifo: list[tuple[float, Frame]] = []
        self._last_delivery = -math.inf
        self._last_returned = -1
        self._frame_index = 0
        self._last_image = None
        self._state: TelloState | None = None
        self._next_state_t = 0.0
        self.streaming = False
        self.connected = False
        self._fault_used: set = set()
        self.render_s = 0.0
        self.frames_captured = 0
        self.log: list[tuple[float, str]] = []  # (t, text): commands and replies, for the flight log
        self.trace: list = []  # (t, truth, state) sampled while a blocking command runs

    # ------------------------------------------------------------------ Drone protocol
    def connect(self) -> Reply:
        self.connected = True
        return self.command("command")

    def now(self) -> float:
        return self.dyn.t

    def next_frame(self, timeout_s: float = 1.0) -> Frame | None:
        """Advance one control tick; the newest frame delivered in it, or None."""
        t_next = self.dyn.t + 1.0 / self.cfg.control_hz
        self._advance(t_next)
        self._capture()
        return self._deliver()

    def state(self) -> TelloState | None:
        return None if self._state is None else self._state.with_age(self.dyn.t)

    def rc(self, lr: int, fb: int, ud: int, yaw: int) -> None:
        rc = tuple(clamp_rc(c) for c in (lr, fb, ud, yaw))
        self.dyn.set_rc(*rc, t_apply=self.dyn.t + self.cfg.processing_s + self.dyn.P.rc_link_delay_s)

    def command(self, text: str, timeout_s: float | None = None) -> Reply:
        text = text.strip()
        name = text.split()[0].lower() if text else ""
        timeout = default_timeout_s(text, self.dyn.speed_setting_mps) if timeout_s is None else float(timeout_s)
        t0 = self.dyn.t
        self.log.append((t0, "cmd " + text))
        if name.endswith("?"):
            self._advance(t0 + self.dyn.P.reply_latency_s)
            return self._reply(text, self._query(name), t0, is_value=True)
        if name in self.faults.error_reply and ("err", name) not in self._fault_used:
            self._fault_used.add(("err", name))
            self.dyn.last_cmd_t = self.dyn.t
            self._advance(t0 + self.dyn.P.reply_latency_s)
            return self._reply(text, str(self.faults.error_reply[name]), t0)
        drop = name in self.faults.drop_reply and ("drop", name) not in self._fault_used
        if drop:
            self._fault_used.add(("drop", name))
        if name == "streamon":
            self.streaming = True
        elif name == "streamoff":
            self.streaming = False
        reply, blocking = self.dyn.command(text)
        if not blocking:
            if reply is None:  # rc / emergency: no reply
                return Reply(text, "", 0.0, timed_out=False)
            if drop:
                self._advance(t0 + timeout)
                return self._timed_out(text, t0)
            self._advance(t0 + self.dyn.P.reply_latency_s)
            return self._reply(text, reply, t0)
        # blocking: run the primitive, keep the stream alive
        period = 1.0 / self.cfg.blocking_frame_hz
        deadline, next_capture = t0 + timeout, t0 + period
        while True:
            if self.dyn.replies:
                due = self.dyn.replies[0][0]
                if drop:
                    self.dyn.pop_reply(math.inf)
                elif due <= self.dyn.t + 1e-9:
                    return self._reply(text, self.dyn.pop_reply(math.inf), t0)
            if self.dyn.t >= deadline - 1e-9:
                return self._timed_out(text, t0)
            step_end = min(deadline, next_capture)
            if self.dyn.replies and not drop:
                step_end = min(step_end, self.dyn.replies[0][0])
            self._advance(step_end)
            if self.dyn.t >= next_capture - 1e-9:
                self._capture()
                self._deliver()  # frames arriving meanwhile are not consumed by the strategy
                self.trace.append((self.dyn.t, self.truth(), self.state()))
                next_capture += period

    def pop_trace(self) -> list:
        """(t, truth, state) samples taken while the last blocking commands ran (then cleared)."""
        out, self.trace = self.trace, []
        return out

    def close(self) -> None:
        self.camera_loop.close()

    # ------------------------------------------------------------------ internals
    def _reply(self, command: str, text: str, t0: float, is_value: bool = False) -> Reply:
        self.log.append((self.dyn.t, "reply " + text))
        return Reply(command, text, self.dyn.t - t0, timed_out=False, is_value=is_value)

    def _timed_out(self, command: str, t0: float) -> Reply:
        self.log.append((self.dyn.t, "timeout " + command))
        return Reply(command, "", self.dyn.t - t0, timed_out=True)

    def _advance(self, t_end: float) -> None:
        """Integrate to ``t_end``, sampling the 10 Hz state on the way."""
        period = 1.0 / self.imu.rate_hz
        while self.dyn.t < t_end - 1e-12:
            if self._next_state_t <= self.dyn.t + 1e-12:
                self._sample_state()
                self._next_state_t += period
            self.dyn.step_to(min(t_end, self._next_state_t))
        if self._next_state_t <= self.dyn.t + 1e-12:
            self._sample_state()
            self._next_state_t += period

    def _sample_state(self) -> None:
        t = self.dyn.t
        if _in(self.faults.stop_state, t):
            return
        d, m = self.dyn, self.imu
        R_nav_body = self.R_world_nav.T @ d.R_world_body()
        e = np.array(R_to_euler(R_nav_body)) + np.asarray(m.bias_deg, float)
        e[2] += m.yaw_drift_deg_per_min * t / 60.0
        e += self._rng_imu.normal(0.0, m.noise_deg, 3)
        if m.quantum_deg > 0:
            e = np.round(e / m.quantum_deg) * m.quantum_deg
        e[2] = (e[2] + 180.0) % 360.0 - 180.0
        v_nav = self.R_world_nav.T @ d.v
        ag = d.specific_force_body() / G * 1000.0
        z = float(d.p[2])
        fields = {"pitch": int(e[1]), "roll": int(e[0]), "yaw": int(e[2]),
                  "vgx": int(round(10 * v_nav[0])), "vgy": int(round(10 * v_nav[1])), "vgz": int(round(10 * v_nav[2])),
                  "templ": 60, "temph": 63, "tof": int(round(100 * z)), "h": int(round(100 * (z - d.P.z_landed_m))),
                  "bat": int(math.floor(d.battery_pct)), "baro": round(100.0 + z, 2), "time": int(d.motor_time_s),
                  "agx": round(float(ag[0]), 2), "agy": round(float(ag[1]), 2), "agz": round(float(ag[2]), 2),
                  "mid": -1, "x": -100, "y": -100, "z": -100}
        self._state = TelloState.from_fields(fields, received_at_s=t + d.P.reply_latency_s)

    def _capture(self) -> None:
        import time

        t = self.dyn.t
        if not self.streaming or _in(self.faults.stop_video, t):
            return
        idx = self._frame_index
        self._frame_index += 1
        if _in(self.faults.freeze_video, t) and self._last_image is not None:
            img = self._last_image
        else:
            T_wm = self.T_world_marker
            if _in(self.faults.hide_marker, t):
                T_wm = T_wm.copy()
                T_wm[:3, 3] = _HIDDEN
            t0 = time.perf_counter()
            img = self.camera_loop.capture(self.dyn.T_world_body(), idx, v_body_mps=self.dyn.v_body(),
                                           rates_dps=self.dyn.omega_body_dps(), T_world_marker=T_wm)
            self.render_s += time.perf_counter() - t0
            self._last_image = img
        self.frames_captured += 1
        lat = self.cfg.latency_s + self._rng_lat.uniform(0.0, self.cfg.latency_jitter_s)
        t_deliver = max(t + lat, self._last_delivery)
        self._last_delivery = t_deliver
        self._fifo.append((t_deliver, Frame(image=img, index=idx, t_received_s=t_deliver, camera=self.camera,
                                            t_capture_s=t)))

    def _deliver(self) -> Frame | None:
        newest = None
        while self._fifo and self._fifo[0][0] <= self.dyn.t + 1e-9:
            newest = self._fifo.pop(0)[1]
        if newest is None or newest.index <= self._last_returned:
            return None
        self._last_returned = newest.index
        return newest

    def _query(self, name: str) -> str:
        s = self._state or TelloState()
        return {"battery?": f"{s.bat}", "height?": f"{int(round(s.h / 10))}dm", "tof?": f"{s.tof * 10}mm",
                "speed?": f"{100 * self.dyn.speed_setting_mps:.1f}", "time?": f"{s.time}s",
                "attitude?": f"pitch:{s.pitch};roll:{s.roll};yaw:{s.yaw};", "baro?": f"{s.baro:.2f}",
                "temp?": f"{s.templ}~{s.temph}C", "acceleration?": f"agx:{s.agx:.2f};agy:{s.agy:.2f};agz:{s.agz:.2f};",
                "wifi?": "90", "sdk?": "30", "sn?": "MBSIM0000000001"}.get(name, f"unknown command: {name}")

    # ------------------------------------------------------------------ truth (simulation only)
    def truth(self) -> dict:
        """The true state now: ``T_world_body``, the body in the marker frame (``p_marker_m``: x
        right, y to the printed top, z up from the floor for a flat marker), world velocity,
        attitude (deg, Tello convention), wind, mode, battery, crashed."""
        d = self.dyn
        T_wb = d.T_world_body()
        p_m = (inv_T(self.T_world_marker) @ np.append(d.p, 1.0))[:3]
        return {"T_world_body": T_wb, "p_marker_m": p_m, "v_world_mps": d.v.copy(),
                "roll_deg": math.degrees(d.roll), "pitch_deg": math.degrees(d.pitch),
                "yaw_deg": math.degrees(d.yaw), "wind_mps": np.asarray(d.w_last, float).copy(), "mode": d.mode,
                "battery_pct": d.battery_pct, "crashed": d.crashed}
