"""`wlm task`: seeded episodes of a task scene for one controller, success rate and failures.

Episode k of a run with seed S draws its scene (the task's randomisation, e.g.
sim.scenes.door.DoorRandomization) and the robot's initial state from the k-th child of
`SeedSequence(S)`, so runs with more episodes extend runs with fewer, episode for episode.
"""

from __future__ import annotations

import copy
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from wlm.hybrid.controllers import controller_spec
from wlm.hybrid.supervisor import Supervisor
from wlm.sim.disturbances import disturbance as named_disturbance
from wlm.sim.protocol import Controller
from wlm.tasks.episode import OUTCOMES, EpisodeResult

from .shards import Backend, open_store, run_shards, split
# the registry, under the names this module has always offered
from .task_registry import TASKS, Task, episode_seeds, register_task  # noqa: F401


def _check_task(task: str) -> Task:
    if task not in TASKS:
        raise ValueError(TASKS.unknown(task))
    return TASKS[task]


def task_episodes(task: str, controller: str, checkpoint: Path | None, seed: int, first: int,
                  count: int, record: Path | None = None,
                  progress: Callable[[str], None] | None = None,
                  disturbance: str = "nominal", record_dataset: Path | None = None,
                  acting: Controller | None = None) -> tuple[list[dict], list]:
    """(rows, camera figures) of episodes first .. first + count - 1 of the run seeded `seed`
    (each episode's draws are its own, so any split of a run into such ranges gives the same
    episodes) under the named disturbance (sim.disturbances.disturbance); `record` replays
    episode `first`; `record_dataset` records every episode k as `episode_<k>.h5` there
    (learning.recording). `acting`: a one-world controller already built, which `controller`
    then only names (what kind it is), instead of the registered one built from `checkpoint`."""
    from wlm.experiments.evaluate import build_controller

    spec = _check_task(task)
    dist = named_disturbance(disturbance)
    ctrl = acting if acting is not None else build_controller(controller, 1, checkpoint)
    rows: list[dict] = []
    figures: list = []
    seeds = episode_seeds(seed, first + count)[first:]
    dataset = (TaskDatasetRecorder(record_dataset, task, controller, seed, disturbance)
               if record_dataset is not None else None)
    for k, draws in enumerate(seeds, start=first):
        recorder = _Recorder(record, controller) if record is not None and k == first else None
        acting, on_step, on_reset = ctrl, recorder, None
        if dataset is not None:
            # the scene the episode will draw, from a copy of its generator
            acting = dataset.begin(ctrl, spec.randomization.sample(copy.deepcopy(draws[0]),
                                                                   spec.base))
            on_step, on_reset = _both(recorder, dataset.on_step), dataset.on_reset
        scene, res = spec.episode(acting, draws, on_step=on_step, figures=figures,
                                  disturbance=dist, on_reset=on_reset)
        if recorder is not None:
            recorder.save()
        if dataset is not None:
            dataset.finish(k, scene, res, draws[1])
        rows.append({"episode": k, "outcome": res.outcome, "time": round(res.time, 3),
                     spec.peak_name: round(res.peak, 4), "last_phase": list(res.phases)[-1],
                     **_control_shares(ctrl),
                     "scene": {key: round(v, 4) for key, v in asdict(scene).items()
                               if isinstance(v, float) and getattr(spec.randomization, key, None)}})
        if progress is not None:
            progress(f"episode {k}: {res.outcome} at {res.time:.2f} s "
                     f"({spec.progress.format(res.peak)})")
    return rows, figures


@dataclass(frozen=True)
class TaskSharding:
    """A task run as shards of `episodes_per_shard` episodes on `backend` (default: in this
    process, one episode after the other)."""

    episodes_per_shard: int = 10
    backend: Backend = Backend(workers=1)


