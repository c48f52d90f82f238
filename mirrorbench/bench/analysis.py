"""Pure analysis functions of the reports: tables in, tables or numbers out (no files, no plots).

Units: SI in the inputs (``distance_m``), cm where a name says so (``distance_cm``).
"""

from __future__ import annotations

import math

import numpy as np
from mirrorbench.optics import camera_model, camera_mount, mirror_model

#: A variant has dropped off at the first distance whose rate is < this fraction of its best.
DROP_THRESHOLD = 0.5
#: The distance column of the realism ablation.
X_COL = "rig.distance_m"


def table1_geometry_search(scene, distances_m, pitches, tilts, heights):
    """For each (camera pitch, mirror tilt, height): which of ``distances_m`` put the whole flat
    marker inside some view (optics model only, no rendering). Returns a DataFrame with
    ``pitch_deg``, ``tilt_deg``, ``height_m``, ``frac_seen``, ``all_seen``, ``top_view`` (the mirror
    shows the marker somewhere on the floor ahead: the mirrored system still works), ``views`` (per
    distance: f forward, m mirror, b both, - none) and ``unseen_cm``."""
    import pandas as pd

    from mirrorbench.optics.coverage import marker_boundary_cam
    from mirrorbench.optics.mirror import points_in_views
    from mirrorbench.transforms import inv_T

    cam = camera_model(scene)
    side = scene.marker.side_m
    rows = []
    for h in heights:
        near = [0.2 + 0.2 * i for i in range(int(h / 0.2) + 2)]  # a top view looks down near the drone
        ds = list(distances_m) + near
        for p in pitches:
            for t in tilts:
                sc = scene.with_overrides({"mount.tilt_down_deg": float(p), "mirror.tilt_deg": float(t),
                                           "rig.height_m": float(h), "rig.distance_m": 0.0})
                mount = camera_mount(sc)
                geom = mirror_model(sc).geometry(mount)
                T_world_marker = sc.T_world_marker()
                T_world_cam0 = sc.T_world_body(mount.T_body_cam) @ mount.T_body_cam
                yaw = math.radians(sc.rig.yaw_deg)
                heading = np.array([math.cos(yaw), math.sin(yaw), 0.0])
                boundaries = []
                for d in ds:
                    T_world_cam = T_world_cam0.copy()
                    T_world_cam[:3, 3] -= float(d) * heading   # the rig moves back along the heading
                    boundaries.append(marker_boundary_cam(inv_T(T_world_cam) @ T_world_marker, side, 8))
                # one call for every distance (the model is per point): (distance, sample) -> visible
                with np.errstate(invalid="ignore", divide="ignore"):
                    v = points_in_views(cam, geom, np.concatenate(boundaries))
                fwd = v["forward"]["visible"].reshape(len(ds), -1).all(axis=1)
                mir = v["mirror"]["visible"].reshape(len(ds), -1).all(axis=1)
                top_view = bool(mir.any())
                unseen = [round(d * 100) for d, f, m in zip(distances_m, fwd, mir) if not (f or m)]
                seen_by = ["b" if f and m else "f" if f else "m" if m else "-"
                           for f, m in zip(fwd[:len(distances_m)], mir[:len(distances_m)])]
                rows.append({"pitch_deg": p, "tilt_deg": t, "height_m": h,
                             "frac_seen": 1 - len(unseen) / len(distances_m), "all_seen": not unseen,
                             "top_view": top_view, "views": "".join(seen_by),
                             "unseen_cm": " ".join(str(u) for u in unseen)})
    return pd.DataFrame(rows)


def side_px(frames, d_cm) -> float:
    """Median outer-marker side (px) in view at a distance (cm)."""
    f = frames[(frames["marker"] == "outer") & frames["in_view"] & ((frames["rig.distance_m"] * 100).round() == d_cm)]
    return float(f["side_px"].median()) if len(f) else math.nan


