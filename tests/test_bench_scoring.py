"""Scoring on hand-built cases with known answers, Wilson CI against an independent formula,
pose errors against constructed rotations, aggregation against counts done by hand."""

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd
import pytest

from mirrorbench.bench import scoring
from mirrorbench.transforms import make_T, rot_x, rot_z


@dataclass
class Det:  # the Detection contract's fields, without importing detect/
    view: str
    marker: str
    id: int | None
    corners_px: np.ndarray
    method: str = "opencv"
    score: float = 1.0


# A 100 px marker, TL TR BR BL in the image (forward view: x right, y down).
GT = np.array([[100.0, 100.0], [200.0, 100.0], [200.0, 200.0], [100.0, 200.0]])
SIDE = 100.0  # -> tolerance max(2, 5) = 5 px


def gt_row(view="forward", marker="outer", mid=35, corners=GT, side=SIDE, in_view=True):
    return {"view": view, "marker": marker, "marker_id": mid, "corners_px": corners, "side_px": side,
            "in_view": in_view}


def test_tolerance_is_max_of_2px_and_5_percent():
    assert scoring.tolerance_px(10.0) == 2.0       # 5 % of 10 = 0.5 < 2
    assert scoring.tolerance_px(100.0) == 5.0
    assert scoring.tolerance_px(np.nan) == 2.0


def test_correct_detection():
    noise = np.array([[0.5, -0.3], [-0.2, 0.4], [0.1, 0.1], [-0.4, 0.0]])
    m = scoring.match_corners(GT + noise, GT, SIDE, "opencv")
    assert m.correct and m.order_rotation == 0 and not m.mirrored
    assert m.rmse_px == pytest.approx(np.sqrt(np.mean(np.sum(noise**2, axis=1))))
    assert m.max_err_px == pytest.approx(np.linalg.norm(noise, axis=1).max())


def test_shifted_detection_beyond_tolerance_is_wrong_within_is_right():
    assert not scoring.match_corners(GT + [6.0, 0.0], GT, SIDE).correct   # 6 px > 5 px
    m = scoring.match_corners(GT + [4.0, 3.0], GT, SIDE)                  # exactly 5 px
    assert m.correct and m.max_err_px == pytest.approx(5.0)
    # small marker: the 2 px floor applies
    small = GT * 0.1
    assert not scoring.match_corners(small + [2.5, 0], small, 10.0).correct
    assert scoring.match_corners(small + [1.5, 0], small, 10.0).correct


def test_rotated_order_ok_for_cra_not_for_opencv():
    rolled = np.roll(GT, 1, axis=0)   # the detection starts at BL: detection[k+1] = GT[k]
    assert not scoring.match_corners(rolled, GT, SIDE, "opencv").correct
    m = scoring.match_corners(rolled, GT, SIDE, "cra")
    assert m.correct and m.order_rotation == 1
    assert np.allclose(np.roll(rolled, -1, axis=0), GT)


def test_mirrored_order_is_wrong_and_flagged_for_every_method():
    mirrored = GT[[1, 0, 3, 2]]   # left-right swapped: reversed winding
    for method in ("opencv", "cra"):
        m = scoring.match_corners(mirrored, GT, SIDE, method)
        assert not m.correct and m.mirrored


def test_score_frame_false_quad_and_view_mismatch():
    far = GT + 300.0
    dets = [Det("forward", "outer", 35, GT + 0.5), Det("forward", "unknown", None, far, "cra"),
            Det("mirror", "outer", 35, GT + 0.5)]   # right corners, wrong view
    gts = [gt_row(), gt_row(view="mirror", corners=np.full((4, 2), np.nan), in_view=False)]
    g_sc, d_sc = scoring.score_frame(dets, gts)
    assert g_sc[0]["detected"] and g_sc[0]["id_correct"] and g_sc[0]["det_index"] == 0
    assert not g_sc[1]["detected"]
    assert d_sc[0]["correct"] and not d_sc[0]["false_positive"]
    assert d_sc[1]["false_positive"] and d_sc[2]["false_positive"]


def test_score_frame_each_gt_matched_once_and_wrong_id_recorded():
    dets = [Det("forward", "outer", 35, GT + 1.0), Det("forward", "outer", 35, GT + 0.2)]
    g_sc, d_sc = scoring.score_frame(dets, [gt_row()])
    assert g_sc[0]["det_index"] == 1          # the closer one wins
    assert d_sc[1]["correct"] and d_sc[0]["false_positive"]   # a duplicate is a false detection
    g_sc, _ = scoring.score_frame([Det("forward", "unknown", 7, GT)], [gt_row()])
    assert g_sc[0]["detected"] and not g_sc[0]["id_correct"] and g_sc[0]["decoded_id"] == 7


