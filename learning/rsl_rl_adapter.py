"""`LocoManipEnv` as an rsl_rl `VecEnv` (rsl-rl-lib 5.x/6.x), and a runner config that trains it.

rsl_rl's runners take observations as a `tensordict.TensorDict` of observation groups and pick
the groups of each network from the config's `obs_groups`. This adapter gives two groups, both
[N, OBS_DIM] in sim.layout order:

- "policy": what the policy sees (the observation through the episode's sensor noise and latency
  under domain randomisation; the plain observation without it);
- "critic": the true observation of the same step (asymmetric actor-critic: the critic may see
  through the noise, the deployed actor does not).

`step` returns (obs, reward [N], dones [N] long, extras) with `extras["time_outs"]` (truncations,
bootstrapped by rsl_rl's PPO), `extras["final_obs"]` (the last observation of each finished
episode, before its reset; other rows hold the current observation), `extras["costs"]` [N, 3]
(the constraint costs, for a constrained learner) and `extras["log"]` (mean reward terms).

The package is the optional extra `rsl_rl` (`pip install -c constraints.txt '.[rsl_rl]'`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from .env import LocoManipEnv

try:
    from tensordict import TensorDict
except ImportError as exc:  # pragma: no cover - depends on the optional extra
    raise ImportError("the rsl_rl adapter needs rsl-rl-lib (and its tensordict): "
                      "pip install -c constraints.txt '.[rsl_rl]'") from exc

POLICY_GROUP, CRITIC_GROUP = "policy", "critic"


class RslRlVecEnv:
    """rsl_rl's VecEnv interface over a `LocoManipEnv` (torch tensors on `device`)."""

    def __init__(self, env: LocoManipEnv, device: str = "cpu"):
        self.env = env
        self.device = torch.device(device)
        self.num_envs = env.num_envs
        self.num_actions = env.single_action_space.shape[0]
        self.max_episode_length = env.max_episode_steps
        self.cfg = env.cfg
        self._obs: TensorDict | None = None

    @property
    def episode_length_buf(self) -> torch.Tensor:
        return torch.as_tensor(self.env.episode_step, device=self.device)

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        # the runner's init_at_random_ep_len staggers the time-outs this way
        self.env.episode_step[:] = np.asarray(value.detach().cpu(), dtype=int)

    def _t(self, x: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.asarray(x), device=self.device)

    def _copy(self, x: np.ndarray) -> torch.Tensor:
        # a copy: the world hands out cached views that its next step overwrites
        return torch.tensor(np.asarray(x, dtype=np.float32), device=self.device)

    def _groups(self, perceived: np.ndarray, true: np.ndarray) -> TensorDict:
        return TensorDict({POLICY_GROUP: self._copy(perceived), CRITIC_GROUP: self._copy(true)},
                          batch_size=[self.num_envs], device=self.device)

    def _current(self, perceived: np.ndarray) -> TensorDict:
        return self._groups(perceived, self.env.world.observe())

    def reset(self) -> tuple[TensorDict, dict[str, Any]]:
        obs, _ = self.env.reset()
        self._obs = self._current(obs)
        return self._obs, {}

    def get_observations(self) -> TensorDict:
        if self._obs is None:
            self.reset()
        return self._obs

    def step(self, actions: torch.Tensor):
        obs, reward, terminated, truncated, info = self.env.step(actions.detach().cpu().numpy())
        # a new TensorDict each step: rsl_rl keeps the previous one until it is stored
        self._obs = self._current(obs)
        done = terminated | truncated
        final = self._obs.clone()
        if done.any():
            rows = torch.as_tensor(np.flatnonzero(done), device=self.device)
            last = self._copy(info["final_obs"][done])
            final[POLICY_GROUP][rows] = last
            final[CRITIC_GROUP][rows] = last
        extras = {"time_outs": self._t(truncated), "final_obs": final,
                  "costs": self._t(info["costs"]),
                  "log": {k: float(np.mean(v)) for k, v in info.items()
                          if k.startswith("reward/")}}
        return self._obs, self._t(reward).float(), self._t(done).long(), extras

    def close(self) -> None:
        self.env.close()


def runner_config(num_steps_per_env: int = 24, hidden_dims: tuple[int, ...] = (256, 128, 64),
                  learning_rate: float = 1e-3, init_std: float = 1.0,
                  privileged_critic: bool = True, **algorithm: Any) -> dict[str, Any]:
    """An rsl-rl-lib 6.x `OnPolicyRunner` train config for this env (PPO, Gaussian actor).

    Both networks normalise their inputs (our observations are in SI units). privileged_critic:
    the critic reads the "critic" group (true observation) instead of "policy". Extra keyword
    arguments go to rsl_rl's PPO (e.g. num_learning_epochs, num_mini_batches, gamma).
    """
    net = {"hidden_dims": list(hidden_dims), "activation": "elu", "obs_normalization": True}
    return {
        "num_steps_per_env": num_steps_per_env,
        "save_interval": 50,
        "obs_groups": {"actor": [POLICY_GROUP],
                       "critic": [CRITIC_GROUP if privileged_critic else POLICY_GROUP]},
        "actor": {"class_name": "MLPModel", **net,
                  "distribution_cfg": {"class_name": "GaussianDistribution",
                                       "init_std": init_std}},
        "critic": {"class_name": "MLPModel", **net},
        "algorithm": {"class_name": "PPO", "learning_rate": learning_rate, **algorithm},
        "multi_gpu": None,
    }
