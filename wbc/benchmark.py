"""Where a WBC control step goes: per-stage wall-clock of the controller, per preset, one run.

Each preset (wbc.config.PRESETS) drives one world through the paper's turning-and-driving case
(vx 0.5 m/s, wz 0.5 rad/s, gripper target walking in the test box) for the same steps; the
stages are timed by wrapping the controller's own calls:

- kinematics: `RobotModel.update` (Pinocchio: one computeAllTerms, the pendulum figures)
- dynamics terms: `WholeBodyQP.terms` (mass matrix, contact Jacobians)
- balance: the LQR (or MPC) with the traction bound and the offset estimate
- whole-body QP: its assembly and proxsuite solve (proxsuite's own time reported beside it)
- arm IK: the QP IK (proxsuite) or placo's KinematicsSolver
- other: the rest of `compute` (checks, workspace clamp, action assembly)
"""

from __future__ import annotations

import time
from collections import defaultdict

import numpy as np

from sim import SimConfig, make_world
from sim.protocol import ProtocolConfig, run_protocol

from .batched import BatchedWbc
from .config import PRESETS, WbcConfig

STAGES = (("kinematics", "rm", "update"), ("dynamics_terms", "wbqp", "terms"),
          ("balance", "balance", "compute"), ("wholebody_qp", "wbqp", "solve"),
          ("arm_ik", "ik", "step"))


def _timed(store: list, fn):
    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            store.append(time.perf_counter() - t0)
    return wrapper


def _ms(values) -> float:
    return float(np.median(values) * 1e3) if len(values) else float("nan")


def run(presets: tuple[str, ...] = tuple(PRESETS), steps: int = 300, seed: int = 0) -> dict:
    """{preset: {"total_median_ms", "stages_median_ms": {...}, "proxsuite_wholebody_ms", ...}}."""
    out = {}
    protocol = ProtocolConfig(cases=((0.5, 0.5),), repetitions=1, steps=steps, seed=seed)
    for preset in presets:
        times: dict[str, list] = defaultdict(list)
        with make_world(SimConfig(n_envs=1, seed=seed, n_threads=1)) as world:
            batch = BatchedWbc(1, WbcConfig.preset(preset))
            ctl = batch.controllers[0]
            for stage, owner, method in STAGES:
                obj = getattr(ctl, owner)
                setattr(obj, method, _timed(times[stage], getattr(obj, method)))
            solves = times["proxsuite_wholebody"]
            qp_solve = ctl.wbqp.solver.solve

            def solve_and_record(*args, **kwargs):
                res = qp_solve(*args, **kwargs)
                solves.append(res.solve_time)
                return res

            ctl.wbqp.solver.solve = solve_and_record
            ctl.compute_times.clear()
            run_protocol(world, batch, protocol)
        total = np.asarray(ctl.compute_times)
        stages = {s: _ms(times[s]) for s, _, _ in STAGES}
        per_step = {s: float(np.sum(times[s])) / len(total) * 1e3 for s, _, _ in STAGES}
        out[preset] = {
            "steps": int(len(total)),
            "total_median_ms": _ms(total),
            "total_mean_ms": float(total.mean() * 1e3),
            "stages_median_ms": stages,
            "other_mean_ms": float(total.mean() * 1e3 - sum(per_step.values())),
            "proxsuite_wholebody_solve_median_ms": _ms(solves),
        }
    return out
