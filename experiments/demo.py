"""`wlm demo`: the paper's simulation test in simulation, with its figures as a table."""

from __future__ import annotations

from experiments.evaluate import evaluate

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
