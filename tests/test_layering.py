"""The packages' dependency rules, read from the source: robot_description <- sim <- wbc,
learning <- hybrid <- experiments; wbc and learning never import each other; only sim/ (and
the robot description below it) imports the physics engine."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("robot_description", "sim", "wbc", "learning", "hybrid", "experiments")
# what each package may import from the others
ALLOWED = {
    "robot_description": set(),
    "sim": {"robot_description"},
    "wbc": {"robot_description", "sim"},
    "learning": {"robot_description", "sim"},
    "hybrid": {"robot_description", "sim", "wbc", "learning"},
    "experiments": {"robot_description", "sim", "wbc", "learning", "hybrid"},
}
ENGINE_USERS = {"robot_description", "sim"}


def imports(path: Path) -> set[str]:
    """Top-level module names this file imports (absolute imports only)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out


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
