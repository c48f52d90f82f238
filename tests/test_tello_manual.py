"""`fly --tello --manual` against the emulator on loopback with our client: a pilot thread types
into a pipe (the bytes a terminal sends: arrows as escape sequences), read by the kill switch's
key reader; what reaches the emulator (its command log) and where it flies (its true pose) are
checked: the take-off by key, rc moving the drone, the hand-over refused while the marker is not
in view and accepted once it is, a manual key taking control back within one control tick, the
autonomous landing, q landing, the kill key's emergency."""

from __future__ import annotations

import argparse
import json
import os
import threading
import time

import pytest
from tello_helpers import FAST, LOOPBACK, ROOT, emulator, emulator_log, write_params

from mirrorbench.flight.keys import ManualParams
from mirrorbench.flight.tello_fly import fly_tello

pytestmark = pytest.mark.realtime

SCENE = ROOT / "scenes" / "table1_indoor.toml"
#: On the floor 0.7 m behind the marker and 0.8 m to its right: out of both views after take-off.
BESIDE = {"rig.distance_m": 0.7, "rig.lateral_m": 0.8, "rig.height_m": 1.2}
LEFT, UP, W = b"\x1b[D", b"\x1b[A", b"w"
SPEED = ManualParams().rc_speed
#: Within this of the key (emulator clock) its command must be on the wire.
WIRE_S = 0.2


class Pilot:
    """Runs ``steps(p)`` in a thread once the emulator is up; ``p.key(b)`` types, ``p.wait(pred)``
    waits for an emulator log row, ``p.hold(b, s)`` types a key's auto-repeat for ``s`` s; ``t``:
    {name: emulator time}, ``pos``: {name: true world position}."""

    def __init__(self, steps):
        self.steps, self.t, self.pos, self.error = steps, {}, {}, None
        self.r, self.w = os.pipe()
        self._stop = threading.Event()

    def start(self, emu):
        self.emu = emu
        self._th = threading.Thread(target=self._run, daemon=True)
        self._th.start()

    def _run(self):
        try:
            self.steps(self)
        except Exception as e:  # noqa: BLE001 - reported by the test
            self.error = e

    def key(self, b, name=None):
        if self._stop.is_set():
            raise RuntimeError("stopped")
        if name:
            self.t[name] = self.emu.now()
        os.write(self.w, b)

    def hold(self, b, seconds, every=0.05):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.key(b)
            time.sleep(every)

    def wait(self, pred, timeout=30.0):
        end, i = time.monotonic() + timeout, 0
        while time.monotonic() < end and not self._stop.is_set():
            rows = self.emu._rows
            n = len(rows)
            if any(pred(r) for r in rows[i:n]):
                return
            i = n
            time.sleep(0.005)
        raise TimeoutError("the emulator never logged what the pilot waited for")

    def where(self, name):
        self.pos[name] = self.emu.vehicle.T_world_body()[:3, 3].copy()

    def stop(self):
        self._stop.set()
        self._th.join(timeout=5)
        os.close(self.r)
        os.close(self.w)


def _is(event, text):
    return lambda r: r["event"] == event and r["text"] == text


def _fly(tmp_path, steps, overrides=BESIDE):
    params = write_params(tmp_path / "p.toml", {"controller.name": "cascade", "strategy.takeoff_timeout_s": 4.0})
    out, pilot = tmp_path / "f", Pilot(steps)
    with emulator(tmp_path, frames="synthetic", scale=0.5, fps=15, dynamics=FAST, overrides=overrides) as emu:
        args = argparse.Namespace(host=LOOPBACK, params=str(params), unvalidated=False, dry_run=False, out=str(out),
                                  scene=str(SCENE), controller=None, cmd_port=emu.cfg.cmd_port,
                                  state_port=emu.cfg.state_port, video_port=emu.cfg.video_port, local_ip=LOOPBACK,
                                  manual=True, key_fd=pilot.r)
        pilot.start(emu)
        try:
            code = fly_tello(args)
        finally:
            pilot.stop()
        time.sleep(0.3)
    assert pilot.error is None, repr(pilot.error)
    s = json.loads((out / "summary.json").read_text())
    log = emulator_log(emu)
    return code, s, log[log.event.isin(["cmd", "rc"])], pilot


def _takeoff(p):
    p.wait(_is("cmd", "streamon"))
    time.sleep(0.5)
    p.key(b"l", "l_ground")
    time.sleep(0.3)
    p.key(b"e", "e")
    p.wait(_is("reply", "takeoff -> ok"))
    time.sleep(0.5)


