"""Report analyses on hand-built summaries: maximum range with its uncertainty, spp convergence."""

import math

import numpy as np
import pandas as pd
import pytest

from mirrorbench.bench import analysis, scoring


def test_max_range_is_the_midpoint_of_last_success_and_first_failure():
    d = [4.0, 6.0, 8.0, 10.0, 12.0, 14.0]
    rows = []
    for det, rates in (("opencv", [1, 1, 0.75, 0.25, 0, 0]), ("opencv+cra", [1, 1, 1, 1, 0.5, 0])):
        rows += [{"marker.side_m": 0.25, "detector": det, "rig.distance_m": x, "detection_rate": r}
                 for x, r in zip(d, rates)]
    # a never-failing group and a never-recognised one
    rows += [{"marker.side_m": 0.525, "detector": "opencv", "rig.distance_m": x, "detection_rate": 1.0} for x in d]
    rows += [{"marker.side_m": 0.525, "detector": "opencv+cra", "rig.distance_m": x, "detection_rate": 0.0} for x in d]
    r = analysis.max_range(pd.DataFrame(rows), threshold=0.5).set_index(["marker.side_m", "detector"])
    a = r.loc[(0.25, "opencv")]
    assert (a.last_recognised_m, a.first_failed_m, a.max_distance_m, a.uncertainty_m) == (8.0, 10.0, 9.0, 1.0)
    b = r.loc[(0.25, "opencv+cra")]
    assert (b.max_distance_m, b.uncertainty_m) == (13.0, 1.0)   # 0.5 at 12 m counts (>= threshold)
    c = r.loc[(0.525, "opencv")]
    assert c.last_recognised_m == 14.0 and math.isnan(c.uncertainty_m) and math.isnan(c.first_failed_m)
    e = r.loc[(0.525, "opencv+cra")]
    assert math.isnan(e.last_recognised_m)


def _spp_tables(rates, rmse):
    """Points at spp values with k successes of n and per-detection corner RMSE samples."""
    pts, frames = [], []
    for i, (spp, (k, n)) in enumerate(rates.items()):
        lo, hi = scoring.wilson_ci(k, n)
        pts.append({"point": i, "render.spp": spp, "rig.distance_m": 3.0, "detector": "opencv",
                    "detection_rate": k / n, "rate_ci_lo": lo, "rate_ci_hi": hi})
        for j, e in enumerate(rmse[spp]):
            frames.append({"point": i, "detector": "opencv", "frame": j, "detected": True, "corner_rmse_px": e})
    return pd.DataFrame(frames), pd.DataFrame(pts)


def test_spp_convergence_finds_the_lowest_matching_spp():
    rng = np.random.default_rng(0)
    rates = {1: (1, 20), 4: (12, 20), 16: (19, 20), 64: (20, 20), 256: (20, 20)}
    rmse = {1: 3 + 0.1 * rng.standard_normal(20), 4: 1.5 + 0.1 * rng.standard_normal(20),
            16: 0.5 + 0.1 * rng.standard_normal(20), 64: 0.5 + 0.1 * rng.standard_normal(20),
            256: 0.5 + 0.1 * rng.standard_normal(20)}
    frames, pts = _spp_tables(rates, rmse)
    tab, conv = analysis.spp_convergence(frames, pts, 256)
    assert conv == 16
    ok = tab.set_index("spp")
    assert not ok.loc[1, "rate_ok"] and not ok.loc[4, "rmse_ok"] and ok.loc[16, "rate_ok"] and ok.loc[16, "rmse_ok"]
