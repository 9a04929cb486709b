"""The packages' dependency rules, read from the source: robot_description <- sim <- wbc,
sim <- tasks, learning <- hybrid <- experiments; wbc and learning never import each other, nor
the task operators; only sim/ (and the robot description below it) imports the physics engine; every import names them under the
`wlm` namespace (`wlm.sim`), never as top-level packages."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
# the top-level folders, imported as wlm.<package>
PACKAGES = ("robot_description", "sim", "tasks", "wbc", "learning", "hybrid", "experiments")
# what each package may import from the others
ALLOWED = {
    "robot_description": set(),
    "sim": {"robot_description"},
    "tasks": {"robot_description", "sim"},  # the operators play a person, on the world's API
    "wbc": {"robot_description", "sim"},
    "learning": {"robot_description", "sim"},
    "hybrid": {"robot_description", "sim", "tasks", "wbc", "learning"},
    "experiments": {"robot_description", "sim", "tasks", "wbc", "learning", "hybrid"},
}
ENGINE_USERS = {"robot_description", "sim"}


def absolute_imports(path: Path) -> list[str]:
    """The modules this file imports by absolute name."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append(node.module)
    return out


def imports(path: Path) -> set[str]:
    """Top-level module names this file imports, a project package by its own name (wlm.sim.x:
    sim)."""
    out = set()
    for name in absolute_imports(path):
        parts = name.split(".")
        out.add(parts[1] if parts[0] == "wlm" and len(parts) > 1 else parts[0])
    return out


def python_files():
    for folder in (*PACKAGES, "tests"):
        yield from sorted((ROOT / folder).rglob("*.py"))


def test_every_import_of_the_packages_goes_through_wlm():
    bare = [f"{path.relative_to(ROOT)} imports {name}" for path in python_files()
            for name in absolute_imports(path) if name.split(".")[0] in PACKAGES]
    assert not bare, "\n".join(bare)


@pytest.mark.parametrize("package", PACKAGES)
def test_imports_point_one_way_and_only_sim_touches_mujoco(package):
    bad = []
    for path in sorted((ROOT / package).rglob("*.py")):
        names = imports(path)
        for other in (names & set(PACKAGES)) - ALLOWED[package] - {package}:
            bad.append(f"{path.relative_to(ROOT)} imports {other}")
        if "mujoco" in names and package not in ENGINE_USERS:
            bad.append(f"{path.relative_to(ROOT)} imports mujoco")
    assert not bad, "\n".join(bad)


def module_graph() -> dict[str, set[str]]:
    """Module -> the project modules it imports, anywhere in the file (lazy imports too)."""
    mods = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = ["wlm", *path.relative_to(ROOT).with_suffix("").parts]
            is_pkg = parts[-1] == "__init__"
            name = ".".join(parts[:-1] if is_pkg else parts)
            mods[name] = (path, is_pkg)
    graph = {}
    for name, (path, is_pkg) in mods.items():
        here = name.split(".") if is_pkg else name.split(".")[:-1]
        out = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = here[:len(here) - node.level + 1] if node.level else []
                mod = ".".join(base + ([node.module] if node.module else []))
                targets = [mod] + [f"{mod}.{a.name}" for a in node.names]
            for t in targets:
                while t and t not in mods:
                    t = t.rpartition(".")[0]
                if t and t != name:
                    out.add(t)
        graph[name] = out
    return graph


def test_no_import_cycle():
    """No module reaches itself through the modules it imports (a package's __init__ importing
    its own submodules aside: those edges point down the tree)."""
    graph = module_graph()

    def down(a, b):  # a package and one of its own submodules
        return b.startswith(a + ".") or a.startswith(b + ".")

    index, low, stack, on, cycles = {}, {}, [], set(), []

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if down(v, w):
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    assert not cycles, cycles
