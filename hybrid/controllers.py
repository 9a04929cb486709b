"""The controllers by name: one registry that `wlm eval`, `wlm task`, `wlm bench`, the
experiments and teleop all build from.

A `ControllerSpec` says how to build the controller for a batch of worlds and what it needs:
whether it reads a policy checkpoint (`--checkpoint`), whether it is a model-based expert (the
WBCs, which label cloning data), whether teleop offers it as a mode. The built-in ones:

- "wbc" and "wbc_<preset>": `wbc.batched.BatchedWbc` with a `wbc.config.PRESETS` variant of its
  balance layer;
- "policy": `learning.policy.PolicyController` with its chassis guard and the integral action
  on the hand's error ("policy_unguarded": the
  network alone); no policy (module or checkpoint) raises `PolicyUnavailable` saying why, and
  the caller may fall back to the WBC and say so;
- "hybrid": `hybrid.supervisor.Supervisor`, the policy as primary, the WBC as fallback.

A new controller is one `register_controller(ControllerSpec(...))`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from wlm.sim.registry import Registry


class PolicyUnavailable(RuntimeError):
    """No learned policy can be loaded (module missing or no checkpoint)."""


def make_wbc(n_envs: int, preset: str | None = None):
    """The batched whole-body controller (wbc.batched.BatchedWbc); `preset`: a
    wbc.config.PRESETS variant (None: the default config)."""
    from wlm.wbc.batched import BatchedWbc
    from wlm.wbc.config import WbcConfig

    return BatchedWbc(n_envs) if preset is None else BatchedWbc(n_envs, WbcConfig.preset(preset))


def wbc_command_ranges() -> dict[str, tuple[float, float]]:
    """The velocity commands the WBC follows: its speed reference saturates at vx_max [m/s]."""
    from wlm.wbc.config import WbcConfig

    vx_max = WbcConfig().vx_max
    return {"vx": (-vx_max, vx_max)}


def load_policy(n_envs: int, checkpoint: Path | None = None, guarded: bool = True,
                hand_integral: bool | None = None):
    """The learned policy as a Controller, or PolicyUnavailable saying why not. guarded: with
    its chassis guard on the arm targets (learning.arm_guard); hand_integral: with the integral
    action on the hand's error (learning.hand_error_integral; None: as `guarded`). Both on is
    the policy as deployed, both off the network alone."""
    try:
        from wlm.learning.policy import PolicyController, default_checkpoint, deployed_loops
    except ImportError as exc:
        raise PolicyUnavailable(f"no learned policy yet (learning.policy: {exc})") from exc
    path = Path(checkpoint) if checkpoint is not None else default_checkpoint()
    if path is None or not Path(path).is_file():
        raise PolicyUnavailable(f"no policy checkpoint at {path}")
    return PolicyController.load(path, **deployed_loops(guarded, hand_integral))


def load_critic(checkpoint: Path | None = None):
    """The constraint critic of a training checkpoint as `obs [B, OBS_DIM] -> [B, K]` (numpy), or None
    (TorchScript export, no checkpoint, or a checkpoint without a constraint critic).

    Its outputs are discounted cost returns (learning.p3o), not per-step costs: the critic
    monitor's thresholds must be set in those units."""
    try:
        import torch

        from wlm.learning.policy import default_checkpoint, is_torchscript, model_from_checkpoint
    except ImportError:
        return None
    path = Path(checkpoint) if checkpoint is not None else default_checkpoint()
    if not path.is_file() or is_torchscript(path):
        return None
    model, _ = model_from_checkpoint(path)
    if model.cost_critic is None:
        return None

    @torch.no_grad()
    def predict(obs):
        import numpy as np

        x = torch.as_tensor(np.nan_to_num(np.asarray(obs, dtype=np.float32)))
        return model.cost_value(x).double().numpy()

    return predict


