"""Behaviour cloning: held-out loss falls on a short run, demo-wise split, dataset errors, DAgger
aggregation with relabelled states."""

import h5py
import numpy as np
import pytest
import torch

from wlm.learning.bc import (BCConfig, BehaviorCloning, DaggerConfig, RolloutConfig, Transitions,
                             collect, policy_action_fn, run_dagger, split_by_demo)
from wlm.learning.bc_pipeline import load_dataset
from wlm.learning.dataset import DatasetError, Demo, merge_shards, write_shard
from wlm.learning.action_scaling import ActionScaling
from wlm.learning.networks import ActorCritic, NetworkConfig
from wlm.robot_description import DEFAULT_SPEC
from wlm.sim.layout import OBS_DIM

NET = NetworkConfig(actor_hidden=(64, 64), critic_hidden=(16,), init_std=0.1)


def _expert_dataset(path, n_demos=12, T=40, seed=0, spec_hash=None):
    """Demos whose physical actions are a fixed smooth function of the observation."""
    rng = np.random.default_rng(seed)
    W = rng.normal(size=(OBS_DIM, 12)) * 0.3
    scaling = ActionScaling()
    demos = []
    for _ in range(n_demos):
        obs = rng.normal(size=(T, OBS_DIM))
        act = scaling.to_physical(np.tanh(obs @ W), obs)
        demos.append(Demo(obs=obs, actions=act, rewards=np.zeros(T), costs=np.zeros((T, 3)),
                          commands=np.zeros((T, 8)), dones=np.zeros(T, bool),
                          states=np.zeros((T, 41)), reward_terms={}))
    write_shard(path, 0, 0, demos, {"spec_hash": spec_hash or DEFAULT_SPEC.hash()})
    merge_shards(path)
    return path


def test_short_bc_run_lowers_the_heldout_loss(tmp_path):
    torch.manual_seed(0)
    data = load_dataset(_expert_dataset(tmp_path / "expert.h5"))
    assert len(data) == 12 * 40 and data.actions.shape == (480, 12)
    tr, ho = split_by_demo(data.demo, 0.25, seed=0)
    model = ActorCritic(OBS_DIM, 12, 3, NET)
    bc = BehaviorCloning(model, BCConfig(batch_size=64, learning_rate=3e-3))
    bc.fit_normalizer(data.subset(tr).obs, data.subset(tr).actions)
    before = bc.evaluate(data.subset(ho))
    hist = bc.train(data.subset(tr), 15, data.subset(ho))
    after = hist[-1]
    assert after["heldout_loss"] < 0.5 * before["heldout_loss"]
    assert after["heldout_torque_rmse_Nm"] < before["heldout_torque_rmse_Nm"]  # physical units
    assert {"heldout_rmse/l_wheel", "heldout_arm_rmse_rad"} <= set(after)
    # the normaliser was fitted from the data and travels in the state dict
    np.testing.assert_allclose(model.normalizer.mean.numpy(), data.subset(tr).obs.mean(0),
                               atol=1e-4)
    assert "normalizer.mean" in bc.state_dict()["model"]


def test_split_holds_out_whole_demos():
    demo = np.repeat(np.arange(10), 7)
    tr, ho = split_by_demo(demo, 0.2, seed=3)
    assert set(demo[tr]).isdisjoint(demo[ho]) and len(set(demo[ho])) == 2
    assert (tr | ho).all()


def test_dataset_errors_are_clear(tmp_path):
    path = _expert_dataset(tmp_path / "other.h5", n_demos=2, T=5, spec_hash="not-this-robot")
    with pytest.raises(DatasetError, match="robot spec"):
        load_dataset(path)
    path = _expert_dataset(tmp_path / "broken.h5", n_demos=2, T=5)
    with h5py.File(path, "a") as f:
        del f["data/demo_1/actions"]
    with pytest.raises(DatasetError, match="demo_1 lacks \\['actions'\\]"):
        load_dataset(path)
    with pytest.raises(KeyError, match="demo_index"):
        Transitions.from_tensors({"obs": np.zeros((2, OBS_DIM)), "actions": np.zeros((2, 12))})
    with pytest.raises(ValueError, match=f"expected \\[N, {OBS_DIM}\\]"):
        Transitions.from_tensors({"obs": np.zeros((2, 45)), "actions": np.zeros((2, 12)),
                                  "demo_index": np.zeros(2)})


