"""The statistics and the report of ``mirrorbench realism limits`` (the study itself:
:mod:`mirrorbench.bench.marker_limits`): per dictionary, view angle and image-formation stage, the
found rate per side with Wilson intervals, the sides where a binomial GLM on log(side) crosses 0.5
and 0.9 (cluster-robust delta-method intervals), the README and the plot. ``rebuild(DIR)`` makes
them from ``records.parquet`` and ``run.json`` alone (``mirrorbench report DIR``).
"""

from __future__ import annotations

import math

import numpy as np

from mirrorbench.bench.marker_limits import GRID, MARKER_SIDE_M, STAGES, LimitsRun


# ----------------------------------------------------------------------------- statistics
RECORD_COLUMNS = ("dictionary", "view_angle_deg", "stage", "side_px", "marker", "frame", "found")


def records_frame(run: LimitsRun):
    import pandas as pd

    return pd.DataFrame(run.records, columns=list(RECORD_COLUMNS))


def logistic_limits(side, found, cluster) -> dict:
    """Binomial GLM ``logit P(found) = a + b log(side)`` (statsmodels) with a cluster-robust
    covariance (``cluster``: one id per marker, whose frames are not independent); the sides where
    it crosses 0.5 and 0.9 with 95 % delta-method intervals (on log side). NaN where the data do not
    bracket a crossing (all found, none found, perfect separation) or the slope is not positive."""
    import warnings

    import statsmodels.api as sm

    nan = {k: float("nan") for k in ("side_px_50", "side_px_50_lo", "side_px_50_hi", "side_px_90",
                                     "side_px_90_lo", "side_px_90_hi")}
    side, found = np.asarray(side, float), np.asarray(found, float)
    if found.min() == found.max():
        return nan
    X = sm.add_constant(np.log(side))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            res = sm.GLM(found, X, family=sm.families.Binomial()).fit(
                cov_type="cluster", cov_kwds={"groups": np.asarray(cluster)})
        except Exception:  # noqa: BLE001 - perfect separation and friends
            return nan
    a, b = (float(v) for v in res.params)
    cov = np.asarray(res.cov_params())
    if not (np.isfinite(a) and np.isfinite(b)) or b <= 0 or b > 200 or not np.all(np.isfinite(cov)):
        return nan
    out = {}
    for rate, key in ((0.5, "side_px_50"), (0.9, "side_px_90")):
        logit = math.log(rate / (1 - rate))
        t = (logit - a) / b                       # log side at the crossing
        grad = np.array([-1.0 / b, -(logit - a) / b**2])
        se = float(math.sqrt(max(grad @ cov @ grad, 0.0)))
        out[key], out[key + "_lo"], out[key + "_hi"] = math.exp(t), math.exp(t - 1.96 * se), math.exp(t + 1.96 * se)
    return out


def limits_table(records, stage: str = "stream") -> list[dict]:
    """One row per (dictionary, view angle) for ``stage``: :func:`logistic_limits`, the smallest
    tested side from which every tested side reaches 0.5 / 0.9, n marker-frames and n markers."""
    df = records[records.stage == stage]
    rows = []
    for (dname, angle), g in df.groupby(["dictionary", "view_angle_deg"], sort=False):
        cluster = g["side_px"].astype(str) + "/" + g["marker"].astype(str)
        lim = logistic_limits(g["side_px"], g["found"], cluster.factorize()[0])
        rate = g.groupby("side_px")["found"].mean()
        def smallest(level):
            ok = [s for s in rate.index if (rate[rate.index >= s] >= level).all()]
            return float(min(ok)) if ok else float("nan")
        rows.append({"dictionary": dname, "view_angle_deg": float(angle), "stage": stage, **lim,
                     "smallest_tested_50": smallest(0.5), "smallest_tested_90": smallest(0.9),
                     "n": int(len(g)), "n_markers": int(cluster.nunique())})
    return rows


# ----------------------------------------------------------------------------- report
LIMITS_COLUMNS = ("dictionary", "view_angle_deg", "side_px_50", "side_px_50_lo", "side_px_50_hi", "side_px_90",
                  "side_px_90_lo", "side_px_90_hi", "smallest_tested_50", "smallest_tested_90", "n", "n_markers")


def _csv(rows, columns) -> str:
    def fmt(v):
        if isinstance(v, float):
            return "" if not np.isfinite(v) else f"{v:.3f}"
        return str(v)

    return "\n".join([",".join(columns)] + [",".join(fmt(r[c]) for c in columns) for r in rows]) + "\n"


