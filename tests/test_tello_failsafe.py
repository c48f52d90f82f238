"""The kill switch and the failsafes of `fly --tello`, against the emulator on loopback with our
client: a late or lost reply to every command `fly --tello` sends still ends on the ground with
`land` sent; a kill key / SIGINT / SIGTERM at any state puts `emergency` or `land` on the wire
within 0.2 s (emulator clock); a SIGKILLed flying process leaves the emulator to land itself
within 15 s; a hung application's keepalive stops; 10 % of the replies dropped still lands; after
`land` only the application's own commands reach the drone."""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from tello_helpers import FAST, LOOPBACK, ROOT, emulator, emulator_log, write_params

from mirrorbench.flight.tello_fly import fly_tello

#: The emulated drone runs in wall-clock time over UDP (loopback, or namespaces the test makes).
pytestmark = pytest.mark.realtime

SCENE = ROOT / "scenes" / "table1_indoor.toml"
#: On the floor with the marker 0.7 m ahead: takeoff, climb, top view at once, a short landing.
NEAR = {"rig.distance_m": 0.7, "rig.lateral_m": 0.0, "rig.height_m": 1.2}
#: Within this of the trigger (emulator clock) `land` / `emergency` must be on the wire.
WIRE_S = 0.2


def _args(emu, params, out, **kw):
    a = dict(host=LOOPBACK, params=str(params), unvalidated=False, dry_run=False, out=str(out), scene=str(SCENE),
             controller=None, cmd_port=emu.cfg.cmd_port, state_port=emu.cfg.state_port,
             video_port=emu.cfg.video_port, local_ip=LOOPBACK)
    a.update(kw)
    return argparse.Namespace(**a)


def _fly(tmp_path, faults=(), overrides=None, params=None, fault_seed=0, **kw):
    """One `fly --tello` (cascade) from the floor near the marker; (exit code, summary, emulator log, sdk log)."""
    params = params or write_params(tmp_path / "p.toml", {"controller.name": "cascade",
                                                          "strategy.takeoff_timeout_s": 4.0, **(overrides or {})})
    out = tmp_path / "f"
    with emulator(tmp_path, faults=list(faults), frames="synthetic", scale=0.5, fps=15, dynamics=FAST,
                  overrides=NEAR, fault_seed=fault_seed) as emu:
        trig = kw.pop("trigger", None)
        if trig is not None:
            trig.start(emu)
        try:
            rc = fly_tello(_args(emu, params, out, **kw))
        finally:
            if trig is not None:
                trig.stop()
        time.sleep(0.3)  # let the drone's last motion end in the log
    s = json.loads((out / "summary.json").read_text())
    sdk_log = [json.loads(ln) for ln in (out / "sdk.jsonl").read_text().splitlines()]
    return rc, s, emulator_log(emu), sdk_log


def _cmds(log):
    return log[log.event.isin(["cmd", "rc"])]


def _check_ends_landed(s, log, sdk_log):
    """On the floor, and if it ever flew: land sent, and after the first land nothing but land
    (and the rc 0 0 0 0 that goes before a re-sent land): no keepalive, no other command."""
    ev = [e["text"] for e in s["events"]]
    assert log.iloc[-1]["mode"] == "landed", ev[-12:]
    flew = (log["mode"] != "landed").any() and (log["mode"] != "booting").any()
    cmds = _cmds(log)
    if not flew:
        return cmds
    assert s["landed"], ev[-12:]
    lands = cmds[(cmds.event == "cmd") & (cmds.text == "land")]
    assert len(lands), "flew, and no land was sent"
    after = cmds[cmds.t_sim_s > lands.t_sim_s.iloc[0]]
    assert set(after.text) <= {"land", "rc 0 0 0 0", "emergency"}, set(after.text)
    t_land = next(r["t"] for r in sdk_log if r["event"] == "cmd" and r["text"] == "land")
    assert not [r for r in sdk_log if r["event"] == "keepalive" and r["t"] > t_land]
    return cmds


