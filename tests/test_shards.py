"""Seeded shards: the same episodes on every backend (in-process, local processes, a local Ray
with two workers), scores that join over worlds, and a killed run that resumes exactly."""

import os
import signal
import subprocess
import sys
import time
from dataclasses import fields

import numpy as np
import pytest

from wlm.experiments import evaluate as ev
from wlm.experiments.evaluate import ShardingConfig, evaluate, protocol_shards
from wlm.experiments.shards import Backend, ShardStore, ShardStoreError, shard_seed, split
from wlm.sim import SimConfig, make_world
from wlm.sim.metrics import Scores, figures, join_stats, score
from wlm.sim.protocol import ProtocolConfig, Trace, run_protocol

ray = pytest.importorskip("ray", reason="the cluster extra (pip install -e '.[cluster]')")
RAY2 = Backend(workers=2, ray="local")


def test_shard_seeds_keep_shard_zero_and_never_repeat():
    assert shard_seed(7, 0) == 7
    seeds = {shard_seed(s, k) for s in range(4) for k in range(1, 50)}
    assert len(seeds) == 4 * 49 and not seeds & set(range(4))
    assert split(10, 4) == [4, 4, 2] and split(3, 8) == [3]
    with pytest.raises(ValueError):
        split(0, 4)
    shards = protocol_shards(ProtocolConfig(repetitions=300, seed=2), 128)
    assert [c.repetitions for c in shards] == [128, 128, 44] and shards[0].seed == 2


def test_store_round_trips_and_refuses_another_job(tmp_path):
    store = ShardStore(tmp_path / "p", {"a": 1})
    store.write(3, {"x": np.arange(3)})
    assert store.done() == {3}
    np.testing.assert_array_equal(ShardStore(tmp_path / "p", {"a": 1}).read(3)["x"], np.arange(3))
    with pytest.raises(ShardStoreError, match="a"):
        ShardStore(tmp_path / "p", {"a": 2})


def test_controller_counters_join_as_one_run():
    a = {"qp_failed": 2, "fallback_fraction": 0.5, "trips": {"tilt": 1}, "events": [1]}
    b = {"qp_failed": 3, "fallback_fraction": 0.0, "trips": {"tilt": 2, "slip": 4}, "events": [2]}
    out = join_stats([a, b], [1, 3])
    assert out == {"qp_failed": 5, "fallback_fraction": 0.125, "trips": {"tilt": 3, "slip": 4},
                   "events": [1, 2]}


def _worlds(trace: Trace, idx: np.ndarray) -> Trace:
    """The trace of some of its worlds."""
    out = {}
    for f in fields(Trace):
        v = getattr(trace, f.name)
        if f.name == "case":
            v = v[idx]
        elif isinstance(v, np.ndarray) and v.ndim >= 2:
            v = v[:, idx]
        out[f.name] = v
    return Trace(**out)


def test_scores_of_parts_join_to_the_whole_run():
    cfg = ProtocolConfig(repetitions=2, steps=80, seed=3)
    with make_world(SimConfig(n_envs=cfg.n_envs, seed=3)) as world:
        trace = run_protocol(world, ev.build_controller("policy", cfg.n_envs), cfg)
    whole = figures(score(trace))
    parts = [score(_worlds(trace, np.arange(0, 2))), score(_worlds(trace, np.arange(2, 6)))]
    joined = figures(Scores.join(parts))
    for key, value in whole.items():  # counters are the whole run's in each part here
        if "control_time" not in key and not key.startswith("controller_"):
            np.testing.assert_allclose(joined[key], value, rtol=1e-12, err_msg=key)


@pytest.fixture(scope="module")
def inline_run():
    sharding = ShardingConfig(episodes_per_shard=1, backend=Backend(workers=1))
    return evaluate("policy", repetitions=3, steps=40, seed=4, progress=False, sharding=sharding)


