"""The relay-baton chase: the gripper camera's loop, a tracker of the baton, the operator's
phases, and the task's criteria.

The camera renders every 1 / `CameraConfig.rate` s of simulated time; each frame's detection
(tasks.baton_detector) reaches the operator `latency` later, as the frame's time and the
baton's position seen. A constant-velocity tracker (an alpha-beta filter in the world frame)
smooths them and predicts the baton at any time, so the operator acts on the camera alone: it
never reads the baton's true position. Its own pose comes from the world's signals.

Phases, in order (`PHASES`):
    chase   arm in a look pose (gripper level ahead, pitched down, camera forward), drive
            towards the predicted baton until it is at the arm's standoff, matching its pace
    reach   open fingers before the baton along the approach, then in onto its axis, the
            target leading the baton by its predicted motion; the base keeps pace
    grasp   close the fingers on it, still keeping pace
    hold    keep the hand with the baton and the base at pace

Success (`BatonCriteria`): within 15 s, the baton is held for 1 s without a break while it
still moves: both fingers touch it, the grasp point is within 3 cm of its axis, and it moves at
2 cm/s or more. Failures as every task's (tasks.episode): fell, constraint tripped, dropped
(the grasp point 4 cm off the baton's axis while the operator holds it), timed out.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from wlm.sim.camera import CameraConfig, GripperCamera
from wlm.sim.disturbances import NOMINAL, Disturbance
from wlm.sim.protocol import Controller
from wlm.sim.scenes.baton import (BATON_POS_SENSOR, BATON_QUAT_SENSOR, SWAY_JOINT, TOUCH_SENSORS,
                            TRACK_JOINT, BatonConfig, baton_axis, off_axis)
from wlm.sim.world import BatchedWorld
from . import episode
from .baton_detector import DetectorConfig, detect
from .episode import EpisodeResult, TaskCriteria, failure
from .operator import (ApproachConfig, HandPhase, Phase, PhaseOperator, Reading, pitched_grasp,
                       robot_reading, wrap)

HOLDING = ("hold",)
CLOSED = ("grasp", "hold")  # the fingers close on the baton or hold it


@dataclass(frozen=True)
class BatonCriteria(TaskCriteria):
    time_limit: float = 15.0  # [s]
    hold_time: float = 1.0  # [s] held without a break
    touch_force: float = 0.2  # [N] each finger on it at least
    grasp_distance: float = 0.03  # [m] grasp point to the baton's axis at most
    moving_speed: float = 0.02  # [m/s] the baton still moves


@dataclass(frozen=True)
class BatonTaskConfig(ApproachConfig):
    """The operator's gains and thresholds (the approach's in ApproachConfig)."""

    approach_speed: float = 0.5  # [m/s] at most, chasing
    look_target: tuple[float, float, float] = (0.25, 0.0, 0.18)  # [m] arm frame
    look_pitch: float = 0.3  # [rad] the camera's pitch down while chasing
    look_settle: float = 1.0  # [s] detections count from then on
    grasp_pitch: float = 0.5  # [rad] the approach's pitch down at the grasp
    reach_window: float = 0.06  # [m] baton this near the standoff spot: reach
    pregrasp_distance: float = 0.08  # [m] before the baton along the approach
    lead: float = 0.05  # [s] the arm's target runs this far ahead of the predicted baton
    grasp_depth: float = -0.01  # [m] the grasp point short of the baton's axis along the approach
    latency: float = 0.04  # [s] a frame's detection reaches the operator this late
    stale: float = 0.5  # [s] a track without a detection this long is lost
    grasp_time: float = 0.5  # [s] fingers closing
    reach_timeout: float = 2.0  # [s] per reach step


class BatonTracker:
    """An alpha-beta filter of the baton's position [m] and velocity [m/s] (world)."""

    def __init__(self, alpha: float = 0.5, beta: float = 0.1, gate: float = 0.15):
        """gate [m]: a detection this far from the prediction is an outlier (after the
        first few)."""
        self.alpha, self.beta, self.gate = alpha, beta, gate
        self.t: float | None = None
        self.p = np.zeros(3)
        self.v = np.zeros(3)
        self.count = 0

    def update(self, t: float, p: np.ndarray, whole: bool = True) -> bool:
        """Fold in a detection at frame time t [s]; False if it was gated out. `whole`: the
        whole baton was in view; else its height is not (the visible part's centre is not the
        baton's) and only the horizontal position counts."""
        if self.t is None:
            self.t, self.p, self.count = t, np.asarray(p, float).copy(), 1
            return True
        dt = max(t - self.t, 1e-6)
        pred = self.p + self.v * dt
        r = np.asarray(p, float) - pred
        if not whole:
            r[2] = 0.0
        if self.count >= 3 and np.linalg.norm(r) > self.gate:
            return False
        self.p = pred + self.alpha * r
        self.v = self.v + (self.beta / dt) * r
        self.v[2] = 0.0  # the runner holds it at one height
        self.t, self.count = t, self.count + 1
        return True

    def predict(self, t: float) -> np.ndarray:
        return self.p + self.v * (t - self.t)


