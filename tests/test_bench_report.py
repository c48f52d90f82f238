"""Report analyses on hand-built data: paired tests (McNemar, Newcombe, Wilcoxon/bootstrap), the range
limit (logistic fit + bootstrap), paired summaries over sweep points."""

import math

import numpy as np
import pandas as pd
import pytest

from mirrorbench.bench import analysis, paired


# ----------------------------------------------------------------------------- paired detection
def test_mcnemar_exact_is_the_two_sided_binomial_tail():
    # 1 vs 9 discordant pairs: p = 2 * (C(10,0) + C(10,1)) / 2^10, by hand
    assert paired.mcnemar_exact(1, 9) == pytest.approx(2 * (1 + 10) / 1024)
    assert paired.mcnemar_exact(9, 1) == pytest.approx(2 * (1 + 10) / 1024)
    assert paired.mcnemar_exact(5, 5) == 1.0
    assert paired.mcnemar_exact(0, 0) == 1.0
    assert paired.mcnemar_exact(0, 6) == pytest.approx(2 / 64)


def test_paired_detection_counts_and_difference():
    a = np.array([1, 1, 1, 0, 0, 1, 1, 0], bool)
    b = np.array([1, 0, 1, 0, 1, 1, 0, 0], bool)
    r = paired.paired_detection(a, b)
    assert (r["n11"], r["n10"], r["n01"], r["n00"]) == (3, 2, 1, 2)
    assert r["rate_a"] == 5 / 8 and r["rate_b"] == 4 / 8 and r["diff"] == pytest.approx(1 / 8)
    assert r["diff_lo"] < r["diff"] < r["diff_hi"]
    assert r["p_mcnemar"] == pytest.approx(1.0)   # 2 vs 1 discordant: p = 2 * 4/8 capped at 1
    with pytest.raises(ValueError):
        paired.paired_detection(a, b[:-1])


@pytest.mark.parametrize("pa, pb_other, rho", [(0.85, 0.80, 0.5), (0.5, 0.5, 0.8), (0.95, 0.6, 0.3)])
def test_newcombe_paired_interval_covers_the_true_difference_95_percent(pa, pb_other, rho):
    """Coverage by simulation (the independent check): correlated pairs, n = 64."""
    rng = np.random.default_rng(11)
    n, sims, cover = 64, 1500, 0
    pb = rho * pa + (1 - rho) * pb_other         # the marginal rate of b under this construction
    for _ in range(sims):
        a = rng.random(n) < pa
        b = np.where(rng.random(n) < rho, a, rng.random(n) < pb_other)
        r = paired.paired_detection(a, b)
        cover += r["diff_lo"] <= pa - pb <= r["diff_hi"]
    assert 0.93 <= cover / sims <= 0.985


def test_newcombe_interval_at_identical_outcomes_is_symmetric_about_zero():
    lo, hi = paired.newcombe_paired_ci(20, 0, 0, 0)
    assert lo == pytest.approx(-hi) and 0 < hi < 0.25
    assert all(math.isnan(v) for v in paired.newcombe_paired_ci(0, 0, 0, 0))


# ----------------------------------------------------------------------------- equivalence (TOST)
def _pairs(n10, n01, n11, n00):
    a = np.r_[np.ones(n10), np.zeros(n01), np.ones(n11), np.zeros(n00)].astype(bool)
    b = np.r_[np.zeros(n10), np.ones(n01), np.ones(n11), np.zeros(n00)].astype(bool)
    return a, b


@pytest.mark.parametrize("n10, n01, n11, n00, equivalent", [(13, 6, 125, 16, False),   # the spp study's forward view
                                                            (30, 25, 1700, 245, True),
                                                            (2, 9, 40, 9, False)])
