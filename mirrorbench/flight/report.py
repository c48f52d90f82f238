"""The landing Monte Carlo's report: tables, plots, README.md and the validated parameter files.

Every sentence of the README is computed from ``runs`` (the per-landing table), the replay table
and ``run.json``. Statistics: means with seeded bootstrap 95 % intervals (10 000 resamples),
rates with Wilson intervals (:func:`mirrorbench.bench.scoring.wilson_ci`), the controllers
compared on PAIRED landings (same start and seed).
"""

from __future__ import annotations

import functools
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pandas as pd

from mirrorbench.flight.montecarlo import (PAPER_MEAN_ERROR_CM, PAPER_MEAN_TIME_S, PAPER_TABLE2, STEP_NAMES, STEPS,
                                           _atomic_df)
from mirrorbench.markers import marker_model

N_BOOT = 10_000
COLOURS = {"paper": "tab:orange", "paper_text": "tab:brown", "paper_authors": "tab:red", "cascade": "tab:blue"}


@functools.cache
def _inferred_rc_gain(starts_m: tuple | None = None) -> float:
    """``infer_rc_gain_xy`` (a pure bisection, ~1 CPU-s) once per process for each set of starts."""
    from mirrorbench.flight.dynamics import infer_rc_gain_xy

    return infer_rc_gain_xy() if starts_m is None else infer_rc_gain_xy(starts_m=starts_m)


def boot_ci(x, n: int = N_BOOT, seed: int = 0) -> tuple[float, float]:
    """95 % percentile bootstrap interval of the mean (NaN-free input; (nan, nan) if empty)."""
    x = np.asarray([v for v in x if math.isfinite(v)], float)
    if len(x) == 0:
        return (math.nan, math.nan)
    if len(x) == 1:
        return (float(x[0]), float(x[0]))
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, len(x), (n, len(x)))].mean(axis=1)
    return (float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5)))


def _mean(x) -> float:
    x = [v for v in x if math.isfinite(v)]
    return float(np.mean(x)) if x else math.nan


def errors_table(runs: pd.DataFrame) -> pd.DataFrame:
    from mirrorbench.bench.scoring import wilson_ci

    rows = []
    for c, g in runs.groupby("controller", sort=False):
        e = (100 * g["landing_error_m"]).tolist()
        n = len(g)
        lo, hi = boot_ci(e)
        s, om = int(g["success"].sum()), int(g["on_marker"].sum())
        rows.append({"controller": c, "n": n, "mean_error_cm": _mean(e), "ci_lo_cm": lo, "ci_hi_cm": hi,
                     "median_cm": float(np.nanmedian(e)) if n else math.nan, "max_cm": float(np.nanmax(e)) if n else math.nan,
                     "success": s, "success_rate": s / n if n else math.nan,
                     "success_ci_lo": wilson_ci(s, n)[0], "success_ci_hi": wilson_ci(s, n)[1],
                     "on_marker": om, "on_marker_rate": om / n if n else math.nan,
                     "on_marker_ci_lo": wilson_ci(om, n)[0], "on_marker_ci_hi": wilson_ci(om, n)[1],
                     "mean_duration_s": _mean(g["duration_s"]), "duration_ci_lo_s": boot_ci(g["duration_s"])[0],
                     "duration_ci_hi_s": boot_ci(g["duration_s"])[1],
                     "failsafes": int((g["n_failsafes"] > 0).sum())})
    return pd.DataFrame(rows)


def table2(runs: pd.DataFrame) -> pd.DataFrame:
    """The paper's Table 2 layout per controller: one row per run, then the Average row."""
    out = []
    for c, g in runs.groupby("controller", sort=False):
        for k, (_, r) in enumerate(g.sort_values("index").iterrows(), 1):
            out.append({"controller": c, "run": str(k), "seed": int(r["seed"]),
                        **{s: r[s] for s in STEPS}, "duration_s": r["duration_s"],
                        "landing_error_cm": 100 * r["landing_error_m"], "end_reason": r["end_reason"]})
        out.append({"controller": c, "run": "Average", "seed": -1, **{s: _mean(g[s]) for s in STEPS},
                    "duration_s": _mean(g["duration_s"]), "landing_error_cm": _mean(100 * g["landing_error_m"]),
                    "end_reason": ""})
    p = {s: float(np.mean(v)) for s, v in PAPER_TABLE2.items()}
    out.append({"controller": "paper (Table 2)", "run": "Average", "seed": -1, **{s: p[s] for s in STEPS},
                "duration_s": p["duration_s"], "landing_error_cm": PAPER_MEAN_ERROR_CM, "end_reason": ""})
    return pd.DataFrame(out)


