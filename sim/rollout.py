"""The closed loop of a batch of worlds: commands, episodes and falls, in one place.

The paper's test (sim.protocol), the cloning and DAgger rollouts (learning.bc) and the expert
data generation (experiments.generate) all drive worlds the same way, and do it through this
module:

    roll = Rollout(world, schedule, falls, episode_steps=250, on_new_episodes=reset_hooks)
    roll.start()
    for t in range(T):
        commands, retarget = roll.advance_commands()   # target walk and jumps, redrawn speeds
        obs, state = world.observe(), world.state()
        action = ...                                    # the caller's controller(s)
        step = roll.step(action)                        # physics, falls, episode ends, restarts

What differs between the loops stays with the caller: the controller, disturbances and
perception, what is recorded. Command draws follow one order (target jumps, then the walk, then
speeds), so that a run is the same whichever loop drives it.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from .falls import FallCriteria
from .layout import CMD_DIM, CMD_GRIPPER_POS, CMD_GRIPPER_ROTVEC, CMD_VX, CMD_WZ
from .world import BatchedWorld, Signals


def control_steps(seconds: float, control_dt: float) -> int:
    """The whole control steps [>= 1] nearest to a period of `seconds` [s]."""
    return max(1, int(round(seconds / control_dt)))


def sample_velocity_commands(rng: np.random.Generator, n: int, vx_range: tuple[float, float],
                             wz_range: tuple[float, float], still_fraction: float = 0.0,
                             turn_fraction: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(vx [n] [m/s], wz [n] [rad/s]) for `n` new episodes.

    vx ~ U(vx_range) and wz ~ U(wz_range); then a share `still_fraction` of the episodes stands
    still (both zero) and a share `turn_fraction` turns on the spot (vx = 0, wz kept). Uniform
    draws alone almost never give vx = 0 with a yaw rate, one of the paper's three test cases: a
    clone trained without them drifts backwards there at about 6 cm/s. A share of 0 draws
    nothing, so the stream of the other draws is unchanged."""
    for name, f in (("still_fraction", still_fraction), ("turn_fraction", turn_fraction)):
        if not 0.0 <= f <= 1.0:
            raise ValueError(f"{name} must lie in [0, 1], got {f}")
    vx = rng.uniform(*vx_range, n)
    wz = rng.uniform(*wz_range, n)
    if still_fraction > 0:
        still = rng.random(n) < still_fraction
        vx[still], wz[still] = 0.0, 0.0
    if turn_fraction > 0:
        vx[rng.random(n) < turn_fraction] = 0.0
    return vx, wz


class TargetGenerator:
    """Gripper targets in a box (arm frame, sim.layout): uniform draws, a clipped random walk.

    box_center, box_size [m] (full extents); walk_step [m]: std of the per-step walk."""

    def __init__(self, box_center, box_size, walk_step: float, n: int, rng: np.random.Generator):
        self.n, self.rng, self.walk_step = n, rng, walk_step
        self.center, self.half = np.array(box_center, float), 0.5 * np.array(box_size, float)

    def sample(self, n: int | None = None) -> np.ndarray:
        return self.center + self.rng.uniform(-self.half, self.half, (n or self.n, 3))

    def first(self, ids: np.ndarray) -> np.ndarray:
        """[len(ids), 3] the first targets of episodes starting in worlds `ids`."""
        return self.sample(len(ids))

    def walk(self, targets: np.ndarray) -> np.ndarray:
        step = self.walk_step * self.rng.standard_normal(targets.shape)
        return np.clip(targets + step, self.center - self.half, self.center + self.half)


