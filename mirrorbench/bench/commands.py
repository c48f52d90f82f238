"""``mirrorbench run EXPERIMENT.toml`` and ``mirrorbench report DIR``."""

from __future__ import annotations

import sys
import time
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser("run", help="run an experiment (render or reuse cached datasets, score, report)",
                              description="Render (or reuse a cached dataset for) every sweep point of "
                                          "EXPERIMENT.toml, run the detectors and solvers, score them against "
                                          "ground truth and write the report.")
    p.add_argument("experiment", help="experiment config, e.g. experiments/table1.toml")
    p.add_argument("--quick", action="store_true", help="the experiment's [quick] settings (fewer frames/points, lower spp)")
    p.add_argument("--out", default=None, help="output directory (default reports/<experiment name>/, "
                                               "reports/<experiment name>_clean/ with --clean)")
    p.add_argument("--clean", action="store_true",
                   help="the clean render: sensor/ISP noise and exposure, the H.264/JPEG link and motion blur "
                        "all off (sensor.enabled=false, sensor.blur.enabled=false, video.codec=none), whatever "
                        "the experiment enables; the lens and the scene stay as configured")
    p.add_argument("--cache", default="cache", help="dataset cache directory (default ./cache)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--reuse-stale", action="store_true",
                   help="reuse cached datasets of the same config even if the rendering/ground-truth source "
                        "changed since (recorded in run.json)")
    from mirrorbench.dataset.commands import add_cluster_flags

    add_cluster_flags(p)
    p.set_defaults(func=_run)

    r = subparsers.add_parser("report", help="regenerate an experiment's report from its Parquet results",
                              description="Regenerate README.md, CSVs and plots in DIR from frames.parquet, "
                                          "poses.parquet and run.json alone (no rendering).")
    r.add_argument("dir", help="results directory written by `mirrorbench run`")
    r.set_defaults(func=_report)


def _run(args) -> int:
    from mirrorbench.bench.experiment import load_experiment
    from mirrorbench.bench.report import write_report
    from mirrorbench.bench.runner import run_experiment

    exp = load_experiment(args.experiment)
    out = Path(args.out) if args.out else Path("reports") / (exp.name + ("_clean" if args.clean else ""))
    t0 = time.perf_counter()
    run_experiment(exp, out, quick=args.quick, cache_dir=args.cache, progress=not args.no_progress,
                   reuse_stale=args.reuse_stale, clean=args.clean, workers=args.workers,
                   scheduler=args.scheduler)
    if exp.report == "spp_convergence":   # measurements the report shows but must not render itself
        from mirrorbench.bench.reports.spp_convergence import measure_noise_budget

        measure_noise_budget(exp, out, quick=args.quick, clean=args.clean)
    readme = write_report(out)
    cluster = ""
    if args.workers > 1 or args.scheduler:
        import json

        c = json.loads((out / "run.json").read_text()).get("cluster")
        cluster = (f" ({c['workers']} worker(s): {c['rendered']} frames rendered, {c['resumed']} resumed, "
                   f"{c['retried']} retried, {c['tasks']} tasks)" if c else " (every dataset was cached)")
    print(f"mirrorbench run: {exp.name} done in {time.perf_counter() - t0:.0f} s{cluster} -> {readme}",
          file=sys.stderr)
    return 0


def _report(args) -> int:
    from mirrorbench.bench.report import write_report

    readme = write_report(args.dir)
    print(f"mirrorbench report: wrote {readme}", file=sys.stderr)
    return 0
