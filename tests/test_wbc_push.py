"""The WBC under sideways pushes: a push across the heading lifts a wheel; the crouched stance
and the soft roll task keep the robot up where the old stance and stiff roll fell."""

import numpy as np
import pytest

from wlm.robot_description import DEFAULT_SPEC
from wlm.sim.disturbances import push_base
from wlm.sim.falls import FallCriteria
from wlm.wbc.config import WbcConfig

ANGLES_DEG = (60.0, 75.0, 90.0, -75.0, -60.0)  # from the heading, + to the left


def _falls_after_a_push(cfg: WbcConfig, impulse: float = 15.0) -> np.ndarray:
    """Worlds standing in the ready pose, pushed at 1 s at ANGLES_DEG; fallen by 3 s."""
    from wlm.sim import SimConfig, make_world
    from wlm.wbc.batched import BatchedWbc

    n, falls = len(ANGLES_DEG), FallCriteria()
    fallen = np.zeros(n, bool)
    with make_world(SimConfig(n_envs=n, seed=0, n_threads=1)) as world:
        obs = world.reset()
        ctrl = BatchedWbc(n, cfg)
        ctrl.reset(np.arange(n), world.state())
        commands = np.tile(world.nominal_commands(), (n, 1))
        world.set_commands(commands)
        for t in range(150):
            if t == 50:
                heading = world.signals().base_yaw
                push_base(world, np.full(n, impulse), heading + np.deg2rad(ANGLES_DEG))
            obs = world.step(ctrl.act(obs, world.state(), commands))
            fallen |= falls.fallen(world.signals())
    return fallen


@pytest.mark.filterwarnings("ignore:a gripper target")
def test_the_wbc_stays_up_after_sideways_pushes_that_felled_the_stiff_stance():
    assert not _falls_after_a_push(WbcConfig()).any()
    # the spec's stance and the roll weight the WBC had
    stiff = WbcConfig(base_height=DEFAULT_SPEC.stance_base_height(), roll_weight=10.0)
    assert _falls_after_a_push(stiff).sum() >= 2


def test_the_height_target_starts_where_the_robot_stands_and_ramps_to_the_crouch():
    from wlm.wbc.controller import WholeBodyController

    ctl = WholeBodyController()
    rm, cfg = ctl.rm, ctl.cfg
    q = rm.neutral_stance()  # the spec's stance, above the controller's crouch
    q[rm.leg_q] += 0.05
    ctl.reset(q)
    assert ctl.height_ref == pytest.approx(rm.update(q, np.zeros(rm.nv)).base_height, abs=1e-12)
    start, refs = ctl.height_ref, []
    for _ in range(60):
        ctl.compute(q, np.zeros(rm.nv))
        refs.append(ctl.height_ref)
    steps = np.diff([start, *refs])
    assert np.all(np.abs(steps) <= cfg.height_rate_max * cfg.control_dt + 1e-12)
    assert refs[-1] == pytest.approx(cfg.base_height)
    np.testing.assert_allclose(ctl.leg_target, ctl.leg_stance)