@dataclass(frozen=True)
class OrientationDraws:
    """Gripper orientation commands beyond the ready pose's: the nominal grasp orientation turned
    in its own frame (z along the approach, y across the fingers) by x-y-z Euler angles [rad]
    drawn uniform in `low`..`high`; a share `nominal_fraction` of the draws keeps the nominal
    orientation. The command turns towards each draw at `rate` [rad/s] (None: it jumps), as an
    operator turns the hand; an episode starts from the nominal orientation, where the robot
    resets. The defaults span what the tasks' operators command: the door's grasp rolls the
    wrist by about 1.55 rad about the approach and pitches it up to 1.1 rad, the fan's twist
    turns it 0.9 rad at 1 rad/s, the baton's look pose pitches it -0.7..0.2 rad.
    max_angle [rad]: draws whose yaw-frame rotation vector would turn by more are drawn again.
    The observation carries orientations as rotation vectors, which flip to the opposite side
    at pi; the nominal grasp already turns by 2.54 rad, so without the bound some 3 % of draws
    would sit where a hand a few hundredths of a radian off shows the network another input."""

    low: tuple[float, float, float] = (-0.6, -1.2, -1.7)
    high: tuple[float, float, float] = (0.3, 0.4, 1.7)
    nominal_fraction: float = 0.3
    rate: float | None = 1.0
    max_angle: float = 2.95

    def __post_init__(self) -> None:
        if len(self.low) != 3 or len(self.high) != 3 or any(
                lo > hi for lo, hi in zip(self.low, self.high)):
            raise ValueError(f"OrientationDraws: low and high must be 3 angles each with "
                             f"low <= high, got {self.low} and {self.high}")
        if not 0.0 <= self.nominal_fraction <= 1.0:
            raise ValueError(f"OrientationDraws.nominal_fraction must lie in [0, 1], got "
                             f"{self.nominal_fraction}")
        if not 0.0 < self.max_angle <= np.pi:
            raise ValueError(f"OrientationDraws.max_angle must lie in (0, pi], got "
                             f"{self.max_angle}")
        if self.rate is not None and not self.rate > 0:
            raise ValueError(f"OrientationDraws.rate must be > 0 rad/s or None, got {self.rate}")

    def generator(self, nominal_rotvec: np.ndarray, n: int, control_dt: float,
                  rng: np.random.Generator) -> "OrientationGenerator":
        return OrientationGenerator(self, nominal_rotvec, n, control_dt, rng)


def orientation_generator(draws: OrientationDraws | None, world: BatchedWorld,
                          rng: np.random.Generator) -> "OrientationGenerator | None":
    """The draws' generator for every world of `world`, from its ready pose's grasp orientation
    (None: no draws)."""
    if draws is None:
        return None
    return draws.generator(world.nominal_commands()[CMD_GRIPPER_ROTVEC], world.n_envs,
                           world.control_dt, rng)


class OrientationGenerator:
    """Draws of `OrientationDraws` for `n` worlds, as the command's yaw-frame rotation vectors:
    `draw(ids)` draws fresh goals, `command(rotvec)` turns the commands towards them."""

    def __init__(self, draws: OrientationDraws, nominal_rotvec: np.ndarray, n: int,
                 control_dt: float, rng: np.random.Generator):
        self.draws, self.rng = draws, rng
        self.nominal_rotvec = np.asarray(nominal_rotvec, float)
        self.nominal = Rotation.from_rotvec(self.nominal_rotvec)
        self.goals = np.tile(self.nominal_rotvec, (n, 1))
        self.step = None if draws.rate is None else draws.rate * control_dt  # [rad] per step

    def sample(self, n: int) -> np.ndarray:
        d = self.draws
        out = np.tile(self.nominal_rotvec, (n, 1))
        turned = np.flatnonzero(self.rng.random(n) >= d.nominal_fraction)
        while turned.size:
            angles = self.rng.uniform(d.low, d.high, (turned.size, 3))
            out[turned] = (self.nominal * Rotation.from_euler("xyz", angles)).as_rotvec()
            turned = turned[np.linalg.norm(out[turned], axis=1) > d.max_angle]
        return out

    def draw(self, ids: np.ndarray) -> None:
        self.goals[ids] = self.sample(len(ids))

    def command(self, rotvec: np.ndarray) -> np.ndarray:
        """[B, 3] the commands `rotvec` one control step nearer their goals; a command within
        one step of its goal becomes the goal itself, and from then on costs nothing."""
        if self.step is None:
            return self.goals.copy()
        out = self.goals.copy()
        moving = np.flatnonzero((rotvec != self.goals).any(axis=1))
        if moving.size:
            current = Rotation.from_rotvec(rotvec[moving])
            goal = Rotation.from_rotvec(self.goals[moving])
            delta = (goal * current.inv()).as_rotvec()
            angle = np.linalg.norm(delta, axis=1)
            far = angle > self.step
            turned = Rotation.from_rotvec(delta[far] * (self.step / angle[far, None]))
            out[moving[far]] = (turned * current[far]).as_rotvec()
        return out


