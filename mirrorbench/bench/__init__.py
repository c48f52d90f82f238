"""Benchmark stage: experiments (TOML) -> rendered or cached datasets -> detectors and solvers
scored against the exact ground truth -> reports (Parquet, CSV, plots, README).
"""

from __future__ import annotations

from mirrorbench.lazy_api import lazy_api

#: The public API: {name: module that defines it}, imported on first use.
_API = {'Experiment': 'mirrorbench.bench.experiment',
 'load_experiment': 'mirrorbench.bench.experiment',
 'run_experiment': 'mirrorbench.bench.runner',
 'write_report': 'mirrorbench.bench.report'}

__all__, __getattr__, __dir__ = lazy_api(__name__, _API)
