"""Supervisor: trips hand a world to the fallback, the hold time brings it back (hysteresis),
switches are bumpless within the configured bound, every switch is logged with its cause."""

import numpy as np
import pytest

from wlm.hybrid.monitors import MonitorConfig, Monitor, MonitorResult, ProbeReadings, build_monitors
from wlm.hybrid.supervisor import FALLBACK, PRIMARY, Supervisor, SupervisorConfig
from wlm.sim.layout import OBS_DIM, OBS_SLICES
from wlm.sim.world import WorldState

B = 2


class ConstantController:
    """Stand-in controller: the same action every step; counts its calls."""

    def __init__(self, value: float):
        self.value, self.calls, self.resets = value, 0, 0

    def reset(self, env_ids, state):
        self.resets += 1

    def act(self, obs, state, commands):
        self.calls += 1
        return np.full((obs.shape[0], 12), self.value)


class ScriptedMonitor(Monitor):
    """Trips / clears as the test sets `trip` and `clear` ([B] bool)."""

    name = "scripted"

    def __init__(self):
        self.trip = np.zeros(B, bool)
        self.clear_ = np.ones(B, bool)

    def check(self, inp):
        return MonitorResult(self.name, self.trip.copy(), self.clear_.copy(),
                             self.trip.astype(float), "scripted" if self.trip.any() else "")


def zero_readings(state):
    n = state.qpos.shape[0]
    return ProbeReadings(np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 7, 3)), np.zeros((n, 2)),
                         np.full(n, 0.2))


def fake_state(t=0.0):
    return WorldState(np.full(B, t), np.zeros((B, 21)), np.zeros((B, 20)), np.zeros((B, 22)),
                      np.zeros((B, 20)))


def make_sup(hold_time=0.1, **kw):
    mon = ScriptedMonitor()
    p, f = ConstantController(1.0), ConstantController(-1.0)
    kw.setdefault("start_on", PRIMARY)  # these tests follow switches away from the primary
    kw.setdefault("arm_guard", None)  # constant arm targets are no pose; the guard has its test
    cfg = SupervisorConfig(control_dt=0.02, hold_time=hold_time, competence=None, **kw)
    sup = Supervisor(p, f, [mon], cfg, n_envs=B, probe=zero_readings)
    sup.reset(np.arange(B), fake_state())
    return sup, mon, p, f


def step(sup, k=0):
    return sup.act(np.zeros((B, OBS_DIM)), fake_state(0.02 * k), np.zeros((B, 8)))


def steps(sup, first, n):
    """Step the control steps first .. first + n - 1; world 0's controller after each."""
    return [(step(sup, k), int(sup.active[0]))[1] for k in range(first, first + n)]


def test_trip_hold_and_return():
    sup, mon, p, f = make_sup(hold_time=0.1, max_torque_step=100.0, max_arm_step=100.0,
                              relapse_window=0.0)
    assert (step(sup) == 1.0).all() and (sup.active == PRIMARY).all()
    mon.trip[0], mon.clear_[0] = True, False
    a = step(sup, 1)
    assert sup.active.tolist() == [FALLBACK, PRIMARY]
    np.testing.assert_allclose(a[0], -1.0)
    np.testing.assert_allclose(a[1], 1.0)
    # not tripped but not clear either (inside the hysteresis band): stays on the fallback
    mon.trip[0] = False
    assert steps(sup, 2, 10) == [FALLBACK] * 10
    # clear: back after hold_time / control_dt = 5 steps, not before
    mon.clear_[0] = True
    assert steps(sup, 12, 5) == [FALLBACK] * 4 + [PRIMARY]
    # a trip inside the hold time restarts it
    mon.trip[0], mon.clear_[0] = True, False
    step(sup, 17)
    mon.trip[0], mon.clear_[0] = False, True
    assert steps(sup, 18, 3) == [FALLBACK] * 3
    mon.trip[0] = True
    step(sup, 21)
    mon.trip[0] = False
    assert steps(sup, 22, 5) == [FALLBACK] * 4 + [PRIMARY]
    st = sup.stats()
    assert st["switches_to_fallback"] == 2 and st["switches_to_primary"] == 2
    assert [e["to"] for e in st["events"]] == ["fallback", "primary", "fallback", "primary"]
    assert st["events"][0]["cause"] == "scripted=1" and st["events"][0]["env"] == 0
    assert st["trips"]["scripted"] == 3
    # both controllers ran every step (warm)
    assert p.calls == f.calls == 27


