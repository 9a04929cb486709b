"""The shared closed loop (sim.rollout): command schedule, episode ends and restarts, falls."""

import numpy as np
import pytest

from wlm.sim import SimConfig, make_world
from wlm.sim.layout import CMD_GRIPPER_POS, CMD_GRIPPER_ROTVEC, CMD_VX, CMD_WZ
from wlm.sim.protocol import ProtocolConfig
from wlm.sim.rollout import CommandSchedule, OrientationDraws, Rollout


def schedule(n, retarget_steps=5, velocity_steps=None, seed=0):
    rng = np.random.default_rng(seed)
    draws = []

    def velocities(ids):
        draws.append(np.array(ids))
        return rng.uniform(-1, 1, len(ids)), rng.uniform(-0.5, 0.5, len(ids))

    box = ProtocolConfig()
    return CommandSchedule(box.targets(n, rng), retarget_steps, velocities, velocity_steps), draws


def test_targets_walk_inside_the_box_and_jump_on_each_worlds_own_clock():
    sched, _ = schedule(3, retarget_steps=5)
    cmd = np.zeros((3, 8))
    sched.start(cmd, np.arange(3))
    first = cmd[:, CMD_GRIPPER_POS].copy()
    ep_step = np.array([0, 4, 5])  # a fresh episode, one before its jump, one at its jump
    retarget = sched.advance(cmd, ep_step)
    assert retarget.tolist() == [True, False, True]
    p = cmd[:, CMD_GRIPPER_POS]
    assert np.array_equal(p[0], first[0])  # a fresh episode keeps its first target
    assert 0 < np.linalg.norm(p[1] - first[1]) < 0.02  # a walk step (2 mm std per axis)
    assert np.linalg.norm(p[2] - first[2]) > 0.02  # a jump
    box = ProtocolConfig()
    half = 0.5 * np.array(box.box_size)
    for k in range(1, 300):
        sched.advance(cmd, np.full(3, k))
        assert (np.abs(cmd[:, CMD_GRIPPER_POS] - box.box_center) <= half + 1e-12).all()


def test_without_retargeting_the_first_target_holds_and_speeds_still_redraw():
    sched, draws = schedule(2, retarget_steps=None, velocity_steps=3)
    cmd = np.zeros((2, 8))
    sched.start(cmd, np.arange(2))
    first = cmd[:, CMD_GRIPPER_POS].copy()
    retargets = [sched.advance(cmd, np.full(2, k)).tolist() for k in range(7)]
    assert retargets == [[True, True]] + [[False, False]] * 6
    assert np.array_equal(cmd[:, CMD_GRIPPER_POS], first)
    assert len(draws) == 3  # the start, then steps 3 and 6


def test_speeds_are_redrawn_on_their_period_only():
    sched, draws = schedule(2, velocity_steps=10)
    cmd = np.zeros((2, 8))
    sched.start(cmd, np.arange(2))
    v0 = cmd[:, [CMD_VX, CMD_WZ]].copy()
    sched.advance(cmd, np.array([9, 9]))
    assert np.array_equal(cmd[:, [CMD_VX, CMD_WZ]], v0)
    sched.advance(cmd, np.array([10, 3]))
    assert not np.array_equal(cmd[0, [CMD_VX, CMD_WZ]], v0[0])
    assert np.array_equal(cmd[1, [CMD_VX, CMD_WZ]], v0[1])
    assert [d.tolist() for d in draws] == [[0, 1], [0]]
    with pytest.raises(ValueError, match="retarget_steps"):
        schedule(2, retarget_steps=0)


def push_at_step_two(world, roll, ids):
    """3 m/s forward on the base at episode step 2: without torques the robot tips in < 0.5 s."""
    due = ids[roll.ep_step[ids] == 2]
    if due.size:
        world.push(np.tile([3.0, 0.0, 0.0], (due.size, 1)), due)


def test_episodes_end_at_a_fall_or_their_length_and_restart():
    started = []
    idle = np.zeros((3, 12))
    with make_world(SimConfig(n_envs=3, n_threads=1, seed=0)) as world:
        sched, _ = schedule(3)
        roll = Rollout(world, sched, episode_steps=60, on_new_episodes=lambda ids: started.append(ids))
        roll.start()
        fell_ids, ends = [], 0
        for _ in range(180):  # worlds 0, 1 pushed over in every episode; world 2 left alone
            roll.advance_commands()
            push_at_step_two(world, roll, np.array([0, 1]))
            step = roll.step(idle)
            fell_ids += np.flatnonzero(step.fell).tolist()
            ends += len(step.ended)
            assert set(np.flatnonzero(step.fell)) <= set(step.ended.tolist())
            assert (roll.ep_step[step.ended] == 0).all() and not roll.fallen[step.ended].any()
        assert set(fell_ids) == {0, 1} and len(fell_ids) >= 6  # a fall in every pushed episode
        assert ends == len(fell_ids) + 3 == sum(len(s) for s in started[1:])  # + world 2's three
        assert roll.episodes_started == 3 + ends and roll.episode.max() == roll.episodes_started - 1
        # one episode per world: the fall is kept, nothing restarts
        sched, _ = schedule(3)
        roll = Rollout(world, sched)
        roll.start()
        for _ in range(100):
            roll.advance_commands()
            push_at_step_two(world, roll, np.array([0]))
            assert len(roll.step(idle).ended) == 0
        assert roll.fallen.tolist() == [True, False, False] and roll.episodes_started == 3


