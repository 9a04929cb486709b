"""A plain single-`MjData` closed loop for the WBC's own tests.

Kept beside the tests (not in wbc/, which never touches the engine) because it checks the
controller against raw MuJoCo without the batched world in between: reset to the nominal stance, hold the
12-d action for `substeps` physics steps (ctrl[:6] torques, ctrl[6:12] arm targets, ctrl[12:14]
finger targets), and report the state in Pinocchio's convention plus ground-truth measures.
"""

from __future__ import annotations

import numpy as np

from wlm.robot_description import DEFAULT_SPEC
from wlm.robot_description.loaders import load_mujoco, load_pinocchio
from wlm.robot_description.state_mapping import StateMapping
from wlm.sim.falls import FallCriteria
from wlm.sim.layout import TEST_BOX_CENTER, TEST_BOX_SIZE

from wlm.wbc.model import RobotModel, rot_z, yaw_of


class MujocoLoop:
    def __init__(self, substeps: int = 4, pin_model=None):
        import mujoco

        self._mj = mujoco
        self.model = load_mujoco()
        self.data = mujoco.MjData(self.model)
        self.pin_model = pin_model if pin_model is not None else load_pinocchio()
        self.map = StateMapping(self.model, self.pin_model)
        self.substeps = substeps
        self.rm = RobotModel(DEFAULT_SPEC, self.pin_model)
        self.grasp_site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE,
                                            DEFAULT_SPEC.gripper_frame)
        self.arm_mount = np.array(DEFAULT_SPEC.params.arm_mount_xyz)
        self.reset()

    def reset(self, q_pin: np.ndarray | None = None) -> None:
        self._mj.mj_resetData(self.model, self.data)
        q = self.rm.neutral_stance() if q_pin is None else q_pin
        self.data.qpos[:] = self.map.q_pin_to_mj(q)
        self.data.ctrl[6:12] = q[self.rm.arm_q]
        self._mj.mj_forward(self.model, self.data)

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        d = self.data
        return self.map.q_mj_to_pin(d.qpos), self.map.v_mj_to_pin(d.qpos, d.qvel)

    def step(self, action: np.ndarray, fingers=(0.0, 0.0)) -> None:
        d = self.data
        d.ctrl[:12] = action
        d.ctrl[12:14] = fingers
        for _ in range(self.substeps):
            self._mj.mj_step(self.model, d)

    # ---- ground truth -----------------------------------------------------------------------
    def base_rotation(self) -> np.ndarray:
        return self.map.base_rotation(self.data.qpos)

    def forward_speed(self) -> float:
        """Base origin velocity along the heading [m/s] (world-frame free-joint velocity)."""
        R_yaw = rot_z(yaw_of(self.base_rotation()))
        return float((R_yaw.T @ self.data.qvel[0:3])[0])

    def yaw_rate(self) -> float:
        return float((self.base_rotation() @ self.data.qvel[3:6])[2])

    def gripper_pos_arm(self) -> np.ndarray:
        R_yaw = rot_z(yaw_of(self.base_rotation()))
        p = self.data.site_xpos[self.grasp_site]
        return R_yaw.T @ (p - self.data.qpos[0:3]) - self.arm_mount

    def fallen(self, criteria: FallCriteria = FallCriteria()) -> bool:
        """The batched sim's tilt and height criteria (sim.falls) on this one world."""
        R = self.base_rotation()
        tilt = np.arccos(np.clip(R[2, 2], -1, 1))
        return bool(self.data.qpos[2] < criteria.min_base_height or tilt > criteria.max_tilt)


# ---- the paper's simulation test on one world (the WBC's own quick check) ----------------------


def run_episode(ctl, sim: MujocoLoop, vx: float, wz: float, steps: int = 500,
                seed: int = 0, walk_step: float = 0.005, settle_steps: int = 50) -> dict:
    """Reset, then drive at (vx, wz) while the gripper target random-walks in the test box.

    Returns falls, forward-speed / yaw-rate RMSE (all steps, and after `settle_steps`), gripper
    position error median / p95 (MuJoCo site vs target, arm frame), fault counters and timing.
    """
    rng = np.random.default_rng(seed)
    centre, half = np.array(TEST_BOX_CENTER), 0.5 * np.array(TEST_BOX_SIZE)  # [m] arm frame
    lo, hi = centre - half, centre + half
    target = rng.uniform(lo, hi)
    sim.reset()
    ctl.reset()
    ctl.reset_counters()
    ctl.compute_times.clear()
    ev, ew, eg, tau_viol = [], [], [], 0
    fallen = False
    limit = np.r_[ctl.rm.leg_effort, ctl.rm.leg_effort[:2]]
    for _ in range(steps):
        q, v = sim.state()
        a = ctl.compute(q, v, vx, wz, target)
        tau_viol += int(np.any(np.abs(a[:6]) > limit + 1e-9) or not np.all(np.isfinite(a)))
        sim.step(a)
        ev.append(sim.forward_speed() - vx)
        ew.append(sim.yaw_rate() - wz)
        eg.append(float(np.linalg.norm(sim.gripper_pos_arm() - target)))
        if sim.fallen():
            fallen = True
            break
        target = np.clip(target + rng.uniform(-walk_step, walk_step, 3), lo, hi)
    ev, ew, eg = np.array(ev), np.array(ew), np.array(eg)
    s = min(settle_steps, len(ev) - 1)
    return {
        "fallen": fallen, "steps": len(ev),
        "vx_rmse": float(np.sqrt(np.mean(ev**2))), "wz_rmse": float(np.sqrt(np.mean(ew**2))),
        "vx_rmse_settled": float(np.sqrt(np.mean(ev[s:] ** 2))),
        "wz_rmse_settled": float(np.sqrt(np.mean(ew[s:] ** 2))),
        "gripper_err_median": float(np.median(eg)), "gripper_err_p95": float(np.percentile(eg, 95)),
        "torque_violations": tau_viol, "counters": ctl.counters.as_dict(),
        **{f"time_{k}": v for k, v in ctl.timing_summary().items()},
    }