def test_wilson_ci_matches_closed_form_and_edges():
    # Independent of any closed form: Wilson's interval is the set of p whose score test
    # |k - n p| / sqrt(n p (1 - p)) <= z does not reject; find its two ends by root finding.
    from scipy.optimize import brentq

    z = 1.959963984540054
    for k, n in ((7, 10), (1, 30), (45, 50), (3, 4)):
        score = lambda p: abs(k - n * p) / math.sqrt(n * p * (1 - p)) - z  # noqa: E731
        ends = (brentq(score, 1e-12, k / n), brentq(score, k / n, 1 - 1e-12))
        assert scoring.wilson_ci(k, n) == pytest.approx(ends, abs=1e-9)
    assert scoring.wilson_ci(7, 10) == pytest.approx((0.3968, 0.8922), abs=1e-4)   # textbook value
    lo, hi = scoring.wilson_ci(0, 5)
    assert lo == 0.0 and 0 < hi < 0.5
    lo, hi = scoring.wilson_ci(5, 5)
    assert hi == 1.0 and 0.5 < lo < 1
    assert all(math.isnan(v) for v in scoring.wilson_ci(0, 0))


def test_pose_errors_and_flip():
    T_gt = make_T(rot_x(0.3), [0.1, 0.2, 2.0])
    T_est = make_T(rot_x(0.3) @ rot_z(math.radians(4.0)), [0.1, 0.23, 2.04])
    et, er = scoring.pose_errors(T_est, T_gt)
    assert et == pytest.approx(5.0)           # (3, 4) cm
    assert er == pytest.approx(4.0)
    T_body_cam = make_T(rot_x(0.2), [0.04, 0, 0])
    s = scoring.pose_scores(T_est, T_gt, T_body_cam, T_body_cam @ T_gt)
    assert s["err_t_body_cm"] == pytest.approx(5.0) and s["err_rot_body_deg"] == pytest.approx(4.0)
    assert not s["flip"]
    s = scoring.pose_scores(make_T(rot_x(0.3) @ rot_x(math.radians(40)), T_gt[:3, 3]), T_gt, T_body_cam,
                            T_body_cam @ T_gt)
    assert s["flip"] and s["err_rot_deg"] == pytest.approx(40.0)


def _frames_table():
    """2 points x 1 detector x 3 frames x (outer forward, outer mirror). Point 0: visible in
    forward, frames 0 and 2 succeed, frame 1 has a false detection. Point 1: blind."""
    rows = []
    for pt in (0, 1):
        for fr in range(3):
            for view in ("forward", "mirror"):
                vis = pt == 0 and view == "forward"
                rows.append({"point": pt, "detector": "opencv", "frame": fr, "view": view, "marker": "outer",
                             "in_view": vis, "detected": vis and fr != 1,
                             "corner_rmse_px": 0.5 if (vis and fr != 1) else np.nan,
                             "n_false_frame": 1 if (pt == 0 and fr == 1) else 0,
                             "proc_time_s": 0.01 * (fr + 1)})
    return pd.DataFrame(rows)


def test_aggregate_points_counts_rates_and_blind_flag():
    agg = scoring.aggregate_points(_frames_table()).set_index("point")
    a = agg.loc[0]
    assert (a.n_frames, a.n_visible, a.n_success, a.n_blind) == (3, 3, 2, 0)
    assert a.detection_rate == pytest.approx(2 / 3)
    assert (a.rate_ci_lo, a.rate_ci_hi) == pytest.approx(scoring.wilson_ci(2, 3))
    assert a.fp_rate == pytest.approx(1 / 3)
    assert a.processing_fps == pytest.approx(3 / 0.06)
    assert a.effective_rate_fps == pytest.approx(2 / 0.06)
    assert a.views == "forward" and a.seen_in == "forward" and not a.blind
    b = agg.loc[1]
    assert b.blind and b.views == "blind" and math.isnan(b.detection_rate) and math.isnan(b.effective_rate_fps)
    assert b.n_blind == 3


def test_loose_found_criterion_accepts_imprecise_corners_only():
    off = GT + [10.0, 0.0]   # 10 px on a 100 px marker: not correct (5 px), found (25 px)
    strict, _ = scoring.score_frame([Det("forward", "outer", 35, off)], [gt_row()])
    loose, _ = scoring.score_frame([Det("forward", "outer", 35, off)], [gt_row()], rel_tol=scoring.FOUND_REL_TOL)
    assert not strict[0]["detected"] and loose[0]["detected"]
    far, _ = scoring.score_frame([Det("forward", "outer", 35, GT + 30.0)], [gt_row()], rel_tol=scoring.FOUND_REL_TOL)
    assert not far[0]["detected"]
    f = _frames_table()
    f["found"] = f["in_view"]            # every visible frame found, 2 of 3 correct
    a = scoring.aggregate_points(f).set_index("point").loc[0]
    assert a.found_rate == 1.0 and a.detection_rate == pytest.approx(2 / 3)
    assert a.effective_found_fps == pytest.approx(3 / 0.06)