def test_relapse_doubles_the_hold_time():
    sup, mon, p, f = make_sup(hold_time=0.1, relapse_window=1.0, max_hold_time=0.3)
    holds = []
    k = 0
    for _ in range(3):
        mon.trip[0] = True  # trip right after every return: a relapse
        step(sup, k)
        k += 1
        mon.trip[0] = False
        n = 0
        while sup.active[0] == FALLBACK:
            step(sup, k)
            k, n = k + 1, n + 1
        holds.append(n)
    assert holds == [5, 10, 15]  # 0.1 s, doubled, capped at 0.3 s
    sup.reset(np.arange(B), fake_state())
    assert sup.hold[0] == 5


def test_bumpless_switch_bounded_and_converges():
    sup, mon, p, f = make_sup(hold_time=0.1, max_torque_step=0.5, max_arm_step=0.25)
    prev = step(sup)
    mon.trip[:] = True
    outs = []
    for k in range(10):
        a = step(sup, 1 + k)
        jump = np.abs(a - prev)
        assert (jump[:, :6] <= 0.5 + 1e-12).all() and (jump[:, 6:] <= 0.25 + 1e-12).all()
        outs.append(a)
        prev = a
    # 1 -> -1 is a jump of 2: four torque steps of 0.5, eight arm steps of 0.25
    np.testing.assert_allclose(outs[3][:, :6], -1.0)
    np.testing.assert_allclose(outs[2][:, :6], -0.5)
    np.testing.assert_allclose(outs[7][:, 6:], -1.0)
    assert not sup.blender.blending.any()


def test_nan_primary_never_reaches_output():
    sup, mon, p, f = make_sup()
    p.value = np.nan
    sup.monitors = build_monitors(B)[-1:]  # action sanity only
    sup.trip_counts = {"action_sanity": 0}
    obs = np.zeros((B, OBS_DIM))
    obs[:, OBS_SLICES["projected_gravity_body"]] = (0, 0, -1)
    a = sup.act(obs, fake_state(), np.zeros((B, 8)))
    assert np.isfinite(a).all() and (sup.active == FALLBACK).all()
    assert "action_sanity=inf" in sup.stats()["events"][0]["cause"]


def test_forced_switch_logged():
    sup, mon, p, f = make_sup(max_torque_step=100.0, max_arm_step=100.0)
    sup.force([1], FALLBACK)
    step(sup)
    assert sup.active.tolist() == [PRIMARY, FALLBACK]
    ev = sup.stats()["events"]
    assert ev == [{"step": 0, "time": 0.0, "env": 1, "to": "fallback", "cause": "forced"}]


def test_config_validation():
    with pytest.raises(ValueError):
        SupervisorConfig(max_torque_step=0.0)
    assert SupervisorConfig(hold_time=1.0, control_dt=0.02).hold_steps == 50


# ---- in the simulation ---------------------------------------------------------------------------
class EveryWorld:
    """A WBC stepped in every world each step: `act` and `reset` only (no `act_rows`), so the
    supervisor resets it in every idle world and keeps its proposal there. With `taking_over`
    its resets are the WBC's `take_over`."""

    def __init__(self, inner, taking_over=False):
        self.inner, self.taking_over = inner, taking_over

    def reset(self, env_ids, state):
        (self.inner.take_over if self.taking_over else self.inner.reset)(env_ids, state)

    def act(self, obs, state, commands):
        return self.inner.act(obs, state, commands)


class BiasedController:
    """A deliberately different primary: the fallback's action plus a constant torque bias."""

    def __init__(self, inner, bias):
        self.inner, self.bias = inner, np.asarray(bias, float)

    def reset(self, env_ids, state):
        self.inner.reset(env_ids, state)

    def act(self, obs, state, commands):
        return self.inner.act(obs, state, commands) + self.bias


