from contextlib import closing

import numpy as np
import pytest

from wlm.robot_description import DEFAULT_SPEC
from wlm.learning.env import ActionScaling, EnvConfig, LocoManipEnv
from wlm.sim.randomization import RandomizationConfig
from wlm.learning.rewards import COST_NAMES
from wlm.sim.layout import OBS_DIM, OBS_SLICES


@pytest.fixture(scope="module")
def env():
    with closing(LocoManipEnv(EnvConfig(n_envs=6, n_threads=1, episode_length_s=0.2))) as e:
        yield e


def _hold(env):
    return np.zeros((env.num_envs, 12), np.float32)


def test_vector_env_api_and_logged_terms(env):
    obs, info = env.reset(seed=1)
    assert obs.shape == (6, OBS_DIM) and obs.dtype == np.float32
    assert env.observation_space.shape == (6, OBS_DIM) and env.action_space.shape == (6, 12)
    obs, reward, term, trunc, info = env.step(_hold(env))
    assert reward.shape == (6,) and term.dtype == bool and trunc.dtype == bool
    assert info["costs"].shape == (6, len(COST_NAMES))
    terms = {k[len("reward/"):]: v for k, v in info.items() if k.startswith("reward/")}
    assert set(terms) == set(env.rewards.active)
    np.testing.assert_allclose(sum(terms.values()), reward, rtol=1e-5, atol=1e-6)


def test_commands_in_the_paper_ranges_and_targets_in_the_box(env):
    env.reset(seed=2)
    obs = env.world.observe()
    vx, wz = obs[:, OBS_SLICES["cmd_vx"]], obs[:, OBS_SLICES["cmd_wz"]]
    assert (np.abs(vx) <= 2).all() and (np.abs(wz) <= 0.5).all()
    target = obs[:, OBS_SLICES["cmd_gripper_pos_arm"]]
    box = env.schedule.targets
    assert (target >= box.lo - 1e-12).all() and (target <= box.hi + 1e-12).all()
    # the curriculum starts near the gripper: offsets within 2 sigma of the start std
    gap = np.abs(target - obs[:, OBS_SLICES["gripper_pos_arm"]])
    assert (gap <= 2 * np.array(env.cfg.curriculum.start_std) + 1e-9).all()


def test_time_limit_truncates_with_final_obs_and_resets(env):
    env.reset(seed=3)
    for _ in range(env.max_episode_steps - 1):
        *_, trunc, info = env.step(_hold(env))
        assert not trunc.any()
    obs, _, term, trunc, info = env.step(_hold(env))
    assert (trunc | term).all() and "final_obs" in info
    assert (env.episode_step == 0).all()
    assert not np.allclose(info["final_obs"], obs)


def test_a_fall_terminates():
    e = LocoManipEnv(EnvConfig(n_envs=2, n_threads=1, episode_length_s=30.0))
    e.reset(seed=0)
    qpos, qvel = e.world.qpos.copy(), e.world.qvel.copy()
    qpos[0, 3:7] = [np.cos(0.7), 0.0, np.sin(0.7), 0.0]  # pitched 80 degrees
    e.world.set_state(qpos, qvel)
    _, _, term, trunc, _ = e.step(_hold(e))
    assert term[0] and not term[1] and not trunc.any()
    e.close()


def test_robust_randomisation_reaches_the_env():
    quiet = LocoManipEnv(EnvConfig(n_envs=2, n_threads=1))
    noisy = LocoManipEnv(EnvConfig(n_envs=2, n_threads=1,
                                   randomization=RandomizationConfig.preset("robust")))
    a, _ = quiet.reset(seed=0)
    b, _ = noisy.reset(seed=0)
    assert noisy.world._own_model.all() and not quiet.world._own_model.any()
    frictions = [m.geom_friction[noisy.world._floor_geom, 0] for m in noisy.world._models]
    assert all(0.3 <= f <= 1.2 for f in frictions)
    _, _, _, _, info = noisy.step(np.zeros((2, 12)))
    assert 0.3 <= info["log"]["randomization/friction"] <= 1.2
    quiet.close()
    noisy.close()


def test_none_preset_is_todays_env_exactly():
    """`none` draws nothing: the same seed gives the same rollout as an env without the field."""
    runs = []
    for cfg in (EnvConfig(n_envs=2, n_threads=1),
                EnvConfig(n_envs=2, n_threads=1, randomization=RandomizationConfig.preset("none"))):
        e = LocoManipEnv(cfg)
        obs, _ = e.reset(seed=3)
        out = [obs]
        for _ in range(5):
            obs, rew, *_ = e.step(np.full((2, 12), 0.01))
            out += [obs, rew]
        out.append(e.rng.random(3))
        runs.append(out)
        e.close()
    for x, y in zip(*runs):
        np.testing.assert_array_equal(x, y)


