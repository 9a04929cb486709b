"""Recorded sessions: the episodes a person drove (`wlm teleop --record-dataset DIR`) or a
scripted operator did (`wlm task T --record-dataset DIR`), as training data for `wlm bc --data`.

Format: one robomimic-layout HDF5 file per episode, `DIR/episode_<k>.h5` (k counts on from the
files already there), written by `learning.dataset.write_demo_file` at a temporary name and
renamed once the episode has ended, so a killed session keeps every finished episode and never
leaves a half-written one under that name. (A Minari dataset is one folder written when the
whole dataset is known; an episode a file is what survives a kill.) Each file reads with
`learning.dataset.read_demos` and robomimic alike; `/data/demo_0` holds the usual fields
(obs, next_obs, actions, rewards, dones, states, costs, commands, reward_terms: rewards and
costs by the env's own code, `learning.reward_tracker.RewardTracker`, started right after the
reset) and, beside them:

    actions              float64 here (not float32), so that the episode replays bit for bit
    gripper_opening      [T] the commanded opening in [0, 1]
    wbc_source           [T, 12] bool: True where the WBC supplied the action entry (the
                         hybrid supervisor's per-layer `Supervisor.source`; all True for the
                         WBC, all False for the policy)
    world_init/<key>     the world's snapshot right after the reset (`MujocoWorld.state_dict`)
    step/<name>          [T] per-step extras: the task's measures (tasks.watch), the
                         operator's phase, the mode, whether the step was assisted; strings
                         are stored as indices into the attribute `names` of their dataset
    attrs                outcome (the task's criteria, or "undecided"), scene (the task and
                         its draws, JSON), episode, source ("teleop" or "task"), ...

Actions are physical (6 torques [Nm], 6 arm targets [rad]), observations in sim.layout units
(the true state's, what the env's rewards are computed on).
"""

from __future__ import annotations

import json
import os
import re
import secrets
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import h5py
import numpy as np

from wlm.robot_description import DEFAULT_SPEC
from wlm.sim.layout import ACTION_DIM, ACTION_NAMES, OBS_FIELDS

from .dataset import DatasetError, Demo, env_args, read_demos, write_demo_file
from .reward_tracker import RewardTracker
from .rewards import RewardConfig

RECORDING_LAYOUT = "wlm-recording-1"
_EPISODE = re.compile(r"^episode_(\d+)\.h5$")


class RecordingError(DatasetError):
    """A recording folder that cannot be written or read."""


def episode_files(folder: Path | str) -> list[Path]:
    """The finished episode files of a recording folder, in episode order."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := _EPISODE.match(p.name))]
    return [p for _, p in sorted(found)]


def is_recording(path: Path | str) -> bool:
    return bool(episode_files(path))


def check_folder(folder: Path | str) -> Path:
    """`folder` made (if need be) and writable, else a RecordingError saying why."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise RecordingError(f"cannot record into {folder}: it is a file; give a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        # per process: shards of one `wlm task` run record into the same folder side by side
        probe = folder / f".write-test-{os.getpid()}-{secrets.token_hex(4)}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise RecordingError(f"cannot record into {folder}: {exc.strerror or exc}; give a "
                             "folder you can write") from None
    return folder


@dataclass
class _Episode:
    attrs: dict
    world_init: dict[str, np.ndarray]
    rows: dict[str, list] = field(default_factory=dict)
    terms: dict[str, list] = field(default_factory=dict)
    extras: dict[str, list] = field(default_factory=dict)
    pending: dict | None = None  # begin_step's capture, until end_step

    @property
    def steps(self) -> int:
        return len(self.rows.get("actions", ()))


