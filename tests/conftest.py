import os

# the gripper camera's tests render offscreen: a headless GL context unless one was chosen (read
# when mujoco is first imported, which collection does)
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest


@pytest.fixture(scope="session")
def mj_model():
    from wlm.robot_description.loaders import load_mujoco

    return load_mujoco()


@pytest.fixture(scope="session")
def pin_model():
    from wlm.robot_description.loaders import load_pinocchio

    return load_pinocchio()


@pytest.fixture(scope="session")
def mapping(mj_model, pin_model):
    from wlm.robot_description.state_mapping import StateMapping

    return StateMapping(mj_model, pin_model)


def random_mj_state(mj_model, rng: np.random.Generator):
    """A random MuJoCo qpos (joints within their ranges) and qvel."""
    qpos = np.zeros(mj_model.nq)
    qpos[0:3] = rng.normal(size=3)
    quat = rng.normal(size=4)
    qpos[3:7] = quat / np.linalg.norm(quat)
    for j in range(1, mj_model.njnt):
        lo, hi = mj_model.jnt_range[j] if mj_model.jnt_limited[j] else (-np.pi, np.pi)
        qpos[mj_model.jnt_qposadr[j]] = rng.uniform(lo, hi)
    return qpos, rng.normal(size=mj_model.nv)
