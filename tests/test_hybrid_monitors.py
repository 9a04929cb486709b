"""Each supervisor monitor trips above (or below) its threshold and clears inside its release band."""

import numpy as np
import pytest

from wlm.hybrid.monitors import (ActionSanityConfig, ActionSanityMonitor, CentroidConfig,
                                 CentroidDistanceMonitor, ContactForceConfig, ContactForceMonitor,
                                 CriticConfig, CriticCostMonitor, JointLimitConfig, JointLimitMonitor,
                                 MonitorConfig, MonitorInput, ProbeReadings, TiltConfig, TiltMonitor,
                                 TiltRateConfig, TiltRateMonitor, build_monitors)
from wlm.robot_description import DEFAULT_SPEC
from wlm.sim.layout import OBS_DIM, OBS_SLICES
from wlm.sim.world import WorldState

B = 3


def make_input(obs=None, base_com=None, arm_com=None, force=None, action=None,
               slip=None) -> MonitorInput:
    if obs is None:
        obs = np.zeros((B, OBS_DIM))
        obs[:, OBS_SLICES["projected_gravity_body"]] = (0.0, 0.0, -1.0)
        obs[:, OBS_SLICES["arm_q"]] = DEFAULT_SPEC.params.arm_ready
    state = WorldState(np.zeros(B), np.zeros((B, 21)), np.zeros((B, 20)), np.zeros((B, 22)),
                       np.zeros((B, 20)))
    sig = ProbeReadings(np.zeros((B, 3)) if base_com is None else base_com,
                         np.zeros((B, 3)) if arm_com is None else arm_com,
                         np.zeros((B, 7, 3)) if force is None else force,
                         np.zeros((B, 2)) if slip is None else slip,
                         np.full(B, 0.2))  # [m] arm clearance: far from the chassis
    return MonitorInput(obs, state, sig, np.zeros((B, 12)) if action is None else action)


def assert_result(r, tripped, clear):
    assert (r.tripped.tolist(), r.clear.tolist()) == (tripped, clear)


def test_joint_limit_margin():
    cfg = JointLimitConfig(trip_margin=0.02, release_margin=0.1)
    mon = JointLimitMonitor(cfg)
    inp = make_input()
    j5 = OBS_SLICES["arm_q"].start + 4
    upper = DEFAULT_SPEC.joint("arm_j5").upper
    inp.obs[0, j5] = upper - 0.01  # inside the trip margin
    inp.obs[1, j5] = upper - 0.05  # between trip and release: neither
    inp.obs[2, j5] = upper + 0.2  # beyond the limit
    r = mon.check(inp)
    np.testing.assert_allclose(r.value[:2], [0.01, 0.05], atol=1e-12)
    assert_result(r, tripped=[True, False, True], clear=[False, False, False])
    assert "world 0" in r.reason and "limit" in r.reason
    assert mon.check(make_input()).clear.all()


def test_centroid_distance_horizontal():
    mon = CentroidDistanceMonitor(CentroidConfig(trip_distance=0.25, release_distance=0.15))
    arm = np.array([[0.3, 0.0, 0.5], [0.1, 0.0, 0.9], [0.0, 0.2, 0.0]])
    r = mon.check(make_input(arm_com=arm))
    np.testing.assert_allclose(r.value, [0.3, 0.1, 0.2])  # height does not count
    assert_result(r, tripped=[True, False, False], clear=[False, True, False])


def test_contact_force_sum_over_links():
    mon = ContactForceMonitor(ContactForceConfig(trip_force=15.0, release_force=1.0))
    f = np.zeros((B, 7, 3))
    f[0, 2] = (0.0, 0.0, 20.0)
    f[1, 1] = (6.0, 0.0, 8.0)  # 10 N
    f[1, 3] = (0.0, 6.0, 0.0)  # + 6 N = 16 N
    r = mon.check(make_input(force=f))
    np.testing.assert_allclose(r.value, [20.0, 16.0, 0.0])
    assert_result(r, tripped=[True, True, False], clear=[False, False, True])