def run_task(task: str, controller: str = "wbc", episodes: int = 20, seed: int = 0,
             checkpoint: Path | None = None, record: Path | None = None,
             progress: Callable[[str], None] | None = None,
             sharding: TaskSharding = TaskSharding(), parts: Path | None = None,
             disturbance: str = "nominal", record_dataset: Path | None = None) -> dict:
    """Summary of `episodes` seeded episodes under the named disturbance: success rate, time to
    success, failures by cause, and one row per episode. Sharded runs keep finished shards
    under `parts` (a rerun resumes there; none: a temporary folder); the recorded episode runs
    in this process. `record_dataset`: every episode recorded there (learning.recording), by
    whichever process runs it."""
    from wlm.experiments.evaluate import checkpoint_id

    _check_task(task)
    named_disturbance(disturbance)  # an unknown name stops here, before any episode
    sizes = split(episodes, sharding.episodes_per_shard)
    starts = np.cumsum([0, *sizes[:-1]])
    # a run with a parts folder always goes by shards, so that an interruption keeps them
    inline = (parts is None and sharding.backend.ray is None
              and min(sharding.backend.n_local(), len(sizes)) == 1)
    if inline:
        rows, figures = task_episodes(task, controller, checkpoint, seed, 0, episodes, record,
                                      progress, disturbance, record_dataset)
    else:
        job = {"task": task, "controller": controller, "seed": seed, "episodes": episodes,
               "checkpoint": checkpoint_id(controller, checkpoint),
               "episodes_per_shard": sharding.episodes_per_shard,
               **({"disturbance": disturbance} if disturbance != "nominal" else {})}
        jobs = [(k, (task, controller, checkpoint, seed, int(a), n, None, None, disturbance,
                     record_dataset)) for k, (a, n) in enumerate(zip(starts, sizes))]
        with open_store(parts, job) as store:
            if record is not None and 0 not in store.done():
                store.write(0, task_episodes(*jobs[0][1][:6], record=record, progress=progress,
                                             disturbance=disturbance,
                                             record_dataset=record_dataset))
            results = run_shards(task_episodes, jobs, store, sharding.backend,
                                 progress=progress is not None, desc=f"{task} shards")
        rows = [r for part, _ in results for r in part]
        figures = [f for _, part in results for f in part]
    summary = task_summary(task, controller, seed, rows, figures, record, disturbance)
    if record_dataset is not None:
        summary["record_dataset"] = str(record_dataset)
    return summary


def _control_shares(ctrl) -> dict:
    """A supervisor's share of the episode's steps with the WBC on each layer, and its switches."""
    from wlm.hybrid.supervisor import Supervisor

    if not isinstance(ctrl, Supervisor):
        return {}
    st = ctrl.stats()
    why = sorted(name for name, n in st["trips"].items() if n)
    if st["base_delay_placements"]:
        why.append("delay")
    out = {"base_wbc": round(st.get("base_fallback_fraction", 0.0), 4),
           "arm_wbc": round(st.get("arm_fallback_fraction", 0.0), 4),
           "switches": st["switches_to_fallback"] + st.get("base_to_primary_switches", 0)
           + st.get("base_to_fallback_switches", 0), "switched_by": why}
    ctrl.reset_stats()
    return out


def task_summary(task: str, controller: str, seed: int, rows: list[dict], figures: list,
                 record: Path | None = None, disturbance: str = "nominal") -> dict:
    spec = _check_task(task)
    episodes = len(rows)
    times = [r["time"] for r in rows if r["outcome"] == "success"]
    shares = [r for r in rows if "base_wbc" in r]
    return {
        "task": task, "controller": controller, "episodes": episodes, "seed": seed,
        "disturbance": disturbance,
        **({"base_wbc_share": round(float(np.mean([r["base_wbc"] for r in shares])), 4),
            "arm_wbc_share": round(float(np.mean([r["arm_wbc"] for r in shares])), 4)}
           if shares else {}),
        "criteria": spec.criteria_summary(spec.base),
        "success_rate": len(times) / episodes,
        "time_to_success_mean_s": float(np.mean(times)) if times else None,
        "time_to_success_median_s": float(np.median(times)) if times else None,
        "failures": {cause: sum(r["outcome"] == cause for r in rows) for cause in OUTCOMES[1:]},
        **({"camera": camera_summary(figures)} if spec.camera else {}),
        **({"record": str(record)} if record is not None else {}),
        "rows": rows,
    }