def build_hybrid(n_envs: int, checkpoint: Path | None = None, config=None, monitors=None,
                 primary=None, probe=None):
    """The supervisor (hybrid.supervisor.Supervisor): the policy as primary (learning.policy,
    unguarded: the supervisor guards the arm targets it sends out, whoever made them; with its
    hand-error integral, which the finetune trained it with), the
    batched WBC as fallback, every monitor of `monitors` (hybrid.monitors.MonitorConfig); the
    critic monitor joins when `monitors.critic.enabled` and the checkpoint holds a constraint
    critic. Raises PolicyUnavailable without a policy, unless `primary` stands in for it.
    probe: state -> readings for the monitors (default: recomputed by MuJoCo)."""
    from .monitors import MonitorConfig, build_monitors
    from .supervisor import Supervisor, policy_obs_stats

    monitors = monitors or MonitorConfig()
    policy = primary if primary is not None else load_policy(n_envs, checkpoint, guarded=False,
                                                                    hand_integral=True)
    critic = load_critic(checkpoint) if monitors.critic.enabled else None
    mons = build_monitors(n_envs, monitors, critic=critic, obs_stats=policy_obs_stats(policy))
    return Supervisor(policy, make_wbc(n_envs), mons, config, n_envs=n_envs, probe=probe)


@dataclass(frozen=True)
class ControllerSpec:
    """How to build one named controller, and what it needs."""

    name: str
    # (n_envs, checkpoint or None, **options) -> a sim.protocol.Controller for that batch
    build: Callable[..., Any]
    uses_policy: bool = False  # reads a policy checkpoint: --checkpoint applies, results
    # depend on the file's content
    expert: bool = False  # a model-based whole-body controller (cloning's expert)
    teleop: bool = False  # offered as a teleop mode
    help: str = ""


CONTROLLERS: Registry[ControllerSpec] = Registry("controller")


def register_controller(spec: ControllerSpec, replace: bool = False) -> ControllerSpec:
    return CONTROLLERS.register(spec.name, spec, replace=replace)


def controller_spec(name: str) -> ControllerSpec:
    """The registered spec, or ValueError naming the registered ones."""
    if name not in CONTROLLERS:
        raise ValueError(CONTROLLERS.unknown(name))
    return CONTROLLERS[name]


def build_controller(name: str, n_envs: int, checkpoint: Path | None = None, **options):
    """A sim.protocol.Controller of the named kind for a batch of n_envs worlds."""
    return controller_spec(name).build(n_envs, checkpoint, **options)


def expert_names() -> tuple[str, ...]:
    return tuple(n for n, s in CONTROLLERS.items() if s.expert)


def teleop_modes() -> tuple[str, ...]:
    """The controllers teleop offers, in the order its page lists them."""
    return tuple(n for n, s in CONTROLLERS.items() if s.teleop)


def _wbc(preset: str | None):
    return lambda n_envs, checkpoint=None: make_wbc(n_envs, preset or "default")


def _policy(guarded: bool):
    return lambda n_envs, checkpoint=None: load_policy(n_envs, checkpoint, guarded)


register_controller(ControllerSpec("wbc", _wbc(None), expert=True, teleop=True,
                                   help="the whole-body controller"))
for _preset in ("no_estimate", "offset", "mpc", "placo"):  # wbc.config.PRESETS but the default
    register_controller(ControllerSpec(f"wbc_{_preset}", _wbc(_preset), expert=True,
                                       help=f"the WBC with its {_preset!r} balance preset"))
register_controller(ControllerSpec("policy", _policy(True), uses_policy=True, teleop=True,
                                   help="the shipped policy as deployed: its arm targets "
                                   "guarded, integral action on the hand's error"))
register_controller(ControllerSpec("policy_unguarded", _policy(False), uses_policy=True,
                                   help="the policy's network alone: no chassis guard, no "
                                   "hand-error integral"))
register_controller(ControllerSpec("hybrid", build_hybrid, uses_policy=True, teleop=True,
                                   help="the supervisor: policy, WBC fallback"))
