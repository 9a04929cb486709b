"""The viewer's geometry source: body poses match the world's own kinematics, quaternions the
rotation they stand for, and a robot-only model has no scene objects."""

import numpy as np
from scipy.spatial.transform import Rotation

from wlm.sim import SimConfig, make_world
from wlm.sim.scene_geometry import SceneGeometry, quat_xyzw


def test_poses_are_the_worlds_and_quaternions_round_trip():
    with make_world(SimConfig(n_envs=1, n_threads=1)) as world:
        for _ in range(5):
            world.step(np.zeros((1, 12)))
        geo = SceneGeometry(world.model)
        poses = geo.poses(world.full_qpos[0])
        sig = world.signals()
        np.testing.assert_allclose(poses["base"][:3, 3], sig.base_pos_world[0], atol=1e-9)
        np.testing.assert_allclose(poses["base"][:3, :3], sig.base_rot_world[0], atol=1e-9)
        assert geo.objects == [] and geo.object_geoms() == []
        assert {link.name for link in geo.links} <= set(poses)
    R = Rotation.from_rotvec([0.3, -0.2, 1.1]).as_matrix()
    np.testing.assert_allclose(Rotation.from_quat(quat_xyzw(R)).as_matrix(), R, atol=1e-12)
