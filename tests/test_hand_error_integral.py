"""The integral action on the hand's error: it removes a steady offset of a biased arm, leaves
reaches and contacts alone, and on the shipped policy brings the hand closer to its targets."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from wlm.learning.config import ConfigError
from wlm.learning.hand_error_integral import HandErrorIntegral, HandErrorIntegralConfig
from wlm.sim.layout import OBS_DIM, OBS_SLICES

S = OBS_SLICES


def _obs(hand_pos, target_pos, hand_rv=None, target_rv=None):
    n = len(hand_pos)
    obs = np.zeros((n, OBS_DIM))
    obs[:, S["gripper_pos_arm"]] = hand_pos
    obs[:, S["cmd_gripper_pos_arm"]] = target_pos
    obs[:, S["gripper_rotvec_yaw"]] = np.zeros((n, 3)) if hand_rv is None else hand_rv
    obs[:, S["cmd_gripper_rotvec_yaw"]] = np.zeros((n, 3)) if target_rv is None else target_rv
    return obs


def _biased_arm(steps, integral, target_pos, target_rv, bias_pos, bias_rot):
    """A plant whose hand settles at the target it is shown, displaced by a fixed bias (first
    order, 0.1 s): what a cloned actor with an imprecise learned IK does."""
    n = len(target_pos)
    hand_pos = np.zeros((n, 3))
    hand_rot = Rotation.identity(n)
    for _ in range(steps):
        seen = integral.shape(_obs(hand_pos, target_pos, hand_rot.as_rotvec(), target_rv))
        goal_pos = seen[:, S["cmd_gripper_pos_arm"]] + bias_pos
        goal_rot = Rotation.from_rotvec(bias_rot) * Rotation.from_rotvec(
            seen[:, S["cmd_gripper_rotvec_yaw"]])
        hand_pos = hand_pos + 0.2 * (goal_pos - hand_pos)
        delta = (goal_rot * hand_rot.inv()).as_rotvec()
        hand_rot = Rotation.from_rotvec(0.2 * delta) * hand_rot
    pos_err = np.linalg.norm(target_pos - hand_pos, axis=1)
    rot_err = (Rotation.from_rotvec(target_rv) * hand_rot.inv()).magnitude()
    return pos_err, rot_err


def test_a_steady_bias_is_driven_out():
    target_pos = np.array([[0.3, 0.05, 0.2], [0.25, -0.1, 0.1]])
    target_rv = np.array([[0.0, 0.3, 0.0], [0.2, 0.0, -0.4]])
    bias_pos = np.array([[0.015, -0.01, 0.008], [-0.012, 0.0, 0.01]])  # 1.2-2 cm
    bias_rot = np.array([[0.04, 0.0, -0.03], [0.0, 0.05, 0.0]])  # 0.05 rad
    open_pos, open_rot = _biased_arm(150, HandErrorIntegral(HandErrorIntegralConfig(
        ki_pos=0.0, ki_rot=0.0)), target_pos, target_rv, bias_pos, bias_rot)
    pos, rot = _biased_arm(150, HandErrorIntegral(), target_pos, target_rv, bias_pos, bias_rot)
    assert (open_pos > 0.01).all() and (open_rot > 0.04).all()
    assert (pos < 1e-3).all(), pos
    assert (rot < 2e-3).all(), rot


def test_reaches_and_contacts_are_left_alone_and_the_shift_is_capped():
    cfg = HandErrorIntegralConfig()
    integral = HandErrorIntegral(cfg)
    target = np.array([[0.3, 0.0, 0.2]])
    far = integral.shape(_obs(target - [[0.1, 0.0, 0.0]], target))  # 10 cm off: a reach
    assert np.array_equal(far[:, S["cmd_gripper_pos_arm"]], target)
    for _ in range(500):  # a hand held 3 cm off by a lever: the shift stops at its cap
        seen = integral.shape(_obs(target - [[0.03, 0.0, 0.0]], target))
    shift = seen[:, S["cmd_gripper_pos_arm"]] - target
    assert np.linalg.norm(shift) == pytest.approx(cfg.max_offset_pos)


def test_a_fresh_target_or_a_reset_empties_the_integral():
    integral = HandErrorIntegral()
    target = np.array([[0.3, 0.0, 0.2], [0.3, 0.0, 0.2]])
    for _ in range(20):
        integral.shape(_obs(target - 0.01, target))
    assert (np.linalg.norm(integral.offset_pos, axis=1) > 0.003).all()
    moved = target.copy()
    moved[0] += [0.0, 0.1, 0.0]  # world 0 gets a fresh target
    integral.shape(_obs(target - 0.01, moved))
    assert np.linalg.norm(integral.offset_pos[0]) < 1e-3  # one step's worth at most
    assert np.linalg.norm(integral.offset_pos[1]) > 0.003
    integral.reset(np.array([1]))
    assert not integral.offset_pos[1].any()


def test_non_finite_rows_pass_unshifted_and_bad_configs_are_refused():
    integral = HandErrorIntegral()
    obs = _obs(np.full((1, 3), 0.29), np.array([[0.3, 0.0, 0.2]]))
    obs[0, S["arm_q"]] = np.nan
    out = integral.shape(obs)
    assert np.array_equal(out[:, S["cmd_gripper_pos_arm"]], obs[:, S["cmd_gripper_pos_arm"]])
    with pytest.raises(ConfigError, match="ki_pos"):
        HandErrorIntegralConfig(ki_pos=-1.0)
    with pytest.raises(ConfigError, match="control_dt"):
        HandErrorIntegralConfig(control_dt=0.0)


def test_the_shipped_policy_holds_its_hand_closer_with_it():
    """The paper's test, two repetitions of its three cases: the hand's median error with the
    integral is well below the network's own (1.7 cm against 0.9 on 128 repetitions)."""
    from wlm.experiments.evaluate import evaluate

    with_it, _ = evaluate("policy", repetitions=2, steps=500, seed=5, progress=False,
                          n_threads=1)
    alone, _ = evaluate("policy_unguarded", repetitions=2, steps=500, seed=5, progress=False,
                        n_threads=1)
    assert with_it["falls_pct"] == 0.0
    assert with_it["gripper_err_median_m"] < 0.8 * alone["gripper_err_median_m"], (with_it,
                                                                                    alone)
    assert with_it["gripper_rot_err_median_rad"] < 0.8 * alone["gripper_rot_err_median_rad"]


