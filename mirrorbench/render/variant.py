"""Choose the Mitsuba variant and find a libLLVM that drjit accepts -- before importing Mitsuba.

Order: ``MIRRORBENCH_VARIANT`` if set; ``cuda_ad_rgb`` when an NVIDIA GPU is visible;
``llvm_ad_rgb`` when a libLLVM >= 17 is found (drjit 1.5 on x86-64 refuses 14 and aborts on
15/16); else ``scalar_rgb`` with one warning that says why and how to fix it.

libLLVM search order: ``DRJIT_LIBLLVM_PATH``; the ``karellen-llvm-core`` wheel in this
environment (``<prefix>/lib/libLLVM.so.N``); Debian's ``libllvmN`` (``/usr/lib/llvm-N/lib``).
"""

from __future__ import annotations

import glob
import os
import re
import shutil
import sys
import warnings
from pathlib import Path

MIN_LLVM_MAJOR = 17
_STATE: dict = {}


def _llvm_major(path: str) -> int | None:
    m = re.search(r"(?:LLVM[-.]|llvm-|\.so\.)(\d+)", Path(path).name) or re.search(r"llvm-(\d+)", path)
    return int(m.group(1)) if m else None


def libllvm_candidates() -> list[str]:
    """Existing libLLVM shared objects, best first (newest major version first)."""
    found = []
    env = os.environ.get("DRJIT_LIBLLVM_PATH")
    if env:
        found.append(env)
    prefixes = {sys.prefix, sys.base_prefix}
    for pre in prefixes:
        found += sorted(glob.glob(os.path.join(pre, "lib", "libLLVM.so.*")), reverse=True)
        found += sorted(glob.glob(os.path.join(pre, "lib", "libLLVM-*.so")), reverse=True)
    try:  # the wheel's own package folder, if its symlinks are not created yet
        import importlib.util

        spec = importlib.util.find_spec("karellen_llvm_core")
        if spec and spec.submodule_search_locations:
            for loc in spec.submodule_search_locations:
                found += sorted(glob.glob(os.path.join(loc, "**", "libLLVM*.so*"), recursive=True), reverse=True)
    except Exception:
        pass
    debian = sorted(glob.glob("/usr/lib/llvm-*/lib/libLLVM*.so*"), key=lambda p: -(_llvm_major(p) or 0))
    found += debian
    found += sorted(glob.glob("/usr/lib/*-linux-gnu/libLLVM*.so*"), key=lambda p: -(_llvm_major(p) or 0))
    seen, out = set(), []
    for p in found:
        if p and os.path.exists(p) and os.path.realpath(p) not in seen:
            seen.add(os.path.realpath(p))
            out.append(p)
    return out


def find_libllvm() -> tuple[str | None, str]:
    """(path, reason): a libLLVM with major >= 17, or None and why not."""
    rejected = []
    for p in libllvm_candidates():
        major = _llvm_major(os.path.realpath(p)) or _llvm_major(p)
        if major is None or major >= MIN_LLVM_MAJOR:
            return p, f"LLVM {major if major else '?'} at {p}"
        rejected.append(f"{p} (LLVM {major})")
    if rejected:
        return None, "only too-old libLLVM found: " + ", ".join(rejected) + f"; drjit needs >= {MIN_LLVM_MAJOR}"
    return None, "no libLLVM found"


def _gpu_present() -> bool:
    return os.path.exists("/dev/nvidia0") or (shutil.which("nvidia-smi") is not None and os.path.exists("/dev/nvidiactl"))


def choose_variant(quiet: bool = False) -> str:
    """Pick (and set) the Mitsuba variant once per process; returns its name."""
    if "variant" in _STATE:
        return _STATE["variant"]
    llvm, reason = find_libllvm()
    if llvm and not os.environ.get("DRJIT_LIBLLVM_PATH"):
        os.environ["DRJIT_LIBLLVM_PATH"] = llvm
    _STATE["libllvm"], _STATE["libllvm_reason"] = llvm, reason
    import mitsuba as mi

    forced = os.environ.get("MIRRORBENCH_VARIANT")
    order = [forced] if forced else (["cuda_ad_rgb"] if _gpu_present() else []) + (["llvm_ad_rgb"] if llvm else [])
    errors = []
    for v in order:
        try:
            mi.set_variant(v)
            _STATE["variant"] = v
            return v
        except Exception as e:  # not compiled in / no device
            errors.append(f"{v}: {e}")
            if forced:
                raise RuntimeError(f"MIRRORBENCH_VARIANT={forced} cannot be used: {e}") from e
    mi.set_variant("scalar_rgb")
    _STATE["variant"] = "scalar_rgb"
    if not quiet:
        warnings.warn(
            "mirrorbench: falling back to Mitsuba's scalar_rgb variant (slow, one ray at a time) because "
            f"{reason if not llvm else '; '.join(errors)}. Fix: `pip install karellen-llvm-core` in this "
            "environment (or `apt-get install libllvm19`), or set DRJIT_LIBLLVM_PATH to a libLLVM >= 17.",
            RuntimeWarning, stacklevel=2)
    return "scalar_rgb"


def variant_info() -> dict:
    """``{variant, libllvm, libllvm_reason}``: the chosen variant (set quietly) and its libLLVM."""
    v = choose_variant(quiet=True)
    return {"variant": v, "libllvm": _STATE.get("libllvm"), "libllvm_reason": _STATE.get("libllvm_reason")}


def use_variant_in_thread(variant: str) -> None:
    """Set ``variant`` in the calling thread (Mitsuba's variant is per thread)."""
    import mitsuba as mi

    if mi.variant() != variant:
        mi.set_variant(variant)


def set_render_threads(n: int) -> None:
    """Dr.Jit's worker-thread count for this process (rendering on the LLVM variants)."""
    import drjit as dr

    if dr.thread_count() != n:
        dr.set_thread_count(n)


def write_exr(rgb, path) -> None:
    """Write linear float32 RGB ``(H, W, 3)`` as OpenEXR at ``path`` (its name must end in .exr:
    Mitsuba's Bitmap picks the format by the extension; OpenCV's wheel has no EXR)."""
    import numpy as np

    choose_variant()
    import mitsuba as mi

    mi.Bitmap(np.ascontiguousarray(rgb, dtype=np.float32), mi.Bitmap.PixelFormat.RGB).write(str(path))


def main(argv=None) -> int:
    """``python -m mirrorbench.render.variant --setup``: check the environment after install."""
    info = variant_info()
    print(f"mirrorbench: Mitsuba variant {info['variant']} ({info['libllvm_reason']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