class CameraLoop:
    """Renders and detects at the camera's rate; a detection is delivered `latency` later.
    Counts frames and the wall time spent rendering and detecting."""

    def __init__(self, camera: GripperCamera, baton: BatonConfig, latency: float,
                 detector: DetectorConfig | None = None):
        self.camera, self.baton, self.latency = camera, baton, latency
        self.detector = detector or DetectorConfig()
        self.period = 1.0 / camera.cfg.rate
        self.next_frame = 0.0
        self.pending: deque = deque()
        self.frames = self.detections = 0
        self.render_wall = self.detect_wall = 0.0
        # (frame time [s], whole baton seen, error [m] to the true centre, horizontal error [m])
        self.errors: list[tuple[float, bool, float, float]] = []

    def tick(self, world: BatchedWorld, t: float) -> list[tuple[float, np.ndarray, bool]]:
        """(frame time, position, whole baton seen) of the detections delivered at time t
        [s]."""
        if t + 1e-9 >= self.next_frame:
            self.next_frame += self.period
            t0 = time.perf_counter()
            image = self.camera.render(world.full_qpos[0])
            t1 = time.perf_counter()
            pos, rot = self.camera.pose()
            det = detect(image, self.camera, pos, rot, self.baton.radius, self.baton.length,
                         self.detector)
            self.render_wall += t1 - t0
            self.detect_wall += time.perf_counter() - t1
            self.frames += 1
            if det is not None:
                self.detections += 1
                e = det.position - world.scene_sensor(BATON_POS_SENSOR)[0]
                self.errors.append((t, det.by_length, float(np.linalg.norm(e)),
                                    float(np.linalg.norm(e[:2]))))
                self.pending.append((t + self.latency, t, det.position, det.by_length))
        out = []
        while self.pending and self.pending[0][0] <= t + 1e-9:
            out.append(self.pending.popleft()[1:])
        return out


@dataclass
class BatonReading(Reading):
    gripper_pos_world: np.ndarray = field(default_factory=lambda: np.zeros(3))  # [m]
    # (frame time [s], position [3] world, whole baton seen) delivered at this step
    detections: list = field(default_factory=list)


class Chase(HandPhase):
    name = "chase"

    def step(self, r):
        op, c = self.op, self.op.cfg
        self.slew_hand(np.array(c.look_target), pitched_grasp(r.base_yaw, c.look_pitch))
        ahead, lateral, vx, wz = op.keep_pace(r)
        cmd = op.command(vx, wz, self.target, op.rotvec(self.rotation.as_matrix(), r), 1.0)
        ready = (op.tracking(r) and abs(ahead) < c.reach_window
                 and abs(lateral) < c.reach_window and self.elapsed(r) > 0.5)
        return cmd, "reach" if ready else None


class Reach(HandPhase):
    """Before the baton along the approach (fingers open either side of it), then in."""

    name = "reach"

    def begin(self, r):
        super().begin(r)
        self.stage, self.stage_start = 0, r.t

    def step(self, r):
        op, c = self.op, self.op.cfg
        if op.tracker.t is None:  # the track went stale and was dropped: find the baton again
            hold = op.command(0.0, 0.0, self.target, op.rotvec(self.rotation.as_matrix(), r), 1.0)
            return hold, "chase"
        R = op.grasp_frame(r)
        depth = -c.pregrasp_distance if self.stage == 0 else c.grasp_depth
        goal = op.to_arm(op.baton_at(r.t + c.lead) + depth * R[:, 2], r)
        self.slew_hand(goal, R, speed=c.target_speed + op.pace())
        _, _, vx, wz = op.keep_pace(r)
        cmd = op.command(vx, wz, self.target, op.rotvec(self.rotation.as_matrix(), r), 1.0)
        err = float(np.linalg.norm(r.gripper_pos_arm - goal))
        if err < c.reach_tolerance or r.t - self.stage_start > c.reach_timeout:
            if self.stage == 1:
                return cmd, "grasp"
            self.stage, self.stage_start = 1, r.t
        return cmd, None


