"""Controllers side by side on the paper's simulation test, optionally under disturbances.

Config (TOML, see experiments/configs/):

    kind = "comparison"            # or "robustness": the same, over several disturbances
    repetitions = 2024             # worlds per velocity case (the paper's count)
    steps = 500
    seed = 0
    disturbances = ["nominal"]     # sim.disturbances cases: names or "push=11,payload=1.2"
    orientations = false           # also command gripper orientations (sim.rollout.OrientationDraws)
    [[controllers]]
    label = "WBC"
    controller = "wbc"             # wbc | policy | hybrid
    checkpoint = ""                # policy / hybrid: path to a checkpoint ("" = shipped policy)

Each (controller, disturbance) pair is one cell of the run folder: per-episode CSV, summary JSON
and a trace sample (one world per velocity case) for the plots.
"""

from __future__ import annotations

import shutil
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from wlm.learning.atomic_files import atomic_write
from wlm.learning.rewards import COST_NAMES, arm_centroid_distance_cost, arm_contact_force_cost, arm_joint_limit_cost
from wlm.robot_description import DEFAULT_SPEC
from wlm.sim.disturbances import disturbance as disturbance_case
from wlm.sim.layout import OBS_SLICES
from wlm.sim.metrics import Scores, figures
from wlm.sim.protocol import ProtocolConfig, Trace
from wlm.sim.rollout import OrientationDraws

from .evaluate import ShardingConfig, checkpoint_id, protocol_shards, run_scored
from .experiment_paths import repository_path
from .run_folder import RunFolder
from .shards import Backend, ShardStore, run_shards
from .tables import markdown_table, write_csv

TRACKING_COLUMNS = ["controller", "disturbance", "episodes", "falls_pct", "vx_rmse", "wz_rmse",
                    "gripper_err_median_m", "gripper_err_p95_m", "gripper_rot_err_median_rad",
                    "converge_time_median_s", "energy_per_step", "control_time_median_ms",
                    "control_time_p99_ms"]
CONSTRAINT_COLUMNS = ["controller", "disturbance", *(f"cost_{c}" for c in COST_NAMES),
                      *(f"limit_exceed_{j}_rad" for j in DEFAULT_SPEC.arm_joints)]
SUPERVISOR_COLUMNS = ["controller", "disturbance", "falls_pct", "policy_share_pct",
                      "policy_balance_share_pct", "controller_switches_to_fallback",
                      "controller_switches_to_primary"]


def supervisor_rows(rows: list[dict]) -> list[dict]:
    """The hybrid's rows with the share of control steps [%] the policy had the whole action
    (`policy_share_pct`) and the wheel-leg torques, i.e. the balance (`policy_balance_share_pct`:
    arm-only handovers leave it the torques), and its monitors' trips (`controller_trips_<name>`)."""
    out = []
    for r in rows:
        if "controller_fallback_fraction" in r:
            whole = r["controller_fallback_fraction"] - r.get("controller_arm_only_fraction", 0.0)
            out.append({**r, "policy_share_pct": 100.0 * (1.0 - r["controller_fallback_fraction"]),
                        "policy_balance_share_pct": 100.0 * (1.0 - whole)})
    return out


def constraint_costs(trace: Trace) -> dict[str, np.ndarray]:
    """[T, B] per-step constraint costs of a trace (learning.rewards' definitions)."""
    lo, hi = (np.array(x) for x in DEFAULT_SPEC.limits(DEFAULT_SPEC.arm_joints))
    arm_q = trace.obs[..., OBS_SLICES["arm_q"]]
    return {"arm_joint_limit": arm_joint_limit_cost(arm_q, lo, hi),
            "arm_centroid_distance": arm_centroid_distance_cost(trace.arm_com_world, trace.base_com_world),
            "arm_contact_force": arm_contact_force_cost(trace.arm_contact_force)}


def _trace_sample(trace: Trace) -> dict[str, np.ndarray]:
    """One world per velocity case, for tracking plots."""
    idx = np.array([np.flatnonzero(trace.case == c)[0] for c in np.unique(trace.case)])
    s = OBS_SLICES
    return {"case": trace.case[idx], "dt": np.array(trace.control_dt),
            "vx": trace.base_vel_yaw[:, idx, 0], "wz": trace.yaw_rate[:, idx],
            "cmd": trace.commands[:, idx], "fallen": trace.fallen[:, idx],
            "gripper": trace.obs[:, idx][..., s["gripper_pos_arm"]],
            "target": trace.obs[:, idx][..., s["cmd_gripper_pos_arm"]]}


def _cell_costs(trace: Trace) -> dict[str, np.ndarray]:
    return {f"cost_{k}": v for k, v in constraint_costs(trace).items()}


def _cell_shard(controller: str, checkpoint: Path | None, cfg: ProtocolConfig, case: str,
                with_sample: bool, n_threads: int | None) -> tuple:
    """One shard of a cell: its scores (constraint costs per step included) and, for the first
    shard, the trace sample of the plots."""
    t0 = time.perf_counter()
    scores, trace = run_scored(controller, checkpoint, cfg, disturbance_case(case),
                               n_threads=n_threads, extra=_cell_costs)
    return scores, (_trace_sample(trace) if with_sample else None), time.perf_counter() - t0