def test_forced_switch_mid_motion_bounded_and_upright():
    """Driving at 0.5 m/s on a primary whose torques differ by up to 4 Nm, a forced switch to
    the WBC moves no torque by more than the bound beyond the WBC's own change, and nobody falls."""
    from wlm.hybrid.controllers import make_wbc
    from wlm.sim.state_probe import ProbeReadings
    from wlm.sim import SimConfig, make_world
    from wlm.sim.falls import FallCriteria
    from wlm.wbc import WbcConfig
    from wlm.wbc.batched import BatchedWbc

    bias = np.zeros(12)
    bias[0:4] = (2.0, -2.0, 2.0, -2.0)
    bias[4:6] = (4.0, 4.0)
    bias[6:12] = 0.04
    bound = 1.0
    with make_world(SimConfig(n_envs=2, n_threads=1, seed=3)) as world:
        # the real WBC, offset; without traction control, which would fight its own wheel bias
        # (the bias spins the wheels, and a WBC that backs off leaves the bias in charge)
        primary = BiasedController(BatchedWbc(2, WbcConfig(slip_threshold=np.inf)), 0.0)
        fallback = EveryWorld(make_wbc(2))  # its own change is wanted before the switch too
        # the biased primary drifts off the speed command and spins its wheels (9 Nm) by design:
        # no tracking or wheel-slip monitor here, the switch under test is the forced one
        no_tracking = MonitorConfig()
        sup = Supervisor(primary, fallback, build_monitors(2, no_tracking),
                         SupervisorConfig(competence=None, hold_time=5.0, max_torque_step=bound, max_arm_step=0.02,
                                          start_on=PRIMARY),
                         n_envs=2, probe=lambda s: ProbeReadings.of(world.signals()))
        cmd = np.tile(world.nominal_commands(), (2, 1))
        cmd[:, 0] = 0.5
        world.set_commands(cmd)
        world.reset()
        sup.reset(np.arange(2), world.state())
        falls = FallCriteria()
        prev = prev_fb = None
        for k in range(100):
            primary.bias = bias if k >= 10 else 0.0  # the primary drifts from the WBC
            if k == 60:
                sup.force([0], FALLBACK)
            state = world.state()
            a = sup.act(world.observe(), state, cmd)
            if k < 60:
                assert sup.active[0] == PRIMARY, (k, sup.stats()["events"])
            else:
                # the switch-induced change is bounded: compare with the fallback's own change
                own = np.abs(sup.last_fallback[0] - prev_fb)
                jump = np.abs(a[0] - prev)
                assert (jump[:6] <= bound + own[:6] + 1e-9).all(), (k, jump[:6], own[:6])
                if k == 60:
                    max_gap = np.abs(prev - sup.last_fallback[0])[:6].max()
            prev, prev_fb = a[0].copy(), sup.last_fallback[0].copy()
            world.step(a)
            assert not falls.fallen(world.signals()).any(), k
        assert sup.active.tolist() == [FALLBACK, PRIMARY]
        assert max_gap > 2 * bound  # the switch had a real jump to absorb
        speed = np.linalg.norm(world.state().qvel[:, :2], axis=1)
        assert speed[0] > 0.2, speed  # the WBC keeps driving world 0 after the switch


def test_start_on_the_wbc_then_hand_over_when_clear():
    assert SupervisorConfig().start_on == PRIMARY  # the default: the robust policy drives
    mon = ScriptedMonitor()
    p, f = ConstantController(1.0), ConstantController(-1.0)
    sup = Supervisor(p, f, [mon], SupervisorConfig(control_dt=0.02, hold_time=0.1,
                                                   start_on=FALLBACK, competence=None),
                     n_envs=B, probe=zero_readings)
    sup.reset(np.arange(B), fake_state())
    assert (sup.active == FALLBACK).all()
    for k in range(6):  # 5 clear steps make the 0.1 s hold
        step(sup, k)
    assert (sup.active == PRIMARY).all()


def test_idle_fallback_is_re_initialised_from_the_state_each_step():
    sup, mon, p, f = make_sup()
    before = f.resets
    step(sup)
    step(sup, 1)
    assert f.resets == before + 2  # both worlds on the primary: the WBC follows the state
    sup_off, _, _, f_off = make_sup(track_inactive_fallback=False)
    before = f_off.resets
    step(sup_off)
    assert f_off.resets == before


class ArmScriptedMonitor(ScriptedMonitor):
    name = "arm_scripted"
    covers = "arm"


