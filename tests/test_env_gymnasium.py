"""Gymnasium conventions of LocoManipEnv: a seeded reset reproduces initial states and episodes,
the action space is the box of effective actions in normalised units, and the registered id
builds the env with gymnasium.make_vec. An env never given a seed behaves as before."""

import gymnasium as gym
import numpy as np
import pytest

from wlm.learning.env import ENV_ID, ActionScaling, EnvConfig, LocoManipEnv
from wlm.robot_description import DEFAULT_SPEC
from wlm.sim.layout import OBS_DIM, TORQUE_JOINTS
from wlm.sim.randomization import RandomizationConfig


def _rollout(env: LocoManipEnv, seed: int | None, steps: int = 4):
    obs, _ = env.reset(seed=seed)
    out = [obs, env.world.qpos.copy(), env.world.qvel.copy()]
    actions = np.random.default_rng(9).uniform(-0.2, 0.2, (steps, env.num_envs, 12))
    for a in actions:
        obs, rew, term, trunc, info = env.step(a)
        out += [obs, rew, info["costs"]]
    return out


@pytest.mark.parametrize("preset", ["none", "robust"])
def test_same_seed_same_initial_states_and_episode(preset):
    rand = RandomizationConfig.preset(preset)
    a = LocoManipEnv(EnvConfig(n_envs=3, n_threads=1, seed=0, randomization=rand))
    b = LocoManipEnv(EnvConfig(n_envs=3, n_threads=1, seed=5, randomization=rand))
    try:
        b.step(np.zeros((3, 12)))  # b's generators have moved on as well
        first = _rollout(a, seed=11)
        for x, y in zip(first, _rollout(b, seed=11)):
            np.testing.assert_array_equal(x, y)
        for x, y in zip(first, _rollout(a, seed=11)):  # and again after an episode
            np.testing.assert_array_equal(x, y)
        other = _rollout(a, seed=12)
        assert not np.allclose(first[1], other[1])  # another seed, other initial poses
    finally:
        a.close()
        b.close()


def test_unseeded_reset_leaves_the_generators_running():
    e = LocoManipEnv(EnvConfig(n_envs=2, n_threads=1))
    try:
        state = e.world.rng.bit_generator.state
        q0 = e.world.qpos.copy()
        e.reset()
        assert e.world.rng.bit_generator.state != state
        assert not np.allclose(q0, e.world.qpos)
    finally:
        e.close()


def test_action_space_is_the_box_of_effective_actions():
    scaling = ActionScaling()
    e = LocoManipEnv(EnvConfig(n_envs=2, n_threads=1, action=scaling))
    try:
        space = e.single_action_space
        assert np.isfinite(space.low).all() and np.isfinite(space.high).all()
        effort = np.array(DEFAULT_SPEC.efforts(TORQUE_JOINTS))
        np.testing.assert_allclose(space.high[:6], effort / scaling.torque_scale, rtol=1e-6)
        np.testing.assert_allclose(space.low[:6], -effort / scaling.torque_scale, rtol=1e-6)
        lo, hi = DEFAULT_SPEC.limits(DEFAULT_SPEC.arm_joints)
        # relative targets: from either end of a joint range the box reaches the other end
        lo, hi = np.array(lo), np.array(hi)
        np.testing.assert_allclose(space.high[6:] * scaling.arm_scale, hi - lo, atol=1e-6)
        np.testing.assert_allclose(space.low[6:] * scaling.arm_scale, lo - hi, atol=1e-6)
        ready = ActionScaling(arm_reference="ready")
        r_lo, r_hi = ready.bounds()
        np.testing.assert_allclose(ready.to_physical(r_lo.astype(float))[6:], lo, atol=1e-6)
        np.testing.assert_allclose(ready.to_physical(r_hi.astype(float))[6:], hi, atol=1e-6)
        assert e.action_space.shape == (2, 12) and e.action_space.contains(e.action_space.sample())
        # the zero action (hold the arm, no torque) lies inside
        assert space.contains(np.zeros(12, np.float32))
    finally:
        e.close()
    half = ActionScaling(torque_scale=5.0, arm_scale=-0.5)
    low, high = half.bounds()
    assert (low < high).all() and np.isclose(high[0], 7.0)


def test_make_vec_builds_the_env_from_the_registered_id():
    env = gym.make_vec(ENV_ID, num_envs=3, n_threads=1, episode_length_s=0.5,
                       randomization="robust")
    try:
        assert isinstance(env.unwrapped, LocoManipEnv) and env.num_envs == 3
        assert env.unwrapped.cfg.randomization == RandomizationConfig.preset("robust")
        assert env.unwrapped.max_episode_steps == 25 and env.spec.id == ENV_ID
        obs, _ = env.reset(seed=0)
        obs, rew, *_ = env.step(np.zeros((3, 12), np.float32))
        assert obs.shape == (3, OBS_DIM) and rew.shape == (3,)
    finally:
        env.close()
    same = gym.make_vec(f"wlm.learning.env:{ENV_ID}", num_envs=2, n_threads=1)
    same.close()
    from wlm.learning.config import ConfigError

    with pytest.raises(ConfigError, match="episode_lenght_s"):
        gym.make_vec(ENV_ID, num_envs=2, episode_lenght_s=1.0)


