"""The arm IK keeps the arm clear of the chassis: sphere cover, distance rows against finite
differences, and MuJoCo's own collision check at the IK's targets."""

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from wlm.robot_description import DEFAULT_SPEC
from wlm.robot_description.collision_spheres import arm_spheres, box_distance, box_normal
from wlm.wbc import WbcConfig
from wlm.wbc.controller import WholeBodyController


def test_box_distance_outside_inside_and_direction():
    c, h = np.zeros(3), np.array([0.1, 0.2, 0.3])
    p = np.array([[0.4, 0.0, 0.0],  # in front
                  [0.13, 0.24, 0.0],  # past a vertical edge
                  [0.0, 0.0, -0.25]])  # inside, nearest the bottom face
    d, n = box_distance(p, c, h), box_normal(p, c, h)
    np.testing.assert_allclose(d, [0.3, 0.05, -0.05])
    np.testing.assert_allclose(n, [[1, 0, 0], [0.6, 0.8, 0], [0, 0, -1]])


def test_box_normal_is_the_gradient_of_box_distance():
    c, h = np.array([0.05, -0.02, 0.1]), np.array([0.1, 0.2, 0.3])
    p = np.random.default_rng(1).uniform(-0.6, 0.6, size=(200, 3))
    n = box_normal(p, c, h)
    eps = 1e-7
    grad = np.stack([(box_distance(p + eps * e, c, h) - box_distance(p - eps * e, c, h))
                     / (2 * eps) for e in np.eye(3)], axis=-1)
    np.testing.assert_allclose(n, grad, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0)


def test_spheres_cover_the_arm_geoms():
    spheres = arm_spheres(DEFAULT_SPEC)
    frames = {s.frame for s in spheres}
    with_geoms = {n for n in DEFAULT_SPEC.arm_links[1:] if DEFAULT_SPEC.link(n).geoms}
    assert frames == with_geoms
    palm = DEFAULT_SPEC.link("arm_link6").geoms[0]
    half = np.asarray(palm.size)
    corner = np.asarray(palm.pos) + half  # every corner of the palm box lies in some sphere
    assert min(np.linalg.norm(corner - s.centre) - s.radius for s in spheres
               if s.frame == "arm_link6") <= 1e-9


def _rows(ctl, q):
    d = ctl.ik.data
    pin.computeJointJacobians(ctl.rm.model, d, q)
    pin.updateFramePlacements(ctl.rm.model, d)
    C, lo, _ = ctl.ik.clearance.rows(d)
    return C, lo, ctl.ik.clearance.distance.copy()


def test_distance_rows_match_finite_differences():
    # activation wide enough that every row is live
    ctl = WholeBodyController(WbcConfig(chassis_activation=10.0))
    rm = ctl.rm
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rm.neutral_stance()
        q[rm.arm_q] = rng.uniform(rm.arm_q_lo, rm.arm_q_hi)
        C, _, d0 = _rows(ctl, q)
        dq = rng.normal(size=len(rm.arm_q)) * 1e-6
        q1 = q.copy()
        q1[rm.arm_q] += dq
        _, _, d1 = _rows(ctl, q1)
        np.testing.assert_allclose(C @ dq, d1 - d0, atol=1e-10)


def _arm_chassis_contacts(q_arm, base_pitch: float = 0.0) -> float:
    """Deepest penetration [m] between an arm geom and the base geom in MuJoCo (0: none)."""
    from wlm.robot_description.loaders import load_mujoco

    m = load_mujoco()
    d = mujoco.MjData(m)
    d.qpos[2] = 1.0  # up in the air: only self-contacts
    d.qpos[3:7] = np.cos(base_pitch / 2), 0.0, np.sin(base_pitch / 2), 0.0
    for name, v in zip(DEFAULT_SPEC.arm_joints, q_arm):
        d.qpos[m.joint(name).qposadr[0]] = v
    mujoco.mj_forward(m, d)
    base = m.body("base").id
    arm = {m.body(n).id for n in DEFAULT_SPEC.arm_links}
    worst = 0.0
    for c in d.contact[:d.ncon]:
        b = {m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]}
        if base in b and b & arm:
            worst = max(worst, -c.dist)
    return worst


def _reach_low_and_close(cfg, pitch):
    """From a folded arm (as a policy may leave it at a hand-over) to a target low and close in
    front: (deepest arm-chassis penetration along the way [m], final position error [m])."""
    target = np.array([0.15, 0.0, -0.02])  # arm frame, in the protocol's test box
    folded = np.array([0.1, -2.16, 2.79, -0.13, 0.54, 0.17])
    ctl = WholeBodyController(cfg)
    q = ctl.rm.neutral_stance()
    q[3:7] = 0.0, np.sin(pitch / 2), 0.0, np.cos(pitch / 2)  # pinocchio: x y z w
    kin = ctl.rm.update(q, np.zeros(ctl.rm.nv))
    ctl.ik.reset(folded)
    worst = 0.0
    for _ in range(150):
        q[ctl.rm.arm_q] = ctl.ik.q_target
        ctl.ik.step(q, kin, target, ctl.default_gripper_rotation)
        worst = max(worst, _arm_chassis_contacts(ctl.ik.q_target, pitch))
    return worst, np.linalg.norm(ctl.ik.position_error)


