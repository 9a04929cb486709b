"""The training env's guard: times the simulation share of a step, stops a run on a non-finite
observation, reward or cost (`TrainingDiverged`, naming what, where and when) and logs each cost
under its own name."""

from __future__ import annotations

import time

import numpy as np

from wlm.sim.layout import OBS_FIELDS

from .env import LocoManipEnv


class TrainingDiverged(RuntimeError):
    """NaN/inf in observations, rewards, costs, losses or weights; the run stopped."""



class GuardedEnv:
    """Wraps `LocoManipEnv`: times `step` (the simulation share), raises `TrainingDiverged` on a
    non-finite observation/reward/cost, and logs each cost as info["cost/<name>"]."""

    def __init__(self, env: LocoManipEnv):
        self.env = env
        self.num_envs = env.num_envs
        self.single_action_space = env.single_action_space
        self.sim_seconds = 0.0
        self.steps = 0
        self.iteration = 0

    def reset(self, **kw):
        t0 = time.perf_counter()
        out = self.env.reset(**kw)
        self.sim_seconds += time.perf_counter() - t0
        self._check(out[0], None, None, "reset")
        return out

    def step(self, actions):
        t0 = time.perf_counter()
        obs, rew, term, trunc, info = self.env.step(actions)
        self.sim_seconds += time.perf_counter() - t0
        self.steps += self.num_envs
        costs = info["costs"]
        self._check(obs, rew, costs, "step")
        for k, name in enumerate(self.env.cost_names):
            info[f"cost/{name}"] = costs[:, k]
        return obs, rew, term, trunc, info

    def _check(self, obs, rew, costs, where: str) -> None:
        for what, arr in (("observation", obs), ("reward", rew), ("cost", costs)):
            if arr is None:
                continue
            bad = ~np.isfinite(np.asarray(arr))
            if bad.any():
                envs = sorted(set(np.nonzero(bad)[0].tolist()))[:8]
                detail = ""
                if what == "observation":
                    cols = sorted(set(np.nonzero(bad)[1].tolist()))
                    names, start = [], 0
                    for f in OBS_FIELDS:
                        if any(start <= c < start + f.size for c in cols):
                            names.append(f.name)
                        start += f.size
                    detail = f" in fields {names}"
                raise TrainingDiverged(f"non-finite {what} from env {where} at iteration "
                                       f"{self.iteration + 1}, env(s) {envs}{detail}")

    def close(self):
        self.env.close()
