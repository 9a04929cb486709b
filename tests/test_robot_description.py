import dataclasses
import math

import pytest

from wlm.robot_description import DEFAULT_SPEC, RobotParams, build_spec
from wlm.robot_description.generate import MJCF_PATH, URDF_PATH, rendered, stale_files
from wlm.robot_description.loaders import ModelFileError, load_mujoco, load_pinocchio


def test_committed_model_files_are_fresh():
    stale = stale_files()
    assert not stale, f"regenerate with `python -m wlm.robot_description.generate`: {stale}"


def test_stale_check_catches_a_changed_figure():
    changed = build_spec(RobotParams(base_mass=5.0))
    assert set(stale_files(changed)) == {URDF_PATH, MJCF_PATH}
    assert changed.hash() != DEFAULT_SPEC.hash()


def test_groups_limits_and_names():
    s = DEFAULT_SPEC
    assert s.groups["leg"] == ("l_hip", "l_knee", "r_hip", "r_knee")
    assert s.groups["wheel"] == ("l_wheel", "r_wheel")
    assert len(s.groups["arm"]) == 6 and len(s.groups["gripper"]) == 2
    lo, hi = s.limits(["arm_j2"])
    assert (lo[0], hi[0]) == (-2.963, 0.181)
    assert s.joint("l_wheel").kind == "continuous" and s.joint("l_wheel").axis == (0.0, 0.0, 1.0)
    link_names = {l.name for l in s.links}
    assert not link_names & set(s.joint_names)
    assert set(s.contact_frames) <= link_names
    assert s.total_mass == pytest.approx(13.708, abs=1e-6)  # docs/design.md: about 13.7 kg
    assert set(s.nominal) == set(s.joint_names)


def test_unknown_joint_names_the_known_ones():
    with pytest.raises(KeyError, match="l_hip"):
        DEFAULT_SPEC.joint("left_hip")


def test_clashing_link_and_joint_names_rejected():
    spec = DEFAULT_SPEC
    bad_links = list(spec.links)
    i = next(k for k, l in enumerate(bad_links) if l.name == "l_thigh")
    bad_links[i] = dataclasses.replace(bad_links[i], name="l_hip")
    with pytest.raises(ValueError):
        from wlm.robot_description.spec import _validate

        _validate(dataclasses.replace(spec, links=tuple(bad_links)))


def test_stance_height_puts_the_wheels_on_the_ground(mj_model):
    import mujoco

    d = mujoco.MjData(mj_model)
    d.qpos[2] = DEFAULT_SPEC.stance_base_height()
    d.qpos[3] = 1.0
    for name, value in DEFAULT_SPEC.nominal.items():
        d.qpos[mj_model.joint(name).qposadr[0]] = value
    mujoco.mj_kinematics(mj_model, d)
    for wheel in DEFAULT_SPEC.wheel_links:
        assert d.body(wheel).xpos[2] == pytest.approx(DEFAULT_SPEC.params.wheel_radius, abs=1e-9)


def test_missing_and_malformed_model_files(tmp_path):
    with pytest.raises(ModelFileError, match="not found"):
        load_mujoco(tmp_path / "nope.xml")
    with pytest.raises(ModelFileError, match="not found"):
        load_pinocchio(tmp_path / "nope.urdf")
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body></mujoco>")
    with pytest.raises(ModelFileError, match="cannot parse"):
        load_mujoco(bad)
    bad_urdf = tmp_path / "bad.urdf"
    bad_urdf.write_text("<robot name='x'><link name='a'/><joint")
    with pytest.raises(ModelFileError):
        load_pinocchio(bad_urdf)


def test_urdf_without_a_spec_joint_is_called_stale(tmp_path):
    text = rendered()[URDF_PATH]
    # drop the right finger (link + joint) so the URDF no longer matches the spec
    start = text.index('<joint name="finger_r"')
    text = text[:start] + text[text.index("</joint>", start) + len("</joint>"):]
    start = text.index('<link name="finger_r_link">')
    text = text[:start] + text[text.index("</link>", start) + len("</link>"):]
    path = tmp_path / "old.urdf"
    path.write_text(text)
    with pytest.raises(ModelFileError, match="finger_r"):
        load_pinocchio(path)


def test_wheel_frame_z_points_along_base_y(pin_model):
    import numpy as np
    import pinocchio as pin

    data = pin_model.createData()
    q = pin.neutral(pin_model)
    pin.framesForwardKinematics(pin_model, data, q)
    for wheel in DEFAULT_SPEC.wheel_links:
        rot = data.oMf[pin_model.getFrameId(wheel)].rotation
        np.testing.assert_allclose(rot[:, 2], [0, 1, 0], atol=1e-12)
    assert math.isclose(DEFAULT_SPEC.params.wheel_radius, 0.08)
