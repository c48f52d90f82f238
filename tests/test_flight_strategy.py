"""The landing state machine's failsafes against a scripted fake drone (no rendering, no physics)."""

import math
import os
import signal

import numpy as np
import pytest

from mirrorbench.flight.controllers import ZERO, Displacement, PaperController
from mirrorbench.flight.drone import Drone, Frame, Reply, TelloState
from mirrorbench.flight.perception import MarkerEstimate
from mirrorbench.flight.strategy import LandingStrategy, StrategyParams

DT = 0.1


class FakeDrone:
    """Scripted Tello: time advances DT per next_frame; frames, state and replies follow scripts.

    ``frames(t)`` -> 'new' | 'none' | 'same' (same image, new index); ``state_ok(t)`` -> bool;
    ``replies``: {command name: text | 'timeout'} (first use), default 'ok'; ``bat(t)``, ``h_cm``.
    """

    def __init__(self, frames=None, state_ok=None, replies=None, bat=None, h_cm=150, vgx=0, hooks=None):
        self.t = 0.0
        self.frames = frames or (lambda t: "new")
        self.state_ok = state_ok or (lambda t: True)
        self.replies = dict(replies or {})
        self.bat = bat or (lambda t: 80)
        self.h_cm = h_cm
        self.vgx = vgx
        self.hooks = hooks or {}
        self.index = 0
        self.img = None
        self.sent: list = []
        self.rcs: list = []
        self._state = None
        self.camera = None

    def connect(self):
        return self.command("command")

    def now(self):
        return self.t

    def next_frame(self, timeout_s=1.0):
        self.t = round(self.t + DT, 9)
        for t_hook, fn in list(self.hooks.items()):
            if self.t >= t_hook:
                del self.hooks[t_hook]
                fn()
        if self.state_ok(self.t):
            self._state = TelloState(h=self.h_cm, tof=self.h_cm, bat=self.bat(self.t), vgx=self.vgx, received_at_s=self.t)
        mode = self.frames(self.t)
        if mode == "none":
            return None
        if mode == "new" or self.img is None:
            self.img = np.random.default_rng(self.index).integers(0, 255, (24, 32), dtype=np.uint8)
        self.index += 1
        return Frame(image=self.img, index=self.index, t_received_s=self.t, camera=None)

    def state(self):
        return None if self._state is None else self._state.with_age(self.t)

    def rc(self, lr, fb, ud, yaw):
        self.rcs.append((self.t, (lr, fb, ud, yaw)))

    def command(self, text, timeout_s=None):
        self.sent.append((self.t, text))
        name = text.split()[0]
        reply = self.replies.pop(name, "ok")
        if reply == "timeout":
            self.t += timeout_s or 7.0
            if name == "takeoff":
                self.h_cm = 80
            return Reply(text, "", timeout_s or 7.0, timed_out=True)
        if reply == "ok":
            if name == "land":
                self.h_cm = 0
            if name == "takeoff":
                self.h_cm = 80
        self.t += 0.05
        return Reply(text, reply, 0.05)

    def close(self):
        pass

    def names(self):
        return [c.split()[0] for _, c in self.sent]


def mk_est(t, view="forward", x=2.5, y=0.0, z=1.5):
    p = np.array([x, y, z])
    return MarkerEstimate(frame_index=0, t_received_s=t, t_capture_s=None, view=view, part="outer", method="opencv",
                          p_body_m=p, p_level_m=p, reproj_error_px=0.1, ambiguous=False,
                          centre_px=np.array([240.0, 90.0]), corners_px=np.zeros((4, 2)))


class FakePerception:
    """Returns ``script(t)`` (an estimate or None) for every frame; may raise."""

    def __init__(self, drone, script=None, raise_at=None):
        self.drone, self.script, self.raise_at = drone, script or (lambda t: mk_est(t)), raise_at

    def reset(self):
        pass

    def estimate(self, frame, state):
        t = self.drone.now()
        if self.raise_at is not None and t >= self.raise_at:
            raise RuntimeError("perception blew up")
        return self.script(t)


class StubController(PaperController):
    """The paper controller, but arriving, descending and settling at once (for the final steps)."""

    def __init__(self, disp=("forward 30",), vec=(0.3, 0.0, 0.0)):
        super().__init__()
        self._disp = Displacement(tuple(disp), *vec)

    def arrived(self, ctx):
        return True

    def descend(self, ctx):
        return ZERO

    def at_final_height(self, ctx):
        return True

    def settled(self, ctx):
        return True

    def final_displacement(self, ctx):
        return self._disp


def fly(drone, perception=None, controller=None, **params):
    s = LandingStrategy(drone, perception or FakePerception(drone), controller or PaperController(),
                        StrategyParams(**params))
    return s.run(), s


