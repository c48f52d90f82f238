"""The design report's figures: the Pareto front, fast vs rendered, and one sheet per design.

The paper's rig is marked on every figure (a red star / its own sheet). Distances in metres
along the heading from the point below the lens; pose errors in cm.
"""

from __future__ import annotations

import math

import numpy as np

PAPER_STYLE = dict(marker="*", s=260, c="red", edgecolors="black", linewidths=0.8, zorder=6)


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def pareto_plot(trials, path, title=""):
    """Blind spot vs forward range (front coloured by top-view pose error), and blind spot vs the
    landing's share without a marker; every feasible trial in grey behind."""
    plt = _plt()
    opt = trials[trials["level"] == "optics"]
    feas = opt[opt["feasible"]]
    front = opt[opt["on_front"]]
    paper = opt[opt["is_paper_rig"]]
    fig, axes = plt.subplots(1, 2, figsize=(13, 5.2))
    pe = front["pose_error_cm"]
    vmax = float(np.nanpercentile(pe, 95)) if pe.notna().any() else 1.0
    for ax, ycol, ylab in ((axes[0], "range_50_m", "forward-view range at rate 0.5 (m)"),
                           (axes[1], "no_marker_frac", "share of the landing with no marker detected")):
        ax.scatter(feas["blind_spot_m"], feas[ycol], s=12, c="0.8", label="feasible trials", zorder=1)
        ok = front[front["pose_error_cm"].notna()]
        sc = ax.scatter(ok["blind_spot_m"], ok[ycol], s=46, c=ok["pose_error_cm"], cmap="viridis", vmin=0, vmax=vmax,
                        edgecolors="black", linewidths=0.4, label="Pareto front", zorder=3)
        nop = front[front["pose_error_cm"].isna()]
        if len(nop):
            ax.scatter(nop["blind_spot_m"], nop[ycol], s=40, marker="x", c="tab:red", zorder=3,
                       label="front, no top-view pose at a touchdown height")
        for _, r in front.iterrows():
            if isinstance(r.get("rendered_id"), str):
                ax.annotate(r["rendered_id"], (r["blind_spot_m"], r[ycol]), fontsize=7, xytext=(4, 4),
                            textcoords="offset points")
        ax.scatter(paper["blind_spot_m"], paper[ycol], label="the paper's rig", **PAPER_STYLE)
        ax.set_xlabel("blind spot along the approach (m, optics: chief rays)")
        ax.set_ylabel(ylab)
        ax.grid(alpha=0.3)
    fig.colorbar(sc, ax=axes, label="top-view pose error at touchdown (cm, worst height)", shrink=0.9)
    axes[0].legend(fontsize="small", loc="best")
    fig.suptitle(title or "Design trade-offs (optics level)")
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def fast_vs_rendered_plot(pairs, path):
    """Per rendered design: the optics level's prediction (open) and the rendered measurement
    (filled, with its interval) of the detection gap, the ranges and the pose error."""
    plt = _plt()
    cols = (("blind_spot", "detect gap / blind spot (m)"), ("range_50", "range at 0.5 (m)"),
            ("range_90", "range at 0.9 (m)"), ("pose_error", "top-view pose error (cm)"))
    fig, axes = plt.subplots(1, 4, figsize=(15, 3.8))
    ids = list(pairs["design_id"])
    y = np.arange(len(ids))
    for ax, (c, lab) in zip(axes, cols):
        f, r = pairs[f"{c}_fast"].to_numpy(float), pairs[f"{c}_rendered"].to_numpy(float)
        ax.scatter(f, y + 0.12, facecolors="none", edgecolors="tab:blue", s=50, label="optics level")
        lo = pairs.get(f"{c}_rendered_lo")
        hi = pairs.get(f"{c}_rendered_hi")
        if lo is not None and hi is not None:
            xerr = np.vstack([np.clip(r - lo.to_numpy(float), 0, None), np.clip(hi.to_numpy(float) - r, 0, None)])
            xerr = np.nan_to_num(xerr)
            ax.errorbar(r, y - 0.12, xerr=xerr, fmt="o", color="tab:orange", label="rendered", capsize=3)
        else:
            ax.scatter(r, y - 0.12, color="tab:orange", s=40, label="rendered")
        ax.set_yticks(y, ids, fontsize=8)
        ax.set_xlabel(lab)
        ax.grid(alpha=0.3)
    for t in axes[0].get_yticklabels():
        if t.get_text() == "paper_rig":
            t.set_color("red")
    axes[0].legend(fontsize="small")
    fig.suptitle("Where the optics level and the renders agree (paper's rig in red)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def design_sheet(row, curves_fast, curves_rendered, frames, path, title):
    """One design: the views' floor intervals along the approach at its flight height, the
    predicted detection rate per view with its interval (and the rendered rates, Wilson
    intervals), and up to three frames rendered at three distances."""
    plt = _plt()
    n_img = len(frames)
    fig = plt.figure(figsize=(13, 8.5 if n_img else 5))
    gs = fig.add_gridspec(2 if n_img else 1, max(1, n_img), height_ratios=[1.1, 1] if n_img else [1])
    ax = fig.add_subplot(gs[0, :])
    xmax = max(2.0, min(30.0, 1.25 * max(row.get("range_50_m", 0) or 0, row.get("forward_near_m", 0) or 0)))
    for name, a, b, colour, yv in (("top view", row["top_near_m"], row["top_far_m"], "tab:blue", 1.08),
                                  ("forward view", row["forward_near_m"], row["forward_far_m"], "tab:green", 1.08),
                                  ("blind spot", row["blind_near_m"], row["blind_far_m"], "tab:red", 1.08)):
        if a is not None and b is not None and math.isfinite(a) and math.isfinite(b):
            ax.barh(yv, min(b, xmax) - a, left=a, height=0.07, color=colour, alpha=0.7, label=f"{name} (chief rays)")
    d = curves_fast["distance_m"]
    for key, colour in (("forward", "tab:green"), ("top", "tab:blue")):
        ax.plot(d, curves_fast[f"p_{key}"], color=colour, lw=1.6, label=f"predicted rate, {key}")
        ax.fill_between(d, curves_fast[f"p_{key}_lo"], curves_fast[f"p_{key}_hi"], color=colour, alpha=0.15)
    if curves_rendered is not None and len(curves_rendered):
        for key, colour in (("forward", "tab:green"), ("top", "tab:blue")):
            # only where the ground truth has the outer marker in that view, or a part was found there
            c = curves_rendered[(curves_rendered[f"n_outer_in_{key}"] > 0) | (curves_rendered[f"k_{key}"] > 0)]
            r = c[f"rate_{key}"].to_numpy(float)
            err = np.vstack([r - c[f"rate_{key}_lo"].to_numpy(float), c[f"rate_{key}_hi"].to_numpy(float) - r])
            ax.errorbar(c["distance_m"], r, yerr=err, fmt="s", ms=4, color=colour, mfc="white", capsize=2,
                        label=f"rendered rate, {key} (Wilson 95 %)")
    ax.axhline(0.5, color="0.5", lw=0.6, ls=":")
    ax.axhline(0.9, color="0.5", lw=0.6, ls=":")
    ax.set_xlim(0, xmax)
    ax.set_ylim(-0.03, 1.15)
    ax.set_xlabel("marker distance ahead, along the heading (m)")
    ax.set_ylabel("detection rate")
    ax.legend(fontsize="x-small", ncol=3, loc="lower center", bbox_to_anchor=(0.5, 1.0), frameon=False)
    ax.grid(alpha=0.3)
    for i, (dist, img) in enumerate(frames):
        a = fig.add_subplot(gs[1, i])
        a.imshow(img)
        a.set_title(f"marker {dist:.2f} m ahead", fontsize=9)
        a.axis("off")
    fig.suptitle(title, fontsize=10)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
