"""A thin adapter giving `LocoManipEnv` the rsl_rl `VecEnv` shape (torch tensors, dones, time_outs).

rsl_rl's runner reads `num_envs`, `num_obs`, `num_actions`, `max_episode_length`,
`episode_length_buf` and `device`, calls `get_observations()` and `step(actions)`, and
bootstraps time-outs from `extras["time_outs"]`. The constraint costs ride along in
`extras["costs"]` for a constrained runner.
"""

from __future__ import annotations

import torch

from .env import LocoManipEnv


class RslRlVecEnv:
    def __init__(self, env: LocoManipEnv, device: str = "cpu"):
        self.env = env
        self.device = torch.device(device)
        self.num_envs = env.num_envs
        self.num_obs = env.single_observation_space.shape[0]
        self.num_privileged_obs = None
        self.num_actions = env.single_action_space.shape[0]
        self.max_episode_length = env.max_episode_steps
        self.cfg = env.cfg
        self._obs = None

    @property
    def episode_length_buf(self) -> torch.Tensor:
        return torch.as_tensor(self.env.episode_step, device=self.device)

    def _t(self, x) -> torch.Tensor:
        return torch.as_tensor(x, device=self.device)

    def reset(self):
        obs, _ = self.env.reset()
        self._obs = self._t(obs)
        return self._obs, {"observations": {}}

    def get_observations(self):
        if self._obs is None:
            return self.reset()
        return self._obs, {"observations": {}}

    def step(self, actions: torch.Tensor):
        obs, reward, terminated, truncated, info = self.env.step(actions.detach().cpu().numpy())
        self._obs = self._t(obs)
        dones = self._t(terminated | truncated).to(torch.long)
        extras = {"time_outs": self._t(truncated), "costs": self._t(info["costs"]),
                  "observations": {},
                  "log": {k: float(v.mean()) for k, v in info.items() if k.startswith("reward/")}}
        return self._obs, self._t(reward), dones, extras

    def close(self):
        self.env.close()