@pytest.mark.parametrize("backend", [Backend(workers=2), RAY2], ids=["processes", "ray"])
def test_every_backend_gives_the_same_episodes(inline_run, backend):
    summary, episodes = evaluate("policy", repetitions=3, steps=40, seed=4, progress=False,
                                 sharding=ShardingConfig(1, backend))
    ref_summary, ref = inline_run
    for key in ref:
        np.testing.assert_array_equal(episodes[key], ref[key], err_msg=key)
    assert summary["falls_pct"] == ref_summary["falls_pct"] and summary["episodes"] == 9


def test_generate_through_ray_equals_the_local_path(tmp_path):
    from wlm.experiments.generate import GenerateConfig, generate
    from wlm.learning.dataset import read_demos

    cfg = GenerateConfig(episodes=4, steps=12, envs_per_shard=2, seed=5)
    generate(cfg, tmp_path / "local.h5", workers=1, echo=lambda *_: None)
    generate(cfg, tmp_path / "ray.h5", echo=lambda *_: None, backend=RAY2)
    (local, _), (remote, _) = read_demos(tmp_path / "local.h5"), read_demos(tmp_path / "ray.h5")
    assert [len(d) for d in local] == [len(d) for d in remote]
    for a, b in zip(local, remote):  # the WBC's vectorised kernels differ at ~1e-12 by process
        np.testing.assert_allclose(a.actions, b.actions, atol=1e-6)
        np.testing.assert_allclose(a.states, b.states, atol=1e-6)


def test_a_killed_ray_run_resumes_with_nothing_lost_or_repeated(tmp_path, monkeypatch):
    out = tmp_path / "eval.csv"
    parts = out.with_name(out.name + ".parts")
    args = ["eval", "-c", "policy", "-n", "6", "--steps", "40", "--seed", "4",
            "--episodes-per-shard", "1", "--ray", "--workers", "2", "-o", str(out), "--json"]
    code = "import sys; from wlm.experiments.cli import main; sys.argv[0] = 'wlm'; main()"
    proc = subprocess.Popen([sys.executable, "-c", code, *args], start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env={**os.environ, "PYTHONPATH": os.getcwd()})
    try:
        deadline = time.monotonic() + 120
        while len(list(parts.glob("0*.npz"))) < 2 and time.monotonic() < deadline:
            assert proc.poll() is None, "the run ended before it could be killed"
            time.sleep(0.1)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the driver and its Ray, all at once
        proc.wait()
    kept = {p.name: p.stat().st_mtime_ns for p in parts.glob("0*.npz")}
    assert len(kept) >= 2 and not out.exists()

    ran = []
    real = ev.shard_scores

    def counting(*a):
        ran.append(a[2].seed)
        return real(*a)

    monkeypatch.setattr(ev, "shard_scores", counting)
    sharding = ShardingConfig(1, Backend(workers=1))
    _, resumed = evaluate("policy", repetitions=6, steps=40, seed=4, progress=False,
                          sharding=sharding, parts=parts)
    assert len(ran) == 6 - len(kept)  # only the missing shards ran
    assert {p.name: p.stat().st_mtime_ns for p in parts.glob("0*.npz") if p.name in kept} == kept
    monkeypatch.setattr(ev, "shard_scores", real)
    _, reference = evaluate("policy", repetitions=6, steps=40, seed=4, progress=False,
                            sharding=sharding)
    assert len(resumed["fell"]) == 18
    for key in reference:
        np.testing.assert_array_equal(resumed[key], reference[key], err_msg=key)


def test_bench_shards_reports_wall_and_speedup_per_worker_count():
    from wlm.experiments.shard_benchmark import run

    out = run("policy", shards=2, episodes_per_shard=1, steps=5, workers=(1, 2), repeats=1,
              ray=False)
    assert set(out["wall_s"]) == {"1", "2"} and out["speedup_median"]["1"] == 1.0
    assert all(len(v) == 1 and v[0] > 0 for v in out["wall_s"].values())
