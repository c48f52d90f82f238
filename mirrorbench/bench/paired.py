"""Paired comparisons of detection outcomes on the same frames (same poses and seeds): the 2x2
counts with Wilson and Newcombe intervals and the exact McNemar test, equivalence by TOST with its
power, and the paired difference of corner errors. Pure functions over numpy arrays and pandas tables.
"""

from __future__ import annotations

import math

import numpy as np


def mcnemar_exact(n10: int, n01: int) -> float:
    """Two-sided exact McNemar p-value from the discordant pair counts (binomial test of
    ``n10`` in ``n10 + n01`` against 1/2); 1.0 when there is no discordant pair."""
    from scipy.stats import binomtest

    n = int(n10) + int(n01)
    return 1.0 if n == 0 else float(binomtest(int(n10), n, 0.5).pvalue)


def newcombe_paired_ci(n11: int, n10: int, n01: int, n00: int, z: float = 1.959963984540054):
    """95 % interval of the paired difference of proportions p_A - p_B, Newcombe (1998, Stat. Med.
    17:2635, method 10: Wilson score limits combined with the phi correlation). ``n10``: pairs
    where A succeeded and B failed, ``n01`` the reverse. Returns (lo, hi); (nan, nan) for n = 0."""
    from mirrorbench.bench.scoring import wilson_ci

    n11, n10, n01, n00 = (int(v) for v in (n11, n10, n01, n00))
    n = n11 + n10 + n01 + n00
    if n == 0:
        return math.nan, math.nan
    a, b = n11 + n10, n11 + n01            # successes of A and of B
    p1, p2 = a / n, b / n
    l1, u1 = wilson_ci(a, n, z)
    l2, u2 = wilson_ci(b, n, z)
    den = (n11 + n10) * (n01 + n00) * (n11 + n01) * (n10 + n00)
    phi = (n11 * n00 - n10 * n01) / math.sqrt(den) if den > 0 else 0.0
    d = p1 - p2
    dl = math.sqrt(max(0.0, (p1 - l1) ** 2 - 2 * phi * (p1 - l1) * (u2 - p2) + (u2 - p2) ** 2))
    du = math.sqrt(max(0.0, (u1 - p1) ** 2 - 2 * phi * (u1 - p1) * (p2 - l2) + (p2 - l2) ** 2))
    return max(-1.0, d - dl), min(1.0, d + du)


def paired_detection(a, b) -> dict:
    """Paired comparison of per-frame success under two conditions on the SAME frames (same poses
    and seeds): ``a``, ``b`` bool arrays. Returns n, the 2x2 counts, both rates with their Wilson
    intervals, the difference a - b with Newcombe's paired interval and the exact McNemar p."""
    from mirrorbench.bench.scoring import wilson_ci

    a = np.asarray(a, bool)
    b = np.asarray(b, bool)
    if a.shape != b.shape:
        raise ValueError("paired_detection: a and b must have the same length")
    n11, n10 = int((a & b).sum()), int((a & ~b).sum())
    n01, n00 = int((~a & b).sum()), int((~a & ~b).sum())
    n = len(a)
    lo_a, hi_a = wilson_ci(n11 + n10, n)
    lo_b, hi_b = wilson_ci(n11 + n01, n)
    dlo, dhi = newcombe_paired_ci(n11, n10, n01, n00)
    return {"n": n, "n11": n11, "n10": n10, "n01": n01, "n00": n00,
            "rate_a": (n11 + n10) / n if n else math.nan, "rate_a_lo": lo_a, "rate_a_hi": hi_a,
            "rate_b": (n11 + n01) / n if n else math.nan, "rate_b_lo": lo_b, "rate_b_hi": hi_b,
            "diff": (n10 - n01) / n if n else math.nan, "diff_lo": dlo, "diff_hi": dhi,
            "p_mcnemar": mcnemar_exact(n10, n01)}


def tost_power_paired(p_discordant: float, n: int, margin: float, alpha: float = 0.05) -> float:
    """Power of :func:`tost_paired` to show equivalence within +/- ``margin`` when the true
    difference is 0 and a fraction ``p_discordant`` of the pairs is discordant (the per-pair
    difference then has variance ``p_discordant``). Each one-sided t-test has power P1 =
    ``statsmodels`` ``TTestPower().power(margin / sd, n, alpha, 'larger')``; the TOST's power at a true
    difference of 0 is 2 P1 - 1 (exact for a z-test, a close lower bound for the t-test), 0 when that
    is negative. NaN when ``p_discordant`` is 0 or n < 2 (no variance to plan with)."""
    from statsmodels.stats.power import TTestPower

    if not (p_discordant > 0) or n < 2:
        return math.nan
    p1 = float(TTestPower().power(effect_size=margin / math.sqrt(p_discordant), nobs=n, alpha=alpha,
                                  alternative="larger"))
    return max(0.0, 2 * p1 - 1)