def pose_summary(info, poses):
    """Per point x detector x view x solver: n and median / p25 / p75 / p90 of each pose error."""
    import pandas as pd

    if poses.empty:
        return pd.DataFrame()
    pdf = pd.DataFrame([{"point": i, **p} for i, p in enumerate(info["points"])])
    keys = [c for c in pdf.columns if c != "point"]
    poses = poses.drop(columns=[c for c in keys if c in poses.columns]).merge(pdf, on="point")
    metrics = ["err_t_cm", "err_rot_deg", "err_t_body_cm", "err_rot_body_deg"]
    rows = []
    for kv, g in poses.groupby(["point", "detector", "view", "solver"], sort=False):
        rec = dict(zip(["point", "detector", "view", "solver"], kv))
        rec.update({k: g[k].iloc[0] for k in keys})
        rec["n"] = int(g["err_t_cm"].notna().sum())
        rec["distance_m_mean"] = float(g["distance_m"].mean())
        for m in metrics:
            v = g[m].dropna()
            for q, name in ((50, "median"), (25, "p25"), (75, "p75"), (90, "p90")):
                rec[f"{m}_{name}"] = float(np.percentile(v, q)) if len(v) else math.nan
        rec["flip_rate"] = float(g["flip"].mean()) if len(g) else math.nan
        rec["ambiguous_rate"] = float(g["ambiguous"].mean()) if len(g) else math.nan
        rec["solve_time_ms_median"] = float(g["solve_time_s"].median() * 1000)
        rows.append(rec)
    return pd.DataFrame(rows)


def drop_off(distances_cm, rates) -> float:
    """First distance (cm) from which on every rate is < DROP_THRESHOLD x the best; NaN if none."""
    d = np.asarray(distances_cm, float)
    r = np.asarray(rates, float)
    order = np.argsort(d)
    d, r = d[order], r[order]
    ok = np.isfinite(r)
    if not ok.any():
        return math.nan
    best = np.nanmax(r)
    low = ~ok | (r < DROP_THRESHOLD * best)
    for i in range(len(d)):
        if low[i:].all() and ok[i:].any():
            return float(d[i])
    return math.nan


