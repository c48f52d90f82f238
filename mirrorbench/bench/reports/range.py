"""The range report (``report = "range"``): how far an upright marker is recognised, with an interval
(``range.csv``, ``range_frames.csv`` and one plot per marker size).

The limit is where the recognition rate falls through a level: the experiment's
``success_threshold`` (0.5 in ``experiments/range.toml``; the columns without a level tag) and
:data:`HIGH_LEVEL` (0.9; the ``_p90`` columns). Each is the crossing of a logistic curve of rate vs
distance fitted to every frame, with a percentile-bootstrap 95 % interval
(:func:`mirrorbench.bench.analysis.range_limit`; the same fit and bootstrap replicates for both
levels); the farthest distance whose Wilson lower bound still reaches the level is given next to it
as the model-free check. The paper's "maximum recognition distance" names no rate, so both levels
are shown.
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
#: The second level a limit is given at (besides ``analysis.success_threshold``): the distance up to
#: which the marker is still recognised in 9 frames of 10.
HIGH_LEVEL = 0.9
#: range_limits' columns and the names range.csv gives them.
LIMIT_NAMES = {"d_limit_m": "max_distance_m", "ci_lo_m": "max_distance_ci_lo_m", "ci_hi_m": "max_distance_ci_hi_m"}


def _col(base: str, tag: str = "") -> str:
    """range.csv's name of ``base`` at a level tag ("" for success_threshold, "p90" for 0.9):
    ``max_distance_ci_lo_m`` -> ``max_distance_p90_ci_lo_m``, ``wilson_last_m`` -> ``wilson_last_p90_m``,
    ``method`` -> ``method_p90``."""
    if not tag:
        return base
    if base.startswith("max_distance"):
        return base.replace("max_distance", f"max_distance_{tag}", 1)
    return base[:-2] + f"_{tag}_m" if base.endswith("_m") else f"{base}_{tag}"


def _tag(level: float) -> str:
    return f"p{round(level * 100):d}"


def _outcomes(info, frames):
    import pandas as pd

    oc = frame_outcomes(frames, ("point",))
    pdf = pd.DataFrame([{"point": i, **p} for i, p in enumerate(info["points"])])
    return oc.merge(pdf, on="point", how="left")


def _limit_text(r, pre="", tag="") -> str:
    k = lambda base: pre + _col(base, tag)  # noqa: E731
    m = r[k("method")]
    if m == "logistic":
        lo, hi = r[k("max_distance_ci_lo_m")], r[k("max_distance_ci_hi_m")]
        out = f"{r[k('max_distance_m')]:.2f} m [{lo:.2f}, {hi:.2f}]"
        if lo < r["sweep_min_m"] or hi > r["sweep_max_m"]:
            out += " (**the interval leaves the sweep**: extend it)"
        return out
    if m == "separated":
        return (f"between {r[k('max_distance_ci_lo_m')]:.2f} and {r[k('max_distance_ci_hi_m')]:.2f} m "
                "(no frame in between)")
    if m == "never fails":
        return "beyond the sweep (never below the level)"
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
    strict = range_limits(oc, X, groups, thr, "success", n_boot=N_BOOT, seed=0).rename(columns=LIMIT_NAMES)
    loose = range_limits(oc, X, groups, thr, "found", n_boot=N_BOOT, seed=0).rename(columns=LIMIT_NAMES)
    cols = ["max_distance_m", "max_distance_ci_lo_m", "max_distance_ci_hi_m", "method", "wilson_last_m", "gof_p"]
    rng = strict.merge(loose[groups + cols].rename(columns={c: f"found_{c}" for c in cols}), on=groups)
    # the same limits at HIGH_LEVEL (new columns after the old ones; the fit and gof_p do not depend on the level)
    levels = [(thr, "")]
    if not math.isclose(thr, HIGH_LEVEL):
        hi_tag = _tag(HIGH_LEVEL)
        levels.append((HIGH_LEVEL, hi_tag))
        hcols = ["max_distance_m", "max_distance_ci_lo_m", "max_distance_ci_hi_m", "method", "wilson_last_m",
                 "last_recognised_m", "first_failed_m"]
        for outcome, pre in (("success", ""), ("found", "found_")):
            h = range_limits(oc, X, groups, HIGH_LEVEL, outcome, n_boot=N_BOOT, seed=0).rename(columns=LIMIT_NAMES)
            keep = hcols if outcome == "success" else hcols[:5]
            rng = rng.merge(h[groups + keep].rename(columns={c: pre + _col(c, hi_tag) for c in keep}), on=groups)
    rng["success_threshold"] = thr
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
          "with the marker in view per distance and detector). A **limit** is the distance where the "
          "recognition rate falls through a level -- here " + " and ".join(f"{lv:g}" for lv, _ in levels)
          + ": a logistic curve of rate vs distance is fitted to every frame "
          "(binomial maximum likelihood), its crossing is the estimate, and the 95 % interval is the percentile "
          f"bootstrap over {N_BOOT} resamples of each distance's frames (one fit and one set of replicates for "
          "every level). A curve uses all frames around the "
          "transition, so its interval is not tied to the sweep step; the fit's deviance p-value says whether the "
          "curve describes the points (a small p: read the points in `range_frames.csv`). The model-free check "
          "is the farthest distance whose 95 % Wilson lower bound still reaches the level (*demonstrated up to*). "
          "*Strict*: all corners within tolerance; *found*: the marker located with corners within the loose "
          "tolerance.", ""]
    L += _definition_lines(levels)
    rows = []
    for r in rng.to_dict("records"):
        side = r.get("marker.side_m", math.nan)
        rows.append([f"{side * 100:g} cm" if math.isfinite(side) else "-",
                     METHOD_ROWS.get(r["detector"], r["detector"])]
                    + [_limit_text(r, "", t) for _, t in levels]
                    + [" / ".join(fmt(r[_col("wilson_last_m", t)]) + " m" if math.isfinite(r[_col("wilson_last_m", t)])
                                  else "–" for _, t in levels),
                       pvalue(r["gof_p"]) if r["method"] == "logistic" else "–",
                       " / ".join(_limit_text(r, "found_", t) for _, t in levels),
                       fmt(r["farthest_any_detection_m"]) + " m" if math.isfinite(r["farthest_any_detection_m"]) else "–",
                       f"{r['n_points']} x {r['min_frames_per_point']}"])
    lv = " / ".join(f"{x:g}" for x, _ in levels)
    L += [md_table(["marker", "detector"] + [f"limit at rate {x:g}, strict [95 % CI]" for x, _ in levels]
                   + [f"demonstrated up to (Wilson, {lv})", "fit deviance", f"limit, found ({lv}) [95 % CI]",
                      "farthest single detection", "points x frames"], rows), ""]
    L += _wilson_reach_lines(per, levels)
    L += _paper_lines(info, rng, levels)
    for side, g in (pts.groupby("marker.side_m") if "marker.side_m" in pts.columns else [(None, pts)]):
        f = f"range_rate_{int(round(side * 1000)) if side else 0}mm.png"
        fits = rng[np.isclose(rng["marker.side_m"], side)] if side else rng
        is_paper = side is not None and math.isclose(side, paper.RANGE_MARKER_SIDE_M)
        plots.range_rate(g, fits, X, "distance camera -> marker (m)", out / f, levels,
                         paper_m=({METHOD_ROWS[d]: paper.PAPER_RANGE_M[d] for d in paper.PAPER_RANGE_M}
                                  if is_paper else None),
                         title=(f"Detection rate vs distance, {side * 100:g} cm marker (95 % Wilson CI per point; "
                                "limits with 95 % bootstrap CI)" if side else ""))
        L += [f"![range {side}]({f})", ""]
    L += ["Files: `range.csv` (limits at each level, intervals, fit; the columns without a level tag are at "
          f"`success_threshold` = {thr:g}"
          + "".join(f", the `_{t}` ones at {x:g}" for x, t in levels if t) + "), `range_frames.csv` "
          "(successes / frames per distance), `points.csv`, `frames.parquet`.", "", rerun_line(info), ""]
    return "\n".join(L)


def _wilson_reach_lines(per, levels) -> list[str]:
    """Say when no distance could demonstrate a level (n/n frames have a Wilson lower bound below it)."""
    from mirrorbench.bench.scoring import wilson_ci

    n = int(per["n"].max()) if len(per) else 0
    out = []
    for level, _ in levels:
        if n and wilson_ci(n, n)[0] < level:
            need = next(m for m in range(n, 100000) if wilson_ci(m, m)[0] >= level)
            out.append(f"With {n} frames per distance no distance can *demonstrate* a rate of {level:g}: {n}/{n} has "
                       f"a 95 % Wilson lower bound of {wilson_ci(n, n)[0]:.2f}, and {need} frames, all recognised, "
                       "would be needed; the limit at that level rests on the fitted curve.")
    return out + [""] if out else []


def _definition_lines(levels) -> list[str]:
    """What the paper's range number is, and why a limit needs a level."""
    pv = "; ".join(f"{METHOD_ROWS[d]} {v:g} +/- {u:g} m" for d, (v, u) in paper.PAPER_RANGE_M.items())
    return [f"**Which level is the paper's?** The paper ({paper.RANGE_SOURCE}) gives the *maximum horizontal "
            f"distance at which it can be recognized* for a {paper.RANGE_MARKER_SIDE_M * 100:g} cm marker ({pv}), "
            "\"with specific variations depending on lighting conditions\", and defines it by no rate: it states no "
            "number of frames, no threshold and no rule for its +/-. So any level is our choice, and the limit "
            "moves with it; we give " + " and ".join(f"{x:g}" for x, _ in levels)
            + " (" + ", ".join(f"recognised in {x * 100:g} % of the frames" for x, _ in levels)
            + "), and the farthest single detection, which grows with the number of frames tried.", ""]