class Grasp(Phase):
    name = "grasp"

    def step(self, r):
        op, c = self.op, self.op.cfg
        _, _, vx, wz = op.keep_pace(r)
        R = op.grasp_frame(r)
        target = op.to_arm(op.baton_at(r.t + c.lead), r)
        cmd = op.command(vx, wz, target, op.rotvec(R, r), 0.0)
        return cmd, "hold" if self.elapsed(r) > c.grasp_time else None


class Hold(Phase):
    name = "hold"

    def step(self, r):
        op, c = self.op, self.op.cfg
        _, _, vx, wz = op.keep_pace(r)
        target = op.to_arm(op.baton_at(r.t + c.lead), r)
        return op.command(vx, wz, target, op.rotvec(op.grasp_frame(r), r), 0.0), None


PHASES: tuple[type[Phase], ...] = (Chase, Reach, Grasp, Hold)


class BatonOperator(PhaseOperator):
    """The chase's phase machine for one world, on the camera's detections alone."""

    def __init__(self, world: BatchedWorld, cfg: BatonTaskConfig | None = None):
        super().__init__(PHASES, world, cfg or BatonTaskConfig())
        self.tracker = BatonTracker()
        self.grasp_yaw: float | None = None

    def __call__(self, r: BatonReading):
        c, tr = self.cfg, self.tracker
        if self.phase_name in CLOSED:
            # the baton is in the hand, too near the camera to be seen whole: it is where the
            # grasp point is, and moves on at the pace the camera saw
            tr.p, tr.t = r.gripper_pos_world.copy(), r.t
        else:
            if tr.t is not None and r.t - tr.t > c.stale:
                self.tracker = tr = BatonTracker()  # lost: a fresh track on the next detection
            # none while the camera still swings up from the ready pose into the look pose
            if r.t >= c.look_settle:
                for t_frame, p, whole in r.detections:
                    tr.update(t_frame, p, whole)
        return super().__call__(r)

    def tracking(self, r: Reading) -> bool:
        tr = self.tracker
        return tr.t is not None and tr.count >= 3 and r.t - tr.t < self.cfg.stale

    def baton_at(self, t: float) -> np.ndarray:
        return self.tracker.predict(t)

    def pace(self) -> float:
        """[m/s] the baton's predicted horizontal speed."""
        return float(np.linalg.norm(self.tracker.v[:2]))

    def grasp_frame(self, r: Reading) -> np.ndarray:
        """The grasp's orientation (world): approaching along the robot's heading, pitched
        down, fingers closing horizontally across the upright baton."""
        return pitched_grasp(r.base_yaw, self.cfg.grasp_pitch)

    def keep_pace(self, r: Reading) -> tuple[float, float, float, float]:
        """(arm-frame x to go to the standoff [m], arm-frame y of the baton [m], vx, wz): turn
        towards the predicted baton and drive so that it sits at the standoff, with its own
        forward speed as feed-forward. Stand still while nothing is tracked."""
        c = self.cfg
        if not self.tracking(r):
            return math.inf, math.inf, 0.0, 0.0
        b = self.to_arm(self.baton_at(r.t), r)
        ahead, lateral = float(b[0] - c.standoff), float(b[1])
        heading = np.array([math.cos(r.base_yaw), math.sin(r.base_yaw), 0.0])
        feed = float(self.tracker.v @ heading)
        vx = float(np.clip(feed + c.approach_gain * ahead, -c.approach_speed, c.approach_speed))
        bearing = math.atan2(lateral, max(float(b[0]), 0.1))
        wz = float(np.clip(c.heading_gain * wrap(bearing), -c.yaw_rate_max, c.yaw_rate_max))
        return ahead, lateral, vx, wz


