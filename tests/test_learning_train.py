"""`wlm train`'s trainer on the real env: runs and logs, identical resume, NaN stop with the last
good checkpoint kept, init from a cloned actor, config and checkpoint errors."""

import json

import numpy as np
import pytest
import torch

from wlm.learning.action_scaling import ActionScaling

from wlm.learning.checkpoint import CheckpointMismatchError, save_checkpoint
from wlm.learning.config import ConfigError, read_config_file, to_dict
from wlm.learning.env import EnvConfig
from wlm.learning.networks import ActorCritic, NetworkConfig
from wlm.learning.ppo import PPOConfig
from wlm.learning.actor_init import init_actor_from
from wlm.learning.guarded_env import TrainingDiverged
from wlm.learning.train_config import RunConfig, TrainConfig
from wlm.learning.trainer import Trainer
from wlm.robot_description import DEFAULT_SPEC
from wlm.sim.layout import OBS_DIM
from support import run_trainer

NET = NetworkConfig(actor_hidden=(32,), critic_hidden=(32,), init_std=0.3, max_std=0.5)


def tiny(algo="acppo", iterations=2, every=1, env=None, **run):
    return TrainConfig(run=RunConfig(algo=algo, iterations=iterations, checkpoint_every=every,
                                     **run),
                       env=EnvConfig.from_dict({"n_envs": 4, "n_threads": 1,
                                                "episode_length_s": 0.3, **(env or {})}),
                       network=NET,
                       ppo=PPOConfig(num_steps_per_env=8, num_mini_batches=2,
                                     num_learning_epochs=1))


