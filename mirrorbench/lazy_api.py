"""A subpackage's flat public API, imported on first use (PEP 562).

``import mirrorbench.bench`` then stays cheap, and no import cycle can form through a package's
``__init__``: each name is imported from its defining module only when it is first read.
"""

from __future__ import annotations

import importlib


def lazy_api(package: str, api: dict):
    """``(__all__, __getattr__, __dir__)`` for ``package`` exporting ``api`` = {name: module}."""
    names = sorted(api)

    def __getattr__(name):
        if name in api:
            return getattr(importlib.import_module(api[name]), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__():
        return sorted(set(names) | set(vars(importlib.import_module(package))))

    return names, __getattr__, __dir__