class RecordingExpert:
    """A Controller that holds the stance (leg PD, arm at its reset pose) and records calls."""

    def __init__(self):
        self.calls, self.resets = [], []

    def reset(self, env_ids, state):
        self.resets.append(np.asarray(env_ids).copy())

    def act(self, obs, state, commands):
        a = np.zeros((len(obs), 12))
        a[:, 0:4] = 30.0 * (np.array([0.88, -1.54, 0.88, -1.54]) - obs[:, 10:14]) - obs[:, 14:18]
        a[:, 6:12] = obs[:, 20:26]
        self.calls.append((obs.copy(), a.copy()))
        return a


def test_dagger_aggregates_relabelled_states():
    from wlm.sim import SimConfig, make_world

    torch.manual_seed(0)
    model = ActorCritic(OBS_DIM, 12, 3, NET)
    bc = BehaviorCloning(model, BCConfig(batch_size=32))
    expert = RecordingExpert()
    roll = RolloutConfig(n_envs=2, steps=15, episode_steps=10)
    executed = []
    policy = policy_action_fn(model, bc.scaling)

    def spying_policy(obs):
        out = policy(obs)
        executed.append(out)
        return out

    with make_world(SimConfig(n_envs=2, n_threads=1, seed=0)) as world:
        data, stats = collect(world, expert, roll, spying_policy, beta=0.5)
        # every visited state is labelled with the expert's action at that state
        assert len(data) == 30 and len(expert.calls) == 15
        np.testing.assert_allclose(data.obs, np.concatenate([c[0] for c in expert.calls]),
                                   rtol=1e-6)
        np.testing.assert_allclose(data.actions, np.concatenate([c[1] for c in expert.calls]),
                                   rtol=1e-5, atol=1e-5)
        assert 0 < stats.policy_steps < stats.steps == 30 and executed
        assert stats.episodes == 4 and len(expert.resets) == 2  # start + the 10-step time-out
        assert len(np.unique(data.demo)) == 4
        bc.fit_normalizer(data.obs, data.actions)
        agg, hist = run_dagger(bc, world, expert,
                               DaggerConfig(rounds=2, epochs=1, rollout=roll), data)
    assert len(agg) == 30 + 2 * 30 and len(hist) == 2
    assert [h["beta"] for h in hist] == [0.5, 0.25]
    assert len(np.unique(agg.demo)) == 12  # demo ids stay distinct across rounds
    assert hist[-1]["aggregate"] == 90


def _clone_then(more):
    """A small actor cloned on nominal WBC data, then `more(bc, world, expert, data)`; its torque
    error on the states it drives itself in randomised worlds, before and after."""
    from wlm.sim import SimConfig, make_world
    from wlm.sim.randomization import RandomizationConfig
    from wlm.wbc.batched import BatchedWbc

    torch.manual_seed(0)
    robust = RandomizationConfig.preset("robust")
    nominal = RolloutConfig(n_envs=8, steps=150, episode_steps=150, seed=0)
    probe = RolloutConfig(n_envs=8, steps=100, episode_steps=100, randomization=robust, seed=9)
    model = ActorCritic(OBS_DIM, 12, 3, NetworkConfig(actor_hidden=(128, 64), critic_hidden=(16,)))
    bc = BehaviorCloning(model, BCConfig(batch_size=256, learning_rate=2e-3))
    with make_world(SimConfig(n_envs=8, n_threads=1, seed=0)) as world:
        expert = BatchedWbc(8)
        data, _ = collect(world, expert, nominal)
        bc.fit_normalizer(data.obs, data.actions)
        bc.train(data, 20)
        policy = policy_action_fn(model, bc.scaling)
        held, _ = collect(world, expert, probe, policy, beta=0.0)  # the learner's own states
        before = bc.evaluate(held)["heldout_torque_rmse_Nm"]
        more(bc, world, expert, data)
        return before, bc.evaluate(held)["heldout_torque_rmse_Nm"]


