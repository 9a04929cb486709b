"""The loco-manipulation RL environment on the batched sim, as a Gymnasium `VectorEnv`.

Per step it returns the Table I reward (learning.rewards.RewardSet), and, separately in
`info["costs"]` [N, 3], the three constraint costs (COST_NAMES). Episodes end on a fall
(termination, sim.falls) or at the time limit (truncation: bootstrap from `info["final_obs"]`).
Finished worlds reset in the same step by default (see Autoreset below).

Commands follow the paper: vx ~ U[-2, 2] m/s, wz ~ U[-0.5, 0.5] rad/s, drawn at reset (so
resampled on termination); the gripper target is the reset gripper position plus a curriculum
offset (learning.curriculum), kept inside the reachable test box. With `task_streams` a share of
the episodes replays the task operators' command streams instead (sim.rollout.TaskStreams:
speeds, gripper target and orientation, gripper opening, step by step).

Domain randomisation (`EnvConfig.randomization`, sim.randomization; preset `none` by default):
each episode draws friction, payload, mass and motor strength, is pushed at random times, and the
policy sees its observation through the episode's sensor noise and latency. Rewards, costs and
falls are computed on the true state. `randomization_curriculum` can raise the randomisation
level as the policy copes (the trainer feeds it).

The policy acts in normalised units: `ActionScaling` (learning.action_scaling) maps its output to
the 12-d physical action (torques [Nm], arm targets [rad], by default relative to the arm angles
of the observation the policy acted on); datasets store physical actions. The action space is the box
where an action still has an effect, `ActionScaling.bounds()`: torques up to the motor limit
(35 Nm / torque_scale = 3.5 units by default; the env clips beyond it) and arm targets over the
joint ranges (MuJoCo clamps position targets to them). Actions outside the box are accepted and
clipped so; the box is what wrappers and samplers (`action_space.sample()`) use.

Autoreset: `EnvConfig.autoreset_mode` "same_step" (the default, the trainer's: the last
observation of a finished episode comes in `info["final_obs"]`) or "next_step" (Gymnasium's
default, which wrappers such as `NormalizeObservation` require: the step after an episode's end
returns the new episode's first observation with reward 0, and its action is not applied to that
world).

Gymnasium conventions: `reset(seed=s)` reseeds every generator the env draws from (its own, used
for commands, targets, noise and randomisation, and the world's reset generator), so the same
seed gives the same initial states and the same episode under the same actions, whatever seed
the env was built with; without a seed the generators run on. The env is registered as
`WheelLeggedLocoManip-v0` (after `import wlm.learning.env`, or with the id
"wlm.learning.env:WheelLeggedLocoManip-v0"): `gymnasium.make_vec(ID, num_envs=N, **EnvConfig fields)`
builds this batched env, autoresetting "next_step" unless told otherwise (so Gymnasium's vector
wrappers take it as it comes); `gymnasium.make(ID, **EnvConfig fields)` builds one world as a
plain `gymnasium.Env` (learning.single_env), which is what Minari datasets recover. Being
batched itself, the vector env has only the "vector_entry_point" vectorisation mode (sync/async
would step one-world envs one by one).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv

from wlm.robot_description import DEFAULT_SPEC
from wlm.sim import SimConfig, make_world
from wlm.sim.falls import FallCriteria
from wlm.sim.layout import (ACTION_DIM, OBS_DIM, PAPER_VX_RANGE, PAPER_WZ_RANGE,
                            TORQUE_JOINTS, TORQUE_SLICE)
from wlm.sim.protocol import ProtocolConfig
from wlm.sim.randomization import DomainRandomizer, RandomizationConfig
from wlm.sim.rollout import (CommandSchedule, OrientationDraws, TaskStreams, orientation_generator,
                             sample_velocity_commands, stream_player)

from .action_scaling import ActionScaling
from .config import FromDict, require_fraction, require_interval, require_positive
from .hand_error_integral import HandErrorIntegral, HandErrorIntegralConfig
from .curriculum import (CurriculumConfig, KernelSharpeningConfig, LevelCurriculumConfig,
                         RewardCurriculum)
from .rewards import COST_NAMES, RewardConfig
from .reward_tracker import RewardTracker


AUTORESET_MODES = {"same_step": AutoresetMode.SAME_STEP, "next_step": AutoresetMode.NEXT_STEP}


@dataclass(frozen=True)
class EnvConfig(FromDict):
    n_envs: int = 64
    seed: int = 0
    n_threads: int | None = None
    episode_length_s: float = 10.0
    vx_range: tuple[float, float] = PAPER_VX_RANGE  # [m/s]
    wz_range: tuple[float, float] = PAPER_WZ_RANGE  # [rad/s]
    still_fraction: float = 0.0  # episodes standing still (sim.rollout.sample_velocity_commands)
    turn_fraction: float = 0.0  # episodes turning on the spot
    # gripper targets are clipped to the test box scaled by this about its centre, its far face
    # moved out to arm-frame x = target_box_far_x [m] (None: as scaled)
    target_box_scale: float = 1.0
    target_box_far_x: float | None = None
    # gripper orientation commands drawn per episode (None: the ready pose's, as in the test)
    gripper_orientations: OrientationDraws | None = None
    # a share of the episodes replays the task operators' command streams (None: none)
    task_streams: TaskStreams | None = None
    # the policy sees its hand target shifted by the integral of its hand error, as the
    # deployed `policy` controller does (learning.hand_error_integral; None: the target as is)
    hand_integral: HandErrorIntegralConfig | None = None
    rewards: RewardConfig = field(default_factory=RewardConfig)
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    action: ActionScaling = field(default_factory=ActionScaling)
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    randomization_curriculum: LevelCurriculumConfig = field(default_factory=LevelCurriculumConfig)
    # the hand's tracking kernels narrowed on success (the trainer applies it; off by default)
    kernel_sharpening: KernelSharpeningConfig = field(default_factory=KernelSharpeningConfig)
    falls: FallCriteria = field(default_factory=FallCriteria)
    # "same_step" (the trainer's: a finished world resets in the step that ends it, its last
    # observation in info["final_obs"]) or "next_step" (Gymnasium's default, which wrappers such
    # as NormalizeObservation require: the step after the end resets it, action ignored)
    autoreset_mode: str = "same_step"

    def __post_init__(self) -> None:
        if self.autoreset_mode not in AUTORESET_MODES:
            raise ValueError(f"EnvConfig.autoreset_mode must be one of {tuple(AUTORESET_MODES)}, "
                             f"got {self.autoreset_mode!r}")
        require_positive(self, "n_envs", "n_threads", "episode_length_s", "target_box_scale")
        require_fraction(self, "still_fraction", "turn_fraction")
        require_interval(self, "vx_range", "wz_range")
        if self.still_fraction + self.turn_fraction > 1.0:
            raise ValueError("EnvConfig.still_fraction + turn_fraction must be <= 1, got "
                             f"{self.still_fraction} + {self.turn_fraction}")


class CurriculumTargets:
    """First gripper targets of the training episodes (sim.rollout.CommandSchedule's targets):
    the grasp point after the reset plus the reward curriculum's offset, clipped to the target
    box (arm frame) [m]. They hold for the episode."""

    def __init__(self, world, curriculum: RewardCurriculum, rng: np.random.Generator, box):
        self.world, self.curriculum, self.rng = world, curriculum, rng
        self.lo, self.hi = box.box_bounds()

    def first(self, ids: np.ndarray) -> np.ndarray:
        grip = self.world.signals().gripper_pos_arm[ids]
        return np.clip(grip + self.curriculum.sample(self.rng, len(ids)), self.lo, self.hi)


class LocoManipEnv(VectorEnv):
    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, config: EnvConfig | None = None, world=None):
        self.cfg = cfg = config or EnvConfig()
        self.metadata = {"autoreset_mode": AUTORESET_MODES[cfg.autoreset_mode]}
        self._next_step = cfg.autoreset_mode == "next_step"
        self._pending = np.zeros(cfg.n_envs if world is None else world.n_envs, dtype=bool)
        self.world = world or make_world(SimConfig(n_envs=cfg.n_envs, n_threads=cfg.n_threads,
                                                   seed=cfg.seed))
        self.num_envs = self.world.n_envs
        self.dt = self.world.control_dt
        self.max_episode_steps = int(round(cfg.episode_length_s / self.dt))
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
        low, high = cfg.action.bounds()
        self.single_action_space = gym.spaces.Box(low.astype(np.float32), high.astype(np.float32),
                                                  (ACTION_DIM,), np.float32)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self.task = RewardTracker(self.num_envs, self.dt, cfg.rewards)
        self.rewards = self.task.rewards
        self.curriculum = RewardCurriculum(cfg.curriculum)
        self.cost_names = COST_NAMES
        self._rng = np.random.default_rng(cfg.seed + 1)
        box = ProtocolConfig().with_box_scaled(cfg.target_box_scale).with_box_far_x(
            cfg.target_box_far_x)
        self._orientations = orientation_generator(cfg.gripper_orientations, self.world,
                                                   self._rng)
        self._streams = stream_player(cfg.task_streams, self.world, self._rng,
                                      self.max_episode_steps)
        self.schedule = CommandSchedule(
            CurriculumTargets(self.world, self.curriculum, self._rng, box), retarget_steps=None,
            velocities=lambda ids: sample_velocity_commands(
                self._rng, len(ids), cfg.vx_range, cfg.wz_range, cfg.still_fraction,
                cfg.turn_fraction),
            orientations=self._orientations, streams=self._streams)
        self.commands = np.tile(self.world.nominal_commands(), (self.num_envs, 1))  # [B, 8]
        self._scale = cfg.action
        self._torque_limit = np.array(DEFAULT_SPEC.efforts(TORQUE_JOINTS))
        self.randomizer = DomainRandomizer(self.world, cfg.randomization, self._rng)
        self.episode_step = np.zeros(self.num_envs, dtype=int)
        self._hand_integral = (HandErrorIntegral(cfg.hand_integral)
                               if cfg.hand_integral is not None else None)
        # the observation the policy acts on next (arm targets may be relative to its arm angles)
        self._seen = self.world.observe().astype(np.float32)

    # ---- Gymnasium API ---------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            # in place: the command schedule and the randomiser hold this generator
            self._rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state
            # the world's reset noise from a child stream of the same seed, set in place (the
            # world and the trainer's checkpoints hold that generator object)
            child = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
            self.world.rng.bit_generator.state = child.bit_generator.state
        self._reset_envs(np.arange(self.num_envs))
        self._pending[:] = False
        return self._observe(), {}

    def step(self, actions):
        actions = np.asarray(actions, dtype=np.float64)
        physical = self._scale.to_physical(actions, self._seen)
        physical[:, TORQUE_SLICE] = np.clip(physical[:, TORQUE_SLICE], -self._torque_limit,
                                            self._torque_limit)
        self.randomizer.before_step(self.episode_step)
        if self._orientations is not None or self._streams is not None:
            # the hand turns towards its drawn orientation, the streams play on; targets hold
            self.schedule.advance(self.commands, self.episode_step)
            self.world.set_commands(self.commands)
            self.schedule.apply_gripper(self.world)
        self.world.step(physical)
        self.episode_step += 1
        obs_raw = self.world.observe()
        reward, terms, costs = self.task.step(self.world, obs_raw)
        terminated = self.cfg.falls.fallen(self.world.signals())
        truncated = (self.episode_step >= self.max_episode_steps) & ~terminated
        info = {"costs": costs.astype(np.float32),
                **{f"reward/{k}": v for k, v in terms.items()},
                "curriculum_level": self.curriculum.level}
        if self.randomizer.enabled:
            info["log"] = self.randomizer.log_dict()
        if self._next_step:
            return self._next_step_autoreset(reward, terminated, truncated, info)
        done = terminated | truncated
        if done.any():
            # the critic bootstraps from it: sensor noise, no latency (the buffer steps once);
            # the rows of running worlds are left at zero
            ended = np.flatnonzero(done)
            final = np.zeros(obs_raw.shape, dtype=np.float32)
            final[ended] = self.randomizer.noisy(obs_raw, ended)
            info["final_obs"] = final
            info["_final_obs"] = done
            self._reset_envs(ended)
        return self._observe(), reward.astype(np.float32), terminated, truncated, info

    def _next_step_autoreset(self, reward, terminated, truncated, info):
        """Worlds that ended last step start their new episode now: the step just flown is
        discarded for them (the batch steps together) and they report the reset observation,
        reward 0, cost 0 and no end; the worlds that end now report their last observation."""
        pending = self._pending
        if pending.any():
            self._reset_envs(np.flatnonzero(pending))
            reward = np.where(pending, 0.0, reward)
            info["costs"][pending] = 0.0
            for key in [k for k in info if k.startswith("reward/")]:
                info[key] = np.where(pending, 0.0, info[key])
            terminated, truncated = terminated & ~pending, truncated & ~pending
        self._pending = terminated | truncated
        return self._observe(), reward.astype(np.float32), terminated, truncated, info

    def close(self, **kwargs):
        self.world.close()

    @property
    def rng(self) -> np.random.Generator:
        """The generator of commands, targets, noise and randomisation."""
        return self._rng

    def state_dict(self) -> dict:
        """A snapshot of the episodes in flight (world, counters, reward memory, randomisation);
        with the generators' states (checkpointed apart) the env continues exactly from it."""
        return {"world": self.world.state_dict(), "episode_step": self.episode_step.copy(),
                "task": self.task.state_dict(), "randomizer": self.randomizer.state_dict(),
                "seen_obs": self._seen.copy(), "pending_reset": self._pending.copy(),
                "commands": self.commands.copy(),
                **({} if self._orientations is None
                   else {"orientation_goals": self._orientations.goals.copy()}),
                **({} if self._streams is None
                   else {"task_streams": self._streams.state_dict()}),
                **({} if self._hand_integral is None
                   else {"hand_integral": self._hand_integral.state_dict()})}

    def load_state_dict(self, state: dict) -> None:
        self.world.load_state_dict(state["world"])
        self.episode_step[:] = state["episode_step"]
        self.task.load_state_dict(state["task"])
        self.randomizer.load_state_dict(state["randomizer"])
        if "seen_obs" in state:
            self._seen = np.array(state["seen_obs"], dtype=np.float32)
        if "pending_reset" in state:
            self._pending = np.array(state["pending_reset"], dtype=bool)
        if "commands" in state:
            self.commands[:] = state["commands"]
        if self._orientations is not None and "orientation_goals" in state:
            self._orientations.goals[:] = state["orientation_goals"]
        if self._streams is not None and "task_streams" in state:
            self._streams.load_state_dict(state["task_streams"])
        if self._hand_integral is not None and "hand_integral" in state:
            self._hand_integral.load_state_dict(state["hand_integral"])

    # ---- internals -------------------------------------------------------------------------
    def _reset_envs(self, ids: np.ndarray) -> None:
        if not len(ids):
            return
        self.world.reset(ids)
        self.schedule.start(self.commands, ids)
        self.world.set_commands(self.commands[ids], ids)
        self.schedule.apply_gripper(self.world)
        self.task.reset(self.world, ids)
        self.episode_step[ids] = 0
        self.randomizer.reset(ids)
        if self._hand_integral is not None:
            self._hand_integral.reset(ids)

    def _observe(self) -> np.ndarray:
        """What the policy sees: the world's observation through the episode's sensor noise and
        latency (sim.randomization), its hand target shifted by the hand-error integral if on."""
        seen = self.randomizer.perceive(self.world.observe())[0]
        if self._hand_integral is not None:
            # the fingers straight from the physics state: world.state() would convert all of it
            fingers = self.world.qpos[:, self.world.state_index.finger_q]
            seen = self._hand_integral.shape(seen, fingers)
        self._seen = seen.astype(np.float32)
        return self._seen


ENV_ID = "WheelLeggedLocoManip-v0"


def config_from_fields(config: EnvConfig | None = None, **fields) -> EnvConfig:
    """`config` (default EnvConfig()) with the EnvConfig fields given by name, checked and coerced
    as in a config file (an unknown name is a ConfigError that names it)."""
    cfg = config or EnvConfig()
    if fields:
        parsed = EnvConfig.from_dict(fields)
        cfg = replace(cfg, **{k: getattr(parsed, k) for k in fields})
    return cfg


def make_vec_env(num_envs: int = 64, config: EnvConfig | None = None, **fields) -> LocoManipEnv:
    """The vector entry point of `ENV_ID`: `config_from_fields(config, **fields)` with n_envs =
    num_envs. Without a config or an `autoreset_mode` field it autoresets "next_step",
    Gymnasium's default, so that its vector wrappers (NormalizeObservation and the other
    stateful ones accept no other) take the env as it comes; the trainer builds LocoManipEnv
    itself with "same_step"."""
    if config is None:
        fields.setdefault("autoreset_mode", "next_step")
    return LocoManipEnv(replace(config_from_fields(config, **fields), n_envs=num_envs))


if ENV_ID not in gym.registry:
    # one world (learning.single_env) for gymnasium.make, a batch for gymnasium.make_vec
    gym.register(ENV_ID, entry_point="wlm.learning.single_env:LocoManipSingleEnv",
                 vector_entry_point=f"{__name__}:make_vec_env")
