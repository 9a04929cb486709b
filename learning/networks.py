"""Actor, reward critic, multi-head constraint critic and the observation normaliser.

Shapes: B = batch (any leading dims flattened by the caller), D = observation size (48 for the
robot), A = action size (12), K = number of constraint costs (3 for the robot).

All three networks read the *normalised* observation; `ActorCritic` owns the one normaliser and
applies it once, so the actor and the critics always see the same input statistics. The
normaliser's running statistics are buffers, so they travel in `state_dict()` and checkpoints.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import nn
from torch.distributions import Normal

from .config import FromDict, require_positive

_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))
_ACTIVATIONS: dict[str, type[nn.Module]] = {"elu": nn.ELU, "tanh": nn.Tanh, "relu": nn.ReLU}
_PRECISIONS: dict[str, torch.dtype] = {"float32": torch.float32, "bfloat16": torch.bfloat16}


@dataclass(frozen=True)
class NetworkConfig(FromDict):
    """Sizes and initial/limit settings of the actor-critic.

    init_std / max_std / min_std: action standard deviation in *action units* (Nm for the torque
    entries, rad for the arm targets); a float applies to every action entry, a tuple gives one
    per entry. `max_std` (None: unbounded) caps exploration noise, e.g. to keep a behaviour-cloned
    balancing skill from being drowned in noise during the RL finetune.
    obs_clip: normalised observations are clipped to [-obs_clip, obs_clip] (None: no clip).
    critic_precision: the arithmetic of the critics' layers, "float32" or "bfloat16" (weights and
    outputs stay float32; bfloat16 matrix products run about 2.7x faster on CPUs with AMX). The
    actor always computes in float32: bfloat16 rounding of its mean moves the PPO log-ratio by
    about 0.2 at the action std of a finetune (0.02-0.05), where the critics' values move by
    under 1 % of an advantage's spread.
    """

    actor_hidden: tuple[int, ...] = (512, 256, 128)
    critic_hidden: tuple[int, ...] = (512, 256, 128)
    activation: str = "elu"
    init_std: float | tuple[float, ...] = 1.0
    max_std: float | tuple[float, ...] | None = None
    min_std: float = 1e-3
    normalize_obs: bool = True
    obs_clip: float | None = 5.0
    normalizer_eps: float = 1e-8
    critic_precision: str = "float32"

    def __post_init__(self) -> None:
        if self.activation not in _ACTIVATIONS:
            raise ValueError(f"NetworkConfig.activation must be one of {tuple(_ACTIVATIONS)}, got "
                             f"{self.activation!r}")
        if self.critic_precision not in _PRECISIONS:
            raise ValueError(f"NetworkConfig.critic_precision must be one of {tuple(_PRECISIONS)}, "
                             f"got {self.critic_precision!r}")
        require_positive(self, "actor_hidden", "critic_hidden", "init_std", "max_std", "min_std",
                         "obs_clip", "normalizer_eps")


def default_network() -> NetworkConfig:
    """The training recipes' network (smaller than NetworkConfig's own defaults, for 2 cores)."""
    return NetworkConfig(actor_hidden=(256, 128, 64), critic_hidden=(256, 128, 64), init_std=1.0)


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int, activation: str,
        out_gain: float = 1.0) -> nn.Sequential:
    """Plain MLP, orthogonal init (gain sqrt(2) hidden, `out_gain` on the last layer), zero bias."""
    if activation not in _ACTIVATIONS:
        raise ValueError(f"unknown activation {activation!r}; choose from {sorted(_ACTIVATIONS)}")
    layers: list[nn.Module] = []
    dims = [in_dim, *hidden]
    for a, b in zip(dims[:-1], dims[1:]):
        lin = nn.Linear(a, b)
        nn.init.orthogonal_(lin.weight, gain=math.sqrt(2.0))
        nn.init.zeros_(lin.bias)
        layers += [lin, _ACTIVATIONS[activation]()]
    out = nn.Linear(dims[-1], out_dim)
    nn.init.orthogonal_(out.weight, gain=out_gain)
    nn.init.zeros_(out.bias)
    layers.append(out)
    return nn.Sequential(*layers)


class ObsNormalizer(nn.Module):
    """Running mean/variance normaliser (parallel Welford merge), stats stored as buffers.

    `update(x)` merges a batch x (B, D) into the running statistics; `forward(x)` returns
    clip((x - mean) / sqrt(var + eps)). With `enabled=False` it is the identity and `update` is a
    no-op (the buffers stay at mean 0, var 1).
    """

    def __init__(self, dim: int, eps: float = 1e-8, clip: float | None = 5.0, enabled: bool = True):
        super().__init__()
        self.dim, self.eps, self.clip, self.enabled = dim, eps, clip, enabled
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("var", torch.ones(dim))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor, ranks=None) -> None:
        """Merge the batch x (B, D); with `ranks` (learning.data_parallel.Ranks) of a
        data-parallel run, the batch of every rank (each holding B rows)."""
        if not self.enabled:
            return
        x = x.reshape(-1, self.dim).to(self.mean.dtype)
        n = x.shape[0]
        if n == 0:
            return
        if ranks is None or not ranks.parallel:
            b_mean = x.mean(0)
            b_var = x.var(0, unbiased=False)
        else:
            b_mean = ranks.mean(x, 0)
            b_var = ranks.mean((x - b_mean).square(), 0)
            n *= ranks.size
        if self.count.item() == 0:
            self.mean.copy_(b_mean)
            self.var.copy_(b_var)
            self.count.fill_(n)
            return
        total = self.count + n
        w = (n / total).to(self.mean.dtype)
        delta = b_mean - self.mean
        self.mean.add_(delta * w)
        # M2 merge, divided by the new count
        self.var.copy_(self.var * (1 - w) + b_var * w + delta.square() * w * (1 - w))
        self.count.copy_(total)

    @property
    def std(self) -> torch.Tensor:
        return torch.sqrt(self.var + self.eps)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.enabled:
            return x
        y = (x - self.mean) / self.std
        if self.clip is not None:
            y = y.clamp(-self.clip, self.clip)
        return y


def _per_action(value: float | Sequence[float], action_dim: int, name: str) -> torch.Tensor:
    t = torch.as_tensor(value, dtype=torch.float32).flatten()
    if t.numel() == 1:
        t = t.expand(action_dim).clone()
    if t.numel() != action_dim:
        raise ValueError(f"{name}: expected 1 or {action_dim} values, got {t.numel()}")
    if (t <= 0).any():
        raise ValueError(f"{name} must be positive, got {t.tolist()}")
    return t


class GaussianActor(nn.Module):
    """Diagonal Gaussian policy: MLP mean, state-independent log-std parameter.

    Input: normalised obs (B, D). The effective std is exp(log_std) clamped to
    [min_std, max_std]; `clamp_std_()` projects the parameter itself back into that range (call
    it after each optimiser step so the parameter cannot drift past the cap).
    """

    def __init__(self, obs_dim: int, action_dim: int, hidden: Sequence[int] = (512, 256, 128),
                 activation: str = "elu", init_std: float | Sequence[float] = 1.0,
                 max_std: float | Sequence[float] | None = None, min_std: float = 1e-3):
        super().__init__()
        self.obs_dim, self.action_dim = obs_dim, action_dim
        self.mean_net = mlp(obs_dim, hidden, action_dim, activation, out_gain=0.01)
        init = _per_action(init_std, action_dim, "init_std")
        lo = torch.full((action_dim,), math.log(min_std))
        hi = (torch.log(_per_action(max_std, action_dim, "max_std")) if max_std is not None
              else torch.full((action_dim,), math.inf))
        if (hi < lo).any():
            raise ValueError("max_std must be >= min_std")
        self.register_buffer("log_std_min", lo)
        self.register_buffer("log_std_max", hi)
        self.log_std = nn.Parameter(torch.maximum(torch.minimum(init.log(), hi), lo))

    def forward(self, obs_n: torch.Tensor) -> torch.Tensor:
        """Mean action (B, A) of the normalised observation."""
        return self.mean_net(obs_n)

    @property
    def std(self) -> torch.Tensor:
        """Effective action std (A,), clamped; gradients flow only inside the bounds."""
        return torch.exp(torch.maximum(torch.minimum(self.log_std, self.log_std_max),
                                       self.log_std_min))

    def distribution(self, obs_n: torch.Tensor) -> Normal:
        mean = self.forward(obs_n)
        return Normal(mean, self.std.expand_as(mean), validate_args=False)

    @torch.no_grad()
    def clamp_std_(self) -> None:
        self.log_std.copy_(torch.maximum(torch.minimum(self.log_std, self.log_std_max),
                                         self.log_std_min))


class ValueNet(nn.Module):
    """MLP critic with `num_heads` linear outputs on a shared trunk: (B, D) -> (B, num_heads),
    float32 in and out; `precision` "bfloat16" runs its hidden layers in bfloat16 autocast (the
    float32 weights are rounded per product, gradients reach them in float32) and the output
    layer in float32."""

    def __init__(self, obs_dim: int, num_heads: int = 1, hidden: Sequence[int] = (512, 256, 128),
                 activation: str = "elu", precision: str = "float32"):
        super().__init__()
        if precision not in _PRECISIONS:
            raise ValueError(f"unknown precision {precision!r}; choose from {sorted(_PRECISIONS)}")
        self.num_heads = num_heads
        self.precision = precision
        self.net = mlp(obs_dim, hidden, num_heads, activation, out_gain=1.0)

    def forward(self, obs_n: torch.Tensor) -> torch.Tensor:
        if self.precision == "float32":
            return self.net(obs_n)
        # the output layer in float32: a bfloat16 value of ~300 would be rounded to steps of 2
        with torch.autocast(obs_n.device.type, dtype=_PRECISIONS[self.precision]):
            hidden = self.net[:-1](obs_n)
        return self.net[-1](hidden.float())


@dataclass
class PolicyStep:
    """One batched policy query. actions, mean: (B, A); log_prob: (B,); std: (A,)."""

    actions: torch.Tensor
    log_prob: torch.Tensor
    mean: torch.Tensor
    std: torch.Tensor


class ActorCritic(nn.Module):
    """The AC-PPO networks: normaliser, actor, reward critic, optional K-head constraint critic.

    num_costs = 0 builds no constraint critic (plain PPO). All methods take *raw* observations
    (B, D) in the units of `sim/layout.py` and normalise them once.
    """

    def __init__(self, obs_dim: int, action_dim: int, num_costs: int = 0,
                 config: NetworkConfig | None = None):
        super().__init__()
        cfg = config or NetworkConfig()
        self.config = cfg
        self.obs_dim, self.action_dim, self.num_costs = obs_dim, action_dim, num_costs
        self.normalizer = ObsNormalizer(obs_dim, cfg.normalizer_eps, cfg.obs_clip, cfg.normalize_obs)
        self.actor = GaussianActor(obs_dim, action_dim, cfg.actor_hidden, cfg.activation,
                                   cfg.init_std, cfg.max_std, cfg.min_std)
        self.critic = ValueNet(obs_dim, 1, cfg.critic_hidden, cfg.activation,
                               cfg.critic_precision)
        self.cost_critic = (ValueNet(obs_dim, num_costs, cfg.critic_hidden, cfg.activation,
                                     cfg.critic_precision) if num_costs > 0 else None)

    def distribution(self, obs: torch.Tensor) -> Normal:
        return self.actor.distribution(self.normalizer(obs))

    def act(self, obs: torch.Tensor, deterministic: bool = False) -> PolicyStep:
        """Sample (or take the mean of) the policy at raw obs (B, D).

        The sample and its log-density are written out rather than taken from a `Normal`: the
        same draws and arithmetic as `Normal.sample` / `log_prob`, without a third of a
        rollout step's inference time spent building the distribution."""
        mean = self.actor(self.normalizer(obs))
        std = self.actor.std
        if deterministic:
            actions = mean
        else:
            with torch.no_grad():
                actions = torch.normal(mean.expand(mean.shape), std.expand(mean.shape))
        log_prob = (-((actions - mean) ** 2) / (2 * std ** 2) - std.log()
                    - _LOG_SQRT_2PI).sum(-1)
        return PolicyStep(actions, log_prob, mean, std)

    def act_inference(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic (mean) action (B, A) at raw obs (B, D)."""
        return self.actor(self.normalizer(obs))

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        """Reward value (B,) at raw obs (B, D)."""
        return self.critic(self.normalizer(obs)).squeeze(-1)

    def cost_value(self, obs: torch.Tensor) -> torch.Tensor | None:
        """Cost values (B, K) at raw obs, or None without a constraint critic."""
        if self.cost_critic is None:
            return None
        return self.cost_critic(self.normalizer(obs))

    def actor_parameters(self) -> list[nn.Parameter]:
        return list(self.actor.parameters())

    def critic_parameters(self) -> list[nn.Parameter]:
        params = list(self.critic.parameters())
        if self.cost_critic is not None:
            params += list(self.cost_critic.parameters())
        return params
