"""The landing experiment's ``[compare]`` group and its report section.

The group flies its own list of controllers (``controllers``; the other groups fly the
experiment's) on the main group's paired starts and seeds (landing ``i`` starts where main landing
``i`` does), with the group's frame source and parameter overrides. The shipped experiment uses
it for the paper controller's presets -- ``paper`` (our first reading of the authors' code),
``paper_authors`` (their code exactly: :mod:`.paper_rules`), ``paper_text`` -- and for ``cascade``
with its horizontal rc capped at the paper controller's (``controller.cascade.rc_max_xy``), so
that the two controllers are also compared at equal speed caps. The report section gives Table 2
per controller with n and bootstrap intervals, the rates with Wilson intervals, the largest
horizontal rc each controller actually sent (from the flight logs: the caps are measured, not
assumed) and the paired equal-caps comparison; the uncapped cascade of the sensitivity baseline
(same starts, seeds and frames when the frame sources agree) is the reference for how much of the
cascade's advantage its speed cap accounts for.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pandas as pd

GROUP = "compare"
_KEYS = {"frames", "landings", "controllers", "params"}
APPROACH = ("approach_forward", "blind_transit", "approach_top")


def compare_group(data: dict, main, main_params: dict, src: str):
    """The ``[compare]`` table of an experiment (``data``) -> a montecarlo ``Group``, or None."""
    from mirrorbench.config.schema import apply_overrides
    from mirrorbench.errors import ConfigError
    from mirrorbench.flight.controllers import CONTROLLERS
    from mirrorbench.flight.montecarlo import Group, _check_params, _merge

    cmp = data.get(GROUP, {})
    if not cmp:
        return None
    if not isinstance(cmp, dict):
        raise ConfigError(src, GROUP, cmp, "a table")
    for k in cmp:
        if k not in _KEYS:
            raise ConfigError(src, f"{GROUP}.{k}", cmp[k], "one of " + ", ".join(sorted(_KEYS)))
    frames = cmp.get("frames", "synthetic")
    if frames not in ("render", "synthetic"):
        raise ConfigError(src, f"{GROUP}.frames", frames, "render or synthetic")
    landings = cmp.get("landings", 4)
    if not isinstance(landings, int) or isinstance(landings, bool) or landings < 0:
        raise ConfigError(src, f"{GROUP}.landings", landings, "an integer >= 0")
    ctrls = cmp.get("controllers", ["paper", "paper_authors", "paper_text"])
    if not isinstance(ctrls, list) or not ctrls or any(c not in CONTROLLERS for c in ctrls) or len(set(ctrls)) < len(ctrls):
        raise ConfigError(src, f"{GROUP}.controllers", ctrls, "a non-empty list of distinct " + ", ".join(CONTROLLERS))
    extra = cmp.get("params", {})
    if not isinstance(extra, dict):
        raise ConfigError(src, f"{GROUP}.params", extra, "a table of flight parameters")
    par = _check_params(_merge(main_params, extra), src, f"{GROUP}.params.")
    par = apply_overrides(par, {"fidelity.frames": frames})
    return Group(GROUP, "indoor", main.scene_path, landings, main.start, par, frames, controllers=list(ctrls))


# ----------------------------------------------------------------------------- tables
def overrides(params: dict, table: str) -> dict:
    """The fields of ``[controller.<table>]`` that ``params`` sets to other than the default."""
    from mirrorbench.flight.params import FlightParams, flight_params_from_dict

    got = dataclasses.asdict(getattr(flight_params_from_dict(params, "compare").controller, table))
    ref = dataclasses.asdict(getattr(FlightParams().controller, table))
    return {k: v for k, v in got.items() if v != ref[k]}


def label(controller: str, params: dict) -> str:
    """``controller`` with the group's overrides of its table, e.g. ``cascade (rc_max_xy = 20)``."""
    ov = overrides(params, "paper" if controller.startswith("paper") else "cascade")
    return controller + (" (" + ", ".join(f"{k} = {v}" for k, v in ov.items()) + ")" if ov else "")


def rc_sent(flights: Path, landing_id: str) -> dict:
    """The largest |rc| sent on each horizontal channel and the mean nonzero |forward rc| while
    approaching, from ``flights/<id>/flight.parquet`` (NaN when the log is missing)."""
    f = Path(flights) / landing_id / "flight.parquet"
    if not f.is_file():
        return {"max_rc_lr": math.nan, "max_rc_fb": math.nan, "mean_approach_rc_fb": math.nan}
    df = pd.read_parquet(f, columns=["phase", "rc_lr", "rc_fb"])
    fb = df.loc[df["phase"].isin(APPROACH) & (df["rc_fb"] != 0), "rc_fb"].abs()
    return {"max_rc_lr": float(df["rc_lr"].abs().max()), "max_rc_fb": float(df["rc_fb"].abs().max()),
            "mean_approach_rc_fb": float(fb.mean()) if len(fb) else math.nan}


