"""Pure analysis of detectors from the result tables: what each detector claims vs what is true,
where a CRA's successes come from, what the CRA makes of the floor marker's contour, and the pose
from the outer vs the inner marker.

Inputs are the runner's tables (``frames.parquet``: one row per frame x detector x ground-truth
marker x view; ``detections.parquet``: one row per detection; ``poses.parquet``: one row per
correct detection x solver). Outputs are DataFrames / dicts of counts with their 95 % intervals.
No files, no plots, no sentences (the report modules write those).
"""

from __future__ import annotations

import math

import numpy as np

#: A census ``stage`` of 'pass' means the CRA's filters accept the marker's contour.
CENSUS_PASS = "pass"


def _frame_table(frames):
    """One row per point x detector x frame: visible, success, n_dets, n_false."""
    return frames.groupby(["point", "detector", "frame"], sort=False).agg(
        visible=("in_view", "any"), success=("detected", "any"), n_dets=("n_dets_frame", "first"),
        n_false=("n_false_frame", "first")).reset_index()


def detector_claims(frames, dets, detectors=None):
    """Per detector, over every frame of the run: what it claims and what is true.

    Columns: ``detector``, ``n_frames``, ``n_visible`` (frames with a marker wholly in a view),
    ``n_success`` (visible frames with a correct detection), ``n_claimed`` (frames with at least
    one detection: what a count without ground truth -- the paper's -- would call a recognition),
    ``n_claimed_visible``, ``n_claimed_blind`` (claims on frames with no marker in view: all false),
    ``n_false`` (detections matching no marker), ``n_false_frames``, and per method
    (``opencv``/``cra``) ``n_correct_<m>`` / ``n_false_<m>`` detections.
    """
    import pandas as pd

    ft = _frame_table(frames)
    names = list(detectors) if detectors is not None else list(dict.fromkeys(ft["detector"]))
    rows = []
    for det in names:
        g = ft[ft["detector"] == det]
        if g.empty:
            continue
        d = dets[dets["detector"] == det] if len(dets) else dets
        rec = {"detector": det, "n_frames": len(g), "n_visible": int(g["visible"].sum()),
               "n_success": int((g["visible"] & g["success"]).sum()),
               "n_claimed": int((g["n_dets"] > 0).sum()),
               "n_claimed_visible": int(((g["n_dets"] > 0) & g["visible"]).sum()),
               "n_claimed_blind": int(((g["n_dets"] > 0) & ~g["visible"]).sum()),
               "n_false": int(g["n_false"].sum()), "n_false_frames": int((g["n_false"] > 0).sum())}
        for m in ("opencv", "cra"):
            dm = d[d["method"] == m] if len(d) else d
            rec[f"n_correct_{m}"] = int(dm["correct"].sum()) if len(dm) else 0
            rec[f"n_false_{m}"] = int(dm["false_positive"].sum()) if len(dm) else 0
        rows.append(rec)
    return pd.DataFrame(rows)


def success_methods(frames, detector):
    """Per point: visible frames, successes, and successes by the method of the correct detection
    (``n_success_opencv``: some OpenCV detection correct; ``n_success_cra_only``: only a CRA quad
    correct). With a CRA that runs only where OpenCV decoded nothing, ``n_success_cra_only`` is
    exactly that CRA's gain over the same detector without it."""
    import pandas as pd

    f = frames[frames["detector"] == detector]
    rows = []
    for pt, g in f.groupby("point", sort=True):
        per = g.groupby("frame").agg(visible=("in_view", "any"), success=("detected", "any"),
                                     ocv=("method", lambda s: bool((s == "opencv").any())),
                                     cra=("method", lambda s: bool((s == "cra").any())))
        per = per[per["visible"]]
        rows.append({"point": pt, "n_visible": len(per), "n_success": int(per["success"].sum()),
                     "n_success_opencv": int((per["success"] & per["ocv"]).sum()),
                     "n_success_cra_only": int((per["success"] & per["cra"] & ~per["ocv"]).sum())})
    return pd.DataFrame(rows)


def cra_census(frames, detector, x_col="rig.distance_m"):
    """What ``detector``'s CRA makes of the in-view outer marker, per sweep point: from the
    ``cra_contour_vertices`` / ``cra_contour_stage`` columns (the runner's contour census).

    Columns: ``x_col``, ``n`` (outer markers in view), ``n_outlined`` (a contour outlines it),
    ``vertices_median`` / ``vertices_min`` / ``vertices_max`` (approxPolyDP vertices of that
    contour at the CRA's eps), ``n_four`` (4 vertices), ``n_pass`` (every step-5 test passed),
    and ``stages`` ('stage: count, ...', most frequent first). Empty without the columns."""
    import pandas as pd

    if "cra_contour_stage" not in frames.columns:
        return pd.DataFrame()
    f = frames[(frames["detector"] == detector) & (frames["marker"] == "outer") & frames["in_view"]
               & (frames["cra_contour_stage"] != "")]
    rows = []
    for x, g in f.groupby(x_col, sort=True):
        v = g.loc[g["cra_contour_vertices"] >= 0, "cra_contour_vertices"]
        st = g["cra_contour_stage"].value_counts()
        rows.append({x_col: x, "n": len(g), "n_outlined": len(v),
                     "vertices_median": float(v.median()) if len(v) else math.nan,
                     "vertices_min": int(v.min()) if len(v) else -1, "vertices_max": int(v.max()) if len(v) else -1,
                     "n_four": int((v == 4).sum()), "n_pass": int((g["cra_contour_stage"] == CENSUS_PASS).sum()),
                     "stages": ", ".join(f"{k}: {n}" for k, n in st.items())})
    return pd.DataFrame(rows)