class SessionRecorder:
    """Records the episodes of one session, one world (world 0), into `folder`.

    Per episode: `start(world, **attrs)` right after the reset; per step `begin_step(world)`
    once the commands and the opening are set and before the controller acts (what it acts on),
    then `end_step(world, action, source, **extras)` after `world.step`; `finish(outcome,
    **attrs)` writes the episode (none without steps). `session_attrs` go into every file."""

    def __init__(self, folder: Path | str, session_attrs: dict | None = None,
                 rewards: RewardConfig | None = None):
        self.folder = check_folder(folder)
        self.session_attrs = dict(session_attrs or {})
        self.reward_config = rewards
        files = episode_files(self.folder)
        self.next_index = int(_EPISODE.match(files[-1].name).group(1)) + 1 if files else 0
        self.written: list[Path] = []
        self._ep: _Episode | None = None
        self._tracker: RewardTracker | None = None

    @property
    def recording(self) -> bool:
        return self._ep is not None

    def start(self, world, **attrs) -> None:
        if self._ep is not None:
            raise RuntimeError("finish() the episode in flight before start()")
        if self._tracker is None:
            self._tracker = RewardTracker(1, world.control_dt, self.reward_config)
        self._tracker.reset(world, np.arange(1))
        self._ep = _Episode(attrs, {k: np.array(v) for k, v in world.state_dict().items()})

    def begin_step(self, world) -> None:
        ep = self._require()
        state = world.state()
        ep.pending = {"obs": world.observe()[0], "commands": world.commands[0],
                      "states": np.concatenate([state.qpos[0], state.qvel[0]]),
                      "gripper_opening": float(world.gripper_opening[0])}

    def end_step(self, world, action: np.ndarray, source: np.ndarray, **extras) -> None:
        ep = self._require()
        if ep.pending is None:
            raise RuntimeError("end_step() without begin_step()")
        next_obs = world.observe()
        reward, terms, costs = self._tracker.step(world, next_obs)
        row = {**ep.pending, "next_obs": next_obs[0],
               "actions": np.asarray(action, float).reshape(ACTION_DIM),
               "wbc_source": np.broadcast_to(np.asarray(source, bool), (ACTION_DIM,)).copy(),
               "rewards": float(reward[0]), "costs": np.asarray(costs[0], float)}
        ep.pending = None
        for key, value in row.items():
            ep.rows.setdefault(key, []).append(value)
        for name, value in terms.items():
            ep.terms.setdefault(name, []).append(float(np.asarray(value)[0]))
        for name, value in extras.items():
            column = ep.extras.setdefault(name, [])
            column.extend([None] * (ep.steps - 1 - len(column)))  # an extra that came late
            column.append(value)

    def discard(self) -> None:
        """Drop the episode in flight without writing it."""
        self._ep = None

    def finish(self, outcome: str, index: int | None = None, **attrs) -> Path | None:
        """Write the episode in flight (atomically) as episode `index` (default: the next
        number) and return its file; None without steps."""
        ep, self._ep = self._ep, None
        if ep is None or ep.steps == 0:
            return None
        if index is not None:
            self.next_index = index
        path = self.folder / f"episode_{self.next_index:05d}.h5"
        rows = {k: np.stack(v) for k, v in ep.rows.items()}
        dones = np.zeros(ep.steps, dtype=bool)
        dones[-1] = True
        demo = Demo(obs=rows["obs"], next_obs=rows["next_obs"], actions=rows["actions"],
                    rewards=rows["rewards"], costs=rows["costs"], commands=rows["commands"],
                    dones=dones, states=rows["states"],
                    reward_terms={k: np.asarray(v) for k, v in ep.terms.items()})
        file_attrs = {**_base_attrs(), **self.session_attrs, **ep.attrs, **attrs,
                      "outcome": outcome, "episode": self.next_index}

        def extra(group: h5py.Group, k: int) -> None:
            group.create_dataset("gripper_opening", data=rows["gripper_opening"])
            group.create_dataset("wbc_source", data=rows["wbc_source"])
            init = group.create_group("world_init")
            for key, value in ep.world_init.items():
                init.create_dataset(key, data=value)
            step = group.create_group("step")
            for name, column in ep.extras.items():
                column = column + [None] * (ep.steps - len(column))
                _write_extra(step, name, column)

        write_demo_file(path, [demo], file_attrs, action_dtype=np.float64, extra=extra)
        self.next_index += 1
        self.written.append(path)
        return path

    def _require(self) -> _Episode:
        if self._ep is None:
            raise RuntimeError("start() an episode first")
        return self._ep


def _write_extra(group: h5py.Group, name: str, column: list) -> None:
    """One per-step extra: numbers and booleans as they are (None: NaN or False), strings as
    indices into the dataset's `names` attribute (None: -1)."""
    kinds = {type(v) for v in column if v is not None}
    if kinds and kinds <= {str}:
        names = sorted({v for v in column if v is not None})
        data = np.array([names.index(v) if v is not None else -1 for v in column], np.int16)
        ds = group.create_dataset(name, data=data)
        ds.attrs["names"] = json.dumps(names)
    elif kinds and kinds <= {bool, np.bool_}:
        group.create_dataset(name, data=np.array([bool(v) for v in column]))
    else:
        group.create_dataset(name, data=np.array(
            [np.nan if v is None else float(v) for v in column], np.float64))


def _base_attrs() -> dict:
    from .env import ENV_ID

    return {"spec_hash": DEFAULT_SPEC.hash(), "layout": RECORDING_LAYOUT,
            "env_args": env_args(ENV_ID, {}),
            "action_units": "6 joint torques [Nm] then 6 arm joint position targets [rad]",
            "obs_fields": json.dumps([f.name for f in OBS_FIELDS]),
            "action_names": json.dumps(list(ACTION_NAMES))}


# ---- reading --------------------------------------------------------------------------------
@dataclass
class RecordedEpisode:
    path: Path
    demo: Demo
    attrs: dict
    gripper_opening: np.ndarray  # [T]
    wbc_source: np.ndarray  # [T, 12] bool
    world_init: dict[str, np.ndarray]
    step: dict[str, np.ndarray]  # per-step extras; strings decoded to object arrays

    def __len__(self) -> int:
        return len(self.demo)

    @property
    def outcome(self) -> str:
        return str(self.attrs.get("outcome", "undecided"))

    @property
    def scene(self) -> dict | None:
        raw = self.attrs.get("scene")
        return json.loads(raw) if isinstance(raw, str) else raw


