"""The package's structure (docs/architecture.md): imports run one way.  Read from the source (ast), every
import counted, those inside functions too, so a late import cannot hide a cycle."""
import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "dem_warp"

ENGINE = ("laws", "kernels", "model", "solver", "serial_step", "threaded", "slabs", "crew", "contacts", "bonds",
          "broadphase", "materials", "geometry", "units", "errors")
"""The engine's modules (the model, the step and what they need): no scene, run, output or analysis."""

ABOVE = ("scene", "scenebuild", "factory", "insertion", "runner", "record", "checkpoint", "sampling", "output",
         "progress", "stopping", "sweep", "cluster", "calibrate", "cli", "analysis", "vtk", "stability")
"""Everything downstream of the engine in the data flow (scene -> model -> state -> solver -> sampling ->
output -> analysis)."""


def import_graph(package=PACKAGE):
    """{module: the dem_warp modules it imports}, dotted names; a ``from X import name`` counts as the
    submodule X.name where one exists, else X; the package root's own re-exports are left out."""
    mods = {}
    for p in package.rglob("*.py"):
        parts = list(p.relative_to(package.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = p

    def resolve(name):
        while name and name not in mods:
            name = name.rsplit(".", 1)[0] if "." in name else ""
        return name
    graph = {}
    for mod, p in mods.items():
        pkg = mod if p.name == "__init__.py" else mod.rsplit(".", 1)[0]
        out = set()
        for n in ast.walk(ast.parse(p.read_text())):
            if isinstance(n, ast.ImportFrom):
                if n.level:
                    base = pkg.split(".")
                    base = ".".join(base[:len(base) - (n.level - 1)] + ([n.module] if n.module else []))
                else:
                    base = n.module or ""
                if base.split(".")[0] != "dem_warp":
                    continue
                out.update(resolve(f"{base}.{a.name}") if f"{base}.{a.name}" in mods else resolve(base) for a in n.names)
            elif isinstance(n, ast.Import):
                out.update(resolve(a.name) for a in n.names if a.name.split(".")[0] == "dem_warp")
        graph[mod] = out - {mod, "", "dem_warp"}
    return graph


def reach(graph, mod):
    """Every module ``mod`` imports, directly or through others."""
    seen, todo = set(), [mod]
    while todo:
        for d in graph.get(todo.pop(), ()):
            if d not in seen:
                seen.add(d)
                todo.append(d)
    return seen


def test_the_import_graph_has_no_cycle():
    """No module imports, however indirectly, a module that imports it: a module is never in its own reach."""
    graph = import_graph()
    assert len(graph) > 30 and graph["dem_warp.solver"]  # the walk found the package and its imports
    cycles = sorted(m for m in graph if m in reach(graph, m))
    assert cycles == [], cycles


def test_the_engine_imports_nothing_downstream():
    """The model, the step and the kernels import no scene, run, output or analysis module (data flows one
    way: docs/architecture.md), so the engine runs from the Python API alone."""
    graph = import_graph()
    engine = [m for m in graph if "." in m and m.split(".")[1] in ENGINE]
    assert "dem_warp.kernels.forces" in engine and "dem_warp.solver" in engine
    bad = {m: sorted(d for d in reach(graph, m) if d.split(".")[1] in ABOVE) for m in engine}
    assert {m: d for m, d in bad.items() if d} == {}
    # the check catches what it is for: the runner's imports reach downstream modules
    assert any(d.split(".")[1] in ABOVE for d in reach(graph, "dem_warp.runner"))


def test_the_graph_reader_sees_late_imports(tmp_path):
    """An import inside a function counts, relative or absolute: a two-module cycle made of late imports is
    found."""
    pkg = tmp_path / "dem_warp"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from .b import g\n    return g\n")
    (pkg / "b.py").write_text("def g():\n    import dem_warp.a\n")
    graph = import_graph(pkg)
    assert graph["dem_warp.a"] == {"dem_warp.b"} and graph["dem_warp.b"] == {"dem_warp.a"}
    assert "dem_warp.a" in reach(graph, "dem_warp.a")
