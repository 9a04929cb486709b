"""Safety monitors of the hybrid supervisor: one small class per watched quantity.

Every monitor reads one `MonitorInput` (the batch's observation, state, the state probe's
readings and the primary controller's proposed action) and returns a `MonitorResult`: per
world, `tripped` (the quantity crossed its trip threshold: hand the world to the fallback) and
`clear` (the quantity is back inside its release threshold: safe enough to count towards the
hold time before handing the world back). Trip and release thresholds differ, which gives each monitor its own hysteresis band
on top of the supervisor's hold time.

Units and frames: angles [rad], rates [rad/s], distances [m] (world frame), forces [N]; the arm
joint order is sim.layout's (arm_j1..arm_j6); the observation layout is sim.layout.OBS_SLICES.

The paper's three constraints use learning.rewards' cost functions, so that the supervisor watches
the very quantities the policy was trained to keep small.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from wlm.learning.rewards import arm_centroid_distance_cost, arm_contact_force_cost
from wlm.robot_description import DEFAULT_SPEC, RobotSpec
from wlm.sim.config import CONTROL_DT
from wlm.sim.layout import OBS_SLICES, TORQUE_JOINTS, TORQUE_SLICE
from wlm.sim.state_probe import FingerOpening, ProbeReadings
from wlm.sim.world import WorldState


@dataclass(frozen=True)
class MonitorInput:
    """What every monitor sees at one control step."""

    obs: np.ndarray  # [B, OBS_DIM] sim.layout
    state: WorldState
    readings: ProbeReadings  # masses and contacts of the state (sim.state_probe)
    primary_action: np.ndarray  # [B, 12] the primary controller's proposal this step


@dataclass(frozen=True)
class MonitorResult:
    name: str
    tripped: np.ndarray  # [B] bool: cross the trip threshold now
    clear: np.ndarray  # [B] bool: inside the release threshold (counts towards the hold time)
    value: np.ndarray  # [B] float: the watched quantity, in the monitor's unit
    reason: str  # what tripped, with the value of the first tripped world ("" if none)


# ---- thresholds --------------------------------------------------------------------------------
@dataclass(frozen=True)
class JointLimitConfig:
    # the WBC itself rests j5 on its limit a few percent of the time (measured over the
    # protocol), so the trip margin sits just inside the range
    trip_margin: float = 0.01  # [rad] trip when an arm joint comes closer than this to a limit
    release_margin: float = 0.05  # [rad] clear once every joint is this far from its limits


@dataclass(frozen=True)
class CentroidConfig:
    # learning.p3o's d_k is 0.2 m on average; the WBC stays under 0.10 m over the protocol
    trip_distance: float = 0.25  # [m] arm CoM to base CoM, horizontal, trip above
    release_distance: float = 0.15  # [m]
    horizontal: bool = True  # measure in the ground plane (docs/design.md)


@dataclass(frozen=True)
class ContactForceConfig:
    trip_force: float = 15.0  # [N] sum over arm links of the contact force norm, trip above
    release_force: float = 1.0  # [N]


@dataclass(frozen=True)
class GraspConfig:
    # fingers stopped between closed and open, as a fraction of the stroke clear of both ends
    trip_held: float = 0.1  # trip above: they close on something
    release_held: float = 0.03  # [fraction] clear at or under: fully open or closed on nothing
    # [stroke/s] only fingers slower than this hold: moving ones are opening or closing (after a
    # reset they open from where they were)
    max_speed: float = 0.2


@dataclass(frozen=True)
class TiltConfig:
    # the WBC leans up to 0.2 rad when it accelerates and reaches (protocol, measured) and
    # catches an untrained policy's fall from 0.3 rad (hybrid tests), not from 0.4 rad
    trip_tilt: float = 0.30  # [rad] base z axis from world z (about 17 degrees), trip above
    release_tilt: float = 0.22  # [rad]


@dataclass(frozen=True)
class TiltRateConfig:
    # the WBC stays under 0.6 rad/s after the first 0.2 s of an episode (1.4 rad/s at settling)
    trip_rate: float = 1.5  # [rad/s] roll/pitch rate of the base (body x, y), trip above
    release_rate: float = 0.7  # [rad/s]


@dataclass(frozen=True)
class TrackingConfig:
    # a policy pushed out of the states it was trained on stops tracking the speed command
    # before it tilts far; the WBC recovers such states better (robustness experiment)
    trip_error: float = 0.35  # [m/s] smoothed |forward speed - speed reference|, trip above
    release_error: float = 0.15  # [m/s]
    time_constant: float = 0.2  # [s] of the exponential smoothing
    # the reference follows the vx command at this acceleration, so that a command step is not
    # itself an error (a balancing robot must lean before it can speed up)
    reference_accel: float = 1.0  # [m/s^2]
    control_dt: float = CONTROL_DT  # [s]


@dataclass(frozen=True)
class NoveltyConfig:
    # the policy's observation normaliser holds the mean and std of the states it was trained on;
    # far outside them the policy extrapolates (measured: z up to ~25 at the start of a nominal
    # run, 80-370 in the half second before a policy falls under pushes, payload or latency)
    trip_z: float = 15.0  # smoothed max |obs - mean| / std over the dynamic fields, trip above
    release_z: float = 6.0
    time_constant: float = 0.1  # [s]
    control_dt: float = CONTROL_DT  # [s]
    fields: tuple[str, ...] = ("base_lin_vel_body", "base_ang_vel_body", "projected_gravity_body",
                               "leg_q", "leg_qd", "wheel_qd", "arm_qd")


@dataclass(frozen=True)
class ArmClearanceConfig:
    # the WBC's IK keeps the arm's collision spheres 3 cm off the chassis (wbc.clearance); the
    # network knows no such rule, and handed a low, close target it may press the palm on the
    # body. Tripping 1 cm before contact (not at it) hands the WBC the arm while its IK can still
    # keep the palm off: before the arm guard (learning.arm_guard), over seeds 1-3 (144 episodes
    # a case) falls at 1 kg 1 -> 0, at 1.5 kg 7 -> 6, after a 15 N s push 12 -> 9. With the guard
    # the arm rarely comes that close (the WBC holds it in 0-3.7 % of the suite's steps)
    trip_clearance: float = 0.01  # [m] smallest sphere-to-chassis distance, trip below
    release_clearance: float = 0.03  # [m]


@dataclass(frozen=True)
class WheelSlipConfig:
    # the WBC backs its wheel torque off when a wheel slips (wbc.traction); the policy was
    # trained on friction 1.0 and spins its wheels at 1-3 m/s before it falls on friction 0.5,
    # and taking over from it that late on friction 0.3 the WBC does not always recover. The WBC
    # itself slips < 0.015 m/s on friction 1.0 after the landing, 0.09 m/s (median) on 0.3
    trip_slip: float = 0.25  # [m/s] smoothed largest |rim - hub speed| of the two wheels
    release_slip: float = 0.05  # [m/s]
    time_constant: float = 0.04  # [s]
    # slippery ground does not go away: once the slip has exceeded the release level the monitor
    # stays not clear this long (10 s: the rest of a protocol episode), so a robot that slipped
    # under the WBC is not handed to the policy, and one that slipped under the policy not again
    latch_time: float = 10.0  # [s]
    # the sim sets the robot down at rest with a wheel a few mm up: the landing reads as slip for
    # two control steps (up to 1.8 m/s), which says nothing about the ground
    settle_time: float = 0.1  # [s] after a reset, slip is not watched
    control_dt: float = CONTROL_DT  # [s]


@dataclass(frozen=True)
class CriticConfig:
    """Thresholds in the critic's units: discounted cost returns of learning.p3o (the per-step
    limit d_k corresponds to d_k / (1 - gamma)). Off unless `enabled` (tune them first)."""

    enabled: bool = False
    trip_cost: tuple[float, ...] = (0.5,)  # per constraint (one value broadcasts), trip above
    release_cost: tuple[float, ...] = (0.2,)


@dataclass(frozen=True)
class ActionSanityConfig:
    saturation_fraction: float = 0.98  # a torque at this fraction of its limit counts saturated
    saturation_steps: int = 10  # trip after this many consecutive steps with any saturated torque
    release_steps: int = 0  # clear when saturated for at most this many consecutive steps


@dataclass(frozen=True)
class MonitorConfig:
    """Thresholds of every monitor (one place); `enabled` names the monitors to build."""

    joint_limit: JointLimitConfig = field(default_factory=JointLimitConfig)
    centroid: CentroidConfig = field(default_factory=CentroidConfig)
    contact_force: ContactForceConfig = field(default_factory=ContactForceConfig)
    grasp: GraspConfig = field(default_factory=GraspConfig)
    tilt: TiltConfig = field(default_factory=TiltConfig)
    tilt_rate: TiltRateConfig = field(default_factory=TiltRateConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    novelty: NoveltyConfig = field(default_factory=NoveltyConfig)
    wheel_slip: WheelSlipConfig = field(default_factory=WheelSlipConfig)
    arm_clearance: ArmClearanceConfig = field(default_factory=ArmClearanceConfig)
    critic: CriticConfig = field(default_factory=CriticConfig)
    action_sanity: ActionSanityConfig = field(default_factory=ActionSanityConfig)
    # The shipped policy, trained under domain randomisation, balances at least as well as the WBC
    # under pushes, slip and latency, and much better under latency; a WBC taking over on a
    # balance trip (tilt, tilt rate, slip, tracking, novelty) made the hybrid fall in 21-100 % of
    # the latency episodes where the policy alone fell in 0-2 %. So the WBC takes over the arm on
    # the arm's constraints, which its IK enforces (the paper's constraint monitoring), arm-chassis
    # clearance among them: the policy's palm sags onto the chassis under untold payloads, the
    # WBC keeps it 3 cm off. (With the whole action handed over and a trip at contact, clearance
    # trips preceded every hybrid fall under 1.5 kg or a 40 ms latency, 7 of 96 episodes.)
    # Every monitor stays available by name.
    enabled: tuple[str, ...] = ("joint_limit", "centroid", "contact_force", "arm_clearance",
                                "grasp", "action_sanity")


# ---- monitors ----------------------------------------------------------------------------------
class Monitor(abc.ABC):
    """One watched quantity with a trip and a release threshold.

    covers: what a trip hands to the fallback when the supervisor's `arm_handover` is "arm":
    "arm" for the arm's own constraints (the fallback takes the arm targets, the primary keeps
    balancing), "whole" for everything else (the fallback takes the whole action)."""

    name: str = "monitor"
    covers: str = "whole"
    config_type: type | None = None  # the thresholds' dataclass of a stateless monitor

    def __init__(self, cfg=None):
        self.cfg = cfg if cfg is not None else self.config_type()

    @abc.abstractmethod
    def check(self, inp: MonitorInput) -> MonitorResult:
        """Evaluate the batch at this control step."""

    def reset(self, env_ids: np.ndarray) -> None:  # noqa: B027 - stateless by default
        """Forget the history of the given worlds (stateful monitors override)."""

    def _above(self, value, trip: float, release: float,
               describe: Callable[[float], str]) -> MonitorResult:
        """The common case: trip above `trip`, clear at or below `release`; NaN counts as inf."""
        value = np.where(np.isfinite(value), value, np.inf)
        return self._result(value > trip, value <= release, value, describe)

    def _result(self, tripped, clear, value, describe: Callable[[float], str]) -> MonitorResult:
        tripped = np.asarray(tripped, bool)
        reason = ""
        if tripped.any():
            first = int(np.flatnonzero(tripped)[0])
            reason = f"world {first}: {describe(float(value[first]))}"
        return MonitorResult(self.name, tripped, np.asarray(clear, bool), np.asarray(value, float),
                             reason)


class ThresholdMonitor(Monitor):
    """A stateless monitor of one quantity, `value(inp)` [B], against two levels of its config
    named by `levels` (trip, release): above the trip level trips, at or under the release level
    clears; `below` turns both round (a margin that must stay large). A value that is not finite
    trips. `label`, `unit` and `unit_scale` (display unit per SI unit) word the reason."""

    levels: tuple[str, str] = ("trip", "release")
    below: bool = False
    label, unit, unit_scale = "value", "", 1.0

    @abc.abstractmethod
    def value(self, inp: MonitorInput) -> np.ndarray:
        """[B] the watched quantity [SI units]."""

    def check(self, inp: MonitorInput) -> MonitorResult:
        trip, release = (getattr(self.cfg, f) for f in self.levels)
        side = "below" if self.below else "above"
        k = self.unit_scale

        def describe(v: float) -> str:
            return f"{self.label} {k * v:.3g} {self.unit} (trip {side} {k * trip:.3g} {self.unit})"

        v = np.asarray(self.value(inp), float)
        if not self.below:
            return self._above(v, trip, release, describe)
        v = np.where(np.isfinite(v), v, -np.inf)
        return self._result(v < trip, v >= release, v, describe)


class JointLimitMonitor(ThresholdMonitor):
    """Smallest distance [rad] of any arm joint to its range limits (spec joint ranges)."""

    name, covers, below = "joint_limit", "arm", True
    levels, label, unit = ("trip_margin", "release_margin"), "arm joint from its limit by", "rad"

    def __init__(self, cfg: JointLimitConfig = JointLimitConfig(), spec: RobotSpec = DEFAULT_SPEC):
        self.cfg = cfg
        lo, hi = spec.limits(spec.arm_joints)
        self.lower, self.upper = np.array(lo), np.array(hi)
        self.joint_names = spec.arm_joints

    def margin(self, arm_q: np.ndarray) -> np.ndarray:
        """[B] min over joints of min(q - lower, upper - q) [rad]; negative beyond a limit."""
        return np.minimum(arm_q - self.lower, self.upper - arm_q).min(axis=-1)

    def value(self, inp: MonitorInput) -> np.ndarray:
        return self.margin(inp.obs[:, OBS_SLICES["arm_q"]])


class CentroidDistanceMonitor(ThresholdMonitor):
    """Distance [m] between the arm's and the base's centres of mass (the paper's C_Gripper)."""

    name, config_type, covers = "centroid", CentroidConfig, "arm"
    levels, unit = ("trip_distance", "release_distance"), "m"
    label = "arm centroid off the base's by"

    def value(self, inp: MonitorInput) -> np.ndarray:
        return arm_centroid_distance_cost(inp.readings.arm_com_world, inp.readings.base_com_world,
                                          horizontal=self.cfg.horizontal)


class ContactForceMonitor(ThresholdMonitor):
    """Sum over arm links of the contact force norm [N] (the paper's C_force)."""

    name, config_type, covers = "contact_force", ContactForceConfig, "arm"
    levels, label, unit = ("trip_force", "release_force"), "arm contact force", "N"

    def value(self, inp: MonitorInput) -> np.ndarray:
        return arm_contact_force_cost(inp.readings.arm_contact_force)


class GraspMonitor(ThresholdMonitor):
    """How far the fingers stopped from both ends of their stroke [fraction]: min(opening,
    1 - opening) of their mean opening, read from the state, and 0 while they move. Fingers that
    close on nothing run to their end; fingers that stop partway hold an object, and the arm
    then works against it: the WBC's arm IK, which tracks the grasp in the model, takes the arm
    while the policy keeps balancing."""

    name, config_type, covers = "grasp", GraspConfig, "arm"
    levels, label, unit, unit_scale = ("trip_held", "release_held"), "fingers held open", "%", 100.0

    def __init__(self, cfg: GraspConfig = GraspConfig(), spec: RobotSpec = DEFAULT_SPEC):
        super().__init__(cfg)
        self.opening = FingerOpening(spec=spec)

    def value(self, inp: MonitorInput) -> np.ndarray:
        opening = self.opening(inp.state)
        still = self.opening.speed(inp.state) < self.cfg.max_speed
        return np.where(still, np.minimum(opening, 1.0 - opening), 0.0)


def base_tilt(obs: np.ndarray) -> np.ndarray:
    """[B] angle [rad] between the base z axis and world z, from the projected gravity."""
    g = obs[:, OBS_SLICES["projected_gravity_body"]]
    return np.arccos(np.clip(-g[:, 2] / np.maximum(np.linalg.norm(g, axis=1), 1e-12), -1.0, 1.0))


class TiltMonitor(ThresholdMonitor):
    """Base tilt [rad] from upright."""

    name, config_type = "tilt", TiltConfig
    levels, label, unit, unit_scale = ("trip_tilt", "release_tilt"), "base tilt", "deg", 180 / np.pi

    def value(self, inp: MonitorInput) -> np.ndarray:
        return base_tilt(inp.obs)


class TiltRateMonitor(ThresholdMonitor):
    """Roll/pitch rate [rad/s]: norm of the base angular velocity's body x and y components."""

    name, config_type = "tilt_rate", TiltRateConfig
    levels, label, unit = ("trip_rate", "release_rate"), "base tilt rate", "rad/s"

    def value(self, inp: MonitorInput) -> np.ndarray:
        return np.linalg.norm(inp.obs[:, OBS_SLICES["base_ang_vel_body"]][:, :2], axis=1)


class TrackingMonitor(Monitor):
    """Smoothed forward-speed tracking error [m/s]: |base x velocity (body) - reference|, the
    reference following the vx command at a bounded acceleration."""

    name = "tracking"

    def __init__(self, n_envs: int, cfg: TrackingConfig = TrackingConfig()):
        self.cfg = cfg
        self.alpha = min(1.0, cfg.control_dt / cfg.time_constant)
        self.error = np.zeros(n_envs)
        self.reference = np.zeros(n_envs)
        self.fresh = np.ones(n_envs, dtype=bool)

    def reset(self, env_ids: np.ndarray) -> None:
        self.error[env_ids] = 0.0
        self.fresh[env_ids] = True

    def check(self, inp: MonitorInput) -> MonitorResult:
        speed = inp.obs[:, OBS_SLICES["base_lin_vel_body"]][:, 0]
        cmd = inp.obs[:, OBS_SLICES["cmd_vx"]][:, 0]
        self.reference = np.where(self.fresh, speed, self.reference)
        self.fresh[:] = False
        step = self.cfg.reference_accel * self.cfg.control_dt
        self.reference += np.clip(cmd - self.reference, -step, step)
        raw = np.abs(speed - self.reference)
        raw = np.where(np.isfinite(raw), raw, np.inf)
        self.error += self.alpha * (raw - self.error)
        return self._above(self.error, self.cfg.trip_error, self.cfg.release_error,
                           lambda v: f"speed tracking error {v:.2f} m/s "
                                     f"(trip above {self.cfg.trip_error} m/s)")


class ArmClearanceMonitor(ThresholdMonitor):
    """Smallest distance [m] between the arm's collision spheres and the chassis box (the WBC's
    own clearance model, read from the state: sim.arm_clearance)."""

    name, config_type, covers, below = "arm_clearance", ArmClearanceConfig, "arm", True
    levels, label = ("trip_clearance", "release_clearance"), "arm clearance to the chassis"
    unit, unit_scale = "cm", 100.0

    def value(self, inp: MonitorInput) -> np.ndarray:
        return inp.readings.arm_clearance


class WheelSlipMonitor(Monitor):
    """Smoothed largest wheel slip [m/s]: |rim speed - hub speed|, the worse of the two wheels;
    not clear for `latch_time` after it last exceeded the release level."""

    name = "wheel_slip"

    def __init__(self, n_envs: int, cfg: WheelSlipConfig = WheelSlipConfig()):
        self.cfg = cfg
        self.alpha = min(1.0, cfg.control_dt / cfg.time_constant)
        self.slip_wheels = np.zeros((n_envs, 2))  # signed, smoothed per wheel [m/s]
        self.latch_steps = int(round(cfg.latch_time / cfg.control_dt))
        self.latched = np.zeros(n_envs, dtype=int)  # steps left before it may clear again
        self.settle_steps = int(round(cfg.settle_time / cfg.control_dt))
        self.settling = np.full(n_envs, self.settle_steps)

    def reset(self, env_ids: np.ndarray) -> None:
        self.slip_wheels[env_ids] = 0.0
        self.latched[env_ids] = 0
        self.settling[env_ids] = self.settle_steps

    def check(self, inp: MonitorInput) -> MonitorResult:
        raw = np.asarray(inp.readings.wheel_slip, float)
        raw = np.where(self.settling[:, None] > 0, 0.0, raw)
        self.settling = np.maximum(self.settling - 1, 0)
        # smoothed with its sign, so that zero-mean velocity noise averages out while a wheel
        # that keeps spinning (or skidding) one way stands out
        finite = np.isfinite(raw)
        self.slip_wheels += self.alpha * (np.where(finite, raw, 0.0) - self.slip_wheels)
        value = np.where(finite.all(axis=1), np.abs(self.slip_wheels).max(axis=1), np.inf)
        r = self._above(value, self.cfg.trip_slip, self.cfg.release_slip,
                        lambda v: f"wheel slip {v:.2f} m/s (trip above {self.cfg.trip_slip} m/s)")
        self.latched = np.where(~r.clear, self.latch_steps, np.maximum(self.latched - 1, 0))
        return MonitorResult(r.name, r.tripped, r.clear & (self.latched == 0), r.value, r.reason)


class NoveltyMonitor(Monitor):
    """How far the state lies outside the policy's training distribution: the smoothed largest
    z-score of the dynamic observation fields under the policy's own normaliser statistics."""

    name = "novelty"

    def __init__(self, n_envs: int, mean: np.ndarray, std: np.ndarray,
                 cfg: NoveltyConfig = NoveltyConfig()):
        self.cfg = cfg
        self.idx = np.concatenate([np.arange(OBS_SLICES[f].start, OBS_SLICES[f].stop)
                                   for f in cfg.fields])
        self.mean = np.asarray(mean, float)[self.idx]
        self.std = np.maximum(np.asarray(std, float)[self.idx], 1e-6)
        self.alpha = min(1.0, cfg.control_dt / cfg.time_constant)
        self.z = np.zeros(n_envs)

    def reset(self, env_ids: np.ndarray) -> None:
        self.z[env_ids] = 0.0

    def check(self, inp: MonitorInput) -> MonitorResult:
        raw = np.abs((inp.obs[:, self.idx] - self.mean) / self.std).max(axis=1)
        raw = np.where(np.isfinite(raw), raw, np.inf)
        self.z += self.alpha * (raw - self.z)
        return self._above(self.z, self.cfg.trip_z, self.cfg.release_z,
                           lambda v: f"state novelty z = {v:.1f} (trip above {self.cfg.trip_z})")


class CriticCostMonitor(Monitor):
    """The constraint critic's predicted cost: `predict(obs [B, OBS_DIM]) -> [B, K]`, K constraints.

    `value` is the largest ratio of predicted cost to its trip threshold (1 = at the threshold).
    """

    name = "critic"

    def __init__(self, predict: Callable[[np.ndarray], np.ndarray],
                 cfg: CriticConfig = CriticConfig()):
        self.predict, self.cfg = predict, cfg

    def check(self, inp: MonitorInput) -> MonitorResult:
        cost = np.asarray(self.predict(inp.obs), dtype=float)
        if cost.ndim == 1:
            cost = cost[:, None]
        trip = np.broadcast_to(np.asarray(self.cfg.trip_cost, float), cost.shape[1:])
        release = np.broadcast_to(np.asarray(self.cfg.release_cost, float), cost.shape[1:])
        cost = np.where(np.isfinite(cost), cost, np.inf)
        ratio = (cost / trip).max(axis=1)
        tripped = (cost > trip).any(axis=1)
        clear = (cost <= release).all(axis=1)
        return self._result(tripped, clear, ratio,
                            lambda v: f"constraint critic predicts {v:.2f} x its cost threshold")


class ActionSanityMonitor(Monitor):
    """The primary's proposed action: any NaN/inf trips at once; torques held at their limit for
    `saturation_steps` consecutive steps trip too. `value` is the saturated-step count (inf when
    the action is not finite)."""

    name = "action_sanity"

    def __init__(self, n_envs: int, cfg: ActionSanityConfig = ActionSanityConfig(),
                 spec: RobotSpec = DEFAULT_SPEC):
        self.cfg = cfg
        self.limit = np.array(spec.efforts(TORQUE_JOINTS))  # [Nm]
        self.run = np.zeros(n_envs, dtype=int)  # consecutive saturated steps

    def reset(self, env_ids: np.ndarray) -> None:
        self.run[env_ids] = 0

    def check(self, inp: MonitorInput) -> MonitorResult:
        a = np.asarray(inp.primary_action, dtype=float)
        finite = np.isfinite(a).all(axis=1)
        tau = np.where(np.isfinite(a[:, TORQUE_SLICE]), a[:, TORQUE_SLICE], 0.0)
        saturated = (np.abs(tau) >= self.cfg.saturation_fraction * self.limit).any(axis=1)
        self.run = np.where(saturated, self.run + 1, 0)
        value = np.where(finite, self.run.astype(float), np.inf)
        tripped = ~finite | (self.run >= self.cfg.saturation_steps)
        clear = finite & (self.run <= self.cfg.release_steps)

        def describe(v: float) -> str:
            if not np.isfinite(v):
                return "policy output has NaN/inf"
            return f"policy torque saturated for {int(v)} steps"

        return self._result(tripped, clear, value, describe)


def build_monitors(n_envs: int, cfg: MonitorConfig = MonitorConfig(),
                   critic: Callable[[np.ndarray], np.ndarray] | None = None,
                   spec: RobotSpec = DEFAULT_SPEC,
                   obs_stats: tuple[np.ndarray, np.ndarray] | None = None) -> list[Monitor]:
    """The enabled monitors, plus the critic monitor when a critic is given and the novelty
    monitor when the policy's observation statistics (mean, std) are."""
    makers: dict[str, Callable[[], Monitor]] = {
        "joint_limit": lambda: JointLimitMonitor(cfg.joint_limit, spec),
        "centroid": lambda: CentroidDistanceMonitor(cfg.centroid),
        "contact_force": lambda: ContactForceMonitor(cfg.contact_force),
        "grasp": lambda: GraspMonitor(cfg.grasp, spec),
        "tilt": lambda: TiltMonitor(cfg.tilt),
        "tilt_rate": lambda: TiltRateMonitor(cfg.tilt_rate),
        "tracking": lambda: TrackingMonitor(n_envs, cfg.tracking),
        "wheel_slip": lambda: WheelSlipMonitor(n_envs, cfg.wheel_slip),
        "arm_clearance": lambda: ArmClearanceMonitor(cfg.arm_clearance),
        "action_sanity": lambda: ActionSanityMonitor(n_envs, cfg.action_sanity, spec),
    }
    unknown = set(cfg.enabled) - set(makers) - {"critic", "novelty"}
    if unknown:
        raise ValueError(f"unknown monitors {sorted(unknown)}; known: {sorted(makers)} and critic")
    monitors = [makers[name]() for name in cfg.enabled if name in makers]
    if obs_stats is not None and "novelty" in cfg.enabled:
        monitors.append(NoveltyMonitor(n_envs, *obs_stats, cfg.novelty))
    if critic is not None:
        monitors.append(CriticCostMonitor(critic, cfg.critic))
    return monitors