def outer_inner_pose(poses, x_col="rig.distance_m", lo=0.6, hi=1.3, solver=None, detector=None,
                     metric="err_t_cm"):
    """Pose error from the outer vs the inner marker of the same frames, per view and sweep point
    in [``lo``, ``hi``] (``x_col`` units; the horizontal distance in metres by default).

    One detector and solver (default: the first non-``gt`` detector, the first solver in the
    table). Columns: ``view``, ``x_col``, ``n_outer``, ``n_inner`` (posed detections), ``n_pairs``
    (frames with both), ``outer_median`` / ``inner_median`` of ``metric`` over the pairs,
    ``diff_median`` (inner - outer, paired) with a paired-bootstrap 95 % interval ``diff_lo`` /
    ``diff_hi``, and ``n_outer_better`` (pairs where the outer's error is smaller). A last row per
    view pools the points (``x_col`` = NaN)."""
    import pandas as pd

    from mirrorbench.bench.paired import paired_error

    if poses.empty or x_col not in poses.columns:
        return pd.DataFrame()
    p = poses
    if detector is None:
        cand = [d for d in dict.fromkeys(p["detector"]) if d != "gt"]
        detector = cand[0] if cand else None
    if solver is None:
        solver = p["solver"].iloc[0]
    p = p[(p["detector"] == detector) & (p["solver"] == solver) & (p[x_col] >= lo - 1e-9) & (p[x_col] <= hi + 1e-9)]
    keys = [c for c in ("variant",) if c in p.columns]
    rows = []
    for view, gv in p.groupby("view", sort=True):
        pooled_o, pooled_i = [], []
        for x, g in gv.groupby(x_col, sort=True):
            idx = keys + ["point", "frame"]
            o = g[g["marker"] == "outer"].groupby(idx)[metric].first()
            i = g[g["marker"] == "inner"].groupby(idx)[metric].first()
            both = o.index.intersection(i.index)
            ov, iv = o.loc[both].to_numpy(float), i.loc[both].to_numpy(float)
            pooled_o.append(ov)
            pooled_i.append(iv)
            rows.append(_pair_row(view, x_col, x, len(o), len(i), ov, iv, paired_error))
        ov, iv = np.concatenate(pooled_o) if pooled_o else np.array([]), np.concatenate(pooled_i) if pooled_i else np.array([])
        n_o = int((gv["marker"] == "outer").sum())
        n_i = int((gv["marker"] == "inner").sum())
        rows.append(_pair_row(view, x_col, math.nan, n_o, n_i, ov, iv, paired_error))
    out = pd.DataFrame(rows)
    out.attrs.update(detector=detector, solver=solver, metric=metric)
    return out


def _pair_row(view, x_col, x, n_o, n_i, ov, iv, paired_error):
    ok = np.isfinite(ov) & np.isfinite(iv)
    ov, iv = ov[ok], iv[ok]
    pe = paired_error(iv, ov)
    return {"view": view, x_col: x, "n_outer": int(n_o), "n_inner": int(n_i), "n_pairs": int(len(ov)),
            "outer_median": float(np.median(ov)) if len(ov) else math.nan,
            "inner_median": float(np.median(iv)) if len(iv) else math.nan,
            "diff_median": pe["median_diff"], "diff_lo": pe["diff_lo"], "diff_hi": pe["diff_hi"],
            "n_outer_better": int((ov < iv).sum())}


def claims_by_point(frames, dets, detector):
    """Per sweep point for one detector: ``n_frames``, ``n_visible``, ``n_success``, ``n_claimed``
    (frames with any detection), ``n_cra_frames`` (frames with a CRA quad), ``n_cra_correct``
    (CRA quads that are correct), ``n_cra_false`` (CRA quads matching no marker within the strict
    tolerance), ``n_cra_false_located`` (of those, quads on frames where the marker was *found* --
    within the loose tolerance -- and nothing was correct: the marker located with imprecise
    corners rather than another shape) and ``n_success_cra_only`` (visible frames whose only
    correct detection is a CRA quad)."""
    import pandas as pd

    fd = frames[frames["detector"] == detector]
    ft = _frame_table(fd)
    found = fd.groupby(["point", "frame"])["found"].any() if "found" in fd.columns else None
    ok = fd.groupby(["point", "frame"])["detected"].any()
    sm = success_methods(frames, detector).set_index("point")
    d = dets[(dets["detector"] == detector) & (dets["method"] == "cra")] if len(dets) else dets
    rows = []
    for pt, g in ft.groupby("point", sort=True):
        dp = d[d["point"] == pt] if len(d) else d
        fp = dp[dp["false_positive"]] if len(dp) else dp
        located = 0
        if found is not None and len(fp):
            keys = list(zip(fp["point"], fp["frame"]))
            located = int(sum(bool(found.get(k, False)) and not bool(ok.get(k, False)) for k in keys))
        rows.append({"point": pt, "n_frames": len(g), "n_visible": int(g["visible"].sum()),
                     "n_success": int((g["visible"] & g["success"]).sum()),
                     "n_claimed": int((g["n_dets"] > 0).sum()),
                     "n_cra_frames": int(dp["frame"].nunique()) if len(dp) else 0,
                     "n_cra_correct": int(dp["correct"].sum()) if len(dp) else 0,
                     "n_cra_false": int(len(fp)), "n_cra_false_located": located,
                     "n_success_cra_only": int(sm.loc[pt, "n_success_cra_only"]) if pt in sm.index else 0})
    return pd.DataFrame(rows)
