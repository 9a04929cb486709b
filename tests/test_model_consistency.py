"""Pinocchio (URDF) and MuJoCo (MJCF) describe the same robot to machine precision."""

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from conftest import random_mj_state

TOL = 1e-9


@pytest.fixture(scope="module")
def states(mj_model):
    rng = np.random.default_rng(42)
    return [random_mj_state(mj_model, rng) for _ in range(20)]


def _mj_forward(mj_model, qpos, qvel):
    d = mujoco.MjData(mj_model)
    d.qpos[:], d.qvel[:] = qpos, qvel
    mujoco.mj_forward(mj_model, d)
    return d


def test_total_mass(mj_model, pin_model):
    assert sum(i.mass for i in pin_model.inertias) == pytest.approx(mj_model.body_mass.sum(), abs=TOL)


def test_roundtrip(mapping, states):
    for qpos, qvel in states:
        np.testing.assert_allclose(mapping.q_pin_to_mj(mapping.q_mj_to_pin(qpos)), qpos, atol=TOL)
        v = mapping.v_mj_to_pin(qpos, qvel)
        np.testing.assert_allclose(mapping.v_pin_to_mj(qpos, v), qvel, atol=TOL)


def test_com_and_body_poses(mj_model, pin_model, mapping, states):
    data = pin_model.createData()
    for qpos, qvel in states:
        d = _mj_forward(mj_model, qpos, qvel)
        q = mapping.q_mj_to_pin(qpos)
        np.testing.assert_allclose(pin.centerOfMass(pin_model, data, q), d.subtree_com[1], atol=TOL)
        pin.framesForwardKinematics(pin_model, data, q)
        for b in range(1, mj_model.nbody):
            name = mj_model.body(b).name
            oMf = data.oMf[pin_model.getFrameId(name, pin.BODY)]
            np.testing.assert_allclose(oMf.translation, d.xpos[b], atol=TOL, err_msg=name)
            np.testing.assert_allclose(oMf.rotation, d.xmat[b].reshape(3, 3), atol=TOL, err_msg=name)
        for s in range(mj_model.nsite):  # marker frames: IMU, grasp point
            name = mj_model.site(s).name
            oMf = data.oMf[pin_model.getFrameId(name, pin.BODY)]
            np.testing.assert_allclose(oMf.translation, d.site_xpos[s], atol=TOL, err_msg=name)


def test_mass_matrix_gravity_and_bias(mj_model, pin_model, mapping, states):
    data = pin_model.createData()
    for qpos, qvel in states:
        d = _mj_forward(mj_model, qpos, qvel)
        q, v = mapping.q_mj_to_pin(qpos), mapping.v_mj_to_pin(qpos, qvel)
        M = pin.crba(pin_model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        M_mj = np.zeros((mj_model.nv, mj_model.nv))
        mujoco.mj_fullM(mj_model, d, M_mj)
        np.testing.assert_allclose(mapping.mass_matrix_pin_to_mj(qpos, M), M_mj, atol=TOL)
        nle = pin.nonLinearEffects(pin_model, data, q, v)
        np.testing.assert_allclose(mapping.bias_pin_to_mj(qpos, qvel, nle, M), d.qfrc_bias, atol=TOL)
        g = pin.computeGeneralizedGravity(pin_model, data, q)
        d0 = _mj_forward(mj_model, qpos, np.zeros(mj_model.nv))
        np.testing.assert_allclose(mapping.force_pin_to_mj(qpos, g), d0.qfrc_bias, atol=TOL)


def test_mapping_is_batched(mapping, states):
    qpos = np.stack([s[0] for s in states])
    qvel = np.stack([s[1] for s in states])
    q = mapping.q_mj_to_pin(qpos)
    for k, (p, _) in enumerate(states):
        np.testing.assert_allclose(q[k], mapping.q_mj_to_pin(p), atol=0)
    v = mapping.v_mj_to_pin(qpos, qvel)
    np.testing.assert_allclose(v[3], mapping.v_mj_to_pin(*states[3]), atol=0)
