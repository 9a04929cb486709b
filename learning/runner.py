"""The on-policy loop between a vectorised env and a learner (PPO or AC-PPO).

Two env shapes plug in, batched over N envs (torch tensors or numpy arrays, moved to the
learner's device):

- the core contract (`VecEnv`):
      reset() -> obs (N, D)
      step(actions (N, A)) -> obs, reward (N,), costs (N, K), terminated (N,), truncated (N,), info
- a Gymnasium `VectorEnv` such as `learning.env.LocoManipEnv`:
      reset() -> (obs, info);  step(actions) -> obs, reward, terminated, truncated, info
  with the costs in info["costs"] (N, K).

The env auto-resets finished envs (same-step), so the returned obs of a finished env is already
the new episode's first observation; the pre-reset observation goes in info["final_obs"] (N, D)
(rows of unfinished envs arbitrary) so that time-outs bootstrap correctly. Per-step scalars or
arrays under info keys starting with "reward/" or "cost/", and under info["log"], are averaged
over the iteration into the stats (so "reward/gripper_pos_tracking" is the mean scaled per-step
term, the curriculum's signal).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from typing import Any, Protocol

import numpy as np
import torch

from .curriculum import RewardCurriculum
from .ppo import PPO


class VecEnv(Protocol):
    num_envs: int

    def reset(self) -> torch.Tensor: ...

    def step(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor,
                                                   torch.Tensor, torch.Tensor, dict[str, Any]]:
        ...


def _tensor(x: Any, device: torch.device, dtype: torch.dtype | None = None) -> torch.Tensor:
    if isinstance(x, np.ndarray) and x.dtype == object:  # Gymnasium's ragged final_obs
        rows = [r for r in x if r is not None]
        if not rows:
            raise ValueError("final_obs holds no observation")
        x = np.stack([r if r is not None else np.zeros_like(rows[0]) for r in x])
    t = torch.as_tensor(x, device=device)
    return t.to(dtype) if dtype is not None else t


def _mean(v: Any) -> float:
    if isinstance(v, torch.Tensor):
        return float(v.float().mean())
    if isinstance(v, np.ndarray) and v.size:  # the method skips np.mean's wrappers (27 a step)
        return float(v.mean())
    return float(np.mean(v))


class RolloutRunner:
    """Collects `num_steps_per_env` steps per iteration and updates the learner (our loop;
    rsl_rl's `OnPolicyRunner` runs the same env through `learning.rsl_rl_adapter`).

    curriculum: optional; after each iteration it is fed stats[curriculum_signal] (when the
    env logged it), e.g. the env's own `RewardCurriculum` with the gripper-tracking term.
    """

    def __init__(self, env: Any, algorithm: PPO, curriculum: RewardCurriculum | None = None,
                 curriculum_signal: str = "reward/gripper_pos_tracking"):
        self.env, self.alg = env, algorithm
        self.curriculum, self.curriculum_signal = curriculum, curriculum_signal
        self.obs: torch.Tensor | None = None
        self._ep_return = torch.zeros(env.num_envs, device=algorithm.device)
        self._ep_length = torch.zeros(env.num_envs, device=algorithm.device)

    def state_dict(self) -> dict[str, Any]:
        """The episodes in flight as the learner sees them: last observation, running returns."""
        return {"obs": None if self.obs is None else self.obs.cpu().numpy().copy(),
                "ep_return": self._ep_return.cpu().numpy().copy(),
                "ep_length": self._ep_length.cpu().numpy().copy()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        dev = self.alg.device
        self.obs = None if state["obs"] is None else torch.as_tensor(state["obs"], device=dev)
        self._ep_return = torch.as_tensor(state["ep_return"], device=dev)
        self._ep_length = torch.as_tensor(state["ep_length"], device=dev)

    def _reset(self) -> torch.Tensor:
        out = self.env.reset()
        obs = out[0] if isinstance(out, tuple) else out
        return _tensor(obs, self.alg.device, torch.float32)

    def _step(self, actions: torch.Tensor):
        if hasattr(self.env, "single_action_space"):  # Gymnasium envs take numpy
            out = self.env.step(actions.detach().cpu().numpy())
        else:
            out = self.env.step(actions)
        dev = self.alg.device
        if len(out) == 5:  # Gymnasium vector env: costs in info
            obs, rew, term, trunc, info = out
            costs = info.get("costs")
        else:
            obs, rew, costs, term, trunc, info = out
        costs = None if costs is None else _tensor(costs, dev, torch.float32)
        final = info.get("final_obs")
        final = None if final is None else _tensor(final, dev, torch.float32)
        return (_tensor(obs, dev, torch.float32), _tensor(rew, dev, torch.float32), costs,
                _tensor(term, dev, torch.bool).reshape(-1),
                _tensor(trunc, dev, torch.bool).reshape(-1), final, info)

    def rollout(self) -> dict[str, float]:
        """The steps of one rollout into the learner's storage (the returns left to
        `alg.compute_returns`); returns episode and logged means."""
        alg = self.alg
        if self.obs is None:
            self.obs = self._reset()
            if alg.cfg.update_normalizer and alg.model.normalizer.count.item() == 0:
                alg.model.normalizer.update(self.obs, alg.ranks)  # first rollout: sane inputs
        logs: dict[str, float] = {}
        n_logs = 0
        finished_returns, finished_lengths = [], []
        for _ in range(alg.cfg.num_steps_per_env):
            actions = alg.act(self.obs)
            obs, rew, costs, term, trunc, final_obs, info = self._step(actions)
            alg.process_env_step(rew, costs, term, trunc, final_obs=final_obs)
            self.obs = obs
            self._ep_return += rew.reshape(-1)
            self._ep_length += 1
            done = term | trunc
            if done.any():
                finished_returns.append(self._ep_return[done].clone())
                finished_lengths.append(self._ep_length[done].clone())
                self._ep_return[done] = 0.0
                self._ep_length[done] = 0.0
            entries = {k: v for k, v in info.items() if k.startswith(("reward/", "cost/"))}
            entries.update(info.get("log", {}))
            for k, v in entries.items():
                logs[k] = logs.get(k, 0.0) + _mean(v)
            n_logs += 1
        out = {k: v / n_logs for k, v in logs.items()}
        if finished_returns:
            out["episode/return"] = torch.cat(finished_returns).mean().item()
            out["episode/length"] = torch.cat(finished_lengths).mean().item()
            out["episode/count"] = float(sum(len(r) for r in finished_returns))
        return out

    def iteration(self, learner_scope: Callable[[], AbstractContextManager] = nullcontext
                  ) -> dict[str, float]:
        """One collect + update + curriculum step; the stats carry the collect and update
        wall-clock (perf/collect_s, perf/update_s; the critics' pass over the rollout counts in
        the collect). `learner_scope()` is entered around that pass and the update: the
        learner's whole-batch work, when the physics threads are idle (e.g. more torch
        threads)."""
        t0 = time.perf_counter()
        stats = self.rollout()
        with learner_scope():
            self.alg.compute_returns(self.obs)
            t1 = time.perf_counter()
            stats.update(self.alg.update())
        t2 = time.perf_counter()
        stats = self.alg.ranks.merge_stats(stats)  # the curricula decide on every rank's data
        if self.curriculum is not None and self.curriculum_signal in stats:
            stats["curriculum/widened"] = float(
                self.curriculum.update(stats[self.curriculum_signal]))
            stats["curriculum/level"] = float(self.curriculum.level)
        stats["perf/collect_s"], stats["perf/update_s"] = t1 - t0, t2 - t1
        return stats

    def learn(self, num_iterations: int,
              on_iteration: Callable[[int, dict[str, float]], None] | None = None
              ) -> list[dict[str, float]]:
        """Run `num_iterations` iterations; `on_iteration(iteration, stats)` after each
        (logging, checkpointing). Returns every iteration's stats."""
        history = []
        for _ in range(num_iterations):
            stats = self.iteration()
            if on_iteration is not None:
                on_iteration(self.alg.iteration, stats)
            history.append(stats)
        return history
