"""One description of the arm-equipped wheel-legged robot, for Pinocchio/placo and MuJoCo."""

from .spec import DEFAULT_SPEC, RobotParams, RobotSpec, build_spec

__all__ = ["DEFAULT_SPEC", "RobotParams", "RobotSpec", "build_spec"]