def _orientation_schedule(n, draws, retarget_steps=5, seed=3):
    nominal = np.array([0.0, 2.54, 0.0])  # the ready pose's grasp orientation (yaw frame)
    rng = np.random.default_rng(seed)
    gen = draws.generator(nominal, n, 0.02, rng)
    return CommandSchedule(ProtocolConfig().targets(n, rng), retarget_steps, lambda ids: (
        np.zeros(len(ids)), np.zeros(len(ids))), orientations=gen), gen, nominal


def test_orientation_draws_turn_the_nominal_grasp_within_their_angles_and_jump_with_targets():
    from scipy.spatial.transform import Rotation

    draws = OrientationDraws(low=(-0.2, -0.5, -1.0), high=(0.1, 0.3, 1.0), nominal_fraction=0.25,
                             rate=None)
    sched, gen, nominal = _orientation_schedule(400, draws)
    cmd = np.zeros((400, 8))
    sched.start(cmd, np.arange(400))
    assert np.allclose(cmd[:, CMD_GRIPPER_ROTVEC], nominal)  # an episode starts as it resets
    sched.advance(cmd, np.zeros(400, int))  # without a rate the command jumps to its draw
    offsets = (Rotation.from_rotvec(nominal).inv()
               * Rotation.from_rotvec(cmd[:, CMD_GRIPPER_ROTVEC])).as_euler("xyz")
    assert (offsets >= np.array(draws.low) - 1e-9).all()
    assert (offsets <= np.array(draws.high) + 1e-9).all()
    kept = np.all(np.abs(offsets) < 1e-9, axis=1).mean()
    assert 0.15 < kept < 0.35  # the nominal share
    assert np.ptp(offsets[:, 2]) > 1.5  # the roll spans its range
    assert np.linalg.norm(cmd[:, CMD_GRIPPER_ROTVEC], axis=1).max() <= draws.max_angle
    first = cmd[:, CMD_GRIPPER_ROTVEC].copy()
    sched.advance(cmd, np.full(400, 4))  # a walk step: orientations hold
    assert np.allclose(cmd[:, CMD_GRIPPER_ROTVEC], first)
    sched.advance(cmd, np.full(400, 5))  # a jump: fresh orientations
    moved = np.any(np.abs(cmd[:, CMD_GRIPPER_ROTVEC] - first) > 1e-9, axis=1).mean()
    assert moved > 0.6


def test_orientation_commands_turn_towards_their_draws_at_the_rate():
    from scipy.spatial.transform import Rotation

    draws = OrientationDraws(nominal_fraction=0.0, rate=1.0)  # 0.02 rad per 20 ms step
    sched, gen, nominal = _orientation_schedule(50, draws, retarget_steps=None)
    cmd = np.zeros((50, 8))
    sched.start(cmd, np.arange(50))
    goal = Rotation.from_rotvec(gen.goals)
    left = (goal.inv() * Rotation.from_rotvec(cmd[:, CMD_GRIPPER_ROTVEC])).magnitude()
    for k in range(200):
        prev = Rotation.from_rotvec(cmd[:, CMD_GRIPPER_ROTVEC])
        sched.advance(cmd, np.full(50, k))
        now = Rotation.from_rotvec(cmd[:, CMD_GRIPPER_ROTVEC])
        assert ((prev.inv() * now).magnitude() <= 0.02 + 1e-9).all()
        gap = (goal.inv() * now).magnitude()
        assert (gap <= np.maximum(left - 0.02, 0.0) + 1e-9).all()  # nearer by a step each
        left = gap
    assert np.array_equal(cmd[:, CMD_GRIPPER_ROTVEC], gen.goals)  # arrived, exactly
    sched.advance(cmd, np.full(50, 200))
    assert np.array_equal(cmd[:, CMD_GRIPPER_ROTVEC], gen.goals)  # and held there


def test_bad_orientation_draws_are_refused():
    with pytest.raises(ValueError, match="low <= high"):
        OrientationDraws(low=(0.5, 0, 0), high=(0.1, 0, 0))
    with pytest.raises(ValueError, match="nominal_fraction"):
        OrientationDraws(nominal_fraction=1.5)
    with pytest.raises(ValueError, match="rate"):
        OrientationDraws(rate=0.0)
    with pytest.raises(ValueError, match="max_angle"):
        OrientationDraws(max_angle=4.0)


def test_box_far_face_moves_out_and_the_near_face_stays():
    box = ProtocolConfig().with_box_scaled(1.3)
    far = box.with_box_far_x(0.55)
    (lo, hi), (lo2, hi2) = box.box_bounds(), far.box_bounds()
    assert np.allclose(lo2, lo) and np.isclose(hi2[0], 0.55) and np.allclose(hi2[1:], hi[1:])
    assert box.with_box_far_x(None) is box
    with pytest.raises(ValueError, match="near face"):
        box.with_box_far_x(lo[0] - 0.01)