def test_tilt_and_nan_state_trips():
    mon = TiltMonitor(TiltConfig(trip_tilt=0.4, release_tilt=0.25))
    inp = make_input()
    g = OBS_SLICES["projected_gravity_body"]
    inp.obs[0, g] = (np.sin(0.5), 0.0, -np.cos(0.5))
    inp.obs[1, g] = (0.0, np.sin(0.3), -np.cos(0.3))
    inp.obs[2, g] = np.nan
    r = mon.check(inp)
    np.testing.assert_allclose(r.value[:2], [0.5, 0.3], atol=1e-9)
    assert_result(r, tripped=[True, False, True], clear=[False, False, False])


def test_tilt_rate_ignores_yaw_rate():
    mon = TiltRateMonitor(TiltRateConfig(trip_rate=2.0, release_rate=0.8))
    inp = make_input()
    w = OBS_SLICES["base_ang_vel_body"]
    inp.obs[0, w] = (0.0, 2.5, 0.0)
    inp.obs[1, w] = (0.0, 0.0, 5.0)  # spinning on the spot is fine
    inp.obs[2, w] = (1.2, 0.0, 0.0)
    r = mon.check(inp)
    assert_result(r, tripped=[True, False, False], clear=[False, True, False])


def test_critic_predicted_cost_per_constraint():
    pred = np.array([[0.1, 0.1, 0.1], [0.1, 0.9, 0.1], [0.3, 0.1, 0.1]])
    mon = CriticCostMonitor(lambda obs: pred, CriticConfig(trip_cost=(0.5, 0.5, 0.5),
                                                           release_cost=(0.2,)))
    r = mon.check(make_input())
    assert_result(r, tripped=[False, True, False], clear=[True, False, False])
    np.testing.assert_allclose(r.value, [0.2, 1.8, 0.6])


def test_action_sanity_nan_and_saturation_run():
    cfg = ActionSanityConfig(saturation_fraction=0.98, saturation_steps=3, release_steps=0)
    mon = ActionSanityMonitor(B, cfg)
    a = np.zeros((B, 12))
    a[0, 2] = np.inf
    a[1, 4] = 35.0  # wheel torque at its limit
    results = [mon.check(make_input(action=a)) for _ in range(3)]
    assert results[0].tripped.tolist() == [True, False, False]
    assert results[1].tripped.tolist() == [True, False, False]
    assert results[2].tripped.tolist() == [True, True, False]  # third saturated step
    assert "NaN" in results[0].reason
    a[1, 4] = 10.0
    r = mon.check(make_input(action=a))
    assert r.clear.tolist() == [False, True, True]
    a[1, 4] = 35.0
    mon.check(make_input(action=a))
    mon.reset(np.array([1]))
    assert mon.run[1] == 0


def test_build_monitors_names_and_unknown():
    names = [m.name for m in build_monitors(B, critic=lambda obs: np.zeros((B, 3)))]
    assert names == ["joint_limit", "centroid", "contact_force", "arm_clearance", "grasp",
                     "action_sanity",
                     "critic"]
    every = ("joint_limit", "centroid", "contact_force", "tilt", "tilt_rate", "tracking",
             "wheel_slip", "arm_clearance", "action_sanity")
    assert [m.name for m in build_monitors(B, MonitorConfig(enabled=every))] == list(every)
    with pytest.raises(ValueError, match="unknown monitors"):
        build_monitors(B, MonitorConfig(enabled=("tilt", "typo")))


def test_nominal_robot_trips_nothing():
    from wlm.sim import SimConfig, make_world
    from wlm.sim.state_probe import ProbeReadings, StateProbe

    with make_world(SimConfig(n_envs=2, n_threads=1)) as world:
        sig_world = ProbeReadings.of(world.signals())
        sig_state = StateProbe(world.model)(world.state())
        np.testing.assert_allclose(sig_state.arm_com_world, sig_world.arm_com_world, atol=1e-9)
        np.testing.assert_allclose(sig_state.base_com_world, sig_world.base_com_world, atol=1e-9)
        np.testing.assert_allclose(sig_state.wheel_slip, sig_world.wheel_slip, atol=1e-9)
        inp = MonitorInput(world.observe(), world.state(), sig_state, np.zeros((2, 12)))
        for mon in build_monitors(2):
            r = mon.check(inp)
            assert not r.tripped.any(), (mon.name, r.value)