def make_arm_sup(**kw):
    arm, whole = ArmScriptedMonitor(), ScriptedMonitor()
    p, f = ConstantController(1.0), ConstantController(-1.0)
    kw.setdefault("arm_guard", None)
    cfg = SupervisorConfig(control_dt=0.02, hold_time=0.1, start_on=PRIMARY, competence=None, **kw)
    sup = Supervisor(p, f, [arm, whole], cfg, n_envs=B, probe=zero_readings)
    sup.reset(np.arange(B), fake_state())
    return sup, arm, whole


def test_arm_trip_hands_over_the_arm_only_and_a_balance_trip_the_whole():
    from wlm.sim.layout import ARM_SLICE, TORQUE_SLICE

    sup, arm, whole = make_arm_sup(max_torque_step=100.0, max_arm_step=100.0)
    step(sup)
    arm.trip[0], arm.clear_[0] = True, False
    a = step(sup, 1)
    assert sup.active.tolist() == [FALLBACK, PRIMARY] and sup.arm_only.tolist() == [True, False]
    np.testing.assert_allclose(a[0, TORQUE_SLICE], 1.0)  # the primary keeps balancing
    np.testing.assert_allclose(a[0, ARM_SLICE], -1.0)  # the fallback's arm targets
    np.testing.assert_allclose(a[1], 1.0)
    assert sup.stats()["events"][-1]["cause"].endswith("(arm only)")
    # a monitor beyond the arm trips while there: the fallback takes the whole action
    arm.trip[0] = False
    whole.trip[0], whole.clear_[0] = True, False
    a = step(sup, 2)
    np.testing.assert_allclose(a[0], -1.0)
    assert not sup.arm_only[0]
    st = sup.stats()
    assert st["switches_to_fallback"] == 1 and st["arm_to_whole_switches"] == 1
    # everything clear for the hold time: back to the primary, whole action
    whole.trip[0] = False
    arm.clear_[0] = whole.clear_[0] = True
    for k in range(5):
        a = step(sup, 3 + k)
    assert sup.active[0] == PRIMARY
    np.testing.assert_allclose(a[0], 1.0)
    assert 0 < sup.stats()["arm_only_fraction"] < sup.stats()["fallback_fraction"]


def test_arm_only_switch_leaves_the_torques_unblended_and_whole_mode_takes_everything():
    from wlm.sim.layout import ARM_SLICE, TORQUE_SLICE

    sup, arm, _ = make_arm_sup(max_torque_step=0.5, max_arm_step=0.5)
    step(sup)
    arm.trip[0] = True
    a = step(sup, 1)
    np.testing.assert_allclose(a[0, TORQUE_SLICE], 1.0)  # no offset on entries that kept source
    np.testing.assert_allclose(a[0, ARM_SLICE], 0.5)  # 1 -> -1 absorbed at 0.5 per step
    sup, arm, _ = make_arm_sup(max_torque_step=100.0, max_arm_step=100.0, arm_handover="whole")
    step(sup)
    arm.trip[0] = True
    np.testing.assert_allclose(step(sup, 1)[0], -1.0)
    with pytest.raises(ValueError, match="arm_handover"):
        SupervisorConfig(arm_handover="legs")


class ArmController(ConstantController):
    """Stand-in controller whose arm targets are given joint angles [6]."""

    def __init__(self, arm):
        super().__init__(0.0)
        self.arm = np.asarray(arm, float)

    def act(self, obs, state, commands):
        out = super().act(obs, state, commands)
        out[:, 6:] = self.arm
        return out


