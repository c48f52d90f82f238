"""The samples-per-pixel convergence report (``report = "spp_convergence"``).

Two designs, both PAIRED (the same poses and seeds under two render settings, so a frame's two
outcomes differ only by the render noise):

- ``[reference]``: every point rendered at the experiment's spp and as a reference whose marker
  windows are rendered at the reference spp (:mod:`mirrorbench.bench.reference`); points carry
  ``reference`` false / true;
- a ``render.spp`` sweep: every spp against the experiment's ``analysis.reference_spp``.

Detection: exact McNemar test on the discordant frames (is there a difference?), the difference of
rates with Newcombe's paired interval, and an equivalence test (TOST, two one-sided paired t-tests on
the per-frame 0/1 outcomes, :func:`mirrorbench.bench.paired.tost_paired`) against a stated margin
:data:`EQUIV_MARGIN` in rate (is the difference shown to be smaller than that?), with the power the
sample had for it at a true difference of 0 and the pairs 80 % power would need. A non-significant
McNemar is not evidence of no effect: only the TOST can say "equivalent". Corner error: the corner RMSE of the same marker detected under both settings,
Wilcoxon signed-rank test and a paired-bootstrap interval of the median difference. Writes
``spp_convergence.csv`` (one row per comparison), plots and, when the run measured it,
the noise budget table (``noise_budget.parquet`` -> ``noise_budget.csv``).
"""

from __future__ import annotations

import math

import numpy as np

from mirrorbench.atomic_io import atomic_write
from mirrorbench.bench import plots
from mirrorbench.bench.analysis import frame_outcomes, with_points
from mirrorbench.bench.paired import paired_summary
from mirrorbench.bench.markdown import (METHOD_ROWS, fmt, md_table, pvalue, rate_ci, rerun_line, setup_lines)
from mirrorbench.errors import InputError

#: Significance level of the paired tests (each one-sided test of the TOST too).
ALPHA = 0.05
#: Equivalence margin of the detection rate (TOST): a difference of rates within +/- this is
#: "equivalent". 0.05 in rate is one frame in 20 (a choice, stated; not from the paper).
EQUIV_MARGIN = 0.05
#: The power the README says a sample would need (pairs for 80 % power at a true difference of 0).
POWER_TARGET = 0.8
#: Bootstrap resamples of the median corner-error difference (fixed seed: byte-identical rebuilds).
N_BOOT = 2000
X = "rig.distance_m"
NOISE_BUDGET = "noise_budget.parquet"


def _tables(info, frames):
    oc = with_points(frame_outcomes(frames, ("point",)), info)
    fr = with_points(frames, info)
    # the region a point shows the marker in (ground truth, whole marker): forward / mirror / both
    views = (frames[frames["in_view"]].groupby("point")["view"].agg(lambda v: "+".join(sorted(set(v))))
             .rename("region"))
    oc = oc.merge(views, on="point", how="left").fillna({"region": "blind"})
    fr = fr.merge(views, on="point", how="left").fillna({"region": "blind"})
    return oc, fr


def _span(values) -> str:
    v = sorted(set(float(x) for x in values))
    return f"{v[0]:g} m" if len(v) == 1 else f"{v[0]:g}-{v[-1]:g} m"


def _det_row(r, label):
    return [label, METHOD_ROWS.get(r["detector"], r["detector"]), r["n"],
            rate_ci(r["rate_a"], r["rate_a_lo"], r["rate_a_hi"]), rate_ci(r["rate_b"], r["rate_b_lo"], r["rate_b_hi"]),
            f"{r['diff']:+.3f} [{r['diff_lo']:+.3f}, {r['diff_hi']:+.3f}]", f"{r['n10']} / {r['n01']}",
            pvalue(r["p_mcnemar"]), _tost_cell(r), _power_cell(r), _verdict(r)]


def _tost_cell(r) -> str:
    if r["tost_method"] == "paired t":
        return f"{pvalue(r['tost_p'])}, [{r['tost_ci_lo']:+.3f}, {r['tost_ci_hi']:+.3f}]"
    if r["tost_method"] == "exact bound":
        return f"{pvalue(r['tost_p'])}, bound {r['tost_ci_hi']:.3f} (exact)"
    return "–"


def _power_cell(r) -> str:
    if r["tost_method"] == "none":
        return "–"
    return f"{r['tost_power']:.2f} / {int(r['tost_n_for_power'])}"