def t_of(drone, name):
    return next(t for t, c in drone.sent if c.split()[0] == name)


def test_fake_drone_is_a_drone():
    assert isinstance(FakeDrone(), Drone)


def test_video_freeze_hovers_then_lands():
    d = FakeDrone(frames=lambda t: "none" if t > 3.0 else "new")
    res, s = fly(d)
    assert res.landed and res.end_reason == "video_frozen" and res.exit_code == 3
    P = StrategyParams()
    t_land = t_of(d, "land")
    assert t_land == pytest.approx(3.0 + P.video_freeze_land_s, abs=DT + 1e-9)
    hover = [rc for t, rc in d.rcs if 3.0 + P.video_freeze_hold_s + DT < t < t_land]
    assert hover and all(rc == (0, 0, 0, 0) for rc in hover)
    assert any(rc[1] != 0 for t, rc in d.rcs if t < 3.0)  # it was approaching before


def test_same_image_with_new_indices_counts_as_frozen():
    d = FakeDrone(frames=lambda t: "same" if t > 3.0 else "new")
    res, _ = fly(d)
    assert res.end_reason == "video_frozen"
    assert t_of(d, "land") == pytest.approx(3.0 + StrategyParams().video_freeze_land_s, abs=2 * DT)


def test_stale_state_hovers_then_lands():
    d = FakeDrone(state_ok=lambda t: t <= 3.0)
    res, _ = fly(d)
    P = StrategyParams()
    assert res.landed and res.end_reason == "state_lost"
    assert t_of(d, "land") == pytest.approx(3.0 + P.state_stale_land_s, abs=DT + 1e-9)
    assert all(rc == (0, 0, 0, 0) for t, rc in d.rcs if 3.0 + P.state_stale_hold_s + DT < t < t_of(d, "land"))


def test_low_battery_lands():
    d = FakeDrone(bat=lambda t: 40 if t < 3.0 else 15)
    res, _ = fly(d)
    assert res.landed and res.end_reason == "low_battery"
    assert t_of(d, "land") == pytest.approx(3.0, abs=DT + 1e-9)


def test_low_battery_refuses_takeoff():
    d = FakeDrone(h_cm=0, bat=lambda t: 20)
    res, _ = fly(d)
    assert res.aborted and res.end_reason == "aborted: low_battery" and res.exit_code == 4
    assert "takeoff" not in d.names() and not res.landed


def test_takeoff_error_aborts_and_lost_reply_lands_without_resend():
    d = FakeDrone(h_cm=0, replies={"takeoff": "error Motor stop"})
    res, _ = fly(d)
    assert res.aborted and res.end_reason.startswith("aborted: takeoff_error:error Motor stop")
    assert "land" not in d.names()
    # a lost reply says nothing about what the drone did: the answer is land, at once
    d = FakeDrone(h_cm=0, replies={"takeoff": "timeout"})
    res, _ = fly(d, takeoff_timeout_s=5.0)
    assert d.names().count("takeoff") == 1  # never re-sent
    assert any("reply_lost:takeoff" in e for _, e in res.events)
    assert res.landed and res.end_reason == "reply_lost:takeoff" and res.exit_code == 3
    assert d.names()[-1] == "land" and t_of(d, "land") - t_of(d, "takeoff") == pytest.approx(5.0, abs=DT + 0.06)


def test_geofence_and_height_limit():
    d = FakeDrone(vgx=20)  # 2 m/s by the state's odometry: beyond 6 m after 3 s
    res, _ = fly(d)
    assert res.end_reason == "geofence" and res.landed
    # odometry from the first tick (after ~0.3 s of preflight): 6 m at 2 m/s
    assert 3.0 <= t_of(d, "land") <= 3.0 + 0.3 + 2 * DT
    d = FakeDrone(h_cm=350)
    res, _ = fly(d)
    assert res.end_reason == "geofence"


def test_max_flight_time():
    d = FakeDrone()
    res, _ = fly(d, max_flight_s=8.0)  # the drone never gets closer: time runs out
    assert res.end_reason == "timeout" and res.landed
    assert t_of(d, "land") == pytest.approx(res.t0_sim_s + 8.0, abs=DT + 1e-9)


def test_sigint_lands_and_exits_130():
    # the handler before the flight, whatever the launcher set (a background job inherits SIG_IGN)
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    d = FakeDrone(hooks={3.0: lambda: os.kill(os.getpid(), signal.SIGINT)})
    res, _ = fly(d)
    assert res.interrupted and res.landed and res.exit_code == 130
    assert t_of(d, "land") == pytest.approx(3.0, abs=DT + 1e-9)
    assert {s: signal.getsignal(s) for s in before} == before  # handlers restored


