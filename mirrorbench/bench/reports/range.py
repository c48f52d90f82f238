"""The range report (``report = "range"``): maximum recognition distance of an upright marker
(``range.csv`` and one plot per marker size)."""

from __future__ import annotations

import math

import numpy as np

from mirrorbench.bench import plots
from mirrorbench.bench.analysis import max_range
from mirrorbench.bench.markdown import METHOD_ROWS, fmt, md_table, setup_lines


def write(info, frames, poses, dets, pts, out):
    import pandas as pd

    thr = info["experiment"]["analysis"]["success_threshold"]
    x = "rig.distance_m"
    rng = max_range(pts, x, ("marker.side_m", "detector"), thr)
    if "found_rate" in pts.columns:
        loose = max_range(pts, x, ("marker.side_m", "detector"), thr, rate_col="found_rate")
        keys = [c for c in ("marker.side_m", "detector") if c in rng.columns]
        rng = rng.merge(loose[keys + ["max_distance_m", "uncertainty_m"]].rename(
            columns={"max_distance_m": "max_distance_found_m", "uncertainty_m": "uncertainty_found_m"}), on=keys)
    rng.to_csv(out / "range.csv", index=False, float_format="%.4g")
    L = ["# Range study: maximum recognition distance", "", "## Setup", ""] + setup_lines(info) + [""]
    L += ["The marker stands upright (perpendicular to the optical axis, facing the drone) and the distance is "
          f"stepped out; a distance counts as recognised when the detection rate is at least {thr:g}. The "
          "maximum distance is the midpoint between the last recognised distance and the first failure beyond "
          "it, +/- half that gap (the sweep step). Paper (25 cm marker): 9 +/- 1 m OpenCV, 11 +/- 1 m with CRA.", ""]
    def val(r, m="max_distance_m", u="uncertainty_m"):
        if math.isfinite(r.get(u, math.nan)):
            return f"{r[m]:.1f} +/- {r[u]:.1f} m"
        return f"> {r['last_recognised_m']:.1f} m (never failed)" if math.isfinite(r[m]) else "never recognised"

    rows = []
    for r in rng.to_dict("records"):
        side = r.get("marker.side_m", math.nan)
        rows.append([f"{side*100:g} cm" if math.isfinite(side) else "-", METHOD_ROWS.get(r["detector"], r["detector"]),
                     val(r), val(r, "max_distance_found_m", "uncertainty_found_m") if "max_distance_found_m" in r else "–",
                     fmt(r["farthest_any_detection_m"], 0)])
    L += [md_table(["marker", "detector", "max. distance (strict corners)", "max. distance (found, loose)",
                     "farthest single detection (m)"], rows), ""]
    g25 = rng[np.isclose(rng.get("marker.side_m", pd.Series(dtype=float)), 0.25)] if "marker.side_m" in rng else rng
    if len(g25) == 2:
        a = g25.set_index("detector")
        if {"opencv", "opencv+cra"} <= set(a.index):
            same = np.isclose(a.loc["opencv", "max_distance_m"], a.loc["opencv+cra", "max_distance_m"], equal_nan=True)
            L += [f"For the 25 cm marker: OpenCV {val(a.loc['opencv'].to_dict())} (paper 9 +/- 1 m), OpenCV + CRA "
                  f"{val(a.loc['opencv+cra'].to_dict())} (paper 11 +/- 1 m). " + (
                      "CRA does not extend the range here, which is consistent with the paper's own CRA filter: its "
                      "perimeter floor of 100 px (at 960 px width) is a 25 px square, and a 25 cm marker shrinks to "
                      f"that at 917 px x 0.25 m / 25 px = {917 * 0.25 / 25:.1f} m (a contour that includes the white "
                      "quiet zone is 14 % larger: about 10.5 m) -- so CRA cannot take over where OpenCV stops." if same else ""),
                  ""]
    for side, g in (pts.groupby("marker.side_m") if "marker.side_m" in pts.columns else [(None, pts)]):
        f = f"range_rate_{int(round(side*1000)) if side else 0}mm.png"
        plots.rate_vs(g, x, "distance camera -> marker (m)", out / f, ylim=(-0.03, 1.03),
                      title=f"Detection rate vs distance, {side*100:g} cm marker" if side else "")
        L += [f"![range {side}]({f})", ""]
    L += ["Files: `range.csv`, `points.csv`, `frames.parquet`.", ""]
    return "\n".join(L)