def _verdict(r) -> str:
    """What the two tests say about the detection rates: equivalence only where the TOST shows it."""
    eq, diff = bool(r["tost_equivalent"]), bool(r["p_mcnemar"] < ALPHA)
    m = f"{r['tost_margin']:g}"
    if eq:
        return f"equivalent within {m}" + (" (yet different: McNemar)" if diff else "")
    return "different" if diff else f"not shown equivalent within {m} (nor different)"


def _tost_text(r, a) -> str:
    """The TOST and its power, as a sentence fragment."""
    m = f"{r['tost_margin']:g}"
    if r["tost_method"] == "paired t":
        pd_ = r["tost_discordant"] / r["n"]
        return (f"TOST at +/-{m}: {pvalue(r['tost_p'])}, 90 % interval [{r['tost_ci_lo']:+.3f}, "
                f"{r['tost_ci_hi']:+.3f}]; if the true difference were 0, {r['n']} pairs with this discordance "
                f"({r['tost_discordant']}/{r['n']} = {pd_:.3f}) had power {r['tost_power']:.2f} to show "
                f"equivalence, and {POWER_TARGET * 100:.0f} % power needs {int(r['tost_n_for_power'])} pairs")
    if r["tost_method"] == "exact bound":
        return (f"no discordant pair, so the paired t has no variance; the exact one-sided "
                f"{(1 - ALPHA) * 100:.0f} % bound of the discordance rate (which bounds the difference) is "
                f"{r['tost_ci_hi']:.3f} ({pvalue(r['tost_p'])}), "
                + (f"below {m}" if r["tost_equivalent"] else
                   f"above {m}: {r['n']} pairs cannot show equivalence even with none discordant; "
                   f"{int(r['tost_n_for_power'])} would")
                )
    return "no TOST (fewer than 2 pairs)"


def _err_row(r, label):
    if not r["err_n"]:
        return [label, METHOD_ROWS.get(r["detector"], r["detector"]), 0, "–", "–", "–", "–"]
    return [label, METHOD_ROWS.get(r["detector"], r["detector"]), r["err_n"], f"{r['err_median_a']:.3f}",
            f"{r['err_median_b']:.3f}",
            f"{r['err_median_diff']:+.3f} [{r['err_diff_lo']:+.3f}, {r['err_diff_hi']:+.3f}]", pvalue(r["err_p_wilcoxon"])]


DET_HDR = ["point", "detector", "pairs", "rate, {a} [95 % CI]", "rate, {b} [95 % CI]", "difference [95 % CI]",
           "only {a} / only {b}", "exact McNemar", "TOST +/-" + f"{EQUIV_MARGIN:g}" + f": p, {(1 - 2 * ALPHA) * 100:.0f} % CI",
           "power at 0 / pairs for " + f"{POWER_TARGET * 100:.0f} %", "detection: verdict"]
ERR_HDR = ["point", "detector", "pairs (both correct)", "median corner RMSE, {a} (px)",
           "median corner RMSE, {b} (px)", "median difference [95 % CI] (px)", "Wilcoxon signed-rank"]


_TOST_METHOD = (f"an equivalence test: TOST (two one-sided paired t-tests on the per-frame 0/1 outcomes, "
                f"statsmodels `ttost_paired`) of H0 |difference| >= {EQUIV_MARGIN:g} in rate, each side at "
                f"{ALPHA:g}, so equivalent when the {(1 - 2 * ALPHA) * 100:.0f} % t-interval of the difference lies "
                f"inside +/-{EQUIV_MARGIN:g} (the margin is our choice: one frame in {1 / EQUIV_MARGIN:.0f}). Its "
                "power is the chance the same number of pairs, with the observed fraction of discordant ones, "
                "shows equivalence when the true difference is 0 (statsmodels `TTestPower`, 2 x one-sided "
                f"power - 1), with the pairs {POWER_TARGET * 100:.0f} % power would need. A non-significant "
                "McNemar alone says nothing about equality: the rates are called *equivalent* only where the "
                "TOST shows it, else *not shown equivalent (nor different)*. With no discordant pair the t-test "
                "has no variance; the TOST is then the exact one-sided bound of the discordance rate.")


def _significant(r) -> bool:
    return (r["p_mcnemar"] < ALPHA) or (r["err_n"] > 0 and math.isfinite(r["err_p_wilcoxon"])
                                         and r["err_p_wilcoxon"] < ALPHA)