def _paper_lines(info, rng, levels) -> list[str]:
    """The comparison with the paper's Section 3.1 claim at every level, and the CRA perimeter floor."""
    from mirrorbench.detect.cra import CRAParams
    from mirrorbench.detect.opencv_aruco import REFERENCE_WIDTH_PX

    side = paper.RANGE_MARKER_SIDE_M
    g = rng[np.isclose(rng["marker.side_m"], side)] if "marker.side_m" in rng else rng
    a = g.set_index("detector") if len(g) else None
    if a is None or not {"opencv", "opencv+cra"} <= set(a.index):
        return []
    L = []
    for level, tag in levels:
        parts = []
        for det in ("opencv", "opencv+cra"):
            r = a.loc[det].to_dict()
            pv, pu = paper.PAPER_RANGE_M[det]
            m = r[_col("method", tag)]
            lo, hi = r[_col("max_distance_ci_lo_m", tag)], r[_col("max_distance_ci_hi_m", tag)]
            if m in ("logistic", "separated"):
                inside = lo <= pv <= hi
                overlap = not (pv + pu < lo or pv - pu > hi)
                where = ("its value lies inside our interval" if inside else
                         "its value lies outside our interval, " + ("but its +/- reaches it" if overlap else
                                                                  "and so does its whole +/- range"))
            else:
                where = "no limit to compare within the sweep"
            parts.append(f"{METHOD_ROWS[det]} {_limit_text(r, '', tag)} (paper {pv:g} +/- {pu:g} m; {where})")
        L.append(f"- At rate {level:g}, {side * 100:g} cm marker: " + "; ".join(parts) + ".")
    L.append("")
    L.append(f"The paper ({paper.RANGE_SOURCE}) gives no sample size and no rule for its +/- and says the distance "
             "depends on lighting.")
    a0 = a.loc["opencv"]
    gap = a.loc["opencv+cra", "max_distance_m"] - a0["max_distance_m"]
    paper_gap = paper.PAPER_RANGE_M["opencv+cra"][0] - paper.PAPER_RANGE_M["opencv"][0]
    if all(a.loc[d, "method"] == "logistic" for d in ("opencv", "opencv+cra")):
        L[-1] += (f" Its CRA gain is {paper_gap:+g} m; ours is {gap:+.2f} m at rate {levels[0][0]:g}"
                  + "".join(f", {a.loc['opencv+cra', _col('max_distance_m', t)] - a0[_col('max_distance_m', t)]:+.2f} m "
                            f"at {x:g}" for x, t in levels[1:]) + ".")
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
