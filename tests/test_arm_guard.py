"""The arm's chassis guard: the sphere model from arm angles equals the simulator's clearance, a
proposal into the chassis is moved back to the bound along its step, one far off is left alone,
the arm's droop raises the bound, and in closed loop the guarded policy keeps its arm off the
chassis while reaching for a target inside it."""

from dataclasses import replace

import numpy as np
import pytest

from wlm.learning.arm_guard import ArmChassisGuard, ArmGuardConfig
from wlm.learning.hand_error_integral import HandErrorIntegralConfig
from wlm.learning.policy import PolicyController, default_checkpoint
from wlm.robot_description import DEFAULT_SPEC
from wlm.robot_description.arm_sphere_kinematics import ArmSphereKinematics
from wlm.sim import SimConfig, make_world
from wlm.sim.layout import OBS_SLICES

LO, HI = (np.array(x) for x in DEFAULT_SPEC.limits(DEFAULT_SPEC.arm_joints))
READY = np.array([DEFAULT_SPEC.nominal[n] for n in DEFAULT_SPEC.arm_joints])


@pytest.fixture(scope="module")
def kin():
    return ArmSphereKinematics(DEFAULT_SPEC)


def arm_samples(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(LO, HI, (n, len(LO)))


def test_sphere_model_of_arm_angles_equals_the_simulators_clearance(kin):
    q_arm = arm_samples(32)
    with make_world(SimConfig(n_envs=32, seed=0)) as world:
        qpos = world.state().qpos.copy()
        adr = [world.model.joint(n).qposadr[0] for n in DEFAULT_SPEC.arm_joints]
        qpos[:, adr] = q_arm
        world.set_state(qpos, np.zeros_like(world.state().qvel))
        sim = world.signals().arm_clearance
    np.testing.assert_allclose(kin.clearance(q_arm), sim, atol=1e-9)
    assert (sim < 0).any() and (sim > 0.05).any()  # the samples reach into and far off the box


def into_chassis(kin, n: int) -> np.ndarray:
    q = arm_samples(4000, seed=1)
    return q[kin.clearance(q) < 0][:n]


def test_a_proposal_into_the_chassis_is_moved_back_along_its_step(kin):
    cfg = ArmGuardConfig()
    bad = into_chassis(kin, 8)
    assert len(bad) == 8
    safe = np.tile(READY, (len(bad), 1))
    assert (kin.clearance(safe) > 0.1).all()
    guard = ArmChassisGuard(cfg, kinematics=kin)
    out = guard(bad, safe)  # first step: the last target is the measured (ready) arm
    bound = cfg.margin + (1 - cfg.approach) * (kin.clearance(safe) - cfg.margin)
    assert (kin.clearance(out) >= bound - 1e-12).all()
    # on the segment ready -> proposal, and not all the way back
    step, moved = bad - safe, out - safe
    frac = (moved * step).sum(1) / (step * step).sum(1)
    np.testing.assert_allclose(moved, frac[:, None] * step, atol=1e-12)
    assert ((frac > 0) & (frac < 1)).all()
    assert guard.trips == len(bad)


def test_targets_clear_of_the_chassis_pass_unchanged(kin):
    q = arm_samples(2000, seed=2)
    far = q[kin.clearance(q) > 0.2][:16]
    guard = ArmChassisGuard(kinematics=kin)
    np.testing.assert_array_equal(guard(far, far), far)
    assert guard.trips == 0


def test_the_arms_droop_raises_the_bound(kin):
    cfg = ArmGuardConfig(droop_max=0.05)
    guard = ArmChassisGuard(cfg, kinematics=kin)
    q = arm_samples(3000, seed=3)
    c = kin.clearance(q)
    last = q[(c > 0.06) & (c < 0.07)][:4]
    low = q[(c > 0.03) & (c < 0.045)][:4]  # the measured arm hangs 2-4 cm below its target
    droop = kin.clearance(last) - kin.clearance(low)
    floor = cfg.margin + droop
    expected = floor + (1 - cfg.approach) * np.maximum(kin.clearance(low) - floor, 0)
    np.testing.assert_allclose(guard.bound(low, last), expected)
    assert (guard.bound(low, last) >= cfg.margin + droop - 1e-12).all()
    assert (guard.bound(low, low) < guard.bound(low, last)).all()


def test_a_target_held_below_its_bound_retreats_towards_the_ready_pose(kin):
    """The arm hangs inside the margin under its last target, and the proposal is no better: no
    point of its step keeps the bound, so the target moves `retreat` of the way to the ready
    pose instead of staying put (which the same proposal, again and again, would make for good)."""
    cfg = ArmGuardConfig(velocity_lead=0.0)
    guard = ArmChassisGuard(cfg, kinematics=kin)
    q = arm_samples(4000, seed=4)
    last = q[(kin.clearance(q) > 0.045) & (kin.clearance(q) < 0.05)][:1]
    near = last + np.random.default_rng(5).normal(0.0, 0.05, (2000, 6))
    c = kin.clearance(near)
    low = near[(c > 0.02) & (c < 0.03)][:1]  # the measured arm, 2-3 cm off, close by
    guard(last, last)  # the guard's last target
    out = guard(low, low)  # proposal = measured: below the bound, and so is the last target
    expected = last + cfg.retreat * (guard.ready - last)
    np.testing.assert_allclose(out, expected)
    assert kin.clearance(out)[0] > kin.clearance(last)[0]


def test_reset_starts_a_world_from_its_measured_arm(kin):
    guard = ArmChassisGuard(kinematics=kin)
    q = np.tile(READY, (3, 1))
    guard(q, q)
    guard.reset(np.array([1]))
    assert np.isnan(guard.last[1]).all() and not np.isnan(guard.last[[0, 2]]).any()
    moved = q + 0.01
    out = guard(moved, moved)
    np.testing.assert_allclose(guard.last, out)


def test_a_joint_running_at_its_limit_gets_its_target_pulled_in(kin):
    cfg = ArmGuardConfig(velocity_lead=0.1)
    guard = ArmChassisGuard(cfg, kinematics=kin)
    q = np.tile(READY, (2, 1))
    target = q.copy()
    target[:, 4] = HI[4] + 0.2  # past the wrist's upper limit
    speed = np.zeros((2, 6))
    speed[1, 4] = 2.0  # world 1's wrist runs up at 2 rad/s, world 0's stands
    out = guard(target, q, speed)
    np.testing.assert_allclose(out[:, 4], [HI[4], HI[4] - 0.1 * 2.0])
    np.testing.assert_allclose(np.delete(out, 4, axis=1), np.delete(q, 4, axis=1))


@pytest.mark.parametrize("field, value", [("margin", -0.01), ("approach", 0.0),
                                          ("approach", 1.5), ("bisection_steps", 0),
                                          ("retreat", 1.5)])
def test_bad_guard_settings_are_refused(field, value):
    with pytest.raises(ValueError, match=field):
        replace(ArmGuardConfig(), **{field: value})


def test_guarded_policy_keeps_its_arm_off_the_chassis_reaching_into_it():
    """The shipped policy, told to put the gripper inside the chassis' front (arm frame x 0.1 m,
    z -0.06 m): with the guard the arm stays off it; the network alone (neither the guard nor
    the hand-error integral) presses the palm on it."""
    clearance, force = {}, {}
    for name, guard in (("guarded", ArmGuardConfig()), ("raw", None)):
        ctrl = PolicyController.load(default_checkpoint(), arm_guard=guard,
                                     hand_integral=HandErrorIntegralConfig() if guard else None)
        with make_world(SimConfig(n_envs=2, seed=0)) as world:
            cmd = np.tile(world.nominal_commands(), (2, 1))  # the ready pose's orientation
            cmd[:, 2:5] = [0.1, 0.0, -0.06]
            world.set_commands(cmd)
            ctrl.reset(np.arange(2), world.state())
            lowest, strongest = np.inf, 0.0
            for _ in range(150):
                obs = world.observe()
                world.step(ctrl.act(obs, world.state(), cmd))
                signals = world.signals()
                lowest = min(lowest, signals.arm_clearance.min())
                strongest = max(strongest, np.linalg.norm(signals.arm_contact_force, axis=-1).max())
            clearance[name], force[name] = lowest, strongest
            assert obs[:, OBS_SLICES["base_height"]].min() > 0.2  # still standing
    margin = ArmGuardConfig().margin
    assert clearance["guarded"] > 0.5 * margin and force["guarded"] == 0.0
    assert clearance["raw"] < 0.0 and force["raw"] > 1.0  # the network alone presses on it
