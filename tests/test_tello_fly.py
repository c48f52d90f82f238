"""`fly --tello` over the network path: the emulator on loopback, our SDK client, the landing
strategy of the simulation. The validated-parameter gate; a dry run that never takes off; a full
landing through the emulator; and the fault tests, each ending on the ground (or aborted before
flying) with the log saying why and nothing raised past the strategy."""

from __future__ import annotations

import argparse
import json
import os
import signal
import threading

import numpy as np
import pandas as pd
import pytest
from tello_helpers import FAST, LOOPBACK, METRICS, ROOT, emulator, emulator_log, write_params

from mirrorbench.errors import ConfigError
from mirrorbench.flight.tello_fly import fly_tello, gate

#: The emulated drone runs in wall-clock time over UDP (loopback, or namespaces the test makes).
pytestmark = pytest.mark.realtime

SCENE = ROOT / "scenes" / "table1_indoor.toml"
#: Where the marker is in the forward view at 1.5 m (as `fly --sim --quick`).
FORWARD_START = {"rig.distance_m": 2.7, "rig.lateral_m": 0.1}


def _scene(overrides=None):
    from mirrorbench.flight.emulator import load_scene_or_default

    return load_scene_or_default(str(SCENE), overrides or {})


def _args(emu, params, out, **kw):
    a = dict(host=LOOPBACK, params=str(params), unvalidated=False, dry_run=False, out=str(out), scene=str(SCENE),
             controller=None, cmd_port=emu.cfg.cmd_port, state_port=emu.cfg.state_port,
             video_port=emu.cfg.video_port, local_ip=LOOPBACK)
    a.update(kw)
    return argparse.Namespace(**a)


def _summary(out):
    return json.loads((out / "summary.json").read_text())


def _events(summary):
    return [e["text"] for e in summary["events"]]


def _check_log(out):
    df = pd.read_parquet(out / "flight.parquet")
    assert {"t_s", "phase", "event", "sdk_cmd", "state_h_cm"} <= set(df.columns)
    assert not any(c.startswith("true_") for c in df.columns)  # a real flight has no truth
    return df


# --------------------------------------------------------------------------- the gate
def test_gate_accepts_a_validated_file_and_refuses_edited_foreign_failed_or_other_rig(tmp_path):
    sc = _scene()
    good = write_params(tmp_path / "ok.toml")
    params, validated, reasons = gate(good, sc)
    assert validated and not reasons and params.controller.name == "paper"

    edited = tmp_path / "edited.toml"
    edited.write_text(good.read_text().replace("approach_height_m = 1.5", "approach_height_m = 2.5"))
    assert edited.read_text() != good.read_text()
    with pytest.raises(ConfigError, match="signature"):
        gate(edited, sc)

    foreign = tmp_path / "foreign.toml"
    foreign.write_text("[strategy]\napproach_height_m = 1.5\n")
    with pytest.raises(ConfigError, match="format"):
        gate(foreign, sc)

    failed = write_params(tmp_path / "failed.toml", passed=False)
    with pytest.raises(ConfigError, match="validation.passed"):
        gate(failed, sc)

    with pytest.raises(ConfigError, match="rig.mirror_sha256"):
        gate(good, sc.with_overrides({"mirror.tilt_deg": 32.0}))
    with pytest.raises(ConfigError, match="rig.T_body_cam"):
        gate(good, sc.with_overrides({"mount.tilt_down_deg": 10.5}))
    with pytest.raises(ConfigError, match="no such file"):
        gate(tmp_path / "missing.toml", sc)

    params, validated, reasons = gate(edited, sc, unvalidated=True)
    assert not validated and "signature" in reasons[0] and params.strategy.approach_height_m == 2.5


