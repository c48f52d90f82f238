"""The detector analysis functions on hand-built result tables (counts worked out by hand)."""

import math

import numpy as np
import pandas as pd
import pytest

from mirrorbench.bench import detection_analysis as da


def _frames():
    """2 points x 2 detectors x 3 frames, one outer-marker row per frame (plus an inner row).

    point 0 (visible): det A succeeds by OpenCV in frame 0, by CRA only in frame 1, misses frame 2;
                       det B succeeds by OpenCV in frame 0 only.
    point 1 (blind):   det A claims a (false) quad in frame 0, det B nothing.
    """
    rows = []

    def add(point, det, frame, marker, in_view, detected, method, n_dets, n_false, verts=-1, stage=""):
        rows.append(dict(point=point, frame=frame, detector=det, marker=marker, view="forward", in_view=in_view,
                         detected=detected, found=detected or (det == "A" and frame == 2), method=method, n_dets_frame=n_dets, n_false_frame=n_false,
                         cra_contour_vertices=verts, cra_contour_stage=stage, **{"rig.distance_m": 2.6 + point}))

    add(0, "A", 0, "outer", True, True, "opencv", 1, 0, 9, "vertices")
    add(0, "A", 0, "inner", True, False, "", 1, 0)
    add(0, "A", 1, "outer", True, True, "cra", 2, 1, 4, "pass")
    add(0, "A", 1, "inner", True, False, "", 2, 1)
    add(0, "A", 2, "outer", True, False, "", 0, 0, 12, "vertices")
    add(0, "A", 2, "inner", False, False, "", 0, 0)
    add(0, "B", 0, "outer", True, True, "opencv", 1, 0)
    add(0, "B", 1, "outer", True, False, "", 0, 0)
    add(0, "B", 2, "outer", True, False, "", 0, 0)
    for f in range(3):
        add(1, "A", f, "outer", False, False, "", 1 if f == 0 else 0, 1 if f == 0 else 0)
        add(1, "B", f, "outer", False, False, "", 0, 0)
    return pd.DataFrame(rows)


def _dets():
    r = [dict(point=0, frame=0, detector="A", method="opencv", correct=True, false_positive=False),
         dict(point=0, frame=1, detector="A", method="cra", correct=True, false_positive=False),
         dict(point=0, frame=1, detector="A", method="cra", correct=False, false_positive=True),
         dict(point=1, frame=0, detector="A", method="cra", correct=False, false_positive=True),
         dict(point=0, frame=0, detector="B", method="opencv", correct=True, false_positive=False)]
    return pd.DataFrame(r)


def test_detector_claims_counts():
    c = da.detector_claims(_frames(), _dets(), ["A", "B"]).set_index("detector")
    a, b = c.loc["A"], c.loc["B"]
    assert (a.n_frames, a.n_visible, a.n_success, a.n_claimed) == (6, 3, 2, 3)
    assert (a.n_claimed_visible, a.n_claimed_blind, a.n_false, a.n_false_frames) == (2, 1, 2, 2)
    assert (a.n_correct_opencv, a.n_correct_cra, a.n_false_cra, a.n_false_opencv) == (1, 1, 2, 0)
    assert (b.n_success, b.n_claimed, b.n_false, b.n_correct_cra) == (1, 1, 0, 0)


def test_success_methods_and_claims_by_point():
    s = da.success_methods(_frames(), "A").set_index("point")
    assert (s.loc[0, "n_visible"], s.loc[0, "n_success"], s.loc[0, "n_success_opencv"],
            s.loc[0, "n_success_cra_only"]) == (3, 2, 1, 1)
    assert s.loc[1, "n_visible"] == 0
    p = da.claims_by_point(_frames(), _dets(), "A").set_index("point")
    assert (p.loc[0, "n_cra_frames"], p.loc[0, "n_cra_correct"], p.loc[0, "n_cra_false"]) == (1, 1, 1)
    assert (p.loc[1, "n_claimed"], p.loc[1, "n_cra_false"], p.loc[1, "n_success_cra_only"]) == (1, 1, 0)
    # the false CRA quad of point 0 frame 1 sits on a frame with a correct detection: not "located";
    # point 1's is on a frame without the marker found
    assert p.loc[0, "n_cra_false_located"] == 0 and p.loc[1, "n_cra_false_located"] == 0


