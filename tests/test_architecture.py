"""The import structure of ``quad_offboard`` and ``sitl``, read statically with ``ast`` (nothing is imported).

Every ``import`` statement counts, at module level and inside functions alike: an import deferred into
a function is still a dependency, and deferring one is the usual way a cycle hides. Only imports under
``if TYPE_CHECKING:`` are left out, since they never run. ``from pkg import name`` is an edge to
``pkg.name`` when that is a module, else to ``pkg`` (its ``__init__``).

Checked:

* no cycle between modules;
* no cycle between packages (``quad_offboard.design``, ``quad_offboard.control``, ... and the top-level
  modules ``quad_offboard.config``, ``quad_offboard.scenario``, ... each count as one unit, ``sitl`` as
  one);
* ``sitl`` imports from ``quad_offboard`` only the layers both sides share (:data:`SITL_MAY_IMPORT`),
  and what those layers import in turn stays inside them (:data:`SHARED_CLOSURE`).
"""

from __future__ import annotations

import ast
from collections.abc import Iterable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("quad_offboard", "sitl")

#: What the SITL may import from quad_offboard: the vehicle model (parameters, eq. 1-16, the compiled
#: truth, the scripted events), the scenario and YAML loading it flies, the PX4-like control library
#: it runs as its flight controller, the interface normalisation of docs/interfaces.md and MAVLink 2
#: signing. These are the modules it imports today, nothing wider.
SITL_MAY_IMPORT = (
    "quad_offboard.config",
    "quad_offboard.scenario",
    "quad_offboard.vehicle",
    "quad_offboard.control.px4",
    "quad_offboard.interfaces",
    "quad_offboard.link.signing",
    "quad_offboard.link.polling",
)

#: What those layers may pull in at run time, besides themselves: the package ``__init__`` files
#: Python runs on the way (``quad_offboard``, ``quad_offboard.control``, ``quad_offboard.link``, which
#: import only the lazy-export helper), a scenario's reference trajectories and the numba switch. Neither
#: the design, the adaptive law, the simulator, the app's link nor the fly service.
SHARED_MAY_REACH = SITL_MAY_IMPORT + (
    "quad_offboard.trajectories",
    "quad_offboard.jit",
)
PACKAGE_INITS = ("quad_offboard", "quad_offboard.control", "quad_offboard.link")
LAZY = "quad_offboard.lazy"


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def all_modules() -> dict[str, Path]:
    return {module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    """ids of the statements under ``if TYPE_CHECKING:`` (never executed)."""
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for stmt in node.body:
                skip.update(id(n) for n in ast.walk(stmt))
    return skip


def imports_of(name: str, path: Path, modules: Iterable[str]) -> set[str]:
    """The modules of *modules* that module *name* (at *path*) imports anywhere in its body."""
    known = set(modules)
    tree = ast.parse(path.read_text(), filename=str(path))
    skip = _type_checking_nodes(tree)
    is_package = path.name == "__init__.py"
    out: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_package else name.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in known else mod for a in node.names]
        else:
            continue
        for t in targets:
            # the most specific known module the import names (``import a.b.c`` runs a.b.c)
            while t and t not in known:
                t = t.rpartition(".")[0]
            if t and t != name:
                out.add(t)
    return out


def import_graph() -> dict[str, set[str]]:
    modules = all_modules()
    return {name: imports_of(name, path, modules) for name, path in modules.items()}


def unit_of(module: str) -> str:
    """The package-level unit: ``sitl``; ``quad_offboard.<sub>`` for a subpackage or top-level module."""
    parts = module.split(".")
    if parts[0] == "sitl":
        return "sitl"
    return ".".join(parts[:2])


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one node (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = 0

    def visit(v: str) -> None:
        nonlocal counter
        index[v] = low[v] = counter
        counter += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def package_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for src, targets in graph.items():
        u = unit_of(src)
        out.setdefault(u, set()).update(unit_of(t) for t in targets if unit_of(t) != u)
    return out


def _within(module: str, prefixes: Iterable[str]) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


def run_time_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """*graph* plus the packages Python initialises on the way to each target (``import a.b.c`` runs
    ``a/__init__`` and ``a/b/__init__`` first). Used for what an import drags in, not for cycles: a
    submodule always "imports" its own package that way."""
    out = {}
    for src, targets in graph.items():
        more = set(targets)
        for t in targets:
            parts = t.split(".")
            more.update(".".join(parts[:k]) for k in range(1, len(parts)) if ".".join(parts[:k]) in graph)
        out[src] = more
    return out


def reached_from(graph: dict[str, set[str]], start: Iterable[str]) -> set[str]:
    seen: set[str] = set()
    todo = list(start)
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.add(m)
            todo.extend(graph.get(m, ()))
    return seen


def test_the_walk_sees_every_module_and_the_known_edges():
    graph = import_graph()
    assert len(graph) > 80
    # edges the checks below rely on being found: module level, function level, relative
    assert "quad_offboard.vehicle.params" in graph["quad_offboard.design.plant"]
    assert "quad_offboard.control.px4.rate_control" in graph["sitl.flight_control"]
    assert "quad_offboard.trajectories" in graph["quad_offboard.scenario"]  # inside a method
    assert graph["sitl.__main__"] & {"sitl.cli"}  # relative or absolute, either is seen


def test_no_import_cycle_between_modules():
    found = cycles(import_graph())
    assert not found, "import cycles between modules: " + "; ".join(" <-> ".join(c) for c in found)


def test_no_import_cycle_between_packages():
    graph = import_graph()
    found = cycles(package_graph(graph))
    detail = sorted(f"{s} -> {t}" for comp in found for s, ts in graph.items() if unit_of(s) in comp
                    for t in ts if unit_of(t) in comp and unit_of(t) != unit_of(s))
    assert not found, f"import cycles between packages {found}:\n" + "\n".join(detail)


def test_sitl_imports_only_the_shared_layers():
    graph = import_graph()
    wrong = sorted(f"{s} -> {t}" for s, ts in graph.items() if s.startswith("sitl")
                   for t in ts if t.startswith("quad_offboard") and not _within(t, SITL_MAY_IMPORT))
    assert not wrong, "sitl imports from quad_offboard beyond the shared layers:\n" + "\n".join(wrong)


def test_the_shared_layers_pull_in_nothing_else_at_run_time():
    graph = run_time_graph(import_graph())
    start = {t for s, ts in graph.items() if s.startswith("sitl") for t in ts if t.startswith("quad_offboard")}
    reached = {m for m in reached_from(graph, start) if m.startswith("quad_offboard")}
    wrong = sorted(m for m in reached if not _within(m, SHARED_MAY_REACH) and m not in PACKAGE_INITS
                   and m != LAZY)
    assert not wrong, "the SITL loads, through the shared layers: " + ", ".join(wrong)
    for init in PACKAGE_INITS:  # they import nothing but the lazy-export helper, or the SITL would load more
        assert {t for t in graph[init] if t.startswith("quad_offboard")} <= {"quad_offboard", LAZY}, init


@pytest.mark.parametrize("layer", ["quad_offboard.vehicle", "quad_offboard.scenario", "quad_offboard.trajectories",
                                   "quad_offboard.design"])
def test_the_model_layers_do_not_import_the_controller_layer(layer):
    graph = import_graph()
    above = ("quad_offboard.control", "quad_offboard.sim", "quad_offboard.service", "quad_offboard.link")
    wrong = sorted(f"{s} -> {t}" for s, ts in graph.items() if _within(s, (layer,)) for t in ts
                   if _within(t, above))
    assert not wrong, "\n".join(wrong)