def test_gate_refuses_a_controller_the_file_did_not_validate(tmp_path):
    sc = _scene()
    good = write_params(tmp_path / "ok.toml")
    assert gate(good, sc, controller="cascade")[1] and gate(good, sc, controller="paper")[1]
    with pytest.raises(ConfigError, match=r"validation\.metrics\.paper_text\.passed.*\(cascade, paper\)"):
        gate(good, sc, controller="paper_text")
    failed_one = write_params(tmp_path / "one.toml", metrics={**METRICS, "cascade": {"n": 10, "passed": False}})
    with pytest.raises(ConfigError, match=r"metrics\.cascade\.passed"):
        gate(failed_one, sc, controller="cascade")
    # the file's own controller is checked too (a file whose metrics do not cover it)
    only_cascade = write_params(tmp_path / "c.toml", metrics={"cascade": METRICS["cascade"]})
    with pytest.raises(ConfigError, match=r"metrics\.paper\.passed"):
        gate(only_cascade, sc)
    params, validated, reasons = gate(good, sc, unvalidated=True, controller="paper_text")
    assert not validated and "paper_text" in reasons[0]


@pytest.mark.parametrize("extra, flag", [(["--controller", "paper_text"], "paper_text"), (["--set", "a.b=1"], "--set"),
                                         (["--seed", "3"], "--seed"), (["--wind", "indoor"], "--wind"),
                                         (["--quick"], "--quick"), (["--start-distance", "2"], "--start-distance")])
def test_cli_refuses_unvalidated_controllers_and_sim_options_before_any_packet(tmp_path, capsys, extra, flag):
    from mirrorbench.cli import main

    good = write_params(tmp_path / "ok.toml")
    with emulator(tmp_path, faults=[]) as emu:
        c = emu.cfg
        rc = main(["fly", "--tello", "--host", LOOPBACK, "--local-ip", LOOPBACK, "--cmd-port", str(c.cmd_port),
                   "--state-port", str(c.state_port), "--video-port", str(c.video_port), "--params", str(good),
                   "--out", str(tmp_path / "o"), *extra])
        err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if "error" in ln]
    assert rc == 2 and len(lines) == 1 and flag in lines[0], err
    log = emulator_log(emu)
    assert not (log.event == "cmd").any()  # refused before any packet


def test_cli_refuses_an_edited_file_without_flying(tmp_path, capsys):
    from mirrorbench.cli import main

    good = write_params(tmp_path / "ok.toml")
    edited = tmp_path / "edited.toml"
    edited.write_text(good.read_text().replace("approach_height_m = 1.5", "approach_height_m = 1.6"))
    with emulator(tmp_path, faults=[]) as emu:
        rc = main(["fly", "--tello", "--host", LOOPBACK, "--params", str(edited), "--out", str(tmp_path / "o")])
        err = capsys.readouterr().err
        assert rc == 2 and "signature" in err and "edited" in err
    log = emulator_log(emu)
    assert not (log.event == "cmd").any()  # refused before any packet


def test_dry_run_connects_streams_and_never_takes_off(tmp_path):
    with emulator(tmp_path, frames="synthetic", scale=0.5, fps=15, overrides=FORWARD_START) as emu:
        from mirrorbench.cli import main

        out = tmp_path / "dry"
        c = emu.cfg
        rc = main(["fly", "--tello", "--dry-run", "--dry-run-s", "3", "--host", LOOPBACK, "--local-ip", LOOPBACK,
                   "--cmd-port", str(c.cmd_port), "--state-port", str(c.state_port), "--video-port", str(c.video_port),
                   "--params", str(write_params(tmp_path / "p.toml")), "--scene", str(SCENE), "--out", str(out)])
    s = _summary(out)
    assert rc == 0 and s["dry_run"] and not s["flew"] and s["validated"]
    assert s["queries"]["battery?"] == "87" and s["queries"]["tof?"].endswith("mm")
    assert s["frames"] >= 10 and s["first_frame_s"] < 3.0
    assert 8.0 <= s["state_rate_hz"] <= 12.0
    df = _check_log(out)
    assert (df.phase == "dry_run").sum() >= 4
    log = emulator_log(emu)
    cmds = set(log.loc[log.event == "cmd", "text"])
    assert "takeoff" not in cmds and not any(c.split()[0] in ("go", "forward", "land") for c in cmds)
    assert not (log.event == "rc").any()  # not even a keepalive rc
    assert set(log["mode"]) <= {"landed", "booting"}


