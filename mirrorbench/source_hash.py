"""One hash of the package's own source files, for the provenance keys that must change with the
code they cover (the dataset cache's rendering-code hash, the landing gate's flight-code hash)."""

from __future__ import annotations

import hashlib
from pathlib import Path

PACKAGE_ROOT = Path(__file__).resolve().parent


def hash_sources(names) -> str:
    """SHA-256 (hex) over the sources ``names`` (package-relative folders -- every ``*.py`` below,
    sorted -- or files), each as its relative path then its bytes, in the order given."""
    h = hashlib.sha256()
    for name in names:
        p = PACKAGE_ROOT / name
        files = sorted(p.rglob("*.py")) if p.is_dir() else [p]
        for f in files:
            if f.is_file():
                h.update(str(f.relative_to(PACKAGE_ROOT)).encode())
                h.update(f.read_bytes())
    return h.hexdigest()
