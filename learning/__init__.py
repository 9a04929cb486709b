"""Environment-independent learning core: networks, rollout storage/GAE, PPO and AC-PPO (P3O),
reward-aware curriculum, Table I rewards and constraint costs, checkpoints, the on-policy runner.

The env (`learning/env.py`, written against `sim/`) plugs in through `learning.runner.VecEnv`.
"""

from .checkpoint import (CheckpointMismatchError, export_policy, load_checkpoint, load_model,
                         save_checkpoint)
from .config import ConfigError
from .curriculum import CurriculumConfig, RewardCurriculum
from .networks import ActorCritic, NetworkConfig, ObsNormalizer
from .p3o import ACPPO, P3OConfig, make_acppo
from .ppo import PPO, PPOConfig
from .rewards import COST_NAMES, CostSet, RewardConfig, RewardInputs, RewardScales, RewardSet
from .runner import OnPolicyRunner, VecEnv
from .storage import RolloutStorage, compute_gae

__all__ = [
    "ACPPO", "COST_NAMES", "ActorCritic", "CheckpointMismatchError", "ConfigError", "CostSet",
    "CurriculumConfig", "NetworkConfig", "ObsNormalizer", "OnPolicyRunner", "P3OConfig", "PPO",
    "PPOConfig", "RewardConfig", "RewardCurriculum", "RewardInputs", "RewardScales", "RewardSet",
    "RolloutStorage", "VecEnv", "compute_gae", "export_policy", "load_checkpoint", "load_model",
    "make_acppo", "save_checkpoint",
]