def rates_table(records):
    """Found rate per (dictionary, angle, stage, side) with its 95 % Wilson interval."""
    from statsmodels.stats.proportion import proportion_confint

    g = records.groupby(["dictionary", "view_angle_deg", "stage", "side_px"], sort=False).found
    out = g.agg(["sum", "count"]).reset_index().rename(columns={"sum": "found", "count": "n"})
    lo, hi = proportion_confint(out.found, out.n, alpha=0.05, method="wilson")
    out["rate"] = out.found / out.n
    out["rate_ci_lo"], out["rate_ci_hi"] = lo, hi
    return out


def write_limits_report(out_dir, run: LimitsRun, meta: dict):
    """``records.parquet`` (every marker-frame) and ``run.json``, then the report from them
    (:func:`rebuild`)."""
    import json
    from pathlib import Path

    from mirrorbench.atomic_io import atomic_write_text
    from mirrorbench.bench.runner import _atomic_parquet
    from mirrorbench.dataset.provenance import dataset_code_hash

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _atomic_parquet(records_frame(run), out / "records.parquet")
    info = {"kind": "realism_limits", **meta, "dataset_code_hash": dataset_code_hash()[:8], "reuse_stale": False}
    atomic_write_text(out / "run.json", json.dumps(info, indent=2) + "\n")
    return rebuild(out)


def rebuild(out_dir):
    """``limits.csv`` (the stream), ``limits_stages.csv`` (every stage), ``rates.csv``, ``limits.png``
    and ``README.md`` of ``out_dir`` from ``records.parquet`` and ``run.json`` alone."""
    import json
    from pathlib import Path

    import pandas as pd

    from mirrorbench.atomic_io import atomic_write_text

    out = Path(out_dir)
    meta = json.loads((out / "run.json").read_text())
    records = pd.read_parquet(out / "records.parquet")
    stages = [s for s in STAGES if s in set(records.stage)]
    by_stage = {s: limits_table(records, s) for s in stages}
    final = "stream" if "stream" in by_stage else stages[-1]
    atomic_write_text(out / "limits.csv", _csv(by_stage[final], LIMITS_COLUMNS))
    all_rows = [r for s in by_stage.values() for r in s]
    atomic_write_text(out / "limits_stages.csv", _csv(all_rows, ("stage",) + LIMITS_COLUMNS))
    rates = rates_table(records)
    atomic_write_text(out / "rates.csv", rates.to_csv(index=False, float_format="%.4f"))
    _plot_limits(out / "limits.png", rates, by_stage)
    atomic_write_text(out / "README.md", _readme(by_stage, rates, meta, final))
    return out / "README.md"


def fmt_limit(r, key):
    v, lo, hi = r[key], r[key + "_lo"], r[key + "_hi"]
    if not np.isfinite(v):
        return "n/a"
    return f"{v:.1f} [{lo:.1f}, {hi:.1f}]" if np.isfinite(lo) else f"{v:.1f} [n/a]"


def _fmt_side(v) -> str:
    return f"{v:g} px" if np.isfinite(v) else "none tested"


def _readme(by_stage, rates, meta, final="stream") -> str:
    stages = list(by_stage)
    keys = [(r["dictionary"], r["view_angle_deg"]) for r in by_stage[stages[-1]]]
    lines = ["| dictionary | view angle | " + " | ".join(stages) + " |", "|---|---|" + "---|" * len(stages)]
    for key in keys:
        cells = []
        for s in stages:
            r = next((x for x in by_stage[s] if (x["dictionary"], x["view_angle_deg"]) == key), None)
            cells.append("n/a" if r is None else fmt_limit(r, "side_px_50"))
        lines.append(f"| {key[0]} | {key[1]:g} deg | " + " | ".join(cells) + " |")
    table50 = "\n".join(lines)
    lines = ["| dictionary | view angle | side_px_50 | side_px_90 | smallest tested side with rate >= 0.5 / 0.9 | n (marker-frames) | markers |",
             "|---|---|---|---|---|---|---|"]
    for r in by_stage.get(final, []):
        lines.append(f"| {r['dictionary']} | {r['view_angle_deg']:g} deg | {fmt_limit(r, 'side_px_50')} | "
                     f"{fmt_limit(r, 'side_px_90')} | {_fmt_side(r['smallest_tested_50'])} / "
                     f"{_fmt_side(r['smallest_tested_90'])} | "
                     f"{r['n']} | {r['n_markers']} |")
    stream_table = "\n".join(lines)
    steps = _stage_steps(by_stage)
    return f"""# Smallest marker found: each dictionary through the simulated Tello stream

Scene `{meta['scene']}` (mirror off), markers {MARKER_SIDE_M * 100:g} cm printed (toner on paper, one
white cell of margin; the nested marker with its quiet zone), a grid of {GRID[0]} x {GRID[1]} per frame
with random IDs and sub-pixel phase, face-on and turned about the vertical axis; sides
{', '.join(f'{s:g}' for s in meta['sides'])} px. Room {meta['spp']} spp, the grid's window
{meta['window_spp']} spp; noisy stages {meta['frames']} frames per side (first {meta['warmup']} not
scored). Detector: `cv2.aruco.ArucoDetector` with default parameters (the nested marker: its outer ID in
DICT_5X5_50). Side in pixels: the marker's vertical side in the image. Limits from a binomial GLM of the
found rate on log(side) (statsmodels), 95 % delta-method intervals from its cluster-robust covariance
(clusters: the markers, whose frames are not independent). Rendering code `{meta['dataset_code_hash']}`.

## The {final} stage's limits

{stream_table}

## Where the limit comes from: one stage added at a time (side_px_50, px)

Stages (each adds one thing to the one before): `ideal_display` the sheet area-sampled exactly, mixed in
display (sRGB) values; `ideal_linear` the same mixed as light; `render` the Mitsuba render at the
stream's exposure; `optics` + lens/pixel MTF and glare; `sensor` + noise, ADC, demosaic, black offset;
`stream` + H.264.

{table50}

{steps}

![limits](limits.png)

Files: `limits.csv` (the {final} stage), `limits_stages.csv` (every stage), `rates.csv` (rate per side
with Wilson intervals), `records.parquet` (every marker-frame).

Reproduce: `{meta['command']}`
"""


