"""Configuration of the batched simulation (one place for its figures)."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class ResetConfig:
    """Seeded randomisation of the initial state."""

    leg_q_noise: float = 0.05  # [rad] std on hip and knee around the nominal stance
    arm_q_noise: float = 0.1  # [rad] std on arm joints around the ready pose
    yaw_range: float = 3.14159  # [rad] initial yaw uniform in [-yaw_range, yaw_range]
    base_xy_range: float = 0.0  # [m] initial x, y uniform in [-range, range]
    velocity_noise: float = 0.0  # [m/s, rad/s] std on every generalised velocity
    gripper_opening: float = 1.0  # initial opening in [0, 1]


CONTROL_DT = 0.02  # [s] the 50 Hz control period: the world's, the controllers', the monitors'


@dataclass(frozen=True)
class SimConfig:
    n_envs: int = 16
    n_threads: int | None = None  # None: every core
    control_dt: float = CONTROL_DT  # [s]
    seed: int = 0
    enforce_speed_limit: bool = True  # no torque that drives a joint further past its speed limit
    reset: ResetConfig = field(default_factory=ResetConfig)
    # anti-windup clamps of the observed command-error integrals [m], [rad] (the WBC's own)
    error_integral_limits: tuple[float, float] = (0.25, 0.3)

    def __post_init__(self):
        if self.n_envs < 1:
            raise ValueError(f"n_envs must be >= 1, got {self.n_envs}")
        if self.control_dt <= 0:
            raise ValueError(f"control_dt must be positive, got {self.control_dt}")
        if min(self.error_integral_limits) <= 0:
            raise ValueError(f"error_integral_limits must be positive, got "
                             f"{self.error_integral_limits}")
        if self.n_threads is not None and self.n_threads < 1:
            raise ValueError(f"n_threads must be >= 1 or None, got {self.n_threads}")
