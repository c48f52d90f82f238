"""The range report (``report = "range"``): how far an upright marker is recognised, with an interval
(``range.csv``, ``range_frames.csv`` and one plot per marker size).

The limit is where the recognition rate falls through the experiment's ``success_threshold``:
a logistic curve of rate vs distance fitted to every frame, with a percentile-bootstrap 95 %
interval (:func:`mirrorbench.bench.analysis.range_limit`); the farthest distance whose Wilson lower
bound still reaches the threshold is given next to it as the model-free check.
"""

from __future__ import annotations

import math

import numpy as np

from mirrorbench.bench import paper, plots
from mirrorbench.bench.analysis import frame_outcomes, range_limits
from mirrorbench.bench.markdown import METHOD_ROWS, fmt, md_table, pvalue, rerun_line, setup_lines
from mirrorbench.bench.results import camera_of, scene_from_info
from mirrorbench.errors import InputError
from mirrorbench.markers import marker_model

X = "rig.distance_m"
#: Bootstrap replicates per limit (fixed seed: the report rebuilds byte for byte).
N_BOOT = 1000


def _outcomes(info, frames):
    import pandas as pd

    oc = frame_outcomes(frames, ("point",))
    pdf = pd.DataFrame([{"point": i, **p} for i, p in enumerate(info["points"])])
    return oc.merge(pdf, on="point", how="left")


def _limit_text(r, pre="") -> str:
    m = r[f"{pre}method"]
    if m == "logistic":
        lo, hi = r[f"{pre}max_distance_ci_lo_m"], r[f"{pre}max_distance_ci_hi_m"]
        out = f"{r[f'{pre}max_distance_m']:.2f} m [{lo:.2f}, {hi:.2f}]"
        if lo < r["sweep_min_m"] or hi > r["sweep_max_m"]:
            out += " (**the interval leaves the sweep**: extend it)"
        return out
    if m == "separated":
        return (f"between {r[f'{pre}max_distance_ci_lo_m']:.2f} and {r[f'{pre}max_distance_ci_hi_m']:.2f} m "
                "(no frame in between)")
    if m == "never fails":
        return "beyond the sweep (never below the threshold)"
    return "never recognised"


def write(info, frames, poses, dets, pts, out):

    thr = float(info["experiment"]["analysis"]["success_threshold"])
    if not 0 < thr < 1:
        raise InputError(f"{out / 'run.json'}: analysis.success_threshold = {thr} (a range limit needs a rate "
                         "strictly between 0 and 1)")
    if X not in pts.columns:
        raise InputError(f"{out / 'run.json'}: a range report needs a sweep over {X}")
    oc = _outcomes(info, frames)
    groups = [c for c in ("marker.side_m", "detector") if c in oc.columns]
    strict = range_limits(oc, X, groups, thr, "success", n_boot=N_BOOT, seed=0)
    loose = range_limits(oc, X, groups, thr, "found", n_boot=N_BOOT, seed=0)
    names = {"d_limit_m": "max_distance_m", "ci_lo_m": "max_distance_ci_lo_m", "ci_hi_m": "max_distance_ci_hi_m"}
    strict = strict.rename(columns=names)
    loose = loose.rename(columns=names)
    cols = ["max_distance_m", "max_distance_ci_lo_m", "max_distance_ci_hi_m", "method", "wilson_last_m", "gof_p"]
    rng = strict.merge(loose[groups + cols].rename(columns={c: f"found_{c}" for c in cols}), on=groups)
    rng.to_csv(out / "range.csv", index=False, float_format="%.4g")
    vis = oc[oc["visible"]]
    per = vis.groupby(groups + [X]).agg(n=("success", "size"), k_success=("success", "sum"),
                                         k_found=("found", "sum")).reset_index()
    per.to_csv(out / "range_frames.csv", index=False, float_format="%.4g")

    fpp = sorted(set(int(v) for v in per["n"]))
    fpp_txt = str(fpp[0]) if len(fpp) == 1 else f"{fpp[0]}-{fpp[-1]}"
    steps = np.diff(sorted(set(per[X])))
    L = ["# Range study: maximum recognition distance", "", "## Setup", ""] + setup_lines(info, pts) + [""]
    L += ["The marker stands upright (perpendicular to the optical axis, facing the drone) and the distance is "
          f"stepped out ({len(set(per[X]))} distances, "
          + (f"step {steps.min():g} m" if np.isclose(steps.min(), steps.max()) else f"steps {steps.min():g}-{steps.max():g} m")
          + ", "
          f"{fpp_txt} frames "
          "with the marker in view per distance and detector). The **limit** is the distance where the "
          f"recognition rate falls through {thr:g}: a logistic curve of rate vs distance is fitted to every frame "
          "(binomial maximum likelihood), its crossing is the estimate, and the 95 % interval is the percentile "
          f"bootstrap over {N_BOOT} resamples of each distance's frames. A curve uses all frames around the "
          "transition, so its interval is not tied to the sweep step; the fit's deviance p-value says whether the "
          "curve describes the points (a small p: read the points in `range_frames.csv`). The model-free check "
          f"is the farthest distance whose 95 % Wilson lower bound still reaches {thr:g} (*demonstrated up to*). "
          "*Strict*: all corners within tolerance; *found*: the marker located with corners within the loose "
          "tolerance.", ""]
    rows = []
    for r in rng.to_dict("records"):
        side = r.get("marker.side_m", math.nan)
        rows.append([f"{side * 100:g} cm" if math.isfinite(side) else "-",
                     METHOD_ROWS.get(r["detector"], r["detector"]), _limit_text(r),
                     fmt(r["wilson_last_m"]) + " m" if math.isfinite(r["wilson_last_m"]) else "–",
                     pvalue(r["gof_p"]) if r["method"] == "logistic" else "–",
                     _limit_text(r, "found_"),
                     fmt(r["farthest_any_detection_m"]) + " m" if math.isfinite(r["farthest_any_detection_m"]) else "–",
                     f"{r['n_points']} x {r['min_frames_per_point']}"])
    L += [md_table(["marker", "detector", "limit, strict [95 % CI]", "demonstrated up to (Wilson)",
                    "fit deviance", "limit, found [95 % CI]", "farthest single detection", "points x frames"],
                   rows), ""]
    L += _paper_lines(info, rng, thr)
    for side, g in (pts.groupby("marker.side_m") if "marker.side_m" in pts.columns else [(None, pts)]):
        f = f"range_rate_{int(round(side * 1000)) if side else 0}mm.png"
        fits = rng[np.isclose(rng["marker.side_m"], side)] if side else rng
        plots.range_rate(g, fits, X, "distance camera -> marker (m)", out / f, thr,
                         title=f"Detection rate vs distance, {side * 100:g} cm marker (95 % Wilson CI; "
                               "limit with 95 % CI)" if side else "")
        L += [f"![range {side}]({f})", ""]
    L += ["Files: `range.csv` (limits, intervals, fit), `range_frames.csv` (successes / frames per distance), "
          "`points.csv`, `frames.parquet`.", "", rerun_line(info), ""]
    return "\n".join(L)


