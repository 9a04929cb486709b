"""Figures of the experiments (matplotlib, PNG): tracking traces, error distributions, curves."""

from __future__ import annotations

import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from wlm.learning.atomic_files import atomic_write

from .run_folder import RunFolder


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    with open(path) as fh:
        rows = list(csv.DictReader(fh))
    out = {}
    for key in rows[0] if rows else []:
        try:
            out[key] = np.array([float(r[key]) if r[key] not in ("True", "False") else
                                 float(r[key] == "True") for r in rows])
        except ValueError:
            out[key] = np.array([r[key] for r in rows])
    return out


def tracking_figure(samples: dict[str, dict], title: str) -> plt.Figure:
    """Rows: forward speed, yaw rate, gripper x/y/z error; columns: velocity cases."""
    first = next(iter(samples.values()))
    n_cases = len(first["case"])
    fig, axes = plt.subplots(3, n_cases, figsize=(4.2 * n_cases, 7.5), sharex=True, squeeze=False)
    for label, s in samples.items():
        t = (np.arange(s["vx"].shape[0]) + 1) * float(s["dt"])
        for c in range(n_cases):
            down = s["fallen"][:, c].astype(bool)  # a fallen robot's traces stop at the fall
            if down.any():
                label_c = f"{label} (fell at {t[down.argmax()]:.1f} s)"
            else:
                label_c = label
            axes[0, c].plot(t, np.where(down, np.nan, s["vx"][:, c]), label=label_c)
            axes[1, c].plot(t, np.where(down, np.nan, s["wz"][:, c]), label=label_c)
            err = np.linalg.norm(s["gripper"][:, c] - s["target"][:, c], axis=-1)
            axes[2, c].plot(t, np.where(down, np.nan, 100 * err), label=label_c)
    for c in range(n_cases):
        cmd = first["cmd"][:, c]
        t = (np.arange(cmd.shape[0]) + 1) * float(first["dt"])
        axes[0, c].plot(t, cmd[:, 0], "k--", lw=1, label="command")
        axes[1, c].plot(t, cmd[:, 1], "k--", lw=1, label="command")
        axes[0, c].set_title(f"vx = {cmd[0, 0]:g} m/s, wz = {cmd[0, 1]:g} rad/s")
        axes[2, c].set_xlabel("time [s]")
    axes[0, 0].set_ylabel("forward speed [m/s]")
    axes[1, 0].set_ylabel("yaw rate [rad/s]")
    axes[2, 0].set_ylabel("gripper error [cm]")
    for c in range(n_cases):
        axes[0, c].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def distribution_figure(columns: dict[str, dict[str, np.ndarray]], title: str) -> plt.Figure:
    metrics = (("gripper_err_median_m", "gripper error median [m]"), ("vx_rmse", "vx RMSE [m/s]"),
               ("wz_rmse", "wz RMSE [rad/s]"), ("energy_per_step", "sum of torque^2 per step"))
    fig, axes = plt.subplots(1, len(metrics), figsize=(4 * len(metrics), 3.6))
    labels = list(columns)
    for ax, (key, name) in zip(axes, metrics):
        data = [columns[l][key][np.isfinite(columns[l][key])] for l in labels]
        ax.boxplot(data, showfliers=False)
        ax.set_xticks(range(1, len(labels) + 1), labels, rotation=30, ha="right", fontsize=8)
        ax.set_title(name, fontsize=9)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def save_figure(fig: plt.Figure, path: Path, dpi: int = 110) -> Path:
    """The figure as a PNG at `path`, written atomically, and closed."""
    try:
        return atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=dpi))
    finally:
        plt.close(fig)


def comparison_plots(folder: RunFolder, cells: list[tuple[str, str]]) -> list[Path]:
    out = []
    for case in dict.fromkeys(c for _, c in cells):
        labels = [l for l, c in cells if c == case]
        samples = {l: dict(np.load(folder.cell_path(f"{l}__{case}", ".npz"))) for l in labels}
        out.append(save_figure(tracking_figure(samples, f"tracking ({case})"),
                         folder.path / f"tracking_{case}.png"))
        cols = {l: _read_csv(folder.cell_path(f"{l}__{case}", ".csv")) for l in labels}
        out.append(save_figure(distribution_figure(cols, f"per-episode distributions ({case})"),
                         folder.path / f"distributions_{case}.png"))
    return out


def curves_figure(curves: dict[str, list[tuple[np.ndarray, np.ndarray]]], ylabel: str,
                  title: str, xlabel: str = "training iteration") -> plt.Figure:
    """Mean and min-max band over seeds of each variant's curve (x: training iterations unless
    `xlabel` says otherwise)."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, runs in curves.items():
        n = min(len(x) for x, _ in runs)
        if n == 0:
            continue
        x = runs[0][0][:n]
        ys = np.stack([y[:n] for _, y in runs])
        ax.plot(x, ys.mean(0), label=f"{label} ({len(runs)} seeds)")
        ax.fill_between(x, ys.min(0), ys.max(0), alpha=0.2)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def joint_exceedance_figure(rows: list[dict], title: str) -> plt.Figure:
    """Per arm joint, each variant's mean limit exceedance over its seeds (bars) and the seeds'
    min-max (whiskers); rows: per-seed summaries with `controller` and `limit_exceed_<joint>_rad`."""
    prefix, suffix = "limit_exceed_", "_rad"
    joints = [k[len(prefix):-len(suffix)] for k in rows[0]
              if k.startswith(prefix) and k.endswith(suffix)]
    labels = list(dict.fromkeys(r["controller"] for r in rows))
    fig, ax = plt.subplots(figsize=(1.2 * len(joints) + 2, 3.8))
    width = 0.8 / max(len(labels), 1)
    for i, label in enumerate(labels):
        vals = np.array([[r[f"{prefix}{j}{suffix}"] for j in joints]
                         for r in rows if r["controller"] == label]) * 1e3  # [seeds, joints] mrad
        x = np.arange(len(joints)) + (i - (len(labels) - 1) / 2) * width
        mean = vals.mean(0)
        ax.bar(x, mean, width, label=f"{label} ({len(vals)} seeds)")
        ax.errorbar(x, mean, yerr=[mean - vals.min(0), vals.max(0) - mean], fmt="none",
                    ecolor="k", capsize=2, lw=0.8)
    ax.set_xticks(range(len(joints)), joints, rotation=20, fontsize=8)
    ax.set_ylabel("mean exceedance of the joint limit [mrad]")
    ax.set_title(title)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def save_joint_exceedance(rows: list[dict], path: Path) -> Path:
    return save_figure(joint_exceedance_figure(rows, "arm joint-limit exceedance (paper test)"), path)


def save_curves(curves, ylabel: str, title: str, path: Path,
                xlabel: str = "training iteration") -> Path:
    return save_figure(curves_figure(curves, ylabel, title, xlabel), path)