def write(info, frames, poses, dets, pts, out):
    L = ["# Samples-per-pixel convergence", "", "## Setup", ""] + setup_lines(info, pts) + [""]
    if "reference" in pts.columns:
        body, tab = _reference_design(info, frames, pts, out)
    elif "render.spp" in pts.columns:
        body, tab = _spp_sweep(info, frames, pts, out)
    else:
        raise InputError(f"{out / 'run.json'}: an spp_convergence report needs a [reference] section or a "
                         "render.spp sweep in the experiment")
    tab.to_csv(out / "spp_convergence.csv", index=False, float_format="%.6g")
    L += body
    L += _noise_budget(out)
    L += ["Files: `spp_convergence.csv` (every paired comparison: counts, rates, intervals, p-values), "
          "`points.csv`, `frames.parquet`" + (", `noise_budget.csv`" if (out / NOISE_BUDGET).is_file() else "")
          + ".", "", rerun_line(info), ""]
    return "\n".join(L)


def _reference_design(info, frames, pts, out):
    oc, fr = _tables(info, frames)
    ref_spp = info["experiment"]["reference"]["spp"]
    if info.get("quick") and info["experiment"]["quick"].get("reference_spp"):
        ref_spp = info["experiment"]["quick"]["reference_spp"]
    spp = info["spp"]
    margin = info["experiment"]["reference"]["margin_px"]
    a = f"{spp} spp"
    per = paired_summary(oc, fr, ["region", X], "reference", False, True, n_boot=N_BOOT, tost_margin=EQUIV_MARGIN)
    pooled = paired_summary(oc, fr, ["region"], "reference", False, True, n_boot=N_BOOT, tost_margin=EQUIV_MARGIN)
    import pandas as pd

    tab = pd.concat([per.assign(pooled=False), pooled.assign(pooled=True)], ignore_index=True)
    L = [f"Every point is rendered twice with the same poses and seeds: at the default {spp} samples per pixel, "
         f"and as a **reference** whose marker windows (the printed sheet in each view that sees it, plus "
         f"{margin:g} px) are rendered at {ref_spp} spp and composited into the same default frame; both then go "
         "through the same sensor, link and detectors (`mirrorbench/bench/reference.py` says why the window "
         "suffices). A frame pair therefore differs only in the render noise on and around the marker. "
         "Detection: exact McNemar test on the discordant pairs (a difference?), difference of rates with "
         "Newcombe's paired 95 % interval, and " + _TOST_METHOD + " Corner error: pairs where both frames detect "
         "the same marker correctly, Wilcoxon signed-rank "
         f"test and a paired-bootstrap 95 % interval ({N_BOOT} resamples) of the median difference "
         f"({a} minus reference). Tests at the {ALPHA:g} level, uncorrected; the pooled rows are the headline.", ""]
    L += ["## Result", ""]
    for r in pooled.to_dict("records"):
        dists = _span(oc.loc[oc["region"] == r["region"], X])
        err_sig = r["err_n"] > 0 and math.isfinite(r["err_p_wilcoxon"]) and r["err_p_wilcoxon"] < ALPHA
        L.append(f"- **{r['region']} view, {dists}, {METHOD_ROWS.get(r['detector'], r['detector'])}**: detection "
                 f"{rate_ci(r['rate_a'], r['rate_a_lo'], r['rate_a_hi'])} at {a} vs "
                 f"{rate_ci(r['rate_b'], r['rate_b_lo'], r['rate_b_hi'])} for the reference over {r['n']} pairs "
                 f"(difference {r['diff']:+.3f} [{r['diff_lo']:+.3f}, {r['diff_hi']:+.3f}], McNemar "
                 f"{pvalue(r['p_mcnemar'])}; {_tost_text(r, a)}): the detection rates are **{_verdict(r)}**; "
                 "corner RMSE "
                 + (f"median difference {r['err_median_diff']:+.3f} px [{r['err_diff_lo']:+.3f}, {r['err_diff_hi']:+.3f}] "
                    f"over {r['err_n']} pairs (Wilcoxon {pvalue(r['err_p_wilcoxon'])}: "
                    + (f"**a significant difference at the {ALPHA:g} level**" if err_sig else
                       f"not significant at the {ALPHA:g} level") + ")." if r["err_n"] else
                    "not comparable (no pair detected in both)."))
    L += ["", "## Detection, paired", "",
          md_table([h.format(a=a, b="reference") for h in DET_HDR],
                   [_det_row(r, f"{r['region']} {r[X]:g} m") for r in per.to_dict("records")]
                   + [_det_row(r, f"**{r['region']}, pooled**") for r in pooled.to_dict("records")]), "",
          "## Corner error, paired", "",
          md_table([h.format(a=a, b="reference") for h in ERR_HDR],
                   [_err_row(r, f"{r['region']} {r[X]:g} m") for r in per.to_dict("records")]
                   + [_err_row(r, f"**{r['region']}, pooled**") for r in pooled.to_dict("records")]), ""]
    f = plots.paired_rates(per, X, "distance camera -> marker (m)", out / "spp_paired.png", a, "reference")
    L += [f"![paired default vs reference]({f.name})", ""]
    return L, tab