# --------------------------------------------------------------------------- late / lost replies
@pytest.mark.parametrize("kind", ["drop_reply", "delay_reply"])
@pytest.mark.parametrize("cmd", ["command", "port", "streamon", "takeoff", "move", "land"])
def test_a_late_or_lost_reply_to_any_command_ends_landed(tmp_path, cmd, kind):
    """Every command `fly --tello` sends (rc has no reply): its reply dropped, or held back 20 s
    (past every timeout). The flight ends on the floor, with land sent if it flew."""
    fault = f"{kind}:cmd={cmd},n=1" + (",s=20" if kind == "delay_reply" else "")
    rc, s, log, sdk_log = _fly(tmp_path, [fault])
    ev = [e["text"] for e in s["events"]]
    assert (log.event == "fault").any(), "the fault never hit"
    cmds = _check_ends_landed(s, log, sdk_log)
    if cmd == "takeoff":  # a lost takeoff reply is answered with land, never a second takeoff
        assert s["end_reason"] == "reply_lost:takeoff" and rc == 3, ev[-10:]
        assert (cmds.text == "takeoff").sum() == 1
    if cmd == "move":
        assert (cmds.text.str.match(r"^(go|forward|back|left|right|up|down) ")).sum() == 1  # never re-sent
    print(cmd, kind, "->", s["end_reason"], rc)


def _seeds_with_drops(n, k=6, p=0.1):
    """The first n fault seeds whose first k reply draws (a flight has about 6 replies: command,
    port, streamon, takeoff, the move, land) drop at least one reply at probability p."""
    import random

    out, seed = [], 0
    while len(out) < n:
        rng = random.Random(seed)
        if any(rng.random() < p for _ in range(k)):
            out.append(seed)
        seed += 1
    return out


@pytest.mark.parametrize("seed", _seeds_with_drops(2))
def test_ten_percent_of_the_replies_dropped_still_lands(tmp_path, seed):
    rc, s, log, sdk_log = _fly(tmp_path, ["drop_reply:p=0.1"], fault_seed=seed)
    hits = log[log.event == "fault"]
    assert len(hits), "no reply was dropped"
    print("dropped:", list(hits.text), "->", s["end_reason"])
    _check_ends_landed(s, log, sdk_log)


# --------------------------------------------------------------------------- the kill switch
class Trigger:
    """Runs ``action()`` once the emulator logged a row matching ``pred`` (polled every 5 ms),
    ``after_s`` later; ``t`` is the emulator time it ran at. ``then``: (delay, action) pairs after it."""

    def __init__(self, pred, action, after_s=0.0, then=()):
        self.pred, self.action, self.after_s, self.then = pred, action, after_s, list(then)
        self.t, self.t_then = None, []
        self._stop = threading.Event()

    def start(self, emu):
        self.emu = emu
        self._th = threading.Thread(target=self._run, daemon=True)
        self._th.start()

    def _run(self):
        i = 0
        while not self._stop.wait(0.005):
            rows = self.emu._rows
            n = len(rows)
            if any(self.pred(r) for r in rows[i:n]):
                break
            i = n
        else:
            return
        if self._stop.wait(self.after_s):
            return
        self.t = self.emu.now()
        self.action()
        for delay, fn in self.then:
            if self._stop.wait(delay):
                return
            self.t_then.append(self.emu.now())
            fn()

    def stop(self):
        self._stop.set()
        self._th.join(timeout=2)


def _kill_self(sig):
    return lambda: os.kill(os.getpid(), sig)


def _first_after(log, t, texts):
    c = log[(log.event == "cmd") & log.text.isin(texts) & (log.t_sim_s >= t)]
    return c.t_sim_s.iloc[0] - t if len(c) else float("inf")


def _is(event, text=None, prefix=None):
    def pred(r):
        return r["event"] == event and (text is None or r["text"] == text) and (
            prefix is None or r["text"].startswith(prefix))
    return pred


