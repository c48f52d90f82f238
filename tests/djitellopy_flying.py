"""A stock djitellopy 2.5.0 script that takes off and keeps flying with rc (as a user's control
loop would), run inside the "laptop" namespace by tests/test_tello_failsafe.py, which SIGKILLs it.
Prints one line ``flying <time.time()>`` once airborne. Only djitellopy's public API."""

import sys
import time

from djitellopy import Tello

tello = Tello()
tello.connect()
tello.takeoff()
print(f"flying {time.time():.3f}", flush=True)
t_end = time.monotonic() + 60.0
while time.monotonic() < t_end:
    tello.send_rc_control(0, 0, 0, 0)
    time.sleep(0.1)
tello.land()
sys.exit(0)
