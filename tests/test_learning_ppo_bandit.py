"""A few PPO / AC-PPO iterations on tiny torch "envs" through the runner: learning happens."""

import torch

from wlm.learning.networks import NetworkConfig
from wlm.learning.p3o import P3OConfig, make_acppo
from wlm.learning.ppo import PPOConfig
from wlm.learning.runner import RolloutRunner

NET = NetworkConfig(actor_hidden=(32, 32), critic_hidden=(32, 32), init_std=1.0)


class ContextBandit:
    """One-step episodes (terminated every step). obs (N, 2) ~ N(0, 1); the best action is
    a* = (obs_0, -obs_1) / 2 and the reward is -|a - a*|^2. One cost: relu(a_0 - 0.2).
    A "time-out" flag on a few envs exercises the final_obs path (its value is 0 anyway)."""

    def __init__(self, num_envs: int, seed: int):
        self.num_envs = num_envs
        self.g = torch.Generator().manual_seed(seed)

    def _obs(self):
        self.obs = torch.randn(self.num_envs, 2, generator=self.g)
        return self.obs

    def reset(self):
        return self._obs()

    def step(self, actions):
        target = torch.stack((self.obs[:, 0], -self.obs[:, 1]), -1) * 0.5
        reward = -(actions - target).square().sum(-1)
        cost = torch.relu(actions[:, 0] - 0.2)[:, None]
        final = self.obs
        n = self.num_envs
        return (self._obs(), reward, cost, torch.ones(n, dtype=torch.bool),
                torch.zeros(n, dtype=torch.bool), {"final_obs": final,
                                                   "log": {"reward/tracking": reward.mean()}})


def run(use_constraint: bool, iterations: int, seed: int = 0, net: NetworkConfig = NET):
    torch.manual_seed(seed)
    p3o = P3OConfig(use_constraint_critic=use_constraint, cost_names=("a0_over",),
                    thresholds=(0.0,), kappa_start=(1.0,), kappa_final=(1.0,))
    ppo = PPOConfig(num_steps_per_env=4, num_learning_epochs=4, num_mini_batches=2,
                    learning_rate=3e-3, entropy_coef=0.0)
    alg = make_acppo(2, 2, 256, net, ppo, p3o)
    return RolloutRunner(ContextBandit(256, seed), alg).learn(iterations)


def test_ppo_raises_the_mean_reward():
    hist = run(use_constraint=False, iterations=30)
    first, last = hist[0]["rollout/mean_step_reward"], hist[-1]["rollout/mean_step_reward"]
    assert first < -1.5  # std-1 noise on two action dims
    assert last > -0.5 and last > first + 1.0
    assert hist[-1]["policy/std_mean"] < 0.6  # exploration noise shrinks as it learns
    assert "reward/tracking" in hist[-1] and hist[-1]["episode/length"] == 1.0


def test_ppo_learns_with_bfloat16_critics():
    import dataclasses

    hist = run(use_constraint=True, iterations=30,
               net=dataclasses.replace(NET, critic_precision="bfloat16"))
    first, last = hist[0]["rollout/mean_step_reward"], hist[-1]["rollout/mean_step_reward"]
    assert last > -0.5 and last > first + 1.0
    assert hist[-1]["loss/value"] < hist[0]["loss/value"]


def test_acppo_trades_reward_for_lower_cost():
    plain = run(use_constraint=False, iterations=25)
    constrained = run(use_constraint=True, iterations=25)
    c_plain = sum(h["rollout/mean_step_cost_0"] for h in plain[-5:]) / 5
    c_con = sum(h["rollout/mean_step_cost_0"] for h in constrained[-5:]) / 5
    assert c_con < 0.6 * c_plain
    assert constrained[-1]["loss/constraint_penalty"] >= 0.0
    assert constrained[-1]["rollout/mean_step_reward"] > constrained[0]["rollout/mean_step_reward"]


class GymShapedBandit(ContextBandit):
    """The same bandit in the Gymnasium VectorEnv shape: numpy in and out, costs in info,
    per-term rewards as info["reward/<name>"] arrays."""

    single_action_space = object()  # marks a Gymnasium-style env for the runner

    def reset(self):
        return self._obs().numpy(), {}

    def step(self, actions):
        obs, reward, cost, term, trunc, info = super().step(torch.as_tensor(actions))
        return (obs.numpy(), reward.numpy(), term.numpy(), trunc.numpy(),
                {"costs": cost.numpy(), "final_obs": info["final_obs"].numpy(),
                 "reward/gripper_pos_tracking": torch.exp(reward).numpy()})


def test_runner_takes_gymnasium_shaped_envs_and_drives_the_curriculum():
    from wlm.learning.curriculum import CurriculumConfig, RewardCurriculum

    torch.manual_seed(0)
    alg = make_acppo(2, 2, 64, NET, PPOConfig(num_steps_per_env=4, learning_rate=3e-3,
                                              entropy_coef=0.0),
                     P3OConfig(cost_names=("a0_over",), thresholds=(0.0,)))
    cur = RewardCurriculum(CurriculumConfig(max_reward=1.0, reward_fraction=0.5))
    hist = RolloutRunner(GymShapedBandit(64, 0), alg, curriculum=cur).learn(20)
    assert hist[0]["reward/gripper_pos_tracking"] < 0.5 < hist[-1]["reward/gripper_pos_tracking"]
    assert cur.level >= 1 and hist[-1]["curriculum/level"] == cur.level
    assert hist[-1]["rollout/mean_step_cost_0"] >= 0.0