def test_the_arm_guard_keeps_either_controllers_targets_off_the_chassis():
    """Whoever holds the arm, a target into the chassis leaves the supervisor moved back to
    the guard's bound; one clear of it leaves unchanged."""
    from wlm.learning.arm_guard import ArmGuardConfig
    from wlm.robot_description import DEFAULT_SPEC
    from wlm.robot_description.arm_sphere_kinematics import ArmSphereKinematics

    kin = ArmSphereKinematics(DEFAULT_SPEC)
    lo, hi = (np.array(x) for x in DEFAULT_SPEC.limits(DEFAULT_SPEC.arm_joints))
    q = np.random.default_rng(1).uniform(lo, hi, (4000, 6))
    into = q[kin.clearance(q) < 0][0]
    ready = np.array([DEFAULT_SPEC.nominal[n] for n in DEFAULT_SPEC.arm_joints])
    obs = np.zeros((B, OBS_DIM))
    obs[:, OBS_SLICES["arm_q"]] = ready
    for into_from in ("primary", "fallback"):
        mon = ScriptedMonitor()
        arms = (into, ready) if into_from == "primary" else (ready, into)
        sup = Supervisor(ArmController(arms[0]), ArmController(arms[1]), [mon],
                         SupervisorConfig(arm_guard=ArmGuardConfig(), max_arm_step=100.0, competence=None),
                         n_envs=B, probe=zero_readings)
        sup.reset(np.arange(B), fake_state())
        mon.trip[:] = into_from == "fallback"  # the fallback takes the arm
        mon.clear_[:] = not mon.trip[0]
        out = sup.act(obs, fake_state(), np.zeros((B, 8)))
        assert (kin.clearance(out[:, 6:]) >= ArmGuardConfig().margin).all()
        assert sup.stats()["arm_guard_trips"] == B
        sup2 = Supervisor(ArmController(ready), ArmController(ready), [ScriptedMonitor()],
                          SupervisorConfig(arm_guard=ArmGuardConfig(), competence=None), n_envs=B,
                          probe=zero_readings)
        sup2.reset(np.arange(B), fake_state())
        np.testing.assert_allclose(sup2.act(obs, fake_state(), np.zeros((B, 8)))[:, 6:],
                                   np.tile(ready, (B, 1)))


def test_a_fallback_stepped_only_where_it_drives_acts_as_one_stepped_everywhere():
    """The WBC takes over and is stepped only in the worlds it drives (`take_over`,
    `act_rows`): over two forced handovers, an arm-only one and back, the actions equal those of
    the same WBC taking over every idle world and stepped in every world each step (up to the
    ~1e-9 by which a batch's composition moves the WBC's arithmetic)."""
    from wlm.hybrid.controllers import make_wbc
    from wlm.sim import SimConfig, make_world
    from wlm.wbc import WbcConfig
    from wlm.wbc.batched import BatchedWbc

    bias = np.zeros(12)
    bias[0:4] = (1.0, -1.0, 1.0, -1.0)

    def supervisor(fallback, world, arm):
        primary = BiasedController(BatchedWbc(2, WbcConfig(slip_threshold=np.inf)), bias)
        monitors = build_monitors(2, MonitorConfig()) + [arm]
        return Supervisor(primary, fallback, monitors, SupervisorConfig(hold_time=0.2,
                          start_on=PRIMARY, competence=None), n_envs=2,
                          probe=lambda s: ProbeReadings.of(world.signals()))

    with make_world(SimConfig(n_envs=2, n_threads=1, seed=4)) as world:
        arm_lazy, arm_every = ArmScriptedMonitor(), ArmScriptedMonitor()
        lazy = supervisor(make_wbc(2), world, arm_lazy)
        every = supervisor(EveryWorld(make_wbc(2), taking_over=True), world, arm_every)
        cmd = np.tile(world.nominal_commands(), (2, 1))
        cmd[:, 0] = 0.3
        world.set_commands(cmd)
        world.reset()
        for sup in (lazy, every):
            sup.reset(np.arange(2), world.state())
        driven = np.zeros(2, int)
        for k in range(90):
            for sup, arm in ((lazy, arm_lazy), (every, arm_every)):
                if k in (10, 50):  # two handovers: the second finds the first one's gains
                    sup.force([0], FALLBACK)
                arm.trip[1], arm.clear_[1] = 30 <= k < 35, not 30 <= k < 45
            state, obs = world.state(), world.observe()
            a = lazy.act(obs, state, cmd)
            b = every.act(obs, state, cmd)
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-6, err_msg=f"step {k}")
            assert lazy.active.tolist() == every.active.tolist()
            driven += lazy.active == FALLBACK
            world.step(a)
        assert driven[0] >= 18 and driven[1] >= 5  # every handover happened (0.2 s holds)
        assert lazy.counters["world_steps_arm_only"] > 0
        assert np.isnan(lazy.last_fallback).all()  # nobody on the WBC at the end: not stepped
