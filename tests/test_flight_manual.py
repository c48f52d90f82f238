"""Manual flight and the hand-over (`fly --sim --manual`, :mod:`mirrorbench.flight.manual`) with a
scripted pilot in simulation (synthetic frames, lock-step time: seconds per flight), and the key
decoding, the held-key timing (:mod:`mirrorbench.flight.keys`) and the command line's refusals."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mirrorbench.cli import main
from mirrorbench.config.scene import load_scene
from mirrorbench.errors import InputError
from mirrorbench.flight.keys import HeldKeys, KeyDecoder, KeyQueue, ManualParams, check_kill_key
from mirrorbench.flight.manual import fly_simulation_manual
from mirrorbench.flight.params import FlightParams
from mirrorbench.flight.simflight import QUICK_OVERRIDES

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes" / "table1_indoor.toml"
SPEED = ManualParams().rc_speed


def params(**over):
    return FlightParams().with_overrides({**QUICK_OVERRIDES, "fidelity.frames": "synthetic",
                                          "controller.name": "cascade", **over})


def hold(key, t0, dur, every=0.05):
    """A held key as a terminal sends it: a press, then repeats every ``every`` s."""
    return [(round(t0 + i * every, 6), key) for i in range(int(round(dur / every)) + 1)]


def fly(tmp_path, script, **over):
    """One `fly --sim --manual` with ``script``: (summary, log, the said lines, the keys' t0 on the sim clock)."""
    keys, said = KeyQueue(script), []
    s = fly_simulation_manual(load_scene(SCENE), params(**over), 0, tmp_path, keys=keys, say=said.append, plot=False)
    return s, pd.read_parquet(tmp_path / "flight.parquet"), said, keys._t0


def rc_of(df):
    return list(zip(df.rc_lr, df.rc_fb, df.rc_ud, df.rc_yaw))


# --------------------------------------------------------------------------- the whole story
def test_takeoff_refusals_handover_take_back_and_the_autonomous_landing(tmp_path):
    """On the floor with the marker 1.5 m to the left (out of every view): l is refused on the
    ground, e takes off, l is refused (marker not in view), the left arrow flies left until the
    marker is in view, l hands over, the back arrow takes control back on the tick that sees it
    (no strategy rc after), l hands over again and the autonomous landing lands on the marker."""
    script = ([(0.2, "l"), (0.5, "e"), (5.0, "l")] + hold("left", 5.5, 3.0)
              + [(9.0, "l")] + hold("down", 10.5, 0.5) + [(13.0, "l"), (90.0, "q")])
    s, df, said, k0 = fly(tmp_path, script, **{"start.airborne": False, "start.lateral_m": 1.5})
    ev = [e["text"] for e in s["events"]]
    t = df.t_sim_s - k0  # the script's clock
    # refusals, with the reason on the screen, and nothing sent for them
    assert said.count("hand-over refused: on the ground: take off first (e)") == 1
    assert any(x.startswith("hand-over refused: marker not in view (seen in 0 of the last") for x in said), said
    assert df.loc[t < 0.5, "state_h_cm"].max() <= 10 and not (df.loc[t < 0.5, "sdk_cmd"] == "takeoff").any()
    # the take-off by key, and the drone stayed in manual flight (hovering) until the hand-over
    assert (df.sdk_cmd == "takeoff").sum() == 1 and df.loc[(t > 4.5) & (t < 5.5), "true_wz_m"].min() > 0.8
    before = df[(t >= 5.4) & (t <= 5.5)].iloc[-1]
    after = df[(t >= 9.0)].iloc[0]
    assert after.true_wy_m - before.true_wy_m > 0.8  # the left arrow flew left (world y is left)
    assert abs(after.true_wx_m - before.true_wx_m) < 0.15
    assert set(df.loc[(t >= 5.5) & (t < 8.5), "phase"]) == {"manual"}
    # the first hand-over: accepted on the tick that saw the key (acquire passes at once)
    i1 = df.index[df.event.str.contains("phase manual -> acquire")][0]
    assert df.t_sim_s[i1] - k0 == pytest.approx(9.0, abs=0.11)
    assert "approach" in df.event[i1] and df.phase[i1 + 1].startswith("approach")
    # the take-back: the rc of the tick that saw the key is the key's, and none of the strategy's after
    tb = df.index[df.event.str.contains("taken back")]
    assert len(tb) == 1 and df.t_sim_s[tb[0]] - k0 == pytest.approx(10.5, abs=0.11)
    assert df.phase[tb[0]] != "manual" and rc_of(df.loc[[tb[0]]]) == [(0, -SPEED, 0, 0)]
    i2 = df.index[df.event.str.contains("phase manual -> acquire")][1]
    manual = df.loc[tb[0]:i2 - 1]
    assert set(rc_of(manual)) == {(0, -SPEED, 0, 0), (0, 0, 0, 0)}
    assert (manual.sdk_cmd == "").all()
    assert df.t_sim_s[i2] - k0 == pytest.approx(13.0, abs=0.11)
    # the autonomous landing after the second hand-over lands on the marker
    assert s["landed"] and s["end_reason"] == "nominal" and s["exit_code"] == 0 and s["manual"], ev[-8:]
    assert s["landing_error_m"] < 0.15
    assert s["t0_sim_s"] == pytest.approx(df.t_sim_s[i2])  # the landing's clock starts at the last hand-over
    assert sum("hand-over: autonomous landing" in x for x in said) == 2
    assert not (t >= 90.0).any()  # landed long before the scripted q


def test_every_key_moves_the_drone_its_way_and_q_lands(tmp_path):
    """Hovering: each rc key held 1.5 s moves the true drone its way (world x forward, y left, z up,
    yaw counter-clockwise); a held key's rc lasts until repeat_hold_s after its last repeat, a
    single press first_hold_s; q lands (a nominal end, exit 0)."""
    M = ManualParams()
    keys = ["up", "down", "left", "right", "w", "s", "a", "d"]
    script = [e for i, k in enumerate(keys) for e in hold(k, 1.0 + 3.0 * i, 1.5)] + [(26.0, "up"), (28.0, "q")]
    s, df, said, k0 = fly(tmp_path, script, **{"start.distance_m": 3.5, "start.height_m": 1.5})
    t = (df.t_sim_s - k0).to_numpy()
    axis = {"up": ("true_wx_m", 1), "down": ("true_wx_m", -1), "left": ("true_wy_m", 1), "right": ("true_wy_m", -1),
            "w": ("true_wz_m", 1), "s": ("true_wz_m", -1), "a": ("true_yaw_deg", 1), "d": ("true_yaw_deg", -1)}
    channel = {"up": 1, "down": 1, "left": 0, "right": 0, "w": 2, "s": 2, "a": 3, "d": 3}
    rc = np.array(rc_of(df))
    for i, k in enumerate(keys):
        t0 = 1.0 + 3.0 * i
        a, b = df[t <= t0].iloc[-1], df[t <= t0 + 2.5].iloc[-1]
        col, sign = axis[k]
        moved = {c: b[c] - a[c] for c in ("true_wx_m", "true_wy_m", "true_wz_m", "true_yaw_deg")}
        assert sign * moved[col] > (20.0 if col == "true_yaw_deg" else 0.2), (k, moved)
        others = [c for c in ("true_wx_m", "true_wy_m", "true_wz_m") if c != col]
        assert all(abs(moved[c]) < 0.5 * max(abs(moved[col]), 0.3) for c in others), (k, moved)
        held = (t >= t0 + 0.05) & (t < t0 + 1.5)
        want = np.zeros(4, int)
        want[channel[k]] = SPEED * (1 if (k in ("up", "right", "w", "d")) else -1)
        assert (rc[held] == want).all(), k
        released = (t >= t0 + 1.5 + M.repeat_hold_s + 0.1) & (t < t0 + 2.9)
        assert (rc[released] == 0).all(), k  # no key-up: the hold ran out after the last repeat
    tap = (t >= 26.0) & (t < 26.0 + M.first_hold_s - 0.01)
    assert (rc[tap][:, 1] == SPEED).all() and tap.sum() >= 5
    assert (rc[(t >= 26.0 + M.first_hold_s + 0.1) & (t < 28.0)] == 0).all()
    assert s["landed"] and s["end_reason"] == "manual_land" and s["exit_code"] == 0
    after_q = df[t >= 28.0]
    assert "phase manual -> land (q)" in after_q.event.iloc[0]  # on the tick that saw q
    assert set(after_q.phase.iloc[1:]) <= {"land", "landed"} and df.true_wz_m.iloc[-1] < 0.1
    assert not any(x.startswith("hand-over") for x in said)  # no l pressed: the strategy never flew


def test_the_kill_key_stops_the_motors_and_q_on_the_ground_quits(tmp_path):
    s, df, said, k0 = fly(tmp_path / "a", hold("up", 0.5, 1.0) + [(1.2, "space"), (5.0, "q")])
    assert s["end_reason"] == "killed" and s["exit_code"] == 130
    em = [e for e in s["events"] if e["text"].startswith("emergency sent")]
    assert [e["text"] for e in em] == ["emergency sent (kill_key)"] and "land" not in set(df.sdk_cmd)
    t_em = em[0]["t_s"] + (s["t0_sim_s"] or 0.0) - k0  # (events on the sim clock less t0)
    assert 1.2 <= t_em <= 1.31  # on the tick that saw the key
    assert df.true_mode.iloc[-1] == "landed"  # motors off: it fell (from 1.5 m: the sim calls it landed)
    s, df, said, _ = fly(tmp_path / "b", [(0.5, "q")], **{"start.airborne": False})
    assert s["end_reason"] == "aborted: quit" and s["exit_code"] == 4 and "takeoff" not in set(df.sdk_cmd)
    assert "quit (on the ground)" in said


def test_a_failsafe_landing_is_not_taken_back_by_a_key(tmp_path):
    """Low battery during manual flight lands; the arrows pressed during that landing do nothing."""
    script = hold("up", 0.5, 0.5) + hold("left", 2.0, 3.0)
    s, df, said, k0 = fly(tmp_path, script, **{"dynamics.battery_start_pct": 16.0,
                                                "dynamics.battery_flight_s": 60.0})
    assert s["end_reason"] == "low_battery" and s["landed"]
    t_fs = df.loc[df.event.str.contains("emergency_land"), "t_sim_s"].iloc[0] - k0
    assert t_fs < 2.0
    assert not df.event.str.contains("taken back").any()
    assert set(df.loc[(df.t_sim_s - k0 >= 2.0) & (df.t_sim_s - k0 < 3.0), "phase"]) == {"emergency_land"}  # still landing
    assert (df.loc[df.t_sim_s - k0 > t_fs + 0.15, "rc_lr"] == 0).all()


# --------------------------------------------------------------------------- keys
def test_key_decoder_reads_arrows_letters_and_split_sequences():
    d = KeyDecoder()
    assert d.feed(b"\x1b[A\x1b[B\x1b[C\x1b[DwSe q") == ["up", "down", "right", "left", "w", "s", "e", "space", "q"]
    assert d.feed(b"\x1bOA\x1b[1;2D") == ["up", "left"]  # application cursor mode, shift+arrow
    assert d.feed(b"\x1b") == [] and d.feed(b"[") == [] and d.feed(b"C") == ["right"]  # split across reads
    assert d.feed(b"\x1bx\n\x03") == ["esc", "x"]


def test_held_keys_time_out_without_a_key_up():
    M = ManualParams(rc_speed=40, first_hold_s=0.6, repeat_hold_s=0.3)
    h = HeldKeys(M)
    h.press("left", 0.0)
    assert h.rc(0.59) == (-40, 0, 0, 0) and h.rc(0.6) == (0, 0, 0, 0)  # a single press: first_hold_s
    repeats = [1.0 + 0.05 * i for i in range(20)]  # held: repeats extend it until 0.3 s after the last
    for t in repeats:
        h.press("up", t)
    assert h.rc(repeats[-1] + 0.29) == (0, 40, 0, 0) and h.rc(repeats[-1] + 0.3) == (0, 0, 0, 0)
    h.press("w", 3.0)
    h.press("s", 3.1)  # the opposite key replaces at once
    h.press("d", 3.1)
    assert h.rc(3.2) == (0, 0, -40, 40)


def test_key_queue_script_is_relative_to_the_first_poll_and_push_is_absolute():
    q = KeyQueue([(0.5, "e"), (0.2, "l")])
    assert q.poll(10.0) == []
    q.push("w", 10.1)
    assert q.poll(10.3) == [(10.1, "w"), (10.2, "l")] and q.poll(10.5) == [(10.5, "e")] and q.poll(99) == []


def test_the_kill_key_may_not_be_a_manual_key():
    from mirrorbench.flight.failsafe import kill_key_bytes

    assert check_kill_key(kill_key_bytes("k")) == {"k"} and check_kill_key(kill_key_bytes(None)) == {"space"}
    for k in ("q", "L", "w"):
        with pytest.raises(InputError, match="--manual"):
            check_kill_key(kill_key_bytes(k))


def test_cli_manual_needs_a_terminal_and_refuses_a_flying_kill_key(tmp_path, capsys):
    argv = ["fly", "--sim", "--manual", "--frames", "synthetic", "--out", str(tmp_path / "x")]
    assert main(argv) == 2
    assert "--manual reads the keys from the terminal, and stdin is not a terminal" in capsys.readouterr().err
    assert main(argv + ["--kill-key", "e"]) == 2
    assert "--kill-key 'e' is a key of --manual" in capsys.readouterr().err
    assert not (tmp_path / "x" / "summary.json").exists()


def test_fly_tello_manual_goes_through_the_gate_and_needs_a_terminal(tmp_path, capsys):
    """The validated-parameters gate applies to --manual (the autonomous part is the validated
    controller); without a terminal --manual is refused before anything is sent."""
    from tello_helpers import write_params

    p = write_params(tmp_path / "p.toml", metrics={"paper": {"n": 10, "passed": True}})
    base = ["fly", "--tello", "--manual", "--host", "127.0.0.1", "--params", str(p), "--out", str(tmp_path / "o"),
            "--scene", str(SCENE)]
    assert main(base) == 2 and "stdin is not a terminal" in capsys.readouterr().err
    r, w = os.pipe()
    try:
        import argparse

        from mirrorbench.errors import ConfigError
        from mirrorbench.flight.tello_fly import fly_tello

        args = argparse.Namespace(host="127.0.0.1", params=str(p), unvalidated=False, dry_run=False,
                                  out=str(tmp_path / "o"), scene=str(SCENE), controller="cascade", manual=True,
                                  key_fd=r, cmd_port=9, state_port=9, video_port=9, local_ip="127.0.0.1")
        with pytest.raises(ConfigError, match="validation.metrics.cascade.passed"):
            fly_tello(args)
        args.dry_run = True
        with pytest.raises(InputError, match="--manual and --dry-run"):
            fly_tello(args)
    finally:
        os.close(r)
        os.close(w)
    assert not (tmp_path / "o" / "summary.json").exists()


@pytest.mark.realtime
def test_cli_fly_sim_manual_in_a_terminal_runs_in_real_time_and_restores_the_terminal(tmp_path):
    """`mirrorbench fly --sim --manual` with a pseudo-terminal as stdin: the keys typed there (an
    arrow as its escape sequence, then q) fly it, the simulation keeps to the wall clock, and the
    terminal's mode is restored when it exits. (The blocking land itself passes in simulated time.)"""
    import pty
    import subprocess
    import sys
    import termios
    import time

    master, slave = pty.openpty()
    before = termios.tcgetattr(slave)
    out = tmp_path / "f"
    argv = [sys.executable, "-m", "mirrorbench.cli", "fly", "--sim", "--manual", "--quick", "--frames", "synthetic",
            "--out", str(out)]
    proc = subprocess.Popen(argv, cwd=ROOT, stdin=slave, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + 60
        while time.monotonic() < end and not termios.tcgetattr(slave)[3] == before[3] & ~termios.ICANON & ~termios.ECHO:
            assert proc.poll() is None, proc.communicate()[1][-2000:]
            time.sleep(0.05)  # until the flight put the terminal in cbreak mode
        time.sleep(1.5)
        t_down = time.monotonic()
        for _ in range(20):
            os.write(master, b"\x1b[B")  # the down arrow, held 1 s
            time.sleep(0.05)
        time.sleep(0.5)
        os.write(master, b"q")
        wall_q = time.monotonic() - t_down
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
        after = termios.tcgetattr(slave)
        os.close(master)
        os.close(slave)
    assert proc.returncode == 0, err[-2000:]
    assert after == before  # restored
    assert "fly --manual: landing (q)" in err and "arrows: left/right/forward/back" in err
    s = json.loads((out / "summary.json").read_text())
    df = pd.read_parquet(out / "flight.parquet")
    assert s["manual"] and s["end_reason"] == "manual_land" and s["landed"]
    assert (df.rc_fb == -SPEED).sum() >= 8 and df.true_wx_m.iloc[-1] < df.true_wx_m.iloc[0] - 0.2  # flew back
    sim_q = (df.t_sim_s[df.event.str.contains("manual -> land")].iloc[0]
             - df.t_sim_s[df.rc_fb == -SPEED].iloc[0])
    print(f"down arrow to q: {sim_q:.2f} s simulated, {wall_q:.2f} s on the wall clock")
    assert sim_q == pytest.approx(wall_q, abs=0.25)  # paced to the wall clock