STATES = {  # when the signal comes: (row to wait for, then how long)
    "takeoff": (_is("cmd", "takeoff"), 0.05),            # the takeoff's reply awaited
    "flying": (_is("reply", "takeoff -> ok"), 1.0),      # climbing / acquiring
    "move": (_is("cmd", prefix="go "), 0.05),            # the final displacement's reply awaited
    "landing": (_is("cmd", "land"), 0.3),                # land already sent
}


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("state", list(STATES))
def test_a_signal_at_any_state_puts_land_on_the_wire_within_0p2s_and_ends_landed(tmp_path, state, sig):
    pred, after = STATES[state]
    trig = Trigger(pred, _kill_self(getattr(signal, sig)), after_s=after)
    rc, s, log, sdk_log = _fly(tmp_path, trigger=trig)
    assert trig.t is not None, "the state never came"
    dt = _first_after(log, trig.t, ["land"])
    print(state, sig, f"land on the wire {1000 * dt:.0f} ms after the signal; end {s['end_reason']}")
    assert dt <= WIRE_S
    _check_ends_landed(s, log, sdk_log)
    assert rc == 130 and s["landed"]


def test_a_second_ctrl_c_sends_emergency_within_0p2s_and_nothing_after(tmp_path):
    pred, after = STATES["flying"]
    trig = Trigger(pred, _kill_self(signal.SIGINT), after_s=after, then=[(0.15, _kill_self(signal.SIGINT))])
    rc, s, log, _ = _fly(tmp_path, trigger=trig)
    assert len(trig.t_then) == 1
    assert _first_after(log, trig.t, ["land"]) <= WIRE_S
    dt = _first_after(log, trig.t_then[0], ["emergency"])
    assert dt <= WIRE_S, dt
    cmds = _cmds(log)
    t_em = cmds.loc[cmds.text == "emergency", "t_sim_s"].iloc[0]
    assert not len(cmds[cmds.t_sim_s > t_em])  # motors off: nothing more is sent
    assert rc == 130 and s["end_reason"] == "interrupted"
    assert "killed:second_interrupt" in [f["reason"] for f in s["failsafes"]]
    assert log.iloc[-1]["mode"] == "landed"


@pytest.mark.parametrize("state", ["takeoff", "flying", "move"])
def test_the_kill_key_sends_emergency_within_0p2s(tmp_path, state):
    r, w = os.pipe()
    pred, after = STATES[state]
    trig = Trigger(pred, lambda: os.write(w, b" "), after_s=after)
    try:
        rc, s, log, _ = _fly(tmp_path, trigger=trig, key_fd=r)
    finally:
        os.close(r)
        os.close(w)
    dt = _first_after(log, trig.t, ["emergency"])
    print(state, f"emergency on the wire {1000 * dt:.0f} ms after the key")
    assert dt <= WIRE_S
    cmds = _cmds(log)
    t_em = cmds.loc[cmds.text == "emergency", "t_sim_s"].iloc[0]
    assert not len(cmds[cmds.t_sim_s > t_em])
    assert rc == 130 and s["end_reason"] == "killed"
    assert log.iloc[-1]["mode"] == "landed"


def test_kill_key_option_is_checked():
    from mirrorbench.errors import InputError
    from mirrorbench.flight.failsafe import kill_key_bytes

    assert kill_key_bytes(None) == kill_key_bytes("space") == b" "
    assert set(kill_key_bytes("k")) == {ord("k"), ord("K")}
    with pytest.raises(InputError, match="kill-key"):
        kill_key_bytes("enter")