def table2_compare(runs: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for c, g in runs.groupby("controller", sort=False):
        for s in (*STEPS, "duration_s"):
            lo, hi = boot_ci(g[s])
            rows.append({"controller": c, "step": s, "paper_mean_s": float(np.mean(PAPER_TABLE2[s])),
                         "paper_max_s": float(np.max(PAPER_TABLE2[s])), "sim_mean_s": _mean(g[s]), "sim_ci_lo_s": lo,
                         "sim_ci_hi_s": hi, "sim_max_s": float(np.nanmax(g[s])) if len(g) else math.nan})
    return pd.DataFrame(rows)


def paired(runs: pd.DataFrame, base: str, other: str) -> dict | None:
    a = runs[runs["controller"] == base].set_index("index")
    b = runs[runs["controller"] == other].set_index("index")
    idx = sorted(set(a.index) & set(b.index))
    if not idx:
        return None
    dt = (b.loc[idx, "duration_s"] - a.loc[idx, "duration_s"]).to_numpy(float)
    de = 100 * (b.loc[idx, "landing_error_m"] - a.loc[idx, "landing_error_m"]).to_numpy(float)
    ok = np.isfinite(dt)
    ratio = _mean(b.loc[idx, "duration_s"]) / _mean(a.loc[idx, "duration_s"])
    lo, hi = boot_ci(dt[ok])
    elo, ehi = boot_ci(de[np.isfinite(de)])
    rb = _ratio_ci(a.loc[idx, "duration_s"].to_numpy(float), b.loc[idx, "duration_s"].to_numpy(float))
    return {"base": base, "other": other, "n_pairs": len(idx), "mean_time_diff_s": _mean(dt), "time_diff_ci_lo_s": lo,
            "time_diff_ci_hi_s": hi, "time_ratio": ratio, "time_ratio_ci_lo": rb[0], "time_ratio_ci_hi": rb[1],
            "mean_error_diff_cm": _mean(de), "error_diff_ci_lo_cm": elo, "error_diff_ci_hi_cm": ehi}


def _ratio_ci(a, b, n: int = N_BOOT, seed: int = 1):
    ok = np.isfinite(a) & np.isfinite(b)
    a, b = a[ok], b[ok]
    if len(a) < 2:
        return (math.nan, math.nan)
    rng = np.random.default_rng(seed)
    k = rng.integers(0, len(a), (n, len(a)))
    r = b[k].mean(axis=1) / a[k].mean(axis=1)
    return (float(np.percentile(r, 2.5)), float(np.percentile(r, 97.5)))


# ----------------------------------------------------------------------------- plots
def plot_errors(runs: pd.DataFrame, path: Path, side_m: float, inner_m: float) -> Path:
    """Figure 13 style: touchdown points in the marker frame (cm), the outer and inner squares, each
    controller's mean-error circle and the paper's 6.125 cm circle."""
    from mirrorbench.bench.plots import _plt, _save

    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 6.4))
    s, i = 100 * side_m / 2, 100 * inner_m / 2
    ax.add_patch(plt.Rectangle((-s, -s), 2 * s, 2 * s, fill=False, color="k", lw=1.2, label=f"marker {100 * side_m:.0f} cm"))
    ax.add_patch(plt.Rectangle((-i, -i), 2 * i, 2 * i, fill=False, color="k", lw=0.8, ls="--",
                               label=f"inner marker {100 * inner_m:.1f} cm"))
    th = np.linspace(0, 2 * np.pi, 200)
    ax.plot(PAPER_MEAN_ERROR_CM * np.cos(th), PAPER_MEAN_ERROR_CM * np.sin(th), ":", color="grey",
            label=f"paper's mean error {PAPER_MEAN_ERROR_CM} cm")
    lim = s * 1.3
    for c, g in runs.groupby("controller", sort=False):
        col = COLOURS.get(c, None)
        x, y = 100 * g["err_x_m"], 100 * g["err_y_m"]
        m = _mean(100 * g["landing_error_m"])
        ax.plot(x, y, "o", color=col, ms=6, alpha=0.85, label=f"{c} (n = {len(g)}, mean {m:.1f} cm)")
        if math.isfinite(m):
            ax.plot(m * np.cos(th), m * np.sin(th), "-", color=col, lw=0.8, alpha=0.7)
        fin = np.isfinite(x) & np.isfinite(y)
        if fin.any():
            lim = max(lim, float(np.max(np.abs(np.r_[x[fin], y[fin]]))) * 1.1)
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.set_xlabel("touchdown, marker x (right, cm)")
    ax.set_ylabel("touchdown, marker y (toward the printed top = away from the start, cm)")
    ax.grid(alpha=0.3)
    ax.set_title("Landing positions (Figure 13 style)")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2, fontsize="small", frameon=False)
    return _save(fig, path)


def plot_steps(runs: pd.DataFrame, path: Path) -> Path:
    from mirrorbench.bench.plots import _plt, _save

    plt = _plt()
    cols = (*STEPS, "duration_s")
    fig, axes = plt.subplots(1, len(cols), figsize=(13, 4))
    ctrls = list(dict.fromkeys(runs["controller"]))
    for ax, s in zip(axes, cols):
        data = [runs.loc[runs["controller"] == c, s].dropna().to_numpy() for c in ctrls]
        bp = ax.boxplot(data, patch_artist=True, widths=0.6, medianprops={"color": "k"})
        for patch, c in zip(bp["boxes"], ctrls):
            patch.set_facecolor(COLOURS.get(c, "lightgrey"))
            patch.set_alpha(0.6)
        ax.axhline(float(np.mean(PAPER_TABLE2[s])), color="k", ls="--", lw=1, label="paper mean")
        ax.set_xticks(range(1, len(ctrls) + 1), ctrls, rotation=20)
        ax.set_title(STEP_NAMES[s].split(" (")[0], fontsize="small")
        ax.set_ylabel("s")
        ax.grid(alpha=0.3, axis="y")
    axes[0].legend(fontsize="small")
    fig.suptitle("Time per step (simulation, box per controller) vs the paper's Table 2 means (dashed)", fontsize="medium")
    return _save(fig, path)


