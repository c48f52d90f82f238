"""Which source made a dataset: the hash of the rendering and ground-truth code.

A dataset's images and ground truth depend on these packages/files of ``mirrorbench`` only
(evaluation code is not in the hash: detection and scoring always rerun), so the hash keys the
benchmark's dataset cache and is recorded in every report's ``run.json``.
"""

from __future__ import annotations

from mirrorbench.source_hash import hash_sources

#: Source that determines a dataset's images and ground truth (relative to the package root).
DATASET_CODE = ("render", "dataset", "optics", "markers", "config", "sensor", "transforms.py",
                "colour.py", "atomic_io.py")


def dataset_code_hash() -> str:
    """SHA-256 (16 hex digits) of the rendering / ground-truth source files, so a code change
    invalidates cached datasets."""
    return hash_sources(DATASET_CODE)[:16]
