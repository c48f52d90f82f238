"""The stream-effects report (``report = "stream_effects"``, ``experiments/stream_effects.toml``).

The calibrated Tello stream (variant ``stream``) against itself with ONE modelled effect off at a
time, on the same frames (same poses and seeds: the renders are shared, only the image pipeline
differs), at the far end of Table 1 where the paper's rate falls. Per variant and detector, pooled
over the distances: both success rates with Wilson intervals, the paired difference (variant minus
``stream``) with Newcombe's interval, the exact McNemar p, a TOST of equivalence within
:data:`TOST_MARGIN`, and the power the sample had to detect a difference of :data:`DETECT_DIFF`
(two-sided, alpha 0.05) at the observed share of discordant pairs. Writes ``effects.csv``,
``effects_by_distance.csv``, ``effects.png`` and the README.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from mirrorbench.bench.analysis import frame_outcomes, with_points
from mirrorbench.bench.paired import paired_summary
from mirrorbench.bench.markdown import METHOD_ROWS, pvalue, rerun_line, setup_lines

BASELINE = "stream"
TOST_MARGIN = 0.05
DETECT_DIFF = 0.15
ALPHA = 0.05


def power_paired(n: int, p_discordant: float, diff: float = DETECT_DIFF, alpha: float = ALPHA) -> float:
    """Power of a two-sided paired test (normal approximation to McNemar: the per-pair differences,
    variance ``p_d - diff^2``) to detect a true difference ``diff`` with ``n`` pairs; ``p_d`` is the
    share of discordant pairs, at least ``diff`` (a difference ``diff`` needs that many)."""
    from statsmodels.stats.power import TTestPower

    p_d = max(float(p_discordant), diff + 1e-9)
    sd = math.sqrt(max(p_d - diff * diff, 1e-12))
    if n < 2:
        return math.nan
    return float(TTestPower().power(effect_size=diff / sd, nobs=n, alpha=alpha, alternative="two-sided"))


def _variant_overrides(info, v) -> str:
    ov = (info["experiment"].get("variants") or {}).get(v) or {}
    flat = []

    def walk(d, pre=""):
        for k, val in d.items():
            if isinstance(val, dict):
                walk(val, f"{pre}{k}.")
            else:
                flat.append(f"`{pre}{k} = {val}`")

    walk(ov)
    return ", ".join(flat) if flat else "(none)"


def effect_table(info, frames):
    """One row per variant (not the baseline) and detector: the paired comparison with ``stream``."""
    import pandas as pd

    oc = with_points(frame_outcomes(frames, ("point",)), info).drop(columns=["point"])
    fw = with_points(frames, info)
    variants = [v for v in (info["experiment"].get("variants") or {}) if v != BASELINE]
    rows = []
    for v in variants:
        t = paired_summary(oc, fw, [], "variant", v, BASELINE, n_boot=500, tost_margin=TOST_MARGIN)
        for _, r in t.iterrows():
            d = r.to_dict()
            d["variant"] = v
            d["power_diff"] = power_paired(int(r["n"]), (r["n10"] + r["n01"]) / max(r["n"], 1))
            rows.append(d)
    return pd.DataFrame(rows)


def by_distance(info, frames):
    """Success rate per variant, detector and distance (frames with the marker visible)."""
    from mirrorbench.bench.scoring import wilson_ci

    oc = with_points(frame_outcomes(frames, ("point",)), info)
    oc = oc[oc["visible"]]
    g = oc.groupby(["variant", "detector", "rig.distance_m"], sort=False)["success"].agg(["sum", "count"]).reset_index()
    g["rate"] = g["sum"] / g["count"]
    ci = [wilson_ci(k, n) for k, n in zip(g["sum"], g["count"])]
    g["rate_lo"], g["rate_hi"] = [c[0] for c in ci], [c[1] for c in ci]
    return g.rename(columns={"sum": "successes", "count": "n"})


def write(info, frames, poses, dets, pts, out: Path) -> str:
    """Write the tables and the plot into ``out``; returns the README text."""
    from mirrorbench.errors import InputError

    variants = list(info["experiment"].get("variants") or {})
    if BASELINE not in variants or "rig.distance_m" not in pts.columns:
        raise InputError(f"{out}: a stream_effects report needs a [variants.{BASELINE}] and a rig.distance_m sweep")
    eff = effect_table(info, frames)
    dist = by_distance(info, frames)
    eff.to_csv(out / "effects.csv", index=False, float_format="%.4g")
    dist.to_csv(out / "effects_by_distance.csv", index=False, float_format="%.4g")
    _plot(eff, out / "effects.png")
    return _readme(info, pts, eff, dist)


def _plot(eff, path) -> None:
    from mirrorbench.bench.plots import _plt, _save, ci_err

    plt = _plt()
    dets = list(dict.fromkeys(eff["detector"]))
    variants = list(dict.fromkeys(eff["variant"]))
    fig, ax = plt.subplots(figsize=(7.5, 0.55 * len(variants) + 1.6))
    y = np.arange(len(variants))
    for k, det in enumerate(dets):
        sub = eff[eff["detector"] == det].set_index("variant").reindex(variants)
        off = (k - (len(dets) - 1) / 2) * 0.22
        ax.errorbar(sub["diff"], y + off, xerr=ci_err(sub["diff"], sub["diff_lo"], sub["diff_hi"]),
                    fmt="o", ms=4, capsize=2, label=METHOD_ROWS.get(det, det))
    ax.axvline(0, color="black", lw=0.8)
    ax.axvspan(-TOST_MARGIN, TOST_MARGIN, color="grey", alpha=0.15, lw=0, label=f"+/- {TOST_MARGIN:g} (TOST margin)")
    ax.set_yticks(y, [f"{v}" for v in variants])
    ax.invert_yaxis()
    ax.set_xlabel(f"success rate: variant minus `{BASELINE}` (paired, Newcombe 95 %)")
    ax.grid(axis="x", alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    fig.tight_layout()
    _save(fig, path)


def _readme(info, pts, eff, dist) -> str:
    variants = list(info["experiment"].get("variants") or {})
    dets = list(dict.fromkeys(eff["detector"]))
    dists = sorted(dist["rig.distance_m"].unique())
    lines = ["| variant | what differs from `stream` | detector | rate (variant) | rate (`stream`) | difference [95 %] | "
             f"McNemar p | TOST +/- {TOST_MARGIN:g} | power for {DETECT_DIFF:g} |",
             "|---|---|---|---|---|---|---|---|---|"]
    for _, r in eff.iterrows():
        tost = ("equivalent" if r["tost_equivalent"] else "not shown") + f" (p {r['tost_p']:.2g})"
        lines.append(f"| `{r['variant']}` | {_variant_overrides(info, r['variant'])} | {METHOD_ROWS.get(r['detector'], r['detector'])} | "
                     f"{r['rate_a']:.2f} [{r['rate_a_lo']:.2f}, {r['rate_a_hi']:.2f}] | "
                     f"{r['rate_b']:.2f} [{r['rate_b_lo']:.2f}, {r['rate_b_hi']:.2f}] | "
                     f"{r['diff']:+.3f} [{r['diff_lo']:+.3f}, {r['diff_hi']:+.3f}] | {pvalue(r['p_mcnemar'])} | {tost} | "
                     f"{r['power_diff']:.2f} |")
    table = "\n".join(lines)
    dl = ["| variant | detector | " + " | ".join(f"{d * 100:.0f} cm" for d in dists) + " |",
          "|---|---|" + "---|" * len(dists)]
    for v in variants:
        for det in dets:
            g = dist[(dist["variant"] == v) & (dist["detector"] == det)].set_index("rig.distance_m")
            cells = [f"{g.loc[d, 'rate']:.2f} ({int(g.loc[d, 'n'])})" if d in g.index else "-" for d in dists]
            dl.append(f"| `{v}` | {METHOD_ROWS.get(det, det)} | " + " | ".join(cells) + " |")
    findings = _findings(eff)
    return "\n".join([
        "# Which modelled effect moves the far end of Table 1",
        "",
        "## Setup",
        "",
        *setup_lines(info, pts),
        "",
        f"`{BASELINE}` is the calibrated stream (`mirrorbench realism stream`, the fitted values in "
        "`mirrorbench/config/sensor.py`); every other variant switches ONE effect off (or, for `previous`, "
        "back to the stream before the calibration) on the same frames: the renders are shared, so each "
        "comparison is paired frame by frame.",
        "",
        "## Each effect against the calibrated stream (all distances pooled)",
        "",
        table,
        "",
        *findings,
        "",
        "![effects](effects.png)",
        "",
        "## Success rate per distance (frames with the marker in a view)",
        "",
        "\n".join(dl),
        "",
        rerun_line(info),
        "",
    ])


def _findings(eff) -> list[str]:
    """Sentences computed from the effect table: which effects differ, which are shown equivalent,
    which moves the far end most (and whether that is resolved), and the design's power."""
    out = []
    for det in dict.fromkeys(eff["detector"]):
        e = eff[eff["detector"] == det]
        sig = e[e["p_mcnemar"] < ALPHA]
        eq = e[e["tost_equivalent"]]
        name = METHOD_ROWS.get(det, det)
        top = e.iloc[int(np.argmax(np.abs(e["diff"].to_numpy())))]
        others = e[e["variant"] != top["variant"]]
        second = others.iloc[int(np.argmax(np.abs(others["diff"].to_numpy())))] if len(others) else None
        resolved = (second is not None and (top["diff_lo"] > second["diff_hi"] or top["diff_hi"] < second["diff_lo"]))
        out.append(
            f"- **{name}**: " + (f"{len(sig)} of {len(e)} effects change the success rate significantly "
                                 f"(exact McNemar, alpha {ALPHA:g}, uncorrected): "
                                 + ", ".join(f"`{v}` {d:+.3f}" for v, d in zip(sig["variant"], sig["diff"]))
                                 if len(sig) else f"no effect changes the success rate significantly (alpha {ALPHA:g})")
            + "; " + (f"shown equivalent to `{BASELINE}` within +/- {TOST_MARGIN:g} (TOST): "
                      + ", ".join(f"`{v}`" for v in eq["variant"]) if len(eq) else
                      f"none is shown equivalent within +/- {TOST_MARGIN:g} (TOST)")
            + f". The largest difference is `{top['variant']}` ({top['diff']:+.3f} [{top['diff_lo']:+.3f}, "
            f"{top['diff_hi']:+.3f}])" + ((f", its interval apart from the next, `{second['variant']}` "
                                          f"({second['diff']:+.3f})") if resolved else
                                         (f", not resolved from the next, `{second['variant']}` ({second['diff']:+.3f}): "
                                          "their intervals overlap" if second is not None else ""))
            + f". Power to detect a {DETECT_DIFF:g} difference: {e['power_diff'].min():.2f}-{e['power_diff'].max():.2f} "
            f"over the variants ({int(e['n'].iloc[0])} pairs each).")
    return out
