"""Controller-agnostic metrics of a protocol run (sim.protocol.Trace)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from wlm.robot_description import DEFAULT_SPEC, RobotSpec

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


@dataclass
class Scores:
    """A protocol run reduced to what its figures need: per-step errors [T, B], per-episode
    columns [B] and the controller's counters. The scores of shards of one run (the same steps,
    other worlds) join along the worlds axis, so a run split over processes or machines gives the
    figures of the whole (`join`, then `figures`)."""

    valid: np.ndarray  # [T, B] after the start-up transient and before any fall
    fallen: np.ndarray  # [T, B] fallen at or before this step
    vx_err: np.ndarray  # [T, B] base forward speed minus command [m/s]
    wz_err: np.ndarray  # [T, B] yaw rate minus command [rad/s]
    pos_err: np.ndarray  # [T, B] gripper position error [m]
    rot_err: np.ndarray  # [T, B] gripper orientation error [rad]
    limit_exceed: np.ndarray  # [T, B, n_arm] arm joint beyond its limit [rad]
    converge_time: np.ndarray  # [n_targets] s from a fresh target to within tolerance; NaN: never
    control_ms: np.ndarray  # [T] controller time per world and step [ms]
    episodes: dict[str, np.ndarray]  # [B] per-episode columns (rows of a results table)
    controller_stats: dict = field(default_factory=dict)
    extra: dict[str, np.ndarray] = field(default_factory=dict)  # [T, B] callers' own per-step terms

    STEP_FIELDS = ("valid", "fallen", "vx_err", "wz_err", "pos_err", "rot_err", "limit_exceed")

    @property
    def n_episodes(self) -> int:
        return int(self.valid.shape[1])

    @classmethod
    def join(cls, parts: list["Scores"]) -> "Scores":
        """The scores of shards of one run, in shard order, as one run's."""
        if not parts:
            raise ValueError("no scores to join")
        steps = {p.valid.shape[0] for p in parts}
        if len(steps) > 1:
            raise ValueError(f"shards of one run have the same steps; got {sorted(steps)}")
        cat = np.concatenate
        return cls(**{f: cat([getattr(p, f) for p in parts], axis=1) for f in cls.STEP_FIELDS},
                   converge_time=cat([p.converge_time for p in parts]),
                   control_ms=cat([p.control_ms for p in parts]),
                   episodes={k: cat([p.episodes[k] for p in parts]) for k in parts[0].episodes},
                   controller_stats=join_stats([p.controller_stats for p in parts],
                                               [p.n_episodes for p in parts]),
                   extra={k: cat([p.extra[k] for p in parts], axis=1) for k in parts[0].extra})

    def extra_mean(self, name: str) -> float:
        """Mean of a caller's per-step term over the steps before any fall."""
        alive = ~self.fallen
        values = self.extra[name]
        return float(values[alive].mean()) if alive.any() else float("nan")


def join_stats(stats: list[dict], weights: list[int]) -> dict:
    """Controller counters of shards as one run's: counts add, fractions (floats, per world and
    step) average weighted by the shard's worlds, dicts join key by key, lists concatenate."""
    out: dict = {}
    for key in dict.fromkeys(k for s in stats for k in s):
        values = [(s[key], w) for s, w in zip(stats, weights) if key in s]
        first = values[0][0]
        if isinstance(first, dict):
            out[key] = join_stats([v for v, _ in values], [w for _, w in values])
        elif isinstance(first, list):
            out[key] = [x for v, _ in values for x in v]
        elif isinstance(first, (bool, np.bool_)):
            out[key] = any(v for v, _ in values)
        elif isinstance(first, (int, np.integer)):
            out[key] = int(sum(v for v, _ in values))
        elif isinstance(first, (float, np.floating)):
            total = sum(w for _, w in values)
            out[key] = float(sum(v * w for v, w in values) / max(total, 1))
        else:
            out[key] = first
    return out


