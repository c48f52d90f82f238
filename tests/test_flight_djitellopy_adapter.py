"""`mirrorbench.flight.DjiTelloPyDrone`: a djitellopy `Tello` behind the `Drone` interface. A fake
`Tello` with djitellopy 2.5.0's public methods (no network, no djitellopy) pins the mapping; the
stock djitellopy against the emulator is in tests/test_tello_djitellopy.py."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from mirrorbench.flight import DjiTelloPyDrone
from mirrorbench.flight.drone import Drone


class FakeReader:
    def __init__(self):
        self.frame = np.zeros([300, 400, 3], dtype=np.uint8)  # djitellopy's placeholder


class FakeTello:
    """djitellopy 2.5.0's Tello surface: commands, replies (a per-drone list), state dict, frames."""

    RESPONSE_TIMEOUT = 7

    def __init__(self, replies=None):
        self.replies = dict(replies or {})
        self.sent, self.rc_sent, self.calls = [], [], []
        self.is_flying = False
        self.stream_on = False
        self._state = {}
        self._udp = {"responses": [], "state": {}}
        self.reader = None

    # what the adapter may call
    def connect(self, wait_for_state=True):
        self.calls.append("connect")
        self.sent.append("command")
        self.push_state(h=0, bat=87)

    def get_current_state(self):
        return self._state

    def get_own_udp_object(self):
        return self._udp

    def send_rc_control(self, lr, fb, ud, yaw):
        assert all(type(v) is int for v in (lr, fb, ud, yaw))  # djitellopy's @enforce_types
        self.rc_sent.append((lr, fb, ud, yaw))

    def send_command_with_return(self, command, timeout=RESPONSE_TIMEOUT):
        assert type(command) is str and type(timeout) is int  # djitellopy's @enforce_types
        self.sent.append(command)
        self.calls.append(("with_return", command, timeout))
        r = self.replies.get(command.split()[0], "ok")
        if r is None:
            return f"Aborting command '{command}'. Did not receive a response after {timeout} seconds"
        return r

    def send_command_without_return(self, command):
        self.sent.append(command)

    def send_control_command(self, command, timeout=RESPONSE_TIMEOUT):  # must never be used (it retries)
        raise AssertionError("send_control_command re-sends motion commands")

    def emergency(self):
        self.sent.append("emergency")
        self.is_flying = False

    def get_frame_read(self):
        self.reader = self.reader or FakeReader()
        return self.reader

    def end(self):
        raise AssertionError("the adapter must not end the script's Tello")

    def land(self):
        raise AssertionError("land goes through send_command_with_return, once")

    # test helpers
    def push_state(self, **fields):
        base = {"pitch": 0, "roll": 0, "yaw": 0, "vgx": 0, "vgy": 0, "vgz": 0, "templ": 60, "temph": 62, "tof": 10,
                "h": 0, "bat": 87, "baro": 100.0, "time": 0, "agx": 0.0, "agy": 0.0, "agz": -1000.0}
        base.update(fields)
        self._state = base  # djitellopy replaces the dict at every datagram


def wait_for(pred, timeout=2.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.005)
    return False


