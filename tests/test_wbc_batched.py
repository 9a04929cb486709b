"""Worlds stepped together (`BatchedWbc`, `WholeBodyController.compute_batch`) act as each
controller stepped alone, and a fault in one world stays in that world."""

from types import SimpleNamespace

import numpy as np
import pinocchio as pin

from wlm.sim import SimConfig, make_world
from wlm.sim.layout import CMD_GRIPPER_POS, CMD_GRIPPER_ROTVEC, CMD_VX, CMD_WZ
from wlm.sim.protocol import ProtocolConfig, run_protocol
from wlm.wbc import WbcConfig
from wlm.wbc.batched import BatchedWbc
from wlm.wbc.controller import WholeBodyController

N_WORLDS, STEPS = 3, 40


def _recorded_inputs(preset: str = "default"):
    """(states q, v, commands) of a short closed-loop run of three worlds: driving, turning,
    pushed about by their own controllers."""
    proto = ProtocolConfig(cases=((0.5, 0.5), (0.3, -0.5), (0.0, 0.3)), repetitions=1,
                           steps=STEPS, seed=2)
    log = []

    class Recording(BatchedWbc):
        def act(self, obs, state, commands):
            log.append((state.q.copy(), state.v.copy(), np.array(commands, float)))
            return super().act(obs, state, commands)

    with make_world(SimConfig(n_envs=N_WORLDS, seed=2, n_threads=1)) as world:
        run_protocol(world, Recording(N_WORLDS, WbcConfig.preset(preset)), proto)
    return log


def _alone(log, preset: str = "default") -> np.ndarray:
    ctls = [WholeBodyController(WbcConfig.preset(preset)) for _ in range(N_WORLDS)]
    for i, ctl in enumerate(ctls):
        ctl.reset(log[0][0][i])
    out = []
    for q, v, c in log:
        out.append([ctl.compute(q[i], v[i], c[i, CMD_VX], c[i, CMD_WZ], c[i, CMD_GRIPPER_POS],
                                c[i, CMD_GRIPPER_ROTVEC]) for i, ctl in enumerate(ctls)])
    return np.array(out)


def _together(log, preset: str = "default", spoil=None) -> tuple[np.ndarray, BatchedWbc]:
    batch = BatchedWbc(N_WORLDS, WbcConfig.preset(preset))
    batch.reset(np.arange(N_WORLDS), SimpleNamespace(q=log[0][0]))
    out = []
    for k, (q, v, c) in enumerate(log):
        if spoil is not None:
            q, v, c = spoil(k, q.copy(), v.copy(), c.copy())
        out.append(batch.act(None, SimpleNamespace(q=q, v=v), c))
    return np.array(out), batch


def test_worlds_stepped_together_act_as_each_alone():
    for preset in ("default", "placo"):
        log = _recorded_inputs(preset)
        together, _ = _together(log, preset)
        np.testing.assert_allclose(together, _alone(log, preset), rtol=0, atol=1e-9)


def test_a_fault_in_one_world_stays_there():
    log = _recorded_inputs()
    alone = _alone(log)

    def spoil(k, q, v, c):
        if k == 10:
            q[1, 0] = np.nan  # world 1: a non-finite state
        if k == 20:
            lean = pin.Quaternion(pin.AngleAxis(1.2, np.array([0.0, 1.0, 0.0]))).coeffs()
            q[2, 3:7] = lean  # world 2: fallen far over
        return q, v, c

    together, batch = _together(log, spoil=spoil)
    counters = [c.counters for c in batch.controllers]
    assert [c.invalid_input for c in counters] == [0, 1, 0]
    assert [c.balance_diverged for c in counters] == [0, 0, 1]
    np.testing.assert_allclose(together[:, 0], alone[:, 0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(together[:10, 1], alone[:10, 1], rtol=0, atol=1e-9)
    assert np.isfinite(together).all()


def test_the_wbc_turns_the_hand_to_drawn_orientations_in_the_test():
    from scipy.spatial.transform import Rotation

    from wlm.sim.rollout import OrientationDraws

    proto = ProtocolConfig(cases=((0.0, 0.0), (0.5, 0.0)), repetitions=2, steps=150,
                           retarget_period=10.0, seed=4,
                           orientations=OrientationDraws(nominal_fraction=0.0))
    with make_world(SimConfig(n_envs=proto.n_envs, seed=4)) as world:
        trace = run_protocol(world, BatchedWbc(proto.n_envs), proto)
        nominal = world.nominal_commands()[CMD_GRIPPER_ROTVEC]
    cmd = Rotation.from_rotvec(trace.commands[-1][:, CMD_GRIPPER_ROTVEC])
    assert (cmd * Rotation.from_rotvec(nominal).inv()).magnitude().min() > 0.2  # turned away
    got = Rotation.from_matrix(trace.gripper_rot_world[-1])
    yaw = Rotation.from_euler("z", trace.base_yaw[-1][:, None])
    err = ((yaw * cmd).inv() * got).magnitude()  # command (yaw frame) against the hand (world)
    assert not trace.fallen[-1].any()
    assert err.max() < 0.15, err