def run_cell(folder: RunFolder, label: str, spec: dict, case: str, cfg: ProtocolConfig,
             progress: bool, sharding: ShardingConfig = ShardingConfig()) -> dict:
    name = f"{label}__{case}"
    if folder.cell_done(name):
        return folder.cell_summary(name)
    ckpt = spec.get("checkpoint") or None
    ckpt = repository_path(ckpt) if ckpt else None
    shards = protocol_shards(cfg, sharding.episodes_per_shard)
    # a lone shard in this process uses every core for its physics; shards side by side one each
    inline = len(shards) == 1 and sharding.backend.ray is None
    jobs = [(k, (spec["controller"], ckpt, c, case, k == 0, None if inline else 1))
            for k, c in enumerate(shards)]
    parts = folder.cell_path(name, ".parts")
    store = ShardStore(parts, {"controller": spec["controller"],
                               "checkpoint": checkpoint_id(spec["controller"], ckpt),
                               "case": case, "protocol": asdict(cfg),
                               "episodes_per_shard": sharding.episodes_per_shard})
    t0 = time.perf_counter()
    results = run_shards(_cell_shard, jobs, store, sharding.backend, progress, desc=name)
    scores = Scores.join([r[0] for r in results])
    summary = {"controller": label, "disturbance": case, **figures(scores),
               "shards": len(shards), "shard_seconds_total": sum(r[2] for r in results),
               "wall_seconds_this_run": time.perf_counter() - t0,
               "backend": sharding.backend.name}
    episodes = dict(scores.episodes)
    alive = ~scores.fallen
    for cname in COST_NAMES:
        values = scores.extra[f"cost_{cname}"]
        summary[f"cost_{cname}"] = scores.extra_mean(f"cost_{cname}")
        episodes[f"cost_{cname}"] = np.where(alive, values, 0).sum(0) / np.maximum(alive.sum(0), 1)
    write_csv(folder.cell_path(name, ".csv"), episodes)
    atomic_write(folder.cell_path(name, ".npz"), lambda f: np.savez_compressed(f, **results[0][1]))
    folder.finish_cell(name, summary)
    shutil.rmtree(parts, ignore_errors=True)
    return summary


def run(config: dict, out: Path, repetitions: int | None = None, steps: int | None = None,
        progress: bool = True, echo=print, backend: Backend = Backend()) -> Path:
    cfg = ProtocolConfig(repetitions=int(repetitions or config.get("repetitions", 2024)),
                         steps=int(steps or config.get("steps", 500)),
                         seed=int(config.get("seed", 0)),
                         orientations=OrientationDraws() if config.get("orientations") else None)
    sharding = ShardingConfig(int(config.get("episodes_per_shard",
                                             ShardingConfig.episodes_per_shard)), backend)
    effective = {**config, "repetitions": cfg.repetitions, "steps": cfg.steps}
    folder = RunFolder.open(out, effective)
    cases = list(config.get("disturbances", ["nominal"]))
    for case in cases:
        disturbance_case(case)  # unknown names fail before any work
    controllers = config.get("controllers") or []
    if not controllers:
        raise ValueError("the experiment config lists no [[controllers]]")
    cells = [(c, case) for c in controllers for case in cases]
    rows = []
    for spec, case in tqdm(cells, desc="cells", unit="cell", disable=not progress):
        rows.append(run_cell(folder, spec["label"], spec, case, replace(cfg), progress=progress,
                             sharding=sharding))
    write_summary(folder, rows)
    from .plots import comparison_plots

    for path in comparison_plots(folder, [(c["label"], case) for c, case in cells]):
        echo(f"plot: {path}")
    echo(f"results in {folder.path}")
    return folder.path


def write_summary(folder: RunFolder, rows: list[dict], extra: tuple[str, ...] = ()) -> None:
    """summary.md (a tracking and a constraint table) and summary.csv; `extra` columns join the
    tracking table."""
    tracking = TRACKING_COLUMNS[:4] + list(extra) + TRACKING_COLUMNS[4:]
    text = ("Tracking (per-step figures after a 1 s start-up, before any fall)\n\n"
            + markdown_table(rows, tracking) + "\n\nConstraints (mean per step; "
            "limit exceedance in rad)\n\n" + markdown_table(rows, CONSTRAINT_COLUMNS) + "\n")
    hybrid = supervisor_rows(rows)
    if hybrid:
        trips = sorted({k for r in hybrid for k in r if k.startswith("controller_trips_")})
        text += ("\nSupervisor (share of control steps with the policy in charge of the whole "
                 "action and of the balance [%], switches, monitor trips)\n\n"
                 + markdown_table(hybrid, SUPERVISOR_COLUMNS + trips) + "\n")
    folder.write("summary.md", text)
    columns = list(dict.fromkeys(tracking + CONSTRAINT_COLUMNS))
    write_csv(folder.path / "summary.csv", {c: np.array([r.get(c, "") for r in rows], dtype=object)
                                            for c in columns})
