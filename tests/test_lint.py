"""The linter's rules (pyproject.toml, [tool.ruff]) hold over the whole tree, with no blanket
suppression: every noqa comment names the rule it silences."""

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _ruff() -> list[str]:
    exe = Path(sys.executable).with_name("ruff")
    if exe.is_file():
        return [str(exe)]
    if shutil.which("ruff"):
        return ["ruff"]
    pytest.skip("ruff is not installed (the test extra has it)")


def test_ruff_check_is_clean():
    r = subprocess.run([*_ruff(), "check", "--no-cache", "."], cwd=ROOT, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr


def test_no_blanket_noqa():
    blanket = re.compile(r"#\s*noqa(?!:\s*[A-Z]+[0-9]+)", re.IGNORECASE)
    found = [f"{p.relative_to(ROOT)}:{k}" for p in ROOT.rglob("*.py")
             if not any(part in (".venv", "runs", "site") for part in p.parts)
             for k, line in enumerate(p.read_text().splitlines(), 1) if blanket.search(line)]
    assert not found, found
