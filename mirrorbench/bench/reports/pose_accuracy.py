"""The pose-accuracy report (``report = "pose_accuracy"``): pose errors per detector, view and
solver (``pose_summary.csv`` and plots)."""

from __future__ import annotations

from mirrorbench.bench import plots, scoring
from mirrorbench.bench.analysis import median_ci, pose_summary, with_points
from mirrorbench.bench.markdown import METHOD_ROWS, fmt, md_table, mismatch, rerun_line, setup_lines, sig
from mirrorbench.bench.results import sweep_x_col


def write(info, frames, poses, dets, pts, out):
    x = sweep_x_col(info)
    summ = pose_summary(info, poses)
    L = [f"# Pose accuracy: {info['experiment']['name']}", "", "## Setup", ""] + setup_lines(info, pts) + [""]
    L += ["Each correct detection is solved by every solver; errors are against the exact ground truth of the "
          "REAL marker in the REAL camera (mirror-view detections go through the mirror virtual->real "
          "conversion). `err_t_cm`: translation error (cm); `err_rot_deg`: rotation error (deg); `*_body_*`: "
          "the same in the body frame (with the evaluator's camera->body extrinsic); a *flip* is a rotation "
          f"error above {scoring.FLIP_ROT_DEG:g} deg (planar ambiguity). The `gt` detector feeds the exact "
          "corner pixels: its error is the solver + model (mirror conversion, calibration) part alone; the "
          "difference to a real detector is the detection part.", ""]
    if summ.empty:
        L += ["No correct detection: no pose to score.", ""]
        return "\n".join(L)
    summ.to_csv(out / "pose_summary.csv", index=False, float_format="%.6g")
    xs = 100.0 if x == "rig.distance_m" else 1.0
    xl = "horizontal distance (cm)" if x == "rig.distance_m" else x
    for det in summ["detector"].unique():
        s = summ[summ.detector == det]
        for metric, yl in (("err_t_cm", "translation error (cm)"), ("err_rot_deg", "rotation error (deg)")):
            f = f"pose_{metric}_{det.replace('+', '_')}.png"
            plots.pose_error_vs(s, x if x in s.columns else "point", xl, out / f, metric, yl, xs,
                                title=f"{METHOD_ROWS.get(det, det)} corners: median, 25-75 % band")
            L += [f"![{metric} {det}]({f})", ""]
    L += ["## Median errors by view and solver", "",
          "`n`: poses (correct detections x this solver) over all distances, and their spread over the distances; "
          "*pooled median*: the median of all those poses with its distribution-free 95 % interval (order "
          "statistics); *median of medians*: the median over distances of each distance's median (every distance "
          "weighs the same).", ""]
    pp = with_points(poses, info)
    for det in summ["detector"].unique():
        s = summ[summ.detector == det]
        rows = []
        for (view, solver), g in s.groupby(["view", "solver"]):
            q = pp[(pp.detector == det) & (pp.view == view) & (pp.solver == solver)]
            mt, lt, ht = median_ci(q["err_t_cm"])
            mr, lr, hr = median_ci(q["err_rot_deg"])
            nn = g["n"]
            rows.append([view, solver, f"{int(nn.sum())} ({len(g)} distances, {int(nn.min())}-{int(nn.max())} each)",
                         f"{sig(mt)} [{sig(lt)}, {sig(ht)}]", sig(g["err_t_cm_median"].median()),
                         f"{sig(mr)} [{sig(lr)}, {sig(hr)}]", sig(g["err_t_body_cm_median"].median()),
                         fmt(float((q["flip"]).mean()) if len(q) else float("nan"), 2),
                         sig(g["solve_time_ms_median"].median())])
        L += [f"### {METHOD_ROWS.get(det, det)}", "",
              md_table(["view", "solver", "n", "pooled median err_t (cm) [95 % CI]", "median of medians err_t (cm)",
                        "pooled median err_rot (deg) [95 % CI]", "median body err_t (cm)", "flip rate",
                        "solve (ms)"], rows), ""]
    gt = summ[(summ.detector == "gt") & (summ.view == "mirror")]
    if len(gt):
        per = gt.groupby("solver").agg(t=("err_t_cm_p90", "max"), r=("err_rot_deg_p90", "max")).reset_index()
        L += ["## The mirror conversion", "",
              "With exact corners, the top-view pose (the virtual marker solved, then reflected to the real one; "
              "`householder`: D T G with the mirror's reflection, `@paper`: the paper's virtual camera, Eqs. 1-10) "
              "carries only the conversion's own error plus the solver's numerical error (and, in mismatch mode, "
              "the calibration error). Worst 90th percentile over distances: " +
              "; ".join(f"{r.solver}{'' if '@' in r.solver else ' (householder)'}: {r.t:.3g} cm, {r.r:.3g} deg"
                        for r in per.itertuples()) + ".", ""]
    dets_real = [d for d in summ["detector"].unique() if d != "gt"]
    if "gt" in set(summ["detector"]) and dets_real:
        prim = info["experiment"]["solvers"][0]
        rows = []
        for det in dets_real:
            for view in ("forward", "mirror"):
                g0 = summ[(summ.detector == "gt") & (summ.view == view) & (summ.solver == prim)]
                g1 = summ[(summ.detector == det) & (summ.view == view) & (summ.solver == prim)]
                if len(g0) and len(g1):
                    t0, t1 = g0["err_t_cm_median"].median(), g1["err_t_cm_median"].median()
                    r0, r1 = g0["err_rot_deg_median"].median(), g1["err_rot_deg_median"].median()
                    rows.append([METHOD_ROWS.get(det, det), view, sig(t0), sig(t1), sig(r0), sig(r1)])
        if rows:
            L += ["## Calibration vs detection", "",
                  f"Median over distances of the per-distance median error ({prim}): with exact corners (`gt`: "
                  "solver + model/calibration only) and with the detector's corners (everything). "
                  + (f"The evaluator's model is exact here, so the `gt` column is the solver's numerical error "
                     f"(at most {sig(max(float(r[2]) for r in rows))} cm, {sig(max(float(r[4]) for r in rows))} deg "
                     "here)." if not mismatch(info) else "The evaluator's model is perturbed (see Setup): the `gt` column "
                     "is the calibration part of the error."), "",
                  md_table(["detector", "view", "err_t gt (cm)", "err_t detector (cm)", "err_rot gt (deg)",
                             "err_rot detector (deg)"], rows), ""]
    L += _outer_inner(info, frames, poses)
    L += ["Files: `pose_summary.csv`, `poses.parquet` (one row per detection x solver), `points.csv`.", "",
          rerun_line(info), ""]
    return "\n".join(L)


