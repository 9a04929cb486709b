"""The paper's Table I reward terms and the three constraint costs, on torch or numpy arrays.

Convention (as in mujoco_playground): every term has a non-negative *kernel* (a function of the
state below) and a signed *scale* in `RewardScales`; the reward is sum(scale * kernel). The
default scales are the Table I coefficients, so e.g. the orientation penalty is
-1.2 * (g_x^2 + g_y^2). Rewards are per control step (no dt factor). A term whose scale is 0 is
not computed, so its inputs may be left None.

Readings of the paper (docs/design.md), chosen here:
- Orientation R_x, R_y: the x and y components of the projected gravity in the body frame
  (zero when level; sin of tilt for small angles).
- Leg motion: Table I prints -1e-7 (|qd|^2 - 2.5 |qdd|^2), which would *reward* joint
  acceleration; read as a sign typo, the kernel is |qd|^2 + 2.5 |qdd|^2 (a penalty on both).
- Body position tracking: p_base^cmd is the base position obtained by integrating the velocity
  command (`integrate_velocity_command`), compared in the horizontal plane (x, y, world frame).
- Arm limits: the hard joint limits of the robot spec, optionally shrunk to a soft fraction of
  the range (`soft_limit_fraction`, 1.0 = the paper's hard limits).

Beyond Table I (scale 0 by default): gripper_rot_tracking, exp(-k theta^2) with theta [rad] the
angle between the gripper's orientation and its command (the tasks turn the hand; Table I
tracks only its position); arm_clearance, max(margin - d, 0) [m] with d the smallest
distance of the arm's collision spheres to the chassis box (sim `Signals.arm_clearance`): a
palm that sags onto the body under a payload is penalised before it presses.

Costs (the constraint critic's channels, order `COST_NAMES`):
- arm_joint_limit: sum_i max(q_i - q_up_i, 0) + sum_i max(q_lo_i - q_i, 0)  [rad], the L1
  exceedance of the same limits as the reward terms.
- arm_centroid_distance: |P_arm - P_base| of the arm's and the base's centres of mass [m], by
  default in the horizontal plane (world x, y): the arm's centroid always sits above the base, so
  the 3-D distance never vanishes and the vertical part carries no tipping information.
  `centroid_horizontal=False` gives the paper's literal 3-D norm.
- arm_contact_force: sum over arm links (not the fingers' grasp contacts) of |f_link|_2 [N].

Shapes: N envs leading; vectors (N, 3), joint arrays (N, J), contact forces (N, L, 3).
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Any, Union

import numpy as np

from wlm.robot_description import DEFAULT_SPEC

from .config import FromDict

if TYPE_CHECKING:
    import torch

Array = Union["torch.Tensor", np.ndarray]

COST_NAMES: tuple[str, ...] = ("arm_joint_limit", "arm_centroid_distance", "arm_contact_force")


def _torch_of(x: Any):
    """The torch module if x is a tensor, else None (torch is never imported here for numpy)."""
    t = sys.modules.get("torch")
    return t if t is not None and isinstance(x, t.Tensor) else None


def _exp(x: Array) -> Array:
    t = _torch_of(x)
    return t.exp(x) if t is not None else np.exp(x)


def _sqrt(x: Array) -> Array:
    t = _torch_of(x)
    return t.sqrt(x) if t is not None else np.sqrt(x)


def _like(value: Any, ref: Array) -> Array:
    """A constant (tuple/array) as the same array type, dtype and device as `ref`."""
    t = _torch_of(ref)
    if t is not None:
        return t.as_tensor(value, dtype=ref.dtype, device=ref.device)
    return np.asarray(value, dtype=ref.dtype)


def _sqnorm(x: Array) -> Array:
    return (x * x).sum(-1)


# ---- Table I kernels (non-negative; the scale carries the sign) ------------------------------
def lin_vel_tracking(vx: Array, vx_cmd: Array, k: float = 7.5) -> Array:
    """exp(-k (vx_cmd - vx)^2); vx [m/s] forward base speed, (N,)."""
    return _exp(-k * (vx_cmd - vx) ** 2)


def ang_vel_tracking(wz: Array, wz_cmd: Array, k: float = 1.25) -> Array:
    """exp(-k (wz_cmd - wz)^2); wz [rad/s] yaw rate, (N,)."""
    return _exp(-k * (wz_cmd - wz) ** 2)


def acceleration(vx: Array, vx_last: Array) -> Array:
    """(vx_last - vx)^2 [m^2/s^2] between consecutive control steps, (N,)."""
    return (vx_last - vx) ** 2


def orientation(projected_gravity: Array) -> Array:
    """g_x^2 + g_y^2 of the unit gravity direction in the body frame (N, 3) -> (N,)."""
    return projected_gravity[..., 0] ** 2 + projected_gravity[..., 1] ** 2


def energy(torques: Array) -> Array:
    """|tau|^2 [Nm^2] of the motor torques (N, M) -> (N,)."""
    return _sqnorm(torques)


def leg_motion(leg_qd: Array, leg_qdd: Array, acc_weight: float = 2.5) -> Array:
    """|qd_leg|^2 + acc_weight |qdd_leg|^2 (sign-typo reading, see module doc), (N, 4) -> (N,)."""
    return _sqnorm(leg_qd) + acc_weight * _sqnorm(leg_qdd)


def gripper_pos_tracking(p_ee: Array, p_ee_cmd: Array, k: float = 5.0) -> Array:
    """exp(-k |p_ee - p_ee_cmd|^2); positions [m] in the arm frame, (N, 3) -> (N,)."""
    return _exp(-k * _sqnorm(p_ee - p_ee_cmd))


def rotation_angle_between(rotvec_a: Array, rotvec_b: Array) -> Array:
    """The angle [rad, 0..pi] of the rotation taking orientation b to orientation a, both given
    as rotation vectors (N, 3) -> (N,): 2 acos |<q_a, q_b>| of their unit quaternions."""
    t = _torch_of(rotvec_a)
    lib = t if t is not None else np

    def quat(v):
        angle = _sqrt(_sqnorm(v))
        half = 0.5 * angle
        # sin(a/2)/a, with its limit 1/2 at a = 0
        safe = lib.where(angle > 1e-9, angle, lib.ones_like(angle))
        k = lib.where(angle > 1e-9, lib.sin(half) / safe, 0.5 * lib.ones_like(angle))
        return lib.cos(half), v * k[..., None]

    wa, xa = quat(rotvec_a)
    wb, xb = quat(rotvec_b)
    dot = abs(wa * wb + (xa * xb).sum(-1))
    dot = dot.clip(max=1.0) if t is not None else np.minimum(dot, 1.0)
    return 2.0 * lib.arccos(dot)


def gripper_rot_tracking(rotvec_ee: Array, rotvec_ee_cmd: Array, k: float = 5.0) -> Array:
    """exp(-k theta^2), theta [rad] the angle between the gripper's orientation and its command
    (rotation vectors in the yaw frame, (N, 3) -> (N,))."""
    return _exp(-k * rotation_angle_between(rotvec_ee, rotvec_ee_cmd) ** 2)


def body_pos_tracking(p_base: Array, p_base_cmd: Array, k: float = 0.05) -> Array:
    """exp(-k |p_base - p_base_cmd|^2); world horizontal positions [m], (N, 2) -> (N,)."""
    return _exp(-k * _sqnorm(p_base - p_base_cmd))


def arm_upper_limit(arm_q: Array, upper: Array) -> Array:
    """sum_i max(q_i - q_up_i, 0)^2 [rad^2], (N, 6) -> (N,)."""
    return ((arm_q - upper).clip(min=0) ** 2).sum(-1)


def arm_lower_limit(arm_q: Array, lower: Array) -> Array:
    """sum_i min(q_i - q_lo_i, 0)^2 [rad^2], (N, 6) -> (N,)."""
    return ((arm_q - lower).clip(max=0) ** 2).sum(-1)


# ---- constraint costs --------------------------------------------------------------------------
def arm_clearance(clearance: Array, margin: float = 0.03) -> Array:
    """Penetration of the arm's collision spheres into a `margin` [m] around the chassis box:
    max(margin - clearance, 0) [m], growing before the arm touches (contact forces are zero
    until it presses, then spike; the WBC's IK keeps WbcConfig.chassis_clearance)."""
    t = _torch_of(clearance)
    gap = margin - clearance
    return t.clamp(gap, min=0.0) if t is not None else np.maximum(gap, 0.0)


def arm_joint_limit_cost(arm_q: Array, lower: Array, upper: Array) -> Array:
    """L1 limit exceedance sum_i max(q - q_up, 0) + max(q_lo - q, 0) [rad], (N, 6) -> (N,)."""
    return ((arm_q - upper).clip(min=0) + (lower - arm_q).clip(min=0)).sum(-1)


def arm_centroid_distance_cost(arm_centroid: Array, base_centroid: Array,
                               horizontal: bool = True) -> Array:
    """|P_arm - P_base| [m] of the centres of mass, world frame (N, 3) -> (N,); x, y only when
    `horizontal`."""
    d = arm_centroid - base_centroid
    if horizontal:
        d = d[..., :2]
    return _sqrt(_sqnorm(d))


def arm_contact_force_cost(arm_contact_forces: Array) -> Array:
    """sum over arm links of |f_link|_2 [N]; forces (N, L, 3) -> (N,)."""
    return _sqrt(_sqnorm(arm_contact_forces)).sum(-1)


def integrate_velocity_command(p_xy: Array, yaw: Array, vx_cmd: Array, wz_cmd: Array,
                               dt: float) -> tuple[Array, Array]:
    """One step of the commanded unicycle: the body-position command p_base^cmd.

    p_xy (N, 2) [m] world, yaw (N,) [rad]; vx_cmd [m/s] along the commanded heading, wz_cmd
    [rad/s]; dt [s] (0.02 at 50 Hz). Midpoint heading rule (second-order accurate). Reset p_xy and
    yaw to the base's own pose at episode start.
    """
    mid = yaw + 0.5 * wz_cmd * dt
    t = _torch_of(mid)
    if t is not None:
        step = t.stack((t.cos(mid), t.sin(mid)), -1)
    else:
        step = np.stack((np.cos(mid), np.sin(mid)), -1)
    return p_xy + (vx_cmd * dt)[..., None] * step, yaw + wz_cmd * dt


# ---- inputs, configs and sets ------------------------------------------------------------------
@dataclass
class RewardInputs:
    """Per-step quantities for the rewards and costs (torch or numpy, one kind per call).

    vx, vx_cmd, vx_last [m/s], wz, wz_cmd [rad/s]: (N,). projected_gravity (N, 3).
    torques (N, M) [Nm] motor torques. leg_qd [rad/s], leg_qdd [rad/s^2]: (N, 4).
    p_ee, p_ee_cmd (N, 3) [m] arm frame. rotvec_ee, rotvec_ee_cmd (N, 3) [rad] the gripper's
    orientation and its command, yaw frame. p_base, p_base_cmd (N, 2) [m] world horizontal.
    arm_q (N, 6) [rad]. arm_centroid, base_centroid (N, 3) [m] world.
    arm_contact_forces (N, L, 3) [N] net contact force on each arm link.
    arm_clearance (N,) [m] smallest distance of the arm's collision spheres to the chassis box.
    """

    vx: Array | None = None
    vx_cmd: Array | None = None
    vx_last: Array | None = None
    wz: Array | None = None
    wz_cmd: Array | None = None
    projected_gravity: Array | None = None
    torques: Array | None = None
    leg_qd: Array | None = None
    leg_qdd: Array | None = None
    p_ee: Array | None = None
    p_ee_cmd: Array | None = None
    rotvec_ee: Array | None = None
    rotvec_ee_cmd: Array | None = None
    p_base: Array | None = None
    p_base_cmd: Array | None = None
    arm_q: Array | None = None
    arm_centroid: Array | None = None
    base_centroid: Array | None = None
    arm_contact_forces: Array | None = None
    arm_clearance: Array | None = None

    def need(self, *names: str) -> list[Array]:
        missing = [n for n in names if getattr(self, n) is None]
        if missing:
            raise ValueError(f"RewardInputs is missing {', '.join(missing)}")
        return [getattr(self, n) for n in names]


def _arm_limits() -> tuple[tuple[float, ...], tuple[float, ...]]:
    lo, up = DEFAULT_SPEC.limits(DEFAULT_SPEC.arm_joints)
    return tuple(lo), tuple(up)


@dataclass(frozen=True)
class RewardScales:
    """Signed coefficient of each Table I term (0 disables the term)."""

    lin_vel_tracking: float = 1.0
    ang_vel_tracking: float = 1.0
    acceleration: float = -0.1
    orientation: float = -1.2
    energy: float = -1e-5
    leg_motion: float = -1e-7
    gripper_pos_tracking: float = 1.0
    body_pos_tracking: float = 1.0
    arm_upper_limit: float = -10.0
    arm_lower_limit: float = -10.0
    arm_clearance: float = 0.0  # not in Table I: the arm kept off the chassis [per m inside]
    gripper_rot_tracking: float = 0.0  # not in Table I: the hand's orientation to its command


@dataclass(frozen=True)
class RewardConfig(FromDict):
    """Scales, kernel widths and arm limits shared by the rewards and the joint-limit cost.

    arm_lower / arm_upper [rad]: default the robot spec's arm joint limits (arm_j1..arm_j6).
    soft_limit_fraction: the limits used are the range's centre +- fraction * half-range.
    """

    scales: RewardScales = field(default_factory=RewardScales)
    lin_vel_k: float = 7.5
    ang_vel_k: float = 1.25
    gripper_pos_k: float = 5.0
    gripper_rot_k: float = 5.0  # [1/rad^2]
    body_pos_k: float = 0.05
    leg_acc_weight: float = 2.5
    arm_lower: tuple[float, ...] = field(default_factory=lambda: _arm_limits()[0])
    arm_upper: tuple[float, ...] = field(default_factory=lambda: _arm_limits()[1])
    soft_limit_fraction: float = 1.0
    centroid_horizontal: bool = True
    clearance_margin: float = 0.03  # [m] around the chassis box (arm_clearance term)

    def __post_init__(self) -> None:
        if len(self.arm_lower) != len(self.arm_upper):
            raise ValueError("arm_lower and arm_upper differ in length")
        if not 0.0 < self.soft_limit_fraction <= 1.0:
            raise ValueError("soft_limit_fraction must be in (0, 1]")

    def limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) arm limits [rad] after the soft fraction, float64 arrays (6,)."""
        lo, up = np.asarray(self.arm_lower, float), np.asarray(self.arm_upper, float)
        mid, half = 0.5 * (lo + up), 0.5 * (up - lo) * self.soft_limit_fraction
        return mid - half, mid + half


class RewardSet:
    """Sum of scaled Table I terms; per-term values for logging as `reward/<name>`."""

    def __init__(self, config: RewardConfig | None = None):
        self.cfg = config or RewardConfig()
        self._lower, self._upper = self.cfg.limits()
        c = self.cfg
        # the exp kernels' widths, read at every compute: a curriculum may sharpen them
        # (`set_kernel_k`) while the config stays as it was given
        self.kernel_k: dict[str, float] = {
            "lin_vel_tracking": c.lin_vel_k, "ang_vel_tracking": c.ang_vel_k,
            "gripper_pos_tracking": c.gripper_pos_k, "gripper_rot_tracking": c.gripper_rot_k,
            "body_pos_tracking": c.body_pos_k}
        k = self.kernel_k
        self.kernels: dict[str, Callable[[RewardInputs], Array]] = {
            "lin_vel_tracking": lambda s: lin_vel_tracking(*s.need("vx", "vx_cmd"),
                                                           k["lin_vel_tracking"]),
            "ang_vel_tracking": lambda s: ang_vel_tracking(*s.need("wz", "wz_cmd"),
                                                           k["ang_vel_tracking"]),
            "acceleration": lambda s: acceleration(*s.need("vx", "vx_last")),
            "orientation": lambda s: orientation(*s.need("projected_gravity")),
            "energy": lambda s: energy(*s.need("torques")),
            "leg_motion": lambda s: leg_motion(*s.need("leg_qd", "leg_qdd"), c.leg_acc_weight),
            "gripper_pos_tracking": lambda s: gripper_pos_tracking(
                *s.need("p_ee", "p_ee_cmd"), k["gripper_pos_tracking"]),
            "gripper_rot_tracking": lambda s: gripper_rot_tracking(
                *s.need("rotvec_ee", "rotvec_ee_cmd"), k["gripper_rot_tracking"]),
            "body_pos_tracking": lambda s: body_pos_tracking(
                *s.need("p_base", "p_base_cmd"), k["body_pos_tracking"]),
            "arm_upper_limit": lambda s: arm_upper_limit(
                s.need("arm_q")[0], _like(self._upper, s.arm_q)),
            "arm_lower_limit": lambda s: arm_lower_limit(
                s.need("arm_q")[0], _like(self._lower, s.arm_q)),
            "arm_clearance": lambda s: arm_clearance(s.need("arm_clearance")[0],
                                                     c.clearance_margin),
        }
        self.scales = {f.name: getattr(c.scales, f.name) for f in fields(RewardScales)}
        self.active = tuple(n for n, s in self.scales.items() if s != 0.0)

    def set_kernel_k(self, name: str, k: float) -> None:
        """Width k of the exp kernel `name` from the next compute on ([1/unit^2] of its error:
        1/m^2 for gripper_pos_tracking, 1/rad^2 for gripper_rot_tracking)."""
        if name not in self.kernel_k:
            raise KeyError(f"{name!r} has no kernel width; those with one: {sorted(self.kernel_k)}")
        if not k > 0.0:
            raise ValueError(f"kernel width of {name} must be > 0, got {k!r}")
        self.kernel_k[name] = float(k)

    def compute(self, inputs: RewardInputs) -> tuple[Array, dict[str, Array]]:
        """(total (N,), {name: scaled term (N,)}) over the active terms."""
        terms = {n: self.scales[n] * self.kernels[n](inputs) for n in self.active}
        total = sum(terms.values())
        return total, terms

    def max_reward(self, names: tuple[str, ...] = ("gripper_pos_tracking",)) -> float:
        """Largest per-step value of the named terms together (exp kernels peak at 1, the
        penalties at 0): the curriculum's reference maximum."""
        exp_terms = {"lin_vel_tracking", "ang_vel_tracking", "gripper_pos_tracking",
                     "body_pos_tracking"}
        return float(sum(max(self.scales[n], 0.0) for n in names if n in exp_terms))

    @staticmethod
    def log_dict(terms: dict[str, Array], prefix: str = "reward") -> dict[str, float]:
        """{"reward/<name>": batch mean} for a logger."""
        return {f"{prefix}/{n}": float(v.mean()) for n, v in terms.items()}


class CostSet:
    """The three constraint costs, stacked (N, K) in `COST_NAMES` order."""

    names: tuple[str, ...] = COST_NAMES

    def __init__(self, config: RewardConfig | None = None):
        self.cfg = config or RewardConfig()
        self._lower, self._upper = self.cfg.limits()

    def compute(self, inputs: RewardInputs) -> tuple[Array, dict[str, Array]]:
        """(costs (N, K), {name: cost (N,)})."""
        q = inputs.need("arm_q")[0]
        terms = {
            "arm_joint_limit": arm_joint_limit_cost(q, _like(self._lower, q),
                                                    _like(self._upper, q)),
            "arm_centroid_distance": arm_centroid_distance_cost(
                *inputs.need("arm_centroid", "base_centroid"), self.cfg.centroid_horizontal),
            "arm_contact_force": arm_contact_force_cost(*inputs.need("arm_contact_forces")),
        }
        vals = [terms[n] for n in self.names]
        t = _torch_of(q)
        stacked = t.stack(vals, -1) if t is not None else np.stack(vals, -1)
        return stacked, terms

    @staticmethod
    def log_dict(terms: dict[str, Array]) -> dict[str, float]:
        return RewardSet.log_dict(terms, prefix="cost")