def compare_tables(out: Path, exp, runs: pd.DataFrame) -> dict | None:
    """The section's tables (None when the experiment has no compare group or it flew nothing)."""
    from mirrorbench.flight.report import boot_ci, errors_table, paired, table2, table2_compare

    groups = [g for g in exp.groups if g.name == GROUP]
    sub = runs[runs["group"] == GROUP]
    if not groups or sub.empty:
        return None
    g = groups[0]
    rc = pd.DataFrame([{"landing_id": i, **rc_sent(Path(out) / "flights", i)} for i in sub["landing_id"]])
    sub = sub.merge(rc, on="landing_id", how="left")
    err = errors_table(sub)
    per = sub.groupby("controller", sort=False).agg(max_rc_lr=("max_rc_lr", "max"), max_rc_fb=("max_rc_fb", "max"),
                                                     mean_approach_rc_fb=("mean_approach_rc_fb", "mean"))
    err = err.merge(per, left_on="controller", right_index=True, how="left")
    err.insert(1, "label", [label(c, g.params) for c in err["controller"]])
    pairs = []
    ctrls = list(dict.fromkeys(sub["controller"]))
    base = "paper" if "paper" in ctrls else ctrls[0]
    for c in ctrls:
        if c != base:
            p = paired(sub, base, c)
            if p:
                pairs.append(p)
    # the uncapped reference: the sensitivity baseline, if flown with the same frames
    ref = runs[(runs["group"] == "sensitivity") & (runs["variant"] == "baseline") & (runs["frames_source"] == g.frames)]
    uncapped = None
    if "cascade" in ctrls and len(ref[ref["controller"] == "cascade"]):
        a = ref[ref["controller"] == "cascade"].assign(controller="cascade_uncapped")
        b = sub[sub["controller"] == "cascade"]
        p = paired(pd.concat([a, b], ignore_index=True), "cascade_uncapped", "cascade")
        d = ref.loc[ref["controller"] == "cascade", "duration_s"]
        uncapped = {"n": len(d), "mean_s": float(np.nanmean(d)) if len(d) else math.nan, "ci": boot_ci(d),
                    "paired": p}
    return {"group": g, "runs": sub, "errors": err, "table2": table2(sub), "table2_compare": table2_compare(sub),
            "paired": pd.DataFrame(pairs), "uncapped": uncapped}


def write_compare(out: Path, exp, runs: pd.DataFrame) -> list[str]:
    """Write ``compare_errors.csv``, ``compare_table2.csv``, ``compare_paired.csv``; returns the README
    section's lines (empty without a compare group)."""
    from mirrorbench.flight.montecarlo import _atomic_df

    T = compare_tables(out, exp, runs)
    if T is None:
        return []
    _atomic_df(T["errors"], Path(out) / "compare_errors.csv", "csv")
    _atomic_df(T["table2"], Path(out) / "compare_table2.csv", "csv")
    _atomic_df(T["paired"], Path(out) / "compare_paired.csv", "csv")
    return readme_lines(exp, T)


