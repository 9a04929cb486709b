"""PPO with a clipped surrogate, (clipped) value losses for the reward and cost critics, entropy.

The algorithm is environment independent. One iteration, with any vectorised env whose
`step(actions) -> obs, reward (N,), costs (N, K), terminated (N,), truncated (N,), info`:

    for _ in range(cfg.num_steps_per_env):
        actions = algo.act(obs)
        obs, rew, costs, term, trunc, info = env.step(actions)
        algo.process_env_step(rew, costs, term, trunc, final_obs=info.get("final_obs"))
    algo.compute_returns(obs)
    stats = algo.update()

(`learning.runner.RolloutRunner` is that loop.) `learning.p3o.ACPPO` subclasses this and adds
the P3O constraint penalty through the `_prepare_constraint` / `_constraint_loss` hooks.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from .config import FromDict, require_interval, require_non_negative, require_positive
from .data_parallel import Ranks
from .networks import ActorCritic
from .storage import MiniBatch, RolloutStorage


@dataclass(frozen=True)
class PPOConfig(FromDict):
    """PPO hyper-parameters (time in control steps, 50 Hz for the robot).

    schedule: "fixed" learning rate, or "adaptive" (KL-driven: lr /= 1.5 when the minibatch KL
        exceeds 2 desired_kl, lr *= 1.5 when it falls under desired_kl / 2, within lr bounds).
    freeze_actor_iterations: for the first N updates only the critics learn (the actor, e.g. a
        behaviour-cloned one, is left untouched until the critics fit its returns).
    update_normalizer: merge each rollout's observations into the running normaliser after the
        update (turn off to keep a behaviour-cloned actor's input statistics fixed).
    critic_learning_rate: None: one learning rate for every network (the schedule moves it).
        A value: the critics get their own optimiser group at this fixed rate and the schedule
        moves only the actor's (a finetune of a cloned actor needs a tiny actor rate, but the
        fresh critics must still learn quickly).
    anchor_coef / anchor_coef_final / anchor_decay_iterations: a behaviour-cloning anchor
        (DAPG-style regulariser for a finetune of a cloned actor). The actor as it is at its first
        trainable update (i.e. the cloned actor, untouched while frozen) is kept as a frozen
        copy, and the actor loss gets  coef * mean_batch KL(pi_anchor(.|s) || pi(.|s))  on the
        rollout states: zero at the start, growing as the policy drifts, so the policy gradient
        can only move the actor as far as the reward it gains pays for. coef decays linearly
        from `anchor_coef` to `anchor_coef_final` (None: stays at anchor_coef) over
        `anchor_decay_iterations` actor updates. anchor_coef = 0 (default): no anchor.
    value_bias_init: at the very first update, set the output bias of the reward critic (and of
        each constraint-critic head) to the batch mean of its return targets. A fresh critic
        predicts ~0 while a balancing cloned actor earns returns of several hundred; with the
        clipped value loss (values move at most clip_param per update) it then needs hundreds of
        updates before its advantages mean anything. Off by default.
    """

    num_steps_per_env: int = 24
    num_learning_epochs: int = 5
    num_mini_batches: int = 4
    clip_param: float = 0.2
    gamma: float = 0.99
    lam: float = 0.95
    learning_rate: float = 1e-3
    schedule: str = "adaptive"
    desired_kl: float = 0.01
    min_learning_rate: float = 1e-5
    max_learning_rate: float = 1e-2
    value_loss_coef: float = 1.0
    cost_value_loss_coef: float = 1.0
    use_clipped_value_loss: bool = True
    entropy_coef: float = 0.005
    max_grad_norm: float = 1.0
    normalize_advantage: bool = True
    freeze_actor_iterations: int = 0
    update_normalizer: bool = True
    critic_learning_rate: float | None = None
    anchor_coef: float = 0.0
    anchor_coef_final: float | None = None
    anchor_decay_iterations: int = 0
    value_bias_init: bool = False

    def __post_init__(self) -> None:
        if self.anchor_coef < 0 or (self.anchor_coef_final is not None
                                    and self.anchor_coef_final < 0):
            raise ValueError("anchor_coef and anchor_coef_final must be >= 0")
        if self.schedule not in ("fixed", "adaptive"):
            raise ValueError(f"schedule must be 'fixed' or 'adaptive', got {self.schedule!r}")
        if not 0.0 <= self.gamma < 1.0 or not 0.0 <= self.lam <= 1.0:
            raise ValueError("need 0 <= gamma < 1 and 0 <= lam <= 1")
        require_positive(self, "num_steps_per_env", "num_learning_epochs", "num_mini_batches",
                         "clip_param", "learning_rate", "desired_kl", "min_learning_rate",
                         "max_learning_rate", "max_grad_norm", "critic_learning_rate")
        require_non_negative(self, "value_loss_coef", "cost_value_loss_coef", "entropy_coef",
                             "freeze_actor_iterations", "anchor_decay_iterations")
        require_interval(self, "learning_rate_bounds")

    @property
    def learning_rate_bounds(self) -> tuple[float, float]:
        """(min, max) the adaptive schedule keeps the learning rate in."""
        return (self.min_learning_rate, self.max_learning_rate)


def clipped_surrogate_loss(ratio: torch.Tensor, advantages: torch.Tensor,
                           clip: float) -> torch.Tensor:
    """PPO-clip policy loss (to minimise): mean(max(-A r, -A clip(r, 1-eps, 1+eps)))."""
    return torch.max(-advantages * ratio,
                     -advantages * ratio.clamp(1.0 - clip, 1.0 + clip)).mean()


def value_loss(new: torch.Tensor, old: torch.Tensor, returns: torch.Tensor,
               clip: float | None) -> torch.Tensor:
    """Squared error to the returns, PPO-clipped around the rollout values when `clip` is set.

    Works for (M,) reward values and (M, K) cost values (mean over all entries).
    """
    err = (new - returns).square()
    if clip is None:
        return err.mean()
    clipped = old + (new - old).clamp(-clip, clip)
    return torch.max(err, (clipped - returns).square()).mean()


def gaussian_kl(mu0: torch.Tensor, std0: torch.Tensor, mu1: torch.Tensor,
                std1: torch.Tensor) -> torch.Tensor:
    """Mean over the batch of KL(N(mu0, std0) || N(mu1, std1)), summed over action dims."""
    kl = (torch.log(std1 / std0) + (std0.square() + (mu0 - mu1).square()) / (2 * std1.square())
          - 0.5)
    return kl.sum(-1).mean()


def _standardise(x: torch.Tensor, dim: int | None = None) -> torch.Tensor:
    if dim is None:
        return (x - x.mean()) / (x.std() + 1e-8)
    return (x - x.mean(dim)) / (x.std(dim) + 1e-8)


class PPO:
    """On-policy PPO learner over an `ActorCritic` and a `RolloutStorage`.

    num_costs: cost channels the env reports (K). They are always stored and logged; the
    constraint critic (present when `model.num_costs == K > 0`) is fitted to their returns.
    ranks: the processes of a data-parallel run (learning.data_parallel), each with its own
    `num_envs` worlds; whole-batch statistics, the minibatch KL and the gradients are reduced
    over them. The default is one process.
    """

    def __init__(self, model: ActorCritic, config: PPOConfig | None, num_envs: int,
                 num_costs: int = 0, device: str | torch.device = "cpu",
                 ranks: Ranks | None = None):
        self.cfg = config or PPOConfig()
        self.ranks = ranks or Ranks()
        self.device = torch.device(device)
        self.model = model.to(self.device)
        if model.num_costs not in (0, num_costs):
            raise ValueError(f"model has {model.num_costs} cost heads, env reports {num_costs}")
        self.num_envs, self.num_costs = num_envs, num_costs
        self.storage = RolloutStorage(self.cfg.num_steps_per_env, num_envs, model.obs_dim,
                                      model.action_dim, num_costs, model.num_costs, self.device)
        self.learning_rate = self.cfg.learning_rate
        if self.cfg.critic_learning_rate is None:
            self.optimizer = torch.optim.Adam(self.model.parameters(), lr=self.learning_rate,
                                              foreach=True)
        else:
            critic = {id(p) for p in self.model.critic_parameters()}
            rest = [p for p in self.model.parameters() if id(p) not in critic]
            self.optimizer = torch.optim.Adam(
                [{"params": rest, "lr": self.learning_rate},
                 {"params": self.model.critic_parameters(), "lr": self.cfg.critic_learning_rate}],
                foreach=True)  # one fused pass over the tensors, not a loop: same arithmetic
        self.iteration = 0  # completed updates
        self._pending: dict[str, torch.Tensor] | None = None
        self._bootstrap_obs: list[tuple[int, torch.Tensor, torch.Tensor]] = []  # (t, rows, obs)
        self.anchor: nn.Module | None = None  # frozen copy of the actor (anchor_coef > 0)
        self._anchor_mean: torch.Tensor | None = None  # its actions at this update's batch

    # ---- rollout -------------------------------------------------------------------------
    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        """Sample actions (N, A) at raw obs (N, D) and remember what the update needs.

        Only the actor runs here; the critics evaluate the whole rollout at once in
        `compute_returns` (their weights do not change during a rollout, and one batched pass
        over T x N observations costs far less than T passes over N)."""
        obs = obs.to(self.device, torch.float32)
        step = self.model.act(obs)
        self._pending = dict(obs=obs, actions=step.actions, log_probs=step.log_prob,
                             action_mean=step.mean, action_std=step.std)
        return step.actions

    @torch.no_grad()
    def process_env_step(self, rewards: torch.Tensor, costs: torch.Tensor | None,
                         terminated: torch.Tensor, truncated: torch.Tensor,
                         final_obs: torch.Tensor | None = None) -> None:
        """Store the env's answer to the last `act`.

        rewards (N,), costs (N, K), terminated / truncated (N,) bool. final_obs (N, D): the
        observation before the env's auto-reset (needed only in truncated rows) whose value
        bootstraps a time-out. Without it the value at the acting observation is used instead
        (the common approximation).
        """
        if self._pending is None:
            raise RuntimeError("process_env_step called without a preceding act()")
        p, self._pending = self._pending, None
        dev = self.device
        terminated = terminated.to(dev, torch.bool).reshape(-1)
        truncated = truncated.to(dev, torch.bool).reshape(-1)
        rows = torch.nonzero(truncated & ~terminated).reshape(-1)
        if rows.numel():  # evaluated with the rollout's other values in compute_returns
            source = p["obs"] if final_obs is None else final_obs.to(dev, torch.float32)
            self._bootstrap_obs.append((self.storage.step, rows, source[rows].clone()))
        self.storage.add(
            obs=p["obs"], actions=p["actions"], log_probs=p["log_probs"],
            action_mean=p["action_mean"], action_std=p["action_std"],
            rewards=rewards.to(dev, torch.float32),
            costs=None if costs is None else costs.to(dev, torch.float32),
            terminated=terminated, truncated=truncated)

    @torch.no_grad()
    def compute_returns(self, last_obs: torch.Tensor) -> None:
        """Critic values of the whole rollout (and of the time-out observations), then GAE for
        the reward and the costs, bootstrapped at the observation after the rollout."""
        st, m = self.storage, self.model
        last_obs = last_obs.to(self.device, torch.float32)
        T, N = st.T, st.N
        boot = [b[2] for b in self._bootstrap_obs]
        every = torch.cat([st.obs.reshape(T * N, -1), last_obs, *boot])
        values = m.value(every)
        cost_values = m.cost_value(every) if st.has_cost_values else None
        st.values[:] = values[:T * N].reshape(T, N)
        last_v = values[T * N:T * N + N]
        if cost_values is not None:
            st.cost_values[:] = cost_values[:T * N].reshape(T, N, -1)
        st.bootstrap_values.zero_()
        st.bootstrap_cost_values.zero_()
        at = T * N + N
        for t, rows, o in self._bootstrap_obs:
            st.bootstrap_values[t, rows] = values[at:at + len(o)]
            if cost_values is not None:
                st.bootstrap_cost_values[t, rows] = cost_values[at:at + len(o)]
            at += len(o)
        self._bootstrap_obs = []
        last_c = cost_values[T * N:T * N + N] if cost_values is not None else None
        st.compute_returns(last_v, last_c, self.cfg.gamma, self.cfg.lam)

    # ---- update --------------------------------------------------------------------------
    @property
    def actor_frozen(self) -> bool:
        return self.iteration < self.cfg.freeze_actor_iterations

    # ---- behaviour-cloning anchor ---------------------------------------------------------
    def anchor_coef(self, iteration: int | None = None) -> float:
        """The anchor's KL coefficient at update `iteration` (linear decay over actor updates)."""
        cfg = self.cfg
        it = self.iteration if iteration is None else iteration
        final = cfg.anchor_coef if cfg.anchor_coef_final is None else cfg.anchor_coef_final
        k = max(0, it - cfg.freeze_actor_iterations)
        f = 1.0 if cfg.anchor_decay_iterations <= 0 else min(1.0, k / cfg.anchor_decay_iterations)
        return cfg.anchor_coef + (final - cfg.anchor_coef) * f

    def set_anchor(self) -> None:
        """Freeze a copy of the current actor as the anchor (done automatically at the first
        trainable update when anchor_coef > 0)."""
        self.anchor = copy.deepcopy(self.model.actor).requires_grad_(False)

    def anchor_loss(self, obs: torch.Tensor, dist, anchor_mean: torch.Tensor | None = None
                    ) -> torch.Tensor:
        """mean over the batch of KL(pi_anchor(.|s) || pi_theta(.|s)) at raw obs (M, D);
        anchor_mean (M, A): the anchor's mean action there, if already known."""
        with torch.no_grad():
            mu0 = (self.anchor(self.model.normalizer(obs)) if anchor_mean is None
                   else anchor_mean)
            std0 = self.anchor.std.expand_as(mu0)
        return gaussian_kl(mu0, std0, dist.mean, dist.stddev)

    @torch.no_grad()
    def _anchor_means(self) -> torch.Tensor | None:
        """The frozen anchor's mean action at every stored observation (T*N, A), once per
        update rather than once per minibatch and epoch (the normaliser is fixed meanwhile)."""
        if self.anchor is None or self.actor_frozen:
            return None
        st = self.storage
        return self.anchor(self.model.normalizer(st.obs.reshape(-1, st.obs.shape[-1])))

    def _prepare_constraint(self) -> dict[str, float]:
        """Hook: per-update constraint statistics (whole batch); returns log entries."""
        return {}

    def _constraint_loss(self, batch: MiniBatch, ratio: torch.Tensor
                         ) -> tuple[torch.Tensor | None, dict[str, float]]:
        """Hook: extra actor loss (to minimise) for this minibatch; None for plain PPO."""
        return None, {}

    def begin_update(self) -> dict[str, float]:
        """Whole-batch statistics for this update (advantage moments, constraint terms)."""
        st = self.storage
        if not st.full:
            raise RuntimeError("update() before the rollout storage is full")
        self._adv_mean, adv_std = self.ranks.mean_std(st.advantages)
        self._adv_std = adv_std + 1e-8
        self._anchor_mean = self._anchor_means()
        stats = self._rollout_stats()
        stats.update(self._prepare_constraint())
        return stats

    def minibatch_loss(self, batch: MiniBatch) -> tuple[torch.Tensor, dict[str, float], float]:
        """(total loss to minimise, log entries, KL to the rollout policy) of one minibatch.

        loss = value_coef * V-loss + cost_value_coef * Vc-loss
               + [surrogate - entropy_coef * entropy + constraint penalty]   (actor part,
                 left out while the actor is frozen)
        """
        cfg = self.cfg
        dist = self.model.distribution(batch.obs)
        log_prob = dist.log_prob(batch.actions).sum(-1)
        ratio = torch.exp(log_prob - batch.old_log_probs)
        adv = ((batch.advantages - self._adv_mean) / self._adv_std if cfg.normalize_advantage
               else batch.advantages)
        surrogate = clipped_surrogate_loss(ratio, adv, cfg.clip_param)
        entropy = dist.entropy().sum(-1).mean()
        clip_v = cfg.clip_param if cfg.use_clipped_value_loss else None
        v_loss = value_loss(self.model.value(batch.obs), batch.values, batch.returns, clip_v)
        loss = cfg.value_loss_coef * v_loss
        entry = {"loss/surrogate": surrogate.item(), "loss/value": v_loss.item(),
                 "loss/entropy": entropy.item()}
        if self.model.cost_critic is not None:
            c_loss = value_loss(self.model.cost_value(batch.obs), batch.cost_values,
                                batch.cost_returns, clip_v)
            loss = loss + cfg.cost_value_loss_coef * c_loss
            entry["loss/cost_value"] = c_loss.item()
        with torch.no_grad():
            kl = gaussian_kl(batch.old_mean, batch.old_std, dist.mean, dist.stddev).item()
        entry["policy/kl"] = kl
        if not self.actor_frozen:
            actor_loss = surrogate - cfg.entropy_coef * entropy
            extra, extra_stats = self._constraint_loss(batch, ratio)
            if extra is not None:
                actor_loss = actor_loss + extra
            entry.update(extra_stats)
            if self.anchor is not None:
                coef = self.anchor_coef()
                known = (self._anchor_mean[batch.index] if self._anchor_mean is not None
                         and batch.index is not None else None)
                a_loss = self.anchor_loss(batch.obs, dist, known)
                entry["loss/anchor_kl"] = a_loss.item()
                if coef > 0:
                    actor_loss = actor_loss + coef * a_loss
            loss = loss + actor_loss
        return loss, entry, kl

    def update(self) -> dict[str, float]:
        """Epochs of minibatch SGD on the stored rollout; clears the storage afterwards."""
        cfg, st = self.cfg, self.storage
        frozen = self.actor_frozen
        if not frozen and self.anchor is None and cfg.anchor_coef > 0:
            self.set_anchor()
        if cfg.value_bias_init and self.iteration == 0:
            self._init_value_biases()
        stats = self.begin_update()
        sums: dict[str, float] = {}
        n = 0
        for batch in st.minibatches(cfg.num_mini_batches, cfg.num_learning_epochs):
            loss, entry, kl = self.minibatch_loss(batch)
            if not frozen and cfg.schedule == "adaptive":
                self._adapt_learning_rate(self.ranks.mean_float(kl))
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.ranks.average_gradients(self.model.parameters())
            nn.utils.clip_grad_norm_(self.model.parameters(), cfg.max_grad_norm)
            self.optimizer.step()
            self.model.actor.clamp_std_()
            for k, v in entry.items():
                sums[k] = sums.get(k, 0.0) + v
            n += 1
        stats.update({k: v / n for k, v in sums.items()})
        if cfg.update_normalizer:
            self.model.normalizer.update(st.obs.reshape(-1, st.obs.shape[-1]), self.ranks)
        stats["policy/learning_rate"] = self.learning_rate
        stats["policy/std_mean"] = self.model.actor.std.mean().item()
        stats["policy/actor_frozen"] = float(frozen)
        if self.anchor is not None:
            stats["policy/anchor_coef"] = self.anchor_coef()
        st.clear()
        self.iteration += 1
        return stats

    @torch.no_grad()
    def _init_value_biases(self) -> None:
        """Shift each critic head's output bias so its batch-mean prediction equals the batch-mean
        return target; the stored rollout values (and hence the GAE advantages) are unchanged."""
        st = self.storage
        obs = st.obs.reshape(-1, st.obs.shape[-1])
        out = self.model.critic.net[-1]
        mean = self.ranks.mean
        out.bias += mean(st.returns) - mean(self.model.value(obs))
        if self.model.cost_critic is not None:
            head = self.model.cost_critic.net[-1]
            head.bias += (mean(st.cost_returns.reshape(-1, st.K), 0)
                          - mean(self.model.cost_value(obs), 0))

    def _adapt_learning_rate(self, kl: float) -> None:
        cfg = self.cfg
        if kl > 2.0 * cfg.desired_kl:
            self.learning_rate = max(cfg.min_learning_rate, self.learning_rate / 1.5)
        elif 0.0 < kl < 0.5 * cfg.desired_kl:
            self.learning_rate = min(cfg.max_learning_rate, self.learning_rate * 1.5)
        self._set_actor_lr()

    def _set_actor_lr(self) -> None:
        """The schedule's rate on every group, or only on the actor's (critic_learning_rate)."""
        groups = self.optimizer.param_groups
        for g in groups if self.cfg.critic_learning_rate is None else groups[:1]:
            g["lr"] = self.learning_rate

    def _rollout_stats(self) -> dict[str, float]:
        st = self.storage
        out = {"rollout/mean_step_reward": st.rewards.mean().item(),
               "rollout/mean_value": st.values.mean().item(),
               "rollout/mean_return": st.returns.mean().item()}
        for k in range(st.K):
            out[f"rollout/mean_step_cost_{k}"] = st.costs[..., k].mean().item()
        return out

    # ---- persistence ---------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        out = {"model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(),
               "iteration": self.iteration, "learning_rate": self.learning_rate}
        if self.anchor is not None:
            out["anchor_actor"] = self.anchor.state_dict()
        return out

    def load_state_dict(self, state: dict[str, Any], load_optimizer: bool = True) -> None:
        self.model.load_state_dict(state["model"])
        self.iteration = int(state["iteration"])
        self.learning_rate = float(state["learning_rate"])
        if state.get("anchor_actor") is not None:
            self.set_anchor()
            self.anchor.load_state_dict(state["anchor_actor"])
        else:
            self.anchor = None
        if load_optimizer and state.get("optimizer") is not None:
            self.optimizer.load_state_dict(state["optimizer"])
        self._set_actor_lr()
