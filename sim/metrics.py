"""Controller-agnostic metrics of a protocol run (sim.protocol.Trace)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from robot_description import DEFAULT_SPEC, RobotSpec

from .layout import OBS_SLICES, TORQUE_JOINTS, TORQUE_SLICE
from .protocol import Trace


@dataclass(frozen=True)
class MetricsConfig:
    settle_time: float = 1.0  # [s] tracking errors are scored after this start-up transient
    converge_tol: float = 0.03  # [m] gripper error that counts as converged to a new target


def _valid_mask(trace: Trace, cfg: MetricsConfig) -> np.ndarray:
    """[T, B] steps after the transient and before any fall."""
    T = trace.obs.shape[0]
    t = (np.arange(T) + 1) * trace.control_dt
    return (t[:, None] >= cfg.settle_time) & ~trace.fallen


def _gripper_errors(trace: Trace) -> tuple[np.ndarray, np.ndarray]:
    obs = trace.obs
    pos_err = np.linalg.norm(obs[..., OBS_SLICES["gripper_pos_arm"]]
                             - obs[..., OBS_SLICES["cmd_gripper_pos_arm"]], axis=-1)
    flat = obs.reshape(-1, obs.shape[-1])
    rel = (Rotation.from_rotvec(flat[:, OBS_SLICES["cmd_gripper_rotvec_yaw"]]).inv()
           * Rotation.from_rotvec(flat[:, OBS_SLICES["gripper_rotvec_yaw"]]))
    return pos_err, rel.magnitude().reshape(pos_err.shape)


def convergence_times(pos_err: np.ndarray, retarget: np.ndarray, fallen: np.ndarray, dt: float,
                      tol: float) -> np.ndarray:
    """Seconds from each fresh target to the first step within `tol`; NaN if never (censored)."""
    out = []
    T, B = pos_err.shape
    for b in range(B):
        starts = np.flatnonzero(retarget[:, b])
        ends = np.append(starts[1:], T)
        for s, e in zip(starts, ends):
            if fallen[s, b]:
                continue
            hit = np.flatnonzero(pos_err[s:e, b] < tol)
            out.append((hit[0] + 1) * dt if hit.size else np.nan)
    return np.array(out)


def per_episode(trace: Trace, spec: RobotSpec = DEFAULT_SPEC,
                cfg: MetricsConfig = MetricsConfig()) -> dict[str, np.ndarray]:
    """One value per world [B] for each metric (rows of a results table)."""
    valid = _valid_mask(trace, cfg)
    n_valid = np.maximum(valid.sum(0), 1)
    cmd = trace.commands
    vx_err = np.where(valid, trace.base_vel_yaw[..., 0] - cmd[..., 0], 0.0)
    wz_err = np.where(valid, trace.yaw_rate - cmd[..., 1], 0.0)
    pos_err, rot_err = _gripper_errors(trace)
    arm_q = trace.obs[..., OBS_SLICES["arm_q"]]
    lo, hi = (np.array(x) for x in spec.limits(spec.arm_joints))
    exceed = np.maximum(arm_q - hi, 0.0) + np.maximum(lo - arm_q, 0.0)  # [T, B, 6] rad
    limit = np.array(spec.efforts(TORQUE_JOINTS))
    torque_viol = (np.abs(trace.action[..., TORQUE_SLICE]) > limit * (1 + 1e-9)).sum((0, 2))
    energy = (trace.applied_torque ** 2).sum(-1) + (trace.arm_torque ** 2).sum(-1)
    fell = trace.fallen[-1]
    first_fall = np.where(fell, trace.fallen.argmax(0) * trace.control_dt, np.nan)
    out = {
        "case": trace.case,
        "cmd_vx": cmd[0, :, 0],
        "cmd_wz": cmd[0, :, 1],
        "fell": fell,
        "fall_time_s": first_fall,
        "vx_rmse": np.sqrt((vx_err ** 2).sum(0) / n_valid),
        "wz_rmse": np.sqrt((wz_err ** 2).sum(0) / n_valid),
        "gripper_err_median_m": np.array([np.median(pos_err[valid[:, b], b]) if valid[:, b].any()
                                          else np.nan for b in range(pos_err.shape[1])]),
        "gripper_rot_err_median_rad": np.array([np.median(rot_err[valid[:, b], b])
                                                if valid[:, b].any() else np.nan
                                                for b in range(rot_err.shape[1])]),
        "torque_limit_violations": torque_viol,
        "energy_per_step": np.where(valid, energy, 0.0).sum(0) / n_valid,
    }
    for k, name in enumerate(spec.arm_joints):
        out[f"limit_exceed_{name}_rad"] = np.where(valid, exceed[..., k], 0.0).sum(0) / n_valid
    return out


def summarize(trace: Trace, spec: RobotSpec = DEFAULT_SPEC,
              cfg: MetricsConfig = MetricsConfig()) -> dict:
    """The evaluation's figures as one flat dict of plain floats and ints."""
    valid = _valid_mask(trace, cfg)
    ep = per_episode(trace, spec, cfg)
    pos_err, rot_err = _gripper_errors(trace)
    conv = convergence_times(pos_err, trace.retarget, trace.fallen, trace.control_dt, cfg.converge_tol)
    cmd = trace.commands
    vx_err = (trace.base_vel_yaw[..., 0] - cmd[..., 0])[valid]
    wz_err = (trace.yaw_rate - cmd[..., 1])[valid]
    per_env_ms = 1e3 * trace.control_time / trace.obs.shape[1]
    arm_q = trace.obs[..., OBS_SLICES["arm_q"]]
    lo, hi = (np.array(x) for x in spec.limits(spec.arm_joints))
    exceed = np.maximum(arm_q - hi, 0.0) + np.maximum(lo - arm_q, 0.0)
    out = {
        "episodes": int(trace.obs.shape[1]),
        "steps": int(trace.obs.shape[0]),
        "falls_pct": 100.0 * float(ep["fell"].mean()),
        "vx_rmse": float(np.sqrt(np.mean(vx_err ** 2))) if vx_err.size else float("nan"),
        "wz_rmse": float(np.sqrt(np.mean(wz_err ** 2))) if wz_err.size else float("nan"),
        "gripper_err_median_m": float(np.median(pos_err[valid])) if valid.any() else float("nan"),
        "gripper_err_p95_m": float(np.percentile(pos_err[valid], 95)) if valid.any() else float("nan"),
        "gripper_rot_err_median_rad": float(np.median(rot_err[valid])) if valid.any() else float("nan"),
        "converge_time_median_s": float(np.nanmedian(conv)) if np.isfinite(conv).any() else float("nan"),
        "converged_pct": 100.0 * float(np.isfinite(conv).mean()) if conv.size else float("nan"),
        "torque_limit_violations": int(ep["torque_limit_violations"].sum()),
        "energy_per_step": float(ep["energy_per_step"].mean()),
        "control_time_median_ms": float(np.median(per_env_ms)),
        "control_time_p99_ms": float(np.percentile(per_env_ms, 99)),
    }
    for k, name in enumerate(spec.arm_joints):
        out[f"limit_exceed_{name}_rad"] = float(exceed[..., k][valid].mean()) if valid.any() else 0.0
    for key, value in trace.controller_stats.items():  # scalars, and dicts of scalars, only
        if isinstance(value, dict):
            for sub, v in value.items():
                if isinstance(v, (int, float)):
                    out[f"controller_{key}_{sub}"] = v
        elif isinstance(value, (int, float)):
            out[f"controller_{key}"] = value
    for c, (vx, wz) in enumerate(sorted(set(map(tuple, np.c_[ep["cmd_vx"], ep["cmd_wz"]].tolist())))):
        sel = (ep["cmd_vx"] == vx) & (ep["cmd_wz"] == wz)
        out[f"case{c}_vx{vx:g}_wz{wz:g}_falls_pct"] = 100.0 * float(ep["fell"][sel].mean())
    return out
