"""Environment-independent learning core: networks, rollout storage/GAE, PPO and AC-PPO (P3O),
reward-aware curriculum, Table I rewards and constraint costs, checkpoints, the on-policy runner.

The env (`learning/env.py`, written against `sim/`) plugs in through `learning.runner`.
Names are exported lazily, so `import wlm.learning.env` or `learning.dataset` does not pull in torch.
"""

from importlib import import_module

_EXPORTS = {
    "checkpoint": ("CheckpointMismatchError", "export_policy", "load_checkpoint", "load_model",
                   "save_checkpoint"),
    "config": ("ConfigError",),
    "curriculum": ("CurriculumConfig", "RewardCurriculum"),
    "networks": ("ActorCritic", "NetworkConfig", "ObsNormalizer"),
    "p3o": ("ACPPO", "P3OConfig", "make_acppo"),
    "ppo": ("PPO", "PPOConfig"),
    "rewards": ("COST_NAMES", "CostSet", "RewardConfig", "RewardInputs", "RewardScales",
                "RewardSet"),
    "runner": ("RolloutRunner", "VecEnv"),
    "storage": ("RolloutStorage", "compute_gae"),
}
_WHERE = {name: mod for mod, names in _EXPORTS.items() for name in names}
__all__ = list(sorted(_WHERE))


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(import_module(f".{_WHERE[name]}", __name__), name)
    raise AttributeError(f"module 'wlm.learning' has no attribute {name!r}")
