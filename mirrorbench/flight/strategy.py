"""The landing strategy as an explicit state machine with failsafes, flying any
:class:`~mirrorbench.flight.drone.Drone` with any controller of :mod:`.controllers`.

States (the ``phase`` column of the flight log), after PX4's precision landing (Start /
HorizontalApproach / DescendAboveTarget / FinalApproach / Search / Fallback) with the paper's four
phases (takeoff, approach, descent, landing) inside:

``preflight`` -> ``takeoff`` (only when on the ground) -> ``acquire`` (hover until the marker is
seen: the autonomy clock t0 starts when it leaves, the paper's "autonomous landing command") ->
``approach_forward`` -> ``blind_transit`` (the marker between the views: keep the last estimate /
command, with a timeout) -> ``approach_top`` -> ``descend`` -> ``settle`` -> ``displace`` (one
blind SDK displacement) -> ``pause`` -> ``land`` -> ``landed``; and ``hold`` -> ``search`` ->
``fallback_land`` when the marker is lost, ``emergency_land`` for a failsafe, ``killed`` after
``emergency`` (the kill key, a second Ctrl-C), ``aborted`` when it never flew.

Failsafes, checked every tick in the airborne states before the state's own action:

============================  ===================================================  =================
trigger                       action                                               reason
============================  ===================================================  =================
no new video frame            hover after ``video_freeze_hold_s``, land after      ``video_frozen``
                              ``video_freeze_land_s``
state older than ...          hover after ``state_stale_hold_s``, land after ...   ``state_lost``
battery                       land at ``land_battery_pct``                         ``low_battery``
geofence                      land beyond ``geofence_radius_m`` (odometry) or      ``geofence``
                              above ``max_height_m``
flight time                   land after ``max_flight_s`` from t0                  ``timeout``
SIGINT / SIGTERM / SIGHUP     land (a second SIGINT: ``emergency``)                ``interrupted``
the kill key                  ``emergency`` (motors off)                           ``killed``
``error No valid imu``        land (the Tello lost its state estimate)             ``no_valid_imu``
takeoff reply lost            land (a timeout says nothing about what was done)    ``reply_lost:takeoff``
any exception, NaN rc         land (traceback in the events)                       ``exception:<T>``
============================  ===================================================  =================

Commands never hold the loop: on a link that sends without waiting (our SDK client) takeoff, the
final displacement and land are polled once per tick while the failsafes keep running, and no rc
goes out while a reply is awaited or the drone lands; on the lock-step simulation a command's
reply is there at once and the flight is the same as with blocking commands. Landing, its retry
timer and the kill switch are in :mod:`mirrorbench.flight.failsafe` (on a real link its watcher
thread puts ``land`` / ``emergency`` on the wire at once, whatever the loop is doing).

``LandingStrategy.run()`` never raises: it always tries to end on the ground and returns a
:class:`FlightResult`. Every timeout is a field of :class:`StrategyParams` with its source.
"""

from __future__ import annotations

import math
import threading
import traceback
from dataclasses import dataclass, field

import numpy as np

from mirrorbench.config.schema import spec
from mirrorbench.flight.controllers import ZERO, ControlContext
from mirrorbench.flight.drone import clamp_rc
from mirrorbench.flight.failsafe import KILL_SETTLE_S, CommandChannel, Lander, Supervisor, no_valid_imu

TERMINAL = ("landed", "aborted")
#: The states that land: no rc goes out in them (except the rc descent after failed lands).
LANDING = ("land", "emergency_land", "fallback_land")
#: What a state's handler returns to send no rc this tick (a reply is awaited, or it lands).
NO_RC = ("no-rc",)
AIRBORNE = ("acquire", "approach_forward", "blind_transit", "approach_top", "descend", "settle", "displace",
            "pause", "hold", "search", "takeoff")
VISION = ("acquire", "approach_forward", "blind_transit", "approach_top", "descend", "settle", "hold", "search")


