"""Finetune aids: the behaviour-cloning anchor (KL to the initial actor), the critic bias warm
start, and the P3O violation in return units with a floor on std(A_c)."""

import copy

import pytest
import torch

from wlm.learning.networks import ActorCritic, NetworkConfig
from wlm.learning.p3o import ACPPO, P3OConfig
from wlm.learning.ppo import PPO, PPOConfig

D, A, K, N = 3, 2, 3, 32
SMALL = NetworkConfig(actor_hidden=(16,), critic_hidden=(16,), init_std=0.1)
NAMES = ("c0", "c1", "c2")


def fill(alg, cost_level=0.01, reward_offset=0.0, seed=0):
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    for _ in range(alg.cfg.num_steps_per_env):
        obs = torch.randn(N, D, generator=g)
        alg.act(obs)
        alg.process_env_step(reward_offset + torch.randn(N, generator=g),
                             cost_level * torch.rand(N, K, generator=g),
                             torch.zeros(N, dtype=torch.bool), torch.zeros(N, dtype=torch.bool))
    alg.compute_returns(torch.randn(N, D, generator=g))


def make(anchor_coef=1.0, **ppo):
    torch.manual_seed(0)
    cfg = PPOConfig(num_steps_per_env=8, num_mini_batches=2, num_learning_epochs=2,
                    anchor_coef=anchor_coef, **ppo)
    return PPO(ActorCritic(D, A, 0, SMALL), cfg, N, K)


def test_anchor_loss_is_zero_at_the_initial_actor_and_pulls_a_drifted_actor_back():
    alg = make()
    alg.set_anchor()
    obs = torch.randn(256, D)
    assert alg.anchor_loss(obs, alg.model.distribution(obs)).item() == 0.0
    with torch.no_grad():  # drift: shift the mean and widen the std
        alg.model.actor.mean_net[-1].bias += torch.tensor([0.3, -0.2])
        alg.model.actor.log_std += 0.5
    drift0 = alg.anchor_loss(obs, alg.model.distribution(obs)).item()
    assert drift0 > 0.1
    opt = torch.optim.SGD(alg.model.actor.parameters(), lr=0.01)
    for _ in range(50):
        loss = alg.anchor_loss(obs, alg.model.distribution(obs))
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert alg.anchor_loss(obs, alg.model.distribution(obs)).item() < 0.1 * drift0
    # the anchor itself is frozen and got no gradient
    assert all(not p.requires_grad for p in alg.anchor.parameters())


def test_anchor_is_taken_at_the_first_actor_update_and_first_loss_equals_ppo():
    alg, plain = make(), make(anchor_coef=0.0)
    fill(alg), fill(plain)
    alg.set_anchor()  # what update() does first; its loss equals PPO's on the same minibatch
    for a in (alg, plain):
        a.begin_update()
    torch.manual_seed(1)
    b1 = next(alg.storage.minibatches(1))
    torch.manual_seed(1)
    b2 = next(plain.storage.minibatches(1))
    (l1, s1, _), (l2, s2, _) = alg.minibatch_loss(b1), plain.minibatch_loss(b2)
    assert s1["loss/anchor_kl"] == 0.0 and "loss/anchor_kl" not in s2
    assert l1.item() == l2.item()
    # inside update(): no anchor while the actor is frozen, taken at the first actor update
    alg = make(freeze_actor_iterations=1)
    fill(alg)
    alg.update()
    assert alg.anchor is None
    start = copy.deepcopy(alg.model.actor.state_dict())
    fill(alg, seed=1)
    s = alg.update()
    assert alg.anchor is not None and "loss/anchor_kl" in s
    for k, v in alg.anchor.state_dict().items():
        assert torch.equal(v, start[k]), k
    # the anchor travels in the state dict
    other = make(freeze_actor_iterations=1)
    other.load_state_dict(alg.state_dict())
    for (k, v), (k2, v2) in zip(alg.anchor.state_dict().items(),
                                other.anchor.state_dict().items()):
        assert k == k2 and torch.equal(v, v2)


