"""Behaviour cloning of the actor on expert data, and DAgger on the batched sim.

Units. Datasets (`learning.dataset`) store *physical* actions (6 wheel-leg torques [Nm], 6 arm
joint position targets [rad]); the actor outputs *normalised* actions, physical =
`ActionScaling.to_physical(normalised, obs)` (10 Nm per unit; the arm 1 rad per unit from the
observed arm angles, learning.action_scaling). Cloning
regresses the actor's mean on the normalised expert action; held-out errors are reported back in
physical units (Nm for the torques, rad for the arm targets).

Normalisation. The actor-critic's observation normaliser is fitted once, from the training split
of the first dataset, and then frozen (it is saved with the model, so the finetune and the
deployed policy see exactly the statistics the actor was cloned under).

Split. Held-out data is a set of whole demos (episodes), never single steps: consecutive steps
are nearly identical, so a per-step split would measure memorisation.

Loss. "mse": mean over action entries of w_j (mu_j - a_j)^2 in normalised units, where w_j is
1 ("uniform") or 1 / Var(a_j) over the training set ("inverse_variance": every action entry
counts as much as any other, so the small wheel torques that carry the balance are not drowned by
the larger hip torques). "nll": Gaussian negative log-likelihood with the actor's state-
independent std, which then learns the residual spread.

DAgger (Ross et al. 2011). Round i rolls out the mixture policy -- per world and step, the expert's
action with probability beta_i = beta0 * beta_decay^i, else the current actor's mean -- on a
batched world, labels every visited state with the expert's action (the expert is stepped on every
state, so its internal integrators follow the trajectory actually flown), aggregates the labelled
states with everything seen so far and retrains. The expert is any `sim.protocol.Controller`
(this package never imports `wbc`; the CLI passes the whole-body controller in).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from wlm.sim.falls import FallCriteria
from wlm.sim.layout import ACTION_NAMES, ARM_SLICE, OBS_DIM, PAPER_WZ_RANGE, TORQUE_SLICE
from wlm.sim.protocol import ProtocolConfig
from wlm.sim.rollout import (CommandSchedule, OrientationDraws, Rollout, TaskStreams,
                             orientation_generator, sample_velocity_commands, stream_player)
from wlm.sim.randomization import DomainRandomizer, RandomizationConfig

from .config import (FromDict, require_fraction, require_interval, require_non_negative,
                     require_positive)
from .action_scaling import ActionScaling
from .networks import ActorCritic

LOSSES = ("mse", "nll")
WEIGHTINGS = ("uniform", "inverse_variance")


@dataclass(frozen=True)
class BCConfig(FromDict):
    """Cloning hyper-parameters.

    epochs: passes over the training split (per DAgger round: `DaggerConfig.epochs`).
    holdout_fraction: share of demos (whole episodes) held out for validation.
    final_std: the actor's std after cloning, in normalised action units (x 10 Nm for torques,
        rad for arm targets), i.e. the exploration noise the RL finetune starts from (MSE does
        not train the std; NLL does and this is then only its initial value).
    """

    epochs: int = 30
    batch_size: int = 512
    learning_rate: float = 1e-3
    min_learning_rate: float = 1e-4  # cosine decay to this over the run
    weight_decay: float = 0.0
    max_grad_norm: float = 1.0
    holdout_fraction: float = 0.1
    loss: str = "mse"
    weighting: str = "inverse_variance"
    final_std: float = 0.05
    seed: int = 0

    def __post_init__(self) -> None:
        if self.loss not in LOSSES:
            raise ValueError(f"BCConfig.loss must be one of {LOSSES}, got {self.loss!r}")
        if self.weighting not in WEIGHTINGS:
            raise ValueError(f"BCConfig.weighting must be one of {WEIGHTINGS}, got "
                             f"{self.weighting!r}")
        if not 0.0 <= self.holdout_fraction < 1.0:
            raise ValueError("BCConfig.holdout_fraction must lie in [0, 1)")
        require_positive(self, "epochs", "batch_size", "learning_rate", "min_learning_rate",
                         "max_grad_norm", "final_std")
        require_non_negative(self, "weight_decay")


@dataclass(frozen=True)
class RolloutConfig(FromDict):
    """Episodes flown for expert data and DAgger: commands and gripper targets.

    Commands per episode (sim.rollout.sample_velocity_commands): vx ~ U(vx_range) [m/s],
    wz ~ U(wz_range) [rad/s]; a share `zero_command_fraction` of episodes stands still, a share
    `turn_fraction` turns on the spot. Gripper targets follow the evaluation protocol (uniform
    in its test box, random walk, a fresh target every `retarget_period` s). Episodes last
    `episode_steps` control steps or end at a fall (sim.falls), and the world is reset.

    action_noise: std of Gaussian noise added to the *executed* action (normalised action units:
    x 10 Nm on the torques, rad on the arm targets; a float or 12 values), labels stay clean
    (DART-style). It makes the data cover recoveries from the exploration noise of the RL
    finetune.

    randomization: per-episode physics, pushes, sensor noise and latency (sim.randomization; a
    preset name in config files). The learner acts on, and the data stores, the observation as
    perceived (noise, latency).
    The expert labels from the world's true state, a privileged teacher (labels from the
    learner's own noisy, delayed view were measured worse: the WBC itself falls with a 40 ms
    latency).

    expert_follows_arm: after a step the learner drove, the expert restarts its arm IK from the
    measured arm (an expert with `follow_arm`, e.g. wbc.batched.BatchedWbc), so that its arm label
    is a step from the state the learner sees rather than from the expert's own previous target,
    which the learner's actions have left behind and the observation does not show.

    target_box_scale: gripper targets come from the test box scaled by this about its centre
    (sim.protocol.ProtocolConfig.with_box_scaled); above 1 the test box's faces and corners,
    rare in uniform draws, lie inside the data. target_box_far_x [m]: the box's far face moved
    out to this arm-frame x (sim.protocol.ProtocolConfig.with_box_far_x; None: as scaled).
    gripper_orientations: gripper orientation commands drawn with each fresh target
    (sim.rollout.OrientationDraws; None: the ready pose's orientation throughout, as in the
    paper's test).
    task_streams: a share of the episodes replays the task operators' command streams instead
    (sim.rollout.TaskStreams; None: none, every episode draws as above).
    """

    n_envs: int = 32
    steps: int = 250  # control steps per world per round
    episode_steps: int = 250
    vx_range: tuple[float, float] = (-1.0, 1.0)  # [m/s] inside the WBC's 1.2 m/s reference cap
    wz_range: tuple[float, float] = PAPER_WZ_RANGE  # [rad/s]
    zero_command_fraction: float = 0.1
    turn_fraction: float = 0.0
    action_noise: float | tuple[float, ...] = 0.0
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    expert_follows_arm: bool = False
    target_box_scale: float = 1.0
    target_box_far_x: float | None = None
    gripper_orientations: OrientationDraws | None = None
    task_streams: TaskStreams | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        require_positive(self, "n_envs", "steps", "episode_steps", "target_box_scale")
        require_fraction(self, "zero_command_fraction", "turn_fraction")
        require_non_negative(self, "action_noise")
        require_interval(self, "vx_range", "wz_range")


@dataclass(frozen=True)
class SceneDaggerConfig(FromDict):
    """DAgger's episodes in the task scenes: in each round from `from_round` (0-based) on, the
    learner (as deployed: its chassis guard and hand-error integral) runs `episodes_per_task`
    seeded episodes of each of `tasks` (registered task names) with the task's operator
    commanding, and the expert labels every step they visited. The plain worlds have no lever,
    knob or baton: these are the states where the part pushes back on the hand. Round i's
    episodes are those of `wlm task T --seed <seed + i>` (keep `seed` apart from the seeds the
    task figures are measured on). No tasks: off."""

    tasks: tuple[str, ...] = ()
    episodes_per_task: int = 10
    seed: int = 2000
    from_round: int = 0

    def __post_init__(self) -> None:
        require_positive(self, "episodes_per_task")
        require_non_negative(self, "seed", "from_round")
        if len(set(self.tasks)) != len(self.tasks):
            raise ValueError(f"dagger.scenes.tasks names a task twice: {list(self.tasks)}")

    @property
    def enabled(self) -> bool:
        return bool(self.tasks)

    def active(self, round_index: int) -> bool:
        return self.enabled and round_index >= self.from_round


# (model, action scaling, round index) -> (labelled transitions, figures of the round)
SceneRollouts = Callable[[ActorCritic, ActionScaling, int], tuple["Transitions", dict[str, float]]]


@dataclass(frozen=True)
class DaggerConfig(FromDict):
    """DAgger rounds: beta_i = beta0 * beta_decay**i is the chance the expert acts."""

    rounds: int = 0
    beta0: float = 0.5
    beta_decay: float = 0.5
    epochs: int = 10  # training epochs over the aggregate after each round
    rollout: RolloutConfig = field(default_factory=RolloutConfig)
    scenes: SceneDaggerConfig = field(default_factory=SceneDaggerConfig)

    def __post_init__(self) -> None:
        require_non_negative(self, "rounds", "epochs")
        require_fraction(self, "beta0", "beta_decay")

    def beta(self, i: int) -> float:
        return float(self.beta0 * self.beta_decay ** i)


@dataclass
class Transitions:
    """Labelled states: obs [N, OBS_DIM] (sim.layout units), actions [N, 12] physical, demo [N] ids."""

    obs: np.ndarray
    actions: np.ndarray
    demo: np.ndarray

    def __len__(self) -> int:
        return len(self.obs)

    @classmethod
    def from_tensors(cls, data: dict) -> Transitions:
        """From `learning.dataset.load_tensors` output (obs, actions, demo_index)."""
        missing = [k for k in ("obs", "actions", "demo_index") if k not in data]
        if missing:
            raise KeyError(f"expert data lacks {missing}")
        obs = np.asarray(data["obs"], dtype=np.float32)
        act = np.asarray(data["actions"], dtype=np.float32)
        if obs.ndim != 2 or obs.shape[1] != OBS_DIM or act.shape != (len(obs), len(ACTION_NAMES)):
            raise ValueError(f"expert data has obs {obs.shape} and actions {act.shape}; expected "
                             f"[N, {OBS_DIM}] and [N, {len(ACTION_NAMES)}]")
        return cls(obs, act, np.asarray(data["demo_index"], dtype=np.int64))

    def concat(self, other: Transitions) -> Transitions:
        offset = int(self.demo.max()) + 1 if len(self) else 0
        return Transitions(np.concatenate([self.obs, other.obs]),
                           np.concatenate([self.actions, other.actions]),
                           np.concatenate([self.demo, other.demo + offset]))

    def subset(self, mask: np.ndarray) -> Transitions:
        return Transitions(self.obs[mask], self.actions[mask], self.demo[mask])

    def finite(self) -> Transitions:
        ok = np.isfinite(self.obs).all(1) & np.isfinite(self.actions).all(1)
        return self.subset(ok)


def split_by_demo(demo: np.ndarray, holdout_fraction: float, seed: int = 0
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(train mask, held-out mask) [N] with whole demos held out (at least one if any)."""
    ids = np.unique(demo)
    n_hold = int(round(holdout_fraction * len(ids)))
    if holdout_fraction > 0 and len(ids) > 1:
        n_hold = min(max(n_hold, 1), len(ids) - 1)
    rng = np.random.default_rng(seed)
    held = rng.choice(ids, size=n_hold, replace=False) if n_hold else np.array([], int)
    hold_mask = np.isin(demo, held)
    return ~hold_mask, hold_mask


class BehaviorCloning:
    """Trains `model.actor` (and its std for NLL) on normalised expert actions.

    Checkpoint-compatible with `learning.checkpoint.save_checkpoint`: it has `.model` and a
    `state_dict()` with model, optimiser, iteration (epochs done) and learning rate.
    """

    def __init__(self, model: ActorCritic, config: BCConfig | None = None,
                 scaling: ActionScaling | None = None):
        self.cfg = config or BCConfig()
        self.model = model
        self.scaling = scaling or ActionScaling()
        self.optimizer = torch.optim.AdamW(model.actor_parameters(), lr=self.cfg.learning_rate,
                                           weight_decay=self.cfg.weight_decay)
        self.learning_rate = self.cfg.learning_rate
        self.iteration = 0  # epochs completed
        self.weights = torch.ones(model.action_dim)
        self._gen = torch.Generator().manual_seed(self.cfg.seed)
        self.history: list[dict[str, float]] = []

    # ---- data -----------------------------------------------------------------------------
    def normalised_actions(self, physical: np.ndarray, obs: np.ndarray) -> torch.Tensor:
        """Expert actions [N, 12] in the actor's units, relative to the observations [N, OBS_DIM]
        they were labelled on where the scaling's arm reference is the measured arm."""
        return torch.as_tensor(self.scaling.to_normalised(np.asarray(physical, np.float64),
                                                          np.asarray(obs, np.float64)),
                               dtype=torch.float32)

    def fit_normalizer(self, obs: np.ndarray, actions: np.ndarray) -> None:
        """Observation statistics (reset, then fitted on `obs`) and the loss weights."""
        norm = self.model.normalizer
        norm.mean.zero_()
        norm.var.fill_(1.0)
        norm.count.zero_()
        norm.update(torch.as_tensor(obs, dtype=torch.float32))
        if self.cfg.weighting == "inverse_variance":
            var = self.normalised_actions(actions, obs).var(0)
            self.weights = 1.0 / torch.clamp(var, min=1e-4)
            self.weights = self.weights / self.weights.mean()
        else:
            self.weights = torch.ones(self.model.action_dim)

    # ---- training -------------------------------------------------------------------------
    def loss(self, obs: torch.Tensor, target_n: torch.Tensor) -> torch.Tensor:
        mean = self.model.act_inference(obs)
        if self.cfg.loss == "mse":
            return ((mean - target_n).square() * self.weights).mean()
        std = self.model.actor.std
        nll = 0.5 * ((mean - target_n) / std).square() + torch.log(std) + 0.5 * math.log(2 * math.pi)
        return (nll * self.weights).mean()

    def _lr_at(self, epoch: int, total: int) -> float:
        c = self.cfg
        f = 0.5 * (1 + math.cos(math.pi * min(epoch / max(total, 1), 1.0)))
        return c.min_learning_rate + (c.learning_rate - c.min_learning_rate) * f

    def train(self, train: Transitions, epochs: int, held_out: Transitions | None = None,
              progress: bool = False, desc: str = "bc") -> list[dict[str, float]]:
        """`epochs` passes of minibatch SGD on `train`; held-out metrics after each epoch."""
        obs = torch.as_tensor(train.obs, dtype=torch.float32)
        tgt = self.normalised_actions(train.actions, train.obs)
        n, bs = len(obs), min(self.cfg.batch_size, len(obs))
        if n == 0:
            raise ValueError("no training transitions")
        out = []
        bar = tqdm(range(epochs), desc=desc, unit="epoch", disable=not progress)
        for e in bar:
            self.learning_rate = self._lr_at(e, epochs)
            for g in self.optimizer.param_groups:
                g["lr"] = self.learning_rate
            perm = torch.randperm(n, generator=self._gen)
            total, batches = 0.0, 0
            self.model.train()
            for i in range(0, n - bs + 1, bs):
                idx = perm[i:i + bs]
                loss = self.loss(obs[idx], tgt[idx])
                if not torch.isfinite(loss):
                    raise FloatingPointError(f"behaviour-cloning loss is {loss.item()} at epoch "
                                             f"{self.iteration}: check the data for NaN")
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(self.model.actor_parameters(), self.cfg.max_grad_norm)
                self.optimizer.step()
                self.model.actor.clamp_std_()
                total += loss.item()
                batches += 1
            self.iteration += 1
            entry = {"epoch": float(self.iteration), "train_loss": total / max(batches, 1),
                     "learning_rate": self.learning_rate}
            if held_out is not None and len(held_out):
                entry.update(self.evaluate(held_out))
            bar.set_postfix({k: f"{v:.4g}" for k, v in entry.items()
                             if k in ("train_loss", "heldout_loss", "heldout_torque_rmse_Nm")})
            out.append(entry)
        self.history += out
        return out

    @torch.no_grad()
    def evaluate(self, data: Transitions, prefix: str = "heldout") -> dict[str, float]:
        """Loss (normalised units) and action RMSE in physical units on `data`."""
        self.model.eval()
        obs = torch.as_tensor(data.obs, dtype=torch.float32)
        tgt = self.normalised_actions(data.actions, data.obs)
        loss = self.loss(obs, tgt).item()
        pred = self.scaling.to_physical(self.model.act_inference(obs).double().numpy(), data.obs)
        err = pred - data.actions
        rmse = np.sqrt(np.mean(err ** 2, axis=0))
        out = {f"{prefix}_loss": loss,
               f"{prefix}_torque_rmse_Nm": float(np.sqrt(np.mean(err[:, TORQUE_SLICE] ** 2))),
               f"{prefix}_arm_rmse_rad": float(np.sqrt(np.mean(err[:, ARM_SLICE] ** 2)))}
        for name, v in zip(ACTION_NAMES, rmse):
            out[f"{prefix}_rmse/{name}"] = float(v)
        return out

    def set_std(self, std: float) -> None:
        """Set the actor's (state-independent) std, in normalised action units."""
        with torch.no_grad():
            self.model.actor.log_std.fill_(math.log(std))
        self.model.actor.clamp_std_()

    def state_dict(self) -> dict[str, Any]:
        return {"model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(),
                "iteration": self.iteration, "learning_rate": self.learning_rate}


# ---- rollouts on the batched sim (expert data and DAgger) ---------------------------------------
def policy_action_fn(model: ActorCritic, scaling: ActionScaling
                     ) -> Callable[[np.ndarray], np.ndarray]:
    """obs [B, OBS_DIM] -> the actor's deterministic physical action [B, 12]."""

    @torch.no_grad()
    def act(obs: np.ndarray) -> np.ndarray:
        mean = model.act_inference(torch.as_tensor(obs, dtype=torch.float32))
        return scaling.to_physical(mean.double().numpy(), obs)

    return act


@dataclass
class RolloutStats:
    steps: int = 0  # world-steps flown
    policy_steps: int = 0  # of which the learner acted
    episodes: int = 0  # episodes started
    falls: int = 0
    seconds: float = 0.0

    def as_dict(self, prefix: str = "rollout") -> dict[str, float]:
        return {f"{prefix}/steps": float(self.steps),
                f"{prefix}/policy_share": self.policy_steps / max(self.steps, 1),
                f"{prefix}/episodes": float(self.episodes), f"{prefix}/falls": float(self.falls),
                f"{prefix}/falls_per_episode": self.falls / max(self.episodes, 1),
                f"{prefix}/seconds": self.seconds}


def collect(world, expert, config: RolloutConfig, policy: Callable | None = None,
            beta: float = 1.0, round_index: int = 0, progress: bool = False,
            falls: FallCriteria | None = None, scaling: ActionScaling | None = None
            ) -> tuple[Transitions, RolloutStats]:
    """Fly `config.steps` control steps on every world of `world` with the beta-mixture of the
    expert (a sim.protocol.Controller) and `policy` (obs -> physical action; None: expert only),
    labelling every visited state with the expert's action.

    `world` must have `config.n_envs` worlds. Returns the labelled transitions (demo ids number
    the episodes of this call) and counters.
    """
    B = world.n_envs
    if B != config.n_envs:
        raise ValueError(f"rollout config asks for {config.n_envs} worlds; the world has {B}")
    if policy is None:
        beta = 1.0
    falls = falls or FallCriteria()
    noise = np.broadcast_to(np.asarray(config.action_noise, float), (len(ACTION_NAMES),))
    noise = noise * (scaling or ActionScaling()).scale()  # physical units
    rng = np.random.default_rng([config.seed, round_index])
    randomizer = DomainRandomizer(world, config.randomization, rng)
    box = ProtocolConfig().with_box_scaled(config.target_box_scale).with_box_far_x(
        config.target_box_far_x)
    schedule = CommandSchedule(
        box.targets(B, rng), box.retarget_steps(world.control_dt),
        velocities=lambda ids: sample_velocity_commands(
            rng, len(ids), config.vx_range, config.wz_range, config.zero_command_fraction,
            config.turn_fraction),
        orientations=orientation_generator(config.gripper_orientations, world, rng),
        streams=stream_player(config.task_streams, world, rng, config.episode_steps))
    stats = RolloutStats()

    def new_episodes(ids: np.ndarray) -> None:
        randomizer.reset(ids)
        expert.reset(ids, world.state())
        stats.episodes += len(ids)

    roll = Rollout(world, schedule, falls, config.episode_steps, on_new_episodes=new_episodes)
    t0 = time.perf_counter()
    roll.start()
    obs_out, act_out, demo_out = [], [], []
    for _ in tqdm(range(config.steps), desc=f"rollout beta={beta:.2f}", unit="step",
                  disable=not progress):
        commands, _ = roll.advance_commands()
        randomizer.before_step(roll.ep_step)
        obs = world.observe()
        seen = randomizer.perceive(obs)[0]
        label = expert.act(obs, world.state(), commands)
        action = label
        use_policy = np.zeros(B, dtype=bool)
        if policy is not None and beta < 1.0:
            use_policy = rng.random(B) >= beta
            if use_policy.any():
                action = label.copy()
                action[use_policy] = policy(seen)[use_policy]
                stats.policy_steps += int(use_policy.sum())
        if noise.any():
            action = action + noise * rng.standard_normal(action.shape)
        obs_out.append(seen.astype(np.float32))
        act_out.append(np.asarray(label, dtype=np.float32))
        demo_out.append(roll.episode.copy())
        step = roll.step(action)
        if config.expert_follows_arm and use_policy.any():
            # worlds that just restarted have a freshly reset expert already
            follow = np.setdiff1d(np.flatnonzero(use_policy), step.ended)
            if follow.size:
                expert.follow_arm(follow, world.state())
        stats.steps += B
        stats.falls += int(step.fell.sum())
    stats.seconds = time.perf_counter() - t0
    data = Transitions(np.concatenate(obs_out), np.concatenate(act_out), np.concatenate(demo_out))
    return data.finite(), stats


def run_dagger(bc: BehaviorCloning, world, expert, config: DaggerConfig, data: Transitions,
               held_out: Transitions | None = None, progress: bool = False,
               on_round: Callable[[int, dict[str, float]], None] | None = None,
               scene_rollouts: SceneRollouts | None = None
               ) -> tuple[Transitions, list[dict[str, float]]]:
    """`config.rounds` DAgger rounds from the current actor; returns the aggregate and per-round
    stats (rollout falls, held-out errors after retraining). `scene_rollouts` runs the learner
    in the task scenes (`config.scenes`; the caller supplies it, since the scenes and their
    operators live above this package)."""
    if config.scenes.enabled and scene_rollouts is None:
        raise ValueError("dagger.scenes names tasks but no task scenes were given: run it "
                         "through `wlm bc`, which supplies them")
    history = []
    for i in range(config.rounds):
        beta = config.beta(i)
        policy = policy_action_fn(bc.model, bc.scaling)
        new, rs = collect(world, expert, config.rollout, policy, beta, round_index=1000 + i,
                          progress=progress, scaling=bc.scaling)
        data = data.concat(new)
        scene_figures: dict[str, float] = {}
        if config.scenes.active(i):
            scene_data, scene_figures = scene_rollouts(bc.model, bc.scaling, i)
            data = data.concat(scene_data)
            scene_figures["scenes/steps"] = float(len(scene_data))
        entry = {"round": float(i + 1), "beta": beta, "aggregate": float(len(data)),
                 **rs.as_dict("dagger"), **scene_figures}
        t0 = time.perf_counter()
        hist = bc.train(data, config.epochs, held_out, progress=progress, desc=f"dagger {i + 1}")
        entry["train_seconds"] = time.perf_counter() - t0
        entry.update(hist[-1])
        history.append(entry)
        if on_round is not None:
            on_round(i + 1, entry)
    return data, history
