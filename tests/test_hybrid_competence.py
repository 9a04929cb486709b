"""The measured actuation delay and the per-layer choice of controller built on it."""

import numpy as np
import pytest
from support import ConstantController as Constant
from typer.testing import CliRunner

from wlm.hybrid.actuation_delay import (WHEEL_ACTION_COLUMNS, ActuationDelayEstimator,
                                        DelayEstimatorConfig)
from wlm.hybrid.competence import CompetenceArbiter, CompetenceConfig
from wlm.sim.layout import ACTION_DIM, ARM_SLICE, OBS_DIM, OBS_SLICES, TORQUE_SLICE


def synthetic_step(u_hist: list, qd: np.ndarray, delay: np.ndarray, rng, gain=2.0, noise=0.02):
    """A plant whose observed wheel speed answers the torque sent 1 + delay steps ago."""
    B = len(delay)
    u = rng.normal(0, 1.0, (B, 2))
    u_hist.append(u)
    past = np.array([u_hist[-2 - d][i] if len(u_hist) >= 2 + d else np.zeros(2)
                     for i, d in enumerate(delay)])
    qd = qd + gain * past + rng.normal(0, noise, (B, 2))
    obs = np.zeros((B, OBS_DIM))
    obs[:, OBS_SLICES["wheel_qd"]] = qd
    action = np.zeros((B, ACTION_DIM))
    action[:, WHEEL_ACTION_COLUMNS] = u
    return obs, action, qd


def test_estimator_reads_each_delay_of_a_synthetic_plant():
    rng = np.random.default_rng(0)
    delay = np.array([0, 1, 2, 3])
    est = ActuationDelayEstimator(len(delay))
    hist, qd = [], np.zeros((len(delay), 2))
    for _ in range(60):
        obs, action, qd = synthetic_step(hist, qd, delay, rng)
        est.update(obs, action)
    np.testing.assert_array_equal(est.delay, delay)
    est.reset(np.array([1]))
    assert est.delay[1] == -1  # nothing known after a reset


