"""Acceptance: a stock djitellopy 2.5.0 script against `mirrorbench tello-sim` in its own network
namespace (djitellopy binds 8889/8890/11111 on every address and talks to 192.168.10.1, so the
emulator runs as 192.168.10.1 in one namespace and the script as 192.168.10.2 in another; both
are created and removed by the test)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
import time

import numpy as np
import pytest
from tello_helpers import ROOT
from tello_netns import DRONE_IP, drone_and_laptop, popen_in, require_netns, stop

#: The emulated drone runs in wall-clock time over UDP (loopback, or namespaces the test makes).
pytestmark = pytest.mark.realtime

DJT_PY = ROOT / ".venv-djitellopy" / "bin" / "python"
MB = ROOT / ".venv" / "bin" / "mirrorbench"


def _emulator_and_script(emu_cmd, script_cmd, *, cwd, env=None, settle_s, timeout_s):
    """The emulator (``emu_cmd``) as the drone in its namespace and a djitellopy script
    (``script_cmd``) in the laptop's; returns the script's last JSON line (parsed), its stderr, the
    emulator's stderr and exit code."""
    with drone_and_laptop() as (ns_drone, ns_laptop):
        emu = popen_in(ns_drone, emu_cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                       text=True)
        try:
            time.sleep(settle_s)  # the emulator answers within 2 s; djitellopy's connect() does not wait
            assert emu.poll() is None, emu.communicate()[1]
            client = popen_in(ns_laptop, script_cmd, cwd=cwd, env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
            try:
                out, err = client.communicate(timeout=timeout_s)
            finally:
                stop(client, timeout=5)
        finally:
            rc = stop(emu)
            emu_err = emu.stderr.read() if emu.stderr else ""
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    assert lines, f"no result from the djitellopy script\n{err[-3000:]}\n{emu_err[-2000:]}"
    return json.loads(lines[-1]), err, emu_err, rc


@pytest.mark.netns
@pytest.mark.render
def test_stock_djitellopy_session(tmp_path):
    require_netns()
    if not DJT_PY.exists():
        pytest.fail(f"{DJT_PY} missing: run `make djitellopy-venv` (`make test` and `make setup` do)")
    res, err, emu_err, rc = _emulator_and_script(
        [MB, "tello-sim", "--host", DRONE_IP, "--frames", "render", "--scale", "0.25", "--spp", "2", "--fps", "15",
         "--log", tmp_path / "emu"],
        [DJT_PY, ROOT / "tests" / "djitellopy_session.py", tmp_path / "frame.npy"],
        cwd=tmp_path, settle_s=1.0, timeout_s=120)
    print("djitellopy session:", {k: v for k, v in res.items() if k != "state_keys"})
    assert "error" not in res, f"{res}\n{err[-3000:]}\n{emu_err[-2000:]}"
    assert res["steps"] == ["connect", "battery", "state", "frame", "takeoff", "rc", "land"]
    assert res["battery"] == 87
    assert {"pitch", "roll", "yaw", "bat", "h", "tof"} <= set(res["state_keys"])
    assert res["frame_shape"] == [720, 960, 3] and res["frame_std"] > 5
    assert res["content_frame_s"] < 20.0
    assert res["height_after_takeoff_cm"] > 20
    assert res["height_after_land_cm"] < 10
    assert res["speed_x_during_rc"] > 0  # rc moved it forward (dm/s)
    frame = np.load(tmp_path / "frame.npy")
    assert frame.shape == (720, 960, 3) and frame.std() > 5  # a rendered frame, not grey
    assert rc == 0, emu_err[-2000:]
    import pandas as pd

    log = pd.read_parquet(tmp_path / "emu" / "emulator.parquet")
    assert log.iloc[-1]["mode"] == "landed"
    assert not (log.event == "reply").loc[log.text.str.startswith("rc ")].any()  # rc never answered


def _validated_params(path, controller="cascade"):
    """A validated parameter file as `mirrorbench landing` writes it (its own writer, this code)."""
    from tello_helpers import write_params

    return write_params(path, overrides={"controller.name": controller})


@pytest.mark.netns
def test_stock_djitellopy_tello_flies_our_landing_through_the_adapter(tmp_path):
    """A djitellopy script's own `Tello()` (stock 2.5.0, its venv, the "laptop" namespace) handed to
    `fly_djitellopy(DjiTelloPyDrone(tello), ...)`: takeoff from the floor 2.7 m behind the marker,
    the landing strategy's rc, the final displacement and `land` all reach the emulator (the
    "drone" namespace) over djitellopy's sockets; it lands on the marker, `land` is the last
    command the strategy sends, and after it nothing but the script's own `streamoff` arrives."""
    require_netns()
    if not DJT_PY.exists():
        pytest.fail(f"{DJT_PY} missing: run `make djitellopy-venv` (`make test` and `make setup` do)")
    params = _validated_params(tmp_path / "validated_params.toml")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    res, err, emu_err, rc = _emulator_and_script(
        [sys.executable, "-m", "mirrorbench.cli", "tello-sim", "--host", DRONE_IP, "--frames", "synthetic",
         "--scale", "0.5", "--fps", "15", "--start-distance", "2.7", "--start-lateral", "0.1", "--log", tmp_path / "emu"],
        [DJT_PY, ROOT / "tests" / "djitellopy_landing.py", params, ROOT / "scenes" / "table1_indoor.toml",
         tmp_path / "flight", sysconfig.get_paths()["purelib"]],
        cwd=tmp_path, env=env, settle_s=1.5, timeout_s=150)
    print("djitellopy landing:", {k: res.get(k) for k in ("landed", "end_reason", "duration_s", "adapter")})
    assert "error" not in res, f"{res}\n{err[-3000:]}"
    assert ".venv-djitellopy" in res["djitellopy"]  # the stock package of its own venv
    assert res["landed"] and res["end_reason"] == "nominal" and res["exit_code"] == 0 and res["validated"], res
    assert not res["is_flying_after"]  # the Tello object's flag follows the adapter's land
    assert res["adapter"]["frames"] > 50 and res["adapter"]["states"] > 50 and res["adapter"]["timeouts"] == 0
    assert rc == 0, emu_err[-2000:]
    import pandas as pd

    log = pd.read_parquet(tmp_path / "emu" / "emulator.parquet")
    cmds = log.loc[log.event == "cmd", "text"].tolist()
    assert cmds[:3] == ["command", "streamon", "takeoff"], cmds[:5]
    assert "land" in cmds and cmds.count("takeoff") == 1 and cmds.count("land") == 1
    i_land = log.index[(log.event == "cmd") & (log.text == "land")][0]
    after = log.loc[i_land + 1:]
    assert set(after.loc[after.event == "cmd", "text"]) <= {"streamoff"}  # the script's end(), nothing else
    assert not (after.event == "rc").any()
    before = log.loc[:i_land]
    assert (before.event == "rc").sum() > 50  # the strategy's rc reached the drone
    assert any(t.startswith(("forward", "go ", "back", "left", "right")) for t in cmds)  # the final displacement
    assert "land -> ok" in set(log.loc[log.event == "reply", "text"])
    last = log.iloc[-1]
    assert last["mode"] == "landed"
    assert float(np.hypot(last["true_x_m"], last["true_y_m"])) < 0.15 and abs(last["true_z_m"]) < 0.1
    flight = pd.read_parquet(tmp_path / "flight" / "flight.parquet")
    assert {"approach_forward", "approach_top", "descend"} <= set(flight.phase)
