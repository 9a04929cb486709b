"""A trained policy behind the `sim.protocol.Controller` interface, and the shipped policy's path.

`PolicyController.load(path)` takes either a training checkpoint (`learning.checkpoint`, the
network sizes read from its stored config) or the TorchScript export (`export_policy`, raw
observation -> normalised action). Per step it runs the deterministic (mean) action, maps it to
physical units with the `ActionScaling` stored beside the weights (torques [Nm], arm joint
targets [rad]), clips torques to the motor limits and arm targets to the joint ranges, keeps the
arm targets clear of the chassis (`learning.arm_guard`, on by default), and replaces any row that
is not finite (a NaN observation or output) by a safe action: zero wheel-leg torque and the arm
held where it is (ready pose if even the observation is unusable). Such rows are counted in
`stats()`.
"""

from __future__ import annotations

import json
import os
import warnings
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from wlm.robot_description import DEFAULT_SPEC
from wlm.sim.layout import ACTION_DIM, ARM_SLICE, OBS_DIM, OBS_SLICES, TORQUE_JOINTS, TORQUE_SLICE
from wlm.sim.observation import robot_state_index

from .checkpoint import CheckpointMismatchError, DeployedPolicy, checkpoint_problems, read_checkpoint
from .action_scaling import ActionScaling
from .arm_guard import ArmChassisGuard, ArmGuardConfig
from .hand_error_integral import HandErrorIntegral, HandErrorIntegralConfig
from .networks import ActorCritic, NetworkConfig

POLICY_DIR = Path(__file__).resolve().parent / "policies"


def default_checkpoint() -> Path:
    """The shipped policy (BC + AC-PPO finetune): `learning/policies/default.pt`.

    Its TorchScript export lies beside it as `default.ts`; `WLM_POLICY` overrides the path.
    """
    env = os.environ.get("WLM_POLICY")
    return Path(env) if env else POLICY_DIR / "default.pt"


def is_torchscript(path: str | os.PathLike) -> bool:
    """True for a `torch.jit.save` archive (it holds a `code/` folder), False otherwise."""
    try:
        with zipfile.ZipFile(path) as z:
            return any("/code/" in n or n.startswith("code/") for n in z.namelist())
    except zipfile.BadZipFile:
        return False


def model_from_checkpoint(path: str | os.PathLike, spec_hash: str | None = None
                          ) -> tuple[ActorCritic, dict[str, Any]]:
    """The `ActorCritic` of a checkpoint (sizes from its `configs["network"]`) and its configs."""
    blob = read_checkpoint(path)
    problems = checkpoint_problems(blob, spec_hash, "sim.layout", obs_dim=OBS_DIM,
                                   action_dim=ACTION_DIM)
    if problems:
        raise CheckpointMismatchError(f"{path}: cannot load: " + "; ".join(problems))
    configs = blob.get("configs") or {}
    net = NetworkConfig.from_dict(configs.get("network"))
    model = ActorCritic(blob["obs_dim"], blob["action_dim"], blob["num_cost_heads"], net)
    model.load_state_dict(blob["algorithm"]["model"])
    return model.eval(), configs


def trained_command_ranges(configs: dict[str, Any]) -> dict[str, tuple[float, float]] | None:
    """The velocity-command ranges a checkpoint's policy was trained on: the RL env's (a
    finetune) or the DAgger rollouts' (a clone); None if the configs do not say."""
    for section in (configs.get("env"), (configs.get("dagger") or {}).get("rollout")):
        if section and "vx_range" in section and "wz_range" in section:
            return {"vx": tuple(map(float, section["vx_range"])),
                    "wz": tuple(map(float, section["wz_range"]))}
    return None


def deployed_loops(guarded: bool = True, hand_integral: bool | None = None) -> dict[str, Any]:
    """The `PolicyController` options of the policy as `-c policy` deploys it: its chassis guard
    on the arm targets and the integral action on the hand's error (`hand_integral` None: as
    `guarded`). Both off is the network alone."""
    integral = guarded if hand_integral is None else hand_integral
    return {"arm_guard": ArmGuardConfig() if guarded else None,
            "hand_integral": HandErrorIntegralConfig() if integral else None}


