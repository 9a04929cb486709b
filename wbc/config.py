"""`WbcConfig`: every gain, weight, limit and solver bound of the whole-body controller.

Units are SI throughout (m, rad, s, N, Nm, kg). The defaults are tuned for `DEFAULT_SPEC` on flat
ground at friction 1.0 with the 50 Hz control period of `sim/`. Nothing in `wbc/` hard-codes a
figure that is not either here or read from the robot model / spec.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from wlm.robot_description import DEFAULT_SPEC
from wlm.robot_description.mjcf import MjcfOptions
from wlm.sim.config import CONTROL_DT

_MJCF = MjcfOptions()
_P = DEFAULT_SPEC.params


@dataclass
class WbcConfig:
    """Configuration of `wbc.controller.WholeBodyController` (one flat, typed object)."""

    # ---- timing -------------------------------------------------------------------------------
    control_dt: float = CONTROL_DT  # [s] the action is held this long (50 Hz)
    gravity: float = 9.81  # [m/s^2]

    # ---- reduced model: sagittal wheel-inverted pendulum, discrete LQR -------------------------
    # state: (x - x_ref [m], lean [rad], xdot - vx_ref [m/s], lean rate [rad/s]); input: the sum
    # of both wheel torques [Nm]
    lqr_q: tuple[float, float, float, float] = (20.0, 50.0, 100.0, 1.0)
    lqr_r: float = 0.1
    lqr_relinearize_tol: float = 0.03  # relative change of (M, l, I) that triggers a new DARE
    lqr_min_period: int = 5  # [control steps] at most one DARE per this many steps
    position_error_max: float = 0.25  # [m] clamp on the integrated position error (anti-windup)
    vx_accel_max: float = 5.0  # [m/s^2] slew limit of the forward speed reference
    # [m/s] the speed reference saturates here: at the wheels' 20 rad/s limit the motors have no
    # torque left to catch a lean, so commands beyond it are clipped with margin for balance
    vx_max: float = 0.75 * _P.leg_velocity * _P.wheel_radius
    # yaw rate: state (integral of wz error [rad], wz error [rad/s]); input: differential torque
    # d [Nm], left = tau/2 - d, right = tau/2 + d
    yaw_lqr_q: tuple[float, float] = (10.0, 5.0)
    yaw_lqr_r: float = 0.1
    yaw_integral_max: float = 0.3  # [rad]
    wz_accel_max: float = 3.0  # [rad/s^2] slew limit of the yaw-rate reference
    # ---- sagittal balance as a constrained MPC (wbc.balance_mpc); "lqr": the LQR alone -------
    balance: str = "lqr"
    mpc_horizon: int = 20  # [control steps] (0.4 s)
    mpc_wheel_speed_max: float = 0.9 * _P.leg_velocity  # [rad/s] wheel relative to the body
    mpc_lean_max: float = 0.35  # [rad] soft bound on the predicted lean
    mpc_slack_weight: float = 1e5  # quadratic penalty on the soft bounds' slack
    mpc_slack_linear: float = 1e3  # linear penalty (exact for small violations)
    mpc_max_iter: int = 100  # cold starts (wbc.qp.DenseQP) take 5-30
    mpc_time_limit: float | None = None  # [s] a slower solve counts as failed (real-time loops)
    # pitch-torque offset (wbc.balance.PitchOffsetEstimator), for the LQR and the MPC alike:
    # fraction of the one-step least-squares correction taken per step (0: off)
    offset_gain: float = 0.0  # 0.03 measured best (wlm experiment balance); off: see docs/design.md
    offset_max: float = 6.0  # [Nm] bound on the estimated pitch torque
    offset_gate_lean_rate: float = 0.3  # [rad/s] it learns only below this lean rate ...
    offset_gate_speed: float = 0.35  # [m/s] ... and this speed error
    wheel_torque_limit: float = 5.0  # [Nm] per wheel: traction at friction ~1 (docs/design.md)
    # traction control (wbc.traction): a wheel slips when its rim and hub speeds part by this much
    slip_threshold: float = 0.15  # [m/s]
    traction_backoff: float = 0.7  # on slip, the bound becomes this fraction of what slipped
    traction_torque_min: float = 1.0  # [Nm] the bound never drops below this
    # [Nm/s] a bound regrows at this rate while its wheel rolls: fast, since a wheel that spun in
    # the air after a sideways push must carry the robot again as soon as it lands
    traction_recovery: float = 20.0

    # ---- whole-body QP (task-space inverse dynamics, proxsuite) -------------------------------
    # [m] target: 3.5 cm below the spec's stance (0.295 m), the centre of mass lower over the
    # wheels' contact line when a sideways push lifts a wheel (15 N s, seeds 1-3: 27 % falls at
    # the stance with roll_weight 10, 6.2 % here with roll_weight 1; docs/design.md)
    base_height: float = 0.26
    height_rate_max: float = 0.05  # [m/s] the height target moves to base_height at this rate
    height_kp: float = 100.0  # [1/s^2]
    height_kd: float = 16.0  # [1/s]
    height_weight: float = 10.0
    roll_kp: float = 100.0
    roll_kd: float = 16.0
    # soft: levelling the base hard, on the two contacts the QP assumes, extended the grounded
    # leg and drew a lifted wheel further up after a sideways push
    roll_weight: float = 1.0
    leg_kp: float = 200.0  # [1/s^2] leg joint posture
    leg_kd: float = 25.0  # [1/s]
    leg_weight: float = 1.0
    contact_lateral_weight: float = 100.0  # soft lateral no-slip difference of the two wheels
    arm_accel_weight: float = 0.1  # arm/finger joints: zero relative acceleration (held by PD)
    accel_reg: float = 1e-4  # Tikhonov weight on all accelerations
    force_reg: float = 1e-5  # Tikhonov weight on contact forces (lateral rows are coaxial)
    friction: float = 0.7  # lateral friction pyramid coefficient used by the QP
    normal_force_min: float = 5.0  # [N] per wheel
    joint_limit_margin: float = 0.03  # [rad] kept clear of leg joint limits
    torque_margin: float = 0.5  # [Nm] kept clear of the motor limits inside the QP
    qp_max_iter: int = 30  # warm-started solves take 1-5; proxsuite often reports an
    # infeasible QP as max_iter, so this bound is also what an infeasible step costs (~2 ms)
    qp_eps_abs: float = 1e-6
    # [s] a solve slower than this counts as a timeout and falls back; for a loop that runs in
    # real time. None: no wall-clock check, which keeps simulated runs independent of the
    # machine's load (a busy core once turned 75 of 192k solves into fallbacks)
    qp_time_limit: float | None = None
    qp_warm_start: bool = True  # start each solve from the last (see wbc.qp.DenseQP)

    # ---- arm: differential IK QP, position targets --------------------------------------------
    ik_solver: str = "qp"  # "qp": wbc.arm_ik (proxsuite); "placo": wbc.arm_ik_placo
    ik_iterations: int = 1  # IK steps per control step
    ik_gain: float = 0.8  # fraction of the task error removed per IK step
    ik_position_weight: float = 1.0
    ik_orientation_weight: float = 0.02  # [1/rad^2 relative to 1/m^2]
    ik_posture_weight: float = 1e-5
    ik_damping: float = 1e-4
    ik_step_max: float = 0.012  # [m] largest position error fed to one IK step (limits the
    # gripper's speed to ~ik_gain * ik_step_max / control_dt: fast arm swings pitch the base)
    ik_velocity_scale: float = 1.0  # fraction of the arm's speed limits used by IK
    # arm-chassis clearance rows of the IK (wbc.clearance): the arm must not press on the body
    # [m] kept between the arm's spheres and the base box. 3 cm, not 1: an untold payload sags
    # the arm's PD ~3 cm below its targets, and with 1 cm the palm struck the chassis (> 50 N,
    # a fall) after low, close targets in 3 of 240 episodes at 1 kg and 4 of 48 at 1.5 kg; with
    # 3 cm in 0 of 240 and 1 of 48, nominal gripper error unchanged (6.5 mm median)
    chassis_clearance: float = 0.03
    chassis_activation: float = 0.05  # [m] a row is active within this of the clearance
    chassis_gain: float = 0.5  # fraction of the remaining gap the arm may close per IK step
    chassis_push_max: float = 0.01  # [m] largest push-out one IK step is asked for
    arm_pd_kp: tuple[float, ...] = _MJCF.arm_kp  # [Nm/rad] the sim's arm position actuators
    arm_pd_kd: tuple[float, ...] = _MJCF.arm_kd  # [Nm s/rad] their damping
    # untold load at the grasp point (wbc.payload), estimated from the arm servos' effort and fed
    # back into the model: fraction of the one-step least-squares correction taken per step
    # (0: off)
    payload_gain: float = 0.03  # 0.1 converges in 1 s but reads latency and noise as load
    payload_max: float = 3.0  # [kg] bound on the estimate
    payload_regularization: float = 1.0  # [(N m/kg)^2] keeps the step small where g J_z ~ 0
    arm_feedforward: bool = True  # add tau_ff / kp to the targets (gravity and base coupling)
    arm_feedforward_max: float = 0.3  # [rad] cap on that offset
    # [Nm] of the feed-forward beyond the arm's gravity torque (base coupling, inertia) at most
    # this much: taken in full it swung the arm's targets after pushes and under a late state
    # (an untold 1 kg, a 10 N s push and 20 ms latency: 37.5 % falls, 8.3 % with 1 Nm, 6.2 %
    # with gravity alone, whose arm then rang with the yaw loop under 1.5 kg: wz RMSE 0.29)
    arm_feedforward_dynamic_max: float = 1.0

    # ---- reachable workspace (arm frame: yaw frame, origin at base + arm mount) --------------
    shoulder_height: float = _P.j1_height  # [m] j2 above the arm frame origin
    reach_max: float = 0.95 * (_P.upper_arm_length + _P.forearm_length + _P.wrist_to_grasp)
    reach_min: float = 0.15  # [m] from the shoulder
    target_z_min: float = -0.2  # [m] arm frame: keep the gripper clear of the ground
    target_x_min: float = -0.1  # [m] arm frame: keep the gripper off the body

    # ---- faults and the safe damped action ------------------------------------------------------
    lean_max: float = 0.6  # [rad] lean beyond this is a diverging balance state
    lean_rate_max: float = 6.0  # [rad/s]
    speed_max: float = 3.0  # [m/s] axle ground speed beyond this is diverging
    safe_leg_kp: float = 40.0  # [Nm/rad] fallback leg PD
    safe_leg_kd: float = 2.0  # [Nm s/rad]
    safe_wheel_kd: float = 0.3  # [Nm s/rad] fallback wheel damping
    leg_torque_limit: float = _P.leg_effort  # [Nm]

    def __post_init__(self):
        if self.balance not in ("mpc", "lqr"):
            raise ValueError(f"WbcConfig.balance must be 'mpc' or 'lqr', got {self.balance!r}")
        if self.ik_solver not in ("qp", "placo"):
            raise ValueError(f"WbcConfig.ik_solver must be 'qp' or 'placo', got {self.ik_solver!r}")
        if self.mpc_horizon < 1:
            raise ValueError(f"WbcConfig.mpc_horizon must be >= 1, got {self.mpc_horizon}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def preset(cls, name: str) -> "WbcConfig":
        """A named variant (PRESETS): the default, or the balance layer's alternatives."""
        if name not in PRESETS:
            raise ValueError(f"no WBC preset {name!r}; choose one of {', '.join(PRESETS)}")
        return cls(**PRESETS[name])


# the balance layer's variants, compared side by side by `wlm experiment balance`
PRESETS: dict[str, dict] = {
    "default": {},
    "no_estimate": {"payload_gain": 0.0},  # blind to an untold load
    # the LQR with the pitch-offset estimate instead of the load's
    "offset": {"offset_gain": 0.03, "payload_gain": 0.0},
    "mpc": {"balance": "mpc"},  # the casadi MPC
    "placo": {"ik_solver": "placo"},  # the arm IK as placo tasks
}
