"""Stages import in one direction only: config -> optics -> markers -> render -> sensor -> dataset
-> detect -> pose -> calib -> bench -> flight (docs/architecture.md).

The walk reads every module's source with ``ast`` and collects every ``import`` it contains,
including the lazy ones inside functions, so a deferred import cannot hide a backward edge.
``KNOWN_BACKWARD`` lists the edges that still point backwards, each with why; the test fails on
any other backward edge, and on a listed edge that no longer exists (so the list stays exact and
shrinks as they are fixed).
"""

from __future__ import annotations

import ast
from pathlib import Path

import mirrorbench

PKG = Path(mirrorbench.__file__).resolve().parent

#: Stage ranks. Base modules (errors, transforms, colour, the package itself) come first; the
#: command-line entry point imports everything.
STAGES = ("config", "optics", "markers", "render", "sensor", "dataset", "detect", "pose", "calib",
          "bench", "flight")
BASE = {"errors", "transforms", "colour", "lazy_api", "atomic_io", "__init__"}
TOP = {"cli"}

#: (importer stage, imported stage): why the edge still points backwards. Every entry is a debt.
KNOWN_BACKWARD = {
    ("config", "optics"): "Scene.camera_model()/mirror_model() build optics models from config",
    ("config", "markers"): "Scene.marker_model() builds the marker model from config",
    ("config", "sensor"): "config/scene.py holds SensorConfig/VideoConfig defined in sensor/config.py",
    ("render", "sensor"): "render/commands.py (`mirrorbench render`, `doctor`) renders through "
                          "sensor.pipeline and prints sensor.noise_budget's table",
    ("sensor", "dataset"): "sensor/pipeline.py (render_realistic_dataset) drives the dataset writer",
}

#: Modules outside render/ that still import mitsuba/drjit themselves (a debt, like the above).
KNOWN_MITSUBA_OUTSIDE_RENDER = {
    "mirrorbench.dataset.writer": "encode_exr writes EXR through mi.Bitmap (OpenCV's wheel has no EXR)",
    "mirrorbench.dataset.distributed": "each Dask worker sets its drjit thread count",
}


def stage_of(module: str) -> str | None:
    """'mirrorbench.render.sensor' -> 'render'; base modules -> 'base'; others -> None."""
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


def module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports_of(path: Path, module: str | None = None) -> set[str]:
    """Every mirrorbench module that ``path`` (module ``module``, default: from its place in the
    package) imports, at module level or inside functions."""
    tree = ast.parse(path.read_text(), filename=str(path))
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


def stage_edges() -> dict[tuple[str, str], list[str]]:
    """{(importer stage, imported stage): ['importer -> imported', ...]} for backward edges."""
    edges: dict[tuple[str, str], list[str]] = {}
    for path in sorted(PKG.rglob("*.py")):
        src = module_name(path)
        s = stage_of(src)
        if s is None:
            continue
        for mod in imports_of(path):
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


def test_no_new_backward_stage_imports():
    edges = stage_edges()
    new = {k: v for k, v in edges.items() if k not in KNOWN_BACKWARD}
    assert not new, "stages importing a LATER stage (docs/architecture.md):\n" + "\n".join(
        f"  {s} -> {t}: " + "; ".join(v) for (s, t), v in sorted(new.items()))
    gone = sorted(set(KNOWN_BACKWARD) - set(edges))
    assert not gone, f"fixed (remove from KNOWN_BACKWARD): {gone}"


def test_only_render_imports_mitsuba():
    users = set()
    for path in PKG.rglob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            if any(n.split(".")[0] in ("mitsuba", "drjit") for n in names):
                users.add(module_name(path))
    outside = {u for u in users if stage_of(u) != "render"}
    assert any(stage_of(u) == "render" for u in users)
    assert outside == set(KNOWN_MITSUBA_OUTSIDE_RENDER), sorted(outside)
