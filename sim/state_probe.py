"""Body quantities recomputed from a robot state alone.

Callers that hold a `WorldState` but not its world (the hybrid's monitors: the Controller
protocol hands a controller the observation and the state, not the world's `Signals`) read the
base and arm centres of mass, the arm contact forces, the wheel slip and the arm's clearance
to the chassis here: the model's own
sensors (`base_com`, `arm_com`, `<arm link>_contact`, the wheels' frame velocities, see
robot_description.mjcf) after `mj_forward` of each world's qpos, qvel on one scratch `MjData`.

Contact forces depend on the applied controls a little; the scratch data holds the arm PD at the
current arm angles and zero motor torque, so a resting arm contact reads its static force. Where
a world's own `signals()` is at hand (teleop, the viewer), `ProbeReadings.of` takes them exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from wlm.robot_description import DEFAULT_SPEC, RobotSpec
from wlm.robot_description.loaders import load_mujoco

from .arm_clearance import ArmClearance
from .sensors import sensor_slice
from .wheel_slip import wheel_slip
from .world import Signals, WorldState


@dataclass(frozen=True)
class ProbeReadings:
    """Per world: what a state alone tells of the robot's masses and contacts."""

    base_com_world: np.ndarray  # [B, 3] m
    arm_com_world: np.ndarray  # [B, 3] m
    arm_contact_force: np.ndarray  # [B, n_arm_links, 3] N, net contact force per arm link
    wheel_slip: np.ndarray  # [B, 2] m/s, rim speed - hub speed per wheel (sim.wheel_slip)
    arm_clearance: np.ndarray  # [B] m, arm spheres to the chassis box (sim.arm_clearance)

    @classmethod
    def of(cls, sig: Signals) -> ProbeReadings:
        """The readings of a world's own signals (exact, no recomputation)."""
        return cls(sig.base_com_world, sig.arm_com_world, sig.arm_contact_force, sig.wheel_slip,
                   sig.arm_clearance)


class FingerOpening:
    """The fingers' mean opening in [0, 1] (0 closed, 1 fully open) of a batch of states, read
    from the finger joints' positions over their stroke, and their speed [stroke/s]."""

    def __init__(self, model: mujoco.MjModel | None = None, spec: RobotSpec = DEFAULT_SPEC):
        m = model if model is not None else load_mujoco()
        self._qpos = np.array([m.joint(n).qposadr[0] for n in spec.gripper_joints])
        self._qvel = np.array([m.joint(n).dofadr[0] for n in spec.gripper_joints])
        self._stroke = spec.params.finger_stroke

    def __call__(self, state: WorldState) -> np.ndarray:
        return np.clip(state.qpos[:, self._qpos].mean(axis=1) / self._stroke, 0.0, 1.0)

    def speed(self, state: WorldState) -> np.ndarray:
        """[B] the faster finger's speed over the stroke [1/s]."""
        return np.abs(state.qvel[:, self._qvel]).max(axis=1) / self._stroke


class StateProbe:
    """ProbeReadings of a batch of states, by mj_forward on one scratch MjData."""

    def __init__(self, model: mujoco.MjModel | None = None, spec: RobotSpec = DEFAULT_SPEC):
        self.model = model if model is not None else load_mujoco()
        self.data = mujoco.MjData(self.model)
        m = self.model

        self._base_com, self._arm_com = sensor_slice(m, "base_com"), sensor_slice(m, "arm_com")
        self._contact = [sensor_slice(m, f"{n}_contact") for n in spec.arm_links]
        self._wheel = [tuple(sensor_slice(m, f"{n}_{k}") for k in ("linvel", "angvel", "axis"))
                       for n in spec.wheel_links]
        self._radius = spec.params.wheel_radius
        self._clearance = ArmClearance(m, spec)
        self._arm_act = np.array([m.actuator(f"{n}_pd").id for n in spec.arm_joints])
        self._arm_qpos = np.array([m.joint(n).qposadr[0] for n in spec.arm_joints])

    def __call__(self, state: WorldState) -> ProbeReadings:
        m, d = self.model, self.data
        B = state.qpos.shape[0]
        sd = np.full((B, m.nsensordata), np.nan)  # NaN readings make every monitor trip
        for i in range(B):
            qpos, qvel = state.qpos[i], state.qvel[i]
            if not (np.isfinite(qpos).all() and np.isfinite(qvel).all()):
                continue
            d.qpos[:], d.qvel[:] = qpos, qvel
            d.ctrl[:] = 0.0
            d.ctrl[self._arm_act] = qpos[self._arm_qpos]
            mujoco.mj_forward(m, d)
            sd[i] = d.sensordata
        return ProbeReadings(
            sd[:, self._base_com], sd[:, self._arm_com],
            np.stack([sd[:, s] for s in self._contact], axis=1),
            np.stack([wheel_slip(sd[:, v], sd[:, w], sd[:, a], self._radius)
                      for v, w, a in self._wheel], axis=1),
            self._clearance(sd))
