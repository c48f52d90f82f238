"""Manual flight and the hand-over to the autonomous landing, as the paper flew (Section 4.2:
"after manually controlling it to capture the landing marker in the forward view, it proceeded to
land autonomously"): ``fly --tello --manual``, ``fly --sim --manual``. Keys from the terminal (no
window), the same in simulation, against the emulator and on a Tello:

- arrows: rc left / right (``lr`` -/+), forward / back (``fb`` +/-); ``w`` / ``s``: up / down
  (``ud`` +/-); ``a`` / ``d``: yaw left / right (``yaw`` -/+, counter-clockwise / clockwise), each
  at ``ManualParams.rc_speed`` (50) while held;
- ``e`` take off; ``q`` land (the flight ends on the ground; on the ground before a take-off: quit);
- ``l`` hand over to the autonomous landing, refused with the reason on the screen while the marker
  is not in view (seen in fewer than ``acquire_hits`` of the last ``acquire_window`` frames), on
  the ground or during the take-off; the kill key (``--kill-key``, space) sends ``emergency``.

The map and the speed are those of the widely copied djitellopy keyboard script (the
"KeyPressModule" tutorial, e.g. ShreyaSomani/Drone-Basics ``keyboard_control.py``: LEFT/RIGHT lr
-/+50, UP/DOWN fb +/-50, w/s ud, a/d yaw, q land, e takeoff), whose keys are the ones the issue
reports for the authors' script; the authors' own script is not in our sources.

A terminal sends no key-up, only a held key's auto-repeats (after 0.25-0.6 s, then every 30-50
ms): a channel returns to 0 when no repeat came within ``ManualParams.repeat_hold_s`` (0.3 s)
of the last, or ``ManualParams.first_hold_s`` (0.6 s, past the usual repeat delay) after the
first press (a tap moves for 0.6 s). Manual rc goes out as pressed (no slew limit).

During the autonomous landing any key of the map but ``l`` takes control back at once: on the
control tick that sees it the state machine stops commanding (a final move in flight is cancelled
with ``stop``) and the rc is the keys' (``q`` lands, ``e`` hovers). Once the strategy has sent
``land``, or a failsafe lands (battery, lost link, Ctrl-C ...), keys no longer take control back;
the kill key always works. ``l`` hands over again. The state machine's failsafes (frozen video,
stale state, battery, geofence) watch the manual flight too.

The key source is injectable (:class:`~mirrorbench.flight.keys.KeyQueue`: scripted ``(t, key)`` events, or pushed by a
thread). In a terminal the kill switch's reader (:class:`~mirrorbench.flight.failsafe.Supervisor`
on the fd of :func:`~mirrorbench.flight.failsafe.key_input`, cbreak mode, restored on exit) hands
its bytes to :class:`~mirrorbench.flight.keys.KeyDecoder`: one reader for both.
"""

from __future__ import annotations

import contextlib
import sys
import time

from mirrorbench.flight.drone import clamp_rc
from mirrorbench.flight.keys import (HANDOVER_KEY, KEYMAP_TEXT, LAND_KEY, MANUAL_KEYS, RC_KEYS, TAKEOFF_KEY,
                                     HeldKeys, KeyDecoder, KeyQueue, ManualParams, check_kill_key, require_terminal)
from mirrorbench.flight.strategy import AIRBORNE, NO_RC, VISION, FlightResult, LandingStrategy

#: The autonomous states a manual key takes control back from (not after the strategy's land).
TAKE_BACK = ("acquire", "approach_forward", "blind_transit", "approach_top", "descend", "settle", "displace",
             "pause", "hold", "search")
__all__ = ["ManualLanding", "ManualFlightResult", "fly_simulation_manual", "KeyQueue", "ManualParams", "TAKE_BACK"]


class ManualFlightResult(FlightResult):
    @property
    def exit_code(self) -> int:
        """As :class:`FlightResult`; a landing asked for with ``q`` is a nominal end (0) too."""
        if not self.interrupted and not self.aborted and self.landed and self.end_reason == "manual_land":
            return 0
        return FlightResult.exit_code.fget(self)