def _spp_sweep(info, frames, pts, out):
    oc, fr = _tables(info, frames)
    ref = info["experiment"]["analysis"]["reference_spp"]
    present = sorted(set(int(v) for v in pts["render.spp"]))
    note = []
    if ref not in present:
        note = [f"(The configured {ref}-spp reference was not rendered in this run -- `--quick`? -- so the highest "
                f"rendered spp, {present[-1]}, is the reference.)", ""]
        ref = present[-1]
    others = [c for c in ("region", X) if c in oc.columns]
    rows = []
    for s in present:
        if s == ref:
            continue
        t = paired_summary(oc, fr, others, "render.spp", s, ref, n_boot=N_BOOT, tost_margin=EQUIV_MARGIN)
        rows.append(t.assign(spp=s))
    import pandas as pd

    tab = pd.concat(rows, ignore_index=True) if rows else pd.DataFrame()
    L = [f"Each spp is compared with the {ref}-spp render of the same poses and seeds (paired): exact McNemar test "
         "of detection, Wilcoxon signed-rank test of the corner RMSE of markers detected correctly in both, each "
         f"with its 95 % interval; tests at the {ALPHA:g} level, uncorrected. Detection also gets "
         + _TOST_METHOD, ""] + note
    L += ["## Result", ""]
    if tab.empty:
        L += ["**No comparison: only one spp was rendered.**", ""]
    else:
        sig = tab.apply(_significant, axis=1)
        eq = tab["tost_equivalent"].astype(bool)
        ok = {s: bool(eq[tab["spp"] == s].all()) for s in sorted(set(tab["spp"]))}
        conv = next((s for i, s in enumerate(sorted(ok)) if all(ok[t] for t in sorted(ok)[i:])), None)
        L += [(f"**The lowest spp from which every detection comparison is equivalent to the {ref}-spp render within "
               f"{EQUIV_MARGIN:g} (TOST) is {conv}**" if conv is not None else
               f"**No spp below {ref} is shown equivalent to it within {EQUIV_MARGIN:g} in every detection "
               "comparison**")
              + f" ({len(tab)} comparisons of {len(set(tab['detector']))} detectors at "
              f"{len(set(tab[X])) if X in tab else 1} distances; {int(eq.sum())} shown equivalent, {int(sig.sum())} "
              f"significantly different in detection or corner error at the {ALPHA:g} level).", ""]
        lab = lambda r: f"{int(r['spp'])} spp, {r['region']} {r[X]:g} m"  # noqa: E731
        L += ["## Detection, paired", "",
              md_table([h.format(a="spp", b="reference") for h in DET_HDR],
                       [_det_row(r, lab(r)) for r in tab.to_dict("records")]), "",
              "## Corner error, paired", "",
              md_table([h.format(a="spp", b="reference") for h in ERR_HDR],
                       [_err_row(r, lab(r)) for r in tab.to_dict("records")]), ""]
    groups = [c for c in pts.columns if c.count(".") and c != "render.spp"]
    for kv, g in (pts.groupby(groups, sort=True) if groups else [((), pts)]):
        kv = kv if isinstance(kv, tuple) else (kv,)
        tag = "_".join(f"{c.split('.')[-1]}{v:g}" for c, v in zip(groups, kv))
        label = ", ".join(f"{c} = {v:g}" for c, v in zip(groups, kv))
        f = f"spp_rate{'_' + tag if tag else ''}.png"
        plots.rate_vs(g, "render.spp", "samples per pixel", out / f, ylim=(-0.03, 1.03), xlog=True,
                      title=f"Detection rate vs spp{' (' + label + ')' if label else ''}, 95 % Wilson CI")
        L += [f"![rate vs spp {label}]({f})", ""]
    return L, tab


#: The noise-budget region the default spp is chosen for (render noise below the sensor's shot noise).
BUDGET_REGION = "lit_floor"