def test_importing_the_adapter_imports_no_djitellopy():
    code = ("import sys, mirrorbench.flight as f; f.DjiTelloPyDrone; import mirrorbench.flight.djitellopy_drone; "
            "print('djitellopy' in sys.modules, 'cv2' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]


def test_commands_are_sent_once_with_their_timeouts_and_keep_the_tellos_flags():
    t = FakeTello(replies={"forward": None, "go": "error No valid imu", "battery?": "87"})
    d = DjiTelloPyDrone(t, poll_s=0.002)
    assert isinstance(d, Drone)
    try:
        rep = d.connect()
        assert rep.ok and t.calls[0] == "connect"
        rep = d.command("takeoff")
        assert rep.ok and t.is_flying and ("with_return", "takeoff", 20) in t.calls
        rep = d.command("forward 40")  # no reply: timed out, NOT re-sent
        assert rep.timed_out and not rep.ok and t.sent.count("forward 40") == 1
        assert ("with_return", "forward 40", 7) in t.calls  # 5 + 2 x 0.4 m / 0.5 m/s, rounded up
        rep = d.command("go 50 0 0 30")
        assert rep.error and rep.text == "error No valid imu" and t.sent.count("go 50 0 0 30") == 1
        assert d.command("battery?").is_value
        rep = d.command("forward 5")  # out of the SDK's range: refused here, never sent
        assert rep.error and "forward 5" not in t.sent
        t._udp["responses"].append(b"ok")  # a late reply to an earlier command
        assert d.command("land").ok and not t.is_flying
        assert d.stats["stale_replies_flushed"] == 1 and any(e["event"] == "stale_reply" for e in d.log)
        d.rc(0, 150, -7.4, float("nan"))
        d.command("rc 10 0 0 0")
        assert t.rc_sent == [(0, 100, -7, 0), (10, 0, 0, 0)]
        rep = d.command("emergency")
        assert not rep.timed_out and t.sent[-1] == "emergency"
        assert t.sent == ["command", "takeoff", "forward 40", "go 50 0 0 30", "battery?", "land", "emergency"]
        assert d.stats["commands"] == 6 and d.stats["timeouts"] == 1 and d.stats["rc_sent"] == 2
    finally:
        d.close()
    assert "end" not in t.calls  # close() leaves the Tello object to the script


def test_state_is_stamped_when_a_new_dict_arrives_and_ages_without_one():
    t = FakeTello()
    d = DjiTelloPyDrone(t, poll_s=0.002)
    try:
        assert d.state() is None
        d.connect()
        st = d.state()
        assert st is not None and st.bat == 87 and st.h == 0
        t.push_state(h=120, vgx=5, yaw=-3)
        assert wait_for(lambda: d.state().h == 120)
        st = d.state()
        assert st.vgx == 5 and st.yaw == -3 and st.age_s < 0.1
        time.sleep(0.3)  # the stream stops: the same dict stays, its age grows
        assert d.state().age_s >= 0.25 and d.state().h == 120
    finally:
        d.close()


def test_frames_are_new_objects_handed_out_once_as_bgr_and_a_frozen_stream_gives_none():
    t = FakeTello()
    d = DjiTelloPyDrone(t, poll_s=0.002)
    try:
        d.connect()
        assert d.next_frame(0.05) is None  # no streamon: no reader
        assert d.command("streamon").ok and t.stream_on
        assert wait_for(lambda: t.reader is not None)
        assert d.next_frame(0.1) is None  # djitellopy's 300x400 placeholder is not a frame
        rgb = np.zeros((720, 960, 3), np.uint8)
        rgb[..., 0] = 200  # red
        t.reader.frame = rgb
        f = d.next_frame(1.0)
        assert f is not None and f.index == 0 and f.image.shape == (720, 960, 3)
        assert f.image[0, 0].tolist() == [0, 0, 200]  # BGR
        assert (f.camera.width, f.camera.height) == (960, 720) and f.t_capture_s is None
        assert d.next_frame(0.1) is None  # the same array again: frozen, nothing new
        t.reader.frame = rgb.copy()
        f2 = d.next_frame(1.0)
        assert f2.index == 1 and f2.t_received_s >= f.t_received_s
        t.reader.frame = np.zeros((480, 640, 3), np.uint8)
        assert wait_for(lambda: d.stats["frames_wrong_size"] == 1) and d.next_frame(0.05) is None
    finally:
        d.close()


def test_connect_failure_is_a_reply_not_an_exception():
    class NoLink(FakeTello):
        def connect(self, wait_for_state=True):
            raise RuntimeError("Command 'command' was unsuccessful for 4 tries. Latest response:\t"
                               "'Aborting command 'command'. Did not receive a response after 7 seconds'")

    d = DjiTelloPyDrone(NoLink())
    try:
        rep = d.connect()
        assert rep.timed_out and not rep.ok and d.state() is None
    finally:
        d.close()


def test_fly_djitellopy_goes_through_the_validated_parameter_gate(tmp_path):
    from mirrorbench.errors import ConfigError
    from mirrorbench.flight import fly_djitellopy

    foreign = tmp_path / "p.toml"
    foreign.write_text("[strategy]\napproach_height_m = 1.5\n")
    t = FakeTello()
    with pytest.raises(ConfigError, match="format"):
        fly_djitellopy(t, foreign, out=tmp_path / "o")
    assert t.sent == [] and t.calls == []  # refused before anything was sent