def test_estimator_reads_an_injected_latency_in_the_closed_loop():
    """The shipped policy balances three worlds whose observations arrive 0, 1 and 2 control
    steps late (sim.perception's latency buffer), its speed command stepping every 0.5 s (the
    excitation; at a steady cruise its torques hardly change and the delay stays unknown): over
    its second second, every reading of each world is within one step of its injected delay,
    and most are exact."""
    from wlm.learning.policy import PolicyController, default_checkpoint
    from wlm.sim import SimConfig, make_world
    from wlm.sim.perception import LatencyBuffer, delayed

    injected = np.array([0, 1, 2])
    with make_world(SimConfig(n_envs=3, n_threads=1, seed=2)) as world:
        world.reset()
        policy = PolicyController.load(default_checkpoint())
        policy.reset(np.arange(3), world.state())
        cmd = np.tile(world.nominal_commands(), (3, 1))
        cmd[:, 0] = 0.5
        world.set_commands(cmd)
        buffer = LatencyBuffer(3, 2)
        buffer.set_delay(injected)
        est = ActuationDelayEstimator(3)
        readings = []
        for k in range(100):
            cmd[:, 0] = (0.5, -0.3, 0.0, 0.4)[(k // 25) % 4]
            world.set_commands(cmd)
            obs, state = delayed(buffer, world.observe(), world.state())
            action = policy.act(obs, state, cmd)
            readings.append(est.update(obs, action).copy())
            world.step(action)
        assert not world.signals().base_pos_world[:, 2].min() < 0.15  # all still standing
    late = np.array(readings[50:])
    read = late >= 0
    assert read.mean(axis=0).min() > 0.5, late.T  # the estimate is known most of the time
    assert (np.abs(late - injected)[read] <= 1).all(), late.T
    exact = ((late == injected) & read).sum(axis=0) / read.sum(axis=0)
    assert exact.min() > 0.8, late.T


def test_arbiter_hands_the_base_over_with_hysteresis():
    cfg = CompetenceConfig(confirm_steps=3, return_time=0.2)  # 10 steps at 50 Hz
    arb = CompetenceArbiter(1, cfg)
    assert arb.policy_base[0]  # unknown delay: the policy balances
    rng = np.random.default_rng(1)
    hist, qd = [], np.zeros((1, 2))

    def feed(delay, steps):
        nonlocal qd
        placed = []
        for _ in range(steps):
            obs, action, qd = synthetic_step(hist, qd, np.array([delay]), rng)
            arb.update(obs, action)
            placed.append(bool(arb.policy_base[0]))
        return placed

    assert not feed(0, 40)[-1]  # no delay: the WBC balances
    after = feed(2, 40)
    assert after[-1] and not after[0]  # a delay appears: the policy takes the base, not at once
    cols = arb.wbc_columns()
    assert not cols[0, TORQUE_SLICE].any() and cols[0, ARM_SLICE].all()
    back = feed(0, 60)
    k = back.index(False)
    assert k >= 10  # the return waits for return_time of clear readings
    assert arb.switches == 3


def test_an_unreadable_delay_hands_the_base_to_the_wbc_after_the_timeout():
    cfg = CompetenceConfig(unknown_timeout=0.5)  # 25 steps
    arb = CompetenceArbiter(1, cfg)
    still = np.zeros((1, OBS_DIM)), np.zeros((1, ACTION_DIM))  # no excitation: nothing to read
    placed = []
    for _ in range(40):
        arb.update(*still)
        placed.append(bool(arb.policy_base[0]))
    assert placed[:24] == [True] * 24 and not placed[-1]
    assert arb.delay[0] < 0  # still unknown
    rng = np.random.default_rng(2)
    hist, qd = [], np.zeros((1, 2))
    for _ in range(40):  # a delay shows once the robot moves: the policy balances again
        obs, action, qd = synthetic_step(hist, qd, np.array([2]), rng)
        arb.update(obs, action)
    assert arb.policy_base[0]
    with pytest.raises(ValueError, match="unknown_timeout"):
        CompetenceConfig(unknown_timeout=float("nan"))


def test_competence_config_refuses_bad_values():
    with pytest.raises(ValueError, match="arm"):
        CompetenceConfig(arm="both")
    with pytest.raises(ValueError, match="time_constant"):
        DelayEstimatorConfig(time_constant=float("inf"))


def test_a_base_hand_over_is_bumpless():
    """When the arbiter moves the base from the WBC to the policy, the torques change by at
    most the switch bound per step, while the arm stays the WBC's."""
    from wlm.hybrid.supervisor import Supervisor, SupervisorConfig
    from wlm.sim.state_probe import ProbeReadings
    from wlm.sim.world import WorldState

    B = 2
    state = WorldState(np.zeros(B), np.zeros((B, 21)), np.zeros((B, 20)), np.zeros((B, 22)),
                       np.zeros((B, 20)))
    readings = ProbeReadings(np.zeros((B, 3)), np.zeros((B, 3)), np.zeros((B, 6, 3)),
                             np.zeros((B, 2)), np.full(B, 0.1))
    cfg = SupervisorConfig(max_torque_step=0.5, arm_guard=None, competence=CompetenceConfig())
    sup = Supervisor(Constant(4.0), Constant(-4.0), [], cfg, n_envs=B, probe=lambda s: readings)
    sup.reset(np.arange(B), state)
    obs = np.zeros((B, OBS_DIM))
    sup.arbiter.policy_base[:] = False  # as if a zero delay had been read
    last = sup.act(obs, state, np.zeros((B, 8)))
    assert (last == -4.0).all()
    sup.arbiter.policy_base[0] = True  # a delay read in world 0
    for _ in range(30):
        out = sup.act(obs, state, np.zeros((B, 8)))
        assert (np.abs(out[:, TORQUE_SLICE] - last[:, TORQUE_SLICE]) <= 0.5 + 1e-12).all()
        assert (out[:, ARM_SLICE] == -4.0).all()
        last = out
    assert (out[0, TORQUE_SLICE] == 4.0).all() and (out[1, TORQUE_SLICE] == -4.0).all()
    assert sup.stats()["base_fallback_fraction"] < 1.0


def test_a_trip_leaves_the_base_with_the_policy_under_a_measured_delay():
    """A monitor's trip hands the WBC the whole action, except the base of a world where the
    policy balances because a delay was measured (the WBC falls there); with the override off,
    the base goes to the WBC too."""
    from wlm.hybrid.supervisor import FALLBACK, Supervisor, SupervisorConfig
    from wlm.sim.state_probe import ProbeReadings
    from wlm.sim.world import WorldState

    B = 2
    state = WorldState(np.zeros(B), np.zeros((B, 21)), np.zeros((B, 20)), np.zeros((B, 22)),
                       np.zeros((B, 20)))
    readings = ProbeReadings(np.zeros((B, 3)), np.zeros((B, 3)), np.zeros((B, 6, 3)),
                             np.zeros((B, 2)), np.full(B, 0.1))
    obs = np.zeros((B, OBS_DIM))
    bases = {}
    for override in (True, False):
        cfg = SupervisorConfig(max_torque_step=100.0, arm_guard=None, competence=CompetenceConfig(
            base_delay_over_monitors=override))
        sup = Supervisor(Constant(4.0), Constant(-4.0), [], cfg, n_envs=B,
                         probe=lambda s: readings)
        sup.reset(np.arange(B), state)
        sup.arbiter.policy_base[:] = True
        sup.arbiter.decided[:] = [True, False]  # world 0 measured a delay, world 1 not yet
        sup.force(np.arange(B), FALLBACK)  # as a tripped monitor of the whole action does
        out = sup.act(obs, state, np.zeros((B, 8)))
        assert (out[:, ARM_SLICE] == -4.0).all()
        bases[override] = out[:, TORQUE_SLICE]
    assert (bases[True][0] == 4.0).all() and (bases[True][1] == -4.0).all()
    assert (bases[False] == -4.0).all()


def test_task_cli_refuses_an_unknown_disturbance():
    from wlm.experiments.cli import app

    r = CliRunner().invoke(app, ["task", "fan", "-n", "1", "-d", "gale_force"])
    assert r.exit_code == 2, r.output
    assert "gale_force" in r.output and "--disturbance" in r.output


def test_task_episode_takes_the_disturbance():
    """A push during the approach changes the base's speed by impulse / mass at its time, and a
    payload sits at the grasp point from the start."""
    from wlm.experiments.task import TASKS, episode_seeds
    from wlm.sim.disturbances import disturbance
    from wlm.wbc.batched import BatchedWbc

    speeds, payloads = [], []

    def watch(world, op):
        speeds.append(world.signals().base_vel_yaw[0, :2].copy())
        payloads.append(float(world._payload[0]))
        if len(speeds) >= 40:
            raise StopIteration

    with pytest.raises(StopIteration):
        TASKS["fan"].episode(BatchedWbc(1), episode_seeds(0, 1)[0], on_step=watch,
                             disturbance=disturbance("push=10,at=0.5,payload=1"))
    jumps = np.linalg.norm(np.diff(speeds, axis=0), axis=1)
    assert jumps.argmax() == 24, jumps  # the push comes before step 25 (0.5 s)
    # 10 N s on ~14.7 kg: ~0.7 m/s, far above what the controller itself changes in a step
    assert jumps[24] > 0.4 and np.delete(jumps, 24).max() < 0.5 * jumps[24]
    assert payloads[0] == pytest.approx(1.0)