def test_randomisation_preset_from_a_config_file_value():
    cfg = EnvConfig.from_dict({"randomization": "robust"})
    assert cfg.randomization.friction == (0.3, 1.2)
    from wlm.learning.config import ConfigError

    with pytest.raises(ConfigError, match="unknown randomization preset 'icy'"):
        EnvConfig.from_dict({"randomization": "icy"})


def test_action_scaling_round_trip():
    s = ActionScaling(arm_reference="ready")
    x = np.random.default_rng(0).normal(size=(3, 12))
    np.testing.assert_allclose(s.to_normalised(s.to_physical(x)), x)
    assert np.allclose(s.to_physical(np.zeros(12))[6:], [0.0, -2.264, 2.195, 0.0, 1.04, 0.0])


def test_relative_arm_targets_start_from_the_observed_arm_angles():
    from wlm.sim.layout import OBS_SLICES

    s = ActionScaling(arm_scale=0.5)
    rng = np.random.default_rng(0)
    obs, x = rng.normal(size=(4, OBS_DIM)), rng.normal(size=(4, 12))
    phys = s.to_physical(x, obs)
    np.testing.assert_allclose(phys[:, 6:], obs[:, OBS_SLICES["arm_q"]] + 0.5 * x[:, 6:])
    np.testing.assert_allclose(phys[:, :6], 10.0 * x[:, :6])  # torques ignore the observation
    np.testing.assert_allclose(s.to_normalised(phys, obs), x)
    with pytest.raises(ValueError, match="relative to the measured arm angles"):
        s.to_physical(x)
    with pytest.raises(ValueError, match="arm_reference must be one of"):
        ActionScaling(arm_reference="home")


def test_saved_scalings_without_a_reference_mean_the_ready_pose():
    assert ActionScaling.from_saved({"torque_scale": 10.0, "arm_scale": 1.0}).arm_reference == "ready"
    assert ActionScaling.from_saved({"arm_reference": "measured"}) == ActionScaling()


def test_env_applies_relative_arm_targets_to_the_observation_it_returned():
    from wlm.sim.layout import OBS_SLICES

    e = LocoManipEnv(EnvConfig(n_envs=2, n_threads=1))
    try:
        obs, _ = e.reset(seed=0)
        e.world.start_control_log()
        action = np.zeros((2, 12), np.float32)
        action[1, 6] = 0.1  # one world turns its first arm joint 0.1 rad from where it is
        e.step(action)
        _, ctrl = e.world.stop_control_log()
        arm = [e.world.model.actuator(f"{n}_pd").id for n in DEFAULT_SPEC.arm_joints]
        want = obs[:, OBS_SLICES["arm_q"]].astype(np.float64)
        want[1, 0] += 0.1
        np.testing.assert_allclose(ctrl[:, 0, arm], want, atol=1e-6)
    finally:
        e.close()


def test_unknown_config_key_is_rejected():
    from wlm.learning.config import ConfigError

    with pytest.raises(ConfigError, match="episode_lenght_s"):
        EnvConfig.from_dict({"episode_lenght_s": 3})


def test_gripper_orientation_draws_reach_the_observed_commands():
    from wlm.learning.config import ConfigError

    cfg = EnvConfig.from_dict({"n_envs": 8, "n_threads": 1, "target_box_far_x": 0.55,
                               "gripper_orientations": {"nominal_fraction": 0.0},
                               "rewards": {"scales": {"gripper_rot_tracking": 1.0}}})
    with closing(LocoManipEnv(cfg)) as e:
        nominal = e.world.nominal_commands()[5:8]
        obs, _ = e.reset(seed=2)
        rotvec = obs[:, OBS_SLICES["cmd_gripper_rotvec_yaw"]]
        assert np.allclose(rotvec, nominal, atol=1e-6)  # as the robot resets, then it turns
        for _ in range(5):
            obs, _, _, _, info = e.step(_hold(e))
        term = info["reward/gripper_rot_tracking"]  # the hand lags its turning command
        assert np.all((term > 0.3) & (term < 1.0))
        turned = np.linalg.norm(obs[:, OBS_SLICES["cmd_gripper_rotvec_yaw"]] - nominal, axis=1)
        assert np.all(turned > 0.02)  # none kept the nominal
        state = e.state_dict()
        after = [e.step(_hold(e))[0] for _ in range(3)]
        e.load_state_dict(state)  # a checkpoint carries the commands and their goals
        again = [e.step(_hold(e))[0] for _ in range(3)]
        assert all(np.array_equal(a[:, 38:46], b[:, 38:46]) for a, b in zip(after, again))
    with closing(LocoManipEnv(EnvConfig(n_envs=4, n_threads=1))) as e:
        obs, _ = e.reset(seed=2)
        assert np.allclose(obs[:, OBS_SLICES["cmd_gripper_rotvec_yaw"]],
                           e.world.nominal_commands()[5:8], atol=1e-6)  # the default: nominal
    with pytest.raises(ConfigError, match="low <= high"):
        EnvConfig.from_dict({"gripper_orientations": {"low": [1, 0, 0], "high": [0, 0, 0]}})