@pytest.mark.parametrize("algo", ["acppo", "ppo"])
def test_a_few_iterations_run_log_checkpoint_and_export(tmp_path, algo):
    tr = run_trainer(tiny(algo), tmp_path / "r")
    rows = [json.loads(x) for x in (tmp_path / "r" / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2]
    keys = set(rows[-1])
    for k in ("reward/lin_vel_tracking", "reward/gripper_pos_tracking", "cost/arm_joint_limit",
              "cost/arm_centroid_distance", "cost/arm_contact_force", "curriculum/level",
              "policy/std/l_wheel", "policy/std_mean", "loss/value", "perf/env_steps_per_s",
              "perf/sim_share", "perf/learn_share"):
        assert k in keys, k
    assert ("loss/cost_value" in keys) == (algo == "acppo")
    assert (tr.alg.model.cost_critic is None) == (algo == "ppo")
    assert list((tmp_path / "r" / "tb").glob("events.out.tfevents.*"))
    assert [p.name for p in tr.checkpoints()] == ["it_000001.pt", "it_000002.pt"]
    assert (tmp_path / "r" / "policy.ts").is_file() and (tmp_path / "r" / "final.pt").is_file()
    assert 0 < rows[-1]["perf/sim_share"] < 1


def _next_actions(tr):
    obs = torch.as_tensor(np.random.default_rng(0).normal(size=(5, OBS_DIM)), dtype=torch.float32)
    with torch.no_grad():
        return tr.alg.model.act_inference(obs)


# randomised worlds with a level curriculum that rises on every update (max_reward 0)
ROBUST_RISING = {"randomization": "robust",
                 "randomization_curriculum": {"enabled": True, "start": 0.25, "step": 0.25,
                                              "max_reward": 0.0, "cooldown_updates": 0}}


@pytest.mark.parametrize("env", [None, ROBUST_RISING], ids=["nominal", "randomised"])
def test_resume_continues_identically(tmp_path, env):
    full = run_trainer(tiny(iterations=4, every=2, env=env), tmp_path / "full")
    part = run_trainer(tiny(iterations=2, every=2, env=env), tmp_path / "part")
    resumed = run_trainer(None, tmp_path / "part", resume=True, iterations=4)
    assert resumed.alg.iteration == 4
    for a, b in zip(full.alg.model.state_dict().values(), resumed.alg.model.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert torch.equal(_next_actions(full), _next_actions(resumed))
    assert full.curriculum.state_dict() == resumed.curriculum.state_dict()
    assert part.alg.iteration == 2
    f_rows = (tmp_path / "full" / "metrics.jsonl").read_text().splitlines()
    p_rows = (tmp_path / "part" / "metrics.jsonl").read_text().splitlines()
    drop = ("perf/",)

    def clean(r):
        return {k: v for k, v in json.loads(r).items() if not k.startswith(drop)}

    assert [clean(r) for r in f_rows] == [clean(r) for r in p_rows]
    # checkpointing changes nothing: the same run with a single checkpoint at the end
    once = run_trainer(tiny(iterations=4, every=4, env=env), tmp_path / "once")
    for a, b in zip(full.alg.model.state_dict().values(), once.alg.model.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    o_rows = (tmp_path / "once" / "metrics.jsonl").read_text().splitlines()
    assert [clean(r) for r in f_rows] == [clean(r) for r in o_rows]
    if env is not None:
        levels = [json.loads(r)["randomization/level"] for r in f_rows]
        assert levels == [0.25, 0.5, 0.75, 1.0]  # logged before each raise
        assert resumed.env.env.randomizer.level == full.env.env.randomizer.level == 1.0
    with pytest.raises(FileExistsError, match="--resume"):
        Trainer(tiny(), tmp_path / "full", progress=False)


def test_nan_observation_stops_cleanly_and_keeps_the_last_good_checkpoint(tmp_path):
    tr = Trainer(tiny(iterations=5, every=2), tmp_path / "nan", progress=False)
    inner = tr.env.env
    real_step = inner.step
    calls = {"n": 0}

    def poisoned(actions):
        obs, rew, term, trunc, info = real_step(actions)
        calls["n"] += 1
        if calls["n"] > 3 * 8:  # during iteration 4
            obs = obs.copy()
            obs[1, 5] = np.nan
        return obs, rew, term, trunc, info

    inner.step = poisoned
    with pytest.raises(TrainingDiverged, match=r"non-finite observation .* iteration 4, env\(s\) "
                       r"\[1\] in fields \['base_ang_vel_body'\].*last good checkpoint: .*"
                       r"it_000002.pt \(kept\)"):
        tr.run()
    tr.close()
    assert [p.name for p in tr.checkpoints()] == ["it_000002.pt"]
    resumed = Trainer(None, tmp_path / "nan", resume=True, progress=False)
    assert resumed.alg.iteration == 2
    resumed.close()


def test_nan_loss_stops(tmp_path):
    tr = Trainer(tiny(iterations=3, every=1), tmp_path / "nanloss", progress=False)
    real_update = tr.alg.update

    def bad_update():
        stats = real_update()
        if tr.alg.iteration == 2:
            with torch.no_grad():
                next(tr.alg.model.critic.parameters()).fill_(float("nan"))
            stats["loss/value"] = float("nan")
        return stats

    tr.alg.update = bad_update
    with pytest.raises(TrainingDiverged, match=r"non-finite stats \['loss/value'\] after update "
                       r"2.*it_000001.pt"):
        tr.run()
    tr.close()


def test_init_from_a_cloned_actor_and_mismatches(tmp_path):
    src = ActorCritic(OBS_DIM, 12, 3, NET)
    with torch.no_grad():
        src.normalizer.mean.fill_(0.5)
        src.actor.log_std.fill_(np.log(0.4))

    class Holder:  # what save_checkpoint needs
        model = src

        def state_dict(self):
            return {"model": src.state_dict(), "optimizer": None, "iteration": 0,
                    "learning_rate": 0.0}

    ck = save_checkpoint(tmp_path / "bc.pt", Holder(),
                         configs={"network": {"actor_hidden": [32]},
                                  "action": to_dict(ActionScaling())})
    dst = ActorCritic(OBS_DIM, 12, 0, NET)  # plain PPO: no cost heads, still takes the actor
    init_actor_from(dst, ck, init_std=0.05)
    obs = torch.randn(3, OBS_DIM)
    with torch.no_grad():
        torch.testing.assert_close(dst.act_inference(obs), src.act_inference(obs))
    torch.testing.assert_close(dst.actor.std, torch.full((12,), 0.05))
    other = ActorCritic(OBS_DIM, 12, 3, NetworkConfig(actor_hidden=(16,), critic_hidden=(8,)))
    with pytest.raises(CheckpointMismatchError, match="actor architecture differs"):
        init_actor_from(other, ck)
    old = save_checkpoint(tmp_path / "old.pt", Holder(), configs={"action": {"arm_scale": 1.0}})
    with pytest.raises(CheckpointMismatchError, match="arm_reference='ready'.*set env.action"):
        init_actor_from(dst, old, scaling=ActionScaling())  # absolute targets into a relative run
    bad = save_checkpoint(tmp_path / "other.pt", Holder(), spec_hash="0" * 16)
    with pytest.raises(CheckpointMismatchError, match=f"spec hash 0+ .* != {DEFAULT_SPEC.hash()}"):
        init_actor_from(dst, bad)
    # the trainer wires it in (and the actor stays frozen while the critics warm up)
    cfg = tiny(iterations=2, init_from=str(ck), init_std=0.05)
    cfg = cfg.replace(ppo={"update_normalizer": False, "freeze_actor_iterations": 2})
    tr = run_trainer(cfg, tmp_path / "ft")
    assert tr.alg.model.normalizer.mean[0].item() == pytest.approx(0.5)  # kept frozen
    with torch.no_grad():  # actor frozen while the critics warm up
        torch.testing.assert_close(tr.alg.model.act_inference(obs), src.act_inference(obs))
    assert [h["policy/actor_frozen"] for h in tr.history] == [1.0, 1.0]


def test_config_files_are_strict(tmp_path):
    with pytest.raises(ConfigError, match="unknown key\\(s\\) 'clip_parm'"):
        TrainConfig.from_dict({"ppo": {"clip_parm": 0.1}})
    with pytest.raises(ConfigError, match="unknown key\\(s\\) 'rewardz'"):
        TrainConfig.from_dict({"rewardz": {}})
    with pytest.raises(ConfigError, match="run.algo"):
        TrainConfig.from_dict({"run": {"algo": "sac"}})
    f = tmp_path / "c.yaml"
    f.write_text("run:\n  iterations: 7\nenv:\n  n_envs: 8\nnetwork:\n  actor_hidden: [16]\n")
    cfg = TrainConfig.from_dict(read_config_file(f))
    assert cfg.run.iterations == 7 and cfg.env.n_envs == 8 and cfg.network.actor_hidden == (16,)
    with pytest.raises(ConfigError, match="not found"):
        read_config_file(tmp_path / "missing.json")


def test_resume_cuts_metrics_back_and_skips_an_unreadable_checkpoint(tmp_path):
    path = tmp_path / "run"
    run_trainer(tiny(iterations=3, every=1), path)
    metrics = path / "metrics.jsonl"
    # a kill after iteration 3's metrics and during a later write: lines past the checkpoint
    # and a half-written line
    with open(metrics, "a") as f:
        f.write(json.dumps({"iteration": 4, "x": 1.0}) + "\n" + '{"iteration": 5, "x"')
    ckpts = sorted((path / "checkpoints").glob("it_*.pt"))
    ckpts[-1].write_bytes(b"not a checkpoint")  # the newest one damaged
    resumed = run_trainer(None, path, resume=True, iterations=4)
    assert resumed.alg.iteration == 4
    rows = [json.loads(line) for line in metrics.read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2, 3, 4]
    assert (path / "checkpoints" / (ckpts[-1].name + ".corrupt")).exists()


def test_a_run_stopped_before_its_first_checkpoint_resumes_from_its_saved_config(tmp_path):
    path = tmp_path / "r"
    run_trainer(tiny(iterations=2, every=1), path)
    for ck in (path / "checkpoints").glob("it_*.pt"):
        ck.unlink()  # as if killed after iteration 1's metrics line, before its checkpoint
    (path / "metrics.jsonl").write_text(json.dumps({"iteration": 1, "x": 1.0}) + "\n")
    said = []
    resumed = run_trainer(None, path, resume=True, echo=said.append)
    assert resumed.alg.iteration == 2 and any("before its first checkpoint" in s for s in said)
    rows = [json.loads(line) for line in (path / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2] and "x" not in rows[0]
    with pytest.raises(FileNotFoundError, match="no run"):
        Trainer(None, tmp_path / "none", resume=True)


def test_train_survives_kill_9_at_random_moments(tmp_path):
    """`wlm train` killed with SIGKILL several times and resumed: every iteration's metrics line
    exactly once, in order, and the run finishes."""
    import signal
    import subprocess
    import sys
    import time

    cfg = tiny(iterations=12, every=1)
    cfg_file = tmp_path / "tiny.json"
    cfg_file.write_text(json.dumps(cfg.to_dict()))
    base = [sys.executable, "-c", "from wlm.experiments.cli import main; main()", "train",
            "--name", "k", "--runs-dir", str(tmp_path)]
    fresh = ["--config", str(cfg_file)]
    rng = np.random.default_rng(0)
    metrics = tmp_path / "k" / "metrics.jsonl"
    for _ in range(3):
        started = (tmp_path / "k" / "checkpoints").is_dir()
        proc = subprocess.Popen(base + (["--resume"] if started else fresh), stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        # wait until training is under way (a metrics line beyond what is there), then a bit
        start = len(metrics.read_text().splitlines()) if metrics.exists() else 0
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if metrics.exists() and len(metrics.read_text().splitlines()) > start:
                break
            time.sleep(0.05)
        time.sleep(float(rng.uniform(0.0, 0.6)))
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
        proc.wait()
    final = subprocess.run(base + ["--resume"], capture_output=True, text=True, timeout=300)
    assert final.returncode == 0, final.stderr[-2000:]
    its = [json.loads(line)["iteration"] for line in metrics.read_text().splitlines()]
    assert its == list(range(1, 13))


def test_the_learners_batch_work_runs_on_the_update_threads_and_the_collect_on_one(tmp_path):
    """The critics' pass over the rollout and the update get `update_threads`; the steps of the
    collect (the actor beside the physics threads) keep `torch_threads`."""
    tr = Trainer(tiny(iterations=1, torch_threads=1, update_threads=2), tmp_path / "r",
                 progress=False)
    seen = {"act": set(), "returns": set(), "update": set()}

    def spy(name, f):
        def wrapped(*a, **k):
            seen[name].add(torch.get_num_threads())
            return f(*a, **k)
        return wrapped

    try:
        tr.alg.act = spy("act", tr.alg.act)
        tr.alg.compute_returns = spy("returns", tr.alg.compute_returns)
        tr.alg.update = spy("update", tr.alg.update)
        tr.iteration()
        assert seen == {"act": {1}, "returns": {2}, "update": {2}}
        assert torch.get_num_threads() == 1  # the collect's setting is back afterwards
    finally:
        tr.close()
