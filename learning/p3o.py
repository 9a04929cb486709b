"""AC-PPO: PPO plus a P3O penalty from the multi-head constraint critic.

Units. The constraint thresholds `d_k` are *per-step average* cost limits (e.g. "arm centroid at
most 0.2 m from the base centroid, on average"). J_c is the discounted cost return of the
rollout policy and (1 - gamma) J_c the matching per-step average; in the formulas below d stands
for d_k / (1 - gamma), so that (1 - gamma)(J_c - d) = (1 - gamma) J_c - d_k. How (1 - gamma) J_c
is estimated (`P3OConfig.cost_estimate`):
- "step_mean" (default): the batch mean of the per-step costs, the empirical average cost of the
  rollout. It needs no critic, so it is right from the first update and unbiased when episodes
  end early (falls), where (1 - gamma) * return underestimates the per-step cost.
- "discounted_return": (1 - gamma) * batch mean of the cost-GAE returns (the literal reading;
  with short rollouts it is dominated by the constraint critic's bootstrap values).

Penalty forms (`P3OConfig.form`):

- "relu" (default; the exact penalty of P3O in the normalised N-P3O style). With the cost
  advantage A_c standardised over the whole batch, Â = (A_c - mu) / sigma,

      L_k = mean(max(Â r, Â clip(r, 1-eps, 1+eps))) + ((1-gamma)(J_c - d) + mu) / sigma
      loss += sum_k kappa_k * relu(L_k)

  The first term is the pessimistic clipped cost surrogate, the second the normalised violation
  (constant within an update). When every constraint is comfortably met the relu is 0 and the
  loss is exactly PPO's.

- "log_barrier" (the paper's eq. 2, IPO-like): with the first-order estimate of the new policy's
  per-step cost  Jbar_k(theta) = (1-gamma) J_c + mean(max(A_c r, A_c clip(r)))  (raw A_c),

      loss += sum_k -log(d_k - Jbar_k(theta)) / t

  Where the slack d_k - Jbar_k falls below `barrier_min_slack` the log is continued linearly
  (same value and slope), so an infeasible start still gets a finite gradient towards
  feasibility instead of NaN.

kappa_k ramps linearly from `kappa_start` to `kappa_final` over `kappa_ramp_iterations` updates.
`use_constraint_critic=False` builds no constraint critic and adds no penalty: plain PPO.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .config import FromDict
from .data_parallel import Ranks
from .networks import ActorCritic, NetworkConfig
from .ppo import PPO, PPOConfig
from .rewards import COST_NAMES
from .storage import MiniBatch


@dataclass(frozen=True)
class P3OConfig(FromDict):
    """Constraint settings; per-cost tuples have one entry per cost (a 1-tuple broadcasts).

    thresholds: d_k, per-step average cost limits, in the cost's units (rad, m, N). The default
        0.2 m for the arm-centroid distance is a placeholder to tune against the sim (the
        horizontal offset the arm needs to reach the test box; see rewards.py).
        Caveat of the normalised ("relu") form with d_k = 0 on a cost that is almost always 0
        (contact force): mu = mean(A_c) is then pure constraint-critic error, and a critic that
        under-predicts makes the violation positive and the penalty follow noise; a small
        positive d_k avoids it.
    violation_units: how the "relu" form's normalised violation adds the per-step gap to the
        advantage moments (which are in discounted-return units):
        "step" (default; N-P3O as written): ((1-gamma)(J_c - d) + mu) / sigma, i.e. the per-step
            gap step_cost - d_k plus mu, over sigma. The per-step gap is ~1/(1-gamma) = 100x
            smaller than mu and sigma, so the violation is ~ mu / sigma (critic error) whatever
            d_k is, and the penalty is active about half the time even far inside the constraint.
        "return": ((J_c - d) + mu) / sigma with J_c - d = (step_cost - d_k) / (1 - gamma), every
            term in return units, so a constraint met with a margin gives a clearly negative
            violation and no penalty, and a real violation a clearly positive one.
    min_cost_adv_std: floor on sigma = std(A_c) (the default 1e-8 only avoids a division by zero).
        For a cost that is almost always 0 (joint limits of a cloned actor), sigma is tiny and
        the normalised violation blows up on the smallest cost; a floor in the cost's return units
        keeps it bounded.
    """

    use_constraint_critic: bool = True
    form: str = "relu"
    cost_names: tuple[str, ...] = COST_NAMES
    thresholds: tuple[float, ...] = (0.0, 0.2, 0.0)
    kappa_start: tuple[float, ...] = (0.1,)
    kappa_final: tuple[float, ...] = (1.0,)
    kappa_ramp_iterations: int = 1000
    cost_estimate: str = "step_mean"
    barrier_t: float = 20.0
    barrier_min_slack: float = 1e-2
    violation_units: str = "step"
    min_cost_adv_std: float = 1e-8

    def __post_init__(self) -> None:
        if self.form not in ("relu", "log_barrier"):
            raise ValueError(f"form must be 'relu' or 'log_barrier', got {self.form!r}")
        if self.cost_estimate not in ("step_mean", "discounted_return"):
            raise ValueError("cost_estimate must be 'step_mean' or 'discounted_return', got "
                             f"{self.cost_estimate!r}")
        k = len(self.cost_names)
        for name in ("thresholds", "kappa_start", "kappa_final"):
            n = len(getattr(self, name))
            if n not in (1, k):
                raise ValueError(f"P3OConfig.{name} has {n} entries; expected 1 or {k} "
                                 f"(one per cost: {', '.join(self.cost_names)})")
        if self.violation_units not in ("step", "return"):
            raise ValueError("violation_units must be 'step' or 'return', got "
                             f"{self.violation_units!r}")
        if self.min_cost_adv_std <= 0:
            raise ValueError("min_cost_adv_std must be positive")
        if self.barrier_t <= 0 or self.barrier_min_slack <= 0:
            raise ValueError("barrier_t and barrier_min_slack must be positive")

    @property
    def num_costs(self) -> int:
        return len(self.cost_names)

    def per_cost(self, name: str) -> tuple[float, ...]:
        v = getattr(self, name)
        return tuple(v) * self.num_costs if len(v) == 1 else tuple(v)

    def kappa(self, iteration: int) -> tuple[float, ...]:
        """kappa_k at update `iteration` (linear ramp, then constant)."""
        a, b = self.per_cost("kappa_start"), self.per_cost("kappa_final")
        f = 1.0 if self.kappa_ramp_iterations <= 0 else min(
            1.0, iteration / self.kappa_ramp_iterations)
        return tuple(x + (y - x) * f for x, y in zip(a, b))


def relu_penalty(ratio: torch.Tensor, cost_adv_n: torch.Tensor, violation: torch.Tensor,
                 kappa: torch.Tensor, clip: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Normalised exact penalty.

    ratio (M,), cost_adv_n (M, K) standardised cost advantages, violation (K,) normalised
    violation ((1-gamma)(J_c - d) + mu) / sigma, kappa (K,). Returns (penalty scalar, L_k (K,)).
    """
    r = ratio.unsqueeze(-1)
    surr = torch.max(cost_adv_n * r, cost_adv_n * r.clamp(1.0 - clip, 1.0 + clip)).mean(0)
    lk = surr + violation
    return (kappa * torch.relu(lk)).sum(), lk