# --------------------------------------------------------------------------- a dead or hung client
def test_sigkill_of_the_flying_process_leaves_the_emulator_to_land_within_15s(tmp_path):
    """`mirrorbench fly --tello` in its own process, SIGKILLed while flying: nothing more is sent
    (no keepalive can outlive the process) and the Tello's 15 s no-command auto-land brings it down."""
    params = write_params(tmp_path / "p.toml", {"controller.name": "cascade"})
    with emulator(tmp_path, frames="synthetic", scale=0.5, fps=15, dynamics=FAST, overrides=NEAR) as emu:
        c = emu.cfg
        argv = [sys.executable, "-m", "mirrorbench.cli", "fly", "--tello", "--host", LOOPBACK, "--local-ip", LOOPBACK,
                "--cmd-port", c.cmd_port, "--state-port", c.state_port, "--video-port", c.video_port,
                "--params", params, "--scene", SCENE, "--out", tmp_path / "f"]
        proc = subprocess.Popen([str(a) for a in argv], cwd=ROOT, stdin=subprocess.DEVNULL,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            t_end = time.monotonic() + 90
            while time.monotonic() < t_end and not any(r["event"] == "reply" and r["text"] == "takeoff -> ok"
                                                       for r in list(emu._rows)):
                assert proc.poll() is None, proc.communicate()[1][-2000:]
                time.sleep(0.05)
            time.sleep(0.5)
            t_kill = emu.now()
            proc.kill()
            proc.wait(10)
            while time.monotonic() < t_end and emu.vehicle.mode != "landed":
                time.sleep(0.1)
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.communicate()
    log = emulator_log(emu)
    note = log[log.text.str.startswith("auto_land: no command")]
    assert len(note) == 1, "the emulator did not land by itself"
    last = _cmds(log).t_sim_s.max()
    assert last <= t_kill + 0.05  # nothing from the dead process
    print(f"auto-land {note.t_sim_s.iloc[0] - t_kill:.1f} s after SIGKILL")
    assert note.t_sim_s.iloc[0] - t_kill <= 15.0 + 0.3  # 15 s after its last command (physics at 200 Hz)
    assert log.iloc[-1]["mode"] == "landed"


def test_the_keepalive_of_a_hung_application_stops_so_the_tello_lands_itself(tmp_path):
    """The application sends one rc after takeoff and then nothing (its loop hangs): the keepalive
    re-sends (rc 0 0 0 0 after rc_stall_s) for keepalive_max_silence_s only, then the drone's own
    no-command auto-land (3 s here, 15 s on a Tello) takes over."""
    from mirrorbench.flight import sdk
    from mirrorbench.flight.tello_client import KEEPALIVE_MAX_SILENCE_S, TelloLink

    assert KEEPALIVE_MAX_SILENCE_S <= 5.0 < sdk.AUTO_LAND_NO_COMMAND_S  # well under the Tello's 15 s
    with emulator(tmp_path, dynamics={**FAST, "auto_land_no_cmd_s": 3.0}) as emu:
        link = TelloLink(LOOPBACK, emu.cfg.cmd_port, emu.cfg.state_port, emu.cfg.video_port, local_ip=LOOPBACK,
                         keepalive_max_silence_s=1.5)
        link.open()
        try:
            assert link.command("command").ok
            link.keepalive_enabled = True
            assert link.command("takeoff", timeout_s=20).ok
            link.rc(0, 10, 0, 0)
            t_app = emu.now()
            t_end = time.monotonic() + 15
            while time.monotonic() < t_end and emu.vehicle.mode != "landed":
                time.sleep(0.1)
        finally:
            link.close()
    log = emulator_log(emu)
    rcs = log[(log.event == "rc") & (log.t_sim_s > t_app + 0.01)]
    assert len(rcs) >= 2 and set(rcs.text) >= {"rc 0 0 0 0"}  # kept alive, then zeroed
    assert 1.5 - 0.5 - 0.15 <= rcs.t_sim_s.max() - t_app <= 1.5  # every 0.5 s, then silent
    note = log[log.text.str.startswith("auto_land: no command")]
    assert len(note) == 1 and note.t_sim_s.iloc[0] - rcs.t_sim_s.max() == pytest.approx(3.0, abs=0.3)
    assert any(r["event"] == "keepalive_stopped" for r in link.log)


@pytest.mark.netns
def test_sigkill_of_a_stock_djitellopy_script_in_flight_leaves_the_emulator_to_land_within_15s(tmp_path):
    """The same with the stock djitellopy 2.5.0 (it has no keepalive of its own): the emulator runs
    as 192.168.10.1 in one network namespace, the script in another; both are removed after."""
    from tello_netns import DRONE_IP, drone_and_laptop, popen_in, require_netns, stop

    require_netns()
    djt = ROOT / ".venv-djitellopy" / "bin" / "python"
    if not djt.exists():
        pytest.fail(f"{djt} missing: run `make djitellopy-venv` (`make test` and `make setup` do)")
    import pandas as pd

    with drone_and_laptop() as (ns_drone, ns_laptop):
        emu = popen_in(ns_drone, [sys.executable, "-m", "mirrorbench.cli", "tello-sim", "--host", DRONE_IP,
                                  "--frames", "synthetic", "--fps", "5", "--log", tmp_path / "emu"],
                       cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            time.sleep(2.0)
            assert emu.poll() is None, emu.communicate()[1]
            client = popen_in(ns_laptop, [djt, ROOT / "tests" / "djitellopy_flying.py"], cwd=tmp_path,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            try:
                line = client.stdout.readline()  # blocks until airborne (or the script dies)
                assert line.startswith("flying"), client.communicate(timeout=10)[1][-2000:]
                time.sleep(1.0)
                t_kill = time.time()
                os.killpg(client.pid, signal.SIGKILL)
                client.wait(10)
                time.sleep(15.0 + 6.0)  # the auto-land, then the descent
            finally:
                stop(client, timeout=5)
        finally:
            stop(emu)
    log = pd.read_parquet(tmp_path / "emu" / "emulator.parquet")
    note = log[log.text.str.startswith("auto_land: no command")]
    assert len(note) == 1, "the emulator did not land by itself"
    last_cmd = log.loc[log.event.isin(["cmd", "rc"]), "t_wall_s"].max()
    assert last_cmd <= t_kill + 0.05
    dt = note.t_wall_s.iloc[0] - t_kill
    print(f"auto-land {dt:.1f} s after SIGKILL of djitellopy")
    assert dt <= 15.0 + 0.3
    assert log.iloc[-1]["mode"] == "landed"


def test_the_exit_path_sends_rc_0_then_land_when_the_interpreter_exits_mid_flight(tmp_path):
    """A process that installed the supervisor and exits while the drone flies (here: SystemExit
    with no landing): its atexit hook sends rc 0 0 0 0, then land."""
    script = f"""
import sys
sys.path.insert(0, {str(ROOT)!r})
from mirrorbench.flight.failsafe import CommandChannel, Lander, Supervisor
from mirrorbench.flight.strategy import StrategyParams
from mirrorbench.flight.tello_client import TelloClient
c = TelloClient("{LOOPBACK}", {{cmd}}, {{state}}, {{video}}, local_ip="{LOOPBACK}")
assert c.connect().ok
assert c.command("takeoff", 20).ok
c.rc(0, 20, 0, 0)
chan = CommandChannel(c)
sup = Supervisor(chan, Lander(chan, c, StrategyParams()))
sup.install()
raise SystemExit(5)
"""
    with emulator(tmp_path, dynamics=FAST) as emu:
        c = emu.cfg
        code = script.format(cmd=c.cmd_port, state=c.state_port, video=c.video_port)
        r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=60)
        t_end = time.monotonic() + 15
        while time.monotonic() < t_end and emu.vehicle.mode != "landed":
            time.sleep(0.1)
    assert r.returncode == 5, r.stderr[-2000:]
    log = emulator_log(emu)
    cmds = _cmds(log).text.tolist()
    assert cmds[-2:] == ["rc 0 0 0 0", "land"], cmds[-5:]
    assert log.iloc[-1]["mode"] == "landed"


def test_key_input_reads_single_keys_from_a_terminal():
    """A terminal is put in cbreak mode (one key at a time, no Enter) and restored after."""
    import pty
    import termios

    from mirrorbench.flight.failsafe import key_input

    master, slave = pty.openpty()
    try:
        before = termios.tcgetattr(slave)
        with open(os.dup(slave), "rb", buffering=0) as stream:
            with key_input(stream) as fd:
                assert fd is not None
                assert not termios.tcgetattr(fd)[3] & termios.ICANON
                os.write(master, b" ")
                assert os.read(fd, 8) == b" "  # no newline needed
            assert termios.tcgetattr(slave) == before
    finally:
        os.close(master)
        os.close(slave)
    with open(os.devnull, "rb") as null, key_input(null) as fd:
        assert fd is None  # not a terminal or a pipe: no keys
