"""Traction control: the wheel torque bound backs off on slip, regrows, and keeps the WBC up on
slippery ground where the fixed 5 Nm budget falls."""

import numpy as np
import pytest

from wlm.wbc import WbcConfig
from wlm.wbc.traction import TractionLimit


def test_each_bound_backs_off_on_its_wheels_driven_slip_and_regrows():
    cfg = WbcConfig(wheel_torque_limit=5.0, slip_threshold=0.15, traction_backoff=0.7,
                    traction_torque_min=1.0, traction_recovery=5.0, control_dt=0.02)
    tl = TractionLimit(cfg)
    np.testing.assert_allclose(tl.update([0.01, -0.02], [4.0, 4.0]), [5.0, 5.0])
    # the left wheel spins ahead under 4 Nm: its bound drops to 0.7 x 4 Nm, the right keeps 5
    np.testing.assert_allclose(tl.update([0.5, 0.0], [4.0, 2.0]), [2.8, 5.0])
    assert tl.slipping.tolist() == [True, False]
    # slip against the torque (a push drags the wheel along) is not the torque's doing
    np.testing.assert_allclose(tl.update([0.0, -0.5], [2.8, 3.0]), [2.9, 5.0])
    # braking too hard (skid under negative torque) counts; it keeps dropping to the minimum
    for _ in range(10):
        tl.update([0.0, -0.4], [2.9, -3.0])
    np.testing.assert_allclose(tl.limit, [3.9, 1.0])  # meanwhile the left regrows
    # rolling again: regrows at 5 Nm/s = 0.1 Nm per 20 ms step, up to the configured budget
    np.testing.assert_allclose(tl.update([0.0, 0.0], [1.0, 1.0]), [4.0, 1.1])
    for _ in range(100):
        tl.update([0.0, 0.0], [1.0, 1.0])
    np.testing.assert_allclose(tl.limit, [5.0, 5.0])
    tl.update([0.3, 0.3], [3.0, 3.0])
    tl.reset()
    np.testing.assert_allclose(tl.limit, [5.0, 5.0])
    assert not tl.slipping.any()


def _falls_on(friction: float, cfg: WbcConfig, steps: int = 150):
    from wlm.sim import SimConfig, make_world
    from wlm.sim.disturbances import Disturbance
    from wlm.sim.protocol import ProtocolConfig, run_protocol
    from wlm.wbc.batched import BatchedWbc

    pcfg = ProtocolConfig(repetitions=1, steps=steps, seed=1)
    with make_world(SimConfig(n_envs=pcfg.n_envs, n_threads=1, seed=1)) as world:
        ctl = BatchedWbc(world.n_envs, cfg)
        trace = run_protocol(world, ctl, pcfg, disturbance=Disturbance("ice", friction=friction))
    return trace.fallen[-1], ctl.stats()


@pytest.mark.filterwarnings("ignore:a gripper target")
def test_wbc_stays_up_on_friction_0_2_only_with_traction_control():
    fallen, stats = _falls_on(0.2, WbcConfig())
    assert not fallen.any(), fallen
    assert stats["wheel_slip"] > 0  # the bound did back off
    fixed_budget, _ = _falls_on(0.2, WbcConfig(slip_threshold=np.inf))
    assert fixed_budget.any()  # the same runs with the fixed 5 Nm budget fall