def test_the_training_env_shows_the_shifted_target_and_resumes_it():
    from wlm.learning.env import EnvConfig, LocoManipEnv

    # engaged at any error, so that the first reach already moves it
    cfg = EnvConfig(n_envs=2, seed=3, n_threads=1, hand_integral=HandErrorIntegralConfig(
        engage_below_pos=1.0, max_offset_pos=1.0))
    env = LocoManipEnv(cfg)
    obs, _ = env.reset(seed=3)
    zero = np.zeros((2, 12), dtype=np.float32)
    for _ in range(30):
        obs, *_ = env.step(zero)
    shown = obs[:, S["cmd_gripper_pos_arm"]]
    held = env.commands[:, 2:5]
    offset = env.state_dict()["hand_integral"]["offset_pos"]
    assert np.abs(offset).max() > 1e-3
    np.testing.assert_allclose(shown, held + offset, atol=1e-6)
    state = env.state_dict()
    twin = LocoManipEnv(cfg)
    twin.reset(seed=3)
    twin.load_state_dict(state)
    np.testing.assert_array_equal(twin.state_dict()["hand_integral"]["offset_pos"], offset)
    env.close()
    twin.close()


def test_a_closed_hand_holds_the_integral():
    integral = HandErrorIntegral()
    target = np.array([[0.3, 0.0, 0.2], [0.3, 0.0, 0.2]])
    stroke = 0.04
    fingers = np.array([[stroke, stroke], [0.005, 0.005]])  # world 1 closed on a lever
    for _ in range(10):
        integral.shape(_obs(target - 0.01, target), fingers)
    assert np.linalg.norm(integral.offset_pos[0]) > 0.002
    assert not integral.offset_pos[1].any()
    held = integral.offset_pos[0].copy()
    integral.shape(_obs(target - 0.01, target), np.full((2, 2), 0.005))
    np.testing.assert_array_equal(integral.offset_pos[0], held)