def baton_speed(world: BatchedWorld, i: int = 0) -> float:
    """[m/s] the baton's speed (its runner's pace and sway)."""
    return float(math.hypot(world.object_qvel(TRACK_JOINT)[i], world.object_qvel(SWAY_JOINT)[i]))


class Judge:
    """The outcome after each step; keeps the time the current unbroken hold began."""

    def __init__(self, baton: BatonConfig, criteria: BatonCriteria):
        self.baton, self.criteria = baton, criteria
        self.held_since: float | None = None
        self.longest_hold = 0.0  # [s]

    def off_axis(self, world: BatchedWorld, i: int = 0) -> float:
        centre = world.scene_sensor(BATON_POS_SENSOR)[i]
        axis = baton_axis(world.scene_sensor(BATON_QUAT_SENSOR)[i])
        return off_axis(world.signals().gripper_pos_world[i], centre, axis,
                        self.baton.half_length)

    def held(self, world: BatchedWorld, i: int = 0) -> bool:
        c = self.criteria
        touch = [float(world.scene_sensor(name)[i, 0]) for name in TOUCH_SENSORS]
        return (min(touch) >= c.touch_force and self.off_axis(world, i) <= c.grasp_distance
                and baton_speed(world, i) >= c.moving_speed)

    def __call__(self, world: BatchedWorld, t: float, holding: bool, i: int = 0) -> str | None:
        c = self.criteria
        if self.held(world, i):
            self.held_since = t if self.held_since is None else self.held_since
            self.longest_hold = max(self.longest_hold, t - self.held_since)
            if t - self.held_since >= c.hold_time - 1e-9:
                return "success"
        else:
            self.held_since = None
        if holding and self.off_axis(world, i) > c.drop_distance:
            return "dropped"
        return failure(world, c, t, None, i)


@dataclass
class CameraFigures:
    """One episode's camera loop. The errors are of the detections the tracker took in (from
    `look_settle` until the fingers close): of the whole baton's 3-D, of a cut-off one's
    horizontal (its height is not used)."""

    frames: int
    detections: int
    render_fps: float  # [1/s] frames rendered per wall-clock second
    detect_ms: float  # [ms] wall time per detection
    whole_errors: list[float]  # [m]
    cut_errors: list[float]  # [m]


def run_episode(controller: Controller, baton: BatonConfig, seed: int = 0,
                cfg: BatonTaskConfig | None = None, criteria: BatonCriteria | None = None,
                camera: CameraConfig | None = None, on_step=None,
                figures: list | None = None, disturbance: Disturbance = NOMINAL,
                on_reset=None) -> EpisodeResult:
    """One baton episode in a fresh one-world scene (tasks.episode.run_episode); its peak
    is the longest unbroken hold [s]. The camera's figures are appended to `figures`."""
    from wlm.sim.scenes.baton import baton_model

    cfg = cfg or BatonTaskConfig()
    criteria = criteria or BatonCriteria()
    camera = camera or CameraConfig()
    model = baton_model(baton, camera)
    loop = CameraLoop(GripperCamera(model, camera), baton, cfg.latency)
    judge = Judge(baton, criteria)

    def read(world, t):
        return BatonReading(**robot_reading(world, t), detections=loop.tick(world, t),
                            gripper_pos_world=world.signals().gripper_pos_world[0].copy())

    try:
        res = episode.run_episode(
            controller, model, lambda world: BatonOperator(world, cfg), read,
            lambda world, t, op: judge(world, t, op.phase_name in HOLDING),
            lambda world: judge.longest_hold, seed, on_step, disturbance, on_reset)
    finally:
        loop.camera.close()
    res.peak = judge.longest_hold  # the judge's last word comes after the step's progress
    if figures is not None:
        closed = min([res.phases[p] for p in CLOSED if p in res.phases], default=math.inf)
        used = [e for e in loop.errors if cfg.look_settle <= e[0] < closed]
        figures.append(CameraFigures(loop.frames, loop.detections,
                                     loop.frames / max(loop.render_wall, 1e-9),
                                     1e3 * loop.detect_wall / max(loop.frames, 1),
                                     [e[2] for e in used if e[1]],
                                     [e[3] for e in used if not e[1]]))
    return res