TASK_STREAMS_FORMAT = 1  # version of the library file's layout


@dataclass(frozen=True)
class TaskStreams:
    """Episodes that replay the command streams the task operators (tasks) issued, instead
    of the caller's draws: the approach, the reach to a grasp pose with its orientation, the hand
    held still while the base moves, the door's pull while backing up, the knob's twist, the
    baton chase. A library file (`CommandStreams`, built by `python -m wlm.experiments.task_commands`
    or by `wlm bc` when missing) holds them; the commands are relative to the robot (sim.layout:
    speeds, arm-frame target, yaw-frame rotation vector), so they replay in any world, the
    plain one included (without the object's contact forces).

    path: the library (.npz). share: of the episodes that play a stream, drawn per episode; the
    others keep the caller's schedule and its distribution (the player draws from the caller's
    generator, so their draws are not the same as without streams). tasks: the library's tasks drawn
    from, each equally likely (empty: all). A stream starts at a random step, so that an
    episode shorter than the task sees any of its phases; past its end the last command holds.
    catch_up_speed [m/s], catch_up_rate [rad/s]: the robot resets at its ready pose while a
    stream entered midway may command a hand 0.3 m and 2 rad away; the command moves there at
    most this fast (None: it jumps), as the paper's orientation draws turn at 1 rad/s, and is
    the stream's own once within a step of it (the operators slew at 0.25 m/s and 1 rad/s, so
    it stays so). gripper: the stream's gripper opening is applied too.
    episodes_per_task, seed: the task episodes the library is harvested from (seeds of
    `wlm task`), so that a missing library is regenerated the same."""

    path: str = "runs/task_commands.npz"
    share: float = 0.0
    tasks: tuple[str, ...] = ()
    catch_up_speed: float | None = 0.5
    catch_up_rate: float | None = 2.0
    gripper: bool = True
    episodes_per_task: int = 16
    seed: int = 1000  # apart from the seeds the task figures are measured on

    def __post_init__(self) -> None:
        if not 0.0 <= self.share <= 1.0:
            raise ValueError(f"TaskStreams.share must lie in [0, 1], got {self.share}")
        for name in ("catch_up_speed", "catch_up_rate"):
            v = getattr(self, name)
            if v is not None and not v > 0:
                raise ValueError(f"TaskStreams.{name} must be > 0 or None, got {v}")
        if self.episodes_per_task < 1:
            raise ValueError(f"TaskStreams.episodes_per_task must be >= 1, got "
                             f"{self.episodes_per_task}")
        if self.seed < 0:
            raise ValueError(f"TaskStreams.seed must be >= 0, got {self.seed}")
        if not str(self.path).endswith(".npz"):
            raise ValueError(f"TaskStreams.path must name a .npz file, got {self.path!r}")

    @property
    def enabled(self) -> bool:
        return self.share > 0


class StreamLibraryError(ValueError):
    """A task-command library that is missing, unreadable or does not fit the world."""


