"""The on-policy loop between a vectorised env and a learner (PPO or AC-PPO).

The env contract (`VecEnv`), all tensors batched over N envs on the learner's device or CPU:

    reset() -> obs (N, D)
    step(actions (N, A)) -> obs (N, D), reward (N,), costs (N, K), terminated (N,) bool,
                            truncated (N,) bool, info dict

The env auto-resets finished envs, so the returned obs of a finished env is already the new
episode's first observation; it puts the pre-reset observation in info["final_obs"] (N, D)
(rows of unfinished envs arbitrary) so that time-outs bootstrap correctly. Scalars in
info["log"] (e.g. "reward/lin_vel_tracking") are averaged over the iteration into the stats.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import torch

from .ppo import PPO


class VecEnv(Protocol):
    num_envs: int

    def reset(self) -> torch.Tensor: ...

    def step(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor,
                                                   torch.Tensor, torch.Tensor, dict[str, Any]]:
        ...


class OnPolicyRunner:
    """Collects `num_steps_per_env` steps per iteration and updates the learner."""

    def __init__(self, env: VecEnv, algorithm: PPO):
        self.env, self.alg = env, algorithm
        self.obs: torch.Tensor | None = None
        self._ep_return = torch.zeros(env.num_envs, device=algorithm.device)
        self._ep_length = torch.zeros(env.num_envs, device=algorithm.device)

    def collect(self) -> dict[str, float]:
        """One rollout into the learner's storage; returns episode and info["log"] means."""
        alg = self.alg
        if self.obs is None:
            self.obs = self.env.reset().to(alg.device)
            if alg.cfg.update_normalizer and alg.model.normalizer.count.item() == 0:
                alg.model.normalizer.update(self.obs)  # first rollout sees sane inputs
        logs: dict[str, float] = {}
        n_logs = 0
        finished_returns, finished_lengths = [], []
        for _ in range(alg.cfg.num_steps_per_env):
            actions = alg.act(self.obs)
            obs, rew, costs, term, trunc, info = self.env.step(actions)
            alg.process_env_step(rew, costs, term, trunc, final_obs=info.get("final_obs"))
            self.obs = obs.to(alg.device)
            self._ep_return += rew.to(alg.device).reshape(-1)
            self._ep_length += 1
            done = (term | trunc).to(alg.device).reshape(-1)
            if done.any():
                finished_returns.append(self._ep_return[done].clone())
                finished_lengths.append(self._ep_length[done].clone())
                self._ep_return[done] = 0.0
                self._ep_length[done] = 0.0
            for k, v in info.get("log", {}).items():
                logs[k] = logs.get(k, 0.0) + float(v)
            n_logs += 1
        alg.compute_returns(self.obs)
        out = {k: v / n_logs for k, v in logs.items()}
        if finished_returns:
            out["episode/return"] = torch.cat(finished_returns).mean().item()
            out["episode/length"] = torch.cat(finished_lengths).mean().item()
        return out

    def learn(self, num_iterations: int,
              on_iteration: Callable[[int, dict[str, float]], None] | None = None
              ) -> list[dict[str, float]]:
        """Run `num_iterations` collect+update rounds; `on_iteration(iteration, stats)` after
        each (curriculum update, logging, checkpointing). Returns every iteration's stats."""
        history = []
        for _ in range(num_iterations):
            stats = self.collect()
            stats.update(self.alg.update())
            if on_iteration is not None:
                on_iteration(self.alg.iteration, stats)
            history.append(stats)
        return history