def log_barrier_penalty(ratio: torch.Tensor, cost_adv: torch.Tensor, step_cost: torch.Tensor,
                        thresholds: torch.Tensor, t: float, min_slack: float, clip: float
                        ) -> tuple[torch.Tensor, torch.Tensor]:
    """sum_k -log(d_k - Jbar_k(theta)) / t with a linear continuation below `min_slack`.

    ratio (M,), cost_adv (M, K) raw cost advantages, step_cost (K,) = (1-gamma) J_c,
    thresholds (K,) = d_k. Returns (penalty scalar, slack (K,)).
    """
    r = ratio.unsqueeze(-1)
    surr = torch.max(cost_adv * r, cost_adv * r.clamp(1.0 - clip, 1.0 + clip)).mean(0)
    slack = thresholds - (step_cost + surr)
    s0 = torch.full_like(slack, min_slack)
    safe = torch.maximum(slack, s0)
    barrier = torch.where(slack >= s0, -torch.log(safe),
                          -math.log(min_slack) - (slack - s0) / min_slack)
    return barrier.sum() / t, slack


class ACPPO(PPO):
    """Arm-Constrained PPO: PPO + P3O penalty over K constraint costs.

    The model must have K cost heads (`ActorCritic(..., num_costs=K)`) unless
    `p3o.use_constraint_critic` is False, in which case this is exactly `PPO`.
    """

    def __init__(self, model: ActorCritic, config: PPOConfig | None, p3o: P3OConfig | None,
                 num_envs: int, num_costs: int | None = None,
                 device: str | torch.device = "cpu", ranks: Ranks | None = None):
        self.p3o = p3o or P3OConfig()
        k = self.p3o.num_costs if num_costs is None else num_costs
        if k != self.p3o.num_costs:
            raise ValueError(f"env reports {k} costs, P3OConfig names {self.p3o.num_costs}: "
                             f"{', '.join(self.p3o.cost_names)}")
        if self.p3o.use_constraint_critic and model.num_costs != k:
            raise ValueError(f"AC-PPO needs a constraint critic with {k} heads; the model has "
                             f"{model.num_costs} (build ActorCritic(..., num_costs={k}))")
        super().__init__(model, config, num_envs, k, device, ranks)
        self._violation: torch.Tensor | None = None

    @property
    def kappa(self) -> tuple[float, ...]:
        return self.p3o.kappa(self.iteration)

    def _prepare_constraint(self) -> dict[str, float]:
        if not self.p3o.use_constraint_critic:
            return {}
        st, gamma = self.storage, self.cfg.gamma
        K = st.K
        adv = st.cost_advantages.reshape(-1, K)
        self._c_mu, c_std = self.ranks.mean_std(adv, 0)
        self._c_sigma = torch.clamp_min(c_std + 1e-8, self.p3o.min_cost_adv_std)
        if self.p3o.cost_estimate == "step_mean":
            self._step_cost = self.ranks.mean(st.costs.reshape(-1, K), 0)
        else:
            self._step_cost = (1.0 - gamma) * self.ranks.mean(st.cost_returns.reshape(-1, K), 0)
        self._d = torch.tensor(self.p3o.per_cost("thresholds"), device=self.device)
        self._kappa = torch.tensor(self.kappa, device=self.device)
        gap = self._step_cost - self._d
        if self.p3o.violation_units == "return":
            gap = gap / (1.0 - gamma)
        self._violation = (gap + self._c_mu) / self._c_sigma
        out = {}
        for i, name in enumerate(self.p3o.cost_names):
            out[f"constraint/{name}/step_cost"] = self._step_cost[i].item()
            out[f"constraint/{name}/threshold"] = self._d[i].item()
            out[f"constraint/{name}/violation"] = self._violation[i].item()
            out[f"constraint/{name}/kappa"] = self._kappa[i].item()
            out[f"constraint/{name}/adv_std"] = self._c_sigma[i].item()
        return out

    def _constraint_loss(self, batch: MiniBatch, ratio: torch.Tensor
                         ) -> tuple[torch.Tensor | None, dict[str, float]]:
        if not self.p3o.use_constraint_critic:
            return None, {}
        clip = self.cfg.clip_param
        if self.p3o.form == "relu":
            adv_n = (batch.cost_advantages - self._c_mu) / self._c_sigma
            pen, lk = relu_penalty(ratio, adv_n, self._violation, self._kappa, clip)
            stats = {f"constraint/{n}/L": lk[i].item()
                     for i, n in enumerate(self.p3o.cost_names)}
        else:
            pen, slack = log_barrier_penalty(ratio, batch.cost_advantages, self._step_cost,
                                             self._d, self.p3o.barrier_t,
                                             self.p3o.barrier_min_slack, clip)
            stats = {f"constraint/{n}/slack": slack[i].item()
                     for i, n in enumerate(self.p3o.cost_names)}
        stats["loss/constraint_penalty"] = pen.item()
        return pen, stats


def make_acppo(obs_dim: int, action_dim: int, num_envs: int,
               network: NetworkConfig | None = None, ppo: PPOConfig | None = None,
               p3o: P3OConfig | None = None, device: str | torch.device = "cpu",
               ranks: Ranks | None = None) -> ACPPO:
    """Build the networks and the learner together (cost heads only when the critic is used);
    `ranks`: the processes of a data-parallel run (learning.data_parallel)."""
    p3o = p3o or P3OConfig()
    k = p3o.num_costs
    model = ActorCritic(obs_dim, action_dim, k if p3o.use_constraint_critic else 0, network)
    return ACPPO(model, ppo, p3o, num_envs, k, device, ranks)
