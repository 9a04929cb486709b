"""Result folders record their code commit and policy digests; the report tells stale ones."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest
from typer.testing import CliRunner

from wlm.experiments import provenance as prov
from wlm.experiments.cli import app
from wlm.experiments.report import build_report
from wlm.experiments.run_folder import RunFolder

needs_git = pytest.mark.skipif(shutil.which("git") is None, reason="git is not installed")


def _git(root: Path, *args: str) -> str:
    return subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=root,
                          check=True, capture_output=True, text=True).stdout.strip()


@pytest.fixture
def repo(tmp_path):
    root = tmp_path / "repo"
    (root / "sim").mkdir(parents=True)
    (root / "docs").mkdir()
    (root / "learning" / "policies").mkdir(parents=True)
    (root / "sim" / "world.py").write_text("x = 1\n")
    (root / "learning" / "policies" / "default.pt").write_bytes(b"policy one")
    _git(root, "init", "-q")
    _git(root, "add", ".")
    _git(root, "commit", "-qm", "first")
    return root


def _folder_with(root: Path, record: dict) -> Path:
    folder = root / "results" / "run"
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({"config": {"kind": "comparison"},
                                                    "provenance": record}))
    return folder


@needs_git
def test_a_run_goes_stale_when_its_code_or_policy_changes(repo):
    record = prov.provenance({"kind": "comparison"}, repo)
    assert record["code_commit"] == _git(repo, "rev-parse", "HEAD")
    assert record["code_dirty"] is False and record["reconstructed"] is False
    assert record["policy_digests"] == {prov.DEFAULT_POLICY: prov.digest_bytes(b"policy one")}
    folder = _folder_with(repo, record)
    assert prov.staleness(folder, repo).status == "current"
    # a change outside the packages it depends on leaves it current
    (repo / "docs" / "page.md").write_text("text\n")
    _git(repo, "add", ".")
    _git(repo, "commit", "-qm", "docs")
    assert prov.staleness(folder, repo).status == "current"
    # nor does prose inside a package it depends on
    (repo / "sim" / "README.md").write_text("what the module holds\n")
    _git(repo, "add", ".")
    _git(repo, "commit", "-qm", "readme")
    assert prov.staleness(folder, repo).status == "current"
    (repo / "sim" / "world.py").write_text("x = 2\n")
    _git(repo, "commit", "-qam", "code")
    state = prov.staleness(folder, repo)
    assert state.status == "stale" and "1 files under sim changed" in state.line()


@needs_git
def test_a_new_policy_makes_it_stale_and_no_git_makes_it_unknown(repo, monkeypatch):
    folder = _folder_with(repo, prov.provenance({"kind": "comparison"}, repo))
    (repo / "learning" / "policies" / "default.pt").write_bytes(b"policy two")
    state = prov.staleness(folder, repo)
    assert state.status == "stale" and "default.pt changed" in state.line()
    (repo / "learning" / "policies" / "default.pt").write_bytes(b"policy one")
    monkeypatch.setattr(prov, "_git", lambda root, *args: None)
    state = prov.staleness(folder, repo)
    assert state.status == "unknown" and "git is unavailable" in state.line()


@needs_git
def test_reconstructed_records_name_the_summary_commit_and_its_policy(repo):
    folder = repo / "results" / "old"
    folder.mkdir(parents=True)
    (folder / "summary.md").write_text("| a | b |\n")
    _git(repo, "add", ".")
    _git(repo, "commit", "-qm", "a result")
    made = _git(repo, "rev-parse", "HEAD")
    (repo / "learning" / "policies" / "default.pt").write_bytes(b"policy two")
    (folder / "notes.txt").write_text("later\n")  # not its figures: the summary's commit counts
    _git(repo, "add", ".")
    _git(repo, "commit", "-qm", "a new policy")
    record = prov.reconstruct(folder, root=repo)
    assert record["code_commit"] == made and record["reconstructed"] is True
    assert record["policy_digests"] == {prov.DEFAULT_POLICY: prov.digest_bytes(b"policy one")}
    assert prov.write_provenance(folder, record).name == prov.PROVENANCE_FILE
    assert prov.staleness(folder, repo).status == "stale"
    assert prov.reconstruct(repo / "results" / "nothing", root=repo) is None


def test_policy_paths_are_the_configs_or_the_shipped_one():
    assert prov.policy_paths({"kind": "tasks"}) == [prov.DEFAULT_POLICY]
    cfg = {"controllers": [{"checkpoint": "learning/policies/bc.pt"},
                           {"checkpoint": "learning/policies/default.pt"}]}
    assert prov.policy_paths(cfg) == ["learning/policies/bc.pt", "learning/policies/default.pt"]
    assert prov.policy_paths({"kind": "ablation", "bc_checkpoint": ""}) == [prov.CLONE_POLICY]


def test_new_run_folders_record_provenance(tmp_path):
    RunFolder.open(tmp_path / "run", {"kind": "test"})
    record = json.loads((tmp_path / "run" / "config.json").read_text())["provenance"]
    assert record["policy_digests"] == {
        prov.DEFAULT_POLICY: prov.file_digest(prov.ROOT / prov.DEFAULT_POLICY)}
    assert record["code_commit"] == prov.code_commit()
    RunFolder.open(tmp_path / "run", {"kind": "test"})  # resumes under the same config


def test_report_marks_stale_sections_and_stale_lists_them(tmp_path):
    results = tmp_path / "results"
    folder = results / "old"
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({"config": {"kind": "comparison"},
        "provenance": {"code_commit": None, "policy_digests": {prov.DEFAULT_POLICY: "0" * 16},
                       "reconstructed": True}}))
    (folder / "summary.md").write_text("| figure |\n")
    (results / "bare").mkdir()
    text = build_report(results).read_text()
    assert "**STALE**" in text and "default.pt changed" in text and "reconstructed" in text
    r = CliRunner().invoke(app, ["experiment", "stale", "--results", str(results)])
    assert r.exit_code == 0, r.output
    assert "old: stale" in r.output and "bare: unknown" in r.output
    assert "2 result folders: 1 stale, 1 unknown" in r.output