@dataclass(frozen=True)
class StrategyParams:
    """``[strategy]``: the state machine's thresholds and timeouts, each with its source.
    ``land_retry_s``: a land refused, timed out or not descending is re-sent this often."""

    approach_height_m: float = spec(1.5, lo=0.3, hi=5.0, doc="climb to this after a takeoff: the paper's rig height")
    takeoff_min_battery_pct: float = spec(30.0, lo=0.0, hi=100.0, doc="refuse takeoff below (assumption; conservative)")
    land_battery_pct: float = spec(15.0, lo=0.0, hi=100.0, doc="land when the battery reaches this (assumption)")
    first_state_s: float = spec(1.0, lo=0.1, hi=30.0, doc="djitellopy connect() waits 1 s for the state")
    first_frame_s: float = spec(10.0, lo=0.5, hi=60.0, doc="streamon -> first frame (assumption)")
    takeoff_timeout_s: float = spec(20.0, lo=1.0, hi=120.0, doc="djitellopy TAKEOFF_TIMEOUT 20 s")
    land_timeout_s: float = spec(20.0, lo=1.0, hi=120.0, doc="as takeoff")
    acquire_hits: int = spec(2, lo=1, hi=30, doc="detections needed in the last acquire_window frames")
    acquire_window: int = spec(5, lo=1, hi=60)
    acquire_timeout_s: float = spec(20.0, lo=1.0, hi=600.0, doc="no marker: land where it is (assumption)")
    target_timeout_s: float = spec(2.0, lo=0.1, hi=60.0, doc="ArduPilot LANDING_TARGET_TIMEOUT_MS (2 s)")
    hold_s: float = spec(2.0, lo=0.0, hi=60.0, doc="hover after a loss before searching (assumption)")
    max_searches: int = spec(2, lo=0, hi=10, doc="PX4 PLD_MAX_SRCH = 3, reduced for the Tello's battery")
    search_timeout_s: float = spec(10.0, lo=1.0, hi=120.0, doc="PX4 PLD_SRCH_TOUT")
    search_climb_m: float = spec(0.3, lo=0.0, hi=2.0, doc="regain the views: climb (assumption)")
    search_backoff_m: float = spec(0.3, lo=0.0, hi=3.0, doc="and back off (assumption)")
    search_rc: int = spec(20, lo=5, hi=100)
    final_blind_alt_m: float = spec(0.0, lo=0.0, hi=3.0,
                                    doc="below this a lost marker is expected: settle on the last estimate "
                                        "(PX4 PLD_FAPPR_ALT, ArduPilot PLND_ALT_MIN analogue). 0: from the "
                                        "rig, the lowest height at which the whole outer marker fits in the "
                                        "top view when half its side off the footprint's centre")
    blind_margin_m: float = spec(0.4, lo=0.0, hi=3.0,
                                 doc="a forward-view loss while the marker's near edge was within this of the "
                                     "forward view's near edge (and the drone flying forward) is the blind spot, "
                                     "not a loss")
    blind_timeout_factor: float = spec(2.0, lo=1.0, hi=10.0,
                                       doc="x the expected transit time at the commanded speed (covers a true rc "
                                           "gain down to half the nominal one)")
    blind_timeout_min_s: float = spec(3.0, lo=0.1, hi=60.0)
    blind_timeout_max_s: float = spec(20.0, lo=0.1, hi=120.0)
    video_freeze_hold_s: float = spec(0.5, lo=0.05, hi=30.0, doc="no new frame: hover (assumption)")
    video_freeze_land_s: float = spec(3.0, lo=0.1, hi=60.0, doc="no new frame: land (assumption)")
    state_stale_hold_s: float = spec(1.0, lo=0.05, hi=30.0, doc="state 10 Hz: 10 missed samples -> hover")
    state_stale_land_s: float = spec(3.0, lo=0.1, hi=60.0, doc="-> land")
    geofence_radius_m: float = spec(6.0, lo=0.5, hi=1000.0, doc="horizontal, from the start (odometry)")
    max_height_m: float = spec(3.0, lo=0.5, hi=100.0, doc="state h")
    max_flight_s: float = spec(120.0, lo=5.0, hi=3600.0, doc="from t0 (assumption: 4x the paper's 33.5 s)")
    land_retries: int = spec(3, lo=0, hi=20)
    land_retry_s: float = spec(1.0, lo=0.1, hi=10.0)
    landed_h_cm: int = spec(10, lo=0, hi=100, doc="h at or below this counts as on the ground")
    rc_slew_per_s: float = spec(400.0, lo=1.0, hi=1e5, doc="rc change limit per second")
    displace_fallback_mps: float = spec(0.2, lo=0.05, hi=2.0, doc="rc dead reckoning after a refused move")
    tick_timeout_s: float = spec(0.1, lo=0.01, hi=10.0,
                                 doc="next_frame timeout on a real link: the longest tick when no frame comes "
                                     "(the simulation's 10 Hz control)")


@dataclass
class FlightResult:
    """What a flight ended with: ``landed`` (on the ground at the end), ``end_reason`` ('nominal' or
    the failsafe / abort reason), ``failsafes`` [(t_s, reason)], ``events`` [(t_sim_s, text)], the
    autonomy start ``t0_sim_s``, step times (Table 2), phase times."""

    landed: bool = False
    aborted: bool = False
    end_reason: str = ""
    failsafes: list = field(default_factory=list)
    events: list = field(default_factory=list)
    t0_sim_s: float | None = None
    t_end_sim_s: float | None = None
    marks: dict = field(default_factory=dict)
    phase_times_s: dict = field(default_factory=dict)
    interrupted: bool = False
    traceback: str = ""

    @property
    def steps_s(self) -> dict:
        """Table 2's steps from the event marks (NaN when a mark is missing): step1 t0 -> first
        top-view estimate; step2 -> settle start; step3 -> land sent; step4 -> touchdown."""
        m = self.marks
        keys = ("t0", "top_view", "settle", "land_sent", "touchdown")
        out = {}
        for k in range(4):
            a, b = m.get(keys[k]), m.get(keys[k + 1])
            out[f"step{k + 1}_s"] = (b - a) if a is not None and b is not None else math.nan
        return out

    @property
    def duration_s(self) -> float:
        a, b = self.marks.get("t0"), self.marks.get("touchdown")
        return (b - a) if a is not None and b is not None else math.nan

    @property
    def exit_code(self) -> int:
        """0 nominal landing, 3 landed through a failsafe, 4 aborted before flying, 130 interrupted."""
        if self.interrupted:
            return 130
        if self.aborted:
            return 4
        return 0 if (self.landed and self.end_reason == "nominal") else 3