def _noise_budget(out) -> list[str]:
    """The noise budget the run measured (``noise_budget.parquet``, one row per point x region)."""
    import pandas as pd

    p = out / NOISE_BUDGET
    if not p.is_file():
        return ["## Noise budget", "",
                f"Not measured in this run (no `{NOISE_BUDGET}`: `mirrorbench run` writes it when the code has "
                "`mirrorbench.sensor.noise_budget`).", ""]
    nb = pd.read_parquet(p)
    nb.to_csv(out / "noise_budget.csv", index=False, float_format="%.6g")
    cells = [[fmt(v, 4) if isinstance(v, (float, np.floating)) else v for v in r] for r in nb.itertuples(index=False)]
    L = ["## Noise budget", "",
         "Render noise per image region (the seed-to-seed noise of one render at the run's spp, two seeds, linear "
         "light) next to the sensor model's noise at the same pixels (`mirrorbench.sensor.noise_budget`), measured "
         "by the run at each point; `mean_diff_rel`: each region's mean against the reference spp (rendered through "
         "the region's window).", ""]
    keys = [c for c in nb.columns if c.count(".")]
    if {"region", "render_noise_rel", "sensor_shot_noise_rel"} <= set(nb.columns):
        for kv, g in (nb.groupby(keys, sort=True) if keys else [((), nb)]):
            kv = kv if isinstance(kv, tuple) else (kv,)
            where = ", ".join(f"{c} = {v:g}" for c, v in zip(keys, kv)) or "the scene's pose"
            r = g[g["region"] == BUDGET_REGION]
            parts = []
            if len(r):
                r = r.iloc[0]
                below = r["render_noise_rel"] < r["sensor_shot_noise_rel"]
                parts.append(f"on the {BUDGET_REGION.replace('_', ' ')} the render noise is "
                             f"{r['render_noise_rel'] * 100:.2f} % per pixel vs the sensor's shot noise "
                             f"{r['sensor_shot_noise_rel'] * 100:.2f} % ("
                             + ("below it" if below else "**above it**") + ")")
            if "mean_diff_rel" in g.columns and g["mean_diff_rel"].notna().any():
                w = g.loc[g["mean_diff_rel"].abs().idxmax()]
                parts.append(f"the largest mean difference from the reference is {w['mean_diff_rel'] * 100:+.2f} % "
                             f"({w['region'].replace('_', ' ')}"
                             + (f", {w['mean_diff_sigma']:+.1f} standard errors" if "mean_diff_sigma" in g.columns
                                and np.isfinite(w["mean_diff_sigma"]) else "") + ")")
            if parts:
                L.append(f"- At {where}: " + "; ".join(parts) + ".")
        L.append("")
    L += [md_table(list(nb.columns), cells), ""]
    return L


def measure_noise_budget(exp, out, quick: bool = False, clean: bool = False, seeds=(1, 2)) -> bool:
    """Measure the noise budget (``mirrorbench.sensor.noise_budget.noise_budget``: render noise per
    image region from two seeds, next to the sensor model's noise) at every distinct default-spp
    point of an spp-convergence experiment and write ``noise_budget.parquet`` into ``out``.
    Renders (a few default-spp frames per point); called by ``mirrorbench run``, never by
    ``mirrorbench report``. Returns False (and writes nothing) when this code has no noise budget."""
    import pandas as pd

    from mirrorbench.bench.experiment import CLEAN_OVERRIDES, point_scene
    from mirrorbench.sensor.noise_budget import noise_budget

    (out / NOISE_BUDGET).unlink(missing_ok=True)   # never leave a previous run's table behind
    base = exp.base_scene(quick)
    if clean:
        base = base.with_overrides(dict(CLEAN_OVERRIDES))
    spp = exp.n_spp(quick) or base.render.spp
    tables, seen = [], set()
    for pt in exp.points(quick):
        pt = {k: v for k, v in pt.items() if k != "reference"}
        key = tuple(sorted(pt.items()))
        if key in seen:
            continue
        seen.add(key)
        sc = point_scene(base, pt, exp.source, exp.variants)
        if clean:
            sc = sc.with_overrides(dict(CLEAN_OVERRIDES))
        t = noise_budget(sc, int(pt.get("render.spp", spp)), seeds=tuple(seeds),
                         reference_spp=exp.reference_spp(quick) or None)
        tables.append(t.assign(**{k: v for k, v in pt.items()}))
    if not tables:
        return False
    nb = pd.concat(tables, ignore_index=True)
    cols = [c for c in nb.columns if c.count(".")] + [c for c in nb.columns if not c.count(".")]
    atomic_write(out / NOISE_BUDGET, lambda p: nb[cols].to_parquet(p, index=False))
    return True
