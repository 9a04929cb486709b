"""What a result folder was made with (code commit, policy digests), and whether it is stale.

A run folder records this in its config.json under "provenance" (experiments/run_folder.py);
folders of another kind (a training run's record, a benchmark's JSON) in provenance.json. A
result is *stale* when a policy it used has another digest now, or when files under the
packages it depends on changed between its commit and HEAD. Without git, or without a record,
its status is "unknown": a report, never a gate.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]  # the checkout (or the installed package)
PROVENANCE_FILE = "provenance.json"
PROSE_SUFFIXES = (".md",)
DEFAULT_POLICY = "learning/policies/default.pt"
CLONE_POLICY = "learning/policies/bc.pt"
DIGEST_CHARS = 16  # of the sha256 hex digest
# what each kind of experiment runs: the controllers, the worlds they run in and the robot
ALL_PACKAGES = ("robot_description", "sim", "tasks", "wbc", "learning", "hybrid")
DEPENDS_ON = {
    "ablation": ("robot_description", "sim", "wbc", "learning"),  # training, the WBC as expert
}


def _git(root: Path, *args: str) -> subprocess.CompletedProcess | None:
    """`git args` in `root`; None when git is missing or `root` is not a repository."""
    # an installed package is no checkout: git would answer for any repository around it
    if not (root / ".git").exists():
        return None
    try:
        proc = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True,
                              timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        return None
    if proc.returncode == 128 or "not a git repository" in proc.stderr:
        return None
    return proc


def code_commit(root: Path = ROOT) -> str | None:
    proc = _git(root, "rev-parse", "HEAD")
    return proc.stdout.strip() if proc is not None and proc.returncode == 0 else None


def digest_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:DIGEST_CHARS]


def file_digest(path: Path) -> str | None:
    try:
        return digest_bytes(Path(path).read_bytes())
    except OSError:
        return None


def policy_paths(config: dict) -> list[str]:
    """The policy files a config names (its `.pt` values, anywhere in it); none: the shipped
    policy, which every controller other than the WBC loads by default."""
    found: list[str] = []

    def walk(node, key=""):
        if isinstance(node, dict):
            for k, v in node.items():
                walk(v, k)
        elif isinstance(node, list):
            for v in node:
                walk(v, key)
        elif isinstance(node, str):
            if node.endswith(".pt"):
                found.append(node)
            elif key == "bc_checkpoint" and node == "":  # the ablations' "" is the shipped clone
                found.append(CLONE_POLICY)

    walk(config)
    return sorted(set(found)) or [DEFAULT_POLICY]


def depends_on(config: dict) -> list[str]:
    return list(DEPENDS_ON.get(config.get("kind", ""), ALL_PACKAGES))


def provenance(config: dict, root: Path = ROOT) -> dict:
    """The record of a run starting now from the checkout at `root`."""
    paths = depends_on(config)
    commit = code_commit(root)
    status = _git(root, "status", "--porcelain", "--", *paths) if commit else None
    return {
        "code_commit": commit,
        # uncommitted edits under the packages it runs: the commit alone does not name the code
        "code_dirty": bool(status.stdout.strip()) if status is not None else None,
        "policy_digests": {p: file_digest(root / p) for p in policy_paths(config)},
        "depends_on": paths,
        "reconstructed": False,
    }


def read_provenance(folder: Path) -> dict | None:
    for name, key in (("config.json", "provenance"), (PROVENANCE_FILE, None)):
        try:
            data = json.loads((folder / name).read_text())
        except (OSError, ValueError):
            continue
        record = data.get(key) if key else data
        if isinstance(record, dict) and "code_commit" in record:
            return record
    return None


@dataclass
class Staleness:
    status: str  # "current", "stale" or "unknown"
    reasons: list[str] = field(default_factory=list)
    record: dict | None = None

    def line(self) -> str:
        return self.status + (": " + "; ".join(self.reasons) if self.reasons else "")


def staleness(folder: Path, root: Path = ROOT) -> Staleness:
    record = read_provenance(folder)
    if record is None:
        return Staleness("unknown", ["no code commit or policy digest recorded"])
    reasons, unknown = [], []
    for path, recorded in sorted((record.get("policy_digests") or {}).items()):
        now = file_digest(root / path)
        if now is None:
            reasons.append(f"{path} is gone")
        elif recorded != now:
            reasons.append(f"{path} changed ({recorded} then, {now} now)")
    commit = record.get("code_commit")
    paths = record.get("depends_on") or list(ALL_PACKAGES)
    proc = _git(root, "diff", "--name-only", commit, "HEAD", "--", *paths) if commit else None
    if not commit:
        unknown.append("no code commit recorded")
    elif proc is None:
        unknown.append("git is unavailable")
    elif proc.returncode != 0:
        unknown.append(f"commit {commit[:10]} is not in this repository")
    elif any(not p.endswith(PROSE_SUFFIXES) for p in proc.stdout.split()):
        # prose beside the code (a README) cannot change a figure
        changed = [p for p in proc.stdout.split() if not p.endswith(PROSE_SUFFIXES)]
        tops = sorted({p.split("/", 1)[0] for p in changed})
        reasons.append(f"{len(changed)} files under {', '.join(tops)} changed since "
                       f"{commit[:10]}")
    if reasons:
        return Staleness("stale", reasons + unknown, record)
    return Staleness("unknown" if unknown else "current", unknown, record)


def result_folders(results: Path) -> list[Path]:
    return sorted(p for p in results.iterdir() if p.is_dir()) if results.is_dir() else []


def stale_report(results: Path, root: Path = ROOT) -> list[tuple[Path, Staleness]]:
    return [(f, staleness(f, root)) for f in result_folders(results)]


def reconstruct(folder: Path, policies: list[str] | None = None,
                packages: list[str] | None = None, root: Path = ROOT) -> dict | None:
    """A record for a folder made before folders recorded one, from git history: the commit that
    last changed its figures (its summary.md, else any of its files but the records), and the
    digests the policies had at that commit. None when the folder is not committed."""
    rel = folder.resolve().relative_to(root.resolve()).as_posix()
    summary = f"{rel}/summary.md"
    tracked = _git(root, "ls-files", "--error-unmatch", summary)
    spec = [summary] if tracked is not None and tracked.returncode == 0 else [
        rel, f":(exclude){rel}/config.json", f":(exclude){rel}/{PROVENANCE_FILE}"]
    log = _git(root, "log", "-1", "--format=%H", "--", *spec)
    commit = log.stdout.strip() if log is not None and log.returncode == 0 else ""
    if not commit:
        return None
    if policies is None:
        try:
            config = json.loads((folder / "config.json").read_text()).get("config", {})
        except (OSError, ValueError):
            config = {}
        policies, packages = policy_paths(config), packages or depends_on(config)
    digests = {}
    for path in policies:
        try:
            blob = subprocess.run(["git", "show", f"{commit}:{path}"], cwd=root,
                                  capture_output=True, timeout=60)
        except (OSError, subprocess.TimeoutExpired):
            blob = None
        digests[path] = digest_bytes(blob.stdout) if blob and blob.returncode == 0 else None
    return {"code_commit": commit, "code_dirty": None, "policy_digests": digests,
            "depends_on": list(packages or ALL_PACKAGES), "reconstructed": True,
            "reconstructed_from": f"the last commit of {spec[0]}"}


def write_provenance(folder: Path, record: dict) -> Path:
    """Into a run folder's config.json (beside its config), else into provenance.json."""
    from wlm.learning.atomic_files import atomic_write_text

    cfg = folder / "config.json"
    try:
        meta = json.loads(cfg.read_text())
    except (OSError, ValueError):
        meta = None
    if isinstance(meta, dict) and "config" in meta:
        meta["provenance"] = record
        atomic_write_text(cfg, json.dumps(meta, indent=2))  # as RunFolder writes it
        return cfg
    target = folder / PROVENANCE_FILE
    atomic_write_text(target, json.dumps(record, indent=2) + "\n")
    return target
