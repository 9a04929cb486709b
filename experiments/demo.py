"""`wlm demo`: the paper's simulation test with its figures as a table, and one task episode
per controller as an offline replay and a tracking plot."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from wlm.experiments.evaluate import evaluate
from wlm.sim.layout import CMD_GRIPPER_POS

# figures shown by the demo, with the targets set for the WBC
DEMO_COLUMNS = (
    ("falls_pct", "falls [%]", "0"),
    ("vx_rmse", "vx RMSE [m/s]", "< 0.1"),
    ("wz_rmse", "wz RMSE [rad/s]", ""),
    ("gripper_err_median_m", "gripper err median [m]", "< 0.03"),
    ("gripper_err_p95_m", "gripper err p95 [m]", ""),
    ("gripper_rot_err_median_rad", "gripper rot err median [rad]", ""),
    ("converge_time_median_s", "converge to new target [s]", ""),
    ("torque_limit_violations", "torque-limit violations", "0"),
    ("control_time_median_ms", "control time median [ms]", "< 1"),
    ("control_time_p99_ms", "control time p99 [ms]", ""),
)


def run_demo(controllers: tuple[str, ...] = ("wbc",), repetitions: int = 2, steps: int = 500,
             echo=print, seed: int = 0) -> dict[str, dict]:
    results = {}
    for name in controllers:
        echo(f"running the paper's simulation test with the {name} controller: 3 cases x "
             f"{repetitions} worlds x {steps} steps at 50 Hz")
        results[name], _ = evaluate(name, repetitions=repetitions, steps=steps, seed=seed,
                                   progress=True)
    width = max(len(label) for _, label, _ in DEMO_COLUMNS)
    echo("")
    echo(f"{'':<{width}}  " + "  ".join(f"{n:>10}" for n in controllers) + "  target")
    for key, label, target in DEMO_COLUMNS:
        cells = []
        for n in controllers:
            v = results[n].get(key, float("nan"))
            cells.append(f"{v:>10.4g}" if isinstance(v, float) else f"{v:>10}")
        echo(f"{label:<{width}}  " + "  ".join(cells) + f"  {target}")
    return results


SHOW_TASK = "fan"  # the shortest task episode (about 5.5 s of simulated time)


class _Trace:
    """Per step of a task episode: time, commanded and actual forward speed, gripper error."""

    def __init__(self):
        self.rows: list[tuple[float, float, float, float]] = []

    def __call__(self, world, operator) -> None:
        sig, cmd = world.signals(), world.commands[0]
        err = float(np.linalg.norm(sig.gripper_pos_arm[0] - cmd[CMD_GRIPPER_POS]))
        self.rows.append((float(world.state().time[0]), float(cmd[0]),
                          float(sig.base_vel_yaw[0, 0]), err))

    def array(self) -> np.ndarray:
        return np.asarray(self.rows, dtype=float).reshape(-1, 4)


def _both(*calls):
    def call(world, operator) -> None:
        for c in calls:
            c(world, operator)
    return call


def show_episodes(controllers: tuple[str, ...], out: Path, seed: int = 0, task: str = SHOW_TASK,
                  time_limit: float | None = None, echo=print) -> dict:
    """One `task` episode per controller (episode 0 of `seed`, as `wlm task` draws it): an
    offline meshcat replay of each and one tracking plot of all, under `out`. `time_limit`
    cuts the episodes short (a quick check). Returns the paths and each episode's outcome."""
    from wlm.experiments.evaluate import build_controller
    from wlm.experiments.task import TASKS, _Recorder, episode_seeds

    spec = TASKS[task]
    if time_limit is not None:
        spec = replace(spec, criteria=replace(spec.criteria, time_limit=time_limit))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    traces, replays, outcomes = {}, {}, {}
    for name in controllers:
        echo(f"recording one {task} task episode with the {name} controller")
        replays[name] = out / f"replay_{task}_{name}.html"
        recorder, trace = _Recorder(replays[name], name), _Trace()
        _, res = spec.episode(build_controller(name, 1, None), episode_seeds(seed, 1)[0],
                              on_step=_both(recorder, trace))
        recorder.save()
        traces[name], outcomes[name] = trace.array(), (res.outcome, round(res.time, 2))
    plot = plot_tracking(traces, out / "tracking.png", f"{task} task, episode 0 of seed {seed}")
    return {"replays": replays, "plot": plot, "outcomes": outcomes}


def plot_tracking(traces: dict[str, np.ndarray], path: Path, title: str) -> Path:
    """Commanded and actual forward speed, and gripper error, over time for each controller."""
    import io

    import matplotlib

    matplotlib.use("Agg")  # no display: the demo runs headless
    import matplotlib.pyplot as plt

    from wlm.learning.atomic_files import atomic_write_bytes

    fig, (ax_v, ax_g) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for k, (name, rows) in enumerate(traces.items()):
        colour = f"C{k}"
        ax_v.plot(rows[:, 0], rows[:, 2], color=colour, label=f"{name} actual")
        ax_v.plot(rows[:, 0], rows[:, 1], color=colour, linestyle="--", alpha=0.7,
                  label=f"{name} commanded")
        ax_g.plot(rows[:, 0], 100 * rows[:, 3], color=colour, label=name)
    ax_v.set_ylabel("forward speed [m/s]")
    ax_v.legend(fontsize=7, ncol=len(traces))
    ax_g.set_ylabel("gripper error [cm]")
    ax_g.set_xlabel("time [s]")
    ax_g.legend(fontsize=7)
    ax_v.set_title(title)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())
