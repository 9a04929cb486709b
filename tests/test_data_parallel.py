"""Data-parallel training (learning.data_parallel): ranks reduce as one batch, a two-process
update equals the one-process update of the union, and a two-process run resumes exactly."""

import json

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp

from wlm.learning.checkpoint import CheckpointMismatchError, load_checkpoint
from wlm.learning.config import ConfigError
from wlm.learning.data_parallel import Ranks
from wlm.learning.env import EnvConfig
from wlm.learning.networks import NetworkConfig
from wlm.learning.p3o import P3OConfig, make_acppo
from wlm.learning.ppo import PPOConfig
from wlm.learning.train_config import RunConfig, TrainConfig
from wlm.learning.trainer import Trainer

T, N, D, A, K = 6, 8, 10, 3, 3  # the reference batch: N worlds, each rank holds N / 2
NET = NetworkConfig(actor_hidden=(16,), critic_hidden=(16,), init_std=0.3, max_std=0.5)
PPO_CFG = PPOConfig(num_steps_per_env=T, num_learning_epochs=2, num_mini_batches=1,
                    value_bias_init=True, update_normalizer=True, anchor_coef=0.5,
                    learning_rate=1e-3, desired_kl=1e-4)  # a KL far off: the rate moves


def _batch(seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*s, generator=g)  # noqa: E731
    return {"obs": r(T, N, D) * 2 + 1, "actions": r(T, N, A), "log_probs": r(T, N),
            "action_mean": r(T, N, A), "action_std": 0.2 + r(T, N, A).abs(),
            "rewards": r(T, N), "costs": r(T, N, K).abs(),
            "dones": torch.rand(T, N, generator=g) < 0.1, "last_obs": r(N, D)}


def _learner(rows: slice, ranks: Ranks | None = None):
    """A learner whose storage holds the columns `rows` of `_batch()`; returns it updated."""
    torch.manual_seed(1)
    n = len(range(N)[rows])
    alg = make_acppo(D, A, n, NET, PPO_CFG, P3OConfig(thresholds=(0.1,)), ranks=ranks)
    st, data = alg.storage, _batch()
    for name in ("obs", "actions", "log_probs", "action_mean", "action_std", "rewards", "costs",
                 "dones"):
        getattr(st, name)[:] = data[name][:, rows]
    st.step = T
    alg.compute_returns(data["last_obs"][rows])
    alg.update()
    return alg


def _rank_worker(index: int, rendezvous: str, queue) -> None:
    ranks = Ranks.join(index, 2, rendezvous)
    try:
        half = N // 2
        alg = _learner(slice(index * half, (index + 1) * half), ranks)
        x = torch.arange(12.0).reshape(6, 2) * (index + 1)  # the rows of one rank
        mean, std = ranks.mean_std(x, 0)
        stats = ranks.merge_stats({"loss/value": float(index), "perf/update_s": 10.0 + index,
                                   **({"episode/return": 4.0, "episode/count": 3.0}
                                      if index else {})})
        # numpy, not tensors: torch's queue hands tensors over by file descriptor, which is
        # gone once this process ends
        queue.put((index, {k: v.numpy().copy() for k, v in alg.model.state_dict().items()},
                   alg.learning_rate, mean.numpy(), std.numpy(), stats))
    finally:
        ranks.close()


def test_two_ranks_update_as_one_learner_on_the_union_of_their_batches(tmp_path):
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    procs = [ctx.Process(target=_rank_worker, args=(i, str(tmp_path / "meet"), queue))
             for i in range(2)]
    for p in procs:
        p.start()
    results = dict((r[0], r[1:]) for r in (queue.get(timeout=120) for _ in procs))
    for p in procs:
        p.join(30)
        assert p.exitcode == 0
    alone = _learner(slice(0, N))  # one process, every column
    want = alone.model.state_dict()
    (w0, lr0, mean, std, stats0), (w1, lr1, _, _, stats1) = results[0], results[1]
    for name, value in want.items():
        np.testing.assert_array_equal(w0[name], w1[name], err_msg=f"ranks disagree on {name}")
        np.testing.assert_allclose(w0[name], value.numpy(), rtol=1e-4, atol=2e-5, err_msg=name)
    assert lr0 == lr1 == alone.learning_rate != PPO_CFG.learning_rate
    both = torch.cat([torch.arange(12.0).reshape(6, 2) * k for k in (1, 2)])
    np.testing.assert_allclose(mean, both.mean(0).numpy(), rtol=1e-6)
    np.testing.assert_allclose(std, both.std(0).numpy(), rtol=1e-6)
    shared = lambda d: {k: v for k, v in d.items() if not k.startswith("perf/")}  # noqa: E731
    assert shared(stats0) == shared(stats1)
    assert stats0["loss/value"] == 0.5 and stats0["episode/return"] == 4.0  # rank 1's episodes
    assert stats0["episode/count"] == 3.0
    assert stats1["perf/update_s"] == 11.0  # timings stay each rank's own


def _tiny(iterations: int, every: int, **env) -> TrainConfig:
    return TrainConfig(
        run=RunConfig(iterations=iterations, checkpoint_every=every, processes=2),
        env=EnvConfig.from_dict({"n_envs": 4, "n_threads": 1, "episode_length_s": 0.3,
                                 "randomization": "robust", **env}),
        network=NET, ppo=PPOConfig(num_steps_per_env=8, num_mini_batches=2,
                                   num_learning_epochs=1))


def _run(cfg, path, **kw) -> Trainer:
    tr = Trainer(cfg, path, progress=False, **kw)
    try:
        tr.run()
        tr.rank_views = tr.on_every_rank(_rank_view)
    finally:
        tr.close()
    return tr


