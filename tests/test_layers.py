"""The package's layers import one way (docs/architecture.md), with no cycle, at module level.

Read from the source with ``ast`` (nothing is imported): every ``import drake_us...`` statement,
at module level or inside a function, must go to the same or a lower layer; module-level imports
between files form no cycle; imports of our own modules and of pydrake sit at module level (only
heavy optional libraries such as matplotlib and torch may be imported inside a function).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "drake_us"

#: Layer of each top-level module or subpackage of drake_us (0 is the bottom); the same order as
#: docs/architecture.md. A module may import its own layer and the layers below.
LAYERS = {
    "geometry": 0, "cohort": 0, "resources": 0, "checks": 0, "engine": 0,
    "anatomy": 1,
    "ultrasound": 2,
    "demos": 3, "control": 3, "arm": 3, "views": 3,
    "skills": 4, "hardware": 4,
    "systems": 5,
    "station": 6,
    "scan": 7, "evaluation": 7, "examination": 7, "faults": 7,
    "cli": 8,
}
#: Libraries that may be imported lazily (start-up time, optional extras).
LAZY_OK = ("matplotlib", "torch", "cv2", "h5py", "sklearn", "scipy", "tqdm", "threadpoolctl",
           "ray", "dask", "distributed", "PIL", "imageio")
#: Our modules that are torch modules (importing them imports torch): imported lazily where a
#: model is loaded, so that the control loop runs without torch (drake_us.skills.inference).
LAZY_OK_MODULES = ("drake_us.skills.mae", "drake_us.skills.mc", "drake_us.skills.training")


def _modules():
    for f in sorted(PACKAGE.rglob("*.py")):
        parts = f.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        yield f, name, ast.parse(f.read_text(), str(f))


def _layer_of(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == "drake_us" else None


def _imports(tree: ast.Module, current: str):
    """(node, imported module, at module level?) for each import of drake_us."""
    top = {id(n) for n in tree.body}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            mods = [node.module]
            if node.module == "drake_us":  # from drake_us import resources (or __version__)
                mods = [f"drake_us.{a.name}" for a in node.names
                        if (PACKAGE / a.name).is_dir() or (PACKAGE / f"{a.name}.py").is_file()]
        elif isinstance(node, ast.Import):
            mods = [a.name for a in node.names]
        else:
            continue
        for m in mods:
            yield node, m, id(node) in top


MODULES = list(_modules())


def test_every_package_has_a_layer():
    names = {_layer_of(name) for _, name, _ in MODULES} - {None}
    assert names <= set(LAYERS), f"give these a layer: {sorted(names - set(LAYERS))}"


@pytest.mark.parametrize("path,name,tree", MODULES, ids=[n for _, n, _ in MODULES])
def test_no_upward_import(path, name, tree):
    mine = _layer_of(name)
    if mine is None:
        return  # drake_us/__init__.py: the package's face imports nothing of ours
    bad = []
    for node, mod, _ in _imports(tree, name):
        theirs = _layer_of(mod)
        if theirs is None or theirs == mine:
            continue
        if LAYERS[theirs] > LAYERS[mine]:
            bad.append(f"{path.name}:{node.lineno} {name} -> {mod} "
                       f"(layer {LAYERS[mine]} imports layer {LAYERS[theirs]})")
        elif LAYERS[theirs] == LAYERS[mine]:
            # Packages on one floor import each other only in the documented direction.
            allowed = {("skills", "demos"), ("hardware", "control"), ("arm", "control"),
                       ("examination", "scan"), ("faults", "examination")}
            if (mine, theirs) not in allowed:
                bad.append(f"{path.name}:{node.lineno} {name} -> {mod} (sideways)")
    assert not bad, "upward imports:\n" + "\n".join(bad)


@pytest.mark.parametrize("path,name,tree", MODULES, ids=[n for _, n, _ in MODULES])
def test_imports_at_module_level(path, name, tree):
    lazy = []
    for node, mod, top in _imports(tree, name):
        root = mod.split(".")[0]
        if not top and root in ("drake_us", "pydrake", "drake") and mod not in LAZY_OK_MODULES:
            lazy.append(f"{path.name}:{node.lineno} {mod}")
    assert not lazy, "imports inside functions (move them to the top):\n" + "\n".join(lazy)


def test_no_import_cycle_between_files():
    graph: dict[str, set[str]] = {}
    names = {name for _, name, _ in MODULES}
    for _, name, tree in MODULES:
        deps = set()
        for _, mod, top in _imports(tree, name):
            if top and mod in names and mod != name:
                deps.add(mod)
            elif top and mod.rsplit(".", 1)[0] in names and mod not in names:
                deps.add(mod.rsplit(".", 1)[0])  # from pkg.module import name
        graph[name] = deps - {name}
    # A package's __init__ re-exporting its modules is not a cycle with them.
    for name in graph:
        graph[name] = {d for d in graph[name] if not name.startswith(d + ".")}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> None:
        state[n] = 1
        stack.append(n)
        for d in sorted(graph.get(n, ())):
            if state.get(d) == 1:
                cycle = stack[stack.index(d):] + [d]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if d not in state:
                visit(d)
        stack.pop()
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n)
