"""`ArmChassisGuard`: the learned policy's arm targets kept clear of the robot's own chassis.

The WBC's arm IK keeps its targets `WbcConfig.chassis_clearance` off the chassis; the cloned
network copies where the WBC's arm goes but not that bound, and under a payload it is not told of
the arm's PD sags a few cm below its target, so a target low and close in front folds the palm
onto the chassis (more than 50 N there counts as a fall). The guard is the same kind of limit as
the joint-range clip the policy controller already applies to its arm targets: a kinematic bound
on the commanded pose, from the arm's sphere model (robot_description.collision_spheres).

Each step, per world, with c(q) the sphere-to-chassis clearance [m] of arm angles q:

- droop = c(last target) - c(measured arm), clipped to [0, droop_max]: how far the arm hangs
  below what it was told (a payload shows up here within a step or two);
- floor = margin + droop: the clearance a target must keep so that the arm itself keeps margin;
- bound = floor + (1 - approach) * max(c(measured) - floor, 0): a target may close only a
  fraction `approach` of the arm's remaining gap to the floor per step, so the arm comes in
  slowly instead of swinging its payload onto the chassis;
- a proposal below the bound is moved back along the segment from the last target to it, to
  the furthest point that keeps the bound (bisection); if none does, the last target moves a
  tenth of the way to the ready pose (`retreat`), so that a network proposing the same step
  again and again does not hold its arm where it is for good.

Before that, targets are clipped to the joint ranges less `velocity_lead` times the speed of a
joint running towards its limit (a margin alone did not stop the PD carrying the wrist past its
limit: 3 cm of it still left 13 mrad of overrun).

Measured on the shipped policy, 144 episodes per case (docs/design.md has the table): falls
under an untold 1.5 kg 9 -> 0 over seeds 1-3 and 5 -> 1 over seeds 4-6 (the WBC 1 and 2),
nominal tracking unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wlm.robot_description import DEFAULT_SPEC, RobotSpec
from wlm.robot_description.arm_sphere_kinematics import ArmSphereKinematics

from .config import FromDict


@dataclass(frozen=True)
class ArmGuardConfig(FromDict):
    margin: float = 0.04  # [m] clearance the measured arm keeps off the chassis
    approach: float = 0.15  # fraction of the gap to the floor a target may close per step
    droop_max: float = 0.05  # [m] largest sag added to the margin
    bisection_steps: int = 5  # halvings of the segment last target -> proposal
    # share of the way to the ready pose a held target moves each step that no point of the
    # proposal's step keeps the bound (the network, not trained with the guard, may keep
    # proposing the same step; raising the arm changes what it proposes)
    retreat: float = 0.1
    # [s] a joint moving towards a limit at qd [rad/s] has its target kept qd * lead further in:
    # without it the wrist (j5) overran its limit by up to 17 mrad in 4 of 384 nominal episodes
    # (seed 0); with it by at most 2.4 mrad in 0-3 (seeds 0-2)
    velocity_lead: float = 0.1

    def __post_init__(self) -> None:
        if self.margin < 0 or self.droop_max < 0:
            raise ValueError(f"arm guard margin and droop_max must be >= 0 [m], got "
                             f"{self.margin} and {self.droop_max}")
        if not 0.0 <= self.retreat <= 1.0:
            raise ValueError(f"arm guard retreat must be in [0, 1], got {self.retreat}")
        if not 0.0 < self.approach <= 1.0:
            raise ValueError(f"arm guard approach must be in (0, 1], got {self.approach}")
        if self.bisection_steps < 1:
            raise ValueError(f"arm guard bisection_steps must be >= 1, got {self.bisection_steps}")


class ArmChassisGuard:
    """`guard(targets [B, 6], measured [B, 6]) -> targets [B, 6]` [rad], batched over worlds.

    Keeps each world's last target (rows of `reset` worlds start from their measured arm);
    `trips` counts the world-steps whose target it moved.
    """

    def __init__(self, cfg: ArmGuardConfig = ArmGuardConfig(), spec: RobotSpec = DEFAULT_SPEC,
                 kinematics: ArmSphereKinematics | None = None):
        self.cfg = cfg
        self.kin = kinematics or ArmSphereKinematics(spec)
        self.lo, self.hi = (np.array(x, float) for x in spec.limits(spec.arm_joints))
        self.ready = np.array([spec.nominal[n] for n in spec.arm_joints], float)
        self.last: np.ndarray | None = None  # [B, 6] last commanded targets (NaN: none yet)
        self.trips = 0

    def reset(self, env_ids: np.ndarray | None = None) -> None:
        if self.last is None or env_ids is None:
            self.last = None
        else:
            self.last[np.asarray(env_ids)] = np.nan

    def bound(self, measured: np.ndarray, last: np.ndarray) -> np.ndarray:
        """[B] [m] the clearance a target must keep this step."""
        cfg = self.cfg
        c_arm = self.kin.clearance(measured)
        droop = np.clip(self.kin.clearance(last) - c_arm, 0.0, cfg.droop_max)
        floor = cfg.margin + droop
        return floor + (1.0 - cfg.approach) * np.maximum(c_arm - floor, 0.0)

    def __call__(self, targets: np.ndarray, measured: np.ndarray,
                 velocity: np.ndarray | None = None) -> np.ndarray:
        q_lo, q_hi = self.lo, self.hi
        if velocity is not None and self.cfg.velocity_lead > 0:
            qd = np.nan_to_num(np.asarray(velocity, dtype=float))
            lead = self.cfg.velocity_lead
            q_lo = np.minimum(q_lo - lead * np.minimum(qd, 0.0), self.hi)
            q_hi = np.maximum(q_hi - lead * np.maximum(qd, 0.0), self.lo)
        targets = np.clip(np.asarray(targets, dtype=float), q_lo, q_hi)
        measured = np.asarray(measured, dtype=float)
        if self.last is None or len(self.last) != len(targets):
            self.last = np.full_like(targets, np.nan)
        fresh = np.isnan(self.last).any(axis=1)
        self.last[fresh] = measured[fresh]
        bound = self.bound(measured, self.last)
        bad = np.flatnonzero(self.kin.clearance(targets) < bound)
        if len(bad):
            self.trips += len(bad)
            start, step = self.last[bad], targets[bad] - self.last[bad]
            lo, hi = np.zeros(len(bad)), np.ones(len(bad))
            for _ in range(self.cfg.bisection_steps):
                mid = 0.5 * (lo + hi)
                ok = self.kin.clearance(start + mid[:, None] * step) >= bound[bad]
                lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
            targets[bad] = start + lo[:, None] * step
            held = bad[lo == 0.0]
            targets[held] += self.cfg.retreat * (self.ready - targets[held])
        self.last = targets.copy()
        return targets
