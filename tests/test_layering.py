"""Imports go downward only, read from the source (every import: module level, inside functions,
under ``if TYPE_CHECKING``; relative ones resolved), never by importing anything.

* No import cycle among the modules of ``haf_drake/``, ``controllers/`` and ``policies/``.
* ``controllers/`` imports neither pydrake, haf_drake nor policies; ``policies/`` imports neither
  pydrake, haf_drake nor controllers (each runs without the others: on a robot's computer, on a
  GPU box without Drake).
* Inside ``haf_drake/`` each module belongs to a layer (`LAYERS`, lowest first: a sub-package, or
  the top-level ``cli.py``) and imports only from its own layer or lower ones.
* The longest import chain inside ``haf_drake/``, counted in layers (a run of modules inside
  one sub-package counts once), is at most `MAX_CHAIN_LAYERS`: cli -> experiments -> agents ->
  tasks -> sim. The chain counted in modules is held at `MAX_CHAIN_MODULES`.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("haf_drake", "controllers", "policies")

# haf_drake's layers, lowest first: a module may import from its own layer and the ones before it.
# experiments and bench import nothing from each other's layer but bench sits above experiments
# for its reports (experiments.report).
LAYERS = ["sim", "tasks", "agents", "experiments", "bench", "cli"]
TOP_LEVEL = {"haf_drake.cli": "cli"}          # haf_drake's top-level modules and their layer
FORBIDDEN = {                                   # package -> top-level names it never imports
    "controllers": ("pydrake", "haf_drake", "policies"),
    "policies": ("pydrake", "haf_drake", "controllers"),
}
MAX_CHAIN_LAYERS = 5
# The chain counted in modules: 15 when the sub-packages (issue 18) came, 13 since the station
# (task rollouts reach the plant through sim.station alone: cli -> experiments.figure7 -> evaluate
# -> rollouts -> agents.registry -> steered -> vla_policy -> tasks.rollout -> sim.station -> plant
# -> robots -> urdf_prep -> paths). The sim layer alone is 7 deep (closed_loop -> metrics ->
# scenario -> plant -> robots -> urdf_prep -> paths).
MAX_CHAIN_MODULES = 13


# ---------------------------------------------------------------- reading imports

def module_names(root: Path, packages=PACKAGES) -> dict[str, Path]:
    """Dotted module name -> file, for every .py under the packages (``pkg/__init__.py`` is ``pkg``)."""
    out = {}
    for pkg in packages:
        for path in sorted((root / pkg).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def imports_of(name: str, path: Path, modules) -> set[str]:
    """Every name `name` (the module in `path`) imports, anywhere in the file: a known module where
    the import names one (``from pkg import mod`` -> ``pkg.mod``), else the imported module."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - (node.level - 1)]
                if node.level - 1 > len(package) or not base:
                    raise ValueError(f"{path}:{node.lineno}: relative import beyond the top package")
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module
            for a in node.names:
                sub = f"{source}.{a.name}"
                out.add(sub if sub in modules else source)
    out.discard(name)
    return out


def import_graph(root: Path = ROOT, packages=PACKAGES) -> dict[str, set[str]]:
    """Module -> everything it imports (internal modules by full name, external ones as written)."""
    modules = module_names(root, packages)
    return {name: imports_of(name, path, modules) for name, path in modules.items()}