def _paper_lines(info, rng, thr) -> list[str]:
    """The comparison with the paper's Section 3.1 claim and the CRA perimeter floor."""
    from mirrorbench.detect.cra import CRAParams
    from mirrorbench.detect.opencv_aruco import REFERENCE_WIDTH_PX

    side = paper.RANGE_MARKER_SIDE_M
    g = rng[np.isclose(rng["marker.side_m"], side)] if "marker.side_m" in rng else rng
    a = g.set_index("detector") if len(g) else None
    if a is None or not {"opencv", "opencv+cra"} <= set(a.index):
        return []
    L = []
    parts = []
    for det in ("opencv", "opencv+cra"):
        r = a.loc[det].to_dict()
        pv, pu = paper.PAPER_RANGE_M[det]
        inside = (r["method"] in ("logistic", "separated")
                  and r["max_distance_ci_lo_m"] <= pv <= r["max_distance_ci_hi_m"])
        parts.append(f"{METHOD_ROWS[det]} {_limit_text(r)} (paper {pv:g} +/- {pu:g} m; "
                     + ("its value lies inside our interval" if inside else "its value lies outside our interval")
                     + ")")
    L.append(f"For the {side * 100:g} cm marker: " + "; ".join(parts) + f". The paper ({paper.RANGE_SOURCE}) gives "
             "no sample size and no rule for its +/- and says the distance depends on lighting.")
    r0, r1 = a.loc["opencv"], a.loc["opencv+cra"]
    if r0["method"] in ("logistic", "separated") and r1["method"] in ("logistic", "separated"):
        overlap = not (r1["max_distance_ci_lo_m"] > r0["max_distance_ci_hi_m"]
                       or r1["max_distance_ci_hi_m"] < r0["max_distance_ci_lo_m"])
        scene = scene_from_info(info)
        cam, recorded = camera_of(info)
        width = cam.width
        p_min = CRAParams().perimeter_min_px * width / REFERENCE_WIDTH_PX
        sq = p_min / 4.0
        d_floor = cam.fx * side / sq
        mk = marker_model(scene)
        sheet = mk.sheet_side_m / mk.side_m
        L.append("")
        L.append(("CRA does not extend the range here (the two intervals overlap). " if overlap else
                  f"CRA moves the limit by {r1['max_distance_m'] - r0['max_distance_m']:+.2f} m (the intervals do not "
                  "overlap). ")
                 + f"CRA's perimeter floor is {CRAParams().perimeter_min_px:g} px at {REFERENCE_WIDTH_PX} px width"
                 + ("" if width == REFERENCE_WIDTH_PX else f" ({p_min:g} px at this {width:g} px frame)")
                 + f", a {sq:g} px square: a {side * 100:g} cm marker face-on shrinks to that at "
                 f"fx x side / {sq:g} px = {cam.fx:.0f} px{'' if recorded else ' (current preset)'} x {side:g} m / "
                 f"{sq:g} px = {d_floor:.2f} m, and a contour "
                 f"that includes the white quiet zone ({(sheet - 1) * 100:.0f} % larger) at {d_floor * sheet:.2f} m"
                 + (" -- beyond that CRA cannot take over, whatever OpenCV does." if overlap else "."))
    L.append("")
    return L