# --------------------------------------------------------------------------- the state machine
class ManualLanding(LandingStrategy):
    """:class:`~mirrorbench.flight.strategy.LandingStrategy` that starts in the ``manual`` state
    (see the module docstring). Extra parameters: ``keys`` (a :class:`KeyQueue`; None: an empty
    one that the terminal fills), ``manual`` (:class:`ManualParams`), ``say`` (prints what the
    person must see; default stderr), ``realtime`` (simulation: keep the simulated clock no
    ahead of the wall clock, so a person can fly it). Counters: ``handovers``, ``takebacks``."""

    vision_states = VISION + ("manual",)

    def __init__(self, *args, keys: KeyQueue | None = None, manual: ManualParams | None = None, say=None,
                 realtime: bool = False, **kw):
        super().__init__(*args, **kw)
        self.result = ManualFlightResult()
        self.keys = keys if keys is not None else KeyQueue()
        self.M = manual or ManualParams()
        self.held = HeldKeys(self.M)
        self.kill_names = check_kill_key(kw.get("kill_keys", b""))
        self._say_fn = say or (lambda text: print("fly --manual: " + text, file=sys.stderr, flush=True))
        self.realtime = bool(realtime)
        self._pace0 = None
        self._decoder = KeyDecoder()
        self.supervisor.on_key_bytes = self._on_key_bytes
        self.handovers = self.takebacks = 0
        self._visible = False

    @property
    def airborne_states(self):
        return AIRBORNE + ("manual",) if self.airborne else AIRBORNE

    def _say(self, text: str) -> None:
        self._event("manual: " + text)
        self._say_fn(text)

    # -------------------------------------------------------------- the inputs
    def _on_key_bytes(self, data: bytes) -> bool:
        """The terminal reader's bytes (its thread): queue the keys; True when the kill key was among them."""
        kill, t = False, self.now()
        for key in self._decoder.feed(data):
            if key in self.kill_names:
                kill = True
            else:
                self.keys.push(key, t)
        return kill

    def _tick(self) -> None:
        if self.realtime:
            if self._pace0 is None:
                self._pace0 = (self.now(), time.monotonic())
            ahead = (self.now() - self._pace0[0]) - (time.monotonic() - self._pace0[1])
            if ahead > 0:
                time.sleep(min(ahead, 1.0))
        super()._tick()

    def _check_kill(self) -> None:
        """Each tick, before the failsafes and the state's action: the keys that came since the
        last tick act (so a take-back is on the wire on the tick that sees the key), then the kill."""
        for t, key in self.keys.poll(self.now()):
            self._key(key, t)
        super()._check_kill()

    def _key(self, key: str, t: float) -> None:
        if key in self.kill_names:
            self.supervisor._key()
            return
        if key not in MANUAL_KEYS or self.supervisor.kill is not None:
            return
        if self.phase in TAKE_BACK:
            if key == HANDOVER_KEY:
                return
            self._take_back(key)
        if self.phase != "manual":
            return  # landing, killed or over: the keys do nothing (the kill key still does)
        if key in RC_KEYS:
            if self.airborne and self._inflight is None:
                self.held.press(key, t)
        elif key == TAKEOFF_KEY:
            self._takeoff_key()
        elif key == LAND_KEY:
            self._land_key()
        else:
            self._handover_key()

    # -------------------------------------------------------------- the actions
    def _take_back(self, key: str) -> None:
        was = self.phase
        if self._inflight is not None and was == "displace" and self.chan.nonblocking:
            self.chan.begin("stop")  # the final move is in flight: hover (SDK 'stop')
        self._displace_rc = None
        self.held.clear()
        self.result.t0_sim_s = None
        for k in ("t0", "top_view", "settle"):
            self.result.marks.pop(k, None)
        self.takebacks += 1
        self._set_phase("manual", f"taken back ({key})")
        self._say(f"control taken back ({key}) during {was}: manual flight; l hands over again")

    def handover_refusal(self) -> str | None:
        """Why ``l`` is refused now, or None when the autonomous landing may take over."""
        P = self.P
        if not self.airborne:
            return "on the ground: take off first (e)"
        if self._inflight is not None:
            return "taking off: wait for the takeoff's reply"
        hits = sum(self.hits)
        if hits < P.acquire_hits or self.last_est is None:
            return (f"marker not in view (seen in {hits} of the last {len(self.hits)} frames, {P.acquire_hits} "
                    "needed)")
        if self.now() - self.last_est_t > P.target_timeout_s:
            return f"marker not in view for {self.now() - self.last_est_t:.1f} s"
        return None

    def _handover_key(self) -> None:
        why = self.handover_refusal()
        if why is not None:
            self._say("hand-over refused: " + why)
            return
        self.held.clear()
        self.searches = 0
        self.handovers += 1
        self._set_phase("acquire", "hand-over")  # the marker is seen: acquire passes on this very tick
        est = self.last_est
        self._say(f"hand-over: autonomous landing (marker in the {est.view} view, {est.p_level_m[0]:+.2f} m ahead, "
                  f"{-est.p_level_m[1]:+.2f} m left); any key but l takes control back")

    def _takeoff_key(self) -> None:
        if self.airborne:
            self._say("take-off refused: airborne already" if self._inflight is None else "taking off already")
            return
        st = self.drone.state()
        if st is not None and st.bat < self.P.takeoff_min_battery_pct:
            self._say(f"take-off refused: battery {st.bat} % (below {self.P.takeoff_min_battery_pct:g} %)")
            return
        self.airborne = True  # from here on every way out lands
        self._inflight = self.chan.begin("takeoff", self.P.takeoff_timeout_s)
        self._say("take-off")

    def _land_key(self) -> None:
        if not self.airborne:
            self._say("quit (on the ground)")
            self._abort("quit")
            return
        if not self.result.end_reason:
            self.result.end_reason = "manual_land"
        self.held.clear()
        self.drone.rc(0, 0, 0, 0)  # the keys' rc stops at once (the land's own rc 0 is slew-limited)
        self.rc_sent = (0, 0, 0, 0)
        self._set_phase("land", "q")
        self._say("landing (q)")

    def _start_flight(self, st) -> None:
        """Link, state and video are up: the manual state, on the ground or hovering."""
        self.airborne = st.h > self.P.landed_h_cm
        self._set_phase("manual")
        kill = ", ".join(sorted(self.kill_names))
        self._say(KEYMAP_TEXT + (f"; {kill}: emergency (motors off)" if kill else ""))
        self._say("airborne: fly until the marker is in view, then l" if self.airborne
                  else "on the ground: e takes off")

    # -------------------------------------------------------------- the state
    def _do_manual(self, ctx, frame, st):
        P = self.P
        if frame is not None:
            self.hits = (self.hits + [ctx.est is not None])[-P.acquire_window:]
        visible = self.airborne and sum(self.hits) >= P.acquire_hits and self.last_est is not None
        if visible != self._visible:
            self._visible = visible
            self._say("marker in view (" + self.last_est.view + " view): l hands over" if visible
                      else "marker out of view")
        if self._inflight is not None:  # the take-off's reply (no rc meanwhile)
            rep = self._inflight.poll()
            if rep is None:
                return NO_RC
            self._inflight = None
            self._takeoff_reply(rep)
            if self.phase == "emergency_land":
                return self._land_step()
            if self.phase != "manual" or not self.airborne:
                return NO_RC
        if not self.airborne:
            if self.supervisor.interrupts:
                self.result.interrupted = True
                self._abort("interrupted")
            return NO_RC
        return self.held.rc(ctx.t_s)

    def _takeoff_ok(self) -> None:
        self._say("airborne: fly until the marker is in view, then l")

    def _takeoff_refused(self, rep) -> None:
        self._say(f"take-off refused by the drone: {rep.text}")

    def _send_rc(self, rc) -> None:
        if self.phase != "manual":
            return super()._send_rc(rc)
        rc = tuple(clamp_rc(c) for c in rc)  # as pressed: no slew limit
        self.drone.rc(*rc)
        self.rc_sent = rc


