"""Each Table I term and constraint cost against a hand computation on a known state."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from wlm.learning.config import ConfigError
from wlm.learning.rewards import (
    COST_NAMES,
    CostSet,
    RewardConfig,
    RewardInputs,
    RewardScales,
    RewardSet,
    acceleration,
    ang_vel_tracking,
    arm_centroid_distance_cost,
    arm_clearance,
    arm_contact_force_cost,
    arm_joint_limit_cost,
    arm_lower_limit,
    arm_upper_limit,
    body_pos_tracking,
    energy,
    gripper_pos_tracking,
    integrate_velocity_command,
    leg_motion,
    lin_vel_tracking,
    orientation,
)

LO = np.array([-3.151, -2.963, -0.094, -3.012, -1.859, -3.017])
UP = np.array([2.089, 0.181, 3.161, 3.012, 1.859, 3.017])
ARM_Q0 = (LO + UP) / 2
ARM_Q0[0] = UP[0] + 0.1  # j1 0.1 rad over its upper limit
ARM_Q0[2] = LO[2] - 0.2  # j3 0.2 rad under its lower limit


def known_state(as_torch: bool) -> RewardInputs:
    """Two envs; env 0 hand-checked below, env 1 at rest on its commands."""
    d = dict(
        vx=[0.3, 0.5], vx_cmd=[0.5, 0.5], vx_last=[0.2, 0.5],
        wz=[0.1, 0.0], wz_cmd=[-0.1, 0.0],
        projected_gravity=[[0.1, -0.2, -0.97], [0.0, 0.0, -1.0]],
        torques=[[1.0, 2.0, 0, 0, 0, 3.0], [0.0] * 6],
        leg_qd=[[1.0, -2.0, 0.0, 0.0], [0.0] * 4],
        leg_qdd=[[10.0, 0.0, 0.0, 0.0], [0.0] * 4],
        p_ee=[[0.3, 0.1, 0.2], [0.25, 0.0, 0.15]], p_ee_cmd=[[0.25, 0.0, 0.15]] * 2,
        p_base=[[1.0, 2.0], [0.0, 0.0]], p_base_cmd=[[0.0, 0.0], [0.0, 0.0]],
        arm_q=[ARM_Q0.tolist(), ((LO + UP) / 2).tolist()],
        arm_centroid=[[0.3, 0.4, 0.5], [0.0, 0.0, 0.4]],
        base_centroid=[[0.0, 0.0, 0.2], [0.0, 0.0, 0.2]],
        arm_contact_forces=[[[3.0, 4.0, 0.0], [0.0, 0.0, 2.0]], [[0.0] * 3, [0.0] * 3]],
    )
    conv = (lambda x: torch.tensor(x, dtype=torch.float64)) if as_torch else np.asarray
    return RewardInputs(**{k: conv(v) for k, v in d.items()})


@pytest.mark.parametrize("as_torch", [False, True])
def test_table_one_terms_by_hand(as_torch):
    s = known_state(as_torch)
    def f(x):
        return float(x[0])

    assert f(lin_vel_tracking(s.vx, s.vx_cmd)) == pytest.approx(math.exp(-7.5 * 0.2**2))
    assert f(ang_vel_tracking(s.wz, s.wz_cmd)) == pytest.approx(math.exp(-1.25 * 0.2**2))
    assert f(acceleration(s.vx, s.vx_last)) == pytest.approx(0.1**2)
    assert f(orientation(s.projected_gravity)) == pytest.approx(0.01 + 0.04)
    assert f(energy(s.torques)) == pytest.approx(1 + 4 + 9)
    assert f(leg_motion(s.leg_qd, s.leg_qdd)) == pytest.approx(5.0 + 2.5 * 100.0)
    assert f(gripper_pos_tracking(s.p_ee, s.p_ee_cmd)) == pytest.approx(
        math.exp(-5 * (0.05**2 + 0.1**2 + 0.05**2)))
    assert f(body_pos_tracking(s.p_base, s.p_base_cmd)) == pytest.approx(math.exp(-0.05 * 5.0))
    up = torch.tensor(UP) if as_torch else UP
    lo = torch.tensor(LO) if as_torch else LO
    assert f(arm_upper_limit(s.arm_q, up)) == pytest.approx(0.1**2)
    assert f(arm_lower_limit(s.arm_q, lo)) == pytest.approx(0.2**2)
    # env 1 sits on every command, level, inside limits: kernels at their best
    def g(x):
        return float(x[1])

    assert g(lin_vel_tracking(s.vx, s.vx_cmd)) == 1.0 and g(orientation(s.projected_gravity)) == 0
    assert g(arm_upper_limit(s.arm_q, up)) == 0 and g(arm_lower_limit(s.arm_q, lo)) == 0


@pytest.mark.parametrize("as_torch", [False, True])
def test_costs_by_hand(as_torch):
    s = known_state(as_torch)
    up = torch.tensor(UP) if as_torch else UP
    lo = torch.tensor(LO) if as_torch else LO
    assert float(arm_joint_limit_cost(s.arm_q, lo, up)[0]) == pytest.approx(0.1 + 0.2)
    assert float(arm_joint_limit_cost(s.arm_q, lo, up)[1]) == 0.0
    # horizontal distance (0.3, 0.4) -> 0.5; 3-D adds the 0.3 m vertical offset
    assert float(arm_centroid_distance_cost(s.arm_centroid, s.base_centroid)[0]) == pytest.approx(
        0.5)
    assert float(arm_centroid_distance_cost(s.arm_centroid, s.base_centroid, False)[0]) == (
        pytest.approx(math.sqrt(0.25 + 0.09)))
    assert float(arm_centroid_distance_cost(s.arm_centroid, s.base_centroid)[1]) == 0.0
    assert float(arm_contact_force_cost(s.arm_contact_forces)[0]) == pytest.approx(5.0 + 2.0)

    costs, terms = CostSet().compute(s)
    assert tuple(costs.shape) == (2, 3) and tuple(terms) == COST_NAMES
    assert float(costs[0, 0]) == pytest.approx(0.3)
    assert float(costs[0, 1]) == pytest.approx(0.5)
    assert float(costs[0, 2]) == pytest.approx(7.0)


@pytest.mark.parametrize("as_torch", [False, True])
def test_reward_set_sums_scaled_terms(as_torch):
    s = known_state(as_torch)
    rs = RewardSet()
    total, terms = rs.compute(s)
    expected = (math.exp(-7.5 * 0.04) + math.exp(-1.25 * 0.04) - 0.1 * 0.01 - 1.2 * 0.05
                - 1e-5 * 14 - 1e-7 * 255 + math.exp(-5 * 0.015) + math.exp(-0.25)
                - 10 * 0.01 - 10 * 0.04)
    assert float(total[0]) == pytest.approx(expected)
    assert float(sum(v[0] for v in terms.values())) == pytest.approx(expected)
    log = rs.log_dict(terms)
    assert set(log) == {f"reward/{n}" for n in terms} and len(log) == 10
    assert rs.max_reward() == 1.0


@pytest.mark.parametrize("as_torch", [False, True])
def test_arm_clearance_penalises_inside_the_margin_only(as_torch):
    d = [0.10, 0.03, 0.01, -0.02]  # [m] far, at the margin, inside it, pressed in
    x = torch.tensor(d, dtype=torch.float64) if as_torch else np.array(d)
    np.testing.assert_allclose(np.asarray(arm_clearance(x, margin=0.03)), [0, 0, 0.02, 0.05],
                               atol=1e-12)
    scales = RewardScales(**{f: 0.0 for f in RewardScales.__dataclass_fields__})
    rs = RewardSet(RewardConfig(scales=dataclasses.replace(scales, arm_clearance=-20.0)))
    total, terms = rs.compute(RewardInputs(arm_clearance=x))
    assert set(terms) == {"arm_clearance"}
    np.testing.assert_allclose(np.asarray(total), [0, 0, -0.4, -1.0], atol=1e-12)


def test_disabled_terms_need_no_inputs_and_soft_limits():
    cfg = RewardConfig(scales=RewardScales(**{n: 0.0 for n in (
        "ang_vel_tracking", "acceleration", "orientation", "energy", "leg_motion",
        "gripper_pos_tracking", "body_pos_tracking", "arm_upper_limit", "arm_lower_limit")}))
    total, terms = RewardSet(cfg).compute(RewardInputs(vx=np.zeros(3), vx_cmd=np.zeros(3)))
    assert list(terms) == ["lin_vel_tracking"] and np.allclose(total, 1.0)
    with pytest.raises(ValueError, match="missing vx_cmd"):
        RewardSet(cfg).compute(RewardInputs(vx=np.zeros(3)))
    lo, up = RewardConfig(soft_limit_fraction=0.5).limits()
    assert up[0] - lo[0] == pytest.approx(0.5 * (UP[0] - LO[0]))
    assert RewardConfig.from_dict({"scales": {"energy": -2e-5}}).scales.energy == -2e-5
    with pytest.raises(ConfigError, match="unknown key.*'enrgy'"):
        RewardConfig.from_dict({"scales": {"enrgy": -2e-5}})


def test_velocity_command_integration():
    p, yaw = np.zeros((2, 2)), np.array([0.0, math.pi / 2])
    vx, wz = np.array([1.0, 1.0]), np.array([0.0, 0.0])
    for _ in range(50):
        p, yaw = integrate_velocity_command(p, yaw, vx, wz, 0.02)
    assert np.allclose(p, [[1.0, 0.0], [0.0, 1.0]], atol=1e-9)
    # a full circle at 1 m/s, 0.5 rad/s returns to the start (radius 2 m)
    pt, yt = torch.zeros(1, 2, dtype=torch.float64), torch.zeros(1, dtype=torch.float64)
    steps = 628
    dt = 2 * math.pi / 0.5 / steps  # about 0.02 s
    for _ in range(steps):
        pt, yt = integrate_velocity_command(pt, yt, torch.ones(1, dtype=torch.float64),
                                            torch.full((1,), 0.5, dtype=torch.float64), dt)
    assert torch.allclose(pt, torch.zeros(1, 2, dtype=torch.float64), atol=1e-4)


@pytest.mark.parametrize("as_torch", [False, True])
def test_gripper_rotation_tracking_against_scipy(as_torch):
    from scipy.spatial.transform import Rotation

    from wlm.learning.rewards import gripper_rot_tracking, rotation_angle_between

    rng = np.random.default_rng(0)
    a = Rotation.random(200, random_state=1).as_rotvec()
    b = (Rotation.from_rotvec(a) * Rotation.from_rotvec(rng.normal(0, 0.7, (200, 3)))).as_rotvec()
    b[:3] = a[:3]  # identical
    b[3] = a[3] + 1e-7  # nearly identical
    a[4], b[4] = 0.0, 0.0  # both the identity (the rotation vector's 0/0)
    expected = (Rotation.from_rotvec(a).inv() * Rotation.from_rotvec(b)).magnitude()
    conv = (lambda x: torch.tensor(x, dtype=torch.float64)) if as_torch else np.asarray
    got = rotation_angle_between(conv(a), conv(b))
    got = got.numpy() if as_torch else got
    assert np.allclose(got, expected, atol=1e-6)
    kernel = gripper_rot_tracking(conv(a), conv(b), k=5.0)
    kernel = kernel.numpy() if as_torch else kernel
    assert np.allclose(kernel, np.exp(-5.0 * expected ** 2), atol=1e-6)


def test_kernel_widths_can_be_sharpened_after_construction():
    cfg = RewardConfig(gripper_pos_k=200.0)
    rs = RewardSet(cfg)
    s = RewardInputs(p_ee=np.array([[0.3, 0.0, 0.2]]), p_ee_cmd=np.array([[0.3, 0.02, 0.2]]))
    assert rs.kernels["gripper_pos_tracking"](s)[0] == pytest.approx(math.exp(-200 * 4e-4))
    rs.set_kernel_k("gripper_pos_tracking", 5000.0)
    assert rs.kernels["gripper_pos_tracking"](s)[0] == pytest.approx(math.exp(-5000 * 4e-4))
    assert cfg.gripper_pos_k == 200.0  # the config keeps what it was given
    with pytest.raises(KeyError):
        rs.set_kernel_k("energy", 1.0)
    with pytest.raises(ValueError):
        rs.set_kernel_k("gripper_rot_tracking", 0.0)