def test_dagger_under_randomisation_lowers_the_action_error_on_randomised_states():
    """Cloned on nominal expert data, the actor's labels are off in randomised worlds; DAgger
    rounds flown in those worlds (the WBC labelling) bring the error down there, and further
    than as many epochs more on the nominal data."""
    from wlm.sim.randomization import RandomizationConfig

    varied = RolloutConfig(n_envs=8, steps=100, episode_steps=100,
                           randomization=RandomizationConfig.preset("robust"), seed=1)
    dagger = DaggerConfig(rounds=2, beta0=0.5, epochs=10, rollout=varied)
    before, after = _clone_then(lambda bc, world, expert, data: run_dagger(
        bc, world, expert, dagger, data))
    _, nominal_only = _clone_then(lambda bc, world, expert, data: bc.train(
        data, dagger.rounds * dagger.epochs))
    assert after < 0.9 * before, (before, after)
    assert after < 0.95 * nominal_only, (after, nominal_only)


def test_randomised_rollouts_store_what_the_learner_sees():
    from wlm.sim import SimConfig, make_world
    from wlm.sim.randomization import RandomizationConfig

    noisy = RandomizationConfig(velocity_noise=(0.05, 0.05), latency_steps=(1, 1))
    expert = RecordingExpert()
    roll = RolloutConfig(n_envs=2, steps=6, episode_steps=10, randomization=noisy)
    with make_world(SimConfig(n_envs=2, n_threads=1, seed=0)) as world:
        data, _ = collect(world, expert, roll)
    labelled_obs = np.concatenate([c[0] for c in expert.calls])
    np.testing.assert_allclose(data.actions, np.concatenate([c[1] for c in expert.calls]),
                               rtol=1e-5, atol=1e-5)
    # the expert labels from the clean state; the data holds the noisy, delayed observation
    assert np.abs(data.obs - labelled_obs).max() > 1e-3


def test_an_expert_that_follows_the_arm_labels_steps_from_the_measured_arm():
    """A learner that drives the arm away: the following WBC's arm labels stay one IK step (and
    its gravity feed-forward) from the measured arm, the plain WBC's walk off with its own target."""
    from wlm.sim import SimConfig, make_world
    from wlm.sim.layout import ARM_SLICE, OBS_SLICES
    from wlm.wbc.batched import BatchedWbc

    from wlm.wbc.config import WbcConfig

    # one IK step at the joint speed limits, plus the feed-forward against the PD's sag
    step_max = (np.array([DEFAULT_SPEC.joint(n).velocity for n in DEFAULT_SPEC.arm_joints]) * 0.02
                + WbcConfig().arm_feedforward_max)

    class Labeller(BatchedWbc):  # remembers its last label: the learner keeps the WBC's torques
        def act(self, obs, state, commands):
            self.last = super().act(obs, state, commands)
            return self.last

    def learner(obs):  # the expert's torques, and an arm that creeps away from its target
        action = expert.last.copy()
        action[:, ARM_SLICE] = obs[:, OBS_SLICES["arm_q"]] + 0.01
        return action

    gaps = {}
    for follows in (False, True):
        roll = RolloutConfig(n_envs=2, steps=40, episode_steps=40, seed=0,
                             expert_follows_arm=follows)
        expert = Labeller(2)
        with make_world(SimConfig(n_envs=2, n_threads=1, seed=0)) as world:
            data, _ = collect(world, expert, roll, learner, beta=0.0)
        gaps[follows] = np.abs(data.actions[:, ARM_SLICE] - data.obs[:, OBS_SLICES["arm_q"]])
    assert (gaps[True] <= step_max + 1e-5).all()
    assert gaps[False].max() > 2 * step_max.max()


def test_a_scaled_target_box_reaches_past_the_test_box():
    from wlm.sim.protocol import ProtocolConfig

    test = ProtocolConfig()
    wide = test.with_box_scaled(1.3)
    p = wide.targets(4000, np.random.default_rng(0)).sample()
    lo, hi = (np.array(test.box_center) + s * 0.5 * np.array(test.box_size) for s in (-1, 1))
    assert np.allclose(wide.box_center, test.box_center)
    assert (p < lo).any(0).all() and (p > hi).any(0).all()  # past every face
    assert (np.abs(p - wide.box_center) <= 0.5 * np.array(wide.box_size) + 1e-12).all()
    with pytest.raises(ValueError, match="box scale"):
        test.with_box_scaled(0.0)
