"""Rollout buffer (T steps x N envs) and generalised advantage estimation.

Episode ends come in two kinds, kept apart:
- terminated: a true terminal state (fall): the return after it is 0, nothing is bootstrapped.
- truncated: a time-out (or a curriculum/command reset) of a live state: the return after it is
  bootstrapped with the critic's value of the *final* observation (the one before the env's
  auto-reset, `info["final_obs"]`). A step that is both counts as terminated.

Shapes: T = steps per env per iteration, N = envs, D = obs size, A = action size, K = costs.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import torch


def compute_gae(rewards: torch.Tensor, values: torch.Tensor, dones: torch.Tensor,
                last_values: torch.Tensor, gamma: float, lam: float,
                truncated_bootstrap: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """GAE(gamma, lambda) advantages and returns.

    rewards, values: (T, N) or (T, N, K) (one GAE per cost channel).
    dones: (T, N) bool/float, true where the episode ended at step t (terminated or truncated);
        it cuts both the bootstrap from values[t+1] and the lambda-trace.
    last_values: (N,) or (N, K): value of the observation after the last step.
    truncated_bootstrap: like rewards; V(final obs) at truncated steps, 0 elsewhere. It is added
        as gamma * truncated_bootstrap[t] to the TD target of the truncated step.
    Returns (advantages, returns), both shaped like rewards; returns = advantages + values.

        delta_t = r_t + gamma (1 - done_t) V_{t+1} + gamma B_t - V_t
        A_t     = delta_t + gamma lam (1 - done_t) A_{t+1}
    """
    if rewards.shape != values.shape:
        raise ValueError(f"rewards {tuple(rewards.shape)} and values {tuple(values.shape)} differ")
    T = rewards.shape[0]
    not_done = 1.0 - dones.to(rewards.dtype)
    while not_done.dim() < rewards.dim():
        not_done = not_done.unsqueeze(-1)
    boot = truncated_bootstrap if truncated_bootstrap is not None else torch.zeros_like(rewards)
    advantages = torch.zeros_like(rewards)
    next_adv = torch.zeros_like(last_values)
    next_value = last_values
    for t in reversed(range(T)):
        delta = rewards[t] + gamma * not_done[t] * next_value + gamma * boot[t] - values[t]
        next_adv = delta + gamma * lam * not_done[t] * next_adv
        advantages[t] = next_adv
        next_value = values[t]
    return advantages, advantages + values


@dataclass
class MiniBatch:
    """A flat minibatch of M transitions; cost fields are None when the model has no cost critic.

    obs (M, D), actions (M, A), old_log_probs (M,), old_mean (M, A), old_std (M, A),
    values / returns / advantages (M,), cost_values / cost_returns / cost_advantages (M, K),
    index (M,): the transitions' flat positions T*N in the rollout (for per-update tables).
    """

    obs: torch.Tensor
    actions: torch.Tensor
    old_log_probs: torch.Tensor
    old_mean: torch.Tensor
    old_std: torch.Tensor
    values: torch.Tensor
    returns: torch.Tensor
    advantages: torch.Tensor
    cost_values: torch.Tensor | None
    cost_returns: torch.Tensor | None
    cost_advantages: torch.Tensor | None
    index: torch.Tensor | None = None


class RolloutStorage:
    """Fixed-size on-policy buffer; `add` one step at a time, then `compute_returns`, then iterate.

    `num_costs` is the number of cost channels the env reports (stored for logging always);
    `num_cost_values` the number of constraint-critic heads (0 for plain PPO, else = num_costs).
    """

    def __init__(self, num_steps: int, num_envs: int, obs_dim: int, action_dim: int,
                 num_costs: int = 0, num_cost_values: int = 0, device: str | torch.device = "cpu"):
        if num_cost_values not in (0, num_costs):
            raise ValueError("num_cost_values must be 0 or num_costs")
        self.T, self.N, self.K = num_steps, num_envs, num_costs
        self.has_cost_values = num_cost_values > 0
        self.device = torch.device(device)
        T, N, K, dev = num_steps, num_envs, num_costs, self.device
        z = lambda *s, dtype=torch.float32: torch.zeros(*s, dtype=dtype, device=dev)  # noqa: E731
        self.obs = z(T, N, obs_dim)
        self.actions = z(T, N, action_dim)
        self.log_probs = z(T, N)
        self.action_mean = z(T, N, action_dim)
        self.action_std = z(T, N, action_dim)
        self.rewards = z(T, N)
        self.costs = z(T, N, K)
        self.dones = z(T, N, dtype=torch.bool)
        self.truncated = z(T, N, dtype=torch.bool)
        self.values = z(T, N)
        self.bootstrap_values = z(T, N)  # V(final obs) where truncated, else 0
        self.returns = z(T, N)
        self.advantages = z(T, N)
        Kv = K if self.has_cost_values else 0
        self.cost_values = z(T, N, Kv)
        self.bootstrap_cost_values = z(T, N, Kv)
        self.cost_returns = z(T, N, Kv)
        self.cost_advantages = z(T, N, Kv)
        self.step = 0

    @property
    def full(self) -> bool:
        return self.step >= self.T

    def clear(self) -> None:
        self.step = 0

    def add(self, *, obs: torch.Tensor, actions: torch.Tensor, log_probs: torch.Tensor,
            action_mean: torch.Tensor, action_std: torch.Tensor, rewards: torch.Tensor,
            costs: torch.Tensor | None, terminated: torch.Tensor, truncated: torch.Tensor,
            values: torch.Tensor | None = None, cost_values: torch.Tensor | None = None,
            bootstrap_values: torch.Tensor | None = None,
            bootstrap_cost_values: torch.Tensor | None = None) -> None:
        """Store one step of all N envs.

        obs (N, D) is the observation the action was taken at; rewards (N,), costs (N, K);
        terminated / truncated (N,) bool; values (N,), cost_values (N, K) at obs;
        bootstrap_values (N,) / bootstrap_cost_values (N, K): critic values of the final
        observation, read only where truncated & ~terminated. The value fields may be left out
        here and filled for the whole rollout before `compute_returns` (as PPO does).
        """
        if self.full:
            raise RuntimeError("rollout storage is full; call clear() after the update")
        t = self.step
        terminated = terminated.to(torch.bool)
        trunc = truncated.to(torch.bool) & ~terminated
        self.obs[t] = obs
        self.actions[t] = actions
        self.log_probs[t] = log_probs
        self.action_mean[t] = action_mean
        self.action_std[t] = action_std.expand_as(action_mean)
        self.rewards[t] = rewards.reshape(self.N)
        if self.K:
            if costs is None:
                raise ValueError(f"storage expects {self.K} costs per step, got None")
            self.costs[t] = costs.reshape(self.N, self.K)
        self.dones[t] = terminated | trunc
        self.truncated[t] = trunc
        if values is not None:
            self.values[t] = values.reshape(self.N)
        tf = trunc.to(torch.float32)
        self.bootstrap_values[t] = (0.0 if bootstrap_values is None
                                    else bootstrap_values.reshape(self.N) * tf)
        if self.has_cost_values and cost_values is not None:
            self.cost_values[t] = cost_values.reshape(self.N, self.K)
            self.bootstrap_cost_values[t] = (
                0.0 if bootstrap_cost_values is None
                else bootstrap_cost_values.reshape(self.N, self.K) * tf[:, None])
        self.step += 1

    def compute_returns(self, last_values: torch.Tensor, last_cost_values: torch.Tensor | None,
                        gamma: float, lam: float) -> None:
        """GAE for the reward and for each cost channel with a critic head (fills returns/adv)."""
        if not self.full:
            raise RuntimeError(f"storage holds {self.step}/{self.T} steps; fill it first")
        self.advantages, self.returns = compute_gae(
            self.rewards, self.values, self.dones, last_values.reshape(self.N), gamma, lam,
            self.bootstrap_values)
        if self.has_cost_values:
            if last_cost_values is None:
                raise ValueError("last_cost_values needed for the cost GAE")
            self.cost_advantages, self.cost_returns = compute_gae(
                self.costs, self.cost_values, self.dones, last_cost_values.reshape(self.N, self.K),
                gamma, lam, self.bootstrap_cost_values)

    def minibatches(self, num_mini_batches: int, num_epochs: int = 1,
                    generator: torch.Generator | None = None) -> Iterator[MiniBatch]:
        """Shuffled flat minibatches, `num_epochs` passes of `num_mini_batches` each.

        The T*N transitions are split into equal chunks (a remainder of T*N % num_mini_batches
        transitions is dropped from each pass).
        """
        total = self.T * self.N
        size = total // num_mini_batches
        if size == 0:
            raise ValueError(f"{num_mini_batches} minibatches from {total} transitions")
        flat = lambda x: x.reshape(total, *x.shape[2:])  # noqa: E731
        obs, act, lp = flat(self.obs), flat(self.actions), flat(self.log_probs)
        mu, sd = flat(self.action_mean), flat(self.action_std)
        val, ret, adv = flat(self.values), flat(self.returns), flat(self.advantages)
        if self.has_cost_values:
            cval, cret, cadv = flat(self.cost_values), flat(self.cost_returns), flat(
                self.cost_advantages)
        for _ in range(num_epochs):
            perm = torch.randperm(total, generator=generator, device="cpu").to(self.device)
            for i in range(num_mini_batches):
                idx = perm[i * size:(i + 1) * size]
                yield MiniBatch(
                    obs[idx], act[idx], lp[idx], mu[idx], sd[idx], val[idx], ret[idx], adv[idx],
                    cval[idx] if self.has_cost_values else None,
                    cret[idx] if self.has_cost_values else None,
                    cadv[idx] if self.has_cost_values else None,
                    idx,
                )