def plot_sensitivity(sens: pd.DataFrame, path: Path) -> Path | None:
    from mirrorbench.bench.plots import _plt, _save

    if sens.empty:
        return None
    params = list(dict.fromkeys(sens["parameter"]))
    plt = _plt()
    fig, axes = plt.subplots(2, len(params), figsize=(max(6.5, 4.2 * len(params)), 6.5), squeeze=False)
    for j, p in enumerate(params):
        sub = sens[sens["parameter"] == p].copy()
        sub["x"] = pd.to_numeric(sub["value"], errors="coerce")
        for c, g in sub.groupby("controller", sort=False):
            g = g.sort_values("x")
            for row, (m, lo, hi, lab) in enumerate((("mean_duration_s", "duration_ci_lo_s", "duration_ci_hi_s",
                                                     "mean landing time (s)"),
                                                    ("mean_error_cm", "error_ci_lo_cm", "error_ci_hi_cm",
                                                     "mean landing error (cm)"))):
                ax = axes[row][j]
                ax.errorbar(g["x"], g[m], yerr=[(g[m] - g[lo]).clip(lower=0), (g[hi] - g[m]).clip(lower=0)],
                            marker="o", capsize=3, color=COLOURS.get(c), label=c)
                b = g[g["is_baseline"]]
                ax.plot(b["x"], b[m], "s", mfc="none", color="k", ms=9)
                ax.set_ylabel(lab)
                ax.grid(alpha=0.3)
        axes[1][j].set_xlabel(p)
        axes[0][j].set_title(p + " (square: baseline)", fontsize="small")
    axes[0][0].legend(fontsize="small")
    fig.suptitle("Sensitivity, one parameter at a time (bars: bootstrap 95 % CI)", fontsize="small")
    return _save(fig, path)


# ----------------------------------------------------------------------------- README
def _fmt(x, nd=1, unit=""):
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.{nd}f}{unit}"


def _where(value: float, lo: float, hi: float) -> str:
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return "cannot be placed (no interval)"
    if value < lo:
        return "lies below the interval"
    if value > hi:
        return "lies above the interval"
    return "lies inside the interval"