def tost_n_paired(p_discordant: float, margin: float, power: float = 0.8, alpha: float = 0.05) -> int:
    """Pairs that :func:`tost_paired` needs for ``power`` at a true difference of 0 (the inverse of
    :func:`tost_power_paired`: each one-sided test at power (1 + ``power``) / 2, solved with
    ``statsmodels`` ``TTestPower().solve_power``, rounded up). For ``p_discordant`` = 0: the n at which
    0 discordant pairs of n put the exact one-sided upper bound of the discordance rate below ``margin``
    (1 - alpha^(1/n) < margin)."""
    from statsmodels.stats.power import TTestPower

    if not (p_discordant > 0):
        return int(math.floor(math.log(alpha) / math.log(1 - margin))) + 1
    n = TTestPower().solve_power(effect_size=margin / math.sqrt(p_discordant), power=(1 + power) / 2, alpha=alpha,
                                 alternative="larger")
    return int(math.ceil(float(np.squeeze(n))))


def tost_paired(a, b, margin: float, alpha: float = 0.05, power: float = 0.8) -> dict:
    """Equivalence test (TOST, two one-sided tests) of paired 0/1 outcomes: is the difference of
    rates ``mean(a) - mean(b)`` within +/- ``margin``?

    The per-pair differences a_i - b_i (-1, 0, 1) go through ``statsmodels``
    ``ttost_paired(a, b, -margin, margin)``: ``tost_p`` is the larger of the two one-sided p-values,
    ``equivalent`` = ``tost_p < alpha``, the same as the (1 - 2 alpha) t-interval of the mean
    difference (``ci_lo``, ``ci_hi``; ``DescrStatsW.tconfint_mean``) lying inside the margin. Also the
    design's power at a true difference of 0 with the observed discordance (``power``,
    :func:`tost_power_paired`) and the pairs 80 % would need (``n_for_power``, :func:`tost_n_paired`).

    With no discordant pair the differences have no variance and the t-test is undefined
    (statsmodels returns p = 0); then (``method`` "exact bound") the test is the exact one-sided
    (1 - alpha) Clopper-Pearson upper bound of the discordance rate, which bounds |difference|:
    equivalent when it is below ``margin`` (a valid level-alpha test: |difference| >= margin
    implies a discordance rate >= margin); ``tost_p`` is then P(0 discordant | rate = margin) =
    (1 - margin)^n, the interval is +/- that bound and ``power`` is 1 or 0 as the bound is below
    ``margin`` or not (at a true discordance of 0)."""
    from statsmodels.stats.proportion import proportion_confint
    from statsmodels.stats.weightstats import DescrStatsW, ttost_paired

    a = np.asarray(a, float)
    b = np.asarray(b, float)
    if a.shape != b.shape:
        raise ValueError("tost_paired: a and b must have the same length")
    n = len(a)
    out = {"tost_margin": float(margin), "tost_n": n, "tost_p": math.nan, "tost_ci_lo": math.nan,
           "tost_ci_hi": math.nan, "tost_equivalent": False, "tost_method": "none",
           "tost_power": math.nan, "tost_n_for_power": -1, "tost_discordant": 0}
    if n < 2:
        return out
    d = a - b
    n_disc = int(np.count_nonzero(d))
    out["tost_discordant"] = n_disc
    if n_disc == 0:
        ub = float(proportion_confint(0, n, alpha=2 * alpha, method="beta")[1])   # one-sided 1 - alpha
        out.update(tost_method="exact bound", tost_p=float((1 - margin) ** n), tost_ci_lo=-ub, tost_ci_hi=ub,
                   tost_equivalent=bool(ub < margin), tost_power=1.0 if ub < margin else 0.0,
                   tost_n_for_power=tost_n_paired(0.0, margin, power, alpha))
        return out
    p, _, _ = ttost_paired(a, b, -margin, margin)
    lo, hi = DescrStatsW(d).tconfint_mean(alpha=2 * alpha)
    p_disc = n_disc / n
    out.update(tost_method="paired t", tost_p=float(p), tost_ci_lo=float(lo), tost_ci_hi=float(hi),
               tost_equivalent=bool(p < alpha), tost_power=tost_power_paired(p_disc, n, margin, alpha),
               tost_n_for_power=tost_n_paired(p_disc, margin, power, alpha))
    return out


