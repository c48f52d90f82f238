"""Scoring detections and poses against exact ground truth, and aggregating with confidence intervals.

Everything here is pure numpy/pandas on plain data, so it is tested on hand-built cases.

Pixels are ORIGINAL image pixels (OpenCV centre convention); corner order is the printed marker's
TL, TR, BR, BL in every view (the ground truth's order). Errors are reported in pixels, cm and
degrees and the column names say so.

Rules
-----
- A detection is **correct** when, for some admissible corner order, every corner lies within
  ``tolerance_px = max(min_tol_px, rel_tol * side_px)`` of the ground-truth corner (defaults 2 px
  and 5 % of the marker side in pixels) and it is in the same view as that ground truth.
- Admissible orders depend on the method: OpenCV decodes the marker, so its order is fixed
  (rotation 0 only); CRA finds an ID-less quad whose order is resolved from geometry, so any of
  the 4 cyclic rotations is accepted (``order_rotation`` records which). A *mirrored* order
  (reversed winding, e.g. a mirror-view quad whose order was not restored after the flip) is
  never admissible.
- A detection that matches no ground-truth marker in its view is a **false positive**.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mirrorbench.transforms import inv_T, rotation_angle

#: Corner tolerance: max(2 px, 5 % of the marker side in pixels).
MIN_TOL_PX = 2.0
REL_TOL = 0.05
#: Methods whose corner order is known only up to a cyclic rotation.
ROTATION_AMBIGUOUS_METHODS = ("cra",)
#: Loose tolerance (fraction of the side) for "found": the detector located the marker, its
#: corners perhaps imprecise -- closer to what the paper could count without ground truth.
FOUND_REL_TOL = 0.25
#: A pose whose rotation error exceeds this (deg) counts as an ambiguity flip: at these ranges
#: corner noise alone moves the rotation by a few degrees; the planar two-fold ambiguity of a
#: square seen at a grazing angle produces the large jumps.
FLIP_ROT_DEG = 15.0


def tolerance_px(side_px: float, min_tol_px: float = MIN_TOL_PX, rel_tol: float = REL_TOL) -> float:
    """Corner tolerance in pixels for a marker whose side measures ``side_px`` pixels."""
    s = float(side_px) if np.isfinite(side_px) else 0.0
    return max(min_tol_px, rel_tol * s)


def _cyclic(corners: np.ndarray, k: int) -> np.ndarray:
    return np.roll(corners, -k, axis=0)


@dataclass(frozen=True)
class CornerMatch:
    """How a detected quad (4, 2) compares with a ground-truth quad (4, 2), pixels."""

    correct: bool
    rmse_px: float          # RMS corner error for the best admissible order
    max_err_px: float       # largest corner error for that order
    order_rotation: int     # cyclic shift applied to the detection (0 = as given)
    mirrored: bool          # the best fit of ANY order is a reversed (mirrored) winding
    tolerance_px: float


def match_corners(det_px, gt_px, side_px: float, method: str = "opencv",
                  min_tol_px: float = MIN_TOL_PX, rel_tol: float = REL_TOL) -> CornerMatch:
    """Compare a detection's corners with the ground truth's, up to the method's order ambiguity.

    Parameters
    ----------
    det_px, gt_px : (4, 2) pixels, TL TR BR BL (detection as reported; ground truth exact).
    side_px : marker side in pixels (mean edge length), sets the relative tolerance.
    method : ``'opencv'`` (fixed order) or ``'cra'`` (any cyclic rotation accepted).
    """
    d = np.asarray(det_px, dtype=float).reshape(4, 2)
    g = np.asarray(gt_px, dtype=float).reshape(4, 2)
    tol = tolerance_px(side_px, min_tol_px, rel_tol)
    ks = range(4) if method in ROTATION_AMBIGUOUS_METHODS else (0,)
    best = None
    for k in ks:
        e = np.linalg.norm(_cyclic(d, k) - g, axis=1)
        if best is None or e.max() < best[1].max():
            best = (k, e)
    k, e = best
    # Would a reversed winding fit better? (diagnostic for "mirrored order" bugs)
    rev = d[[0, 3, 2, 1]]
    e_rev = min(np.linalg.norm(_cyclic(rev, j) - g, axis=1).max() for j in range(4))
    e_all = min(np.linalg.norm(_cyclic(d, j) - g, axis=1).max() for j in range(4))
    mirrored = bool(e_rev <= tol and e_rev < e_all)
    ok = bool(np.all(np.isfinite(e)) and e.max() <= tol)
    return CornerMatch(correct=ok, rmse_px=float(np.sqrt(np.mean(e**2))), max_err_px=float(e.max()),
                       order_rotation=int(k), mirrored=mirrored, tolerance_px=tol)


def score_frame(detections, gt_rows, min_tol_px: float = MIN_TOL_PX, rel_tol: float = REL_TOL):
    """Match one frame's detections to its ground truth.

    Parameters
    ----------
    detections : list of objects with ``view``, ``marker``, ``id``, ``corners_px``, ``method``
        (the ``Detection`` contract).
    gt_rows : list of dicts with ``marker``, ``marker_id``, ``view``, ``corners_px`` (4, 2),
        ``side_px``, ``in_view`` (the ground-truth contract).

    Returns
    -------
    (gt_scores, det_scores): ``gt_scores[i]`` for ``gt_rows[i]``: dict with ``detected`` (a correct
    detection exists), ``corner_rmse_px``, ``max_corner_err_px``, ``decoded_id``, ``id_correct``,
    ``order_rotation``, ``det_index`` (index into ``detections`` or -1). ``det_scores[j]``: dict with
    ``correct``, ``false_positive``, ``gt_index``, ``mirrored_order``, ``corner_rmse_px``.
    A detection matches at most one ground-truth row and vice versa (greedy by error).
    """
    cands = []
    for j, det in enumerate(detections):
        for i, g in enumerate(gt_rows):
            if det.view != g["view"]:
                continue
            if det.marker not in ("unknown", g["marker"]):
                continue
            gpx = np.asarray(g["corners_px"], dtype=float).reshape(4, 2)
            if not np.all(np.isfinite(gpx)):
                continue
            m = match_corners(det.corners_px, gpx, g.get("side_px", np.nan), det.method,
                              min_tol_px, rel_tol)
            cands.append((m.max_err_px, j, i, m))
    cands.sort(key=lambda c: c[0])
    gt_scores = [dict(detected=False, corner_rmse_px=np.nan, max_corner_err_px=np.nan, decoded_id=-1,
                      id_correct=False, order_rotation=-1, det_index=-1, method="")
                 for _ in gt_rows]
    det_scores = [dict(correct=False, false_positive=True, gt_index=-1, mirrored_order=False,
                       corner_rmse_px=np.nan) for _ in detections]
    used_d, used_g = set(), set()
    for _, j, i, m in cands:
        if m.mirrored:
            det_scores[j]["mirrored_order"] = True
        if not m.correct or j in used_d or i in used_g:
            continue
        used_d.add(j)
        used_g.add(i)
        det = detections[j]
        did = -1 if det.id is None else int(det.id)
        gt_scores[i].update(detected=True, corner_rmse_px=m.rmse_px, max_corner_err_px=m.max_err_px,
                            decoded_id=did, id_correct=(did == int(gt_rows[i]["marker_id"])),
                            order_rotation=m.order_rotation, det_index=j, method=det.method)
        det_scores[j].update(correct=True, false_positive=False, gt_index=i, corner_rmse_px=m.rmse_px)
    return gt_scores, det_scores


def pose_errors(T_est: np.ndarray, T_gt: np.ndarray) -> tuple[float, float]:
    """(translation error in cm, rotation error in degrees) between two 4x4 poses of the same frames."""
    T_est = np.asarray(T_est, dtype=float)
    T_gt = np.asarray(T_gt, dtype=float)
    dt = 100.0 * float(np.linalg.norm(T_est[:3, 3] - T_gt[:3, 3]))
    dr = math.degrees(rotation_angle(T_est[:3, :3], T_gt[:3, :3]))
    return dt, dr


def pose_scores(T_cam_marker_est, T_cam_marker_gt, T_body_cam_eval, T_body_marker_gt,
                flip_rot_deg: float = FLIP_ROT_DEG) -> dict:
    """Pose errors in the camera and body frames, and whether the estimate is an ambiguity flip.

    ``T_body_cam_eval`` is the extrinsic the evaluator believes (perturbed in mismatch mode), so the
    body-frame error includes extrinsic calibration error.
    """
    et, er = pose_errors(T_cam_marker_est, T_cam_marker_gt)
    T_body_est = np.asarray(T_body_cam_eval) @ np.asarray(T_cam_marker_est)
    ebt, ebr = pose_errors(T_body_est, T_body_marker_gt)
    return {"err_t_cm": et, "err_rot_deg": er, "err_t_body_cm": ebt, "err_rot_body_deg": ebr,
            "flip": bool(er > flip_rot_deg)}


# ----------------------------------------------------------------------------- aggregation
def wilson_ci(k: float, n: float, z: float = 1.959963984540054) -> tuple[float, float]:
    """95 % Wilson score interval for a binomial proportion k/n; (nan, nan) when n = 0."""
    if n <= 0:
        return (math.nan, math.nan)
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, centre - half), min(1.0, centre + half))


def aggregate_points(frames, point_cols=("point",)):
    """Per sweep point x detector summary from the frame table (see ``runner.FRAME_COLUMNS``).

    A frame is a **success** when any marker (outer or inner) is correctly detected in any view;
    it is **visible** when the ground truth puts at least one marker fully inside some view. Frames
    where nothing is visible are counted as ``n_blind`` and left OUT of the detection rate
    (flagged, not scored as misses); a point with no visible frame has rate NaN and ``blind``
    True. Processing time per frame is the detector time plus the pose time of the primary solver.

    Columns: point cols, ``detector``, ``n_frames``, ``n_visible``, ``n_blind``, ``n_success``,
    ``detection_rate``, ``rate_ci_lo``, ``rate_ci_hi``, ``fp_rate`` (frames with a false
    detection / frames), ``fp_per_frame``, ``time_per_frame_s``, ``processing_fps``,
    ``effective_rate_fps`` (successful detections per second of processing:
    n_success / total processing time), ``views`` (views in which the GT marker was fully
    visible, e.g. ``forward``, ``mirror``, ``forward+mirror`` or ``blind``), ``seen_in`` (views where
    a correct detection happened), ``corner_rmse_px`` (median over correct detections),
    ``blind`` (bool), ``found_rate`` / ``effective_found_fps``: the same with the loose "found"
    criterion (corners within 25 % of the side; ``found`` column of the frame table).
    """
    import pandas as pd

    point_cols = list(point_cols)
    key = point_cols + ["detector", "frame"]
    per_frame = frames.groupby(key, sort=False).agg(
        success=("detected", "any"), visible=("in_view", "any"),
        found=("found", "any") if "found" in frames.columns else ("detected", "any"),
        n_false=("n_false_frame", "first"), proc_time_s=("proc_time_s", "first")).reset_index()
    out = []
    for kv, g in per_frame.groupby(point_cols + ["detector"], sort=False):
        kv = kv if isinstance(kv, tuple) else (kv,)
        fr = frames
        for c, v in zip(point_cols + ["detector"], kv):
            fr = fr[fr[c] == v]
        vis = g["visible"].to_numpy(bool)
        n_frames = len(g)
        n_vis = int(vis.sum())
        n_succ = int(g["success"].sum())
        n_succ_vis = int(g.loc[vis, "success"].sum()) if n_vis else 0
        n_found = int(g["found"].sum())
        n_found_vis = int(g.loc[vis, "found"].sum()) if n_vis else 0
        lo, hi = wilson_ci(n_succ_vis, n_vis)
        t_total = float(g["proc_time_s"].sum())
        views_seen = sorted(set(fr.loc[fr["in_view"], "view"]))
        det_views = sorted(set(fr.loc[fr["detected"], "view"]))
        rmse = fr.loc[fr["detected"], "corner_rmse_px"]
        rec = dict(zip(point_cols + ["detector"], kv))
        rec.update(
            n_frames=n_frames, n_visible=n_vis, n_blind=n_frames - n_vis, n_success=n_succ,
            detection_rate=(n_succ_vis / n_vis) if n_vis else math.nan,
            rate_ci_lo=lo, rate_ci_hi=hi,
            fp_rate=float((g["n_false"] > 0).mean()), fp_per_frame=float(g["n_false"].mean()),
            time_per_frame_s=t_total / n_frames if n_frames else math.nan,
            processing_fps=(n_frames / t_total) if t_total > 0 else math.nan,
            effective_rate_fps=(n_succ / t_total) if (t_total > 0 and n_vis) else math.nan,
            found_rate=(n_found_vis / n_vis) if n_vis else math.nan,
            effective_found_fps=(n_found / t_total) if (t_total > 0 and n_vis) else math.nan,
            views="+".join(views_seen) if views_seen else "blind",
            seen_in="+".join(det_views) if det_views else "none",
            corner_rmse_px=float(rmse.median()) if len(rmse) else math.nan,
            blind=n_vis == 0,
        )
        out.append(rec)
    return pd.DataFrame(out)
