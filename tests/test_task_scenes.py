"""Every task scene compiles from the robot spec with the robot first and its two object joints
after it, so that the robot's slice of the state is the robot-only model's."""

import mujoco
import pytest

from wlm.robot_description.loaders import load_pinocchio
from wlm.robot_description.mjcf import to_mjcf
from wlm.robot_description.spec import DEFAULT_SPEC
from wlm.robot_description.state_mapping import StateMapping
from wlm.sim.scenes.baton import SWAY_JOINT, TRACK_JOINT, baton_model
from wlm.sim.scenes.door import HANDLE_JOINT, HINGE_JOINT, DoorConfig, door_model
from wlm.sim.scenes.fan import KNOB_JOINT, PLUNGER_JOINT, FanConfig, fan_model

SCENES = {
    "door": (lambda: door_model(DoorConfig()), (HINGE_JOINT, HANDLE_JOINT)),
    "fan": (lambda: fan_model(FanConfig()), (KNOB_JOINT, PLUNGER_JOINT)),
    "baton": (baton_model, (TRACK_JOINT, SWAY_JOINT)),
}


@pytest.mark.parametrize("scene", sorted(SCENES))
def test_scene_compiles_from_the_spec_with_the_robot_first(scene):
    build, object_joints = SCENES[scene]
    model = build()
    mapping = StateMapping(model, load_pinocchio())
    robot = mujoco.MjModel.from_xml_string(to_mjcf(DEFAULT_SPEC))
    assert (mapping.nq_mj, mapping.nv) == (robot.nq, robot.nv)
    assert mapping.object_joints == object_joints
    assert (model.nq, model.nv) == (robot.nq + 2, robot.nv + 2)