def test_tost_paired_is_two_one_sided_t_tests_by_hand(n10, n01, n11, n00, equivalent):
    """d = (n10 - n01) / n, s^2 = (n10 + n01 - n d^2) / (n - 1); the TOST p is the larger of
    P(T > (d + m) / se) and P(T < (d - m) / se) with n - 1 degrees of freedom."""
    from scipy import stats

    a, b = _pairs(n10, n01, n11, n00)
    n, m = len(a), 0.05
    d = (n10 - n01) / n
    se = math.sqrt((n10 + n01 - n * d * d) / (n - 1) / n)
    p = max(stats.t.sf((d + m) / se, n - 1), stats.t.cdf((d - m) / se, n - 1))
    t95 = stats.t.ppf(0.95, n - 1)
    r = paired.tost_paired(a, b, m)
    assert r["tost_method"] == "paired t" and r["tost_discordant"] == n10 + n01
    assert r["tost_p"] == pytest.approx(p, rel=1e-9)
    assert (r["tost_ci_lo"], r["tost_ci_hi"]) == pytest.approx((d - t95 * se, d + t95 * se), rel=1e-9)
    assert r["tost_equivalent"] is equivalent
    assert equivalent == bool(p < 0.05) == bool(-m < r["tost_ci_lo"] and r["tost_ci_hi"] < m)