def test_tracking_monitor_ignores_a_command_step_but_trips_on_a_lasting_error():
    from wlm.hybrid.monitors import TrackingConfig, TrackingMonitor

    mon = TrackingMonitor(B, TrackingConfig())
    vx, cmd = OBS_SLICES["base_lin_vel_body"].start, OBS_SLICES["cmd_vx"].start
    inp = make_input()
    inp.obs[:, cmd] = 0.5  # a step command from rest
    speed = np.zeros(B)
    tripped = np.zeros(B, bool)
    for _ in range(100):  # world 0 follows at 0.9 m/s^2, world 1 never moves, world 2 overshoots
        speed[0] = min(0.5, speed[0] + 0.9 * 0.02)
        speed[2] = 1.2
        inp.obs[:, vx] = speed
        r = mon.check(inp)
        tripped |= r.tripped
    assert not tripped[0] and tripped[1] and tripped[2]
    assert r.clear[0] and not r.clear[1]
    mon.reset(np.array([1]))
    assert mon.error[1] == 0.0


def test_novelty_monitor_trips_far_outside_the_training_statistics():
    from wlm.hybrid.monitors import NoveltyConfig, NoveltyMonitor

    mean, std = np.zeros(OBS_DIM), np.ones(OBS_DIM)
    mon = NoveltyMonitor(B, mean, std, NoveltyConfig(trip_z=15.0, release_z=6.0, time_constant=0.02))
    inp = make_input(obs=np.zeros((B, OBS_DIM)))
    wz = OBS_SLICES["base_ang_vel_body"].start
    inp.obs[1, wz] = 40.0  # 40 sigma off
    inp.obs[2, OBS_SLICES["cmd_vx"].start] = 40.0  # commands are not part of the check
    r = mon.check(inp)
    assert r.tripped.tolist() == [False, True, False] and r.clear.tolist() == [True, False, True]
    inp.obs[1, wz] = np.nan
    assert mon.check(inp).tripped[1]


def test_wheel_slip_monitor_smooths_trips_and_releases():
    from wlm.hybrid.monitors import WheelSlipConfig, WheelSlipMonitor

    cfg = WheelSlipConfig(trip_slip=0.4, release_slip=0.1, time_constant=0.1, latch_time=0.0,
                          settle_time=0.0, control_dt=0.02)
    mon = WheelSlipMonitor(B, cfg)
    slip = np.array([[0.02, -0.03], [1.5, 0.0], [0.0, -0.3]])  # rolling, spinning, skidding
    r = mon.check(make_input(slip=slip))
    assert not r.tripped.any()  # one step of 1.5 m/s is smoothed to 0.3 m/s
    np.testing.assert_allclose(r.value, 0.2 * np.abs(slip).max(axis=1))
    for _ in range(20):
        r = mon.check(make_input(slip=slip))
    assert_result(r, tripped=[False, True, False], clear=[True, False, False])
    assert "wheel slip" in r.reason and "world 1" in r.reason
    for _ in range(30):
        r = mon.check(make_input(slip=np.zeros((B, 2))))
    assert r.clear.all() and not r.tripped.any()
    nan = mon.check(make_input(slip=np.full((B, 2), np.nan)))
    assert nan.tripped.all()
    mon.reset(np.arange(B))
    assert mon.check(make_input()).clear.all()


