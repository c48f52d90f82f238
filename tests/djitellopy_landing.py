"""A djitellopy user's script that hands its `Tello` to mirrorbench's landing strategy, run by the
separate venv's Python (stock djitellopy 2.5.0) inside the "laptop" namespace
(tests/test_tello_djitellopy.py). mirrorbench comes from PYTHONPATH (the checkout); its own
dependencies (OpenCV, SciPy, pandas) from the main venv's site-packages, appended AFTER this
venv's, so djitellopy, PyAV and NumPy are this venv's. Prints one JSON line.

    argv: VALIDATED_PARAMS.toml SCENE.toml OUT_DIR MAIN_SITE_PACKAGES
"""

import json
import site
import sys

params, scene, out, main_site = sys.argv[1:5]
site.addsitedir(main_site)  # appended: this venv's packages stay first

import djitellopy  # noqa: E402
from djitellopy import Tello  # noqa: E402

from mirrorbench.flight import DjiTelloPyDrone, fly_djitellopy  # noqa: E402

res = {"djitellopy": djitellopy.__file__}
try:
    tello = Tello()  # 192.168.10.1, ports 8889 / 8890 / 11111, as any djitellopy script
    drone = DjiTelloPyDrone(tello)
    summary = fly_djitellopy(drone, params, out=out, scene=scene)
    res.update({k: summary.get(k) for k in ("landed", "end_reason", "exit_code", "validated", "duration_s")})
    res["events"] = [e["text"] for e in summary.get("events", [])][-40:]
    res["adapter"] = summary.get("adapter")
    res["is_flying_after"] = bool(tello.is_flying)
    tello.end()  # the script's own clean-up: streamoff (not flying any more: no second land)
except Exception as e:  # report, let the test assert
    res["error"] = f"{type(e).__name__}: {e}"
print(json.dumps(res, default=str), flush=True)