@dataclass
class CommandStreams:
    """The library: one stream per harvested task episode, all concatenated.

    commands [N, CMD_DIM] float32 (sim.layout's command vector, one row per control step),
    gripper [N] float32 (opening in [0, 1]), starts [E + 1] (stream e is rows starts[e] ..
    starts[e + 1] - 1), task [E] (its task's name), control_dt [s] of the rows, meta (how it
    was made: seed, episodes, controller, outcomes)."""

    commands: np.ndarray
    gripper: np.ndarray
    starts: np.ndarray
    task: np.ndarray
    control_dt: float
    meta: dict

    def __post_init__(self) -> None:
        n, e = len(self.commands), len(self.task)
        if self.commands.ndim != 2 or self.commands.shape[1] != CMD_DIM:
            raise StreamLibraryError(f"task-command streams: commands must be [N, {CMD_DIM}], "
                                     f"got {self.commands.shape}")
        if self.gripper.shape != (n,) or self.starts.shape != (e + 1,) or e == 0:
            raise StreamLibraryError(f"task-command streams: {n} command rows, gripper "
                                     f"{self.gripper.shape}, starts {self.starts.shape} and "
                                     f"{e} streams do not fit together")
        if self.starts[0] != 0 or self.starts[-1] != n or (np.diff(self.starts) < 1).any():
            raise StreamLibraryError("task-command streams: starts must rise from 0 to the "
                                     "row count, every stream at least one row long")
        if not (np.isfinite(self.commands).all() and np.isfinite(self.gripper).all()):
            raise StreamLibraryError("task-command streams contain NaN or inf")

    @property
    def lengths(self) -> np.ndarray:
        return np.diff(self.starts)

    def stream(self, e: int) -> tuple[np.ndarray, np.ndarray]:
        """(commands [T, CMD_DIM], gripper [T]) of stream e."""
        a, b = self.starts[e], self.starts[e + 1]
        return self.commands[a:b], self.gripper[a:b]

    def arrays(self) -> dict[str, np.ndarray]:
        """What the .npz file holds."""
        return {"commands": self.commands.astype(np.float32),
                "gripper": self.gripper.astype(np.float32),
                "starts": self.starts.astype(np.int64), "task": self.task.astype(str),
                "control_dt": np.float64(self.control_dt),
                "format": np.int64(TASK_STREAMS_FORMAT), "meta": np.array(json.dumps(self.meta))}

    @classmethod
    def load(cls, path: str | Path) -> "CommandStreams":
        path = Path(path)
        if not path.is_file():
            raise StreamLibraryError(f"no task-command library at {path} (build it with "
                                     f"`python -m wlm.experiments.task_commands -o {path}`)")
        try:
            with np.load(path, allow_pickle=False) as f:
                data = {k: f[k] for k in f.files}
        except (OSError, ValueError) as exc:
            raise StreamLibraryError(f"{path}: not a task-command library ({exc})") from None
        missing = {"commands", "gripper", "starts", "task", "control_dt", "format",
                   "meta"} - set(data)
        if missing:
            raise StreamLibraryError(f"{path}: not a task-command library (lacks "
                                     f"{', '.join(sorted(missing))})")
        if int(data["format"]) != TASK_STREAMS_FORMAT:
            raise StreamLibraryError(f"{path}: library format {int(data['format'])}, this code "
                                     f"reads {TASK_STREAMS_FORMAT}: rebuild it")
        return cls(data["commands"], data["gripper"], data["starts"], data["task"].astype(str),
                   float(data["control_dt"]), json.loads(str(data["meta"])))