def test_takeoff_rc_handover_refused_then_accepted_take_back_and_the_autonomous_landing(tmp_path):
    def steps(p):
        _takeoff(p)
        p.key(b"l", "l_unseen")
        time.sleep(0.3)
        p.where("before_left")
        p.hold(LEFT, 2.2)
        time.sleep(0.6)
        p.where("after_left")
        p.key(b"l", "l1")
        time.sleep(0.6)
        p.key(W, "back")  # during the autonomous approach: takes control back
        time.sleep(1.5)
        p.key(b"l", "l2")

    code, s, cmds, p = _fly(tmp_path, steps)
    said = [e["text"] for e in s["events"] if e["text"].startswith("manual: ")]
    assert "manual: hand-over refused: on the ground: take off first (e)" in said
    assert any(x.startswith("manual: hand-over refused: marker not in view") for x in said), said
    # nothing flew before e; takeoff once, on the key
    assert not (cmds.text == "takeoff").loc[cmds.t_sim_s < p.t["e"]].any()
    t_to = cmds.loc[cmds.text == "takeoff", "t_sim_s"]
    assert len(t_to) == 1 and 0 <= t_to.iloc[0] - p.t["e"] <= WIRE_S
    # the left arrow: rc left at the manual speed, and the drone flew left (world y is left)
    d = p.pos["after_left"] - p.pos["before_left"]
    assert d[1] > 0.6 and abs(d[0]) < 0.2 and abs(d[2]) < 0.15, d
    assert (cmds.text == f"rc -{SPEED} 0 0 0").sum() >= 20
    # the refusals sent nothing: between take-off and the first hand-over only the keys' rc went out
    window = cmds[(cmds.t_sim_s > t_to.iloc[0]) & (cmds.t_sim_s < p.t["l1"])]
    assert set(window.text) <= {"rc 0 0 0 0", f"rc -{SPEED} 0 0 0"}
    # accepted: the strategy commands (rc other than the keys') within a tick or two of l
    auto = cmds[(cmds.t_sim_s > p.t["l1"]) & (cmds.t_sim_s < p.t["back"])]
    strategy = auto[~auto.text.isin(["rc 0 0 0 0", f"rc 0 0 {SPEED} 0"])]
    assert len(strategy) >= 3 and strategy.t_sim_s.iloc[0] - p.t["l1"] <= 2 * WIRE_S
    # taken back within one control tick: at most one rc (the tick under way) before the key's rc,
    # then only the key's rc and zeros until the next l -- no strategy command
    after = cmds[(cmds.t_sim_s > p.t["back"]) & (cmds.t_sim_s < p.t["l2"])]
    first = after.index[after.text == f"rc 0 0 {SPEED} 0"][0]
    print(f"taken back: {len(after.loc[:first]) - 1} rc before the key's, "
          f"{1000 * (after.t_sim_s[first] - p.t['back']):.0f} ms after the key")
    assert len(after.loc[:first]) <= 2 and after.t_sim_s[first] - p.t["back"] <= WIRE_S
    assert set(after.loc[first:].text) <= {f"rc 0 0 {SPEED} 0", "rc 0 0 0 0"}
    # handed over again: the autonomous landing lands (nominal), and only then
    assert s["landed"] and s["end_reason"] == "nominal" and code == 0 and s["manual"], said[-4:]
    lands = cmds[cmds.text == "land"]
    assert len(lands) and lands.t_sim_s.iloc[0] > p.t["l2"]
    assert sum(x.startswith("manual: hand-over: autonomous landing") for x in said) == 2
    assert sum(x.startswith("manual: control taken back (w)") for x in said) == 1


def test_up_key_climbs_and_q_lands_at_once(tmp_path):
    def steps(p):
        _takeoff(p)
        p.where("a")
        p.hold(W, 1.5)
        time.sleep(0.5)
        p.where("b")
        p.key(b"q", "q")

    code, s, cmds, p = _fly(tmp_path, steps)
    assert p.pos["b"][2] - p.pos["a"][2] > 0.2  # w climbs
    t_land = cmds.loc[cmds.text == "land", "t_sim_s"]
    assert len(t_land) and 0 <= t_land.iloc[0] - p.t["q"] <= WIRE_S
    assert set(cmds[cmds.t_sim_s > t_land.iloc[0]].text) <= {"land", "rc 0 0 0 0"}
    assert s["landed"] and s["end_reason"] == "manual_land" and code == 0


def test_the_kill_key_sends_emergency_in_manual_flight(tmp_path):
    def steps(p):
        _takeoff(p)
        p.hold(UP, 0.5)
        p.key(b" ", "kill")

    code, s, cmds, p = _fly(tmp_path, steps)
    t_em = cmds.loc[cmds.text == "emergency", "t_sim_s"]
    assert len(t_em) == 1 and 0 <= t_em.iloc[0] - p.t["kill"] <= WIRE_S
    assert not len(cmds[cmds.t_sim_s > t_em.iloc[0]])  # motors off: nothing more
    assert code == 130 and s["end_reason"] == "killed"
    assert (cmds.text == f"rc 0 {SPEED} 0 0").any()