@pytest.mark.parametrize("pitch", [0.0, 0.15])
def test_ik_reaching_low_and_close_keeps_the_palm_off_the_chassis(pitch):
    """Base level or pitched towards the gripper: without the rows the IK's targets put the
    palm into the chassis (MuJoCo's collision check), with them never, and they stop the gripper
    no farther from the target than the clearance they keep."""
    reach = lambda cfg: _reach_low_and_close(cfg, pitch)  # noqa: E731
    unguarded, err_u = reach(WbcConfig(chassis_activation=-1e9))
    assert unguarded > 0.002
    cfg = WbcConfig()
    guarded, err_g = reach(cfg)
    assert guarded == 0.0
    assert err_g <= err_u + cfg.chassis_clearance


@pytest.mark.parametrize("pitch", [0.0, 0.15])
def test_placo_ik_keeps_the_palm_off_the_chassis_as_well(pitch):
    """placo's self-collision constraint (the URDF's arm link boxes against the base box, kept
    `chassis_clearance` apart as the QP's spheres are) does what the QP's clearance rows do; it
    stops the gripper no farther from this target than that clearance and 1 cm (level 32 mm;
    the QP 20 mm level and 9 mm pitched)."""
    cfg = WbcConfig(ik_solver="placo")
    worst, err = _reach_low_and_close(cfg, pitch)
    assert worst == 0.0
    assert err < cfg.chassis_clearance + 0.01


def test_placo_ik_reaches_reachable_targets():
    """Targets made by forward kinematics of random arm configurations near the ready pose are
    reached to within a millimetre, as by the QP IK, and the joint limits hold."""
    import pinocchio as pin

    rng = np.random.default_rng(3)
    for solver in ("placo", "qp"):
        ctl = WholeBodyController(WbcConfig(ik_solver=solver))
        rm = ctl.rm
        for _ in range(4):
            q = rm.neutral_stance()
            goal = np.clip(q[rm.arm_q] + rng.uniform(-0.3, 0.3, 6), rm.arm_q_lo, rm.arm_q_hi)
            qg = q.copy()
            qg[rm.arm_q] = goal
            kin = rm.update(qg, np.zeros(rm.nv))
            pin.updateFramePlacements(rm.model, rm.data)
            p_goal, R_goal = rm.gripper_in_arm_frame(kin)
            kin = rm.update(q, np.zeros(rm.nv))
            ctl.ik.reset(q[rm.arm_q])
            for _ in range(200):
                assert ctl.ik.step(q, kin, p_goal, R_goal)
                assert np.all(ctl.ik.q_target >= rm.arm_q_lo) and np.all(ctl.ik.q_target <= rm.arm_q_hi)
            assert np.linalg.norm(ctl.ik.position_error) < 1e-3, solver


def test_the_simulator_reports_the_iks_clearance():
    """sim's Signals.arm_clearance (from link poses in the base frame, sensors) equals the IK's
    sphere model on Pinocchio's kinematics, at random arm angles and a pitched base."""
    from wlm.sim import SimConfig, make_world
    from wlm.wbc.clearance import ChassisClearance
    from wlm.wbc.model import RobotModel

    rng = np.random.default_rng(5)
    with make_world(SimConfig(n_envs=8, n_threads=1, seed=2)) as world:
        world.reset()
        st = world.state()
        qpos = st.qpos.copy()
        qpos[:, world.state_index.arm_q] += rng.uniform(-1.5, 1.5, (8, 6))
        pitch = rng.uniform(-0.3, 0.3, 8)
        qpos[:, 3:7] = np.stack([np.cos(pitch / 2), 0 * pitch, np.sin(pitch / 2), 0 * pitch], 1)
        world.set_state(qpos, np.zeros_like(st.qvel))
        sim_clearance = world.signals().arm_clearance
        q = world.state().q
    rm = RobotModel()
    data = rm.model.createData()
    clearance = ChassisClearance(WbcConfig(), rm)
    ref = []
    for qi in q:
        pin.forwardKinematics(rm.model, data, np.asarray(qi, float))
        pin.updateFramePlacements(rm.model, data)
        ref.append(clearance.distances(data)[0].min())
    assert (np.array(ref) < 0).any() and (np.array(ref) > 0.05).any()  # both sides seen
    np.testing.assert_allclose(sim_clearance, ref, atol=1e-9)