def write_landing_report(out: Path, exp, runs: pd.DataFrame, replay_rows: pd.DataFrame, run_info: dict) -> Path:
    """Write every table, plot, the README and the validated parameter files; returns README.md."""
    from mirrorbench.config.scene import load_scene

    out = Path(out)
    main = runs[runs["group"] == "main"]
    scene = load_scene(exp.groups[0].scene_path)
    err = errors_table(main)
    t2 = table2(main)
    t2c = table2_compare(main)
    _atomic_df(err, out / "errors.csv", "csv")
    _atomic_df(t2, out / "table2.csv", "csv")
    _atomic_df(t2c, out / "table2_compare.csv", "csv")
    pairs = []
    base = "paper" if "paper" in exp.controllers else exp.controllers[0]
    for c in exp.controllers:
        if c != base:
            p = paired(main, base, c)
            if p:
                pairs.append(p)
    _atomic_df(pd.DataFrame(pairs), out / "paired.csv", "csv")
    sens = _sensitivity_table(runs, exp)
    _atomic_df(sens, out / "sensitivity.csv", "csv")
    outdoor = errors_table(runs[runs["group"] == "outdoor"])
    _atomic_df(outdoor, out / "outdoor.csv", "csv")
    from mirrorbench.flight.compare import write_compare

    compare_lines = write_compare(out, exp, runs)  # compare_errors.csv, compare_table2.csv, compare_paired.csv
    if not replay_rows.empty:
        _atomic_df(replay_rows, out / "replay.csv", "csv")
    episodes, fs_counts = failsafe_tables(out, exp, runs)
    _atomic_df(episodes, out / "failsafe_episodes.csv", "csv")
    _atomic_df(fs_counts, out / "failsafes.csv", "csv")
    plots = {}
    if len(main):
        plots["fig13"] = plot_errors(main, out / "fig13_landing_errors.png", scene.marker.side_m,
                                     marker_model(scene).inner_side_m)
        plots["steps"] = plot_steps(main, out / "step_times.png")
        for c, g in main.groupby("controller", sort=False):
            g = g[np.isfinite(g["duration_s"])]
            if len(g):
                med = g.iloc[int(np.argsort(g["duration_s"].to_numpy())[len(g) // 2])]
                fdir = out / "flights" / med["landing_id"]
                src = fdir / "flight_xyz.png"
                if src.is_file():
                    shutil.copyfile(src, out / f"fig12_{c}.png")
                    plots[f"fig12_{c}"] = out / f"fig12_{c}.png"
                elif (fdir / "flight.parquet").is_file():  # the per-flight plot is not kept: redraw it
                    from mirrorbench.flight.log import flight_title, plot_flight

                    summ = json.loads((fdir / "summary.json").read_text())
                    plot_flight(pd.read_parquet(fdir / "flight.parquet"), out / f"fig12_{c}.png",
                                title=flight_title(summ["controller"], summ["seed"], summ))
                    plots[f"fig12_{c}"] = out / f"fig12_{c}.png"
    sp = plot_sensitivity(sens, out / "sensitivity.png")
    if sp is not None:
        plots["sensitivity"] = sp
    validated = _write_validated(out, exp, scene, err, main, run_info.get("code_sha256"))
    readme = _readme(out, exp, runs, main, err, t2c, pairs, sens, outdoor, replay_rows, run_info, plots, validated, scene,
                     episodes, fs_counts, compare_lines)
    (out / "README.md").write_text(readme)
    return out / "README.md"


def failsafe_tables(out: Path, exp, runs: pd.DataFrame):
    """(every failsafe episode, counts per group x controller) from the flights' state logs
    (:func:`mirrorbench.flight.episodes.episode_tables`), with each group's hover thresholds."""
    from mirrorbench.flight.episodes import episode_tables
    from mirrorbench.flight.params import flight_params_from_dict

    thr = {}
    for g in exp.groups:
        st = flight_params_from_dict(g.params, exp.source).strategy
        thr[(g.name, g.variant)] = (st.video_freeze_hold_s, st.state_stale_hold_s)
    return episode_tables(runs, Path(out) / "flights", thr)


def _episode_cell(fs: pd.DataFrame, group: str, controller: str) -> str:
    r = fs[(fs["group"] == group) & (fs["controller"] == controller)]
    if r.empty:
        return "n/a"
    r = r.iloc[0]
    return f"{r['landings_with_episode']}/{r['landings']} ({r['episodes']} episodes)"


def _failsafe_lines(runs: pd.DataFrame, episodes: pd.DataFrame, fs: pd.DataFrame) -> list[str]:
    """The failsafe section: what an episode is, the counts table, each main-group episode, the rest
    summarised, the end reasons and the hover ticks -- all from the state logs."""
    from mirrorbench.flight.episodes import OFF_NOMINAL

    L = ["## Failsafes and end reasons\n",
         "Every stretch a landing spent outside the nominal sequence, counted from each flight's state log "
         "(`flights/<id>/summary.json`, `mirrorbench/flight/episodes.py`): an *episode* begins when the flight enters "
         + ", ".join(f"`{s}`" for s in OFF_NOMINAL) + " and ends when it is back in the nominal sequence "
         "(*recovered*) or on the ground. A landing whose episodes all recovered still ends `nominal` and counts as "
         "\"landed without failsafe\" above. `failsafe_episodes.csv` has every episode, `failsafes.csv` these "
         "counts.\n",
         "| group | controller | landings | landings with an episode | episodes | recovered | ended in a failsafe landing | "
         + " | ".join(f"`{s}` entries" for s in OFF_NOMINAL) + " | hover ticks (frozen video / stale state) |",
         "|---|---|---|---|---|---|---|" + "---|" * len(OFF_NOMINAL) + "---|"]
    for r in fs.itertuples(index=False):
        L.append(f"| {r.group} | {r.controller} | {r.landings} | {r.landings_with_episode} | {r.episodes} | "
                 f"{r.episodes_recovered} | {r.episodes_landed_by_failsafe} | "
                 + " | ".join(str(getattr(r, f"entries_{s}")) for s in OFF_NOMINAL) + f" | {r.hover_ticks} |")
    L.append("")
    for r in fs.itertuples(index=False):
        e = episodes[(episodes["group"] == r.group) & (episodes["controller"] == r.controller)]
        head = f"- **{r.group} / {r.controller}**: "
        if r.n_logs_missing:
            head += f"({r.n_logs_missing} of {r.landings} state logs missing, not counted) "
        if not len(e):
            L.append(head + f"none of {r.landings} landings left the nominal sequence.")
            continue
        text = (head + f"{r.landings_with_episode} of {r.landings} landings left the nominal sequence, "
                f"{r.episodes} episode{'s' if r.episodes != 1 else ''}: {r.episodes_recovered} recovered, "
                f"{r.episodes_landed_by_failsafe} ended in a failsafe landing")
        if r.group == "main" or len(e) <= 3:
            text += " -- " + "; ".join(f"`{x.landing_id}` at {x.t_start_s:.1f} s, {x.path}"
                                     for x in e.itertuples(index=False))
        else:
            by = e.groupby("path", sort=False).size()
            text += " (" + "; ".join(f"{n} x {p}" for p, n in by.items()) + ")"
        rec_nominal = e[e["recovered"]].drop_duplicates("landing_id")
        if len(rec_nominal) and (rec_nominal["end_reason"] == "nominal").all() and r.episodes_landed_by_failsafe == 0:
            text += "; every one of these landings ended `nominal`, so the results table counts them as landed without failsafe"
        L.append(text + ".")
    hov = int(fs["hover_ticks"].sum())
    L.append(f"- Failsafe hovers on a frozen video or a stale state (not a state change; from `flight.parquet`): "
             + (f"{hov} ticks in all." if hov else "none in any landing."))
    L.append("")
    L.append("End reasons:\n")
    reasons = runs.groupby(["group", "controller", "end_reason"]).size().reset_index(name="n")
    for _, r in reasons.iterrows():
        L.append(f"- {r['group']} / {r['controller']}: {r['n']} x `{r['end_reason']}`")
    L.append("")
    return L


def _sensitivity_table(runs: pd.DataFrame, exp) -> pd.DataFrame:
    """One row per (parameter, value, controller); the baseline landings appear once per swept
    parameter, at that parameter's baseline value (``is_baseline``)."""
    from mirrorbench.flight.params import FlightParams

    defaults = FlightParams().to_dict()
    swept = list(dict.fromkeys(g.variant.split("=", 1)[0] for g in exp.groups
                               if g.name == "sensitivity" and "=" in g.variant))
    base_vals = {k: _lookup(exp.groups[0].params, k, _lookup(defaults, k, math.nan)) for k in swept}
    sens = runs[runs["group"] == "sensitivity"]
    rows = []
    for (variant, c), g in sens.groupby(["variant", "controller"], sort=False):
        e = (100 * g["landing_error_m"]).tolist()
        lo, hi = boot_ci(e)
        dlo, dhi = boot_ci(g["duration_s"])
        stats = {"controller": c, "n": len(g), "success": int(g["success"].sum()), "mean_error_cm": _mean(e),
                 "error_ci_lo_cm": lo, "error_ci_hi_cm": hi, "mean_duration_s": _mean(g["duration_s"]),
                 "duration_ci_lo_s": dlo, "duration_ci_hi_s": dhi, "frames_source": g["frames_source"].iloc[0]}
        if variant == "baseline":
            for k, bv in base_vals.items():
                rows.append({"parameter": k, "value": bv, "is_baseline": True, **stats})
        else:
            k, v = variant.split("=", 1)
            try:
                v = float(v)
            except ValueError:
                pass
            rows.append({"parameter": k, "value": v, "is_baseline": False, **stats})
    df = pd.DataFrame(rows)
    if not df.empty:
        df = df.sort_values(["parameter", "controller", "value"], key=lambda col: col.astype(str) if col.name != "value"
                            else pd.to_numeric(col, errors="coerce")).reset_index(drop=True)
    return df


def _lookup(params: dict, key: str, default):
    node = params
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return default
        node = node[part]
    return node


def _write_validated(out: Path, exp, scene, err: pd.DataFrame, main: pd.DataFrame, code_hash: str | None) -> dict:
    """validated_params_<controller>.toml for each controller meeting the criteria; validated_params.toml
    = the fastest of them (removed when none passes, so a stale file never survives a failed run)."""
    from mirrorbench.flight.params import flight_params_from_dict, write_validated_params

    crit = exp.criteria
    metrics = {}
    passing = []
    for _, r in err.iterrows():
        ok = (r["success_rate"] >= crit.success_rate_min and r["on_marker_rate"] >= crit.on_marker_rate_min
              and r["mean_error_cm"] / 100.0 <= crit.mean_error_m_max and r["n"] > 0)
        metrics[r["controller"]] = {"n": int(r["n"]), "success_rate": float(r["success_rate"]),
                                    "success_ci": [float(r["success_ci_lo"]), float(r["success_ci_hi"])],
                                    "on_marker_rate": float(r["on_marker_rate"]),
                                    "mean_error_m": float(r["mean_error_cm"]) / 100.0,
                                    "mean_error_ci_m": [float(r["ci_lo_cm"]) / 100.0, float(r["ci_hi_cm"]) / 100.0],
                                    "max_error_m": float(r["max_cm"]) / 100.0,
                                    "mean_duration_s": float(r["mean_duration_s"]), "passed": bool(ok)}
        if ok:
            passing.append((float(r["mean_duration_s"]), r["controller"]))
    written = {}
    for old in list(out.glob("validated_params*.toml")):
        old.unlink()
    for _, c in sorted(passing):
        params = flight_params_from_dict({**exp.groups[0].params, "controller": {
            **exp.groups[0].params.get("controller", {}), "name": c}}, exp.source)
        import dataclasses

        params = dataclasses.replace(params, start=type(params.start)())  # the start is not a flight parameter
        p = write_validated_params(out / f"validated_params_{c}.toml", params, experiment_path=exp.source, scene=scene,
                                   criteria=dataclasses.asdict(crit), metrics=metrics, passed=True, report_dir=out,
                                   code_hash=code_hash)
        written[c] = p
    if passing:
        best = sorted(passing)[0][1]
        shutil.copyfile(written[best], out / "validated_params.toml")
        written["_best"] = best
    return {"written": written, "metrics": metrics}


def _readme(out, exp, runs, main, err, t2c, pairs, sens, outdoor, replay_rows, run_info, plots, validated, scene,
            episodes=None, fs_counts=None, compare_lines=None) -> str:
    from mirrorbench.flight.params import FlightParams, flight_params_from_dict

    P = flight_params_from_dict(exp.groups[0].params, exp.source)
    F, D = P.fidelity, P.dynamics
    g0 = exp.groups[0]
    L = []
    L.append(f"# Landing Monte Carlo: {exp.name}\n")
    if exp.description:
        L.append(exp.description + "\n")
    L.append("## Setup\n")
    rng = _ranges(g0.start)
    L.append(f"- Experiment `{exp.source}`; scene `{g0.scene_path}` (marker {100 * scene.marker.side_m:.0f} cm); "
             f"controllers {', '.join(exp.controllers)}; {g0.landings} landings per controller, paired (landing i has "
             f"the same start and seed for every controller); seed {exp.seed}.")
    L.append(f"- Starts (uniform): {rng} (the marker in the forward view, hovering, as the paper's pilot left it).")
    res = f"{round(960 * F.scale)}x{round(720 * F.scale)}"
    if F.frames == "render":
        L.append(f"- Camera in the loop: rendered frames (Mitsuba) at {res}, {F.spp} spp, {F.control_hz:g} control ticks/s, "
                 f"motion blur {'on (' + str(F.blur_subframes) + ' sub-frames)' if F.blur else 'off'}, sensor/ISP "
                 f"{'on' if F.sensor else 'off'}, link {F.video}, video latency {F.latency_s:g} s + U(0, {F.latency_jitter_s:g}) s.")
    else:
        L.append(f"- Camera in the loop: SYNTHETIC frames at {res} (the exact marker pasted into each view that sees it; "
                 f"no rendering, sensor or link), {F.control_hz:g} control ticks/s, video latency {F.latency_s:g} s + "
                 f"U(0, {F.latency_jitter_s:g}) s.")
    L.append(f"- Tello model: rc gain {D.rc_gain_xy_mps:g} m/s at rc 100 horizontally (inferred, see below), "
             f"{D.rc_gain_z_mps:g} m/s vertically (x{D.rc_gain_z_ratio:g}, tello_gazebo's ratio), velocity time constant "
             f"{D.tau_v_s:g} s, land {D.land_speed_mps:g} m/s, move error {100 * D.move_error_frac:g} % + "
             f"{100 * D.move_error_m:g} cm (1 sigma per axis); wind `{P.wind.preset or P.wind.kind}`.")
    L.append(f"- The rc gain is unpublished: `infer_rc_gain_xy()` gives {_inferred_rc_gain():.2f} m/s for Table 2's mean "
             f"Step 1 (16.42 s) under the authors' x law from capture distances 3.0-4.0 m "
             f"({_inferred_rc_gain((2.6, 3.0, 3.4, 3.8)):.2f} m/s from 2.6-3.8 m); the sensitivity rows sweep it.")
    wall = run_info["wall_total_s"]
    la0, la1 = run_info["load_average_start"], run_info["load_average_end"]
    L.append(f"- Machine: {run_info['machine']['platform']}, {run_info['machine']['cpus']} CPUs; load average "
             f"{la0[0]:.1f} at the start, {la1[0]:.1f} at the end; {run_info['landings_total']} landings "
             f"({run_info['landings_flown_now']} flown in this run), {wall / 60:.1f} min wall in this run"
             + (f", {run_info['wall_per_fresh_landing_s']:.0f} s per landing flown" if run_info['wall_per_fresh_landing_s'] else "")
             + ".")
    mw = main.groupby("controller", sort=False)["wall_s"].mean()
    L.append("- Wall time per landing (main group, as flown): " + ", ".join(f"{c} {w:.0f} s" for c, w in mw.items()) + ".\n")

    L.append(f"## Results (indoor, {'rendered' if F.frames == 'render' else 'synthetic'} frames)\n")
    if fs_counts is None:
        episodes, fs_counts = failsafe_tables(out, exp, runs)
    L.append("| controller | n | landed without failsafe (end of flight) | left the nominal sequence (hold, search, ...) | "
             "on the marker | mean error (cm) [95 % CI] | median / max (cm) | mean time (s) [95 % CI] |")
    L.append("|---|---|---|---|---|---|---|---|")
    for _, r in err.iterrows():
        L.append(f"| {r['controller']} | {r['n']} | {r['success']}/{r['n']} [{r['success_ci_lo']:.2f}, {r['success_ci_hi']:.2f}] | "
                 f"{_episode_cell(fs_counts, 'main', r['controller'])} | "
                 f"{r['on_marker']}/{r['n']} [{r['on_marker_ci_lo']:.2f}, {r['on_marker_ci_hi']:.2f}] | "
                 f"{_fmt(r['mean_error_cm'])} [{_fmt(r['ci_lo_cm'])}, {_fmt(r['ci_hi_cm'])}] | "
                 f"{_fmt(r['median_cm'])} / {_fmt(r['max_cm'])} | {_fmt(r['mean_duration_s'])} "
                 f"[{_fmt(r['duration_ci_lo_s'])}, {_fmt(r['duration_ci_hi_s'])}] |")
    L.append(f"| paper (Table 2, real Tello) | 10 | 10/10 | not reported | 10/10 | {PAPER_MEAN_ERROR_CM} | - | {PAPER_MEAN_TIME_S} |\n")
    left = [(r.controller, r.landings_with_episode, r.landings) for r in fs_counts.itertuples(index=False)
            if r.group == "main"]
    if any(k for _, k, _ in left):
        L.append("*Landed without failsafe* counts how a flight ended; "
                 + ", ".join(f"{k} of {n} `{c}` landings" for c, k, n in left)
                 + " left the nominal sequence on the way (states "
                 + ", ".join(f"`{x}`" for x in dict.fromkeys(t for st in episodes.loc[episodes["group"] == "main", "states"]
                                                              for t in st.split(">")))
                 + "; triggered by " + ", ".join(f"`{x}`" for x in sorted(set(episodes.loc[episodes["group"] == "main",
                                                                                           "trigger"])))
                 + "; see *Failsafes* below).\n")
    L.append("Table 2 layout (mean seconds per step, bootstrap 95 % CI; `table2.csv` has every run):\n")
    L.append("| step | paper mean (max) | " + " | ".join(exp.controllers) + " |")
    L.append("|---|---|" + "---|" * len(exp.controllers))
    for s in (*STEPS, "duration_s"):
        cells = []
        for c in exp.controllers:
            r = t2c[(t2c["controller"] == c) & (t2c["step"] == s)]
            cells.append("n/a" if r.empty else f"{_fmt(r['sim_mean_s'].iloc[0], 2)} [{_fmt(r['sim_ci_lo_s'].iloc[0], 2)}, "
                                               f"{_fmt(r['sim_ci_hi_s'].iloc[0], 2)}]")
        L.append(f"| {STEP_NAMES[s]} | {np.mean(PAPER_TABLE2[s]):.2f} ({np.max(PAPER_TABLE2[s]):.2f}) | " + " | ".join(cells) + " |")
    L.append("")
    for name in ("fig13", "steps"):
        if name in plots:
            L.append(f"![{name}]({plots[name].name})\n")
    L.append("## Comparison with the paper\n")
    for _, r in err.iterrows():
        c = r["controller"]
        L.append(f"- **{c}**: the paper's mean time {PAPER_MEAN_TIME_S} s {_where(PAPER_MEAN_TIME_S, r['duration_ci_lo_s'], r['duration_ci_hi_s'])} "
                 f"of the simulated mean ({_fmt(r['mean_duration_s'])} s, [{_fmt(r['duration_ci_lo_s'])}, {_fmt(r['duration_ci_hi_s'])}]); "
                 f"its mean error {PAPER_MEAN_ERROR_CM} cm {_where(PAPER_MEAN_ERROR_CM, r['ci_lo_cm'], r['ci_hi_cm'])} "
                 f"({_fmt(r['mean_error_cm'])} cm, [{_fmt(r['ci_lo_cm'])}, {_fmt(r['ci_hi_cm'])}]).")
        sub = t2c[t2c["controller"] == c].set_index("step")
        diffs = [(s, sub.loc[s, "sim_mean_s"] - sub.loc[s, "paper_mean_s"]) for s in STEPS if s in sub.index]
        big = max(diffs, key=lambda x: abs(x[1]) if math.isfinite(x[1]) else -1) if diffs else None
        if big and math.isfinite(big[1]):
            L.append(f"  The largest step difference is {STEP_NAMES[big[0]]}: {big[1]:+.1f} s against the paper.")
    cap = main.groupby("controller", sort=False)["capture_distance_m"].mean()
    if len(cap):
        L.append(f"- Capture: the simulated starts are {g0.start['distance_m'][0]:g}-{g0.start['distance_m'][1]:g} m "
                 f"ahead (the first forward-view estimate was on average {np.nanmean(cap):.2f} m away); the reduced "
                 f"{res} camera does not detect the 25 cm marker reliably much farther (see the replay below), while the "
                 "paper's pilot captured it wherever its 960x720 stream first did. Step 1 is only comparable at the same "
                 "capture distance.")
    fb = main.groupby("controller", sort=False)["final_blind"].agg(["sum", "count"])
    fb_txt = "; ".join(f"{c}: {int(r['sum'])} of {int(r['count'])}" for c, r in fb.iterrows())
    L.append("- What could explain the remaining gaps: the inferred rc gain (sensitivity below); the paper counted its "
             "settle in frames of an unknown loop rate (here 230 frames = 7.67 s at 30 fps); the modelled move and "
             "landing errors (assumptions, swept); a simulated VPS and no real air; the rig's geometry: the top view of "
             "this 30 deg mirror rig is small (the whole marker fits in it, centred, only above "
             f"{_min_fit(scene):.2f} m), so a descent that lets the marker drift off-centre loses it and ends on its last "
             f"estimate (the strategy's final blind approach, below {_blind_alt(scene):.2f} m): {fb_txt} landings.")
    L.append("")
    if pairs:
        L.append("## Our controller against the paper's (paired landings)\n")
        for p in pairs:
            shorter = 1 - p["time_ratio"]
            goal_t = p["time_ratio"] <= 0.6
            e_no_worse = p["mean_error_diff_cm"] <= 0
            L.append(f"- **{p['other']} vs {p['base']}** ({p['n_pairs']} pairs): mean landing time ratio "
                     f"{_fmt(p['time_ratio'], 2)} [{_fmt(p['time_ratio_ci_lo'], 2)}, {_fmt(p['time_ratio_ci_hi'], 2)}], i.e. "
                     f"{100 * shorter:.0f} % shorter (difference {_fmt(p['mean_time_diff_s'])} s "
                     f"[{_fmt(p['time_diff_ci_lo_s'])}, {_fmt(p['time_diff_ci_hi_s'])}]); mean error difference "
                     f"{_fmt(p['mean_error_diff_cm'])} cm [{_fmt(p['error_diff_ci_lo_cm'])}, {_fmt(p['error_diff_ci_hi_cm'])}].")
            L.append(f"- Target (>= 40 % shorter mean time, mean error no worse): time {'met' if goal_t else 'NOT met'}, "
                     f"error {'met' if e_no_worse else 'NOT met'} (point estimates; the intervals above show the "
                     "uncertainty of n pairs).")
        L.append("")
    for c in exp.controllers:
        if f"fig12_{c}" in plots:
            L.append(f"Median-time landing of `{c}` (Figure 12 style: estimate dots, truth line, phases shaded):\n")
            L.append(f"![fig12 {c}]({plots[f'fig12_{c}'].name})\n")
    L += compare_lines or []  # the [compare] group (mirrorbench/flight/compare.py)
    L.append("## Fidelity of the reduced camera (replay at full resolution)\n")
    if replay_rows.empty:
        L.append("No flight was replayed (`[replay] flights = 0`).\n")
    else:
        rp = exp.replay
        L.append(f"The first {len(replay_rows)} main flight(s), every {rp.every}th processed frame (at most {rp.max_frames}), "
                 f"re-rendered at {round(960 * rp.scale)}x{round(720 * rp.scale)} / {rp.spp} spp from the logged true capture "
                 "poses and run through the same perception:\n")
        L.append("| flight | frames | full camera detects (forward / top) | flight camera also detected (forward / top) | "
                 "median \\|error flight - error full\\| (forward / top, cm) |")
        L.append("|---|---|---|---|---|")
        for _, r in replay_rows.iterrows():
            L.append(f"| {r['landing_id']} | {r['frames']} | {r['n_full_forward']} / {r['n_full_mirror']} | "
                     f"{_pct(r['agreement_forward'])} / {_pct(r['agreement_mirror'])} | "
                     f"{_fmt(r['median_abs_delta_forward_cm'])} / {_fmt(r['median_abs_delta_mirror_cm'])} |")
        am = replay_rows["agreement_mirror"].dropna()
        L.append("")
        if len(am):
            L.append(f"- Top view: the flight camera found {100 * am.mean():.0f} % of what the full camera found "
                     f"(acceptance 95 %: {'met' if am.mean() >= 0.95 else 'NOT met'}).")
        af = replay_rows["agreement_forward"].dropna()
        if len(af):
            nf = int(replay_rows["n_full_forward"].sum())
            side = _start_side_px(scene, g0.start, F.scale)
            L.append(f"- Forward view: {100 * af.mean():.0f} % of the {nf} replayed frames the full camera detected. "
                     f"At {res} the marker at the starts spans {side[0]:.0f}-{side[1]:.0f} px (mean edge, ground truth) "
                     f"at {F.spp} spp: the flight acquires it from a few detections and its forward estimates are coarse "
                     "(the top view corrects them).")
        L.append("")
    if not sens.empty:
        L.append("## Sensitivity\n")
        L.append(f"One parameter at a time, {sens['frames_source'].iloc[0]} frames "
                 "(synthetic frames isolate the dynamics and the controllers from the perception), "
                 f"{int(sens['n'].max())} landings per value and controller (`sensitivity.csv`):\n")
        L.append("| parameter = value | controller | n | landed w/o failsafe | mean error (cm) [CI] | mean time (s) [CI] |")
        L.append("|---|---|---|---|---|---|")
        for _, r in sens.iterrows():
            lab = f"{r['parameter']} = {r['value']}" + (" (baseline)" if r["is_baseline"] else "")
            L.append(f"| {lab} | {r['controller']} | {r['n']} | {r['success']}/{r['n']} | {_fmt(r['mean_error_cm'])} "
                     f"[{_fmt(r['error_ci_lo_cm'])}, {_fmt(r['error_ci_hi_cm'])}] | {_fmt(r['mean_duration_s'])} "
                     f"[{_fmt(r['duration_ci_lo_s'])}, {_fmt(r['duration_ci_hi_s'])}] |")
        L.append("")
        if "sensitivity" in plots:
            L.append(f"![sensitivity]({plots['sensitivity'].name})\n")
    if not outdoor.empty:
        og = [g for g in exp.groups if g.name == "outdoor"][0]
        op = flight_params_from_dict(og.params, exp.source)
        L.append("## Outdoor with wind\n")
        L.append(f"Scene `{og.scene_path}`, {og.frames} frames, wind `{op.wind.preset or op.wind.kind}`, starts "
                 + _ranges(og.start) + " (`outdoor.csv`):\n")
        L.append("| controller | n | landed w/o failsafe | on the marker | mean error (cm) [CI] | mean time (s) [CI] |")
        L.append("|---|---|---|---|---|---|")
        for _, r in outdoor.iterrows():
            L.append(f"| {r['controller']} | {r['n']} | {r['success']}/{r['n']} | {r['on_marker']}/{r['n']} | "
                     f"{_fmt(r['mean_error_cm'])} [{_fmt(r['ci_lo_cm'])}, {_fmt(r['ci_hi_cm'])}] | "
                     f"{_fmt(r['mean_duration_s'])} [{_fmt(r['duration_ci_lo_s'])}, {_fmt(r['duration_ci_hi_s'])}] |")
        L.append("")
    if fs_counts is None:
        episodes, fs_counts = failsafe_tables(out, exp, runs)
    L += _failsafe_lines(runs, episodes, fs_counts)
    L.append("## Validated parameters\n")
    crit = exp.criteria
    L.append(f"Criteria (main group): landed without failsafe >= {crit.success_rate_min:g}, on the marker >= "
             f"{crit.on_marker_rate_min:g}, mean error <= {100 * crit.mean_error_m_max:g} cm.\n")
    for c, m in validated["metrics"].items():
        L.append(f"- {c}: {'PASSED' if m['passed'] else 'not passed'} (success {m['success_rate']:.2f}, on marker "
                 f"{m['on_marker_rate']:.2f}, mean error {100 * m['mean_error_m']:.1f} cm)"
                 + (f" -> `validated_params_{c}.toml`" if c in validated["written"] else ""))
    if "_best" in validated["written"]:
        L.append(f"\n`validated_params.toml` = `{validated['written']['_best']}` (the fastest passing controller); "
                 "`fly --tello --params` refuses it if edited or if the flight code changed since.")
        from mirrorbench.flight.params import code_sha256

        if run_info.get("code_sha256") and run_info["code_sha256"] != code_sha256():
            L.append("\n**Stale**: the flight code changed after these landings were flown, so the gate refuses "
                     "these files; rerun `mirrorbench landing` to validate the current code.")
    else:
        L.append("\nNo controller passed: no `validated_params.toml` was written.")
    L.append("")
    L.append("## Files\n")
    L.append("`runs.csv` / `runs.parquet` (one row per landing), `table2.csv`, `table2_compare.csv`, `errors.csv`, "
             "`paired.csv`, `sensitivity.csv`, `outdoor.csv`, " + ("`compare_errors.csv`, `compare_table2.csv`, `compare_paired.csv`, "
                                                                   if compare_lines else "")
             + "`replay.csv`, `run.json`, `flights/<id>/` (each landing's "
             "`flight.parquet`, `summary.json`, `flight_xyz.png`). Rerunning the same command reuses every landing already "
             "flown and rewrites this report.")
    return "\n".join(L) + "\n"


def _start_side_px(scene, start: dict, scale: float) -> tuple[float, float]:
    """Mean edge length (px) of the outer marker in the forward view at the nearest / farthest start."""
    from mirrorbench.dataset.groundtruth import frame_ground_truth

    out = []
    for d in start["distance_m"][::-1]:
        s = scene.with_overrides({"rig.distance_m": d, "rig.height_m": start["height_m"][0], "camera.scale": scale})
        rec = [r for r in frame_ground_truth(s, s.T_world_body()) if r["marker"] == "outer" and r["view"] == "forward"]
        out.append(float(rec[0]["side_px"]))
    return (min(out), max(out))


def _ranges(start: dict) -> str:
    return ", ".join(f"{k} {v[0]:g}" if v[1] == v[0] else f"{k} [{v[0]:g}, {v[1]:g}]" for k, v in sorted(start.items()))


def _blind_alt(scene) -> float:
    from mirrorbench.flight.controllers import final_height_m

    return final_height_m(scene, scene.marker.side_m / 2)


def _pct(x) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{100 * x:.0f} %"


def _min_fit(scene) -> float:
    from mirrorbench.flight.controllers import final_height_m

    return final_height_m(scene, 0.0)