class StreamPlayer:
    """`TaskStreams` for `n` worlds: per episode start, a share of them draws a stream (task,
    episode, first step) and plays it from there; the rest are left to the caller's schedule.

    playing [n] bool, stream [n] and offset [n]: what each world plays; opening [n]: its
    gripper opening this step (where playing). window_steps: the caller's episode length, so
    that the first step is drawn where the whole episode fits in the stream where it can."""

    def __init__(self, cfg: TaskStreams, library: CommandStreams, nominal: np.ndarray, n: int,
                 control_dt: float, window_steps: int, rng: np.random.Generator):
        if abs(library.control_dt - control_dt) > 1e-9:
            raise StreamLibraryError(f"{cfg.path}: streams of {library.control_dt} s steps; "
                                     f"this world steps {control_dt} s")
        names = sorted(set(library.task.tolist()))
        tasks = tuple(cfg.tasks) or tuple(names)
        unknown = [t for t in tasks if t not in names]
        if unknown:
            raise StreamLibraryError(f"{cfg.path} holds no streams of {', '.join(unknown)}; "
                                     f"it has {', '.join(names)}")
        self.cfg, self.lib, self.rng = cfg, library, rng
        self.by_task = [np.flatnonzero(library.task == t) for t in tasks]
        self.tasks = tasks
        self.nominal = np.asarray(nominal, float)
        self.window = max(1, int(window_steps))
        self.playing = np.zeros(n, dtype=bool)
        self.stream = np.zeros(n, dtype=np.int64)
        self.offset = np.zeros(n, dtype=np.int64)
        self.opening = np.full(n, np.nan)
        self.pos_step = None if cfg.catch_up_speed is None else cfg.catch_up_speed * control_dt
        self.rot_step = None if cfg.catch_up_rate is None else cfg.catch_up_rate * control_dt

    def start(self, commands: np.ndarray, ids: np.ndarray) -> None:
        """After the caller's schedule drew the starting commands of worlds `ids`: a share of
        them plays a stream from now on (from the ready pose's gripper command, caught up)."""
        ids = np.asarray(ids, dtype=np.int64)
        was = ids[self.playing[ids]]
        if was.size:  # the caller's schedule may leave the orientation as it found it
            commands[was, CMD_GRIPPER_ROTVEC] = self.nominal[CMD_GRIPPER_ROTVEC]
        plays = self.rng.random(len(ids)) < self.cfg.share
        self.playing[ids] = plays
        self.opening[ids] = np.nan
        new = ids[plays]
        if not new.size:
            return
        task = self.rng.integers(len(self.by_task), size=new.size)
        pick = self.rng.random(new.size)
        for j, w in enumerate(new):
            streams = self.by_task[task[j]]
            self.stream[w] = streams[int(pick[j] * len(streams))]
        room = np.maximum(self.lib.lengths[self.stream[new]] - self.window, 0)
        self.offset[new] = (self.rng.random(new.size) * (room + 1)).astype(np.int64)
        commands[new, CMD_GRIPPER_POS] = self.nominal[CMD_GRIPPER_POS]
        commands[new, CMD_GRIPPER_ROTVEC] = self.nominal[CMD_GRIPPER_ROTVEC]
        self._play(commands, new, np.zeros(new.size, dtype=np.int64))

    def advance(self, commands: np.ndarray, ep_step: np.ndarray) -> None:
        """The playing worlds' commands of their episode step `ep_step`, in place."""
        w = np.flatnonzero(self.playing)
        if w.size:
            self._play(commands, w, np.asarray(ep_step)[w])

    def rows(self, worlds: np.ndarray, ep_step: np.ndarray) -> np.ndarray:
        """[len(worlds)] library rows that worlds play at episode step `ep_step` (the last one
        held past the stream's end)."""
        s = self.stream[worlds]
        k = np.minimum(self.offset[worlds] + ep_step, self.lib.lengths[s] - 1)
        return self.lib.starts[s] + k

    def _play(self, commands: np.ndarray, w: np.ndarray, ep_step: np.ndarray) -> None:
        r = self.rows(w, ep_step)
        goal = self.lib.commands[r].astype(np.float64)
        commands[w, CMD_VX], commands[w, CMD_WZ] = goal[:, CMD_VX], goal[:, CMD_WZ]
        commands[w, CMD_GRIPPER_POS] = _move_towards(commands[w, CMD_GRIPPER_POS],
                                                     goal[:, CMD_GRIPPER_POS], self.pos_step)
        commands[w, CMD_GRIPPER_ROTVEC] = _turn_towards(
            commands[w, CMD_GRIPPER_ROTVEC], goal[:, CMD_GRIPPER_ROTVEC], self.rot_step)
        self.opening[w] = self.lib.gripper[r]

    def state_dict(self) -> dict:
        return {"playing": self.playing.copy(), "stream": self.stream.copy(),
                "offset": self.offset.copy(), "opening": self.opening.copy()}

    def load_state_dict(self, state: dict) -> None:
        for k in ("playing", "stream", "offset", "opening"):
            getattr(self, k)[:] = state[k]