def test_keyboard_interrupt_inside_a_drone_call_lands():
    def boom():
        raise KeyboardInterrupt

    d = FakeDrone(hooks={2.0: boom})
    res, _ = fly(d)
    assert res.interrupted and res.landed and "land" in d.names()


def test_exception_in_perception_lands_with_traceback():
    d = FakeDrone()
    res, _ = fly(d, perception=FakePerception(d, raise_at=2.0))
    assert res.landed and res.end_reason == "exception:RuntimeError" and res.exit_code == 3
    assert "perception blew up" in res.traceback and "Traceback" in res.traceback


def test_marker_lost_hold_search_then_land():
    d = FakeDrone()
    P = StrategyParams()
    res, s = fly(d, perception=FakePerception(d, lambda t: mk_est(t) if t <= 3.0 else None))
    assert res.end_reason == "marker_lost" and res.landed
    phases = [e.split("-> ")[1].split()[0] for _, e in res.events if e.startswith("phase ")]
    assert phases.count("search") == P.max_searches and phases.count("hold") == P.max_searches
    t_expected = 3.0 + P.target_timeout_s + P.max_searches * (P.hold_s + P.search_timeout_s)
    assert t_of(d, "land") == pytest.approx(t_expected, abs=4.5 * DT)  # each transition: up to one tick
    # the search climbs and backs off (last seen in the forward view)
    assert any(rc[1] < 0 and rc[2] > 0 for _, rc in d.rcs)


def test_short_loss_resumes():
    d = FakeDrone()
    lost = lambda t: None if 3.0 < t <= 4.0 else mk_est(t)  # noqa: E731
    res, _ = fly(d, perception=FakePerception(d, lost), max_flight_s=8.0)
    assert not any("hold" in e for _, e in res.events)  # 1 s < the 2 s target timeout
    assert res.end_reason == "timeout"


def test_acquire_timeout_lands_in_place():
    d = FakeDrone()
    res, _ = fly(d, perception=FakePerception(d, lambda t: None))
    assert res.end_reason == "not_acquired" and res.landed and res.t0_sim_s is None
    assert t_of(d, "land") == pytest.approx(StrategyParams().acquire_timeout_s, abs=1.0)


def test_no_valid_imu_lands_at_once():
    """`error No valid imu`: the Tello lost its state estimate -- no dead reckoning, land."""
    d = FakeDrone(replies={"forward": "error No valid imu"})
    res, _ = fly(d, perception=FakePerception(d, lambda t: mk_est(t, "mirror", 0.3, 0.0, 0.6)),
                 controller=StubController())
    assert res.landed and res.end_reason == "no_valid_imu" and res.exit_code == 3
    t_fwd, t_land = t_of(d, "forward"), t_of(d, "land")
    assert t_land - t_fwd < 0.1  # the same tick
    assert not any(rc[1] > 0 for t, rc in d.rcs if t_fwd < t)  # no rc fallback
    assert not any("displace_error_fallback" in e for _, e in res.events)


@pytest.mark.parametrize("reply", ["out of range"])
def test_refused_final_move_falls_back_to_rc(reply):
    d = FakeDrone(replies={"forward": reply})
    res, _ = fly(d, perception=FakePerception(d, lambda t: mk_est(t, "mirror", 0.3, 0.0, 0.6)),
                 controller=StubController())
    assert res.landed and res.end_reason == "nominal"
    assert any("displace_error_fallback" in e for _, e in res.events)
    t_fwd, t_land = t_of(d, "forward"), t_of(d, "land")
    fb = [rc[1] for t, rc in d.rcs if t_fwd < t < t_land]
    v = StrategyParams().displace_fallback_mps
    # 0.3 m at 0.2 m/s = 1.5 s of rc forward at 0.2 / 0.75 * 100 = 27
    assert sum(1 for x in fb if x > 0) == pytest.approx(0.3 / v / DT, abs=1.5)
    assert max(fb) == round(100 * v / 0.75) or max(fb) == round(100 * v / 1.0)


def test_lost_reply_to_the_final_move_is_never_resent():
    d = FakeDrone(replies={"forward": "timeout"})
    res, _ = fly(d, perception=FakePerception(d, lambda t: mk_est(t, "mirror", 0.3, 0.0, 0.6)),
                 controller=StubController())
    assert d.names().count("forward") == 1 and res.landed
    assert any("reply_lost:forward" in e for _, e in res.events)


def test_land_error_is_retried_every_land_retry_s():
    d = FakeDrone(replies={"land": "error"})
    res, _ = fly(d, perception=FakePerception(d, lambda t: mk_est(t, "mirror", 0.3, 0.0, 0.6)),
                 controller=StubController(), land_retry_s=0.5)
    lands = [t for t, c in d.sent if c == "land"]
    assert len(lands) == 2 and res.landed
    assert lands[1] - lands[0] == pytest.approx(0.5, abs=DT + 1e-9)
    assert not any(rc != (0, 0, 0, 0) for t, rc in d.rcs if t > lands[0])  # no rc while landing


