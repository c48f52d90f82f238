"""Stages import in one direction only: config -> optics -> markers -> render -> sensor -> dataset
-> detect -> pose -> calib -> bench -> flight (docs/architecture.md).

The walk reads every module's source with ``ast`` and collects every ``import`` it contains,
including the lazy ones inside functions, so a deferred import cannot hide a backward edge. No
backward edge is allowed, and only ``render/`` may import Mitsuba or Dr.Jit; both checks are shown
to fire on a copy of the package with one planted lazy import.
"""

from __future__ import annotations

import ast
import functools
from pathlib import Path

import mirrorbench

PKG = Path(mirrorbench.__file__).resolve().parent

#: Stage ranks. Base modules (errors, transforms, colour, the package itself) come first; the
#: command-line entry point imports everything.
STAGES = ("config", "optics", "markers", "render", "sensor", "dataset", "detect", "pose", "calib",
          "bench", "flight", "design")
BASE = {"errors", "transforms", "colour", "lazy_api", "atomic_io", "source_hash", "__init__"}
TOP = {"cli"}


def stage_of(module: str) -> str | None:
    """'mirrorbench.render.camera_plugin' -> 'render'; base modules -> 'base'; others -> None."""
    parts = module.split(".")
    if parts[0] != "mirrorbench":
        return None
    if len(parts) == 1 or parts[1] in BASE:
        return "base"
    if parts[1] in TOP:
        return "top"
    return parts[1] if parts[1] in STAGES else None


def rank(stage: str) -> int:
    if stage == "base":
        return -1
    if stage == "top":
        return len(STAGES)
    return STAGES.index(stage)


def module_name(path: Path, pkg: Path = PKG) -> str:
    rel = path.relative_to(pkg.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


@functools.lru_cache(maxsize=None)
def _parse(source: str) -> ast.Module:
    """``ast.parse`` once per distinct source text (the planted copy repeats every file but one)."""
    return ast.parse(source)


def imports_of(path: Path, module: str | None = None) -> set[str]:
    """Every mirrorbench module that ``path`` (module ``module``, default: from its place in the
    package) imports, at module level or inside functions."""
    tree = _parse(path.read_text())
    me = (module or module_name(path)).split(".")
    is_pkg = path.name == "__init__.py"
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("mirrorbench"))
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = me if is_pkg else me[:-1]
                base = base[:len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.startswith("mirrorbench"):
                out.add(mod)
                # "from mirrorbench.bench import runner" may import a submodule: keep the name
                out.update(f"{mod}.{a.name}" for a in node.names)
    return out


def stage_edges(pkg: Path = PKG) -> dict[tuple[str, str], list[str]]:
    """{(importer stage, imported stage): ['importer -> imported', ...]} for backward edges of the
    package at ``pkg``."""
    edges: dict[tuple[str, str], list[str]] = {}
    for path in sorted(pkg.rglob("*.py")):
        src = module_name(path, pkg)
        s = stage_of(src)
        if s is None:
            continue
        for mod in imports_of(path, src):
            t = stage_of(mod)
            if t is None or t == s:
                continue
            if rank(t) > rank(s):
                edges.setdefault((s, t), []).append(f"{src} -> {mod}")
    return edges


def test_walker_sees_lazy_and_relative_imports(tmp_path):
    # a hand-made module of the detect stage: a relative import, a lazy one inside a function,
    # a plain "import a.b" and a "from mirrorbench import <stage>"
    q = tmp_path / "probe.py"
    q.write_text("from .types import Detection\n"
                 "def f():\n    from mirrorbench.bench import runner\n    import mirrorbench.flight.sim\n"
                 "    from mirrorbench import calib\n    import numpy\n")
    found = imports_of(q, "mirrorbench.detect.probe")
    assert found == {"mirrorbench.detect.types", "mirrorbench.detect.types.Detection", "mirrorbench.bench",
                     "mirrorbench.bench.runner", "mirrorbench.flight.sim", "mirrorbench", "mirrorbench.calib"}
    stages = {stage_of(m) for m in found} - {"detect", "base"}
    assert stages == {"bench", "flight", "calib"} and all(rank(t) > rank("detect") for t in stages)
    assert module_name(PKG / "detect" / "types.py") == "mirrorbench.detect.types"


def mitsuba_users(pkg: Path = PKG) -> set[str]:
    """Modules of the package at ``pkg`` that import mitsuba or drjit (lazily or not)."""
    users = set()
    for path in pkg.rglob("*.py"):
        tree = _parse(path.read_text())
        for node in ast.walk(tree):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            if any(n.split(".")[0] in ("mitsuba", "drjit") for n in names):
                users.add(module_name(path, pkg))
    return users


def test_no_backward_stage_imports():
    edges = stage_edges()
    assert not edges, "stages importing a LATER stage (docs/architecture.md):\n" + "\n".join(
        f"  {s} -> {t}: " + "; ".join(v) for (s, t), v in sorted(edges.items()))


def test_only_render_imports_mitsuba():
    users = mitsuba_users()
    assert any(stage_of(u) == "render" for u in users)
    outside = sorted(u for u in users if stage_of(u) != "render")
    assert not outside, outside


def test_checks_find_a_planted_lazy_backward_import(tmp_path):
    # a copy of the package with one lazy import planted in the config stage, inside a function
    copy = tmp_path / "mirrorbench"
    for path in PKG.rglob("*.py"):
        dst = copy / path.relative_to(PKG)
        dst.parent.mkdir(parents=True, exist_ok=True)
        dst.write_text(path.read_text())
    with open(copy / "config" / "scene.py", "a") as f:
        f.write("\n\ndef _planted():\n    from mirrorbench.flight import sim\n    import drjit\n")
    edges = {k: sorted(v) for k, v in stage_edges(copy).items()}
    assert edges == {("config", "flight"): ["mirrorbench.config.scene -> mirrorbench.flight",
                                            "mirrorbench.config.scene -> mirrorbench.flight.sim"]}
    assert mitsuba_users(copy) - mitsuba_users() == {"mirrorbench.config.scene"}