def internal(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """The graph restricted to its own modules."""
    return {m: {d for d in deps if d in graph} for m, deps in graph.items()}


# ---------------------------------------------------------------- checks

def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as [a, b, ..., a], or None (depth-first search, deterministic order)."""
    state: dict[str, int] = {}          # 1: on the current path, 2: finished
    path: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        path.append(m)
        for d in sorted(graph.get(m, ())):
            if state.get(d) == 1:
                return path[path.index(d):] + [d]
            if d not in state and d in graph:
                found = visit(d)
                if found:
                    return found
        state[m] = 2
        path.pop()
        return None

    for m in sorted(graph):
        if m not in state:
            found = visit(m)
            if found:
                return found
    return None


def forbidden_imports(graph: dict[str, set[str]], forbidden=FORBIDDEN) -> list[str]:
    """'module imports name' for each import of a name its package must not import."""
    bad = []
    for m, deps in sorted(graph.items()):
        banned = forbidden.get(m.split(".")[0], ())
        bad += [f"{m} imports {d}" for d in sorted(deps) if d.split(".")[0] in banned]
    return bad


def layer_of(module: str, layers=LAYERS, top_level=TOP_LEVEL) -> str | None:
    """A haf_drake module's layer: its sub-package, or `top_level`'s entry; None if undeclared
    (and for the package file ``haf_drake`` itself, which imports nothing of its own)."""
    if module in top_level:
        return top_level[module]
    parts = module.split(".")
    if len(parts) >= 3 and parts[1] in layers:
        return parts[1]
    if len(parts) == 2 and parts[1] in layers:        # a sub-package's __init__
        return parts[1]
    return None


def layer_violations(graph: dict[str, set[str]], layers=LAYERS, top_level=TOP_LEVEL) -> list[str]:
    """Upward imports and modules in no declared layer, inside haf_drake."""
    bad = []
    rank = {layer: i for i, layer in enumerate(layers)}
    for m, deps in sorted(graph.items()):
        if not m.startswith("haf_drake"):
            continue
        own = [d for d in sorted(deps) if d.split(".")[0] == "haf_drake"]
        if m == "haf_drake":
            bad += [f"haf_drake/__init__.py imports {d}" for d in own]
            continue
        layer = layer_of(m, layers, top_level)
        if layer is None:
            bad.append(f"{m} is in no layer: put it in a sub-package of {layers} (or declare it in TOP_LEVEL)")
            continue
        for d in own:
            target = layer_of(d, layers, top_level)
            if d == "haf_drake" or target is None:
                bad.append(f"{m} imports {d}, which is in no layer")
            elif rank[target] > rank[layer]:
                bad.append(f"{m} ({layer}) imports {d} ({target}): upward")
    return bad


def longest_chain(graph: dict[str, set[str]], prefix: str = "haf_drake", weight=None) -> list[str]:
    """The longest import chain among the modules starting with `prefix` (a DAG: check
    `find_cycle` first). `weight(a, b)` is what the step a -> b adds (default 1: modules)."""
    nodes = {m for m in graph if m.startswith(prefix)}
    weight = weight or (lambda a, b: 1)
    best: dict[str, tuple[int, list[str]]] = {}

    def chain(m: str) -> tuple[int, list[str]]:
        if m not in best:
            best[m] = (1, [m])
            for d in sorted(graph[m] & nodes):
                length, rest = chain(d)
                if length + weight(m, d) > best[m][0]:
                    best[m] = (length + weight(m, d), [m] + rest)
        return best[m]

    return max((chain(m) for m in sorted(nodes)), key=lambda c: c[0], default=(0, []))[1]


def chain_layers(chain: list[str]) -> list[str]:
    """The layers a chain passes through, each run of one layer once."""
    out: list[str] = []
    for m in chain:
        layer = layer_of(m) or m
        if not out or out[-1] != layer:
            out.append(layer)
    return out


def longest_layer_chain(graph: dict[str, set[str]]) -> list[str]:
    """The chain crossing the most layers (a step inside one layer adds nothing)."""
    return longest_chain(graph, weight=lambda a, b: int((layer_of(a) or a) != (layer_of(b) or b)))


# ---------------------------------------------------------------- the tree

GRAPH = import_graph()
INTERNAL = internal(GRAPH)


def test_every_package_is_read():
    assert {"haf_drake.cli", "controllers.controller", "policies.steer.sac"} <= set(GRAPH)
    assert "pydrake" in {d.split(".")[0] for d in GRAPH["haf_drake.sim.plant"]}


def test_no_import_cycle():
    cycle = find_cycle(INTERNAL)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_controllers_and_policies_stay_free_of_drake_and_of_each_other():
    bad = forbidden_imports(GRAPH)
    assert not bad, "\n".join(bad)


def test_haf_drake_imports_only_downward():
    bad = layer_violations(INTERNAL)
    assert not bad, "\n".join(bad)


def test_the_longest_import_chain_is_short():
    assert find_cycle(INTERNAL) is None
    chain = longest_layer_chain(INTERNAL)
    layers = chain_layers(chain)
    assert len(layers) <= MAX_CHAIN_LAYERS, f"{len(layers)} layers: {' -> '.join(chain)}"
    modules = longest_chain(INTERNAL)
    assert len(modules) <= MAX_CHAIN_MODULES, f"{len(modules)} modules: {' -> '.join(modules)}"


# ---------------------------------------------------------------- the checker can fail

def test_the_checker_reports_cycles_upward_and_forbidden_imports(tmp_path):
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b", "x"}, "b": set()}) is None
    graph = {"haf_drake.sim.plant": {"haf_drake.tasks.scene"},          # upward
             "haf_drake.tasks.scene": {"haf_drake.sim.paths"},
             "haf_drake.sim.paths": set(),
             "haf_drake.loose": set(),                                     # in no layer
             "haf_drake.cli": {"haf_drake.experiments.x"}, "haf_drake.experiments.x": set()}
    bad = layer_violations(graph)
    assert any("haf_drake.sim.plant (sim) imports haf_drake.tasks.scene (tasks): upward" in b for b in bad)
    assert any(b.startswith("haf_drake.loose is in no layer") for b in bad)
    assert len(bad) == 2
    assert forbidden_imports({"policies.x": {"pydrake.systems.framework", "torch"},
                              "controllers.y": {"policies.layout", "numpy"}}) == [
        "controllers.y imports policies.layout", "policies.x imports pydrake.systems.framework"]
    assert longest_chain({"haf_drake.a": {"haf_drake.b"}, "haf_drake.b": {"haf_drake.c"}, "haf_drake.c": set()}) \
        == ["haf_drake.a", "haf_drake.b", "haf_drake.c"]
    chain = longest_layer_chain({"haf_drake.cli": {"haf_drake.tasks.a"}, "haf_drake.tasks.a": {"haf_drake.tasks.b"},
                                 "haf_drake.tasks.b": {"haf_drake.sim.c"}, "haf_drake.sim.c": set()})
    assert chain_layers(chain) == ["cli", "tasks", "sim"]

    # read from files: a function-local relative import closing a cycle, a TYPE_CHECKING import
    pkg = tmp_path / "haf_drake" / "sim"
    pkg.mkdir(parents=True)
    (tmp_path / "haf_drake" / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from . import b\n")
    (pkg / "b.py").write_text("def f():\n    from .a import g\n")
    (pkg / "c.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from ..tasks.d import D\n")
    (tmp_path / "haf_drake" / "tasks").mkdir()
    (tmp_path / "haf_drake" / "tasks" / "__init__.py").write_text("")
    (tmp_path / "haf_drake" / "tasks" / "d.py").write_text("import pydrake.all\n")
    graph = import_graph(tmp_path, ("haf_drake",))
    assert graph["haf_drake.sim.a"] == {"haf_drake.sim.b"}
    assert graph["haf_drake.tasks.d"] == {"pydrake.all"}
    assert find_cycle(internal(graph)) == ["haf_drake.sim.a", "haf_drake.sim.b", "haf_drake.sim.a"]
    assert layer_violations(internal(graph)) == [
        "haf_drake.sim.c (sim) imports haf_drake.tasks.d (tasks): upward"]