def _stage_steps(by_stage) -> str:
    """One sentence per (dictionary, angle): how much each stage moves side_px_50, from the data."""
    stages = list(by_stage)
    out = []
    for r_last in by_stage[stages[-1]]:
        key = (r_last["dictionary"], r_last["view_angle_deg"])
        vals = []
        for s in stages:
            r = next((x for x in by_stage[s] if (x["dictionary"], x["view_angle_deg"]) == key), None)
            vals.append((s, r))
        parts = []
        for (s0, r0), (s1, r1) in zip(vals, vals[1:]):
            if r0 is None or r1 is None or not (np.isfinite(r0["side_px_50"]) and np.isfinite(r1["side_px_50"])):
                continue
            d = r1["side_px_50"] - r0["side_px_50"]
            sig = ""
            if np.isfinite(r0["side_px_50_lo"]) and np.isfinite(r1["side_px_50_lo"]):
                overlap = r1["side_px_50_lo"] <= r0["side_px_50_hi"] and r0["side_px_50_lo"] <= r1["side_px_50_hi"]
                sig = " (intervals overlap)" if overlap else " (intervals apart)"
            parts.append(f"{s0} -> {s1} {d:+.1f} px{sig}")
        if parts:
            out.append(f"- {key[0]}, {key[1]:g} deg: " + "; ".join(parts) + ".")
    return "\n".join(out)


def _plot_limits(path, rates, by_stage) -> None:
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mirrorbench.atomic_io import atomic_write_bytes
    from mirrorbench.bench.plots import ci_err

    keys = list(dict.fromkeys(zip(rates.dictionary, rates.view_angle_deg)))
    ncol = min(3, len(keys))
    nrow = int(math.ceil(len(keys) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.6 * ncol, 3.6 * nrow), squeeze=False, sharey=True)
    colours = dict(zip(STAGES, plt.cm.viridis(np.linspace(0, 0.9, len(STAGES)))))
    for ax, key in zip(axes.ravel(), keys):
        sub = rates[(rates.dictionary == key[0]) & (rates.view_angle_deg == key[1])]
        for s, g in sub.groupby("stage", sort=False):
            ax.errorbar(g.side_px, g.rate, yerr=ci_err(g.rate, g.rate_ci_lo, g.rate_ci_hi), marker="o", ms=3,
                        capsize=2, lw=1.2 if s == "stream" else 0.8, color=colours.get(s), label=s,
                        alpha=1.0 if s == "stream" else 0.75)
        ax.axhline(0.5, color="grey", lw=0.6, ls=":")
        ax.axhline(0.9, color="grey", lw=0.6, ls=":")
        ax.set_title(f"{key[0]}, {key[1]:g} deg", fontsize=10)
        ax.set_xlabel("marker side (px)")
        ax.grid(alpha=0.3)
    for ax in axes[:, 0]:
        ax.set_ylabel("found rate (95 % Wilson)")
    for ax in axes.ravel()[len(keys):]:
        ax.axis("off")
    handles, labels = axes.ravel()[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, metadata={"Software": None})
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