def _move_towards(p: np.ndarray, goal: np.ndarray, step: float | None) -> np.ndarray:
    """[B, 3] points `p` at most `step` [m] nearer `goal` (None, or within a step: the goal)."""
    if step is None:
        return goal.copy()
    d = goal - p
    dist = np.linalg.norm(d, axis=1, keepdims=True)
    far = dist[:, 0] > step
    out = goal.copy()
    out[far] = p[far] + d[far] * (step / dist[far])
    return out


def _turn_towards(rotvec: np.ndarray, goal: np.ndarray, step: float | None) -> np.ndarray:
    """[B, 3] rotation vectors turned at most `step` [rad] towards `goal` (None, or within a
    step: the goal)."""
    out = goal.copy()
    if step is None:
        return out
    current, target = Rotation.from_rotvec(rotvec), Rotation.from_rotvec(goal)
    delta = (target * current.inv()).as_rotvec()
    angle = np.linalg.norm(delta, axis=1)
    far = np.flatnonzero(angle > step)
    if far.size:
        turned = Rotation.from_rotvec(delta[far] * (step / angle[far, None]))
        out[far] = (turned * current[far]).as_rotvec()
    return out


def stream_player(cfg: TaskStreams | None, world: BatchedWorld, rng: np.random.Generator,
                  window_steps: int) -> StreamPlayer | None:
    """The player of `cfg` for every world of `world` (None: none asked for, nothing drawn)."""
    if cfg is None or not cfg.enabled:
        return None
    return StreamPlayer(cfg, CommandStreams.load(cfg.path), world.nominal_commands(),
                        world.n_envs, world.control_dt, window_steps, rng)


@dataclass
class CommandSchedule:
    """How each world's commands evolve over its episode.

    targets: the gripper targets; `targets.first(ids)` starts an episode, then a fresh one
    every `retarget_steps` steps of it with a random walk in between (None: the first target
    holds for the whole episode). velocities(ids) -> (vx, wz) for worlds starting an episode
    (and, when `velocity_steps` is set, for every world each `velocity_steps` steps).
    orientations: gripper orientations drawn with each fresh target (None: the orientation
    commands are left as they are, the ready pose's; nothing is drawn, so the other draws'
    stream is unchanged).
    streams: task-command streams that a share of the episodes plays instead (StreamPlayer:
    the draws above are still made for every episode, then overridden where a stream plays;
    None: none, and nothing more is drawn)."""

    targets: TargetGenerator
    retarget_steps: int | None
    velocities: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
    velocity_steps: int | None = None
    orientations: OrientationGenerator | None = None
    streams: StreamPlayer | None = None

    def __post_init__(self):
        if any(n is not None and n < 1 for n in (self.retarget_steps, self.velocity_steps)):
            raise ValueError("retarget_steps and velocity_steps must be >= 1 control step")

    def start(self, commands: np.ndarray, ids: np.ndarray) -> None:
        """Commands of worlds starting an episode: their velocities, then a first target."""
        commands[ids, CMD_VX], commands[ids, CMD_WZ] = self.velocities(ids)
        commands[ids, CMD_GRIPPER_POS] = self.targets.first(ids)
        if self.orientations is not None:  # from the orientation the robot resets in
            self.orientations.draw(ids)
            commands[ids, CMD_GRIPPER_ROTVEC] = self.orientations.nominal_rotvec
        if self.streams is not None:
            self.streams.start(commands, ids)

    def advance(self, commands: np.ndarray, ep_step: np.ndarray) -> np.ndarray:
        """The commands of this step in place; returns [B] bool: a fresh target (step 0 counts,
        the episode's first target)."""
        running = ep_step > 0
        if self.retarget_steps is None:  # the first target holds
            retarget = ~running
        else:
            retarget = ep_step % self.retarget_steps == 0
            if running.any():
                p = commands[:, CMD_GRIPPER_POS]
                moved = np.where(retarget[:, None], self.targets.sample(), self.targets.walk(p))
                commands[:, CMD_GRIPPER_POS] = np.where(running[:, None], moved, p)
                if self.orientations is not None:
                    turn = np.flatnonzero(running & retarget)
                    if turn.size:
                        self.orientations.draw(turn)
        if self.orientations is not None:
            commands[:, CMD_GRIPPER_ROTVEC] = self.orientations.command(
                commands[:, CMD_GRIPPER_ROTVEC])
        if self.velocity_steps is not None:
            redraw = np.flatnonzero(running & (ep_step % self.velocity_steps == 0))
            if redraw.size:
                commands[redraw, CMD_VX], commands[redraw, CMD_WZ] = self.velocities(redraw)
        if self.streams is not None:
            self.streams.advance(commands, ep_step)
        return retarget

    def apply_gripper(self, world: BatchedWorld) -> None:
        """The playing streams' gripper openings on `world` (the other worlds keep theirs)."""
        s = self.streams
        if s is None or not s.cfg.gripper or not s.playing.any():
            return
        opening = world.gripper_opening
        opening[s.playing] = s.opening[s.playing]
        world.set_gripper(opening)


