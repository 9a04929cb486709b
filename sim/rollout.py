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

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .falls import FallCriteria
from .layout import CMD_GRIPPER_POS, CMD_GRIPPER_ROTVEC, CMD_VX, CMD_WZ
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


@dataclass
class CommandSchedule:
    """How each world's commands evolve over its episode.

    targets: the gripper targets; `targets.first(ids)` starts an episode, then a fresh one
    every `retarget_steps` steps of it with a random walk in between (None: the first target
    holds for the whole episode). velocities(ids) -> (vx, wz) for worlds starting an episode
    (and, when `velocity_steps` is set, for every world each `velocity_steps` steps).
    orientations: gripper orientations drawn with each fresh target (None: the orientation
    commands are left as they are, the ready pose's; nothing is drawn, so the other draws'
    stream is unchanged)."""

    targets: TargetGenerator
    retarget_steps: int | None
    velocities: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
    velocity_steps: int | None = None
    orientations: OrientationGenerator | None = None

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
        return retarget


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
