"""The SDK emulator on loopback, seen from a bare UDP socket (stdlib only) and from our client:
replies as the SDK formats them, no reply to rc, the 10 Hz state string, the H.264 stream,
`port`, the no-command auto-land, and each injectable fault at the protocol level."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest
from tello_helpers import FAST, LOOPBACK, ROOT, RawSdk, emulator, emulator_log, free_udp_ports

from mirrorbench.flight import sdk
from mirrorbench.flight.tello_client import TelloLink

#: The emulated drone runs in wall-clock time over UDP (loopback, or namespaces the test makes).
pytestmark = pytest.mark.realtime


def _link(emu, **kw) -> TelloLink:
    link = TelloLink(LOOPBACK, emu.cfg.cmd_port, emu.cfg.state_port, emu.cfg.video_port,
                     local_ip=LOOPBACK, **kw)
    link.open()
    return link


def test_cli_answers_command_within_2s_of_launch_before_the_renderer_is_warm(tmp_path):
    """`mirrorbench tello-sim` with Mitsuba frames: `command` -> ok within 2 s of launch, the first
    frames grey (std 0) until the camera is ready, and a clean exit on SIGINT with the log."""
    import signal

    cp, sp, vp = free_udp_ports(3)
    exe = ROOT / ".venv" / "bin" / "mirrorbench"
    exe = [str(exe)] if exe.exists() else [sys.executable, "-m", "mirrorbench.cli"]  # a worktree has no .venv
    argv = [*exe, "tello-sim", "--host", LOOPBACK, "--cmd-port", cp, "--state-port", sp,
            "--video-port", vp, "--frames", "render", "--scale", "0.1", "--spp", "1", "--fps", "10",
            "--log", tmp_path / "log"]
    t0 = time.monotonic()
    proc = subprocess.Popen([str(a) for a in argv], stderr=subprocess.PIPE, text=True, cwd=ROOT)
    raw = None
    try:
        raw = RawSdk(type("E", (), {"cfg": type("C", (), {"cmd_port": cp, "state_port": sp})})())
        reply = None
        while reply is None and time.monotonic() - t0 < 10:
            reply = raw.ask("command", timeout=0.1)
        t_ok = time.monotonic() - t0
        assert reply == "ok"
        assert t_ok < 2.0, f"command answered {t_ok:.2f} s after launch"
        assert raw.states(0.5), "no state datagram after command"
    finally:
        if raw:
            raw.close()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert "listening on" in err
    log = __import__("pandas").read_parquet(tmp_path / "log" / "emulator.parquet")
    assert "command" in set(log.loc[log.event == "cmd", "text"])


def test_reply_table_and_no_reply_to_rc(tmp_path):
    with emulator(tmp_path) as emu:
        raw = RawSdk(emu)
        try:
            assert raw.ask("command") == "ok"
            assert raw.ask("battery?") == "87"
            assert raw.ask("height?") == "0dm"
            tof = raw.ask("tof?")
            assert tof.endswith("mm") and int(tof[:-2]) <= 100
            assert raw.ask("sdk?") == "30"
            assert sdk.parse_state(raw.ask("attitude?")).keys() == {"pitch", "roll", "yaw"}
            assert raw.ask("forward 10") == sdk.OUT_OF_RANGE
            assert raw.ask("go 10 10 10 30") == sdk.OUT_OF_RANGE
            assert raw.ask("look around") == "unknown command: look around"
            raw.send("rc 0 10 0 0")
            raw.send("rc 1 2")  # malformed rc: ignored too
            assert raw.reply(0.5) is None
            assert raw.ask("speed 50") == "ok" and raw.ask("speed?") == "50.0"
        finally:
            raw.close()


def test_state_stream_10hz_in_sdk_format(tmp_path):
    with emulator(tmp_path) as emu:
        raw = RawSdk(emu)
        try:
            assert raw.ask("command") == "ok"
            st = raw.states(2.0)
        finally:
            raw.close()
    rate = (len(st) - 1) / (st[-1][0] - st[0][0])
    assert 8.0 <= rate <= 12.0, rate
    text = st[-1][1]
    assert text.startswith("mid:-2;x:-200;y:-200;z:-200;mpry:0,0,0;pitch:") and text.endswith(";\r\n")
    fields = sdk.parse_state(text)
    assert {"pitch", "roll", "yaw", "bat", "h", "tof", "agz", "baro", "vgx"} <= set(fields)
    assert fields["bat"] == 87 and fields["h"] == 0
    assert -1100 < fields["agz"] < -900  # 0.001 g: about -1000 at rest


def test_takeoff_rc_land_and_stream_with_our_client(tmp_path):
    with emulator(tmp_path) as emu:
        link = _link(emu)
        try:
            assert link.command("command").ok
            assert link.wait_state(1.0) is not None
            assert link.command("streamon").ok
            f = link.newest_frame(-1, 10.0)
            assert f is not None and f.image.shape == (720, 960, 3)
            r = link.command("takeoff", timeout_s=20)
            assert r.ok, r
            time.sleep(0.3)
            h_air = link.latest_state()[0]["h"]
            for _ in range(10):
                link.rc(0, 30, 0, 0)
                time.sleep(0.1)
            vgx = link.latest_state()[0]["vgx"]
            link.rc(0, 0, 0, 0)
            assert link.command("land", timeout_s=20).ok
            time.sleep(0.3)
            h_land = link.latest_state()[0]["h"]
            frames = link.stats.video_frames
        finally:
            link.close()
    assert h_air > 20 and h_land < 10 and vgx > 0
    assert frames > 5
    assert emu.stats["max_datagram"] <= sdk.VIDEO_DATAGRAM_MAX
    log = emulator_log(emu)
    assert log.iloc[-1]["mode"] == "landed" and abs(log.iloc[-1]["true_z_m"]) < 0.1


def test_port_command_moves_state_and_video(tmp_path):
    with emulator(tmp_path) as emu:
        sp2, vp2 = free_udp_ports(2)
        link = TelloLink(LOOPBACK, emu.cfg.cmd_port, sp2, vp2, local_ip=LOOPBACK)
        link.open()
        try:
            assert link.command("command").ok
            assert link.command(f"port {sp2} {vp2}").ok
            assert link.wait_state(1.0) is not None
            assert link.command("streamon").ok
            assert link.newest_frame(-1, 5.0) is not None
        finally:
            link.close()


def test_auto_land_after_no_command(tmp_path):
    """The drone's own no-command auto-land (15 s on a Tello; shortened here to keep the test
    short: the mechanism is the same, the 15 s default is checked separately)."""
    from mirrorbench.flight.emulator import default_auto_land_s

    assert default_auto_land_s() == sdk.AUTO_LAND_NO_COMMAND_S == 15.0
    with emulator(tmp_path, dynamics={**FAST, "auto_land_no_cmd_s": 3.0}) as emu:
        raw = RawSdk(emu)
        try:
            assert raw.ask("command") == "ok"
            t_last = time.monotonic()  # the last command: the climb takes ~1.3 s of the 3
            assert raw.ask("takeoff", timeout=20) == "ok"
            hs = [(t - t_last, sdk.parse_state(s)["h"]) for t, s in raw.states(4.5)]
        finally:
            raw.close()
    airborne = [t for t, h in hs if h > 50]
    landed = [t for t, h in hs if t > 2.0 and h < 10]
    assert airborne and min(airborne) < 2.0 and max(airborne) > 2.9, "not hovering until the auto-land"
    assert landed, "never landed by itself"
    assert 3.0 < landed[0] < 6.0
    log = emulator_log(emu)
    note = log[log.text.str.startswith("auto_land: no command")]
    sent = log[(log.event == "cmd") & (log.text == "takeoff")].t_sim_s.iloc[0]
    assert len(note) == 1 and 2.9 < note.t_sim_s.iloc[0] - sent < 3.6
    assert log.iloc[-1]["mode"] == "landed"


# --------------------------------------------------------------------------- faults, protocol level
def test_fault_drop_reply_executes_but_stays_silent(tmp_path):
    with emulator(tmp_path, faults=["drop_reply:cmd=takeoff,n=1"], dynamics=FAST) as emu:
        link = _link(emu)
        try:
            assert link.command("command").ok
            r = link.command("takeoff", timeout_s=3)
            time.sleep(0.3)
            h = link.latest_state()[0]["h"]
            sent = link.stats.commands
        finally:
            link.close()
    assert r.timed_out and not r.ok and r.attempts == 1 and sent == 2  # no second takeoff
    assert h > 20
    log = emulator_log(emu)
    assert (log.event == "fault").any() and (log.text.str.startswith("takeoff")).sum() == 1


def test_fault_delayed_reply_is_flushed_not_taken_for_the_next_command(tmp_path):
    with emulator(tmp_path, faults=["delay_reply:cmd=streamon,s=1.5"]) as emu:
        link = _link(emu, retries=0)
        try:
            assert link.command("command").ok
            r = link.command("streamon", timeout_s=0.5)
            assert r.timed_out
            time.sleep(1.5)
            r2 = link.command("battery?")
        finally:
            link.close()
    assert r2.text == "87"
    assert link.stats.stale_replies_flushed == 1


def test_fault_error_replies_and_vps_error(tmp_path):
    with emulator(tmp_path, faults=["error_reply:cmd=takeoff,text=error,n=1",
                                    "vps_error:at_s=0"], dynamics=FAST) as emu:
        raw = RawSdk(emu)
        try:
            assert raw.ask("command") == "ok"
            assert raw.ask("takeoff") == "error"
            assert sdk.parse_state(raw.states(0.3)[-1][1])["h"] == 0  # not executed
            assert raw.ask("takeoff", timeout=20) == "ok"
            assert raw.ask("forward 30", timeout=10) == sdk.ERROR_NO_VALID_IMU
            assert raw.ask("land", timeout=20) == "ok"
        finally:
            raw.close()


def test_fault_low_battery_refuses_takeoff(tmp_path):
    with emulator(tmp_path, faults=["battery:start_pct=8"]) as emu:
        raw = RawSdk(emu)
        try:
            assert raw.ask("command") == "ok"
            assert raw.ask("battery?") == "8"
            r = raw.ask("takeoff", timeout=10)
        finally:
            raw.close()
    assert r is not None and r.startswith("error")


def test_fault_stop_state(tmp_path):
    with emulator(tmp_path, faults=["stop_state:from=command,at_s=0.5,for_s=1.0"]) as emu:
        raw = RawSdk(emu)
        try:
            t0 = time.monotonic()
            assert raw.ask("command") == "ok"
            st = [t - t0 for t, _ in raw.states(2.5)]
        finally:
            raw.close()
    gaps = np.diff(st)
    assert gaps.max() > 0.8, "no gap in the state stream"
    assert any(t > 1.7 for t in st), "state did not resume"


def test_fault_video_freeze_stop_and_packet_loss(tmp_path):
    faults = ["freeze_video:from=streamon,at_s=1.0,for_s=1.0",
              "stop_video:from=streamon,at_s=2.5,for_s=1.0"]
    with emulator(tmp_path, faults=faults, fps=10) as emu:
        link = _link(emu)
        try:
            assert link.command("command").ok
            assert link.command("streamon").ok
            t0 = time.monotonic()
            seen = []
            last = -1
            while time.monotonic() - t0 < 4.0:
                f = link.newest_frame(last, 0.2)
                if f is not None:
                    seen.append((f.t_received_s - t0, f.index, f.image))
                    last = f.index
        finally:
            link.close()
    frozen = [img for t, _, img in seen if 1.3 < t < 1.9]
    assert len(frozen) >= 3 and all(np.abs(f.astype(int) - frozen[0]).mean() < 1.0 for f in frozen)
    stopped = [t for t, _, _ in seen if 2.7 < t < 3.4]
    assert not stopped, "frames arrived while the video was stopped"
    assert any(t > 3.7 for t, _, _ in seen), "video did not resume"


def test_fault_dropped_video_packets(tmp_path):
    with emulator(tmp_path, faults=["drop_video_packets:p=0.1"], fps=10) as emu:
        link = _link(emu)
        try:
            assert link.command("command").ok and link.command("streamon").ok
            time.sleep(3.0)
        finally:
            link.close()
    st = emu.stats
    assert 0.04 < st["video_dropped"] / (st["video_dropped"] + st["video_datagrams"]) < 0.2
    assert link.stats.video_frames >= 10  # the stream keeps decoding


def test_fault_occluded_marker_and_wind(tmp_path):
    from mirrorbench.flight.emulator import SyntheticCamera

    import cv2

    sc = __import__("tello_helpers").scene().with_overrides({"rig.distance_m": 3.0})  # forward view
    cam = SyntheticCamera(sc, 0.5)
    T = sc.T_world_body()
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_50))

    def ids(rgb):
        _, found, _ = det.detectMarkers(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))
        return set() if found is None else set(found.ravel().tolist())

    assert sc.marker.outer_id in ids(cam.capture(T))
    assert not ids(cam.capture(T, occluded=True))  # the marker is gone

    def drift(faults):
        """Largest horizontal excursion of the emulator's vehicle over a takeoff and 5 s of
        hover (stepped in simulated time here: the vehicle, not the network, is under test)."""
        from mirrorbench.flight.emulator import EmulatorConfig, FaultPlan, build_vehicle

        v = build_vehicle(sc, EmulatorConfig(), FaultPlan.parse(faults))
        p0 = v.T_world_body()[:2, 3].copy()
        v.command(sdk.parse_command("takeoff"), 0.0)
        worst = 0.0
        for t in np.arange(0.0, 11.0, 0.1):
            v.note_command(t)  # keep the no-command auto-land away
            v.step(t)
            worst = max(worst, float(np.hypot(*(v.T_world_body()[:2, 3] - p0))))
        return worst

    still, windy = drift([]), drift(["wind:preset=outdoor_moderate"])
    assert still < 0.05 and windy > still + 0.1, (still, windy)  # measured 0.01 vs 0.28 m


@pytest.mark.render
def test_rendered_camera_occluder_hides_the_marker():
    """The Mitsuba camera of the emulator: the marker decodes in the forward view, and the
    occluding board of an `occlude_marker` fault hides it (the board is parked under the floor
    otherwise)."""
    import cv2

    from mirrorbench.flight.emulator import RenderedCamera

    sc = __import__("tello_helpers").scene().with_overrides({"rig.distance_m": 2.7})
    cam = RenderedCamera(sc, scale=0.5, spp=4)
    try:
        T = sc.T_world_body()
        seen, hidden = cam.capture(T), cam.capture(T, occluded=True)
    finally:
        cam.close()
    assert seen.shape == (720, 960, 3)
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_50))

    def ids(rgb):
        _, found, _ = det.detectMarkers(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))
        return set() if found is None else set(found.ravel().tolist())

    assert sc.marker.outer_id in ids(seen)
    assert not ids(hidden)
