"""The multi-objective search: optuna's NSGA-II sampler, seeded, and the Pareto front.

Objectives (optics level, :mod:`.fast`): minimise ``blind_spot_m``, maximise ``range_50_m``,
minimise ``pose_error_cm`` (a design that detects no marker at some touchdown height scores
:data:`NO_POSE_PENALTY_CM`), minimise ``no_marker_frac``. Constraints (optuna's
``constraints_func``, feasible when every value is <= 0): mass, the mirror's share of the
frame, a top view.

Determinism: trials are asked in batches of the population size, evaluated (in this process or
by ``workers`` processes), and told back in the order they were asked, so the same seed and
number of trials give the same designs whatever the number of workers.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from mirrorbench.design.fast import evaluate_design, make_context
from mirrorbench.design.space import CONTINUOUS, VARIABLES

NO_POSE_PENALTY_CM = 100.0
#: (column, +1 minimise / -1 maximise)
OBJECTIVES = (("blind_spot_m", 1), ("range_50_m", -1), ("pose_error_cm", 1), ("no_marker_frac", 1))
_CTX = None


def objective_values(row: dict) -> list[float]:
    out = []
    for col, sign in OBJECTIVES:
        v = row.get(col, math.nan)
        if col == "pose_error_cm" and not math.isfinite(v):
            v = NO_POSE_PENALTY_CM
        out.append(float(v) if math.isfinite(v) else (1e9 if sign > 0 else -1e9))
    return out


def constraint_values(row: dict, constraints) -> list[float]:
    return [row["mass_g"] - constraints.max_mass_g,
            row["mirror_frame_share"] - constraints.max_mirror_frame_share,
            (0.0 if row["has_top_view"] else 1.0) if constraints.require_top_view else 0.0]


def is_feasible(row: dict, constraints) -> bool:
    return all(v <= 0 for v in constraint_values(row, constraints))


def _suggest(trial, space) -> dict:
    d = {}
    for name in VARIABLES:
        var = space.variables[name]
        if var.choices:
            d[name] = var.choices[0] if var.fixed else trial.suggest_categorical(name, list(var.choices))
        else:
            d[name] = var.lo if var.fixed else trial.suggest_float(name, var.lo, var.hi)
    return d


def _init_worker(space):
    global _CTX
    _CTX = make_context(space)


def _eval_in_worker(design):
    return evaluate_design(_CTX, design)


def evaluate_rows(space, designs: list[dict], workers: int = 1, ctx=None) -> list[dict]:
    """Optics-level rows of ``designs`` (in order), in this process or ``workers`` processes."""
    if workers <= 1 or len(designs) <= 1:
        ctx = ctx or make_context(space)
        return [evaluate_design(ctx, d) for d in designs]
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                             initializer=_init_worker, initargs=(space,)) as ex:
        return list(ex.map(_eval_in_worker, designs))


def run_search(space, trials: int, workers: int = 1, seed: int | None = None, progress=None) -> list[dict]:
    """The paper's rig (trial 0) and ``trials`` NSGA-II designs (1..trials): one dict each with
    the design variables and the optics-level columns, ``trial``, ``is_paper_rig``, ``feasible``."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    s = space.file.search
    seed = s.seed if seed is None else seed
    cons = space.file.constraints
    ctx = make_context(space)
    paper_row = {**space.paper, **evaluate_design(ctx, space.paper)}
    rows = [{"trial": 0, "is_paper_rig": True, **paper_row}]
    searched = [n for n in VARIABLES if not space.variables[n].fixed]
    if not searched:  # nothing to search: every trial would be the same design
        trials = 0

    def constraints_func(ft):
        return ft.user_attrs["constraints"]

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # optuna's ExperimentalWarning for constraints_func
        sampler = optuna.samplers.NSGAIISampler(population_size=s.population, seed=seed,
                                                constraints_func=constraints_func)
    study = optuna.create_study(directions=["minimize" if sg > 0 else "maximize" for _c, sg in OBJECTIVES],
                                sampler=sampler)
    done = 0
    while done < trials:
        batch = min(s.population, trials - done)
        asked = [study.ask() for _ in range(batch)]
        designs = [_suggest(t, space) for t in asked]
        results = evaluate_rows(space, designs, workers, ctx)
        for t, d, r in zip(asked, designs, results):
            row = {**d, **r}
            t.set_user_attr("constraints", constraint_values(row, cons))
            vals = objective_values(row)
            study.tell(t, vals)
            rows.append({"trial": t.number + 1, "is_paper_rig": False, **row})
        done += batch
        if progress:
            progress(done, trials)
    for r in rows:
        r["feasible"] = is_feasible(r, cons)
    return rows


def pareto_mask(rows: list[dict]) -> np.ndarray:
    """Non-dominated rows among the feasible ones (objectives as :data:`OBJECTIVES`; a design
    with no pose at a touchdown height counts with the penalty)."""
    F = np.array([[v * sg for v, (_c, sg) in zip(objective_values(r), OBJECTIVES)] for r in rows]) if rows else np.zeros((0, 4))
    feas = np.array([bool(r.get("feasible", True)) for r in rows])
    mask = np.zeros(len(rows), bool)
    for i in range(len(rows)):
        if not feas[i]:
            continue
        others = F[feas]
        dominated = np.any(np.all(others <= F[i], axis=1) & np.any(others < F[i], axis=1))
        mask[i] = not dominated
    return mask


def rank_for_rendering(rows: list[dict], mask: np.ndarray, k: int, renderable) -> list[int]:
    """Indices of ``k`` front designs to render: renderable ones (the nested marker), spread over
    the front by a greedy max-min distance in the normalised objective space, starting from the
    one with the smallest blind spot among those whose range is at least the paper rig's."""
    idx = [i for i in np.flatnonzero(mask) if renderable(rows[i]) and not rows[i]["is_paper_rig"]]
    if not idx or k <= 0:
        return []
    F = np.array([[v * sg for v, (_c, sg) in zip(objective_values(rows[i]), OBJECTIVES)] for i in idx])
    span = np.ptp(F, axis=0)
    Z = (F - F.min(0)) / np.where(span > 0, span, 1.0)
    paper = next((r for r in rows if r["is_paper_rig"]), None)
    good = [j for j, i in enumerate(idx) if paper is None or rows[i]["range_50_m"] >= paper["range_50_m"]]
    first = min(good or range(len(idx)), key=lambda j: (rows[idx[j]]["blind_spot_m"], rows[idx[j]]["trial"]))
    chosen = [first]
    while len(chosen) < min(k, len(idx)):
        dist = np.min(np.linalg.norm(Z[:, None, :] - Z[None, chosen, :], axis=2), axis=1)
        dist[chosen] = -1
        chosen.append(int(np.argmax(dist)))
    return [idx[j] for j in chosen]


__all__ = ["run_search", "pareto_mask", "rank_for_rendering", "evaluate_rows", "OBJECTIVES", "CONTINUOUS"]