def test_wheel_slip_monitor_ignores_the_landing_and_latches_a_trip():
    from wlm.hybrid.monitors import WheelSlipConfig, WheelSlipMonitor

    cfg = WheelSlipConfig(trip_slip=0.2, release_slip=0.05, time_constant=0.02, latch_time=1.0,
                          settle_time=0.1, control_dt=0.02)
    mon = WheelSlipMonitor(B, cfg)
    landing = np.full((B, 2), 1.8)
    for _ in range(5):  # the settling time: slip after the reset is not watched
        r = mon.check(make_input(slip=landing))
        assert r.clear.all() and not r.tripped.any()
    r = mon.check(make_input(slip=landing))
    assert r.tripped.all()
    for k in range(49):  # rolling again, but slippery ground lasts: not clear for 1 s
        r = mon.check(make_input(slip=np.zeros((B, 2))))
        assert not r.clear.any() and not r.tripped.any(), k
    assert mon.check(make_input(slip=np.zeros((B, 2)))).clear.all()
    mon.reset(np.array([0]))
    r = mon.check(make_input(slip=landing))
    assert r.clear[0] and not r.tripped[0] and r.tripped[1:].all()


def test_arm_clearance_monitor_reads_the_arm_against_the_chassis():
    """Through the state probe, as the hybrid reads it: MuJoCo states of the ready arm, a palm
    folded into the chassis and one just touching it."""
    from wlm.hybrid.monitors import ArmClearanceConfig, ArmClearanceMonitor
    from wlm.sim import SimConfig, make_world
    from wlm.sim.state_probe import StateProbe

    with make_world(SimConfig(n_envs=B, n_threads=1)) as world:
        world.reset()
        st = world.state()
        qpos = st.qpos.copy()
        arm = world.state_index.arm_q
        qpos[1, arm] = (0.1, -2.3, 2.95, -0.13, 0.54, 0.17)  # palm in the chassis (MuJoCo)
        qpos[2, arm] = (0.1, -2.16, 2.79, -0.13, 0.54, 0.17)  # palm just touching
        world.set_state(qpos, st.qvel)
        readings = StateProbe(world.model)(world.state())
        np.testing.assert_allclose(readings.arm_clearance, world.signals().arm_clearance)
    inp = make_input()
    inp = MonitorInput(inp.obs, inp.state, readings, inp.primary_action)
    r = ArmClearanceMonitor(ArmClearanceConfig(trip_clearance=0.0, release_clearance=0.03)).check(inp)
    # the sphere cover is conservative: a palm just touching reads inside (-8 mm)
    assert r.value[0] > 0.1 and r.value[1] < r.value[2] < 0
    assert_result(r, tripped=[False, True, True], clear=[True, False, False])
    assert "chassis" in r.reason


def test_grasp_trips_on_fingers_stopped_partway_only():
    from dataclasses import replace

    from wlm.hybrid.monitors import GraspConfig, GraspMonitor
    from wlm.sim import SimConfig, make_world
    from wlm.sim.state_probe import FingerOpening

    with make_world(SimConfig(n_envs=4, seed=0)) as world:
        world.reset()
        state = world.state()
    fingers = FingerOpening()
    stroke = DEFAULT_SPEC.params.finger_stroke
    qpos, qvel = state.qpos.copy(), state.qvel.copy()
    # open, closed on nothing, stopped on an object (40 %), passing 40 % while closing
    qpos[:, fingers._qpos] = np.array([1.0, 0.0, 0.4, 0.4])[:, None] * stroke
    qvel[:, fingers._qvel] = 0.0
    qvel[3, fingers._qvel] = -0.5 * stroke  # [m/s]: half the stroke per second
    state = replace(state, qpos=qpos, qvel=qvel)
    np.testing.assert_allclose(fingers(state), [1.0, 0.0, 0.4, 0.4])
    mon = GraspMonitor(GraspConfig())
    inp = make_input()
    r = mon.check(MonitorInput(inp.obs[:1].repeat(4, 0), state, inp.readings, np.zeros((4, 12))))
    np.testing.assert_allclose(r.value, [0.0, 0.0, 0.4, 0.0])
    assert r.tripped.tolist() == [False, False, True, False]
    assert r.clear.tolist() == [True, True, False, True]
    assert mon.covers == "arm"  # the WBC takes the arm, the policy keeps balancing