#: The near range where both nested markers can be in view (horizontal distance, m).
OUTER_INNER_RANGE_M = (0.6, 1.3)


def _outer_inner(info, frames, poses) -> list[str]:
    """Pose from the outer vs the inner marker of the same frames at 0.6-1.3 m, per view."""
    from mirrorbench.bench import detection_analysis as da
    from mirrorbench.bench.markdown import wilson_text

    x = "rig.distance_m"
    lo, hi = OUTER_INNER_RANGE_M
    if poses.empty or x not in poses.columns:
        return []
    prim = info["experiment"]["solvers"][0]
    real = [d for d in dict.fromkeys(poses["detector"]) if d != "gt"]
    L = []
    for det in real:
        tt = da.outer_inner_pose(poses, x, lo, hi, solver=prim, detector=det, metric="err_t_cm")
        tr = da.outer_inner_pose(poses, x, lo, hi, solver=prim, detector=det, metric="err_rot_deg")
        if tt.empty or not tt["n_pairs"].sum():
            continue
        if not L:
            L += ["## Outer vs inner marker", "",
                  f"At {lo * 100:.0f}-{hi * 100:.0f} cm the nested marker's outer and inner parts can both be in a "
                  "view. Each row compares the pose from the outer with the pose from the inner marker on the SAME "
                  f"frames ({prim}; paired: the inner's error minus the outer's, median with a paired-bootstrap 95 % "
                  "interval; *outer better*: pairs where the outer's error is smaller).", ""]
        fr = frames[(frames["detector"] == det) & frames["in_view"] & (frames[x] >= lo - 1e-9) & (frames[x] <= hi + 1e-9)]
        rec = []
        for view in ("mirror", "forward"):
            parts = []
            for m in ("outer", "inner"):
                g = fr[(fr["view"] == view) & (fr["marker"] == m)]
                if len(g):
                    parts.append(f"{m} {wilson_text(int(g['detected'].sum()), len(g))}")
            if parts:
                rec.append(f"{'top (mirror)' if view == 'mirror' else 'forward'} view: " + ", ".join(parts))
        rows = []
        for a, b in zip(tt.itertuples(), tr.itertuples()):
            where = "all" if not (a[2] == a[2]) else f"{a[2] * 100:.0f} cm"
            rows.append([a.view, where, a.n_outer, a.n_inner, a.n_pairs, sig(a.outer_median), sig(a.inner_median),
                         (f"{a.diff_median:+.3g} [{a.diff_lo:+.3g}, {a.diff_hi:+.3g}]" if a.n_pairs else "–"),
                         (wilson_text(a.n_outer_better, a.n_pairs) if a.n_pairs else "–"),
                         sig(b.outer_median), sig(b.inner_median),
                         (f"{b.diff_median:+.3g} [{b.diff_lo:+.3g}, {b.diff_hi:+.3g}]" if b.n_pairs else "–")])
        L += [f"### {METHOD_ROWS.get(det, det)}", "",
              "Detected (strict corners) where in view, " + "; ".join(rec) + ".", "",
              md_table(["view", "distance", "outer posed", "inner posed", "pairs", "outer err_t (cm)",
                        "inner err_t (cm)", "inner - outer err_t (cm) [95 % CI]", "outer better",
                        "outer err_rot (deg)", "inner err_rot (deg)", "inner - outer err_rot (deg) [95 % CI]"], rows), ""]
        for a, b in zip(tt[tt[x].isna()].itertuples(), tr[tr[x].isna()].itertuples()):
            if not a.n_pairs:
                continue
            worse = a.diff_lo > 0
            L.append(f"- {'Top (mirror)' if a.view == 'mirror' else 'Forward'} view, {a.n_pairs} frames with both: the "
                     f"inner marker's translation error is {a.diff_median:+.3g} cm (95 % CI {a.diff_lo:+.3g} to "
                     f"{a.diff_hi:+.3g}) off the outer's, its rotation error {b.diff_median:+.3g} deg "
                     f"({b.diff_lo:+.3g} to {b.diff_hi:+.3g}); the outer is better in "
                     f"{wilson_text(a.n_outer_better, a.n_pairs)} of them"
                     + (": the paper's priority (outer before inner) is the right one here." if worse else
                        ": no significant difference in translation here." if a.diff_lo <= 0 <= a.diff_hi else
                        ": the inner marker gives the smaller error here."))
        L.append("")
    return L