def score(trace: Trace, spec: RobotSpec = DEFAULT_SPEC,
          cfg: MetricsConfig = MetricsConfig()) -> Scores:
    """The trace reduced to its scores (see Scores)."""
    valid = _valid_mask(trace, cfg)
    # an episode with no step to score (too short, or fallen in the start-up transient) gets
    # NaN in its per-step means, as the summary does, not a 0 that reads as perfect
    n_valid = np.where(valid.any(0), valid.sum(0), np.nan)
    cmd = trace.commands
    vx_err = trace.base_vel_yaw[..., 0] - cmd[..., 0]
    wz_err = trace.yaw_rate - cmd[..., 1]
    pos_err, rot_err = _gripper_errors(trace)
    arm_q = trace.obs[..., OBS_SLICES["arm_q"]]
    lo, hi = (np.array(x) for x in spec.limits(spec.arm_joints))
    exceed = np.maximum(arm_q - hi, 0.0) + np.maximum(lo - arm_q, 0.0)  # [T, B, 6] rad
    limit = np.array(spec.efforts(TORQUE_JOINTS))
    torque_viol = (np.abs(trace.action[..., TORQUE_SLICE]) > limit * (1 + 1e-9)).sum((0, 2))
    energy = (trace.applied_torque ** 2).sum(-1) + (trace.arm_torque ** 2).sum(-1)
    fell = trace.fallen[-1]
    first_fall = np.where(fell, trace.fallen.argmax(0) * trace.control_dt, np.nan)

    def median_valid(err):
        return np.array([np.median(err[valid[:, b], b]) if valid[:, b].any() else np.nan
                         for b in range(err.shape[1])])

    episodes = {
        "case": trace.case,
        "cmd_vx": cmd[0, :, 0],
        "cmd_wz": cmd[0, :, 1],
        "fell": fell,
        "fall_time_s": first_fall,
        "vx_rmse": np.sqrt((np.where(valid, vx_err, 0.0) ** 2).sum(0) / n_valid),
        "wz_rmse": np.sqrt((np.where(valid, wz_err, 0.0) ** 2).sum(0) / n_valid),
        "gripper_err_median_m": median_valid(pos_err),
        "gripper_rot_err_median_rad": median_valid(rot_err),
        "torque_limit_violations": torque_viol,
        "energy_per_step": np.where(valid, energy, 0.0).sum(0) / n_valid,
    }
    for k, name in enumerate(spec.arm_joints):
        episodes[f"limit_exceed_{name}_rad"] = np.where(valid, exceed[..., k], 0.0).sum(0) / n_valid
    conv = convergence_times(pos_err, trace.retarget, trace.fallen, trace.control_dt,
                             cfg.converge_tol)
    return Scores(valid=valid, fallen=trace.fallen, vx_err=vx_err, wz_err=wz_err, pos_err=pos_err, rot_err=rot_err,
                  limit_exceed=exceed, converge_time=conv,
                  control_ms=1e3 * trace.control_time / trace.obs.shape[1], episodes=episodes,
                  controller_stats=dict(trace.controller_stats))


def figures(scores: Scores, spec: RobotSpec = DEFAULT_SPEC) -> dict:
    """The evaluation's figures as one flat dict of plain floats and ints."""
    s, ep, valid = scores, scores.episodes, scores.valid
    vx_err, wz_err, conv = s.vx_err[valid], s.wz_err[valid], s.converge_time
    pos, rot = s.pos_err[valid], s.rot_err[valid]
    nan = float("nan")
    out = {
        "episodes": s.n_episodes,
        "steps": int(valid.shape[0]),
        "falls_pct": 100.0 * float(ep["fell"].mean()),
        "vx_rmse": float(np.sqrt(np.mean(vx_err ** 2))) if vx_err.size else nan,
        "wz_rmse": float(np.sqrt(np.mean(wz_err ** 2))) if wz_err.size else nan,
        "gripper_err_median_m": float(np.median(pos)) if pos.size else nan,
        "gripper_err_p95_m": float(np.percentile(pos, 95)) if pos.size else nan,
        "gripper_rot_err_median_rad": float(np.median(rot)) if rot.size else nan,
        "converge_time_median_s": float(np.nanmedian(conv)) if np.isfinite(conv).any() else nan,
        "converged_pct": 100.0 * float(np.isfinite(conv).mean()) if conv.size else nan,
        "torque_limit_violations": int(ep["torque_limit_violations"].sum()),
        "energy_per_step": (float(np.nanmean(ep["energy_per_step"]))
                            if np.isfinite(ep["energy_per_step"]).any() else nan),
        "control_time_median_ms": float(np.median(s.control_ms)),
        "control_time_p99_ms": float(np.percentile(s.control_ms, 99)),
    }
    for k, name in enumerate(spec.arm_joints):
        out[f"limit_exceed_{name}_rad"] = (float(s.limit_exceed[..., k][valid].mean())
                                           if valid.any() else nan)
    for key, value in s.controller_stats.items():  # scalars, and dicts of scalars, only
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


def per_episode(trace: Trace, spec: RobotSpec = DEFAULT_SPEC,
                cfg: MetricsConfig = MetricsConfig()) -> dict[str, np.ndarray]:
    """One value per world [B] for each metric (rows of a results table)."""
    return score(trace, spec, cfg).episodes


def summarize(trace: Trace, spec: RobotSpec = DEFAULT_SPEC,
              cfg: MetricsConfig = MetricsConfig()) -> dict:
    """The evaluation's figures of one trace (figures of its scores)."""
    return figures(score(trace, spec, cfg), spec)
