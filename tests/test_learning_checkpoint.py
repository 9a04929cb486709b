"""Checkpoint round trip (identical next actions and training), mismatch errors, export."""

import json
import warnings

import numpy as np
import pytest
import torch

from wlm.learning.checkpoint import (
    CheckpointMismatchError,
    export_policy,
    load_checkpoint,
    load_model,
    read_checkpoint,
    save_checkpoint,
    save_shipped,
)
from wlm.learning.curriculum import RewardCurriculum
from wlm.learning.networks import ActorCritic, NetworkConfig
from wlm.learning.p3o import P3OConfig, make_acppo
from wlm.learning.ppo import PPOConfig
from wlm.robot_description import DEFAULT_SPEC
from wlm.sim.layout import OBS_DIM
from support import run_trainer

D, A, N = OBS_DIM, 12, 16
NET = NetworkConfig(actor_hidden=(32, 16), critic_hidden=(32,), init_std=0.5, max_std=0.8)


def make(seed):
    torch.manual_seed(seed)
    return make_acppo(D, A, N, NET, PPOConfig(num_steps_per_env=4, num_mini_batches=2),
                      P3OConfig())


def train_one(alg, seed):
    g = torch.Generator().manual_seed(seed)
    for _ in range(alg.cfg.num_steps_per_env):
        alg.act(torch.randn(N, D, generator=g) * 3 + 1)
        alg.process_env_step(torch.randn(N, generator=g), torch.rand(N, 3, generator=g),
                             torch.zeros(N, dtype=torch.bool), torch.rand(N, generator=g) < 0.2,
                             final_obs=torch.randn(N, D, generator=g))
    alg.compute_returns(torch.randn(N, D, generator=g))
    return alg.update()


def test_round_trip_gives_identical_next_actions_and_training(tmp_path):
    alg = make(0)
    train_one(alg, 1)
    cur = RewardCurriculum()
    cur.update(1.0)
    env_rng = np.random.default_rng(7)
    env_rng.random(3)
    path = save_checkpoint(tmp_path / "ck" / "model.pt", alg, curriculum=cur,
                           generators={"env": env_rng}, configs={"ppo": {"gamma": 0.99}},
                           extra={"note": "x"})
    assert path.exists() and [p.name for p in path.parent.iterdir()] == ["model.pt"]
    obs = torch.randn(N, D, generator=torch.Generator().manual_seed(5))  # not the global RNG
    a_ref = alg.act(obs)
    e_ref = env_rng.random(4)
    stats_ref = train_one(alg, 2)

    alg2, cur2, rng2 = make(123), RewardCurriculum(), np.random.default_rng(0)
    info = load_checkpoint(path, alg2, curriculum=cur2, generators={"env": rng2})
    assert info["iteration"] == 1 and info["extra"] == {"note": "x"}
    assert info["configs"]["ppo"]["gamma"] == 0.99
    assert cur2.std.tolist() == cur.std.tolist() and cur2.level == 1
    assert torch.equal(alg2.act(obs), a_ref)  # same weights, normaliser and torch RNG
    assert np.array_equal(rng2.random(4), e_ref)
    stats2 = train_one(alg2, 2)  # optimiser state and learning rate came back too
    assert stats2["loss/value"] == pytest.approx(stats_ref["loss/value"], rel=1e-6)
    for p1, p2 in zip(alg.model.parameters(), alg2.model.parameters()):
        torch.testing.assert_close(p1, p2)


def test_a_shipped_copy_keeps_the_networks_and_drops_the_resume_state(tmp_path):
    alg = make(0)
    alg.set_anchor()
    train_one(alg, 1)
    full = save_checkpoint(tmp_path / "full.pt", alg, configs={"ppo": {"gamma": 0.99}})
    shipped = save_shipped(full, tmp_path / "shipped.pt")
    assert shipped.stat().st_size < 0.6 * full.stat().st_size
    blob = read_checkpoint(shipped)
    assert "optimizer" not in blob["algorithm"] and "anchor_actor" not in blob["algorithm"]
    assert blob["configs"] == {"ppo": {"gamma": 0.99}}
    obs = torch.randn(N, D, generator=torch.Generator().manual_seed(5))
    ref = load_model(full, make(1).model).act_inference(obs)
    assert torch.equal(load_model(shipped, make(2).model).act_inference(obs), ref)


def test_the_shipped_policies_carry_no_resume_state():
    from wlm.learning.policy import POLICY_DIR

    for name in ("default.pt", "bc.pt"):
        assert "optimizer" not in read_checkpoint(POLICY_DIR / name)["algorithm"], name


