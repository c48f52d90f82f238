"""The report layer's layout: imports inside mirrorbench.bench form no cycle (function-level imports
included), and bench imports nothing from a later stage (flight)."""

from test_architecture import PKG, imports_of, module_name

LATER_STAGES = ("mirrorbench.flight",)


def test_bench_imports_form_no_cycle_and_respect_the_stage_order():
    files = {module_name(p): p for p in (PKG / "bench").rglob("*.py")}
    graph = {m: {i for i in imports_of(p) if i in files and i != m} for m, p in files.items()}
    for m, p in files.items():
        bad = [i for i in imports_of(p) if i.startswith(LATER_STAGES)]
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