# --------------------------------------------------------------------------- flights
def test_full_landing_through_the_emulator_lands_within_15cm(tmp_path):
    """Takeoff from the floor 2.7 m behind the marker, climb, forward view, blind spot, top view,
    descent, final displacement, land: the simulation's strategy over UDP, in wall-clock time."""
    params = write_params(tmp_path / "p.toml", {"controller.name": "cascade"})
    with emulator(tmp_path, frames="synthetic", scale=0.5, fps=15, overrides=FORWARD_START) as emu:
        out = tmp_path / "flight"
        rc = fly_tello(_args(emu, params, out))
        end = emu._true_xyz()
    s = _summary(out)
    log = emulator_log(emu)
    print("landing through the emulator:", {k: s[k] for k in ("end_reason", "duration_s", "phase_times_s")},
          "true end (marker frame, m):", end)
    assert rc == 0 and s["landed"] and s["end_reason"] == "nominal", _events(s)[-15:]
    assert log.iloc[-1]["mode"] == "landed"
    assert float(np.hypot(end[0], end[1])) < 0.15 and abs(end[2]) < 0.1
    phases = set(_check_log(out).phase)
    assert {"approach_forward", "approach_top", "descend"} <= phases, phases
    ev = _events(s)
    assert "sdk takeoff -> ok" in ev and "sdk land -> ok" in ev


def test_fault_takeoff_error_reply_aborts_before_flying(tmp_path):
    with emulator(tmp_path, faults=["error_reply:cmd=takeoff,text=error,n=1"], dynamics=FAST) as emu:
        out = tmp_path / "f"
        rc = fly_tello(_args(emu, write_params(tmp_path / "p.toml"), out))
    s = _summary(out)
    assert rc == 4 and s["aborted"] and s["end_reason"] == "aborted: takeoff_error:error"
    assert emulator_log(emu).iloc[-1]["mode"] == "landed"
    _check_log(out)


def test_fault_low_battery_refuses_takeoff_and_unvalidated_is_recorded(tmp_path, capsys):
    """Battery 25 % (the strategy refuses takeoff below 30 %), flown with an edited parameter file
    and --unvalidated: a warning, and validated = false with the reason in the summary."""
    good = write_params(tmp_path / "p.toml")
    edited = tmp_path / "edited.toml"
    edited.write_text(good.read_text().replace("hold_s = 2.0", "hold_s = 2.5"))
    with emulator(tmp_path, faults=["battery:start_pct=25"], dynamics=FAST) as emu:
        out = tmp_path / "f"
        rc = fly_tello(_args(emu, edited, out, unvalidated=True))
    s = _summary(out)
    assert "WARNING: flying UNVALIDATED" in capsys.readouterr().err
    assert s["validated"] is False and "signature" in s["validation_reasons"][0]
    assert rc == 4 and s["end_reason"] == "aborted: low_battery"
    log = emulator_log(emu)
    assert "takeoff" not in set(log.loc[log.event == "cmd", "text"])


def _airborne_near_marker():
    """Hovering 1.2 m up with the marker 0.7 m ahead (whole in the top view): a short final approach."""
    return {"rig.distance_m": 0.7, "rig.lateral_m": 0.0, "rig.height_m": 1.2}


def test_fault_no_valid_imu_lands(tmp_path):
    """`error No valid imu` (the VPS in poor light) to every move: no dead reckoning, land."""
    params = write_params(tmp_path / "p.toml", {"controller.name": "cascade"})
    with emulator(tmp_path, faults=["vps_error:from=start,at_s=0"], frames="synthetic", scale=0.5, fps=15,
                  dynamics=FAST, overrides=_airborne_near_marker(), start_airborne=True) as emu:
        out = tmp_path / "f"
        rc = fly_tello(_args(emu, params, out))
    s = _summary(out)
    ev = " | ".join(_events(s))
    assert s["landed"] and s["end_reason"] == "no_valid_imu" and rc == 3, ev[-2000:]
    assert "No valid imu" in ev and "displace_error_fallback" not in ev
    log = emulator_log(emu)
    assert log.iloc[-1]["mode"] == "landed"
    assert (log.event == "fault").any()
    cmds = log[log.event.isin(["cmd", "rc"])]
    t_err = log.loc[(log.event == "reply") & log.text.str.contains("No valid imu"), "t_sim_s"].iloc[0]
    after = cmds[(cmds.t_sim_s > t_err) & (cmds.event == "cmd")]
    assert after.iloc[0]["text"] == "land"  # (after rc 0 0 0 0)
    assert set(cmds.loc[cmds.t_sim_s >= after.iloc[0]["t_sim_s"], "text"]) == {"land"}