def read_episode(path: Path | str) -> RecordedEpisode:
    path = Path(path)
    demos, attrs = read_demos(path, DEFAULT_SPEC.hash())
    if attrs.get("layout") != RECORDING_LAYOUT or len(demos) != 1:
        raise RecordingError(f"{path} is not an episode of a recorded session")
    with h5py.File(path, "r") as f:
        g = f["data/demo_0"]
        steps = {}
        for name, ds in g["step"].items():
            values = ds[()]
            if "names" in ds.attrs:
                names = json.loads(ds.attrs["names"])
                values = np.array([names[i] if i >= 0 else None for i in values], object)
            steps[name] = values
        return RecordedEpisode(path, demos[0], attrs, g["gripper_opening"][()],
                               g["wbc_source"][()].astype(bool),
                               {k: v[()] for k, v in g["world_init"].items()}, steps)


def read_recording(folder: Path | str) -> list[RecordedEpisode]:
    """Every finished episode of a recording folder, in order."""
    files = episode_files(folder)
    if not files:
        raise RecordingError(f"no recorded episodes in {folder} (record some with `wlm task "
                             "... --record-dataset` or `wlm teleop --record-dataset`)")
    return [read_episode(p) for p in files]


# ---- replay and relabelling -----------------------------------------------------------------
def replay(episode: RecordedEpisode, model=None, rewards: RewardConfig | None = None) -> dict:
    """The episode's actions played open-loop in a fresh world of `model` (the recorded scene's;
    None: flat ground) from its recorded initial state, with its commands and gripper
    openings: {"next_obs" [T, 48], "states" [T, nq + nv] (before each step), "rewards" [T],
    "costs" [T, 3]} scored by the env's reward code."""
    from wlm.sim import SimConfig, make_world

    d = episode.demo
    with make_world(SimConfig(n_envs=1, n_threads=1), model=model) as world:
        world.load_state_dict(episode.world_init)
        tracker = RewardTracker(1, world.control_dt, rewards)
        tracker.reset(world, np.arange(1))
        out = {k: [] for k in ("next_obs", "states", "rewards", "costs")}
        for t in range(len(d)):
            world.set_commands(np.asarray(d.commands[t], float)[None])
            world.set_gripper(np.array([episode.gripper_opening[t]]))
            s = world.state()
            out["states"].append(np.concatenate([s.qpos[0], s.qvel[0]]))
            obs = world.step(np.asarray(d.actions[t], float)[None])
            reward, _, costs = tracker.step(world, obs)
            out["next_obs"].append(obs[0])
            out["rewards"].append(float(reward[0]))
            out["costs"].append(costs[0])
    return {k: np.stack(v) if k != "rewards" else np.array(v) for k, v in out.items()}


def expert_labels(episode: RecordedEpisode, expert, world) -> np.ndarray:
    """[T, 12] physical: the recorded action where the WBC supplied it, elsewhere the expert's
    (`expert`: a one-world WBC, sim.protocol.Controller) on the recorded states, commands and
    observations in order, so that its filters follow the episode. `world`: a one-world world
    of the robot (flat ground serves any scene: the robot's state alone is set on it) that
    turns the recorded MuJoCo state into both conventions."""
    d, source = episode.demo, episode.wbc_source
    if source.all():
        return np.asarray(d.actions, float)
    nq = world.state().qpos.shape[1]
    labels = np.empty((len(d), ACTION_DIM))
    for t in range(len(d)):
        world.set_state(d.states[t, None, :nq], d.states[t, None, nq:])
        state = world.state()
        if t == 0:
            expert.reset(np.arange(1), state)
        labels[t] = expert.act(np.asarray(d.obs[t], float)[None], state,
                               np.asarray(d.commands[t], float)[None])[0]
    return np.where(source, d.actions, labels)


def recording_transitions(folders: list[Path | str], expert_factory: Callable[[int], Any] | None,
                          echo: Callable[[str], None] = print):
    """`learning.bc.Transitions` of every episode of the recording folders, the labels by
    `expert_labels` (the expert built once, `expert_factory(1)`, when some step needs it)."""
    from wlm.sim import SimConfig, make_world

    from .bc import Transitions

    episodes = [e for folder in folders for e in read_recording(folder)]
    needs = [e for e in episodes if not e.wbc_source.all()]
    if needs and expert_factory is None:
        raise RecordingError("relabelling recorded steps needs the WBC expert")
    obs, actions, demo = [], [], []
    world = make_world(SimConfig(n_envs=1, n_threads=1)) if needs else None
    expert = expert_factory(1) if needs else None
    try:
        for k, e in enumerate(episodes):
            obs.append(np.asarray(e.demo.obs, np.float32))
            actions.append(expert_labels(e, expert, world).astype(np.float32))
            demo.append(np.full(len(e), k))
    finally:
        if world is not None:
            world.close()
    relabelled = sum(int((~e.wbc_source).any(axis=1).sum()) for e in needs)
    echo(f"recordings: {len(episodes)} episodes, {sum(len(e) for e in episodes)} steps "
         f"({relabelled} relabelled by the WBC)")
    return Transitions(np.concatenate(obs), np.concatenate(actions),
                       np.concatenate(demo)).finite()
