"""Report plots (matplotlib, Agg backend): labelled axes with units, one figure per file."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from mirrorbench.bench.markdown import METHOD_ROWS

COLOURS = {"opencv+cra": "tab:blue", "opencv": "tab:orange", "opencv+cra_authors": "tab:purple", "cra": "tab:green",
           "gt": "tab:gray"}


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def ci_err(v, lo, hi, tol: float = 1e-9):
    """``yerr`` for an interval [lo, hi] around v: the two distances, round-off below ``tol`` clipped
    to 0 (a Wilson bound of 0.9999999999999999 at k = n); a bound on the wrong side by more raises."""
    v, lo, hi = (np.asarray(a, dtype=float) for a in (v, lo, hi))
    err = np.array([v - lo, hi - v])
    if np.any(err < -tol):
        raise ValueError("ci_err: an interval does not contain its value")
    return np.clip(err, 0.0, None)


def _save(fig, path: Path) -> Path:
    """Lay out, write ``fig`` to ``path`` (PNG, 120 dpi), close it; returns ``path``."""
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    _plt().close(fig)
    return path


def _shade_blind(ax, x, blind):
    """Shade each blind sweep point out to the midpoints with its neighbours."""
    x = np.asarray(x, float)
    order = np.argsort(x)
    x, blind = x[order], np.asarray(blind, bool)[order]
    mids = (x[1:] + x[:-1]) / 2 if len(x) > 1 else np.array([])
    half = float(np.min(np.diff(x))) / 2 if len(x) > 1 else 0.5
    first = True
    for i, b in enumerate(blind):
        if not b:
            continue
        lo = mids[i - 1] if i > 0 else x[i] - half
        hi = mids[i] if i < len(mids) else x[i] + half
        ax.axvspan(lo, hi, color="0.85", zorder=0,
                   label="blind (no view sees the whole marker)" if first else None)
        first = False


def rate_vs(points, x_col: str, x_label: str, path: Path, y: str = "detection_rate",
            y_label: str = "detection rate", x_scale: float = 1.0, reference: dict | None = None,
            title: str = "", ci: bool = True, ylim=None, xlog: bool = False):
    """``points[y]`` vs ``points[x_col]`` per detector, each point with its 95 % interval (the Wilson
    interval ``rate_ci_lo``/``rate_ci_hi`` for the detection rate, else ``{y}_ci_lo``/``{y}_ci_hi``
    where present), the detectors side by side; blind points shaded; ``reference``: {label: (x, y)}
    drawn dashed (e.g. the paper's numbers, which carry no interval). The legend sits outside the
    axes, to the right, so it never covers a point."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(10.0, 4.4))
    blind = points.groupby(x_col)["blind"].all()
    _shade_blind(ax, blind.index.to_numpy() * x_scale, blind.to_numpy())
    lo_c, hi_c = ("rate_ci_lo", "rate_ci_hi") if y == "detection_rate" else (f"{y}_ci_lo", f"{y}_ci_hi")
    has_ci = ci and {lo_c, hi_c} <= set(points.columns)
    dets = list(dict.fromkeys(points["detector"]))
    ux = np.unique(points[x_col].to_numpy(float) * x_scale)
    step = float(np.min(np.diff(ux))) if len(ux) > 1 else 1.0
    for k, det in enumerate(dets):
        g = points[points["detector"] == det].sort_values(x_col)
        off = (k - (len(dets) - 1) / 2) * 0.15
        x = g[x_col].to_numpy(float) * x_scale
        x = x * 2 ** off if xlog else x + off * step
        v = g[y].to_numpy(float)
        c = COLOURS.get(det)
        ax.plot(x, v, "-", color=c, lw=1.2, alpha=0.8)
        if has_ci:
            ax.errorbar(x, v, yerr=ci_err(v, g[lo_c], g[hi_c]), fmt="o", ms=5,
                        color=c, capsize=3, elinewidth=1.0, label=f"{METHOD_ROWS.get(det, det)} (95 % CI)")
        else:
            ax.plot(x, v, "o", ms=5, color=c, label=METHOD_ROWS.get(det, det))
    for k, (label, (rx, ry)) in enumerate((reference or {}).items()):
        ax.plot(np.asarray(rx), np.asarray(ry), "s--", ms=4, color=["tab:blue", "tab:orange", "k"][k % 3],
                alpha=0.6, label=label)
    ax.set_xlabel(x_label)
    ax.set_ylabel(y_label)
    if xlog:
        ax.set_xscale("log", base=2)
    if ylim:
        ax.set_ylim(*ylim)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7.5, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    if title:
        ax.set_title(title, fontsize=10)
    return _save(fig, path)


def pose_error_vs(summary, x_col: str, x_label: str, path: Path, metric: str, y_label: str,
                  x_scale: float = 1.0, title: str = ""):
    """Median pose error (with 25-75 % band) vs ``x_col``, one line per solver x view."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    styles = {"forward": "-", "mirror": "--"}
    cmap = {"rpnp": "tab:red", "ippe_square": "tab:blue", "sqpnp": "tab:green", "iterative": "tab:purple",
            "rpnp@paper": "tab:brown"}
    for (solver, view), g in summary.groupby(["solver", "view"], sort=False):
        g = g.sort_values(x_col)
        x = g[x_col].to_numpy() * x_scale
        ax.plot(x, g[f"{metric}_median"], styles.get(view, ":"), marker="o", ms=3,
                color=cmap.get(solver), label=f"{solver}, {'top (mirror)' if view == 'mirror' else view} view")
        ax.fill_between(x, g[f"{metric}_p25"], g[f"{metric}_p75"], color=cmap.get(solver), alpha=0.1, linewidth=0)
    ax.set_xlabel(x_label)
    ax.set_ylabel(y_label)
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title, fontsize=10)
    return _save(fig, path)


def geometry_search(grid, distances_cm, path: Path, nominal: dict):
    """Heat map: fraction of the Table 1 distances seen by some view, over (pitch, mirror tilt),
    at the nominal height; ``grid``: DataFrame with pitch_deg, tilt_deg, height_m, frac_seen."""
    plt = _plt()
    g = grid[np.isclose(grid["height_m"], nominal["height_m"])]
    if g.empty:
        return None
    piv = g.pivot_table(index="tilt_deg", columns="pitch_deg", values="frac_seen")
    top = (g.assign(top=g["top_view"].astype(float)).pivot_table(index="tilt_deg", columns="pitch_deg", values="top")
           if "top_view" in g.columns else None)
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    im = ax.imshow(piv.to_numpy(), origin="lower", cmap="viridis", vmin=0, vmax=1, aspect="auto")
    ax.set_xticks(range(piv.shape[1]), [f"{v:g}" for v in piv.columns])
    ax.set_yticks(range(piv.shape[0]), [f"{v:g}" for v in piv.index])
    for i in range(piv.shape[0]):
        for j in range(piv.shape[1]):
            v = piv.to_numpy()[i, j]
            no_top = top is not None and top.to_numpy()[i, j] < 0.5
            ax.text(j, i, f"{v:.2f}" + ("\nno top\nview" if no_top else ""), ha="center", va="center",
                    fontsize=6 if no_top else 7, color="k" if v > 0.6 else "w")
    ax.set_xlabel("camera pitch below body horizontal (deg)")
    ax.set_ylabel("mirror tilt to body horizontal (deg)")
    ax.set_title(f"Fraction of {distances_cm[0]:g}-{distances_cm[-1]:g} cm where the whole marker is in a view "
                 f"(nominal: pitch {nominal['pitch_deg']:g}, mirror {nominal['tilt_deg']:g})\n"
                 f"(camera {nominal['height_m']*100:g} cm above the floor)", fontsize=9)
    fig.colorbar(im, ax=ax, label="fraction of distances seen")
    return _save(fig, path)


def detection_plots(pts, info, out, x_col, x_label, x_scale, reference_eff=None, reference_rate=None):
    """``detection_rate.png`` and ``effective_rate.png`` in ``out`` (optionally with reference
    series, e.g. the paper's); returns the paths."""
    files = []
    files.append(rate_vs(pts, x_col, x_label, out / "detection_rate.png", x_scale=x_scale,
                         reference=reference_rate, ylim=(-0.03, 1.03),
                         title="Detection rate (frames with a correct detection / visible frames), 95 % Wilson CI"))
    boot = "effective_rate_fps_ci_lo" in pts.columns
    files.append(rate_vs(pts, x_col, x_label, out / "effective_rate.png", y="effective_rate_fps",
                         y_label="effective recognition rate (successful detections / s)",
                         x_scale=x_scale, reference=reference_eff, ci=boot,
                         title="Effective recognition rate (this machine)"
                               + (", 95 % bootstrap CI over the frames" if boot else "")))
    return files


VARIANT_COLOURS = ("k", "tab:purple", "tab:red", "tab:orange", "tab:brown", "tab:gray", "tab:olive",
                   "tab:green", "tab:cyan", "tab:blue", "tab:pink")


def realism_rates(long, path: Path, variants, detectors):
    """Detection rate vs distance, one small panel per variant (every panel on the same axes), each
    detector with its 95 % Wilson interval on every point (side by side), the ``clean`` baseline's
    rates drawn thin and grey in every other panel for reference; the legend in a panel of its own."""
    plt = _plt()
    n = len(variants)
    cols = 4
    rows = (n + 1 + cols - 1) // cols          # one extra slot for the legend
    fig, axes = plt.subplots(rows, cols, figsize=(3.3 * cols, 2.6 * rows), sharex=True, sharey=True, squeeze=False)
    flat = axes.ravel()
    dists = np.sort(long["distance_cm"].unique())
    step = float(np.min(np.diff(dists))) if len(dists) > 1 else 1.0
    handles = {}
    for ax, v in zip(flat, variants):
        if v != "clean":
            for det in detectors[:1]:
                c = long[(long["variant"] == "clean") & (long["detector"] == det)].sort_values("distance_cm")
                (h,) = ax.plot(c["distance_cm"], c["detection_rate"], "-", color="0.6", lw=1.0, zorder=1)
                handles.setdefault(f"clean, {METHOD_ROWS.get(det, det)} (reference, no CI)", h)
        for k, det in enumerate(detectors):
            g = long[(long["variant"] == v) & (long["detector"] == det)].sort_values("distance_cm")
            x = g["distance_cm"].to_numpy(float) + (k - (len(detectors) - 1) / 2) * 0.12 * step
            y = g["detection_rate"].to_numpy(float)
            col = COLOURS.get(det)
            h = ax.errorbar(x, y, yerr=ci_err(y, g["rate_ci_lo"], g["rate_ci_hi"]),
                            fmt="o-", ms=3.5, lw=1.0, color=col, capsize=2, elinewidth=0.9, zorder=3)
            handles.setdefault(f"{METHOD_ROWS.get(det, det)} (95 % Wilson CI)", h)
        ax.set_title(v, fontsize=9)
        ax.set_ylim(-0.05, 1.08)
        ax.grid(alpha=0.3)
    for ax in flat[n:]:
        ax.axis("off")
    for ax in axes[:, 0]:
        ax.set_ylabel("detection rate")
    for ax in axes[-1]:
        ax.set_xlabel("distance (cm)")
        ax.xaxis.set_tick_params(labelbottom=True)
    for r in range(rows - 1):                   # panels above an empty slot need their own x labels
        for cc in range(cols):
            if r * cols + cc < n and (r + 1) * cols + cc >= n:
                axes[r, cc].set_xlabel("distance (cm)")
                axes[r, cc].xaxis.set_tick_params(labelbottom=True)
    flat[n].legend(list(handles.values()), list(handles.keys()), loc="center", fontsize=8, frameon=False)
    n_cell = int(long["n_visible"].max()) if len(long) else 0
    fig.suptitle(f"Detection rate (strict corners) by variant, {n_cell} frames per point", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def realism_gain(paired, path: Path, variants):
    """CRA's gain per variant: OpenCV + CRA minus OpenCV on the same frames
    (:func:`mirrorbench.bench.paired.paired_detectors` rows), with the 95 % Newcombe interval."""
    plt = _plt()
    t = paired.set_index("variant").reindex([v for v in variants if v in set(paired["variant"])])
    fig, ax = plt.subplots(figsize=(8.0, 3.8))
    x = np.arange(len(t))
    d = t["diff"].to_numpy(float)
    ax.bar(x, d, color="tab:blue", alpha=0.7, width=0.6)
    ax.errorbar(x, d, yerr=ci_err(d, t["diff_lo"], t["diff_hi"]), fmt="none",
                ecolor="k", capsize=4, elinewidth=1.0)
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xticks(x, list(t.index), rotation=30, ha="right")
    ax.set_ylabel("CRA gain in detection rate")
    ax.set_title(f"OpenCV + CRA minus OpenCV on the same frames ({int(t['n'].max())} per variant), "
                 "95 % Newcombe CI", fontsize=9)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def range_rate(points, fits, x_col: str, x_label: str, path: Path, levels, paper_m: dict | None = None,
               title: str = ""):
    """Detection rate vs distance per detector, every point with its 95 % Wilson interval (the
    detectors side by side), the fitted logistic curve (dashed) and the limit at each level with its
    95 % interval (a bar at that level); ``levels``: [(level, column tag)] as in ``range.csv``
    (tag "" for the columns without a level tag); ``fits``: rows of ``range.csv`` for these points.
    ``paper_m``: {label: (value_m, plus_minus_m)}: the paper's distances, drawn as a line with a
    +/- band each. The legend sits outside the axes, to the right."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(10.5, 4.6))
    fit_by = {r["detector"]: r for r in fits.to_dict("records")}
    dets = list(dict.fromkeys(points["detector"]))
    steps = np.diff(np.sort(np.unique(points[x_col].to_numpy(float))))
    dodge = 0.3 * float(steps.min()) if len(steps) else 0.0
    paper_colours = ("tab:red", "tab:green", "tab:brown")
    for j, (label, (v, u)) in enumerate((paper_m or {}).items()):
        pc = paper_colours[j % len(paper_colours)]
        ax.axvspan(v - u, v + u, color=pc, alpha=0.10, lw=0, zorder=0)
        ax.axvline(v, color=pc, lw=1.4, ls="-.", zorder=1, label=f"paper, {label}: {v:g} +/- {u:g} m (band)")
    markers = ("D", "s", "^", "v")
    for k, det in enumerate(dets):
        g = points[points["detector"] == det].sort_values(x_col)
        x = g[x_col].to_numpy(float) + (k - (len(dets) - 1) / 2) * dodge
        c = COLOURS.get(det)
        y = g["detection_rate"].to_numpy(float)
        ax.errorbar(x, y, yerr=ci_err(y, g["rate_ci_lo"], g["rate_ci_hi"]), fmt="o",
                    ms=3.5, color=c, ecolor=c, elinewidth=0.9, capsize=2, alpha=0.9,
                    label=f"{METHOD_ROWS.get(det, det)} (95 % Wilson CI)")
        r = fit_by.get(det)
        if r is None:
            continue
        if r["method"] == "logistic":
            xs = np.linspace(g[x_col].min(), g[x_col].max(), 300)
            d50 = r["max_distance_m"] - math.log(1 / levels[0][0] - 1) / r["slope_per_m"]
            ax.plot(xs, 1 / (1 + np.exp(r["slope_per_m"] * (xs - d50))), "--", color=c, lw=1.2,
                    label=f"{METHOD_ROWS.get(det, det)}: logistic fit")
        for i, (level, tag) in enumerate(levels):
            col = (lambda b: b) if not tag else (lambda b, t=tag: b.replace("max_distance", f"max_distance_{t}", 1))
            meth = r["method"] if not tag else r[f"method_{tag}"]
            if meth not in ("logistic", "separated"):
                continue
            dm, lo, hi = r[col("max_distance_m")], r[col("max_distance_ci_lo_m")], r[col("max_distance_ci_hi_m")]
            yb = level + (k - (len(dets) - 1) / 2) * 0.035
            ax.errorbar([dm], [yb], xerr=[[dm - lo], [hi - dm]], fmt=markers[i % len(markers)], color=c, mec="k",
                        mew=0.6, capsize=4, ms=6, zorder=5,
                        label=f"{METHOD_ROWS.get(det, det)}, rate {level:g}: {dm:.2f} m [{lo:.2f}, {hi:.2f}]")
    for level, _ in levels:
        ax.axhline(level, color="k", lw=0.6, ls=":")
    ax.set_xlabel(x_label)
    ax.set_ylabel("detection rate (strict corners)")
    ax.set_ylim(-0.03, 1.05)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    if title:
        ax.set_title(title, fontsize=9)
    return _save(fig, path)


def paired_rates(table, x_col: str, x_label: str, path: Path, label_a: str, label_b: str):
    """Two panels from a paired comparison table (:func:`mirrorbench.bench.paired.paired_summary`
    rows per ``x_col`` x detector): detection rate under both conditions with Wilson intervals, and
    the median corner-RMSE difference (a - b) with its bootstrap interval."""
    plt = _plt()
    tost = "tost_ci_lo" in table.columns
    fig, axes = plt.subplots(1, 3 if tost else 2, figsize=(16.0 if tost else 11.0, 4.4))
    ax0, ax1 = axes[0], axes[-1]
    xs = table[x_col].to_numpy(float)
    span = float(np.ptp(xs)) if len(xs) and np.ptp(xs) > 0 else 1.0
    for k, (det, g) in enumerate(table.groupby("detector", sort=False)):
        g = g.sort_values(x_col)
        x = g[x_col].to_numpy(float) + (k - 0.5) * 0.03 * span
        c = COLOURS.get(det)
        for dx, pre, mk, lab in ((-0.008 * span, "rate_a", "o", label_a), (0.008 * span, "rate_b", "s", label_b)):
            ax0.errorbar(x + dx, g[pre], yerr=ci_err(g[pre], g[f"{pre}_lo"], g[f"{pre}_hi"]), fmt=mk,
                         color=c, mfc="none" if pre == "rate_b" else c, capsize=3, ms=5,
                         label=f"{METHOD_ROWS.get(det, det)}, {lab}")
        if tost:
            ax = axes[1]
            ax.errorbar(x, g["diff"], yerr=ci_err(g["diff"], g["diff_lo"], g["diff_hi"]), fmt="o", color=c,
                        capsize=3, ms=5, label=f"{METHOD_ROWS.get(det, det)}, 95 % Newcombe")
            ax.errorbar(x + 0.012 * span, g["diff"], yerr=ci_err(g["diff"], g["tost_ci_lo"], g["tost_ci_hi"]),
                        fmt="none", ecolor=c, elinewidth=3.5, alpha=0.45, capsize=0,
                        label=f"{METHOD_ROWS.get(det, det)}, TOST interval")
        ok = g["err_n"] > 0
        ax1.errorbar(x[ok], g.loc[ok, "err_median_diff"],
                     yerr=ci_err(g.loc[ok, "err_median_diff"], g.loc[ok, "err_diff_lo"], g.loc[ok, "err_diff_hi"]),
                     fmt="o", color=c, capsize=3, label=METHOD_ROWS.get(det, det))
    ax0.set_xlabel(x_label)
    ax0.set_ylabel("detection rate (95 % Wilson CI)")
    ax0.set_ylim(-0.03, 1.03)
    ax0.grid(alpha=0.3)
    below = dict(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.17), ncol=2, frameon=False)
    ax0.legend(**below)
    ax0.set_title("Detection rate, paired frames (95 % Wilson CI)", fontsize=9)
    if tost:
        ax = axes[1]
        m = float(table["tost_margin"].iloc[0])
        ax.axhspan(-m, m, color="tab:green", alpha=0.12, lw=0, label=f"equivalence margin +/-{m:g}")
        ax.axhline(0, color="k", lw=0.8)
        ax.set_xlabel(x_label)
        ax.set_ylabel(f"detection rate, {label_a} minus {label_b}")
        ax.grid(alpha=0.3)
        lo = min(-m, float(np.nanmin(table[["diff_lo", "tost_ci_lo"]].to_numpy(float))))
        hi = max(m, float(np.nanmax(table[["diff_hi", "tost_ci_hi"]].to_numpy(float))))
        pad = 0.05 * (hi - lo)
        ax.set_ylim(lo - pad, hi + pad)
        ax.legend(**below)
        ax.set_title("Difference of rates; equivalent only where the TOST bar\nlies inside the margin", fontsize=9)
    ax1.axhline(0, color="k", lw=0.8)
    ax1.set_xlabel(x_label)
    ax1.set_ylabel(f"corner RMSE, {label_a} minus {label_b} (px)")
    ax1.grid(alpha=0.3)
    ax1.legend(**below)
    ax1.set_title("Corner RMSE: median paired difference\n(95 % bootstrap CI)", fontsize=9)
    return _save(fig, path)
