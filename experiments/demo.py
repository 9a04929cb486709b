"""`wlm demo`: the robot in simulation under the best controller the toolkit has."""

from __future__ import annotations

import numpy as np

from sim import SimConfig, make_world
from sim.layout import OBS_SLICES


def _joint_hold(world, obs: np.ndarray) -> np.ndarray:
    """Hold the stance with a leg PD and the arm at its reset pose; the wheels are left free."""
    kp, kd = 40.0, 1.0
    nominal = np.array([world.spec.nominal[n] for n in world.spec.leg_joints])
    action = np.zeros((world.n_envs, 12))
    q, qd = obs[:, OBS_SLICES["leg_q"]], obs[:, OBS_SLICES["leg_qd"]]
    action[:, 0:4] = kp * (nominal - q) - kd * qd
    action[:, 6:12] = obs[:, OBS_SLICES["arm_q"]]
    return action


def run_demo(seconds: float = 4.0, n_envs: int = 4, echo=print) -> dict:
    with make_world(SimConfig(n_envs=n_envs, seed=0)) as world:
        obs = world.reset()
        steps = int(round(seconds / world.control_dt))
        echo(f"{'t [s]':>6} {'height [m]':>11} {'tilt [deg]':>11}")
        for k in range(steps):
            obs = world.step(_joint_hold(world, obs))
            if k % max(1, steps // 8) == 0 or k == steps - 1:
                g = obs[:, OBS_SLICES["projected_gravity_body"]]
                tilt = np.degrees(np.arccos(np.clip(-g[:, 2], -1, 1)))
                echo(f"{(k + 1) * world.control_dt:6.2f} {obs[:, 0].mean():11.3f} {tilt.mean():11.1f}")
        return {"final_height": float(obs[:, 0].mean())}