def paired_error(x, y, n_boot: int = 2000, seed: int = 0, conf: float = 0.95) -> dict:
    """Paired comparison of an error measured on the same items under two conditions (``x`` - ``y``,
    e.g. corner RMSE at the default spp minus at the reference): n, median of each, median of the
    differences with a paired-bootstrap percentile interval (``n_boot`` resamples of the pairs,
    fixed ``seed``), and the Wilcoxon signed-rank p (scipy; 1.0 when every difference is 0)."""
    from scipy.stats import wilcoxon

    x = np.asarray(x, float)
    y = np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    d = x - y
    n = len(d)
    out = {"n": n, "median_a": float(np.median(x)) if n else math.nan,
           "median_b": float(np.median(y)) if n else math.nan,
           "median_diff": float(np.median(d)) if n else math.nan, "diff_lo": math.nan, "diff_hi": math.nan,
           "p_wilcoxon": math.nan}
    if n == 0:
        return out
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(n_boot, n))
    med = np.median(d[idx], axis=1)
    q = (1 - conf) / 2
    out["diff_lo"], out["diff_hi"] = float(np.quantile(med, q)), float(np.quantile(med, 1 - q))
    out["p_wilcoxon"] = 1.0 if not np.any(d != 0) else float(wilcoxon(d).pvalue)
    return out


def paired_summary(outcomes, frames, group_cols, cond_col: str, a, b, n_boot: int = 2000, seed: int = 0,
                   tost_margin: float | None = None):
    """Paired comparison of condition ``cond_col == a`` against ``cond_col == b`` on the same frames.

    ``outcomes``: :func:`frame_outcomes` rows with the sweep values (:func:`with_points`);
    ``frames``: the frame table with the sweep values. Pairs are matched on every sweep column
    except ``cond_col``, the detector and the frame index (same pose and seed); frames where the
    marker is not visible under either condition are left out. Per ``group_cols`` x detector:
    :func:`paired_detection` of the success flags (prefix-free columns) and :func:`paired_error`
    of the corner RMSE of correct detections of the same ground-truth marker in the same view in
    both (columns ``err_*``); with ``tost_margin``, also :func:`tost_paired` of the success flags
    (columns ``tost_*``)."""
    import pandas as pd

    sweep = [c for c in outcomes.columns if c not in ("point", "detector", "frame", "success", "found", "visible")]
    match = [c for c in sweep if c != cond_col]
    A = outcomes[outcomes[cond_col] == a]
    B = outcomes[outcomes[cond_col] == b]
    pair = A.merge(B, on=match + ["detector", "frame"], suffixes=("_a", "_b"))
    pair = pair[pair["visible_a"] & pair["visible_b"]]
    fa = frames[(frames[cond_col] == a) & frames["detected"]]
    fb = frames[(frames[cond_col] == b) & frames["detected"]]
    fcols = match + ["detector", "frame", "marker", "view"]
    err = fa[fcols + ["corner_rmse_px"]].merge(fb[fcols + ["corner_rmse_px"]], on=fcols, suffixes=("_a", "_b"))
    group_cols = list(group_cols)
    rows = []
    keys = group_cols + ["detector"]
    for kv, g in pair.groupby(keys, sort=True):
        kv = kv if isinstance(kv, tuple) else (kv,)
        e = err
        for c, v in zip(keys, kv):
            e = e[e[c] == v]
        rec = dict(zip(keys, kv))
        rec.update(paired_detection(g["success_a"].to_numpy(), g["success_b"].to_numpy()))
        if tost_margin is not None:
            rec.update(tost_paired(g["success_a"].to_numpy(), g["success_b"].to_numpy(), tost_margin))
        pe = paired_error(e["corner_rmse_px_a"].to_numpy(), e["corner_rmse_px_b"].to_numpy(), n_boot=n_boot, seed=seed)
        rec.update({f"err_{k}": v for k, v in pe.items()})
        rows.append(rec)
    return pd.DataFrame(rows)


def paired_detectors(outcomes, group_cols, det_a: str, det_b: str):
    """Paired comparison of two detectors on the same frames (:func:`paired_detection` of their
    per-frame success; frames with the marker visible), per ``group_cols`` ([] = all pooled)."""
    import pandas as pd

    vis = outcomes[outcomes["visible"]]
    key = [c for c in vis.columns if c not in ("detector", "success", "found", "visible")]
    a = vis[vis["detector"] == det_a][key + ["success"]]
    b = vis[vis["detector"] == det_b][key + ["success"]]
    m = a.merge(b, on=key, suffixes=("_a", "_b"))
    rows = []
    for kv, g in (m.groupby(list(group_cols), sort=False) if group_cols else [((), m)]):
        kv = kv if isinstance(kv, tuple) else (kv,)
        rows.append({**dict(zip(group_cols, kv)),
                     **paired_detection(g["success_a"].to_numpy(), g["success_b"].to_numpy())})
    return pd.DataFrame(rows)