class RefusingLand(FakeDrone):
    """Every land refused; the drone stays up."""

    def command(self, text, timeout_s=None):
        if text.split()[0] == "land":
            self.sent.append((self.t, text))
            self.t += 0.05
            return Reply(text, "error", 0.05)
        return super().command(text, timeout_s)


def test_land_retries_then_rc_descent_then_gives_up_in_ticks():
    from mirrorbench.flight.failsafe import RC_DESCENT, RC_DESCENT_S

    d = RefusingLand()
    P = StrategyParams()
    res, s = fly(d, perception=FakePerception(d, lambda t: mk_est(t, "mirror", 0.3, 0.0, 0.6)),
                 controller=StubController())
    lands = [t for t, c in d.sent if c == "land"]
    assert np.allclose(np.diff(lands[:P.land_retries + 1]), P.land_retry_s, atol=DT + 0.06)
    descent = [t for t, rc in d.rcs if rc[2] < 0]
    assert descent and descent[0] >= lands[P.land_retries] - 1e-9
    assert max(rc[2] for _, rc in d.rcs if rc[2] < 0) >= RC_DESCENT[2]
    # land keeps being re-sent while descending, and the landing ends (not landed) in bounded time
    assert len(lands) > P.land_retries + 3
    assert res.end_reason == "land_retries_exhausted" and not res.landed
    assert descent[-1] - descent[0] == pytest.approx(RC_DESCENT_S, abs=2 * DT + 0.1)


def test_kill_key_during_the_rc_descent_stops_the_motors():
    """The kill key is read every tick: the landing's rc descent is no loop it cannot break."""
    import time

    r, w = os.pipe()

    def press():  # the key, and (fake time runs far faster than the wall clock) until it is read
        os.write(w, b" ")
        t_end = time.monotonic() + 5.0
        while s.supervisor.kill is None and time.monotonic() < t_end:
            time.sleep(0.005)

    try:
        d = RefusingLand(hooks={12.0: press})
        s = LandingStrategy(d, FakePerception(d, lambda t: mk_est(t, "mirror", 0.3, 0.0, 0.6)), StubController(),
                            StrategyParams(), kill_keys=b" ", key_fd=r)
        res = s.run()
    finally:
        os.close(r)
        os.close(w)
    t_em = t_of(d, "emergency")
    assert any(rc[2] < 0 for t, rc in d.rcs if t_em - 1.0 < t < t_em)  # it was descending with rc
    assert res.end_reason == "killed"
    assert 12.0 <= t_em <= 12.0 + 2 * DT + 0.2
    assert not [c for t, c in d.sent if t > t_em]  # nothing after the emergency
    assert res.interrupted and res.exit_code == 130
    assert any(f[1] == "killed:kill_key" for f in res.failsafes)


def test_second_sigint_sends_emergency():
    d = FakeDrone(hooks={3.0: lambda: os.kill(os.getpid(), signal.SIGINT)})
    # the first SIGINT lands; land is refused here so the drone is still up at the second one
    d.replies["land"] = "error"
    d.hooks[3.35] = lambda: os.kill(os.getpid(), signal.SIGINT)
    res, _ = fly(d)
    assert res.interrupted and res.exit_code == 130
    assert t_of(d, "land") == pytest.approx(3.0, abs=DT + 1e-9)
    assert t_of(d, "emergency") == pytest.approx(3.35, abs=DT + 1e-9)
    assert d.names()[-1] == "emergency"


def test_steps_and_phase_times_are_consistent():
    d = FakeDrone()
    res, _ = fly(d, perception=FakePerception(d, lambda t: mk_est(t, "mirror", 0.3, 0.0, 0.6)),
                 controller=StubController())
    st = res.steps_s
    assert res.end_reason == "nominal"
    assert sum(st.values()) == pytest.approx(res.duration_s)
    assert st["step1_s"] == pytest.approx(0.0)  # seen in the top view from the start
    assert all(math.isfinite(v) and v >= 0 for v in st.values())


class DeadLink(FakeDrone):
    """The link dies in flight: every command and rc raises from t = 2 s on."""

    def command(self, text, timeout_s=None):
        if self.t >= 2.0:
            raise OSError("network is unreachable")
        return super().command(text, timeout_s)

    def rc(self, lr, fb, ud, yaw):
        if self.t >= 2.0:
            raise OSError("network is unreachable")
        super().rc(lr, fb, ud, yaw)


def test_a_dead_link_ends_the_flight_in_bounded_time():
    d = DeadLink()
    res, _ = fly(d)
    assert not res.landed and d.t < 60.0
    assert res.end_reason.startswith("exception:OSError")