# ----------------------------------------------------------------------------- README
def readme_lines(exp, T: dict) -> list[str]:
    from mirrorbench.flight.montecarlo import PAPER_TABLE2, STEP_NAMES, STEPS
    from mirrorbench.flight.params import flight_params_from_dict
    from mirrorbench.flight.report import _fmt

    g, err, t2c = T["group"], T["errors"], T["table2_compare"]
    P = flight_params_from_dict(g.params, exp.source)
    hz, Pp = P.fidelity.control_hz, P.controller.paper
    ctrls = list(err["controller"])
    lab = dict(zip(err["controller"], err["label"]))
    ns = sorted(set(int(n) for n in err["n"]))
    L = ["## The paper controller's presets, and the controllers at equal speed caps\n"]
    authors = make_authors_note(P, hz) if "paper_authors" in ctrls else ""
    L.append(f"Group `[{GROUP}]`: " + ", ".join(f"`{lab[c]}`" for c in ctrls) + f"; {g.frames} frames, "
             f"{hz:g} control ticks/s; the main group's paired starts (landing i has the same start and seed as main "
             f"landing i and every other controller's landing i); n = {'/'.join(map(str, ns))} per controller "
             f"(`compare_errors.csv`, `compare_table2.csv` with every run, `compare_paired.csv`). `paper_authors` is the "
             "authors' code exactly (`mirrorbench/flight/paper_rules.py`: the lateral rc is 15 only when u >= 350 and "
             f"int(0.5 u) otherwise; the hover counts {Pp.settle_frames} loop iterations with both commands 0, "
             "cumulatively; the final move from the last estimate, truncated); `paper_text` the paper's text; `paper` "
             f"our first reading (lateral cap +/-{Pp.y_cap} for any u; {Pp.settle_s:.2f} s of consecutive zero commands)."
             f"{authors} The largest rc sent includes single ticks (the paper's forward law gives 30 where u >= 350, "
             "e.g. on the first tick's derivative kick); the mean forward rc while approaching (ticks with a non-zero "
             "forward rc) is the sustained speed.\n")
    L.append("| controller | n | landed w/o failsafe [95 % CI] | on the marker [95 % CI] | mean error (cm) [CI] | "
             "mean time (s) [CI] | largest rc sent, lateral / forward | mean forward rc while approaching |")
    L.append("|---|---|---|---|---|---|---|---|")
    for _, r in err.iterrows():
        L.append(f"| {r['label']} | {r['n']} | {r['success']}/{r['n']} [{r['success_ci_lo']:.2f}, {r['success_ci_hi']:.2f}] | "
                 f"{r['on_marker']}/{r['n']} [{r['on_marker_ci_lo']:.2f}, {r['on_marker_ci_hi']:.2f}] | "
                 f"{_fmt(r['mean_error_cm'])} [{_fmt(r['ci_lo_cm'])}, {_fmt(r['ci_hi_cm'])}] | "
                 f"{_fmt(r['mean_duration_s'])} [{_fmt(r['duration_ci_lo_s'])}, {_fmt(r['duration_ci_hi_s'])}] | "
                 f"{_fmt(r['max_rc_lr'], 0)} / {_fmt(r['max_rc_fb'], 0)} | {_fmt(r['mean_approach_rc_fb'], 1)} |")
    L.append("")
    L.append("Table 2 layout, this group (mean seconds per step [bootstrap 95 % CI], n landings):\n")
    L.append("| step | paper mean (max) | " + " | ".join(lab[c] for c in ctrls) + " |")
    L.append("|---|---|" + "---|" * len(ctrls))
    for s in (*STEPS, "duration_s"):
        cells = []
        for c in ctrls:
            r = t2c[(t2c["controller"] == c) & (t2c["step"] == s)]
            n = int(T["runs"].loc[T["runs"]["controller"] == c, s].notna().sum())
            cells.append("n/a" if r.empty else f"{_fmt(r['sim_mean_s'].iloc[0], 2)} [{_fmt(r['sim_ci_lo_s'].iloc[0], 2)}, "
                                               f"{_fmt(r['sim_ci_hi_s'].iloc[0], 2)}] (n {n})")
        L.append(f"| {STEP_NAMES[s]} | {np.mean(PAPER_TABLE2[s]):.2f} ({np.max(PAPER_TABLE2[s]):.2f}) | "
                 + " | ".join(cells) + " |")
    L.append("")
    for _, p in T["paired"].iterrows():
        L.append(f"- **{lab.get(p['other'], p['other'])} vs {lab.get(p['base'], p['base'])}** ({p['n_pairs']} pairs): "
                 f"mean landing time ratio {_fmt(p['time_ratio'], 2)} [{_fmt(p['time_ratio_ci_lo'], 2)}, "
                 f"{_fmt(p['time_ratio_ci_hi'], 2)}] (difference {_fmt(p['mean_time_diff_s'])} s "
                 f"[{_fmt(p['time_diff_ci_lo_s'])}, {_fmt(p['time_diff_ci_hi_s'])}]); mean error difference "
                 f"{_fmt(p['mean_error_diff_cm'])} cm [{_fmt(p['error_diff_ci_lo_cm'])}, {_fmt(p['error_diff_ci_hi_cm'])}].")
    u = T["uncapped"]
    if u is not None:
        lo, hi = u["ci"]
        txt = (f"- Uncapped `cascade` at the same starts, seeds and frames (the sensitivity baseline, n = {u['n']}): "
               f"mean time {_fmt(u['mean_s'])} s [{_fmt(lo)}, {_fmt(hi)}]")
        p = u["paired"]
        if p:
            txt += (f"; the cap makes it {_fmt(p['time_ratio'], 2)}x as long [{_fmt(p['time_ratio_ci_lo'], 2)}, "
                    f"{_fmt(p['time_ratio_ci_hi'], 2)}] ({p['n_pairs']} pairs)")
        share = _cap_share(T, u)
        if share is not None:
            txt += (f". Of the time `cascade` gains on `paper` uncapped, {100 * share:.0f} % is gone at equal caps "
                    "(point estimate from the mean times)")
        L.append(txt + ".")
    L.append("")
    return L


def make_authors_note(P, hz: float) -> str:
    n = P.controller.paper.settle_frames
    return (f" At {hz:g} ticks/s the authors' {n} iterations take {n / hz:.1f} s (their loop's rate in flight is not "
            f"published; {n / 30:.2f} s at 30 Hz), which Step 2 of `paper_authors` carries.")


def _cap_share(T: dict, u: dict) -> float | None:
    """(capped cascade - uncapped cascade) / (paper - uncapped cascade), mean times."""
    runs = T["runs"]
    paper = runs.loc[runs["controller"] == "paper", "duration_s"]
    capped = runs.loc[runs["controller"] == "cascade", "duration_s"]
    if not len(paper) or not len(capped) or not math.isfinite(u["mean_s"]):
        return None
    gap = float(np.nanmean(paper)) - u["mean_s"]
    if not math.isfinite(gap) or gap <= 0:
        return None
    return (float(np.nanmean(capped)) - u["mean_s"]) / gap
