"""A stock djitellopy 2.5.0 session, run by the separate venv's Python inside the "laptop"
namespace (tests/test_tello_djitellopy.py). Prints one JSON line with what it saw.

Nothing here is mirrorbench code: only djitellopy's public API, as a user's script would call it.
"""

import json
import sys
import time

import numpy as np
from djitellopy import Tello

out = {"steps": []}


def step(name, **kw):
    out["steps"].append(name)
    out.update(kw)


try:
    t0 = time.monotonic()
    tello = Tello()  # 192.168.10.1, ports 8889 / 8890 / 11111
    tello.connect()
    step("connect", connect_s=time.monotonic() - t0)
    step("battery", battery=tello.get_battery())
    state = tello.get_current_state()
    step("state", state_keys=sorted(state))
    tello.streamon()
    t_stream = time.monotonic()
    reader = tello.get_frame_read()
    frame, first = None, None
    while time.monotonic() - t_stream < 20.0:
        f = reader.frame
        if f is not None and f.shape == (720, 960, 3):
            first = first or time.monotonic() - t_stream
            if float(np.std(f)) > 5.0:
                frame = f
                break
        time.sleep(0.1)
    step("frame", first_frame_s=first, content_frame_s=(time.monotonic() - t_stream) if frame is not None else None,
         frame_shape=list(frame.shape) if frame is not None else None,
         frame_std=float(np.std(frame)) if frame is not None else None)
    if frame is not None:
        np.save(sys.argv[1], frame) if len(sys.argv) > 1 else None
    tello.takeoff()
    time.sleep(0.3)
    step("takeoff", height_after_takeoff_cm=tello.get_height())
    for _ in range(10):
        tello.send_rc_control(0, 20, 0, 0)
        time.sleep(0.1)
    tello.send_rc_control(0, 0, 0, 0)
    step("rc", speed_x_during_rc=tello.get_speed_x())
    tello.land()
    time.sleep(0.3)
    step("land", height_after_land_cm=tello.get_height())
    tello.end()
except Exception as e:  # report, let the test assert
    out["error"] = f"{type(e).__name__}: {e}"
print(json.dumps(out), flush=True)