def realism_tables(info, frames, dets, pts):
    """(long table, wide rate table, false-positive table, CRA-gain table) as DataFrames."""
    import pandas as pd

    variants = list(info["experiment"].get("variants") or {}) or sorted(pts["variant"].unique())
    pts = pts.copy()
    pts["distance_cm"] = (pts[X_COL] * 100).round().astype(int)
    long = pts[["variant", "distance_cm", "detector", "n_frames", "n_visible", "detection_rate", "rate_ci_lo",
                "rate_ci_hi", "found_rate", "fp_rate", "fp_per_frame", "corner_rmse_px", "processing_fps"]]
    long = long.assign(_v=long["variant"].map({v: i for i, v in enumerate(variants)}))
    long = long.sort_values(["_v", "detector", "distance_cm"]).drop(columns="_v").reset_index(drop=True)

    rows = []
    for (v, det), g in long.groupby(["variant", "detector"], sort=False):
        rec = {"variant": v, "detector": det}
        for _, r in g.iterrows():
            rec[f"{int(r['distance_cm'])}cm"] = r["detection_rate"]
        rec["mean_visible"] = float(np.nanmean(g["detection_rate"])) if g["detection_rate"].notna().any() else math.nan
        rec["drop_off_cm"] = drop_off(g["distance_cm"].to_numpy(), g["detection_rate"].to_numpy())
        rows.append(rec)
    wide = pd.DataFrame(rows)

    # false positives: the frame table has one n_false_frame per frame x detector
    per_frame = frames.groupby(["variant", "point", "frame", "detector"], sort=False)["n_false_frame"].first()
    fp = per_frame.reset_index().groupby(["variant", "detector"], sort=False).agg(
        n_frames=("n_false_frame", "size"), n_false=("n_false_frame", "sum"),
        fp_rate=("n_false_frame", lambda s: float((s > 0).mean())),
        fp_per_frame=("n_false_frame", "mean")).reset_index()
    if len(dets) and "false_positive" in dets:
        by_m = dets[dets["false_positive"]].groupby(["variant", "detector", "method"]).size().unstack(fill_value=0)
        for m in ("opencv", "cra"):
            col = by_m[m] if m in by_m.columns else 0
            fp = fp.merge(pd.DataFrame({f"n_false_{m}": col}).reset_index() if m in by_m.columns else
                          fp[["variant", "detector"]].assign(**{f"n_false_{m}": 0}),
                          on=["variant", "detector"], how="left")
            fp[f"n_false_{m}"] = fp[f"n_false_{m}"].fillna(0).astype(int)
    else:
        fp["n_false_opencv"] = 0
        fp["n_false_cra"] = 0
    # Which false detections are the marker itself (its outer/inner ID decoded, corners out of
    # tolerance) and which are something else (another ID, or an ID-less CRA quad).
    mk = info.get("scene", {}).get("marker", {})
    ids = {int(mk.get("outer_id", -2)), int(mk.get("inner_id", -2))}
    if len(dets) and "false_positive" in dets:
        f = dets[dets["false_positive"]]
        own = f[f["id"].isin(ids)].groupby(["variant", "detector"]).size().rename("n_false_marker_id")
        fp = fp.merge(own.reset_index(), on=["variant", "detector"], how="left")
        fp["n_false_marker_id"] = fp["n_false_marker_id"].fillna(0).astype(int)
    else:
        fp["n_false_marker_id"] = 0
    fp["n_false_other"] = fp["n_false"].astype(int) - fp["n_false_marker_id"]
    # CRA's chances: frames where OpenCV alone returned nothing (the fused detector then runs CRA)
    if "opencv" in set(frames["detector"]):
        none = (frames[frames["detector"] == "opencv"].groupby(["variant", "point", "frame"])["n_dets_frame"]
                .first() == 0).groupby("variant").sum().rename("n_frames_opencv_none")
        fp = fp.merge(none.reset_index(), on="variant", how="left")
    n_cra = (dets[dets["method"] == "cra"].groupby(["variant", "detector"]).size().rename("n_cra_detections")
             if len(dets) else None)
    if n_cra is not None and len(n_cra):
        fp = fp.merge(n_cra.reset_index(), on=["variant", "detector"], how="left")
    else:
        fp["n_cra_detections"] = 0
    fp["n_cra_detections"] = fp["n_cra_detections"].fillna(0).astype(int)

    gain = []
    for v in variants:
        a = wide[(wide["variant"] == v) & (wide["detector"] == "opencv+cra")]
        b = wide[(wide["variant"] == v) & (wide["detector"] == "opencv")]
        if len(a) and len(b):
            ga = long[(long["variant"] == v) & (long["detector"] == "opencv+cra")].set_index("distance_cm")
            gb = long[(long["variant"] == v) & (long["detector"] == "opencv")].set_index("distance_cm")
            d = ga["detection_rate"] - gb["detection_rate"]
            gain.append({"variant": v, "mean_rate_opencv_cra": float(a["mean_visible"].iloc[0]),
                         "mean_rate_opencv": float(b["mean_visible"].iloc[0]),
                         "cra_gain": float(a["mean_visible"].iloc[0] - b["mean_visible"].iloc[0]),
                         "cra_gain_max": float(d.max()) if d.notna().any() else math.nan,
                         "cra_gain_max_at_cm": int(d.idxmax()) if d.notna().any() else -1})
    return long, wide, fp, pd.DataFrame(gain)