def test_tost_power_and_sample_size_against_a_simulation():
    """At a true difference of 0 with 6 % discordant pairs (3 % each way): the stated power of n
    pairs is the rejection rate of the TOST on simulated samples, and n_for_power reaches 80 %."""
    from scipy import stats

    rng = np.random.default_rng(4)
    p_disc, m = 0.06, 0.05
    for n in (150, 300):
        sims = 4000
        c = rng.multinomial(n, [p_disc / 2, p_disc / 2, 1 - p_disc], size=sims)
        d = (c[:, 0] - c[:, 1]) / n
        s2 = (c[:, 0] + c[:, 1] - n * d * d) / (n - 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            se = np.sqrt(s2 / n)
            p = np.maximum(stats.t.sf((d + m) / se, n - 1), stats.t.cdf((d - m) / se, n - 1))
        sim_power = float(np.mean(np.where(se > 0, p, 1.0) < 0.05))
        assert paired.tost_power_paired(p_disc, n, m) == pytest.approx(sim_power, abs=0.04), n
    n80 = paired.tost_n_paired(p_disc, m)
    assert paired.tost_power_paired(p_disc, n80, m) >= 0.8 > paired.tost_power_paired(p_disc, n80 - 1, m)
    # the spp study's forward view: 19 discordant of 160
    assert paired.tost_power_paired(19 / 160, 160, m) == pytest.approx(0.145, abs=0.005)
    assert paired.tost_n_paired(19 / 160, m) == 409


def test_tost_without_discordant_pairs_uses_the_exact_bound():
    """No discordant pair: |difference| <= discordance rate <= 1 - alpha^(1/n) (exact, one-sided);
    statsmodels' t-test would return p = 0 (no variance) and call 32 pairs equivalent."""
    a, b = _pairs(0, 0, 32, 0)
    r = paired.tost_paired(a, b, 0.05)
    assert r["tost_method"] == "exact bound" and not r["tost_equivalent"]
    assert r["tost_ci_hi"] == pytest.approx(1 - 0.05 ** (1 / 32)) and r["tost_ci_lo"] == -r["tost_ci_hi"]
    assert r["tost_p"] == pytest.approx(0.95 ** 32) and r["tost_n_for_power"] == 59 and r["tost_power"] == 0.0
    r59 = paired.tost_paired(*_pairs(0, 0, 50, 9), 0.05)
    assert r59["tost_equivalent"] and r59["tost_ci_hi"] < 0.05 < 1 - 0.05 ** (1 / 58)


def test_hand_written_wilson_and_mcnemar_agree_with_statsmodels():
    """statsmodels computes the same intervals and p-values to rounding (not bit for bit: up to
    4e-16 apart, and its Wilson upper bound at k = n can be 0.9999999999999999 where ours is 1),
    so the project keeps its own and this pins them to the reference implementation."""
    from statsmodels.stats.contingency_tables import mcnemar
    from statsmodels.stats.proportion import proportion_confint

    from mirrorbench.bench.scoring import wilson_ci

    for n in (1, 4, 7, 20, 32, 160, 333):
        for k in range(n + 1):
            assert wilson_ci(k, n) == pytest.approx(proportion_confint(k, n, alpha=0.05, method="wilson"), abs=1e-12)
        assert wilson_ci(n, n)[1] == 1.0 and wilson_ci(0, n)[0] >= 0.0
    for n10 in range(0, 40):
        for n01 in range(0, 40):
            ref = mcnemar([[0, n10], [n01, 0]], exact=True).pvalue
            assert paired.mcnemar_exact(n10, n01) == pytest.approx(ref, abs=1e-12)


# ----------------------------------------------------------------------------- paired error
def test_paired_error_sees_a_shift_and_not_noise():
    rng = np.random.default_rng(3)
    y = 0.5 + 0.1 * rng.standard_normal(80)
    same = paired.paired_error(y + 0.02 * rng.standard_normal(80), y, n_boot=500)
    assert same["diff_lo"] < 0 < same["diff_hi"] and same["p_wilcoxon"] > 0.01
    shifted = paired.paired_error(y + 0.3 + 0.02 * rng.standard_normal(80), y, n_boot=500)
    assert 0.25 < shifted["diff_lo"] < shifted["median_diff"] < shifted["diff_hi"] < 0.35
    assert shifted["p_wilcoxon"] < 1e-6 and shifted["n"] == 80
    assert paired.paired_error([1.0, 2.0], [1.0, 2.0])["p_wilcoxon"] == 1.0
    assert paired.paired_error([], [])["n"] == 0


# ----------------------------------------------------------------------------- effective rate interval
def test_effective_rate_ci_is_the_points_rate_with_a_bootstrap_interval():
    """On the committed Table 1 frames: the estimate is points.csv's effective_rate_fps (successes /
    processing time), inside its interval; a point whose frames all succeed in equal time has a
    zero-width interval; blind points have none."""
    from pathlib import Path

    d = Path(__file__).resolve().parents[1] / "reports" / "table1"
    frames = pd.read_parquet(d / "frames.parquet")
    pts = pd.read_csv(d / "points.csv")
    e = analysis.effective_rate_ci(frames, n_boot=300).merge(pts, on=["point", "detector"], suffixes=("", "_pts"))
    vis = e[~e["blind"]]
    np.testing.assert_allclose(vis["effective_rate_fps"], vis["effective_rate_fps_pts"], rtol=1e-5)
    assert (vis["effective_rate_fps_ci_lo"] <= vis["effective_rate_fps"]).all()
    assert (vis["effective_rate_fps"] <= vis["effective_rate_fps_ci_hi"]).all()
    assert e.loc[e["blind"], "effective_rate_fps_ci_lo"].isna().all()
    const = pd.DataFrame({"point": 0, "detector": "x", "frame": range(10), "detected": True, "in_view": True,
                          "proc_time_s": 0.01})
    r = analysis.effective_rate_ci(const, n_boot=100).iloc[0]
    assert r["effective_rate_fps"] == pytest.approx(100) == r["effective_rate_fps_ci_lo"] == r["effective_rate_fps_ci_hi"]


# ----------------------------------------------------------------------------- range limit
def test_logistic_fit_matches_a_general_optimiser():
    """Newton on logit p = a + b (d - mean) against scipy's Nelder-Mead on the binomial NLL."""
    from scipy.optimize import minimize
    from scipy.special import log_expit

    rng = np.random.default_rng(5)
    d = np.arange(6.0, 12.01, 0.25)
    n = np.full(len(d), 16)
    k = rng.binomial(n, 1 / (1 + np.exp(2.0 * (d - 9.3))))

    def nll(p):
        z = -p[1] * (d - p[0])
        return -np.sum(k * log_expit(z) + (n - k) * log_expit(-z))

    ref = minimize(nll, [9.0, 1.0], method="Nelder-Mead", options={"xatol": 1e-9, "fatol": 1e-12, "maxiter": 5000})
    d50, s = analysis.logistic_fit(d, k, n)
    assert d50 == pytest.approx(ref.x[0], abs=1e-5) and s == pytest.approx(ref.x[1], rel=1e-4)
    # rows of a 2-D k are fitted independently
    d50s, ss = analysis.logistic_fit(d, np.vstack([k, k]), n)
    assert np.allclose(d50s, d50) and np.allclose(ss, s)


def test_range_limit_recovers_the_50_percent_distance_with_an_interval():
    rng = np.random.default_rng(2)
    d = np.arange(7.0, 11.01, 0.25)
    n = np.full(len(d), 64)
    k = rng.binomial(n, 1 / (1 + np.exp(3.0 * (d - 9.1))))
    r = analysis.range_limit(d, k, n, n_boot=400, seed=0)
    assert r["method"] == "logistic" and abs(r["d_limit_m"] - 9.1) < 0.1
    assert r["ci_lo_m"] < 9.1 < r["ci_hi_m"] and r["ci_hi_m"] - r["ci_lo_m"] < 0.3
    assert r["gof_p"] > 0.01 and r["n_frames"] == 64 * len(d)
    # the model-free check: farthest distance whose Wilson lower bound reaches 0.5
    from mirrorbench.bench.scoring import wilson_ci

    good = [x for x, kk in zip(d, k) if wilson_ci(kk, 64)[0] >= 0.5]
    assert r["wilson_last_m"] == max(good)
    # a deterministic rebuild: same seed, same interval
    assert analysis.range_limit(d, k, n, n_boot=400, seed=0) == r
    # another threshold: p(d) = 0.8 lies nearer than p(d) = 0.5
    r8 = analysis.range_limit(d, k, n, level=0.8, n_boot=200)
    assert r8["d_limit_m"] < r["d_limit_m"] - 0.2


def test_range_limit_at_0_9_recovers_a_known_logistic_crossing():
    """p(d) = 1 / (1 + exp(s (d - d50))) crosses 0.9 at d50 - ln 9 / s: 9.1 - ln 9 / 3 = 8.368 m."""
    rng = np.random.default_rng(12)
    d = np.arange(6.0, 11.01, 0.25)
    n = np.full(len(d), 96)
    d50, s = 9.1, 3.0
    k = rng.binomial(n, 1 / (1 + np.exp(s * (d - d50))))
    true90 = d50 - math.log(9) / s
    r90 = analysis.range_limit(d, k, n, level=0.9, n_boot=400, seed=0)
    r50 = analysis.range_limit(d, k, n, level=0.5, n_boot=400, seed=0)
    assert r90["method"] == "logistic" and abs(r90["d_limit_m"] - true90) < 0.1
    assert r90["ci_lo_m"] < true90 < r90["ci_hi_m"] and r90["ci_hi_m"] - r90["ci_lo_m"] < 0.4
    # one fit: the 0.9 crossing is the 0.5 crossing moved by ln 9 / slope
    assert r90["d_limit_m"] == pytest.approx(r50["d_limit_m"] - math.log(9) / r50["slope_per_m"], abs=1e-9)
    assert r90["slope_per_m"] == r50["slope_per_m"] and r90["gof_p"] == r50["gof_p"]


def test_committed_range_csv_gives_both_levels_from_one_fit():
    """reports/range/range.csv: the 0.9 columns (``_p90``) next to the old 0.5 ones, both crossings of
    the same logistic (to the CSV's 4 significant digits), the 0.9 limit nearer, inside its interval."""
    from pathlib import Path

    t = pd.read_csv(Path(__file__).resolve().parents[1] / "reports" / "range" / "range.csv")
    for c in ("max_distance_m", "max_distance_ci_lo_m", "max_distance_ci_hi_m", "method", "max_distance_p90_m",
              "max_distance_p90_ci_lo_m", "max_distance_p90_ci_hi_m", "method_p90", "found_max_distance_p90_m"):
        assert c in t.columns, c
    assert (t["success_threshold"] == 0.5).all()
    lg = t[(t["method"] == "logistic") & (t["method_p90"] == "logistic")]
    assert len(lg) == len(t)
    np.testing.assert_allclose(lg["max_distance_p90_m"], lg["max_distance_m"] - np.log(9) / lg["slope_per_m"],
                               rtol=2e-3)
    assert (lg["max_distance_p90_ci_lo_m"] < lg["max_distance_p90_m"]).all()
    assert (lg["max_distance_p90_m"] < lg["max_distance_p90_ci_hi_m"]).all()
    assert (lg["max_distance_p90_ci_hi_m"] <= lg["max_distance_ci_hi_m"]).all()


def test_range_limit_separated_never_failing_and_never_recognised():
    d = [7.0, 7.25, 7.5, 7.75]
    n = [16, 16, 16, 16]
    s = analysis.range_limit(d, [16, 16, 0, 0], n)
    assert s["method"] == "separated" and (s["ci_lo_m"], s["ci_hi_m"], s["d_limit_m"]) == (7.25, 7.5, 7.375)
    assert analysis.range_limit(d, [16, 16, 15, 9], n)["method"] == "never fails"
    assert analysis.range_limit(d, [3, 1, 0, 0], n)["method"] == "never recognised"


def test_range_limits_per_group_from_frame_outcomes():
    rng = np.random.default_rng(9)
    rows = []
    for side, d50 in ((0.25, 9.0), (0.525, 19.0)):
        for det, shift in (("opencv", 0.0), ("opencv+cra", 0.5)):
            for d in np.arange(d50 - 2, d50 + 2.01, 0.25):
                p = 1 / (1 + np.exp(3.0 * (d - d50 - shift)))
                for f in range(32):
                    rows.append({"marker.side_m": side, "detector": det, "rig.distance_m": d, "frame": f,
                                 "success": rng.random() < p, "found": True, "visible": True})
    oc = pd.DataFrame(rows)
    r = analysis.range_limits(oc, n_boot=200).set_index(["marker.side_m", "detector"])
    for (side, det), truth in {(0.25, "opencv"): 9.0, (0.25, "opencv+cra"): 9.5, (0.525, "opencv"): 19.0,
                               (0.525, "opencv+cra"): 19.5}.items():
        row = r.loc[(side, det)]
        assert abs(row.d_limit_m - truth) < 0.25 and row.ci_lo_m < row.d_limit_m < row.ci_hi_m
        assert row.min_frames_per_point == 32
    assert (r["method"] == "logistic").all()
    found = analysis.range_limits(oc, outcome="found", n_boot=50)
    assert (found["method"] == "never fails").all()


# ----------------------------------------------------------------------------- paired summary
def test_paired_summary_matches_frames_across_the_condition_column():
    """Two conditions x two distances x 10 frames; counts and corner errors set by hand."""
    oc, fr = [], []
    for dist, succ_a, succ_b in ((3.4, [1] * 10, [1] * 8 + [0] * 2), (4.2, [0] * 10, [1] * 6 + [0] * 4)):
        for ref, succ in ((False, succ_a), (True, succ_b)):
            for f, s in enumerate(succ):
                oc.append({"point": 0, "rig.distance_m": dist, "reference": ref, "detector": "opencv", "frame": f,
                           "success": bool(s), "found": bool(s), "visible": True})
                fr.append({"rig.distance_m": dist, "reference": ref, "detector": "opencv", "frame": f,
                           "marker": "outer", "view": "forward", "detected": bool(s),
                           "corner_rmse_px": (0.5 if not ref else 0.3) + 0.01 * f})
    t = paired.paired_summary(pd.DataFrame(oc).drop(columns="point"), pd.DataFrame(fr), ["rig.distance_m"],
                                "reference", False, True, n_boot=200).set_index("rig.distance_m")
    a, b = t.loc[3.4], t.loc[4.2]
    assert (a.n, a.n10, a.n01, a.n11) == (10, 2, 0, 8)
    assert (b.n, b.n10, b.n01, b.n00) == (10, 0, 6, 4) and b.p_mcnemar == pytest.approx(2 / 64)
    assert a.err_n == 8 and a.err_median_diff == pytest.approx(0.2) and b.err_n == 0


# ----------------------------------------------------------------------------- medians, provenance
def test_median_ci_covers_the_true_median_at_least_95_percent():
    rng = np.random.default_rng(4)
    for n in (10, 24, 60):
        cover = 0
        for _ in range(1500):
            m, lo, hi = analysis.median_ci(rng.exponential(1.0, n))   # true median ln 2
            cover += lo <= math.log(2) <= hi
        assert 0.95 <= cover / 1500 <= 0.99, n
    assert analysis.median_ci([3.0]) == (3.0, 3.0, 3.0)
    assert all(math.isnan(v) for v in analysis.median_ci([]))


def test_provenance_line_counts_datasets_of_other_code():
    from mirrorbench.bench.markdown import provenance_lines

    info = {"dataset_code_hash": "ff0796f5", "reuse_stale": False,
            "datasets": [{"dataset": "cache/s-aaaa-ff0796f5"}, {"dataset": "cache/s-bbbb-3002fd06"},
                         {"dataset": "cache/s-cccc-ff0796f5/"}]}
    (text,) = provenance_lines(info)
    assert "`ff0796f5`" in text and "2 of 3 datasets rendered by it" in text and "**1 by other code** (`3002fd06`" in text
    assert "no stale dataset reused" in text
    (text,) = provenance_lines({**info, "reuse_stale": True, "datasets": info["datasets"][:1]})
    assert "1 of 1" in text and "`--reuse-stale`" in text and "every dataset used carries the recorded code hash" in text
    (text,) = provenance_lines({"datasets": []})
    assert "not recorded" in text
