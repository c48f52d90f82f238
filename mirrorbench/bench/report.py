"""Reports from the result tables alone (``frames.parquet``, ``poses.parquet``, ``run.json``).

``write_report(dir)`` never renders: it re-aggregates the tables, writes the CSVs, plots and a
``README.md``, dispatching on the experiment's ``report`` kind to the module of the same name in
:mod:`mirrorbench.bench.reports` (``detection``, ``table1``, ``pose_accuracy``, ``range``,
``coverage``, ``spp_convergence``, ``realism``). Units: the tables keep SI (``distance_m``), the
CSVs/plots print cm and degrees and say so in the column names.

Layout of the report layer: :mod:`~mirrorbench.bench.paper` (the paper's numbers),
:mod:`~mirrorbench.bench.results` (loading), :mod:`~mirrorbench.bench.analysis` (pure analysis
functions), :mod:`~mirrorbench.bench.markdown` (formatting helpers), :mod:`~mirrorbench.bench.plots`.
"""

from __future__ import annotations

import importlib
from pathlib import Path

from mirrorbench.bench.results import load_results, point_summary
from mirrorbench.errors import InputError

#: Report kind -> module in mirrorbench.bench.reports (each has ``write(...) -> README text``).
KINDS = ("detection", "table1", "pose_accuracy", "range", "coverage", "spp_convergence", "realism", "stream_effects")

#: Folders of a later stage (``run.json`` "kind" -> ``rebuild(out_dir) -> README path``), registered
#: by that stage (the landing Monte Carlo: :mod:`mirrorbench.flight.commands`), so that
#: ``mirrorbench report DIR`` rebuilds every report folder without bench importing that stage.
REBUILDERS: dict = {}


def write_report(out_dir) -> Path:
    """Regenerate every report file in ``out_dir`` from its tables; returns the README path.
    A calibration study's folder (``run.json`` with ``"study": "calibration"``) is rebuilt by
    :func:`mirrorbench.calib.report.write_readme` from its CSVs."""
    out = Path(out_dir)
    kind = _run_info(out).get("kind")
    if kind in REBUILDERS:
        return REBUILDERS[kind](out)
    if _run_info(out).get("study") == "calibration":
        from mirrorbench.calib.report import write_readme

        return write_readme(out)
    info, frames, poses, dets = load_results(out_dir)
    kind = info["experiment"].get("report", "detection")
    if kind not in KINDS:
        raise InputError(f"{out / 'run.json'}: unknown report kind {kind!r} (one of {', '.join(KINDS)})")
    pts = point_summary(info, frames)
    pts.to_csv(out / "points.csv", index=False, float_format="%.6g")
    writer = importlib.import_module(f"mirrorbench.bench.reports.{kind}").write
    text = writer(info, frames, poses, dets, pts, out)
    (out / "README.md").write_text(text)
    return out / "README.md"


def _run_info(out: Path) -> dict:
    """``out/run.json`` as a dict ({} when missing or unreadable: load_results then says why)."""
    import json

    try:
        info = json.loads((out / "run.json").read_text())
    except (OSError, ValueError):
        return {}
    return info if isinstance(info, dict) else {}
