"""Report plots (matplotlib, Agg backend): labelled axes with units, one figure per file."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

COLOURS = {"opencv+cra": "tab:blue", "opencv": "tab:orange", "opencv+cra_authors": "tab:purple", "cra": "tab:green",
           "gt": "tab:gray"}
LABELS = {"opencv+cra": "OpenCV + CRA", "opencv": "OpenCV", "opencv+cra_authors": "OpenCV + CRA (authors)",
          "cra": "CRA alone", "gt": "exact GT corners"}


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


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
            title: str = "", ci: bool = True, ylim=None, xlog: bool = False, legend_loc: str = "best"):
    """Line plot of ``points[y]`` vs ``points[x_col]`` per detector (95 % Wilson CI band for rates),
    blind points shaded; ``reference``: {label: (x, y)} drawn dashed (e.g. the paper's numbers)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    blind = points.groupby(x_col)["blind"].all()
    _shade_blind(ax, blind.index.to_numpy() * x_scale, blind.to_numpy())
    for det, g in points.groupby("detector", sort=False):
        g = g.sort_values(x_col)
        x = g[x_col].to_numpy() * x_scale
        ax.plot(x, g[y], "o-", color=COLOURS.get(det), label=LABELS.get(det, det))
        if ci and y == "detection_rate":
            ax.fill_between(x, g["rate_ci_lo"], g["rate_ci_hi"], color=COLOURS.get(det), alpha=0.15,
                            linewidth=0)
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
    ax.legend(fontsize=8, loc=legend_loc)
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
