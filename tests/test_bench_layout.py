"""The report layer's layout: imports inside mirrorbench.bench form no cycle (function-level imports
included), and bench imports nothing from a later stage (flight)."""

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "mirrorbench"
LATER_STAGES = ("mirrorbench.flight",)


def _module(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out |= {f"{node.module}.{a.name}" for a in node.names}
    return {m for m in out if m.startswith("mirrorbench.")}


def test_bench_imports_form_no_cycle_and_respect_the_stage_order():
    files = {_module(p): p for p in (PKG / "bench").rglob("*.py")}
    graph = {m: {i for i in _imports(p) if i in files and i != m} for m, p in files.items()}
    for m, p in files.items():
        bad = [i for i in _imports(p) if i.startswith(LATER_STAGES)]
        assert not bad, f"{m} imports a later stage: {bad}"
    # depth-first search for a cycle
    state = {}

    def visit(m, stack):
        state[m] = "open"
        for n in graph[m]:
            if n == "mirrorbench.bench":       # the package itself (a docstring only)
                continue
            assert state.get(n) != "open", "import cycle: " + " -> ".join(stack + [m, n])
            if n not in state:
                visit(n, stack + [m])
        state[m] = "done"

    for m in graph:
        if m not in state:
            visit(m, [])
    # the report layer is split as documented: no report-kind module imports another kind
    kinds = {m for m in files if m.startswith("mirrorbench.bench.reports.") and not m.endswith("__init__")}
    for m in kinds:
        assert not (graph[m] & (kinds - {m})), m
