"""Load the committed model files into Pinocchio and MuJoCo, with errors that say what to do."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .generate import MJCF_PATH, URDF_PATH
from .spec import DEFAULT_SPEC, RobotSpec


class ModelFileError(RuntimeError):
    """A model file is missing or cannot be parsed."""


def _existing(path: Path | str, what: str) -> Path:
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(
            f"{what} model file not found: {path}. Regenerate it with "
            "`python -m wlm.robot_description.generate` or pass the right path.")
    return path


def load_mujoco(path: Path | str = MJCF_PATH):
    """The MuJoCo model of the robot (MJCF with free joint, actuators and sensors)."""
    import mujoco

    path = _existing(path, "MJCF")
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except ValueError as exc:  # MuJoCo reports XML and schema errors as ValueError
        raise ModelFileError(f"cannot parse MJCF model {path}: {exc}") from exc


def load_pinocchio(path: Path | str = URDF_PATH, spec: RobotSpec = DEFAULT_SPEC):
    """The Pinocchio model (free-flyer root) with the spec's rotor armature on each joint.

    URDF has no armature field, so it is set here from the spec; MuJoCo has it in the MJCF, and
    the two mass matrices then agree.
    """
    import pinocchio as pin

    path = _existing(path, "URDF")
    try:
        model = pin.buildModelFromUrdf(str(path), pin.JointModelFreeFlyer())
    except (RuntimeError, ValueError) as exc:
        raise ModelFileError(f"cannot parse URDF model {path}: {exc}") from exc
    armature = np.zeros(model.nv)
    for joint in spec.joints:
        if not model.existJointName(joint.name):
            raise ModelFileError(f"URDF {path} lacks joint {joint.name!r}: it is stale, "
                                 "regenerate it with `python -m wlm.robot_description.generate`")
        armature[model.idx_vs[model.getJointId(joint.name)]] = joint.armature
    model.armature = armature
    return model