class PolicyController:
    """Deterministic policy as a batched controller (any batch size).

    policy: a module mapping raw obs [B, OBS_DIM] (float32) to normalised actions [B, 12].
    """

    def __init__(self, policy: torch.nn.Module, scaling: ActionScaling | None = None,
                 checkpoint_path: str = "", arm_guard: ArmGuardConfig | None = ArmGuardConfig(),
                 hand_integral: HandErrorIntegralConfig | None = None):
        self.policy = policy.eval()
        self.hand_integral = HandErrorIntegral(hand_integral) if hand_integral is not None else None
        self.scaling = scaling or ActionScaling()
        self.checkpoint_path = checkpoint_path  # where the network was read from ("": built in memory)
        self.arm_guard = ArmChassisGuard(arm_guard) if arm_guard is not None else None
        self.torque_limit = np.array(DEFAULT_SPEC.efforts(TORQUE_JOINTS))
        lo, hi = DEFAULT_SPEC.limits(DEFAULT_SPEC.arm_joints)
        self.arm_lo, self.arm_hi = np.array(lo), np.array(hi)
        self.ready = np.array([DEFAULT_SPEC.nominal[n] for n in DEFAULT_SPEC.arm_joints])
        self.counters = {"nonfinite_actions": 0, "torque_clipped": 0, "steps": 0}
        # {"vx": (lo, hi) [m/s], "wz": (lo, hi) [rad/s]} the policy was trained on, if known
        self.command_ranges: dict[str, tuple[float, float]] | None = None

    @classmethod
    def load(cls, path: str | os.PathLike, spec_hash: str | None = None,
             torch_threads: int | None = 1,
             arm_guard: ArmGuardConfig | None = ArmGuardConfig(),
             hand_integral: HandErrorIntegralConfig | None = None) -> PolicyController:
        """From a checkpoint or a TorchScript file. torch_threads: sets torch's intra-op threads
        (1: the network is tiny and MuJoCo's rollout threads share the cores; None: leave it).
        arm_guard: the chassis guard on the arm targets (None: the network's targets as they
        are, clipped to the joint ranges only)."""
        if torch_threads:
            torch.set_num_threads(torch_threads)
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no policy file at {path} (train one with `wlm train`, or "
                                    "use the shipped learning/policies/default.pt)")
        if is_torchscript(path):
            extra = {"meta.json": ""}
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                module = torch.jit.load(str(path), _extra_files=extra, map_location="cpu")
            meta = json.loads(extra["meta.json"] or "{}")
            want = spec_hash if spec_hash is not None else DEFAULT_SPEC.hash()
            problems = [f"{k} {meta.get(k)} (policy) != {v} (now)" for k, v in
                        (("spec_hash", want), ("obs_dim", OBS_DIM), ("action_dim", ACTION_DIM))
                        if meta.get(k) != v]
            if problems:
                raise CheckpointMismatchError(f"{path}: cannot load: " + "; ".join(problems))
            scaling = ActionScaling.from_saved(meta.get("action_scaling"))
            return cls(module, scaling, str(path), arm_guard, hand_integral)
        model, configs = model_from_checkpoint(path, spec_hash)
        scaling = ActionScaling.from_saved(configs.get("action"))
        ctrl = cls(DeployedPolicy(model), scaling, str(path), arm_guard, hand_integral)
        ctrl.command_ranges = trained_command_ranges(configs)
        return ctrl

    # ---- Controller protocol -------------------------------------------------------------------
    def reset(self, env_ids: np.ndarray, state: Any = None) -> None:
        """The network is stateless; the arm guard forgets these worlds' last targets."""
        if self.arm_guard is not None:
            self.arm_guard.reset(env_ids)
        if self.hand_integral is not None:
            self.hand_integral.reset(env_ids)

    @torch.no_grad()
    def act(self, obs: np.ndarray, state: Any = None, commands: np.ndarray | None = None
            ) -> np.ndarray:
        """Physical action [B, 12] for raw observations [B, OBS_DIM] (sim.layout)."""
        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim != 2 or obs.shape[1] != OBS_DIM:
            raise ValueError(f"observation must be [B, {OBS_DIM}], got {obs.shape}")
        obs_ok = np.isfinite(obs).all(1)
        seen = obs
        if self.hand_integral is not None:
            qpos = getattr(state, "qpos", None)
            fingers = qpos[:, robot_state_index().finger_q] if qpos is not None else None
            seen = self.hand_integral.shape(obs, fingers)
        x = torch.from_numpy(np.where(obs_ok[:, None], seen, 0.0).astype(np.float32))
        out = self.policy(x).double().numpy()
        action = self.scaling.to_physical(out, np.where(obs_ok[:, None], obs, 0.0))
        ok = obs_ok & np.isfinite(action).all(1)
        if not ok.all():
            bad = ~ok
            self.counters["nonfinite_actions"] += int(bad.sum())
            hold = np.where(np.isfinite(obs[:, OBS_SLICES["arm_q"]]).all(1, keepdims=True),
                            obs[:, OBS_SLICES["arm_q"]], self.ready)
            action[bad, TORQUE_SLICE] = 0.0
            action[bad, ARM_SLICE] = hold[bad]
        clipped = np.abs(action[:, TORQUE_SLICE]) > self.torque_limit
        self.counters["torque_clipped"] += int(clipped.any(1).sum())
        action[:, TORQUE_SLICE] = np.clip(action[:, TORQUE_SLICE], -self.torque_limit,
                                          self.torque_limit)
        action[:, ARM_SLICE] = np.clip(action[:, ARM_SLICE], self.arm_lo, self.arm_hi)
        if self.arm_guard is not None:
            measured = np.where(np.isfinite(obs[:, OBS_SLICES["arm_q"]]),
                                obs[:, OBS_SLICES["arm_q"]], action[:, ARM_SLICE])
            action[:, ARM_SLICE] = self.arm_guard(action[:, ARM_SLICE], measured,
                                                  obs[:, OBS_SLICES["arm_qd"]])
        self.counters["steps"] += len(obs)
        return action

    def stats(self) -> dict[str, int]:
        out = dict(self.counters)
        if self.arm_guard is not None:
            out["arm_guard_trips"] = self.arm_guard.trips
        return out