# ----------------------------------------------------------------------------- per-frame outcomes
def frame_outcomes(frames, point_cols=("point",)):
    """One row per point x detector x frame: ``success`` (some marker correctly detected),
    ``found`` (loose criterion), ``visible`` (some marker wholly inside a view) -- the same
    per-frame reduction as :func:`mirrorbench.bench.scoring.aggregate_points`."""
    key = list(point_cols) + ["detector", "frame"]
    agg = {"success": ("detected", "any"), "visible": ("in_view", "any")}
    agg["found"] = ("found", "any") if "found" in frames.columns else ("detected", "any")
    return frames.groupby(key, sort=False).agg(**agg).reset_index()


def effective_rate_ci(frames, point_cols=("point",), n_boot: int = 2000, seed: int = 0, conf: float = 0.95):
    """Percentile-bootstrap interval of the effective recognition rate (successes per second of
    processing, :func:`mirrorbench.bench.scoring.aggregate_points`' ``effective_rate_fps`` = successful
    frames / total processing time) per point x detector: the frames are resampled with replacement,
    each with its success and its processing time (``n_boot`` resamples, fixed ``seed``), so the
    interval carries both the binomial and the timing variation. Returns point cols, ``detector``,
    ``effective_rate_fps``, ``effective_rate_fps_ci_lo``, ``effective_rate_fps_ci_hi`` (NaN where no
    frame shows the marker, as in ``aggregate_points``)."""
    import pandas as pd

    point_cols = list(point_cols)
    per = frames.groupby(point_cols + ["detector", "frame"], sort=False).agg(
        success=("detected", "any"), visible=("in_view", "any"), t=("proc_time_s", "first")).reset_index()
    rng = np.random.default_rng(seed)
    q = (1 - conf) / 2
    rows = []
    for kv, g in per.groupby(point_cols + ["detector"], sort=False):
        kv = kv if isinstance(kv, tuple) else (kv,)
        k = g["success"].to_numpy(float)
        t = g["t"].to_numpy(float)
        rec = dict(zip(point_cols + ["detector"], kv))
        if not g["visible"].any() or t.sum() <= 0:
            rec.update(effective_rate_fps=math.nan, effective_rate_fps_ci_lo=math.nan, effective_rate_fps_ci_hi=math.nan)
        else:
            idx = rng.integers(0, len(k), size=(n_boot, len(k)))
            with np.errstate(divide="ignore", invalid="ignore"):
                b = k[idx].sum(1) / t[idx].sum(1)
            b = b[np.isfinite(b)]
            rec.update(effective_rate_fps=float(k.sum() / t.sum()), effective_rate_fps_ci_lo=float(np.quantile(b, q)),
                       effective_rate_fps_ci_hi=float(np.quantile(b, 1 - q)))
        rows.append(rec)
    return pd.DataFrame(rows)


# ----------------------------------------------------------------------------- range limit
def logistic_fit(d, k, n, ridge: float = 1e-6, iters: int = 100):
    """Maximum-likelihood fit of p(d) = 1 / (1 + exp(s (d - d50))) to ``k`` successes of ``n``
    frames at distances ``d`` (binomial likelihood: every frame counts), by Newton-Raphson on
    logit p = a + b (d - mean d). ``k`` may be 2-D (replicates x points): all rows are fitted at
    once. A tiny ridge on b keeps a perfectly separated sample finite (its MLE slope is infinite;
    d50 then lies in the gap). Returns (d50, s) as floats or arrays."""
    from scipy.special import expit

    d = np.asarray(d, float)
    n = np.asarray(n, float)
    K = np.atleast_2d(np.asarray(k, float))
    dm = float(np.average(d, weights=n))
    x = d - dm
    r0 = np.clip(K.sum(1) / n.sum(), 1e-3, 1 - 1e-3)
    a = np.log(r0 / (1 - r0))
    b = np.full(len(K), -1.0 / (float(np.ptp(d)) or 1.0))
    for _ in range(iters):
        p = expit(a[:, None] + b[:, None] * x)
        w = n * p * (1 - p)
        g0 = (K - n * p).sum(1)
        g1 = ((K - n * p) * x).sum(1) - ridge * b
        h00 = w.sum(1) + 1e-12
        h01 = (w * x).sum(1)
        h11 = (w * x * x).sum(1) + ridge
        det = h00 * h11 - h01 * h01
        da = (h11 * g0 - h01 * g1) / det
        db = (h00 * g1 - h01 * g0) / det
        step = np.maximum(1.0, np.abs(db) * (float(np.ptp(d)) or 1.0) / 4.0)   # damp huge slope steps
        a, b = a + da / step, b + db / step
        if np.all(np.abs(da) + np.abs(db) * (float(np.ptp(d)) or 1.0) < 1e-10):
            break
    with np.errstate(divide="ignore"):
        d50 = dm - a / b
    s = -b
    if np.ndim(k) == 1:
        return float(d50[0]), float(s[0])
    return d50, s