def test_cra_census_summary():
    c = da.cra_census(_frames(), "A")
    assert len(c) == 1   # only point 0 has the outer marker in view
    r = c.iloc[0]
    assert (r.n, r.n_outlined, r.vertices_min, r.vertices_max, r.n_four, r.n_pass) == (3, 3, 4, 12, 1, 1)
    assert r.vertices_median == 9 and r.stages.startswith("vertices: 2")
    assert da.cra_census(_frames().drop(columns=["cra_contour_stage"]), "A").empty


def test_outer_inner_pose_pairs_frames_and_pools_per_view():
    rows = []
    errs = {0: (1.0, 3.0), 1: (2.0, 1.5), 2: (0.5, 2.5)}     # frame: (outer, inner) err_t_cm
    for f, (eo, ei) in errs.items():
        for marker, e in (("outer", eo), ("inner", ei)):
            rows.append(dict(point=0, frame=f, detector="fused", solver="rpnp", marker=marker, view="mirror",
                             err_t_cm=e, err_rot_deg=10 * e, **{"rig.distance_m": 0.9}))
    rows.append(dict(point=0, frame=3, detector="fused", solver="rpnp", marker="outer", view="mirror",
                     err_t_cm=0.7, err_rot_deg=7.0, **{"rig.distance_m": 0.9}))      # outer only: no pair
    rows.append(dict(point=1, frame=0, detector="fused", solver="rpnp", marker="outer", view="mirror",
                     err_t_cm=0.1, err_rot_deg=1.0, **{"rig.distance_m": 2.0}))      # outside 0.6-1.3 m
    rows.append(dict(point=0, frame=0, detector="gt", solver="rpnp", marker="inner", view="mirror",
                     err_t_cm=0.0, err_rot_deg=0.0, **{"rig.distance_m": 0.9}))
    t = da.outer_inner_pose(pd.DataFrame(rows))
    assert t.attrs["detector"] == "fused"
    per = t[t["rig.distance_m"] == 0.9].iloc[0]
    assert (per.n_outer, per.n_inner, per.n_pairs, per.n_outer_better) == (4, 3, 3, 2)
    # inner - outer: +2.0, -0.5, +2.0 -> median +2.0
    assert per.diff_median == pytest.approx(2.0) and per.outer_median == pytest.approx(1.0)
    assert per.inner_median == pytest.approx(2.5)
    pooled = t[t["rig.distance_m"].isna()].iloc[0]
    assert pooled.n_pairs == 3 and pooled.diff_median == pytest.approx(2.0)
    assert math.isfinite(pooled.diff_lo) and pooled.diff_lo <= 2.0 <= pooled.diff_hi
    r = da.outer_inner_pose(pd.DataFrame(rows), metric="err_rot_deg")
    assert r.iloc[0].diff_median == pytest.approx(20.0)
    assert da.outer_inner_pose(pd.DataFrame()).empty


def test_false_cra_quad_on_a_loosely_found_marker_counts_as_located():
    frames = pd.DataFrame([dict(point=0, frame=f, detector="A", marker="outer", view="forward", in_view=True,
                                detected=False, found=f == 0, method="", n_dets_frame=1, n_false_frame=1)
                           for f in range(2)])
    dets = pd.DataFrame([dict(point=0, frame=f, detector="A", method="cra", correct=False, false_positive=True)
                         for f in range(2)])
    p = da.claims_by_point(frames, dets, "A").iloc[0]
    assert (p.n_cra_false, p.n_cra_false_located, p.n_success) == (2, 1, 0)