def test_mismatches_are_refused_clearly(tmp_path):
    alg = make(0)
    path = save_checkpoint(tmp_path / "m.pt", alg, spec_hash="0123456789abcdef")
    with pytest.raises(CheckpointMismatchError,
                       match=f"spec hash 0123456789abcdef \\(checkpoint\\) != {DEFAULT_SPEC.hash()}"):
        load_checkpoint(path, make(1))
    path = save_checkpoint(tmp_path / "m.pt", alg)
    torch.manual_seed(0)
    wrong = make_acppo(45, A, N, NET, PPOConfig(num_steps_per_env=4), P3OConfig())
    with pytest.raises(CheckpointMismatchError, match=f"obs_dim {OBS_DIM} \\(checkpoint\\) != 45"):
        load_checkpoint(path, wrong)
    with pytest.raises(CheckpointMismatchError, match="num_cost_heads 3 \\(checkpoint\\) != 0"):
        load_model(path, ActorCritic(D, A, 0, NET))
    assert isinstance(load_model(path, ActorCritic(D, A, 3, NET)), ActorCritic)


def test_exported_policy_matches_and_carries_meta(tmp_path):
    alg = make(0)
    train_one(alg, 1)  # non-trivial normaliser statistics
    assert alg.model.normalizer.count.item() > 0
    path = export_policy(alg.model, tmp_path / "policy.pt")
    extra = {"meta.json": ""}
    with warnings.catch_warnings():  # torch 2.13 deprecates torch.jit
        warnings.simplefilter("ignore", DeprecationWarning)
        policy = torch.jit.load(str(path), _extra_files=extra)
    meta = json.loads(extra["meta.json"])
    assert meta == {"obs_dim": D, "action_dim": A, "spec_hash": DEFAULT_SPEC.hash()}
    obs = torch.randn(7, D) * 3 + 1
    with torch.no_grad():
        torch.testing.assert_close(policy(obs), alg.model.act_inference(obs))


def test_trainer_resumes_the_kernel_sharpening_and_applies_it_to_the_env(tmp_path):
    from wlm.learning.env import EnvConfig
    from wlm.learning.train_config import RunConfig, TrainConfig
    from wlm.learning.trainer import Trainer

    def cfg(iterations):
        # a fraction this low sharpens at every update: k = 5 * 2^iterations
        env = EnvConfig.from_dict({"n_envs": 4, "n_threads": 1, "episode_length_s": 0.3,
                                   "kernel_sharpening": {"enabled": True, "factor": 2.0,
                                                         "reward_fraction": 0.01,
                                                         "cooldown_updates": 0}})
        return TrainConfig(run=RunConfig(iterations=iterations, checkpoint_every=2), env=env,
                           network=NetworkConfig(actor_hidden=(16,), critic_hidden=(16,)),
                           ppo=PPOConfig(num_steps_per_env=4, num_mini_batches=2,
                                         num_learning_epochs=1))

    full = run_trainer(cfg(4), tmp_path / "full")
    assert full.kernel_sharpening.k == {"gripper_pos_tracking": 80.0}
    run_trainer(cfg(2), tmp_path / "part")
    resumed = Trainer(None, tmp_path / "part", resume=True, iterations=4, progress=False)
    try:
        # restored from the checkpoint and set on the env's reward set before any step
        assert resumed.kernel_sharpening.k == {"gripper_pos_tracking": 20.0}
        assert resumed.env.env.rewards.kernel_k["gripper_pos_tracking"] == 20.0
        resumed.run()
    finally:
        resumed.close()
    assert resumed.kernel_sharpening.state_dict() == full.kernel_sharpening.state_dict()
    assert resumed.env.env.rewards.kernel_k["gripper_pos_tracking"] == 80.0
    rows = [json.loads(x) for x in (tmp_path / "full" / "metrics.jsonl").read_text().splitlines()]
    assert [r["sharpening/gripper_pos_tracking_k"] for r in rows] == [10.0, 20.0, 40.0, 80.0]
    # off by default: no sharpening object, the config's width stays
    plain = Trainer(TrainConfig(run=RunConfig(iterations=0), env=EnvConfig(n_envs=4, n_threads=1)),
                    tmp_path / "plain", progress=False)
    try:
        assert plain.kernel_sharpening is None
        assert plain.env.env.rewards.kernel_k["gripper_pos_tracking"] == 5.0
    finally:
        plain.close()