def range_limit(d, k, n, level: float = 0.5, n_boot: int = 400, seed: int = 0, conf: float = 0.95) -> dict:
    """The distance at which the recognition rate falls through ``level``, with a confidence interval.

    Model: a logistic curve of rate vs distance fitted to every frame (:func:`logistic_fit`), its
    ``level`` crossing ``d_limit``; interval: percentile bootstrap (``n_boot`` replicates, each
    point's frames resampled with replacement, fixed ``seed``). ``gof_p``: deviance goodness of
    fit against chi-square with points - 2 degrees of freedom (approximate with few frames per
    point; small = the curve does not describe the points, read the points then).
    When the sample is perfectly separated (every frame up to some distance succeeds, every frame
    beyond fails) no curve is identifiable: the interval is then the gap between the last all-success
    and the first all-failure distance (``method`` "separated"). Also returns the model-free
    ``wilson_last_m``: the farthest distance whose 95 % Wilson lower bound reaches ``level``.
    """
    from scipy.stats import chi2

    from mirrorbench.bench.scoring import wilson_ci

    d = np.asarray(d, float)
    k = np.asarray(k, float)
    n = np.asarray(n, float)
    keep = n > 0
    d, k, n = d[keep], k[keep], n[keep]
    order = np.argsort(d)
    d, k, n = d[order], k[order], n[order]
    out = {"n_points": int(len(d)), "n_frames": int(n.sum()), "min_frames_per_point": int(n.min()) if len(n) else 0,
           "d_limit_m": math.nan, "ci_lo_m": math.nan, "ci_hi_m": math.nan, "slope_per_m": math.nan,
           "gof_p": math.nan, "method": "none", "wilson_last_m": math.nan}
    if not len(d):
        return out
    lbs = [wilson_ci(ki, ni)[0] for ki, ni in zip(k, n)]
    good = [di for di, lb in zip(d, lbs) if lb >= level]
    out["wilson_last_m"] = float(max(good)) if good else math.nan
    rate = k / n
    if (rate >= level).all() or (rate < level).all():
        out["method"] = "never fails" if (rate >= level).all() else "never recognised"
        return out
    # perfect separation: all-success up to some index, all-failure after it
    for i in range(len(d) - 1):
        if (k[: i + 1] == n[: i + 1]).all() and (k[i + 1:] == 0).all():
            out.update(method="separated", d_limit_m=float((d[i] + d[i + 1]) / 2), ci_lo_m=float(d[i]),
                       ci_hi_m=float(d[i + 1]))
            return out
    d50, s = logistic_fit(d, k, n)
    shift = math.log(1 / level - 1) / s     # p(d) = level (0 for level 0.5)
    p_hat = np.clip(1 / (1 + np.exp(s * (d - d50))), 1e-12, 1 - 1e-12)
    with np.errstate(divide="ignore", invalid="ignore"):
        dev = 2 * np.sum(np.where(k > 0, k * np.log(k / (n * p_hat)), 0.0)
                         + np.where(n - k > 0, (n - k) * np.log((n - k) / (n * (1 - p_hat))), 0.0))
    rng = np.random.default_rng(seed)
    kb = rng.binomial(n.astype(int), rate, size=(n_boot, len(d))).astype(float)
    b50, bs = logistic_fit(d, kb, n)
    boot = b50 + np.log(1 / level - 1) / bs
    boot = boot[np.isfinite(boot)]
    q = (1 - conf) / 2
    out.update(method="logistic", d_limit_m=float(d50 + shift), slope_per_m=float(s),
               gof_p=float(chi2.sf(dev, max(1, len(d) - 2))),
               ci_lo_m=float(np.quantile(boot, q)) if len(boot) else math.nan,
               ci_hi_m=float(np.quantile(boot, 1 - q)) if len(boot) else math.nan)
    return out


