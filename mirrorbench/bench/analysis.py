"""Pure analysis functions of the reports: tables in, tables or numbers out (no files, no plots).

Units: SI in the inputs (``distance_m``), cm where a name says so (``distance_cm``).
"""

from __future__ import annotations

import math

import numpy as np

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

    from mirrorbench.transforms import inv_T
    from mirrorbench.optics.mirror import points_in_views

    try:
        from mirrorbench.optics.coverage import marker_boundary_cam
    except ImportError:  # fall back to the corners alone
        marker_boundary_cam = None
    cam = scene.camera_model()
    side = scene.marker.side_m
    rows = []
    for h in heights:
        for p in pitches:
            for t in tilts:
                sc = scene.with_overrides({"mount.pitch_deg": float(p), "mirror.tilt_deg": float(t),
                                           "rig.height_m": float(h), "rig.distance_m": 0.0})
                mount = sc.camera_mount()
                geom = sc.mirror_model().geometry(mount)
                T_world_marker = sc.T_world_marker()
                T_world_cam0 = sc.T_world_body(mount.T_body_cam) @ mount.T_body_cam
                yaw = math.radians(sc.rig.yaw_deg)
                heading = np.array([math.cos(yaw), math.sin(yaw), 0.0])
                unseen, seen_by, top_view = [], [], False
                near = [0.2 + 0.2 * i for i in range(int(h / 0.2) + 2)]  # a top view looks down near the drone
                for k, d in enumerate(list(distances_m) + near):
                    T_world_cam = T_world_cam0.copy()
                    T_world_cam[:3, 3] -= float(d) * heading   # the rig moves back along the heading
                    T_cam_marker = inv_T(T_world_cam) @ T_world_marker
                    if marker_boundary_cam is not None:
                        P = marker_boundary_cam(T_cam_marker, side, 8)
                    else:
                        from mirrorbench.transforms import apply_T
                        P = apply_T(T_cam_marker, scene.marker_model().corners("outer"))
                    with np.errstate(invalid="ignore", divide="ignore"):
                        v = points_in_views(cam, geom, P)
                    f, m = bool(v["forward"]["visible"].all()), bool(v["mirror"]["visible"].all())
                    top_view |= m
                    if k >= len(distances_m):
                        continue
                    if not (f or m):
                        unseen.append(round(d * 100))
                    seen_by.append("b" if f and m else "f" if f else "m" if m else "-")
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


def max_range(pts, x_col="rig.distance_m", group_cols=("marker.side_m", "detector"), threshold=0.5,
              rate_col="detection_rate"):
    """Largest recognised distance per group: the transition between the last distance whose
    detection rate reaches ``threshold`` (before the first failure beyond it) and the next one.
    Returns rows with ``max_distance_m`` (midpoint), ``uncertainty_m`` (half the gap), the last
    good and the first failed distance."""
    import pandas as pd

    rows = []
    group_cols = [c for c in group_cols if c in pts.columns]
    for kv, g in pts.groupby(group_cols, sort=False):
        kv = kv if isinstance(kv, tuple) else (kv,)
        g = g.sort_values(x_col)
        d = g[x_col].to_numpy(float)
        rate = g[rate_col].to_numpy(float)
        ok = rate >= threshold
        any_det = d[rate > 0]
        last_good, first_fail = math.nan, math.nan
        for i in range(len(d)):
            if ok[i]:
                last_good = d[i]
            elif math.isfinite(last_good):
                first_fail = d[i]
                break
        if math.isfinite(last_good) and math.isfinite(first_fail):
            est, unc = (last_good + first_fail) / 2, (first_fail - last_good) / 2
        else:
            est, unc = last_good, math.nan
        rows.append({**dict(zip(group_cols, kv)), "last_recognised_m": last_good, "first_failed_m": first_fail,
                     "max_distance_m": est, "uncertainty_m": unc,
                     "farthest_any_detection_m": float(any_det.max()) if len(any_det) else math.nan})
    return pd.DataFrame(rows)


def mean_ci(v):
    v = np.asarray(v, float)
    v = v[np.isfinite(v)]
    if len(v) < 2:
        return (float(v.mean()) if len(v) else math.nan, math.nan, math.nan)
    from scipy import stats

    m = float(v.mean())
    h = float(stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / math.sqrt(len(v)))
    return m, m - h, m + h


def spp_convergence(frames, pts, ref_spp, x_col="render.spp"):
    """Per spp: does every (other point, detector) match the reference spp within the CIs (detection
    rate Wilson CIs overlap; corner-RMSE t-intervals overlap)? Returns (table, lowest converged spp)."""
    import pandas as pd

    others = [c for c in pts.columns if c.count(".") and c != x_col]
    rows = []
    f = frames[frames["detected"]]
    for spp, g in pts.groupby(x_col):
        ok_all = True
        for r in g.to_dict("records"):
            sel = (pts[x_col] == ref_spp) & (pts["detector"] == r["detector"])
            for c in others:
                sel &= pts[c] == r[c]
            ref = pts[sel]
            if ref.empty:
                continue
            ref = ref.iloc[0]
            if not (ref["detection_rate"] > 0):
                continue  # a reference that detects nothing cannot tell spp values apart
            rate_ok = (not (r["rate_ci_hi"] < ref["rate_ci_lo"] or r["rate_ci_lo"] > ref["rate_ci_hi"])
                       if math.isfinite(r["detection_rate"]) and math.isfinite(ref["detection_rate"]) else True)
            m, lo, hi = mean_ci(f[(f.point == r["point"]) & (f.detector == r["detector"])]["corner_rmse_px"])
            mr, lor, hir = mean_ci(f[(f.point == ref["point"]) & (f.detector == r["detector"])]["corner_rmse_px"])
            if all(math.isfinite(x) for x in (lo, hi, lor, hir)):
                rmse_ok = not (hi < lor or lo > hir)
            else:
                rmse_ok = True
            ok_all &= bool(rate_ok and rmse_ok)
            rows.append({"spp": spp, "detector": r["detector"], **{c: r[c] for c in others},
                         "detection_rate": r["detection_rate"], "rate_ci": f"[{r['rate_ci_lo']:.2f}, {r['rate_ci_hi']:.2f}]",
                         "ref_rate_ci": f"[{ref['rate_ci_lo']:.2f}, {ref['rate_ci_hi']:.2f}]",
                         "corner_rmse_px": m, "rmse_ci_lo": lo, "rmse_ci_hi": hi,
                         "ref_rmse_px": mr, "rate_ok": rate_ok, "rmse_ok": rmse_ok})
    tab = pd.DataFrame(rows)
    if tab.empty:
        return tab, None
    ok = tab.groupby("spp").apply(lambda g: bool((g.rate_ok & g.rmse_ok).all()), include_groups=False)
    spps = sorted(ok.index)
    converged = None
    for i, s in enumerate(spps):  # lowest spp from which every higher spp also matches
        if all(ok[t] for t in spps[i:]):
            converged = s
            break
    return tab, converged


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