class LandingStrategy:
    """Fly one autonomous landing.

    Parameters
    ----------
    drone : Drone. ``perception`` : object with ``estimate(frame, state)`` and ``reset()``
        (:class:`~mirrorbench.flight.perception.Perception`). ``controller`` : a controller.
    params : StrategyParams. ``log`` : FlightLog (or None).
    footprints : :class:`~mirrorbench.flight.controllers.ViewFootprints` of the rig (blind-spot
        transit detection and timeout); None: every loss counts as a loss.
    final_blind_alt_m : the rig's final blind altitude when ``params.final_blind_alt_m`` is 0
        (:func:`mirrorbench.flight.controllers.final_height_m` with a margin of half the marker side).
    marker_side_m : the outer marker's side (for the blind-spot test).
    truth : callable returning the simulator's truth dict (logged; simulation only), or None.
    gain_xy_mps : the rc gain assumed for timeouts (search, fallback displacement).
    kill_keys, key_fd : the kill key(s) (bytes) and the file descriptor key presses are read from
        (:func:`mirrorbench.flight.failsafe.key_input`); none: no kill key (signals still work).
    """
    airborne_states, vision_states = AIRBORNE, VISION  # the failsafes' / perception's states (subclasses add theirs)

    def __init__(self, drone, perception, controller, params: StrategyParams | None = None, log=None,
                 footprints=None, truth=None, gain_xy_mps: float = 1.0, gain_z_mps: float = 1.0,
                 final_blind_alt_m: float = 0.5, marker_side_m: float = 0.25, kill_keys: bytes = b"",
                 key_fd: int | None = None):
        self.drone, self.perception, self.controller = drone, perception, controller
        self.P = params or StrategyParams()
        self.log = log
        self.footprints = footprints
        self.truth = truth
        self.K_xy, self.K_z = float(gain_xy_mps), float(gain_z_mps)
        self.final_blind_alt_m = self.P.final_blind_alt_m or float(final_blind_alt_m)
        self.marker_half_m = 0.5 * float(marker_side_m)
        self.result = FlightResult()
        self.phase = "preflight"
        self.prev_phase = None
        self.phase_t0 = 0.0
        self.rc_sent = ZERO
        self.last_est = None
        self.last_est_t = -math.inf
        self.last_frame_t = None
        self.last_frame_index = -1
        self._last_sig = None
        self.hits: list = []
        self.searches = 0
        self.odom = np.zeros(2)
        self._odom_t = None
        self._timer = 0.0
        self._pending: list = []
        self._ev_lock = threading.Lock()
        self._displace_rc = None
        self._disp = None        # (Displacement, commands still to send) in 'displace'
        self._inflight = None    # the PendingReply of the state's command (takeoff, a move)
        self._exceptions = 0
        self.airborne = False
        self._trace_rows: list = []
        self.chan = CommandChannel(drone)
        self.lander = Lander(self.chan, drone, self.P, on_reply=self._note_reply, on_event=self._event)
        self.supervisor = Supervisor(self.chan, self.lander, kill_keys=kill_keys, key_fd=key_fd, on_event=self._event)

    # ================================================================== public
    def run(self) -> FlightResult:
        """Fly until landed or aborted; never raises (see the module docstring)."""
        restore = self.supervisor.install()
        try:
            try:
                self._preflight()
            except BaseException as e:  # noqa: BLE001 - Ctrl-C or any error: land
                self._on_exception(e)
            while self.phase not in TERMINAL:
                try:
                    self._tick()
                except BaseException as e:  # noqa: BLE001
                    self._on_exception(e)
        finally:
            self.supervisor.active = False
            restore()
        self._finish()
        return self.result

    def _on_exception(self, e: BaseException) -> None:
        """Any exception (or a KeyboardInterrupt raised inside a call): land now, in ticks."""
        interrupted = isinstance(e, KeyboardInterrupt)
        reason = "interrupted" if interrupted else f"exception:{type(e).__name__}"
        self.result.interrupted |= interrupted
        self.result.traceback += traceback.format_exc()
        self._event(f"{reason}: {e}")
        self._exceptions += 1
        if self.phase in TERMINAL or self.phase == "killed":  # killed: the motors are off already
            return
        if not self.result.end_reason:
            self.result.end_reason = reason
        if not self.airborne:
            self._abort(reason)
            return
        if self._exceptions > self.P.land_retries + 1:  # even landing keeps failing: give up
            self._event(f"land after {reason} failed {self._exceptions} times: giving up")
            self._set_phase("aborted", reason)
            return
        try:
            if self.phase not in LANDING:
                self.result.failsafes.append((self.now() - (self.result.t0_sim_s or 0.0), reason))
                self.drone.rc(0, 0, 0, 0)
                self.rc_sent = ZERO
                self._set_phase("emergency_land", reason)
            self._land_step(rc_first=False)
        except BaseException as e2:  # noqa: BLE001 - keep trying to land, on the next tick
            self._event(f"land after {reason} failed: {type(e2).__name__}: {e2}")

    def now(self) -> float:
        return float(self.drone.now())

    def _event(self, text: str) -> None:
        with self._ev_lock:  # the supervisor's watcher thread reports here too
            self.result.events.append((self.now(), text))
            self._pending.append(text)

    def _mark(self, key: str) -> None:
        self.result.marks.setdefault(key, self.now())

    def _set_phase(self, phase: str, reason: str = "") -> None:
        if phase == self.phase:
            return
        t = self.now()
        self.result.phase_times_s[self.phase] = self.result.phase_times_s.get(self.phase, 0.0) + (t - self.phase_t0)
        self._event(f"phase {self.phase} -> {phase}" + (f" ({reason})" if reason else ""))
        self.prev_phase, self.phase, self.phase_t0 = self.phase, phase, t
        self._timer = 0.0
        self._inflight = None  # a reply the state awaited is of no interest to the next one
        self._disp = None

    def _failsafe(self, reason: str) -> None:
        t0 = self.result.t0_sim_s
        self.result.failsafes.append((self.now() - (t0 if t0 is not None else 0.0), reason))
        if not self.result.end_reason:
            self.result.end_reason = reason
        self._set_phase("emergency_land", reason)

    def _send_rc(self, rc) -> None:
        rc = tuple(clamp_rc(c) for c in rc)
        dt = max(self._dt, 1e-3)
        lim = self.P.rc_slew_per_s * dt
        rc = tuple(int(round(p + max(-lim, min(lim, c - p)))) for c, p in zip(rc, self.rc_sent))
        self.drone.rc(*rc)
        self.rc_sent = rc

    def _note_reply(self, text: str, rep) -> None:
        """Log a command's reply (the blocking drone's bookkeeping as well)."""
        if not self.chan.nonblocking and self.last_frame_t is not None:
            # blocked in the command: the frames that arrived meanwhile were not looked at
            self.last_frame_t = max(self.last_frame_t, self.now())
        pop = getattr(self.drone, "pop_trace", None)
        if pop is not None and self.log is not None:  # simulation: the motion while blocked, for the log
            self._trace_rows += [(t, tr, st, self.phase) for t, tr, st in pop()]
        shown = "TIMEOUT" if rep.timed_out else rep.text
        self._event(f"sdk {text} -> {shown}" + (" (superseded)" if getattr(rep, "superseded", False) else ""))
        self._last_sdk = (text, shown, rep.latency_s)

    def _stopping(self) -> str | None:
        """'killed' / 'interrupted' when the kill switch or a signal asks the flight to end."""
        if self.supervisor.kill is not None:
            return "killed"
        return "interrupted" if self.supervisor.interrupts else None

    # ================================================================== preflight / takeoff
    def _preflight(self) -> None:
        P, d = self.P, self.drone
        self._dt = 0.0
        rep = d.connect()
        self._event(f"connect -> {'TIMEOUT' if rep.timed_out else rep.text}")
        stream = self.chan.begin("streamon")
        stream = self._note_if_answered("streamon", stream)
        t_start = self.now()
        self.result.marks["start"] = t_start
        frame = None
        while self.now() - t_start < max(P.first_frame_s, P.first_state_s) and not self._stopping():
            frame = d.next_frame(P.tick_timeout_s)
            stream = self._note_if_answered("streamon", stream)
            st = d.state()
            if frame is not None and st is not None:
                break
        st = d.state()
        if self._stopping():  # on the ground still: nothing took off
            self.result.interrupted = True
            if self.supervisor.kill is not None:
                self.supervisor.emergency(self.supervisor.kill)
            return self._abort(self._stopping())
        if st is None:
            return self._abort("no_link")
        if frame is None:
            return self._abort("no_video")
        self.perception.reset()
        self.controller.reset()
        self._start_flight(st)

    def _start_flight(self, st) -> None:
        """Link, state and video are up: take off when on the ground, else acquire (a seam: manual flight)."""
        if st.h <= self.P.landed_h_cm:
            if st.bat < self.P.takeoff_min_battery_pct:
                return self._abort("low_battery")
            self._set_phase("takeoff")
            self.airborne = True  # from here on every way out lands
            self._inflight = self.chan.begin("takeoff", self.P.takeoff_timeout_s)
            rep = self._inflight.poll()
            if rep is not None:  # a blocking drone: answered already
                self._inflight = None
                self._takeoff_reply(rep)
            return  # stays in 'takeoff': the ticks await the reply, climb to approach_height_m, then acquire
        elif st.bat <= self.P.land_battery_pct:
            self.airborne = True
            self._set_phase("acquire")
            return self._failsafe("low_battery")
        self.airborne = True
        self._set_phase("acquire")

    def _note_if_answered(self, text: str, pending):
        """Log ``pending``'s reply if it came; returns None once logged, else ``pending``."""
        if pending is None:
            return None
        rep = pending.poll()
        if rep is None:
            return pending
        self._note_reply(text, rep)
        return None

    def _takeoff_reply(self, rep) -> None:
        """ok: climb. No reply: it may or may not have flown -- land. Refused: abort (or land if
        the state shows the drone up anyway)."""
        P = self.P
        self._note_reply("takeoff", rep)
        if rep.ok:
            return self._takeoff_ok()
        if rep.timed_out:
            self._event("reply_lost:takeoff")
            return self._failsafe("reply_lost:takeoff")
        st = self.drone.state()
        if st is not None and st.age_s < P.state_stale_land_s and st.h > P.landed_h_cm:
            return self._failsafe("takeoff_error:" + rep.text)
        self.airborne = False
        return self._takeoff_refused(rep)

    def _takeoff_ok(self) -> None:
        """Take-off confirmed (hook: the manual mode says so)."""

    def _takeoff_refused(self, rep) -> None:
        """The drone refused take-off and is on the ground (hook: the manual mode stays on the ground)."""
        return self._abort("takeoff_error:" + rep.text)

    def _abort(self, reason: str) -> None:
        self.result.aborted = True
        self.result.end_reason = "aborted: " + reason
        self._set_phase("aborted", reason)

    # ================================================================== the tick
    def _tick(self) -> None:
        P, d = self.P, self.drone
        t_prev = self.now()
        frame = d.next_frame(P.tick_timeout_s)
        t = self.now()
        self._dt = t - t_prev
        st = d.state()
        self._odometry(t, st)
        fresh = frame is not None and frame.index > self.last_frame_index and self._new_content(frame)
        if frame is not None:
            self.last_frame_index = max(self.last_frame_index, frame.index)
        if fresh or self.last_frame_t is None:
            self.last_frame_t = t if fresh else (self.last_frame_t or t)
        est = None
        if fresh and self.phase in self.vision_states:
            est = self.perception.estimate(frame, st)
            if est is not None and not np.isfinite(est.p_body_m).all():
                est = None
        if est is not None:
            self.last_est, self.last_est_t = est, t
        phase0 = self.phase
        truth0 = self.truth() if (self.truth is not None and self.log is not None) else None
        self._check_kill()
        override = self._check_failsafes(t, st)
        ctx = ControlContext(t_s=t, dt_s=self._dt, phase=self.phase, time_in_phase_s=t - self.phase_t0, state=st,
                             est=est, last_est=self.last_est, rc_prev=self.rc_sent)
        rc = getattr(self, "_do_" + self.phase)(ctx, frame, st)
        if rc is None:
            rc = ZERO
        if rc is not NO_RC:
            if not all(math.isfinite(float(c)) for c in rc):
                raise FloatingPointError(f"non-finite rc {rc}")
            if override is not None and self.phase not in LANDING:
                rc = override
            if self.phase not in TERMINAL:
                self._send_rc(rc)
        self._log_row(t, frame, fresh, est, st, truth=truth0, phase=phase0)
        self._flush_trace()

    def _check_kill(self) -> None:
        """The kill key or a second Ctrl-C: ``emergency`` (sent already by the supervisor on a
        real link), then ``killed`` until the state shows the drone on the floor."""
        sup = self.supervisor
        if sup.interrupts:
            self.result.interrupted = True
        if sup.kill is None or self.phase in TERMINAL + ("killed",):
            return
        sup.emergency(sup.kill)
        self.result.interrupted = True
        self.result.failsafes.append((self.now() - (self.result.t0_sim_s or 0.0), "killed:" + sup.kill))
        if not self.result.end_reason:
            self.result.end_reason = "killed"
        self._set_phase("killed", sup.kill)

    def _do_killed(self, ctx, frame, st):
        P = self.P
        down = st is not None and st.age_s < P.state_stale_land_s and st.h <= P.landed_h_cm
        if down or ctx.time_in_phase_s >= KILL_SETTLE_S:
            self.result.landed = bool(down)
            if down:
                self._mark("touchdown")
            self._set_phase("landed" if self.airborne or down else "aborted")
        return NO_RC

    def _flush_trace(self) -> None:
        rows, self._trace_rows = self._trace_rows, []
        for t, tr, st, ph in rows:
            self._log_row(t, None, False, None, st, truth=tr, phase=ph)

    def _new_content(self, frame) -> bool:
        """A frozen stream can repeat the same image with new indices: compare a sparse checksum."""
        img = frame.image
        sig = (img[::37, ::41].tobytes())
        same = sig == self._last_sig
        self._last_sig = sig
        return not same

    def _odometry(self, t: float, st) -> None:
        """Dead-reckoned horizontal position (nav frame, m) from the state's ground speed, for the geofence."""
        if self._odom_t is not None and st is not None and st.age_s < 1.0:
            self.odom = self.odom + np.array([st.vgx, st.vgy], float) / 10.0 * (t - self._odom_t)
        self._odom_t = t

    def _check_failsafes(self, t: float, st):
        """Returns an rc override (hover) or None; switches to emergency_land when needed."""
        P = self.P
        if self.phase not in self.airborne_states:
            return None
        if self.supervisor.interrupts:
            self.result.interrupted = True
            self._failsafe("interrupted")
            return ZERO
        frozen = t - self.last_frame_t if self.last_frame_t is not None else 0.0
        if frozen >= P.video_freeze_land_s:
            self._failsafe("video_frozen")
            return ZERO
        age = st.age_s if st is not None else math.inf
        if age >= P.state_stale_land_s:
            self._failsafe("state_lost")
            return ZERO
        if st is not None and st.bat <= P.land_battery_pct:
            self._failsafe("low_battery")
            return ZERO
        if st is not None and (st.h > 100 * P.max_height_m or float(np.linalg.norm(self.odom)) > P.geofence_radius_m):
            self._failsafe("geofence")
            return ZERO
        t0 = self.result.t0_sim_s
        if t0 is not None and t - t0 > P.max_flight_s:
            self._failsafe("timeout")
            return ZERO
        if frozen >= P.video_freeze_hold_s or age >= P.state_stale_hold_s:
            return ZERO  # hover and wait
        return None

    # ================================================================== states
    def _do_acquire(self, ctx, frame, st):
        P = self.P
        if frame is not None:
            self.hits = (self.hits + [ctx.est is not None])[-P.acquire_window:]
        if sum(self.hits) >= P.acquire_hits and ctx.last_est is not None:
            self.result.t0_sim_s = ctx.t_s
            self._mark("t0")
            self.controller.reset()
            if ctx.last_est.view == "mirror":
                self._mark("top_view")
                self._set_phase("approach_top")
            else:
                self._set_phase("approach_forward")
            return self.controller.approach(ctx)
        if ctx.time_in_phase_s > P.acquire_timeout_s:
            self._failsafe("not_acquired")
        return ZERO

    def _lost_for(self, ctx) -> float:
        return ctx.t_s - self.last_est_t

    def _in_blind_spot(self, est, rc) -> bool:
        """The last forward-view estimate had the marker's near edge close to where the forward
        view begins, and the command flies forward: the marker is (about to be) in the blind spot."""
        if self.footprints is None or est is None or est.view != "forward" or rc[1] <= 0:
            return False
        h = float(est.p_level_m[2])
        near = self.footprints.forward_near(h)
        return near is not None and est.p_level_m[0] - self.marker_half_m < near + self.P.blind_margin_m

    def _blind_timeout(self, st) -> float:
        P = self.P
        h = float(self.last_est.p_level_m[2]) if self.last_est is not None else 1.5
        blind = self.footprints.blind(h) if self.footprints is not None else None
        length = (blind[1] - blind[0]) if blind else 1.0
        # the commanded speed (nominal gain); the state's dm/s are too coarse at these speeds
        v = abs(self.rc_sent[1]) * self.K_xy / 100.0
        if v <= 0.0 and st is not None:
            v = abs(st.vgx) / 10.0
        v = max(v, 0.05)
        return min(P.blind_timeout_max_s, max(P.blind_timeout_min_s, P.blind_timeout_factor * length / v))

    def _do_approach_forward(self, ctx, frame, st):
        if ctx.est is not None and ctx.est.view == "mirror":
            self._mark("top_view")
            self._set_phase("approach_top")
            return self.controller.approach(ctx)
        rc = self.controller.approach(ctx)
        if ctx.est is None:
            if self._in_blind_spot(self.last_est, rc):
                self._blind_limit = self._blind_timeout(st)
                self._set_phase("blind_transit")
            elif self._lost_for(ctx) > self.P.target_timeout_s:
                self._set_phase("hold", "marker_lost")
                return ZERO
        return rc

    def _do_blind_transit(self, ctx, frame, st):
        if ctx.est is not None:
            if ctx.est.view == "mirror":
                self._mark("top_view")
                self._set_phase("approach_top")
            else:
                self._set_phase("approach_forward")
            return self.controller.approach(ctx)
        if ctx.time_in_phase_s > getattr(self, "_blind_limit", self.P.blind_timeout_max_s):
            self._set_phase("hold", "blind_timeout")
            return ZERO
        return self.controller.approach(ctx)

    def _do_approach_top(self, ctx, frame, st):
        rc = self.controller.approach(ctx)
        if self.controller.arrived(ctx):
            self._set_phase("descend")
            return self.controller.descend(ctx)
        if ctx.est is None and self._lost_for(ctx) > self.P.target_timeout_s:
            self._set_phase("hold", "marker_lost")
            return ZERO
        return rc

    def _do_descend(self, ctx, frame, st):
        rc = self.controller.descend(ctx)
        if self.controller.at_final_height(ctx):
            self._mark("settle")
            self._set_phase("settle")
            return ZERO
        if ctx.est is None:
            h = float(self.last_est.p_level_m[2]) if self.last_est is not None else math.inf
            if h < self.final_blind_alt_m and self._lost_for(ctx) > 0.5:
                self._event("final_blind: settle on the last estimate")
                self._mark("settle")
                self._set_phase("settle")
                return ZERO
            if self._lost_for(ctx) > self.P.target_timeout_s:
                self._set_phase("hold", "marker_lost")
                return ZERO
        return rc

    def _do_settle(self, ctx, frame, st):
        rc = self.controller.settle(ctx)
        if self.controller.settled(ctx):
            self._set_phase("displace")
        return rc

    def _do_displace(self, ctx, frame, st):
        """The final blind displacement: its SDK commands one after the other, each reply polled
        once per tick (no rc meanwhile); a lost reply is never answered by a re-send."""
        P = self.P
        if self._displace_rc is not None:  # rc fallback after a refused move
            v, until = self._displace_rc
            if ctx.t_s >= until:
                self._displace_rc = None
                self._set_phase("pause")
                return ZERO
            return v
        if self._disp is None:
            disp = self.controller.final_displacement(ctx)
            self._disp = (disp, list(disp.commands))
            self._send_rc(ZERO)
        disp, queue = self._disp
        while True:
            if self._inflight is None:
                if not queue:
                    break
                self._inflight = self.chan.begin(queue.pop(0))
            rep = self._inflight.poll()
            if rep is None:
                return NO_RC
            cmd, self._inflight = self._inflight.command, None
            self._note_reply(cmd, rep)
            if rep.ok:
                continue
            if rep.timed_out:  # never re-send a move: it may have flown (the next state lands)
                self._event("reply_lost:" + cmd.split()[0])
                break
            if no_valid_imu(rep.text):  # the Tello lost its state estimate: no dead reckoning, land
                self._failsafe("no_valid_imu")
                return self._land_step()
            # refused (out of range ...): dead-reckon the displacement with rc
            self._event("displace_error_fallback: " + rep.text)
            vec = np.array([disp.dx_m, disp.dy_m, disp.dz_m])
            dist = float(np.linalg.norm(vec))
            if dist > 1e-3:
                vdir = vec / dist * P.displace_fallback_mps
                rc = (-100.0 * vdir[1] / self.K_xy, 100.0 * vdir[0] / self.K_xy, 100.0 * vdir[2] / self.K_z, 0)
                self._displace_rc = (tuple(clamp_rc(c) for c in rc), self.now() + dist / P.displace_fallback_mps)
                return self._displace_rc[0]
            break
        self._set_phase("pause")
        return ZERO

    def _do_pause(self, ctx, frame, st):
        if ctx.time_in_phase_s >= getattr(self.controller, "pause_after_s", 0.0):
            self._set_phase("land")
            return self._do_land(ctx, frame, st)
        return ZERO

    def _do_land(self, ctx, frame, st):
        return self._land_step()

    def _land_step(self, rc_first: bool = True):
        """One tick of a landing (:class:`~mirrorbench.flight.failsafe.Lander`): the first one sends
        ``land`` (after rc 0), the later ones await it, re-send it every ``land_retry_s`` when it
        fails, and descend with rc after ``land_retries`` failures; never a loop."""
        L = self.lander
        if not L.started:
            if rc_first:
                self._send_rc(ZERO)
            self._mark("land_sent")
            L.send(with_rc=False)
        elif L.first_send_t is not None:
            self.result.marks.setdefault("land_sent", L.first_send_t)  # sent by the supervisor
        status, rc = L.step(self.drone.state())
        if status == "landing":
            return rc if rc is not None else NO_RC
        if status == "gave_up":
            s2 = self.drone.state()
            self.result.landed = s2 is not None and s2.h <= self.P.landed_h_cm
            if not self.result.end_reason:
                self.result.end_reason = "land_retries_exhausted"
        else:
            self.result.landed = True
            if not self.result.end_reason:
                self.result.end_reason = "nominal"
        self._mark("touchdown")
        self._set_phase("landed")
        return ZERO

    _do_emergency_land = _do_fallback_land = _do_land

    def _do_hold(self, ctx, frame, st):
        P = self.P
        if ctx.est is not None:
            target = "approach_top" if ctx.est.view == "mirror" else "approach_forward"
            if self.prev_phase in ("descend", "settle") and ctx.est.view == "mirror":
                target = "descend"
            if ctx.est.view == "mirror":
                self._mark("top_view")
            self._set_phase(target, "reacquired")
            return ZERO
        if ctx.time_in_phase_s >= P.hold_s:
            if self.searches < P.max_searches:
                self.searches += 1
                self.perception.reset()
                self._set_phase("search")
            else:
                self._fallback("marker_lost")
        return ZERO

    def _do_search(self, ctx, frame, st):
        P = self.P
        if ctx.est is not None:
            self.controller.reset()
            target = "approach_top" if ctx.est.view == "mirror" else "approach_forward"
            if ctx.est.view == "mirror":
                self._mark("top_view")
            self._set_phase(target, "found")
            return self.controller.approach(ctx)
        if ctx.time_in_phase_s > P.search_timeout_s:
            if self.searches < P.max_searches:
                self._set_phase("hold", "search_timeout")
            else:
                self._fallback("marker_lost")
            return ZERO
        # climb (widens both views' footprints) and, when the marker was last seen in the forward
        # view, back off (it is then nearer than the forward view starts) -- dead reckoning at search_rc
        t_climb = P.search_climb_m / max(self.K_z * P.search_rc / 100.0, 1e-3)
        t_back = P.search_backoff_m / max(self.K_xy * P.search_rc / 100.0, 1e-3)
        back = self.last_est is None or self.last_est.view == "forward"
        ti = ctx.time_in_phase_s
        return (0, -P.search_rc if (back and ti < t_back) else 0, P.search_rc if ti < t_climb else 0, 0)

    def _fallback(self, reason: str) -> None:
        t0 = self.result.t0_sim_s
        self.result.failsafes.append((self.now() - (t0 if t0 is not None else 0.0), reason))
        if not self.result.end_reason:
            self.result.end_reason = reason
        self._set_phase("fallback_land", reason)

    def _do_takeoff(self, ctx, frame, st):
        """Await the takeoff's reply (no rc meanwhile), then climb to the approach height with rc."""
        P = self.P
        if self._inflight is not None:
            rep = self._inflight.poll()
            if rep is None:
                return NO_RC
            self._inflight = None
            self._takeoff_reply(rep)
            if self.phase == "emergency_land":
                return self._land_step()
            if self.phase != "takeoff":
                return NO_RC
        h = st.h / 100.0 if st is not None else 0.0
        if h >= P.approach_height_m - 0.05 or ctx.time_in_phase_s > 15.0:
            self._set_phase("acquire")
            return ZERO
        return (0, 0, 40, 0)

    def _do_preflight(self, ctx, frame, st):
        self._set_phase("acquire")
        return ZERO

    # ================================================================== the end
    def _finish(self) -> None:
        t = self.now()
        self.result.phase_times_s[self.phase] = self.result.phase_times_s.get(self.phase, 0.0) + (t - self.phase_t0)
        self.result.t_end_sim_s = t
        if self.log is not None:
            self._flush_trace()
            self._log_row(t, None, False, None, self.drone.state(), final=True)

    def _log_row(self, t, frame, fresh, est, st, final: bool = False, truth=None, phase=None) -> None:
        if self.log is None:
            return
        with self._ev_lock:
            events, self._pending = self._pending, []
        row = {"t_sim_s": t, "phase": phase or self.phase, "event": "; ".join(events), "frame_index": -1,
               "frame_age_s": math.nan, "detected": est is not None}
        if frame is not None and fresh:
            row["frame_index"] = int(frame.index)
            row["frame_age_s"] = t - frame.t_capture_s if frame.t_capture_s is not None else t - frame.t_received_s
        if est is not None:
            row.update(view=est.view, part=est.part, method=est.method, reproj_error_px=est.reproj_error_px,
                       ambiguous=est.ambiguous, centre_u_px=float(est.centre_px[0]), centre_v_px=float(est.centre_px[1]),
                       est_x_m=float(est.p_body_m[0]), est_y_m=float(est.p_body_m[1]), est_z_m=float(est.p_body_m[2]),
                       est_level_x_m=float(est.p_level_m[0]), est_level_y_m=float(est.p_level_m[1]),
                       est_level_z_m=float(est.p_level_m[2]))
        filt = getattr(self.controller, "filter", None)
        rel = filt.relative(st) if (filt is not None and truth is None) else None
        if rel is not None:
            row.update(filt_x_m=float(rel[0]), filt_y_m=float(rel[1]))
        row.update(rc_lr=self.rc_sent[0], rc_fb=self.rc_sent[1], rc_ud=self.rc_sent[2], rc_yaw=self.rc_sent[3])
        sdk = getattr(self, "_last_sdk", None)
        if sdk is not None:
            row.update(sdk_cmd=sdk[0], sdk_reply=sdk[1], sdk_latency_s=sdk[2])
            self._last_sdk = None
        if st is not None:
            row.update(state_pitch_deg=st.pitch, state_roll_deg=st.roll, state_yaw_deg=st.yaw, state_h_cm=st.h,
                       state_tof_cm=st.tof, state_bat=st.bat, state_vgx=st.vgx, state_vgy=st.vgy, state_vgz=st.vgz,
                       state_age_s=st.age_s)
        if truth is not None or self.truth is not None:
            tr = truth if truth is not None else self.truth()
            T = tr["T_world_body"]
            row.update(true_x_m=float(tr["p_marker_m"][0]), true_y_m=float(tr["p_marker_m"][1]),
                       true_z_m=float(tr["p_marker_m"][2]), true_wx_m=float(T[0, 3]), true_wy_m=float(T[1, 3]),
                       true_wz_m=float(T[2, 3]), true_vx_mps=float(tr["v_world_mps"][0]),
                       true_vy_mps=float(tr["v_world_mps"][1]), true_vz_mps=float(tr["v_world_mps"][2]),
                       true_roll_deg=tr["roll_deg"], true_pitch_deg=tr["pitch_deg"], true_yaw_deg=tr["yaw_deg"],
                       wind_x_mps=float(tr["wind_mps"][0]), wind_y_mps=float(tr["wind_mps"][1]),
                       wind_z_mps=float(tr["wind_mps"][2]), true_mode=tr["mode"], true_battery_pct=tr["battery_pct"])
        self.log.add(row, final=final)
