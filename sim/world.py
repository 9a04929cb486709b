"""The batched-world interface that wbc and learning program against.

A backend (MuJoCo on CPU threads today, MuJoCo Warp on a GPU later) implements `BatchedWorld`;
nothing above `sim/` touches the physics engine directly.
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from wlm.robot_description.state_mapping import StateMapping

    from .observation import StateIndex


@dataclass(frozen=True)
class WorldState:
    """The robot's full state in every world, in both conventions (see
    robot_description.state_mapping); a scene's object joints are not in it."""

    time: np.ndarray  # [B] simulated time [s]
    qpos: np.ndarray  # [B, nq_mj] MuJoCo convention, the robot's joints only
    qvel: np.ndarray  # [B, nv] MuJoCo convention (free-joint linear velocity in world frame)
    q: np.ndarray  # [B, nq_pin] Pinocchio convention (quaternion xyzw, wheels as cos/sin)
    v: np.ndarray  # [B, nv] Pinocchio convention (base velocities in the base frame)

    def rows(self, env_ids: np.ndarray) -> WorldState:
        """The state of the worlds `env_ids` alone [len(env_ids), ...]."""
        return WorldState(self.time[env_ids], self.qpos[env_ids], self.qvel[env_ids],
                          self.q[env_ids], self.v[env_ids])


@dataclass(frozen=True)
class Signals:
    """Physical quantities that rewards, costs, monitors and metrics need, per world [B, ...]."""

    base_pos_world: np.ndarray  # [B, 3] m
    base_rot_world: np.ndarray  # [B, 3, 3] base-to-world rotation
    base_yaw: np.ndarray  # [B] rad
    base_vel_yaw: np.ndarray  # [B, 3] m/s, base origin velocity in the yaw frame (x = forward)
    yaw_rate: np.ndarray  # [B] rad/s, world-z angular velocity of the base
    gripper_pos_world: np.ndarray  # [B, 3] m, grasp point
    gripper_pos_arm: np.ndarray  # [B, 3] m, grasp point in the arm frame (sim.layout)
    gripper_rot_world: np.ndarray  # [B, 3, 3]
    base_com_world: np.ndarray  # [B, 3] m, CoM of the base body alone
    arm_com_world: np.ndarray  # [B, 3] m, CoM of the arm (arm base to fingers)
    arm_contact_force: np.ndarray  # [B, n_arm_links, 3] N, net contact force per arm link
    applied_torque: np.ndarray  # [B, 6] Nm, leg and wheel torques applied in the last step
    arm_torque: np.ndarray  # [B, 6] Nm, arm PD torques at the end of the last step
    wheel_slip: np.ndarray  # [B, 2] m/s, left, right: rim speed - hub speed (sim.wheel_slip)
    # computes arm_clearance on first read: most steps of training and evaluation never read it
    clearance_of: Callable[[], np.ndarray] = field(repr=False, compare=False)

    @cached_property
    def arm_clearance(self) -> np.ndarray:
        """[B] m, smallest distance of the arm's collision spheres to the chassis box, negative
        inside (robot_description.collision_spheres: the WBC's own clearance model)."""
        return self.clearance_of()


