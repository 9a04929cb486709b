"""The loco-manipulation RL environment on the batched sim, as a Gymnasium `VectorEnv`.

Per step it returns the Table I reward (learning.rewards.RewardSet), and, separately in
`info["costs"]` [N, 3], the three constraint costs (COST_NAMES). Episodes end on a fall
(termination, sim.falls) or at the time limit (truncation: bootstrap from `info["final_obs"]`).
Finished worlds reset in the same step (Gymnasium's same-step autoreset).

Commands follow the paper: vx ~ U[-2, 2] m/s, wz ~ U[-0.5, 0.5] rad/s, drawn at reset (so
resampled on termination); the gripper target is the reset gripper position plus a curriculum
offset (learning.curriculum), kept inside the reachable test box.

The policy acts in normalised units: `ActionScaling` maps its output to the 12-d physical action
(torques [Nm], arm targets [rad]); datasets store physical actions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv

from robot_description import DEFAULT_SPEC
from sim import SimConfig, make_world
from sim.falls import FallCriteria
from sim.layout import ACTION_DIM, ARM_SLICE, OBS_DIM, OBS_SLICES, TORQUE_JOINTS, TORQUE_SLICE
from sim.protocol import ProtocolConfig

from .config import from_dict
from .curriculum import CurriculumConfig, RewardCurriculum
from .rewards import COST_NAMES, RewardConfig
from .task_rewards import RewardTracker


@dataclass(frozen=True)
class ActionScaling:
    """physical = offset + scale * normalised, per action entry (sim.layout order)."""

    torque_scale: float = 10.0  # [Nm] per unit
    arm_scale: float = 1.0  # [rad] per unit, around the ready pose

    def offset(self) -> np.ndarray:
        off = np.zeros(ACTION_DIM)
        off[ARM_SLICE] = [DEFAULT_SPEC.nominal[n] for n in DEFAULT_SPEC.arm_joints]
        return off

    def scale(self) -> np.ndarray:
        sc = np.empty(ACTION_DIM)
        sc[TORQUE_SLICE], sc[ARM_SLICE] = self.torque_scale, self.arm_scale
        return sc

    def to_physical(self, normalised: np.ndarray) -> np.ndarray:
        return self.offset() + self.scale() * normalised

    def to_normalised(self, physical: np.ndarray) -> np.ndarray:
        return (physical - self.offset()) / self.scale()


@dataclass(frozen=True)
class NoiseConfig:
    """Gaussian observation noise std per field (sim.layout units); off unless enabled."""

    enabled: bool = False
    base_lin_vel_body: float = 0.05
    base_ang_vel_body: float = 0.05
    projected_gravity_body: float = 0.02
    leg_q: float = 0.01
    leg_qd: float = 0.2
    wheel_qd: float = 0.2
    arm_q: float = 0.01
    arm_qd: float = 0.1


@dataclass(frozen=True)
class DomainRandomizationConfig:
    """Per-episode physics variation (drawn at each reset); off unless enabled."""

    enabled: bool = False
    friction: tuple[float, float] = (0.5, 1.2)  # ground sliding friction
    base_mass_scale: tuple[float, float] = (0.9, 1.1)
    payload: tuple[float, float] = (0.0, 0.5)  # [kg] at the grasp point
    motor_strength: tuple[float, float] = (0.9, 1.1)
    push_interval_s: float = 5.0  # mean time between pushes [s]; 0 disables
    push_velocity: float = 0.3  # [m/s] max horizontal velocity change of a push


@dataclass(frozen=True)
class EnvConfig:
    n_envs: int = 64
    seed: int = 0
    n_threads: int | None = None
    episode_length_s: float = 10.0
    vx_range: tuple[float, float] = (-2.0, 2.0)  # [m/s]
    wz_range: tuple[float, float] = (-0.5, 0.5)  # [rad/s]
    rewards: RewardConfig = field(default_factory=RewardConfig)
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    action: ActionScaling = field(default_factory=ActionScaling)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    domain: DomainRandomizationConfig = field(default_factory=DomainRandomizationConfig)
    falls: FallCriteria = field(default_factory=FallCriteria)

    @classmethod
    def from_dict(cls, data) -> "EnvConfig":
        return from_dict(cls, data)


class LocoManipEnv(VectorEnv):
    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, config: EnvConfig | None = None, world=None):
        self.cfg = cfg = config or EnvConfig()
        self.world = world or make_world(SimConfig(n_envs=cfg.n_envs, n_threads=cfg.n_threads,
                                                   seed=cfg.seed))
        self.num_envs = self.world.n_envs
        self.dt = self.world.control_dt
        self.max_episode_steps = int(round(cfg.episode_length_s / self.dt))
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
        self.single_action_space = gym.spaces.Box(-np.inf, np.inf, (ACTION_DIM,), np.float32)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self.task = RewardTracker(self.num_envs, self.dt, cfg.rewards)
        self.rewards = self.task.rewards
        self.curriculum = RewardCurriculum(cfg.curriculum)
        self.cost_names = COST_NAMES
        self._rng = np.random.default_rng(cfg.seed + 1)
        box = ProtocolConfig()
        self._box_lo = np.array(box.box_center) - 0.5 * np.array(box.box_size)
        self._box_hi = np.array(box.box_center) + 0.5 * np.array(box.box_size)
        self._nominal_cmd = self.world.nominal_commands()
        self._scale = cfg.action
        self._torque_limit = np.array(DEFAULT_SPEC.efforts(TORQUE_JOINTS))
        n = self.num_envs
        self.episode_step = np.zeros(n, dtype=int)
        self._next_push = np.full(n, np.inf)

    # ---- Gymnasium API ---------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._reset_envs(np.arange(self.num_envs))
        return self._observe(), {}

    def step(self, actions):
        actions = np.asarray(actions, dtype=np.float64)
        physical = self._scale.to_physical(actions)
        physical[:, TORQUE_SLICE] = np.clip(physical[:, TORQUE_SLICE], -self._torque_limit,
                                            self._torque_limit)
        self._apply_pushes()
        self.world.step(physical)
        self.episode_step += 1
        obs_raw = self.world.observe()
        reward, terms, costs = self.task.step(self.world, obs_raw)
        terminated = self.cfg.falls.fallen(self.world.signals())
        truncated = (self.episode_step >= self.max_episode_steps) & ~terminated
        info = {"costs": costs.astype(np.float32),
                **{f"reward/{k}": v for k, v in terms.items()},
                "curriculum_level": self.curriculum.level}
        done = terminated | truncated
        if done.any():
            info["final_obs"] = self._noisy(obs_raw).astype(np.float32)
            info["_final_obs"] = done
            self._reset_envs(np.flatnonzero(done))
        return self._observe(), reward.astype(np.float32), terminated, truncated, info

    def close(self, **kwargs):
        self.world.close()

    @property
    def rng(self) -> np.random.Generator:
        """The generator of commands, targets, noise and randomisation."""
        return self._rng

    # ---- internals -------------------------------------------------------------------------
    def _reset_envs(self, ids: np.ndarray) -> None:
        if not len(ids):
            return
        self.world.reset(ids)
        n = len(ids)
        cmd = np.tile(self._nominal_cmd, (n, 1))
        cmd[:, 0] = self._rng.uniform(*self.cfg.vx_range, n)
        cmd[:, 1] = self._rng.uniform(*self.cfg.wz_range, n)
        grip = self.world.signals().gripper_pos_arm[ids]
        cmd[:, 2:5] = np.clip(grip + self.curriculum.sample(self._rng, n), self._box_lo, self._box_hi)
        self.world.set_commands(cmd, ids)
        self.task.reset(self.world, ids)
        self.episode_step[ids] = 0
        d = self.cfg.domain
        if d.enabled:
            r = self._rng
            self.world.set_friction(r.uniform(*d.friction, n), ids)
            self.world.set_mass_scale(r.uniform(*d.base_mass_scale, n), ids)
            self.world.set_payload(r.uniform(*d.payload, n), ids)
            self.world.set_motor_strength(r.uniform(*d.motor_strength, (n, len(TORQUE_JOINTS))), ids)
            if d.push_interval_s > 0:
                self._next_push[ids] = r.exponential(d.push_interval_s / self.dt, n)

    def _apply_pushes(self) -> None:
        d = self.cfg.domain
        if not d.enabled or d.push_interval_s <= 0:
            return
        due = np.flatnonzero(self.episode_step >= self._next_push)
        if due.size:
            angle = self._rng.uniform(-np.pi, np.pi, due.size)
            speed = self._rng.uniform(0, d.push_velocity, due.size)
            self.world.push(np.stack([speed * np.cos(angle), speed * np.sin(angle),
                                      np.zeros(due.size)], -1), due)
            self._next_push[due] = self.episode_step[due] + self._rng.exponential(
                d.push_interval_s / self.dt, due.size)

    def _noisy(self, obs: np.ndarray) -> np.ndarray:
        nz = self.cfg.noise
        if not nz.enabled:
            return obs
        obs = obs.copy()
        for name in ("base_lin_vel_body", "base_ang_vel_body", "projected_gravity_body", "leg_q",
                     "leg_qd", "wheel_qd", "arm_q", "arm_qd"):
            s = OBS_SLICES[name]
            obs[:, s] += getattr(nz, name) * self._rng.standard_normal((obs.shape[0], s.stop - s.start))
        return obs

    def _observe(self) -> np.ndarray:
        return self._noisy(self.world.observe()).astype(np.float32)
