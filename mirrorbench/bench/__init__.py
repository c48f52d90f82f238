"""Benchmark stage: experiments (TOML) -> rendered or cached datasets -> detectors and solvers
scored against the exact ground truth -> reports (Parquet, CSV, plots, README).
"""

from __future__ import annotations

import importlib

#: The public API: {name: module that defines it}. Imported on first use (PEP 562), so
#: ``import mirrorbench.bench`` stays cheap and no import cycle can form through this file.
_API = {'Experiment': 'mirrorbench.bench.experiment',
 'load_experiment': 'mirrorbench.bench.experiment',
 'run_experiment': 'mirrorbench.bench.runner',
 'write_report': 'mirrorbench.bench.report'}

__all__ = sorted(_API)


def __getattr__(name):
    if name in _API:
        return getattr(importlib.import_module(_API[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + __all__)