def _rank_view(trainer: Trainer) -> dict:
    """What a rank holds: its worlds' state and its copy of the networks."""
    return {"state": trainer.env.env.world.state_dict()["state"], "n_envs": trainer.env.num_envs,
            "params": torch.cat([p.detach().reshape(-1) for p in trainer.alg.model.parameters()])}


def test_a_two_process_run_resumes_exactly_and_checkpoints_change_nothing(tmp_path):
    full = _run(_tiny(4, 2), tmp_path / "full")
    rank0, rank1 = full.rank_views
    assert rank0["n_envs"] == rank1["n_envs"] == 2
    assert torch.equal(rank0["params"], rank1["params"])  # one learner
    assert not np.allclose(rank0["state"], rank1["state"])  # each rank its own episodes
    _run(_tiny(2, 2), tmp_path / "part")
    resumed = _run(None, tmp_path / "part", resume=True, iterations=4)
    once = _run(_tiny(4, 4), tmp_path / "once")
    rows = {}
    for name, tr in (("full", full), ("part", resumed), ("once", once)):
        assert tr.alg.iteration == 4
        for a, b in zip(tr.rank_views, full.rank_views):
            assert torch.equal(a["params"], b["params"]), name
            np.testing.assert_array_equal(a["state"], b["state"], err_msg=name)
        lines = (tmp_path / name / "metrics.jsonl").read_text().splitlines()
        rows[name] = [{k: v for k, v in json.loads(x).items() if not k.startswith("perf/")}
                      for x in lines]
    assert rows["full"] == rows["part"] == rows["once"]
    assert [r["iteration"] for r in rows["full"]] == [1, 2, 3, 4]
    # one file holds both ranks; a rank it does not hold is refused by name
    ckpt = tmp_path / "full" / "checkpoints" / "it_000004.pt"
    alg = make_acppo(full.alg.model.obs_dim, full.alg.model.action_dim, 2, NET, full.cfg.ppo,
                     full.cfg.p3o)
    saved = load_checkpoint(ckpt, alg, rank=1)
    np.testing.assert_array_equal(saved["env_state"]["env"]["world"]["state"], rank1["state"])
    with pytest.raises(CheckpointMismatchError, match="holds 2 data-parallel rank"):
        load_checkpoint(ckpt, alg, rank=2)


def _fail_on_rank_one(trainer: Trainer) -> int:
    if trainer.ranks.rank == 1:
        raise ValueError("rank one broke")
    return trainer.ranks.rank


def test_a_failing_follower_is_reported_by_rank_zero_and_an_uneven_split_refused(tmp_path):
    tr = Trainer(_tiny(1, 1), tmp_path / "r", progress=False)
    try:
        with pytest.raises(RuntimeError, match="data-parallel rank failed: ValueError: rank one"):
            tr.on_every_rank(_fail_on_rank_one)
    finally:
        tr.close()
    with pytest.raises(ConfigError, match="n_envs 5 does not split evenly over run.processes 2"):
        _tiny(1, 1, n_envs=5)


def test_a_two_process_run_killed_mid_run_leaves_no_follower_and_resumes_to_the_same_weights(
        tmp_path):
    import signal
    import subprocess
    import sys
    import time

    cfg = _tiny(30, 2)
    cfg_file = tmp_path / "tiny.json"
    cfg_file.write_text(json.dumps(cfg.to_dict()))
    base = [sys.executable, "-c", "from wlm.experiments.cli import main; main()", "train",
            "--name", "k", "--runs-dir", str(tmp_path)]
    proc = subprocess.Popen(base + ["--config", str(cfg_file)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    checkpoints = tmp_path / "k" / "checkpoints"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not list(checkpoints.glob("it_*.pt")):
        time.sleep(0.05)
    children = open(f"/proc/{proc.pid}/task/{proc.pid}/children").read().split()
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert children  # the follower (and multiprocessing's resource tracker)
    deadline = time.monotonic() + 60
    alive = lambda: [c for c in children if _running(int(c))]  # noqa: E731
    while alive() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not alive(), "a follower outlived its killed leader"
    assert not (tmp_path / "k" / "final.pt").exists()  # killed mid-run
    final = subprocess.run(base + ["--resume"], capture_output=True, text=True, timeout=300)
    assert final.returncode == 0, final.stderr[-2000:]
    its = [json.loads(x)["iteration"] for x in (tmp_path / "k" / "metrics.jsonl").read_text()
           .splitlines()]
    assert its == list(range(1, 31))
    straight = _run(cfg, tmp_path / "straight")
    want = straight.alg.model.state_dict()
    got = torch.load(tmp_path / "k" / "final.pt", weights_only=True)["algorithm"]["model"]
    for name, value in want.items():
        assert torch.equal(got[name], value), name


def _running(pid: int) -> bool:
    try:
        state = open(f"/proc/{pid}/stat").read().split(")")[1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"  # a zombie has ended; its parent (killed) never reaped it


def test_train_threads_are_shared_among_the_processes(tmp_path):
    from wlm.experiments.train_cli import build_config

    path = tmp_path / "parallel.json"
    path.write_text(json.dumps(_tiny(1, 1).to_dict()))
    cfg = build_config(path, threads=2)
    assert cfg.run.processes == 2 and cfg.env.n_threads == 1 and cfg.run.update_threads == 1
    every = build_config(path, threads=0)  # every core, shared out when the run starts
    assert every.env.n_threads is None and every.run.update_threads == 0
    assert build_config(path, threads=1, processes=1).env.n_threads == 1
    with pytest.raises(ConfigError, match="--threads 1 gives fewer cores than run.processes 2"):
        build_config(path, threads=1)