def test_fault_frozen_video_hovers_then_lands(tmp_path):
    with emulator(tmp_path, faults=["freeze_video:from=streamon,at_s=2,for_s=30"], frames="synthetic", scale=0.5,
                  fps=15, dynamics=FAST, overrides=_airborne_near_marker(), start_airborne=True) as emu:
        out = tmp_path / "f"
        rc = fly_tello(_args(emu, write_params(tmp_path / "p.toml"), out))
    s = _summary(out)
    assert rc == 3 and s["landed"] and s["end_reason"] == "video_frozen", _events(s)[-10:]
    assert emulator_log(emu).iloc[-1]["mode"] == "landed"
    _check_log(out)


def test_fault_stale_state_lands(tmp_path):
    with emulator(tmp_path, faults=["stop_state:from=streamon,at_s=2,for_s=60"], frames="synthetic", scale=0.5,
                  fps=15, dynamics=FAST, overrides=_airborne_near_marker(), start_airborne=True) as emu:
        out = tmp_path / "f"
        rc = fly_tello(_args(emu, write_params(tmp_path / "p.toml"), out))
    s = _summary(out)
    assert rc == 3 and s["landed"] and s["end_reason"] == "state_lost", _events(s)[-10:]
    assert emulator_log(emu).iloc[-1]["mode"] == "landed"


def test_fault_lost_marker_searches_then_lands(tmp_path):
    quick_search = {"strategy.hold_s": 1.0, "strategy.search_timeout_s": 3.0, "strategy.max_searches": 1}
    with emulator(tmp_path, faults=["occlude_marker:from=streamon,at_s=3,for_s=600"], frames="synthetic", scale=0.5,
                  fps=15, dynamics=FAST, overrides=_airborne_near_marker(), start_airborne=True) as emu:
        out = tmp_path / "f"
        rc = fly_tello(_args(emu, write_params(tmp_path / "p.toml", quick_search), out))
    s = _summary(out)
    ev = " | ".join(_events(s))
    assert s["landed"] and s["end_reason"] == "marker_lost", ev[-1500:]
    assert "-> hold" in ev and "-> search" in ev
    assert rc == 3
    assert emulator_log(emu).iloc[-1]["mode"] == "landed"


def test_fault_dropped_takeoff_reply_lands_then_ctrl_c_is_harmless(tmp_path):
    """The takeoff's reply is lost: the drone took off, but a lost reply says nothing about that, so
    the client answers with land (no second takeoff); a Ctrl-C while it lands re-sends land only."""
    params = write_params(tmp_path / "p.toml", {"strategy.takeoff_timeout_s": 3.0})
    with emulator(tmp_path, faults=["drop_reply:cmd=takeoff,n=1"], frames="synthetic", scale=0.5, fps=15,
                  dynamics=FAST, overrides=FORWARD_START) as emu:
        out = tmp_path / "f"
        timer = threading.Timer(4.0, lambda: os.kill(os.getpid(), signal.SIGINT))
        timer.start()
        try:
            rc = fly_tello(_args(emu, params, out))
        finally:
            timer.cancel()
    s = _summary(out)
    ev = _events(s)
    assert s["landed"] and s["end_reason"] == "reply_lost:takeoff", ev[-10:]
    assert rc in (3, 130)
    assert "reply_lost:takeoff" in ev
    log = emulator_log(emu)
    cmds = log.loc[log.event == "cmd", "text"].tolist()
    assert cmds.count("takeoff") == 1 and "land" in cmds
    assert set(cmds[cmds.index("land"):]) == {"land"}  # nothing but land after land
    assert log.iloc[-1]["mode"] == "landed"