@dataclass
class StepResult:
    obs: np.ndarray  # [B, OBS_DIM] observation after the step (before any restart)
    signals: Signals  # of the state after the step
    fell: np.ndarray  # [B] bool: fell at this step
    ended: np.ndarray  # world ids whose episode ended at this step (restarted when episodic)


class Rollout:
    """Episodes of a batch of worlds under a caller's controller.

    episode_steps: an episode ends after this many steps or at a fall, and the world starts a
    new one (None: one episode per world for the whole run; a fallen world keeps stepping).
    on_new_episodes(ids): called after the worlds `ids` were reset with fresh commands (reset
    the controllers, randomisation, recorders there)."""

    def __init__(self, world: BatchedWorld, schedule: CommandSchedule,
                 falls: FallCriteria | None = None, episode_steps: int | None = None,
                 on_new_episodes: Callable[[np.ndarray], None] | None = None):
        self.world, self.schedule = world, schedule
        self.falls = falls or FallCriteria()
        self.episode_steps = episode_steps
        self.on_new_episodes = on_new_episodes
        n = world.n_envs
        nominal = world.nominal_commands()  # the ready pose's grasp orientation stays
        self.commands = np.array(np.broadcast_to(nominal, (n, len(nominal))), dtype=np.float64)
        self.ep_step = np.zeros(n, dtype=np.int64)
        self.episode = np.zeros(n, dtype=np.int64)  # episode number of each world's current one
        self.fallen = np.zeros(n, dtype=bool)  # in the current episode
        self.episodes_started = 0

    def start(self) -> np.ndarray:
        """First episode of every world; returns the observations."""
        return self._new_episodes(np.arange(self.world.n_envs))

    def _new_episodes(self, ids: np.ndarray) -> np.ndarray:
        self.schedule.start(self.commands, ids)
        self.world.set_commands(self.commands[ids], ids)
        obs = self.world.reset(ids)
        self.ep_step[ids] = 0
        self.fallen[ids] = False
        self.episode[ids] = self.episodes_started + np.arange(len(ids))
        self.episodes_started += len(ids)
        if self.on_new_episodes is not None:
            self.on_new_episodes(ids)
        return obs

    def advance_commands(self) -> tuple[np.ndarray, np.ndarray]:
        """(commands [B, 8], retarget [B] bool) of this step, set on the world."""
        retarget = self.schedule.advance(self.commands, self.ep_step)
        self.world.set_commands(self.commands)
        self.schedule.apply_gripper(self.world)
        return self.commands.copy(), retarget

    def step(self, action: np.ndarray) -> StepResult:
        obs = self.world.step(np.asarray(action, dtype=np.float64))
        sig = self.world.signals()
        fell = self.falls.fallen(sig) & ~self.fallen
        self.fallen |= fell
        self.ep_step += 1
        if self.episode_steps is None:
            ended = np.zeros(0, dtype=int)
        else:
            ended = np.flatnonzero(fell | (self.ep_step >= self.episode_steps))
            if ended.size:
                self._new_episodes(ended)
        return StepResult(obs, sig, fell, ended)