# --------------------------------------------------------------------------- fly --sim --manual
def fly_simulation_manual(scene, params, seed: int, out_dir, kill_key: str | None = None, keys=None,
                          key_fd: int | None = None, realtime: bool | None = None, say=None,
                          manual: ManualParams | None = None, **kw) -> dict:
    """``fly --sim --manual``: :func:`~mirrorbench.flight.simflight.fly_simulation` with
    :class:`ManualLanding`. Without ``keys`` and ``key_fd`` the keys come from the terminal (stdin
    must be one; the simulation then runs in real time); ``kw`` go to ``fly_simulation``."""
    from mirrorbench.flight.failsafe import key_input, kill_key_bytes
    from mirrorbench.flight.simflight import fly_simulation

    kill_keys = kill_key_bytes(kill_key)
    check_kill_key(kill_keys)
    terminal = keys is None and key_fd is None
    if terminal:
        require_terminal()
    with key_input() if terminal else contextlib.nullcontext(key_fd) as fd:
        skw = {"keys": keys, "kill_keys": kill_keys, "key_fd": fd, "say": say, "manual": manual,
               "realtime": terminal if realtime is None else bool(realtime)}
        extra = {"manual": True, **(kw.pop("extra_summary", None) or {})}
        return fly_simulation(scene, params, seed, out_dir, strategy_cls=ManualLanding, strategy_kw=skw,
                              extra_summary=extra, **kw)