def range_limits(outcomes, x_col="rig.distance_m", group_cols=("marker.side_m", "detector"),
                 level: float = 0.5, outcome: str = "success", n_boot: int = 400, seed: int = 0):
    """:func:`range_limit` per group (marker size x detector) from per-frame outcomes
    (:func:`frame_outcomes` with the sweep values merged in); visible frames only. Adds the last
    recognised and the first failed distance (rate vs ``level``) and the farthest single success."""
    import pandas as pd

    vis = outcomes[outcomes["visible"]]
    group_cols = [c for c in group_cols if c in vis.columns]
    rows = []
    for kv, g in vis.groupby(group_cols, sort=False):
        kv = kv if isinstance(kv, tuple) else (kv,)
        per = g.groupby(x_col)[outcome].agg(["sum", "size"]).reset_index().sort_values(x_col)
        d = per[x_col].to_numpy(float)
        k = per["sum"].to_numpy(float)
        n = per["size"].to_numpy(float)
        r = range_limit(d, k, n, level, n_boot=n_boot, seed=seed)
        rate = k / n
        last_good, first_fail = math.nan, math.nan
        for i in range(len(d)):
            if rate[i] >= level:
                last_good = d[i]
            elif math.isfinite(last_good):
                first_fail = d[i]
                break
        rows.append({**dict(zip(group_cols, kv)), **r, "sweep_min_m": float(d.min()), "sweep_max_m": float(d.max()),
                     "last_recognised_m": last_good, "first_failed_m": first_fail,
                     "farthest_any_detection_m": float(d[k > 0].max()) if (k > 0).any() else math.nan})
    return pd.DataFrame(rows)


def with_points(df, info):
    """``df`` (with a ``point`` column) with the sweep values of each point merged in (run.json)."""
    import pandas as pd

    pdf = pd.DataFrame([{"point": i, **p} for i, p in enumerate(info["points"])])
    drop = [c for c in pdf.columns if c != "point" and c in df.columns]
    return df.drop(columns=drop).merge(pdf, on="point", how="left")


def median_ci(values, conf: float = 0.95):
    """(median, lo, hi): the sample median with its distribution-free interval from order
    statistics (the binomial(n, 1/2) ranks j < k with P(j <= B < k) >= ``conf``); NaN-free input.
    (nan, nan, nan) for no values; the interval is (min, max) when n is too small for ``conf``."""
    from scipy.stats import binom

    v = np.sort(np.asarray(values, float)[np.isfinite(np.asarray(values, float))])
    n = len(v)
    if n == 0:
        return math.nan, math.nan, math.nan
    med = float(np.median(v))
    a = (1 - conf) / 2
    j = int(binom.ppf(a, n, 0.5))          # P(B <= j) >= a/2-ish: lower rank (1-based j is v[j-1])
    k = int(binom.isf(a, n, 0.5)) + 1      # upper rank
    lo = float(v[max(j - 1, 0)]) if j >= 1 else float(v[0])
    hi = float(v[min(k - 1, n - 1)])
    return med, lo, hi