class BatchedWorld(abc.ABC):
    """N independent robot worlds stepped together at the control rate.

    A world may hold a scene: the robot and objects on their own joints (a door on its hinge).
    Everything robot-side (`state`, `set_state`, `observe`, `signals`, the controllers) sees the
    robot alone; task code reads the objects through `object_joints`, `object_qpos`,
    `object_qvel` and `scene_sensor`, which a robot-only world answers with no objects.
    """

    n_envs: int
    control_dt: float  # [s]
    mapping: "StateMapping"  # MuJoCo <-> Pinocchio state conventions (robot_description)
    state_index: "StateIndex"  # where each joint sits in qpos / qvel (sim.observation)
    rng: np.random.Generator  # the reset noise's (SimConfig.seed); a resumed run restores it
    object_joints: tuple[str, ...] = ()  # the scene's joints that are not the robot's

    # ---- scene objects (task code; the robot side never reads them) --------------------------
    def object_qpos(self, name: str) -> np.ndarray:
        """[B] position [rad] or [m] of a hinge or slide object joint ([B, 4] ball, [B, 7] free)."""
        raise KeyError(f"no object joint {name!r}: this world holds the robot only")

    def object_qvel(self, name: str) -> np.ndarray:
        """[B] velocity [rad/s] or [m/s] of a hinge or slide object joint ([B, 3] ball,
        [B, 6] free)."""
        raise KeyError(f"no object joint {name!r}: this world holds the robot only")

    def scene_sensor(self, name: str) -> np.ndarray:
        """[B, dim] the named sensor of the scene (e.g. a handle's framepos) after the last
        step."""
        raise KeyError(f"no sensor {name!r}: this world holds the robot only")

    @property
    @abc.abstractmethod
    def total_mass(self) -> float:
        """Nominal robot mass [kg] (before payloads or mass randomisation)."""

    @abc.abstractmethod
    def nominal_commands(self) -> np.ndarray:
        """[8] commands of the ready pose: zero velocity, its grasp point and orientation."""

    @abc.abstractmethod
    def reset(self, env_ids: np.ndarray | None = None) -> np.ndarray:
        """Reset the given worlds (all if None) with seeded randomisation; returns observations."""

    @abc.abstractmethod
    def step(self, action: np.ndarray) -> np.ndarray:
        """Apply a [B, 12] action (sim.layout) for one control period; returns observations."""

    @abc.abstractmethod
    def observe(self) -> np.ndarray:
        """The [B, OBS_DIM] observation (sim.layout) of the current state and commands."""

    @abc.abstractmethod
    def state(self) -> WorldState:
        """Full state of every world."""

    @abc.abstractmethod
    def set_state(self, qpos: np.ndarray, qvel: np.ndarray, env_ids: np.ndarray | None = None) -> None:
        """Overwrite the MuJoCo-convention state of the given worlds."""

    @abc.abstractmethod
    def signals(self) -> Signals:
        """Physical signals of the current state."""

    @abc.abstractmethod
    def set_commands(self, commands: np.ndarray, env_ids: np.ndarray | None = None) -> None:
        """Set [B, 8] commands: vx [m/s], wz [rad/s], gripper target pos (arm frame, m), rotvec."""

    @abc.abstractmethod
    def set_gripper(self, opening: np.ndarray) -> None:
        """Gripper opening per world in [0, 1] (0 closed, 1 fully open)."""

    # ---- disturbances and domain randomisation ------------------------------------------------
    @abc.abstractmethod
    def set_friction(self, mu: np.ndarray, env_ids: np.ndarray | None = None) -> None:
        """Sliding friction coefficient of the ground under the given worlds."""

    @abc.abstractmethod
    def set_payload(self, mass: np.ndarray, env_ids: np.ndarray | None = None) -> None:
        """Extra mass [kg] held at the grasp point of the given worlds (0 removes it)."""

    @abc.abstractmethod
    def set_mass_scale(self, scale: np.ndarray, env_ids: np.ndarray | None = None) -> None:
        """Scale of the base body's mass and inertia of the given worlds (1 is nominal)."""

    @abc.abstractmethod
    def set_motor_strength(self, scale: np.ndarray, env_ids: np.ndarray | None = None) -> None:
        """[B, 6] or [B] scale of the delivered wheel-leg torque (1 is nominal)."""

    @abc.abstractmethod
    def push(self, delta_v_world: np.ndarray, env_ids: np.ndarray | None = None) -> None:
        """Add [n, 3] linear velocity [m/s] (world frame) to the base: an impulsive push."""

    @abc.abstractmethod
    def state_dict(self) -> dict[str, np.ndarray]:
        """A snapshot of every world (physics, controls, commands, variations) as arrays."""

    @abc.abstractmethod
    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        """Restore a `state_dict` snapshot taken from a world of the same batch size."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release threads or devices."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
