"""Where a WBC control step goes: per-stage wall-clock of the controller, per preset, one run.

Each preset (wbc.config.PRESETS) drives `worlds` worlds through the paper's turning-and-driving
case (vx 0.5 m/s, wz 0.5 rad/s, gripper target walking in the test box) for the same steps,
stepped together (`BatchedWbc`), and then one world alone (the latency of a single controller).
Figures are per world-step: a batch step's time over its worlds. The stages are timed by
wrapping the controller's own batch calls:

- kinematics: `RobotModel.update_batch` (Pinocchio: one computeAllTerms per world, the
  pendulum figures for the batch)
- dynamics terms: `WholeBodyQP.terms_batch` (mass matrices, contact Jacobians)
- balance: the LQR (or MPC) with the traction bound and the offset estimate
- whole-body QP: its assembly and one proxsuite solve per world (proxsuite's own time reported
  beside it)
- arm IK: the QP IK (proxsuite) or placo's KinematicsSolver
- other: the rest of a step (checks, workspace clamp, load estimate, action assembly)
"""

from __future__ import annotations

import time
from collections import defaultdict
from contextlib import contextmanager

import numpy as np

from wlm.sim import SimConfig, make_world
from wlm.sim.protocol import ProtocolConfig, run_protocol

from .arm_ik import ArmIK
from .arm_ik_placo import PlacoArmIK
from .balance import BalanceController
from .batched import BatchedWbc
from .config import PRESETS, WbcConfig
from .model import RobotModel
from .wholebody import WholeBodyQP

# (stage, class, its batch call); placo's IK is stepped world by world
STAGES = (("kinematics", RobotModel, "update_batch"),
          ("dynamics_terms", WholeBodyQP, "terms_batch"),
          ("balance", BalanceController, "compute_batch"),
          ("wholebody_qp", WholeBodyQP, "solve_batch"),
          ("arm_ik", ArmIK, "step_batch"))


def _timed(store: list, fn):
    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            store.append(time.perf_counter() - t0)
    return wrapper


@contextmanager
def _stage_timers(times: dict[str, list]):
    """Wrap the stages' batch calls (and placo's per-world step) for the block's duration."""
    wrapped = [(cls, name, stage) for stage, cls, name in STAGES]
    wrapped.append((PlacoArmIK, "step", "arm_ik_world"))
    saved = [(cls, name, cls.__dict__[name]) for cls, name, _ in wrapped]
    try:
        for cls, name, stage in wrapped:
            raw = cls.__dict__[name]
            fn = raw.__func__ if isinstance(raw, staticmethod) else raw
            timed = _timed(times[stage], fn)
            setattr(cls, name, staticmethod(timed) if isinstance(raw, staticmethod) else timed)
        yield
    finally:
        for cls, name, raw in saved:
            setattr(cls, name, raw)


def _ms(values, per: int = 1) -> float:
    return float(np.median(values) * 1e3 / per) if len(values) else float("nan")


def _drive(preset: str, worlds: int, steps: int, seed: int, times=None) -> BatchedWbc:
    protocol = ProtocolConfig(cases=((0.5, 0.5),), repetitions=worlds, steps=steps, seed=seed)
    with make_world(SimConfig(n_envs=worlds, seed=seed, n_threads=1)) as world:
        batch = BatchedWbc(worlds, WbcConfig.preset(preset))
        if times is not None:  # proxsuite's own whole-body solve time, world by world
            for ctl in batch.controllers:
                solver = ctl.wbqp.solver
                solver.solve = _recording_solve(solver.solve, times["proxsuite_wholebody"])
        for ctl in batch.controllers:
            ctl.compute_times.clear()
        run_protocol(world, batch, protocol)
    return batch


def _recording_solve(solve, store: list):
    def wrapper(*args, **kwargs):
        res = solve(*args, **kwargs)
        store.append(res.solve_time)
        return res
    return wrapper


def run(presets: tuple[str, ...] = tuple(PRESETS), steps: int = 300, seed: int = 0,
        worlds: int = 16) -> dict:
    """{preset: {"total_median_ms" (per world-step, `worlds` stepped together),
    "single_world_median_ms", "stages_median_ms": {...}, "proxsuite_wholebody_solve_median_ms",
    ...}}."""
    out = {}
    for preset in presets:
        times: dict[str, list] = defaultdict(list)
        with _stage_timers(times):
            batch = _drive(preset, worlds, steps, seed, times)
        # every controller of a batch records the batch step's time over its worlds
        total = np.asarray(batch.controllers[0].compute_times)
        single = np.asarray(_drive(preset, 1, steps, seed).controllers[0].compute_times)
        if times["arm_ik_world"]:  # placo's IK: one call per world
            times["arm_ik"] = [sum(c) for c in np.array_split(times["arm_ik_world"], len(total))]
        stages = {s: _ms(times[s], worlds) for s, _, _ in STAGES}
        per_step = {s: float(np.sum(times[s])) / len(total) / worlds * 1e3 for s, _, _ in STAGES}
        out[preset] = {
            "worlds": worlds,
            "steps": int(len(total)),
            "total_median_ms": _ms(total),
            "total_mean_ms": float(total.mean() * 1e3),
            "single_world_median_ms": _ms(single),
            "stages_median_ms": stages,
            "other_mean_ms": float(total.mean() * 1e3 - sum(per_step.values())),
            "proxsuite_wholebody_solve_median_ms": _ms(times["proxsuite_wholebody"]),
        }
    return out
