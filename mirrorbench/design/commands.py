"""``mirrorbench design DESIGN.toml [--trials N] [--render-top K] [--workers N] [--out DIR]``.

The design file is validated whole before anything runs; the outputs are written into a staging
folder next to ``--out`` and moved into place only when everything is done (a failure leaves the
previous report as it was). The run writes its result tables (``*.parquet``) and ``run.json``
first, then every derived file from them alone (:func:`mirrorbench.design.report.rebuild`, which
``mirrorbench report DIR`` runs too: kind ``design``).
"""

from __future__ import annotations

import math
import os
import shlex
import shutil
import sys
import time
import uuid
from pathlib import Path


def register(subparsers) -> None:
    from mirrorbench.bench.report import REBUILDERS

    REBUILDERS["design"] = _rebuild_design  # `mirrorbench report reports/design`
    p = subparsers.add_parser(
        "design", help="search mirror, camera pitch, height and marker designs for blind spot, range, pose error",
        description="Multi-objective design search (optuna NSGA-II, seeded) over the design file's variables, "
                    "scored by the optics model and the calibrated stream's detection limits; the top Pareto "
                    "designs and the paper's rig are re-scored by rendering. Writes trials.csv, pareto.csv, "
                    "plots, design sheets and a README.")
    p.add_argument("design", help="design file, e.g. experiments/design.toml")
    p.add_argument("--trials", type=int, default=None, help="designs to search (default: the file's search.trials)")
    p.add_argument("--render-top", type=int, default=None, metavar="K",
                   help="Pareto designs to re-score by rendering (default: the file's rendered.top; 0: none)")
    p.add_argument("--workers", type=int, default=1, help="processes for the optics level and the renders (default 1)")
    p.add_argument("--out", default="reports/design", help="output directory (default reports/design)")
    p.add_argument("--seed", type=int, default=None, help="search seed (default: the file's search.seed)")
    p.add_argument("--cache", default="cache", help="render cache directory (default ./cache)")
    p.add_argument("--sheets", type=int, default=3, metavar="N",
                   help="design sheets besides the paper rig's: the rendered designs, else N front designs (default 3)")
    p.add_argument("--no-frames", action="store_true", help="sheets without rendered frames")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_design)


def _design(args) -> int:
    from mirrorbench.design.space import load_design_space
    from mirrorbench.errors import InputError

    space = load_design_space(args.design)            # every field checked before anything runs
    for name in ("trials", "render_top", "seed"):
        v = getattr(args, name)
        if v is not None and v < (1 if name == "trials" else 0):
            raise InputError(f"--{name.replace('_', '-')} must be >= {1 if name == 'trials' else 0}, got {v}")
    if args.workers < 1:
        raise InputError(f"--workers must be >= 1, got {args.workers}")
    out = Path(args.out)
    stage = out.parent / f".{out.name}.tmp-{uuid.uuid4().hex[:12]}"
    stage.mkdir(parents=True)
    try:
        run_design(space, stage, trials=args.trials, render_top=args.render_top, workers=args.workers,
                   seed=args.seed, cache=args.cache, sheets=args.sheets, frames=not args.no_frames,
                   progress=not args.no_progress, command="mirrorbench design " + " ".join(shlex.quote(a) for a in sys.argv[2:])
                   if len(sys.argv) > 2 and sys.argv[1] == "design" else f"mirrorbench design {args.design}")
        _publish(stage, out)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    print(f"wrote {out}/ (trials.csv, pareto.csv, README.md)")
    return 0


#: What this command writes: a previous run's outputs that this run did not make are removed.
OUTPUT_NAMES = ("run.json", "trials.parquet", "rendered_curves.parquet", "sheet_curves.parquet", "sheet_frames.parquet",
                "trials.csv", "pareto.csv", "README.md", "pareto.png", "fast_vs_rendered.csv",
                "fast_vs_rendered.png", "rendered_curves.csv", "rendered")


def _rebuild_design(out) -> Path:
    from mirrorbench.design.report import rebuild

    return rebuild(out)


def _publish(stage: Path, out: Path) -> None:
    """Move every output from the staging folder into ``out`` (files replaced atomically, folders
    swapped); a previous run's outputs this run did not make go, anything else in ``out`` stays."""
    out.mkdir(parents=True, exist_ok=True)
    made = {p.name for p in stage.iterdir()}
    for old in [*(out / n for n in OUTPUT_NAMES), *out.glob("sheet_*.png")]:
        if old.name not in made and old.exists():
            shutil.rmtree(old) if old.is_dir() else old.unlink()
    for p in sorted(stage.iterdir()):
        dst = out / p.name
        if p.is_dir() and dst.exists():
            shutil.rmtree(dst)
        os.replace(p, dst)


