"""Acceptance: a stock djitellopy 2.5.0 script against `mirrorbench tello-sim` in its own network
namespace (djitellopy binds 8889/8890/11111 on every address and talks to 192.168.10.1, so the
emulator runs as 192.168.10.1 in one namespace and the script as 192.168.10.2 in another; both
are created and removed by the test)."""

from __future__ import annotations

import json
import subprocess
import time

import numpy as np
import pytest
from tello_helpers import ROOT
from tello_netns import DRONE_IP, drone_and_laptop, popen_in, require_netns, stop

#: The emulated drone runs in wall-clock time over UDP (loopback, or namespaces the test makes).
pytestmark = pytest.mark.realtime

DJT_PY = ROOT / ".venv-djitellopy" / "bin" / "python"
MB = ROOT / ".venv" / "bin" / "mirrorbench"


@pytest.mark.netns
@pytest.mark.render
def test_stock_djitellopy_session(tmp_path):
    require_netns()
    if not DJT_PY.exists():
        pytest.fail(f"{DJT_PY} missing: run `make djitellopy-venv` (`make test` and `make setup` do)")
    with drone_and_laptop() as (ns_drone, ns_laptop):
        emu = popen_in(ns_drone, [MB, "tello-sim", "--host", DRONE_IP, "--frames", "render",
                                  "--scale", "0.25", "--spp", "2", "--fps", "15", "--log", tmp_path / "emu"],
                       cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            time.sleep(1.0)  # the emulator answers within 2 s; djitellopy's connect() does not wait
            assert emu.poll() is None, emu.communicate()[1]
            client = popen_in(ns_laptop, [DJT_PY, ROOT / "tests" / "djitellopy_session.py",
                                          tmp_path / "frame.npy"],
                              cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            try:
                out, err = client.communicate(timeout=120)
            finally:
                stop(client, timeout=5)
        finally:
            rc = stop(emu)
            emu_err = emu.stderr.read() if emu.stderr else ""
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    assert lines, f"no result from the djitellopy script\n{err[-3000:]}\n{emu_err[-2000:]}"
    res = json.loads(lines[-1])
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
