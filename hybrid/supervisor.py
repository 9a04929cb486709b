"""The hybrid supervisor: each layer of the action from the controller that is better at it
(`SupervisorConfig.competence`, hybrid.competence: the WBC's arm, its balance unless a control
delay is measured, then the policy's), and the WBC wherever a monitor trips. With
`competence=None` the primary drives wherever no monitor has tripped.

Per world, every control step (50 Hz):

1. the primary acts on the whole batch; the fallback never wakes stale: a WBC (which can
   `take_over` and step some worlds alone, `act_rows`) takes over a world from its measured
   state at the step it is handed it (integrators, IK target, warm starts, balance gains) and
   is stepped only in the worlds it drives, which gives the actions of one taken over in every
   idle world and stepped everywhere each step, for much less (0.08-0.11 against
   0.66-0.87 ms per world-step, 16 worlds); any other fallback is reset in every idle world and
   stepped everywhere (`track_inactive_fallback`);
2. every monitor checks the state and the primary's proposal (`hybrid.monitors`);
3. a world on the primary whose monitors trip goes to the fallback at once; a world on the
   fallback returns to the primary once every monitor has read *clear* (inside its release
   threshold) for `hold_time` seconds in a row (hysteresis: trip and release thresholds differ,
   and the hold time must pass); a relapse soon after a return doubles that world's hold time;
4. bumpless switching: at a switch the difference between the last output and the new
   controller's action becomes an offset that is added to the new action and shrinks by at most
   `max_torque_step` [Nm] (torques) and `max_arm_step` [rad] (arm targets) per step, so the
   switch itself moves no output by more than those bounds in one step;
5. arm-only handover (`arm_handover="arm"`, the default): when only monitors of the arm's
   constraints trip (joint limit, centroid, contact force, clearance: `Monitor.covers`), the
   fallback takes the arm targets and the primary keeps the wheel and leg torques, so a policy
   that balances better than the WBC (latency, pushes) keeps balancing while the WBC's IK brings
   the arm back inside its constraints; a trip of any other monitor while there hands the
   fallback the whole action.

Every switch is logged (`events`) with its cause; `stats()` gives counters for the metrics.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Callable

import numpy as np

from wlm.sim.config import CONTROL_DT
from wlm.learning.arm_guard import ArmChassisGuard, ArmGuardConfig
from wlm.sim.layout import ACTION_DIM, ARM_SLICE, OBS_SLICES, TORQUE_SLICE
from wlm.sim.protocol import Controller
from wlm.sim.state_probe import ProbeReadings, StateProbe
from wlm.sim.world import WorldState

from .competence import CompetenceArbiter, CompetenceConfig
from .monitors import Monitor, MonitorInput, MonitorResult
from .state_prediction import DelayedStatePredictor

PRIMARY, FALLBACK = 0, 1
CONTROLLER_NAMES = ("primary", "fallback")


@dataclass(frozen=True)
class SupervisorConfig:
    control_dt: float = CONTROL_DT  # [s] control period
    hold_time: float = 1.0  # [s] every monitor clear this long before returning to the primary
    # back-off: a trip within `relapse_window` of a return doubles that world's hold time (up to
    # `max_hold_time`), so a primary that keeps failing gets control back ever more rarely
    relapse_window: float = 2.0  # [s]
    max_hold_time: float = 16.0  # [s]
    max_torque_step: float = 3.0  # [Nm] per step: bound on the switch-induced torque change
    max_arm_step: float = 0.05  # [rad] per step: bound on the switch-induced arm target change
    max_events: int = 10_000  # switch events kept in memory (counters keep counting)
    # the policy trained under domain randomisation is the better balancer under latency, pushes
    # and combined disturbances (robustness experiment: the WBC falls in every episode with a
    # 40 ms latency, the policy in none), so the policy drives from the reset on
    start_on: int = PRIMARY  # controller in charge after reset
    # what the fallback takes when only arm monitors trip: "arm" (its arm targets; the primary
    # keeps balancing) or "whole" (the whole action)
    arm_handover: str = "arm"
    # re-initialise the idle fallback from the state (at its takeover, or every step)
    track_inactive_fallback: bool = True
    # the chassis guard on whatever arm targets go out (the policy's or the WBC's: the WBC's IK
    # keeps its targets clear but not the droop of an arm under a load); None: off
    arm_guard: ArmGuardConfig | None = ArmGuardConfig()
    # per layer, the controller that is better at it where no monitor has tripped
    # (hybrid.competence: the WBC's arm and balance, the policy's balance under a measured
    # actuation delay); None: the primary drives wherever no monitor has tripped
    competence: CompetenceConfig | None = field(default_factory=CompetenceConfig)

    def __post_init__(self):
        if self.hold_time < 0 or self.control_dt <= 0:
            raise ValueError("hold_time must be >= 0 and control_dt > 0")
        if self.max_torque_step <= 0 or self.max_arm_step <= 0:
            raise ValueError("the switch bounds max_torque_step and max_arm_step must be > 0")
        if self.arm_handover not in ("arm", "whole"):
            raise ValueError(f"arm_handover must be 'arm' or 'whole', not {self.arm_handover!r}")

    @property
    def hold_steps(self) -> int:
        return int(np.ceil(self.hold_time / self.control_dt - 1e-9))

    def steps(self, seconds: float) -> int:
        return int(np.ceil(seconds / self.control_dt - 1e-9))


@dataclass(frozen=True)
class SwitchEvent:
    step: int  # supervisor step count since construction
    time: float  # [s] simulated time of the world
    env: int
    to: str  # "primary" or "fallback"
    cause: str  # tripped monitors with their values, "hold time passed", or "forced"


class BumplessBlender:
    """Offsets that carry the last output across a switch and decay at a bounded rate."""

    def __init__(self, n_envs: int, max_torque_step: float, max_arm_step: float):
        self.step_bound = np.zeros(ACTION_DIM)
        self.step_bound[TORQUE_SLICE] = max_torque_step
        self.step_bound[ARM_SLICE] = max_arm_step
        self.offset = np.zeros((n_envs, ACTION_DIM))
        self.last = np.full((n_envs, ACTION_DIM), np.nan)  # nan: no output yet

    def reset(self, env_ids: np.ndarray) -> None:
        self.offset[env_ids] = 0.0
        self.last[env_ids] = np.nan

    def switch(self, env_ids: np.ndarray, new_action: np.ndarray,
               columns: np.ndarray | None = None) -> None:
        """Worlds that change controller this step: the jump to absorb is last - new, in the
        action entries `columns` ([len(env_ids), ACTION_DIM] bool; None: all) that change source."""
        env_ids = np.asarray(env_ids, dtype=int)
        cols = np.ones((len(env_ids), ACTION_DIM), bool) if columns is None else columns
        have = np.isfinite(self.last[env_ids]).all(axis=1)
        ids, cols = env_ids[have], cols[have]
        self.offset[ids] = np.where(cols, self.last[ids] - new_action[ids], self.offset[ids])

    def __call__(self, action: np.ndarray) -> np.ndarray:
        mag = np.maximum(np.abs(self.offset) - self.step_bound, 0.0)
        self.offset = np.sign(self.offset) * mag
        out = action + self.offset
        self.last = out.copy()
        return out

    @property
    def blending(self) -> np.ndarray:
        """[B] bool: a switch offset is still being absorbed."""
        return (self.offset != 0.0).any(axis=1)


class Supervisor:
    """Controller protocol over a batch: `reset(env_ids, state)`, `act(obs, state, commands)`.

    primary, fallback: any sim.protocol.Controller (the policy and the WBC).
    monitors: hybrid.monitors.Monitor objects; probe: state -> ProbeReadings (default: MuJoCo
    recomputation, sim.state_probe.StateProbe).
    """

    def __init__(self, primary: Controller, fallback: Controller, monitors: list[Monitor],
                 config: SupervisorConfig | None = None, n_envs: int | None = None,
                 probe: Callable[[WorldState], ProbeReadings] | None = None):
        self.primary, self.fallback = primary, fallback
        self.monitors = list(monitors)
        self.cfg = config or SupervisorConfig()
        # a fallback that can take over and step some worlds alone is asked only where it drives
        self._lazy = (self.cfg.track_inactive_fallback and hasattr(fallback, "act_rows")
                      and hasattr(fallback, "take_over"))
        self.probe = probe
        self.n_envs = n_envs
        self.arm_guard = (ArmChassisGuard(self.cfg.arm_guard) if self.cfg.arm_guard is not None
                          else None)
        self.events: list[SwitchEvent] = []
        self.counters: dict[str, int] = {"to_fallback": 0, "to_primary": 0, "forced": 0,
                                         "to_whole": 0, "steps": 0,
                                         "world_steps_on_fallback": 0,
                                         "world_steps_arm_only": 0, "world_steps": 0,
                                         "world_steps_base_fallback": 0,
                                         "world_steps_arm_fallback": 0,
                                         "base_to_primary": 0, "base_to_fallback": 0}
        self.trip_counts: dict[str, int] = {m.name: 0 for m in self.monitors}
        self.last_results: list[MonitorResult] = []
        # [B, 12] both proposals of the last step (a lazy fallback's: NaN in worlds it did not drive)
        self.last_primary = self.last_fallback = None
        self._forced: dict[int, int] = {}
        predict = (self.cfg.competence.predict_fallback_state
                   if self.cfg.competence is not None else None)
        self.predictor = DelayedStatePredictor(predict) if predict is not None else None
        self._alloc(n_envs or 0)

    # ---- bookkeeping -------------------------------------------------------------------------
    def _alloc(self, n: int) -> None:
        self.n_envs = n
        self.active = np.full(n, self.cfg.start_on, dtype=int)
        self.safe_steps = np.zeros(n, dtype=int)
        self.hold = np.full(n, max(1, self.cfg.hold_steps), dtype=int)  # per world [steps]
        self.since_return = np.full(n, np.iinfo(np.int64).max // 2, dtype=np.int64)
        self.arm_only = np.zeros(n, dtype=bool)  # on the fallback for the arm targets only
        # (never set on the primary)
        # [B, ACTION_DIM] bool: which action entries came from the fallback at the last step
        self.source = np.full((n, ACTION_DIM), self.cfg.start_on == FALLBACK)
        self.blender = BumplessBlender(n, self.cfg.max_torque_step, self.cfg.max_arm_step)
        self.arbiter = (CompetenceArbiter(n, self.cfg.competence)
                        if self.cfg.competence is not None else None)

    def _log(self, env_ids: np.ndarray, to: int, causes: list[str], time: np.ndarray,
             key: str | None = None) -> None:
        key = key or ("to_fallback" if to == FALLBACK else "to_primary")
        self.counters[key] += len(env_ids)
        for i, cause in zip(env_ids, causes):
            if len(self.events) < self.cfg.max_events:
                self.events.append(SwitchEvent(self.counters["steps"], float(time[i]), int(i),
                                               CONTROLLER_NAMES[to], cause))

    # ---- Controller protocol -------------------------------------------------------------------
    def reset(self, env_ids: np.ndarray, state: WorldState) -> None:
        env_ids = np.asarray(env_ids, dtype=int)
        if self.n_envs in (None, 0):
            self._alloc(state.qpos.shape[0])
        self.primary.reset(env_ids, state)
        self.fallback.reset(env_ids, state)
        for m in self.monitors:
            m.reset(env_ids)
        self.active[env_ids] = self.cfg.start_on
        self.safe_steps[env_ids] = 0
        self.hold[env_ids] = max(1, self.cfg.hold_steps)
        self.since_return[env_ids] = np.iinfo(np.int64).max // 2
        self.arm_only[env_ids] = False
        self.source[env_ids] = self.cfg.start_on == FALLBACK
        self.blender.reset(env_ids)
        if self.arbiter is not None:
            self.arbiter.reset(env_ids)
            self.source[env_ids] = self.arbiter.wbc_columns()[env_ids]
        if self.arm_guard is not None:
            self.arm_guard.reset(env_ids)

    def force(self, env_ids, to: int) -> None:
        """Request a switch of the given worlds to `to` (PRIMARY/FALLBACK) at the next act().

        A world forced to the primary still goes to the fallback if a monitor trips."""
        for i in np.atleast_1d(env_ids):
            self._forced[int(i)] = int(to)

    def act(self, obs: np.ndarray, state: WorldState, commands: np.ndarray) -> np.ndarray:
        B = obs.shape[0]
        if self.n_envs != B:
            self._alloc(B)
        a_primary = np.asarray(self.primary.act(obs, state, commands), dtype=float)
        # the WBC's integrators (position error, yaw integral) and IK target would wind up while
        # the policy drives; re-initialising them from the measured state hands over a fallback
        # that starts from where the robot is. A fallback that can take over and step some
        # worlds alone (`take_over`, `act_rows`) does so only in the worlds it drives once the
        # monitors have spoken: the same actions as taking over every idle world each step and
        # stepping every world, without computing proposals nobody takes
        a_fallback = None
        # where the policy balances on a measured delay, the WBC (its arm) reads the state
        # predicted over it; its balance is not helped by it, and the monitors read the measured
        fb_state = state
        if self.predictor is not None:
            delay_base = self.arbiter.delay_base()
            if delay_base.any():  # the delay estimate's solve only where it is used
                fb_state = self.predictor(state, np.where(delay_base, self.arbiter.delay, 0))
        if not self._lazy:
            if self.cfg.track_inactive_fallback:
                busy = self.arbiter.wbc_columns().any(1) if self.arbiter is not None else False
                idle = np.flatnonzero((self.active == PRIMARY) & ~busy)
                if len(idle):
                    self.fallback.reset(idle, fb_state)
            a_fallback = np.asarray(self.fallback.act(obs, fb_state, commands), dtype=float)
        readings = (self.probe or self._default_probe())(state)
        inp = MonitorInput(obs, state, readings, a_primary)
        results = [m.check(inp) for m in self.monitors]
        self.last_results = results
        tripped = np.zeros(B, bool)
        whole = np.zeros(B, bool)  # a monitor beyond the arm's constraints tripped
        clear = np.ones(B, bool)
        for m, r in zip(self.monitors, results):
            tripped |= r.tripped
            clear &= r.clear
            if m.covers != "arm" or self.cfg.arm_handover == "whole":
                whole |= r.tripped
            self.trip_counts[r.name] += int(r.tripped.sum())

        prev = self.active.copy()
        time = state.time if state.time is not None else np.zeros(B)
        # forced switches first (tests, teleop mode buttons)
        forced = {i: to for i, to in self._forced.items() if i < B and prev[i] != to}
        self._forced.clear()
        forced_ids = np.array(sorted(forced), dtype=int)
        for to in (PRIMARY, FALLBACK):
            ids = np.array([i for i in forced_ids if forced[i] == to], dtype=int)
            self.active[ids] = to
            self.arm_only[ids] = False
            self.safe_steps[ids] = 0
            self.counters["forced"] += len(ids)
            self._log(ids, to, ["forced"] * len(ids), time)
        # an arm-only handover becomes a whole one when a monitor beyond the arm trips
        grow = np.flatnonzero(self.arm_only & whole)
        self.arm_only[grow] = False
        self._log(grow, FALLBACK, [self._cause(results, i) for i in grow], time, key="to_whole")
        # primary -> fallback on any trip
        trip_ids = np.flatnonzero(tripped & (self.active == PRIMARY))
        relapse = trip_ids[self.since_return[trip_ids] < self.cfg.steps(self.cfg.relapse_window)]
        self.hold[relapse] = np.minimum(2 * self.hold[relapse],
                                        max(1, self.cfg.steps(self.cfg.max_hold_time)))
        self.active[trip_ids] = FALLBACK
        self.arm_only[trip_ids] = ~whole[trip_ids]
        self._log(trip_ids, FALLBACK, [self._cause(results, i, self.arm_only[i]) for i in trip_ids],
                  time)
        # fallback -> primary after the hold time of all-clear (not in a world just forced there)
        on_fb = self.active == FALLBACK
        self.safe_steps = np.where(on_fb & clear & ~tripped, self.safe_steps + 1, 0)
        self.safe_steps[forced_ids] = 0
        back_ids = np.flatnonzero(on_fb & (self.safe_steps >= self.hold))
        self.active[back_ids] = PRIMARY
        self.arm_only[back_ids] = False
        self.safe_steps[back_ids] = 0
        self._log(back_ids, PRIMARY, [f"all monitors clear for {self.hold[i] * self.cfg.control_dt:g} s"
                                      for i in back_ids], time)
        self.since_return += 1
        self.since_return[back_ids] = 0
        source = np.repeat((self.active == FALLBACK)[:, None], ACTION_DIM, axis=1)
        source[self.arm_only, TORQUE_SLICE] = False
        if self.arbiter is not None:
            source |= self.arbiter.wbc_columns()
            if self.arbiter.cfg.base_delay_over_monitors:
                source[self.arbiter.delay_base(), TORQUE_SLICE] = False
        if self._lazy:
            a_fallback = self._lazy_fallback(obs, fb_state, commands, a_primary, source)
        self.last_primary, self.last_fallback = a_primary, a_fallback
        raw = np.where(source, a_fallback, a_primary)
        changed = source != self.source
        switched = np.flatnonzero(changed.any(axis=1))
        if len(switched):
            self.blender.switch(switched, raw, changed[switched])
        self.source = source
        # a non-finite primary proposal never reaches the output (its world is on the fallback
        # by now; this guards a custom monitor set without the sanity monitor)
        raw = np.where(np.isfinite(raw), raw, a_fallback)
        out = self.blender(raw)
        if self.arm_guard is not None:
            measured = obs[:, OBS_SLICES["arm_q"]]
            guarded = self.arm_guard(
                out[:, ARM_SLICE], np.where(np.isfinite(measured), measured, out[:, ARM_SLICE]),
                obs[:, OBS_SLICES["arm_qd"]])
            # a world the WBC drives whole keeps its IK's targets: they are clear of the chassis
            # by its own bound, and its balance expects the arm they move (guarding them anyway
            # cost 50 % in yaw-rate tracking on the paper's test)
            keep = source.all(axis=1)[:, None] if self.arbiter is not None else False
            out[:, ARM_SLICE] = np.where(keep, out[:, ARM_SLICE], guarded)
            self.blender.last = out.copy()  # a later switch starts from what went out
        if self.arbiter is not None:
            moved = self.arbiter.update(obs, out)
            self._log_base_moves(moved, time)
        self.counters["steps"] += 1
        self.counters["world_steps"] += B
        self.counters["world_steps_on_fallback"] += int((self.active == FALLBACK).sum())
        self.counters["world_steps_arm_only"] += int(self.arm_only.sum())
        self.counters["world_steps_base_fallback"] += int(source[:, TORQUE_SLICE].any(1).sum())
        self.counters["world_steps_arm_fallback"] += int(source[:, ARM_SLICE].any(1).sum())
        return out

    def _log_base_moves(self, env_ids: np.ndarray, time: np.ndarray) -> None:
        """Events of the arbiter's base hand-overs (the policy balances under a measured delay)."""
        delay = self.arbiter.delay
        for i in env_ids:
            to_policy = bool(self.arbiter.policy_base[i])
            key = "base_to_primary" if to_policy else "base_to_fallback"
            self.counters[key] += 1
            if len(self.events) < self.cfg.max_events:
                self.events.append(SwitchEvent(
                    self.counters["steps"], float(time[i]), int(i),
                    f"{CONTROLLER_NAMES[PRIMARY if to_policy else FALLBACK]} (base)",
                    f"measured actuation delay {int(delay[i])} control steps"))

    def _lazy_fallback(self, obs, state, commands, a_primary, source) -> np.ndarray:
        """The fallback's actions [B, 12] in the worlds where it supplies any entry now (and
        where the primary's are not finite), NaN elsewhere; worlds where it supplied nothing at
        the last step start from the state, and those where it drove the arm alone and now
        balances again restart its balance loop at the measured speeds."""
        need = np.flatnonzero(source.any(axis=1) | ~np.isfinite(a_primary).all(axis=1))
        out = np.full_like(a_primary, np.nan)
        if len(need):
            was = self.source[need]
            fresh = need[~was.any(axis=1)]
            if len(fresh):
                self.fallback.take_over(fresh, state)
            base_back = need[was.any(axis=1) & ~was[:, TORQUE_SLICE].any(axis=1)
                             & source[need][:, TORQUE_SLICE].any(axis=1)]
            if len(base_back) and hasattr(self.fallback, "take_over_base"):
                vel = obs[base_back][:, OBS_SLICES["base_lin_vel_body"]]
                rate = obs[base_back][:, OBS_SLICES["base_ang_vel_body"]]
                self.fallback.take_over_base(base_back, np.nan_to_num(vel[:, 0]),
                                             np.nan_to_num(rate[:, 2]))
            out[need] = self.fallback.act_rows(need, obs, state, commands)
        return out

    def _default_probe(self) -> Callable[[WorldState], ProbeReadings]:
        self.probe = StateProbe()
        return self.probe

    @staticmethod
    def _cause(results: list[MonitorResult], i: int, arm_only: bool = False) -> str:
        cause = ", ".join(f"{r.name}={r.value[i]:.3g}" for r in results if r.tripped[i])
        return f"{cause} (arm only)" if arm_only else cause

    # ---- reporting -------------------------------------------------------------------------------
    def reset_stats(self) -> None:
        """Start the counters, trip counts and event log afresh (per episode figures)."""
        self.counters = dict.fromkeys(self.counters, 0)
        self.trip_counts = dict.fromkeys(self.trip_counts, 0)
        self.events.clear()
        if self.arbiter is not None:
            self.arbiter.switches = self.arbiter.delay_placements = 0

    def monitor_states(self, env: int = 0) -> dict[str, dict]:
        """{monitor: {tripped, clear, value}} of one world at the last step (teleop readout)."""
        return {r.name: {"tripped": bool(r.tripped[env]), "clear": bool(r.clear[env]),
                         "value": float(r.value[env]) if np.isfinite(r.value[env]) else None}
                for r in self.last_results}

    def stats(self) -> dict:
        ws = max(1, self.counters["world_steps"])
        return {
            "switches_to_fallback": self.counters["to_fallback"],
            "switches_to_primary": self.counters["to_primary"],
            "forced_switches": self.counters["forced"],
            "arm_to_whole_switches": self.counters["to_whole"],
            # share of world-steps with any part of the action from the fallback / the arm only
            "fallback_fraction": self.counters["world_steps_on_fallback"] / ws,
            "arm_only_fraction": self.counters["world_steps_arm_only"] / ws,
            # share of world-steps per layer with that layer from the fallback (the WBC)
            "base_fallback_fraction": self.counters["world_steps_base_fallback"] / ws,
            "arm_fallback_fraction": self.counters["world_steps_arm_fallback"] / ws,
            "base_to_primary_switches": self.counters["base_to_primary"],
            "base_to_fallback_switches": self.counters["base_to_fallback"],
            "base_delay_placements": self.arbiter.delay_placements if self.arbiter else 0,
            "arm_guard_trips": self.arm_guard.trips if self.arm_guard is not None else 0,
            "trips": dict(self.trip_counts),
            "events": [asdict(e) for e in self.events],
        }


def policy_obs_stats(policy) -> tuple[np.ndarray, np.ndarray] | None:
    """(mean, std) of the observations the policy was trained on, when its module carries them."""
    module = getattr(policy, "policy", None)
    if module is None or not hasattr(module, "obs_mean"):
        return None
    return module.obs_mean.detach().numpy().astype(float), module.obs_std.detach().numpy().astype(float)