def camera_summary(figures: list) -> dict:
    """The camera loop's figures over a run's episodes (tasks.baton.CameraFigures)."""
    from wlm.sim.camera import CameraConfig
    from wlm.tasks.baton import BatonTaskConfig

    def cm(errors: list[float]) -> dict:
        if not errors:
            return {"n": 0}
        e = 100 * np.asarray(errors)
        return {"n": int(e.size), "median_cm": round(float(np.median(e)), 2),
                "p90_cm": round(float(np.percentile(e, 90)), 2),
                "max_cm": round(float(e.max()), 2)}

    frames = sum(f.frames for f in figures)
    return {
        "rate_hz": CameraConfig().rate, "latency_s": BatonTaskConfig().latency,
        "image_px": [CameraConfig().width, CameraConfig().height], "frames": frames,
        "detected": round(sum(f.detections for f in figures) / max(frames, 1), 4),
        "render_fps_wall": round(float(np.mean([f.render_fps for f in figures])), 1)
        if figures else None,
        "detect_ms_wall": round(float(np.mean([f.detect_ms for f in figures])), 2)
        if figures else None,
        "error_whole_3d": cm([e for f in figures for e in f.whole_errors]),
        "error_cut_horizontal": cm([e for f in figures for e in f.cut_errors]),
    }


def format_task_summary(summary: dict) -> str:
    t = summary["time_to_success_mean_s"]
    dist = summary.get("disturbance", "nominal")
    lines = [f"task {summary['task']}, controller {summary['controller']}, "
             f"{summary['episodes']} episodes (seed {summary['seed']})"
             + (f", disturbance {dist}" if dist != "nominal" else ""),
             f"success rate      {100 * summary['success_rate']:.1f} %",
             "time to success   " + (f"{t:.2f} s mean, {summary['time_to_success_median_s']:.2f}"
                                      " s median" if t is not None else "-"),
             "failures          " + ", ".join(f"{k} {v}" for k, v in summary["failures"].items())]
    if "base_wbc_share" in summary:
        lines.append(f"WBC in charge     base {100 * summary['base_wbc_share']:.0f} %, arm "
                     f"{100 * summary['arm_wbc_share']:.0f} % of the steps")
    if "camera" in summary:
        c = summary["camera"]
        whole, cut = c["error_whole_3d"], c["error_cut_horizontal"]
        lines.append(f"camera            {c['rate_hz']:g} Hz (sim), {c['latency_s'] * 1e3:g} ms "
                     f"latency; rendered {c['render_fps_wall']} frames/s, detection "
                     f"{c['detect_ms_wall']} ms (wall)")
        lines.append("detector error    " + (
            f"whole baton {whole['median_cm']} cm median, {whole['p90_cm']} cm p90 (3-D)"
            if whole["n"] else "whole baton -") + ("; cut off " + (
                f"{cut['median_cm']} cm median (horizontal)" if cut["n"] else "-")))
    if "record" in summary:
        lines.append(f"replay            {summary['record']}")
    return "\n".join(lines)


class _Recorder:
    """Draws every step of one episode into a meshcat animation, saved as offline HTML."""

    def __init__(self, path: Path, in_charge: str):
        self.path, self.in_charge = Path(path), in_charge
        self.meshcat = self.viewer = None

    def __call__(self, world, operator) -> None:
        if self.viewer is None:
            from wlm.hybrid.meshcat_server import start_meshcat
            from wlm.hybrid.viewer import RobotViewer

            self.meshcat = start_meshcat()
            self.viewer = RobotViewer(self.meshcat.vis, world.model)
            self.viewer.start_recording()
        who = "policy" if controller_spec(self.in_charge).uses_policy else "wbc"
        self.viewer.update(world.full_qpos[0], world.commands[0], who,
                           world.signals().arm_contact_force[0])

    def save(self) -> None:
        if self.viewer is None:
            return
        try:
            self.viewer.save_html(self.path)
        finally:
            self.meshcat.close()