def test_next_step_autoreset_matches_same_step_and_suits_the_wrappers():
    from gymnasium.wrappers.vector import NormalizeObservation

    kw = dict(n_envs=2, n_threads=1, episode_length_s=0.1)  # 5 control steps
    same = LocoManipEnv(EnvConfig(**kw))
    nxt = LocoManipEnv(EnvConfig(**kw, autoreset_mode="next_step"))
    try:
        assert nxt.metadata["autoreset_mode"] is gym.vector.AutoresetMode.NEXT_STEP
        a = np.zeros((2, 12), np.float32)
        same.reset(seed=4)
        nxt.reset(seed=4)
        for _ in range(4):
            np.testing.assert_array_equal(same.step(a)[0], nxt.step(a)[0])
        o_s, r_s, te_s, tr_s, info_s = same.step(a)  # the episodes end: same-step resets now
        o_n, r_n, te_n, tr_n, _ = nxt.step(a)  # next-step returns their last observation
        assert tr_s.all() and tr_n.all()
        np.testing.assert_array_equal(o_n, info_s["final_obs"])
        np.testing.assert_array_equal(r_n, r_s)
        o_n2, r_n2, te_n2, tr_n2, info_n2 = nxt.step(a)  # now the new episodes begin
        np.testing.assert_array_equal(o_n2, o_s)
        assert (r_n2 == 0).all() and not te_n2.any() and not tr_n2.any()
        assert (info_n2["costs"] == 0).all() and (nxt.episode_step == 0).all()
    finally:
        same.close()
        nxt.close()
    wrapped = NormalizeObservation(gym.make_vec(ENV_ID, num_envs=2, n_threads=1,
                                                episode_length_s=0.1, autoreset_mode="next_step"))
    try:
        wrapped.reset(seed=0)
        for _ in range(8):
            obs = wrapped.step(np.zeros((2, 12), np.float32))[0]
        assert np.isfinite(obs).all()
    finally:
        wrapped.close()
    with pytest.raises(ValueError, match="autoreset_mode must be one of"):
        EnvConfig(autoreset_mode="sometimes")


def test_make_builds_one_world_that_passes_gymnasiums_env_checker():
    from gymnasium.utils.env_checker import check_env

    from wlm.learning.single_env import LocoManipSingleEnv

    env = gym.make(ENV_ID, episode_length_s=0.1, vx_range=[0.5, 1.0])  # 5 control steps
    try:
        single = env.unwrapped
        assert isinstance(single, LocoManipSingleEnv) and single.world.n_envs == 1
        assert single.cfg.vx_range == (0.5, 1.0) and env.spec.kwargs["vx_range"] == [0.5, 1.0]
        check_env(single)
        vec = LocoManipEnv(EnvConfig(n_envs=1, n_threads=1, episode_length_s=0.1,
                                     vx_range=(0.5, 1.0)))
        try:
            assert single.observation_space == vec.single_observation_space
            assert single.action_space == vec.single_action_space
            # one world of the vector env, step for step, and an end that waits for reset()
            obs, _ = env.reset(seed=3)
            np.testing.assert_array_equal(obs, vec.reset(seed=3)[0][0])
            actions = np.random.default_rng(1).uniform(-0.3, 0.3, (5, 12)).astype(np.float32)
            for t, a in enumerate(actions):
                obs, rew, term, trunc, info = env.step(a)
                v_obs, v_rew, _, v_trunc, v_info = vec.step(a[None])
                assert isinstance(rew, float) and isinstance(trunc, bool)
                assert rew == v_rew[0] and trunc == (t == 4) and not term
                np.testing.assert_array_equal(info["costs"], v_info["costs"][0])
                if t < 4:
                    np.testing.assert_array_equal(obs, v_obs[0])
            np.testing.assert_array_equal(obs, v_info["final_obs"][0])  # no latency: same
            assert env.step(actions[0])[1] == 0.0  # stepped past the end: the next episode
        finally:
            vec.close()
    finally:
        env.close()
    with pytest.raises(ValueError, match="renders nothing"):
        gym.make(ENV_ID, render_mode="human")


def test_vector_wrappers_step_the_registered_env_with_its_defaults():
    from gymnasium.wrappers.vector import NormalizeObservation, RecordEpisodeStatistics

    env = NormalizeObservation(RecordEpisodeStatistics(
        gym.make_vec(ENV_ID, num_envs=4, n_threads=1, episode_length_s=0.1)))
    try:
        assert env.unwrapped.metadata["autoreset_mode"] is gym.vector.AutoresetMode.NEXT_STEP
        env.reset(seed=0)
        lengths = []
        for _ in range(12):
            obs, rew, term, trunc, info = env.step(np.zeros((4, 12), np.float32))
            assert obs.shape == (4, OBS_DIM) and np.isfinite(obs).all()
            if "episode" in info:
                lengths.append(info["episode"]["l"][info["_episode"]].tolist())
        assert lengths == [[5] * 4, [5] * 4]  # the reset steps in between are not counted
        assert np.abs(obs).max() > 0 and np.abs(obs.mean(axis=0)).max() < 5.0  # normalised
    finally:
        env.close()
    # the trainer's env, built directly, keeps resetting in the step that ends an episode
    assert LocoManipEnv.metadata["autoreset_mode"] is gym.vector.AutoresetMode.SAME_STEP
    assert EnvConfig().autoreset_mode == "same_step"
