"""One world of the loco-manipulation env as a plain `gymnasium.Env`: what
`gymnasium.make("WheelLeggedLocoManip-v0", **EnvConfig fields)` builds, and what a Minari dataset
of ours recovers (`dataset.recover_environment()`).

It is `learning.env.LocoManipEnv` with one world: the same observation (48, float32), the same
bounded action box in normalised units, the same reward, costs (`info["costs"]`, 3), falls
(terminated) and time limit (`episode_length_s`, truncated). A single env does not reset
itself: after an end call `reset()`; a step without it starts the next episode, with reward 0,
as the vector env's "next_step" autoreset does. `reset(seed=s)` reseeds every generator, so the
same seed gives the same initial state and, under the same actions, the same episode.
"""

from __future__ import annotations

from dataclasses import replace

import gymnasium as gym
import numpy as np

from .env import EnvConfig, LocoManipEnv, config_from_fields


class LocoManipSingleEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, config: EnvConfig | None = None, render_mode: str | None = None,
                 **fields):
        if render_mode is not None:
            raise ValueError(f"{type(self).__name__} renders nothing (render_mode=None), got "
                             f"{render_mode!r}; `wlm teleop --record` and sim.follow_camera "
                             "draw the robot")
        if config is None:  # one world needs one thread, unless asked otherwise
            fields.setdefault("n_threads", 1)
        cfg = config_from_fields(config, **fields)
        self.env = LocoManipEnv(replace(cfg, n_envs=1, autoreset_mode="next_step"))
        self.cfg = self.env.cfg
        self.render_mode = None
        self.observation_space = self.env.single_observation_space
        self.action_space = self.env.single_action_space
        # Gymnasium's np_random is the vector env's generator of commands, targets and noise: one
        # generator, reseeded in place by reset(seed=...)
        self._np_random = self.env.rng

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, _ = self.env.reset(seed=seed, options=options)
        return obs[0].copy(), {}

    def step(self, action):
        action = np.asarray(action, dtype=np.float64).reshape(1, -1)
        obs, reward, terminated, truncated, info = self.env.step(action)
        out = {"costs": info["costs"][0].copy(), "curriculum_level": info["curriculum_level"]}
        out.update({k: float(v[0]) for k, v in info.items() if k.startswith("reward/")})
        return (obs[0].copy(), float(reward[0]), bool(terminated[0]), bool(truncated[0]), out)

    @property
    def world(self):
        return self.env.world

    def close(self):
        self.env.close()
