"""`wlm bench shards`: wall-clock of the same sharded evaluation on 1, 2, ... workers.

Each worker count gets its own Ray (or process pool), warmed up first (every worker imports the
toolkit and builds a controller once), so the figure is the shards' wall-clock, not start-up.
Worker counts are interleaved over the repeats so that machine noise hits all alike.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from wlm.sim.disturbances import NOMINAL
from wlm.sim.metrics import MetricsConfig
from wlm.sim.protocol import ProtocolConfig

from .evaluate import shard_scores, protocol_shards
from .shards import Backend, ray_init


def _run(backend: Backend, fn, jobs) -> float:
    t0 = time.perf_counter()
    for _ in backend.map(fn, jobs):
        pass
    return time.perf_counter() - t0


def run(controller: str = "policy", shards: int = 8, episodes_per_shard: int = 8,
        steps: int = 500, workers: tuple[int, ...] = (1, 2), repeats: int = 2,
        ray: bool = True, seed: int = 0) -> dict:
    cfg = ProtocolConfig(repetitions=shards * episodes_per_shard, steps=steps, seed=seed)
    parts = protocol_shards(cfg, episodes_per_shard)
    jobs = [(k, (controller, None, c, NOMINAL, 1, MetricsConfig())) for k, c in enumerate(parts)]
    warm = [(k, (controller, None, replace(parts[0], steps=2), NOMINAL, 1, MetricsConfig()))
            for k in range(max(workers))]
    walls: dict[int, list[float]] = {w: [] for w in workers}
    for _ in range(repeats):
        for w in workers:
            backend = Backend(workers=w, ray="local" if ray else None)
            # one Ray for the warm-up and the timed run (a process pool is new per map)
            mod = ray_init(backend)[0] if ray else None
            try:
                _run(backend, shard_scores, warm[:w])
                walls[w].append(_run(backend, shard_scores, jobs))
            finally:
                if mod is not None:
                    mod.shutdown()
    base = float(np.median(walls[workers[0]]))
    return {"controller": controller, "shards": shards, "episodes_per_shard": episodes_per_shard,
            "steps": steps, "backend": "ray (local)" if ray else "processes",
            "wall_s": {str(w): [round(x, 2) for x in v] for w, v in walls.items()},
            "speedup_median": {str(w): round(base / float(np.median(v)), 3)
                               for w, v in walls.items()}}