def run_design(space, out: Path, trials=None, render_top=None, workers=1, seed=None, cache="cache", sheets=3,
               frames=True, progress=True, command="mirrorbench design") -> dict:
    """Search, re-score, write every output into ``out``; returns the tables and timings."""
    import json

    import pandas as pd

    from mirrorbench.atomic_io import atomic_write_text
    from mirrorbench.dataset.provenance import dataset_code_hash
    from mirrorbench.design import report
    from mirrorbench.design.fast import approach_rate_curves, make_context
    from mirrorbench.design.rendered import renderable, rendered_level, sheet_frames
    from mirrorbench.design.search import pareto_mask, rank_for_rendering, run_search

    f = space.file
    trials = f.search.trials if trials is None else trials
    render_top = f.rendered.top if render_top is None else render_top
    seed = f.search.seed if seed is None else seed

    def tick(done, total):
        if progress:
            print(f"\rdesign: optics level {done}/{total} trials", end="", file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    rows = run_search(space, trials, workers=workers, seed=seed, progress=tick)
    if progress:
        print(file=sys.stderr)
    t_fast = time.perf_counter() - t0
    mask = pareto_mask(rows)
    for r, m in zip(rows, mask):
        r["on_front"] = bool(m)
        r["level"] = "optics"
        r["design_id"] = "paper_rig" if r["is_paper_rig"] else f"t{r['trial']:04d}"
    chosen = rank_for_rendering(rows, mask, render_top, renderable)
    ctx = make_context(space)
    t_ren, n_cached, n_made = 0.0, 0, 0
    rendered_rows, curves = [], None
    if render_top > 0:
        designs = {"paper_rig": space.paper, **{rows[i]["design_id"]: {k: rows[i][k] for k in space.variables} for i in chosen}}
        t1 = time.perf_counter()
        res = rendered_level(space, designs, out / "rendered", cache_dir=cache, workers=workers, progress=progress)
        t_ren = time.perf_counter() - t1
        curves = res["curves"]
        n_cached, n_made = res["datasets_cached"], res["datasets_made"]
        by_id = {r["design_id"]: r for r in rows}
        for did, rec in res["rows"].items():
            src = by_id[did]
            rendered_rows.append({**{k: src[k] for k in ("trial", "design_id", "is_paper_rig", "feasible", "on_front",
                                                         *space.variables, "inner_marker_m")},
                                  "level": "rendered", **rec})
        for i in chosen:
            rows[i]["rendered_id"] = rows[i]["design_id"]
    trials_df = report.ordered(pd.DataFrame(rows + rendered_rows))

    t2 = time.perf_counter()
    sheet_ids = ["paper_rig"] + ([rows[i]["design_id"] for i in chosen] if chosen else
                                 [rows[i]["design_id"] for i in rank_for_rendering(rows, mask, sheets, lambda r: True)])
    by_id = {r["design_id"]: r for r in rows}
    sheet_curves, sheet_images = [], {}
    for did in sheet_ids:
        r = by_id[did]
        design = {k: r[k] for k in space.variables}
        sheet_curves.append(approach_rate_curves(ctx, design).assign(design_id=did))
        sheet_images[did] = (sheet_frames(space, design, _sheet_distances(r))
                             if frames and design["dictionary"] == "nested" else [])
    t_sheets = time.perf_counter() - t2

    # the result tables, then every derived output from them alone (what `mirrorbench report` runs)
    report.write_parquet(trials_df, out / report.TRIALS_TABLE)
    if curves is not None:
        report.write_parquet(curves, out / report.CURVES_TABLE)
    sc = pd.concat(sheet_curves, ignore_index=True)
    report.write_parquet(sc[["design_id", *[c for c in sc.columns if c != "design_id"]]], out / report.SHEET_CURVES_TABLE)
    report.write_parquet(report.frames_table(sheet_images), out / report.SHEET_FRAMES_TABLE, **report.FRAMES_COMPRESSION)
    timings = {"fast_s": t_fast, "rendered_s": t_ren, "sheets_s": t_sheets,
               "datasets_cached": n_cached, "datasets_made": n_made,
               "sheet_frames": sum(len(v) for v in sheet_images.values())}
    info = {"kind": "design", "design_file": str(space.source), "command": command, "seed": int(seed),
            "trials": int(trials), "render_top": int(render_top), "workers": int(workers), "frames": bool(frames),
            "sheets": sheet_ids, "cache": str(cache), "timings": timings,
            "facts": report.readme_facts(space, ctx),
            "dataset_code_hash": dataset_code_hash()[:8], "reuse_stale": False,
            "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    atomic_write_text(out / "run.json", json.dumps(info, indent=2) + "\n")
    report.rebuild(out)
    pairs = report.fast_vs_rendered(trials_df) if rendered_rows else None
    return {"trials": trials_df, "pairs": pairs, "curves": curves, "timings": timings}


def _sheet_distances(r) -> list[float]:
    """Three marker distances: the top view's centre, the middle of the gap, inside the forward view."""
    top = 0.5 * (r["top_near_m"] + r["top_far_m"]) if math.isfinite(r["top_near_m"]) else 0.5
    fn = r["forward_near_m"] if math.isfinite(r["forward_near_m"]) else top + 2.0
    gap = 0.5 * (r["top_far_m"] + fn) if math.isfinite(r["top_far_m"]) else 0.5 * (top + fn)
    fwd = fn + 0.5 * max(0.5, (r["range_50_m"] or fn) - fn)
    return [round(top, 2), round(gap, 2), round(fwd, 2)]
