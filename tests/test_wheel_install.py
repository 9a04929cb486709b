"""The package as a user installs it: a wheel of this checkout in a fresh environment holds the
`wlm` namespace only, with its shipped policies, configs, models and pages, and the commands run
from an empty folder, writing there and never into the installed package."""

from __future__ import annotations

import os
import shutil
import site
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
PACKAGES = ("robot_description", "sim", "tasks", "wbc", "learning", "hybrid", "experiments")
# what the commands read from the package at run time
SHIPPED = ("wlm/learning/policies/default.pt", "wlm/learning/policies/default.ts",
           "wlm/learning/policies/bc.pt", "wlm/learning/policies/finetune.yaml",
           "wlm/learning/policies/bc.yaml", "wlm/learning/policies/README.md",
           "wlm/learning/policies/task_commands.npz", "wlm/learning/configs/scratch.yaml",
           "wlm/experiments/configs/tasks.toml",
           "wlm/robot_description/models/wheel_legged_arm.urdf",
           "wlm/robot_description/models/wheel_legged_arm.xml",
           "wlm/hybrid/static/teleop.html", "wlm/hybrid/static/teleop.js",
           "wlm/hybrid/scripts/door_approach.jsonl")


def test_every_package_folder_is_in_the_build_config():
    """A subpackage missing from pyproject's list would be left out of the wheel (and import
    only from a checkout)."""
    found = {"wlm"} | {"wlm." + ".".join(p.parent.relative_to(ROOT).parts)
                       for name in PACKAGES for p in (ROOT / name).rglob("__init__.py")}
    assert set(PYPROJECT["packages"]) == found
    assert PYPROJECT["package-dir"] == {f"wlm.{name}": name for name in PACKAGES}


def _source_copy(dest: Path) -> Path:
    """The files a build reads, copied, so that the build writes nothing into the checkout."""
    dest.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, dest / name)

    def skipped(folder: str, names: list[str]) -> list[str]:
        record = Path(folder) == ROOT / "experiments"  # the committed results are not shipped
        return [n for n in names if n == "__pycache__" or (record and n == "results")]

    for name in ("wlm", *PYPROJECT["package-dir"].values()):
        shutil.copytree(ROOT / name, dest / name, ignore=skipped)
    return dest


def _run(cmd: list[str], cwd: Path, env: dict | None = None, timeout: float = 300):
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{cmd}: exit {proc.returncode}\n{proc.stdout}\n{proc.stderr}"
    return proc


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(the wheel, the fresh environment's python, its installed `wlm` folder). The environment
    takes the dependencies from this one's site-packages (nothing is downloaded), not this
    checkout's editable install."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = _source_copy(tmp / "src")
    _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-index",
          "--no-build-isolation", "-w", str(tmp / "dist"), str(src)], cwd=tmp)
    (wheel,) = (tmp / "dist").glob("*.whl")
    venv = tmp / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], cwd=tmp)
    python = venv / "bin" / "python"
    _run([sys.executable, "-m", "pip", "--python", str(python), "install", "-q", "--no-deps",
          "--no-index", str(wheel)], cwd=tmp)
    purelib = Path(_run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()"
                         "['purelib'])"], cwd=tmp).stdout.strip())
    # after the install (else pip would take this environment's editable install as the one)
    ours = [Path(p) for p in site.getsitepackages() if Path(p).is_dir()]
    (purelib / "_wlm_test_deps.pth").write_text("".join(f"{p}\n" for p in ours))
    for folder in ours:  # their own .pth files (cmeel's for pinocchio), not the editable finder
        for pth in folder.glob("*.pth"):
            if not pth.name.startswith("__editable__"):
                shutil.copy2(pth, purelib / pth.name)
    return wheel, python, purelib / "wlm"


def test_the_wheel_holds_the_namespace_and_its_data(installed):
    wheel, _, _ = installed
    names = set(zipfile.ZipFile(wheel).namelist())
    tops = {n.split("/")[0] for n in names}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"wlm"}
    assert {f"wlm/{p}/__init__.py" for p in PACKAGES} <= names
    assert set(SHIPPED) <= names
    assert not [n for n in names if n.startswith("wlm/experiments/results")]


def _files(folder: Path) -> dict[str, tuple[int, int]]:
    """Every file under `folder` but Python's bytecode caches: its size and modification time."""
    return {p.relative_to(folder).as_posix(): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in folder.rglob("*") if p.is_file() and "__pycache__" not in p.parts}


def test_the_commands_run_from_an_empty_folder_and_write_only_there(installed, tmp_path):
    _, python, package = installed
    wlm = str(python.parent / "wlm")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "WLM_POLICY")}
    env.update(MUJOCO_GL="egl", OMP_NUM_THREADS="1", PYTHONNOUSERSITE="1")
    here = tmp_path / "work"
    here.mkdir()
    before = _files(package)

    for name in PACKAGES:  # only the namespace is installed, no generic top-level names
        proc = subprocess.run([str(python), "-c", f"import {name}"], cwd=here, env=env,
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode != 0 and "ModuleNotFoundError" in proc.stderr, name
    _run([wlm, "demo"], here, env)
    assert {p.name for p in (here / "wlm_demo").iterdir()} >= {"tracking.png",
                                                               "replay_fan_wbc.html"}
    assert "falls" in _run([wlm, "eval", "-c", "policy", "-n", "1"], here, env).stdout
    assert "success" in _run([wlm, "task", "fan", "-n", "1"], here, env).stdout
    script = package / "hybrid" / "scripts" / "door_approach.jsonl"
    assert '"steps": 50' in _run([wlm, "teleop", "--script", str(script), "--port", "0",
                                  "--seconds", "1"], here, env).stdout
    # the shipped recipe, its clone (a path relative to the package) found from here
    _run([wlm, "train", "--config", str(package / "learning" / "policies" / "finetune.yaml"),
          "--iterations", "1", "--envs", "8"], here, env)
    assert (here / "runs" / "acppo" / "final.pt").is_file()
    _run([wlm, "experiment", "tasks", "--tiny", "-n", "1"], here, env)
    _run([wlm, "experiment", "report"], here, env)
    assert (here / "experiments" / "results" / "tasks" / "summary.csv").is_file()
    assert (here / "experiments" / "results" / "REPORT.md").is_file()

    assert _files(package) == before