def _both(first, second):
    """One on_step callback that calls both (either may be None)."""
    if first is None:
        return second

    def call(world, operator) -> None:
        first(world, operator)
        second(world, operator)

    return call


class TaskDatasetRecorder:
    """`wlm task --record-dataset`: every episode as a recorded episode (learning.recording),
    with the controller's actions and per-layer source, the operator's commands and phase, the
    task's measures per step (tasks.watch) and the episode's outcome, scene and seeds."""

    def __init__(self, folder: Path, task: str, controller: str, seed: int, disturbance: str):
        from wlm.learning.recording import SessionRecorder

        self.task, self.controller = task, controller
        self.recorder = SessionRecorder(folder, {
            "source": "task", "task": task, "controller": controller, "run_seed": seed,
            "disturbance": disturbance})
        self.world, self.inner, self.watch, self.steps = None, None, None, 0
        self.action = None

    def begin(self, ctrl, scene) -> "_RecordingController":
        self.inner = ctrl
        self.watch = TASKS[self.task].make_watch(self.task, scene)
        return _RecordingController(ctrl, self)

    def on_reset(self, world) -> None:
        self.world, self.steps = world, 0
        self.watch.reset()
        self.recorder.start(world)

    def source(self) -> np.ndarray:
        """[12] bool: True where the WBC made the action entry."""
        if isinstance(self.inner, Supervisor):
            return np.asarray(self.inner.source[0], bool)
        return np.full(12, not controller_spec(self.controller).uses_policy)

    def on_step(self, world, operator) -> None:
        self.steps += 1
        t = self.steps * world.control_dt
        holding = operator.phase_name in TASKS[self.task].holding_phases
        readout = self.watch.update(world, t, float(world.gripper_opening[0]), holding)
        measures = {k: v for k, v in readout.items() if k not in ("task", "t", "outcome_t")}
        self.recorder.end_step(world, self.action, self.source(), phase=operator.phase_name,
                               **measures)

    def finish(self, k: int, scene, res: EpisodeResult, world_seed: int) -> None:
        self.recorder.finish(res.outcome, index=k, episode_time_s=res.time, peak=res.peak,
                             phases=json.dumps(res.phases), world_seed=world_seed,
                             scene=json.dumps({"task": self.task, **asdict(scene)}))


class _RecordingController:
    """The controller of a recorded episode: what it acts on is captured before it acts."""

    def __init__(self, inner, rec: TaskDatasetRecorder):
        self._inner, self._rec = inner, rec

    def reset(self, env_ids, state) -> None:
        self._inner.reset(env_ids, state)

    def act(self, obs, state, commands):
        self._rec.recorder.begin_step(self._rec.world)
        action = self._inner.act(obs, state, commands)
        self._rec.action = np.asarray(action, float)[0].copy()
        return action

    def __getattr__(self, name):
        return getattr(self._inner, name)


def teleop_scene(task: str, seed: int = 0):
    """(MuJoCo model, task watch) of `wlm teleop --scene task`: the scene as `wlm task` episode 0
    of `seed` draws it, and what the page shows of the task (tasks.watch)."""
    spec = _check_task(task)
    scene = spec.scene_config(seed)
    return spec.model(scene), spec.make_watch(task, scene)


def teleop_recorder(folder: Path, task: str | None, seed: int, mode: str):
    """The recorder of `wlm teleop --record-dataset`: the session's scene (None: flat ground)
    in every episode's attributes, as `scene_model_of` rebuilds it."""
    from wlm.learning.recording import SessionRecorder

    scene = None
    if task is not None:
        scene = json.dumps({"task": task, **asdict(_check_task(task).scene_config(seed))})
    return SessionRecorder(folder, {"source": "teleop", "run_seed": seed, "mode": mode,
                                    **({"task": task, "scene": scene} if task else {})})


def scene_model_of(scene: dict | None):
    """The MuJoCo model of a recorded episode's scene (`RecordedEpisode.scene`: the task's name
    and its draws; None: flat ground, returned as None)."""
    if not scene:
        return None
    fields = dict(scene)
    spec = _check_task(fields.pop("task"))
    cls = type(spec.base)
    config = cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()})
    return spec.model(config)