def test_anchor_keeps_a_finetuned_actor_closer_to_its_start():
    def drift(coef):
        alg = make(anchor_coef=coef, learning_rate=1e-2, schedule="fixed")
        start = copy.deepcopy(alg.model.actor)
        for i in range(6):
            fill(alg, seed=i)
            alg.update()
        obs = torch.randn(512, D)
        with torch.no_grad():
            return (alg.model.actor(obs) - start(obs)).square().mean().item()
    assert drift(50.0) < 0.5 * drift(0.0)


def test_anchor_coefficient_decays_linearly_after_the_frozen_updates():
    alg = make(anchor_coef=2.0, anchor_coef_final=0.5, anchor_decay_iterations=10,
               freeze_actor_iterations=4)
    assert alg.anchor_coef(0) == alg.anchor_coef(4) == 2.0
    assert alg.anchor_coef(9) == pytest.approx(1.25)
    assert alg.anchor_coef(14) == alg.anchor_coef(100) == 0.5
    assert make(anchor_coef=1.0).anchor_coef(1000) == 1.0
    with pytest.raises(ValueError):
        PPOConfig(anchor_coef=-1.0)


def test_value_bias_init_matches_the_mean_return_without_touching_the_advantages():
    torch.manual_seed(0)
    cfg = PPOConfig(num_steps_per_env=8, value_bias_init=True, num_learning_epochs=1)
    alg = ACPPO(ActorCritic(D, A, K, SMALL), cfg, P3OConfig(cost_names=NAMES), N, K)
    fill(alg, cost_level=1.0, reward_offset=100.0)
    adv = alg.storage.advantages.clone()
    obs = alg.storage.obs.reshape(-1, D)
    target = alg.storage.returns.mean()
    alg._init_value_biases()
    assert alg.model.value(obs).mean().item() == pytest.approx(target.item(), rel=1e-4)
    c_target = alg.storage.cost_returns.reshape(-1, K).mean(0)
    assert torch.allclose(alg.model.cost_value(obs).mean(0), c_target, rtol=1e-4)
    assert torch.equal(alg.storage.advantages, adv)


def acppo(**p3o):
    torch.manual_seed(0)
    cfg = PPOConfig(num_steps_per_env=8, num_mini_batches=2, num_learning_epochs=2)
    return ACPPO(ActorCritic(D, A, K, SMALL), cfg,
                 P3OConfig(cost_names=NAMES, kappa_start=(1.0,), kappa_final=(1.0,), **p3o), N, K)


def test_violation_in_return_units_separates_met_from_violated_constraints():
    # costs ~ U(0, 0.01): mean 0.005. Thresholds 0.05 (met with margin), 0 (violated), 0.005.
    step = acppo(thresholds=(0.05, 0.0, 0.005))
    ret = acppo(thresholds=(0.05, 0.0, 0.005), violation_units="return")
    for a in (step, ret):
        fill(a, cost_level=0.01)
        a.begin_update()
    v_step, v_ret = step._violation, ret._violation
    gap = (ret._step_cost - ret._d) / (1 - ret.cfg.gamma)
    assert torch.allclose(v_ret, (gap + ret._c_mu) / ret._c_sigma)
    # the per-step gap is diluted 100x in the "step" reading, not in the "return" one
    assert v_ret[0] < v_step[0] and v_ret[1] > v_step[1]
    assert v_ret[0] < -1.0 and v_ret[1] > 1.0


def test_floor_on_the_cost_advantage_std_bounds_the_violation():
    free = acppo(thresholds=(0.0,))
    floored = acppo(thresholds=(0.0,), min_cost_adv_std=10.0)
    for a in (free, floored):
        fill(a, cost_level=1e-6)  # a cost that is almost always 0: tiny std(A_c)
        a.begin_update()
    assert (floored._c_sigma == 10.0).all()
    assert floored._violation.abs().max() < free._violation.abs().max()
    with pytest.raises(ValueError):
        P3OConfig(violation_units="per_step")
    with pytest.raises(ValueError):
        P3OConfig(min_cost_adv_std=0.0)
