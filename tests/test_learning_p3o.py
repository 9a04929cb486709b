"""AC-PPO's P3O penalty: inactive -> exactly PPO; active -> larger loss, pushes off costly actions."""

import copy
import math

import pytest
import torch

from wlm.learning.networks import ActorCritic, NetworkConfig
from wlm.learning.p3o import ACPPO, P3OConfig, log_barrier_penalty, make_acppo, relu_penalty
from wlm.learning.ppo import PPO, PPOConfig

D, A, K, N = 3, 2, 3, 32
SMALL = NetworkConfig(actor_hidden=(16,), critic_hidden=(16,))
NAMES = ("c0", "c1", "c2")


def fill(alg, cost_level: float, seed: int = 0):
    """The same 8-step rollout into `alg` (costs ~ cost_level * U(0, 1), random time-outs)."""
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    for _ in range(alg.cfg.num_steps_per_env):
        obs = torch.randn(N, D, generator=g)
        alg.act(obs)
        alg.process_env_step(torch.randn(N, generator=g), cost_level * torch.rand(N, K, generator=g),
                             torch.rand(N, generator=g) < 0.1, torch.rand(N, generator=g) < 0.1)
    alg.compute_returns(torch.randn(N, D, generator=g))


def pair(thresholds, form="relu"):
    torch.manual_seed(0)
    model = ActorCritic(D, A, K, SMALL)
    cfg = PPOConfig(num_steps_per_env=8, num_mini_batches=2, num_learning_epochs=2)
    ppo = PPO(copy.deepcopy(model), cfg, N, K)
    p3o = P3OConfig(cost_names=NAMES, thresholds=thresholds, kappa_start=(1.0,),
                    kappa_final=(1.0,), form=form)
    acppo = ACPPO(copy.deepcopy(model), cfg, p3o, N, K)
    return ppo, acppo


def batch_losses(ppo, acppo, cost_level):
    fill(ppo, cost_level)
    fill(acppo, cost_level)
    ppo.begin_update()
    acppo.begin_update()
    torch.manual_seed(1)
    b1 = next(ppo.storage.minibatches(1))
    torch.manual_seed(1)
    b2 = next(acppo.storage.minibatches(1))
    return ppo.minibatch_loss(b1), acppo.minibatch_loss(b2)


def test_penalty_is_zero_and_loss_equals_ppo_when_constraints_met():
    ppo, acppo = pair(thresholds=(0.5, 0.5, 0.5))  # costs in [0, 0.01] per step
    (l_ppo, _, _), (l_ac, stats, _) = batch_losses(ppo, acppo, cost_level=0.01)
    assert stats["loss/constraint_penalty"] == 0.0
    assert l_ac.item() == l_ppo.item()
    # and a whole update moves every parameter identically
    ppo, acppo = pair(thresholds=(0.5, 0.5, 0.5))
    fill(ppo, 0.01)
    fill(acppo, 0.01)
    torch.manual_seed(3)
    ppo.update()
    torch.manual_seed(3)
    s = acppo.update()
    assert s["loss/constraint_penalty"] == 0.0
    for (n1, p1), (n2, p2) in zip(ppo.model.named_parameters(), acppo.model.named_parameters()):
        assert n1 == n2 and torch.equal(p1, p2), n1


def test_penalty_raises_the_loss_when_a_constraint_is_violated():
    for form in ("relu", "log_barrier"):
        ppo, acppo = pair(thresholds=(0.0, 0.5, 0.5) if form == "relu" else (0.3, 0.5, 0.5),
                          form=form)
        (l_ppo, _, _), (l_ac, stats, _) = batch_losses(ppo, acppo, cost_level=1.0)
        assert stats["loss/constraint_penalty"] > 0.0
        assert l_ac.item() > l_ppo.item()
    assert stats["constraint/c0/slack"] < 0  # infeasible: 0.3 < mean cost 0.5, still finite
    assert math.isfinite(l_ac.item())


@pytest.mark.parametrize("form", ["relu", "log_barrier"])
def test_penalty_gradient_moves_the_policy_off_costly_actions(form):
    """1-D bandit, cost = 1 where a > 0: descending the penalty alone lowers the mean action."""
    torch.manual_seed(0)
    model = ActorCritic(1, 1, 1, NetworkConfig(actor_hidden=(8,), critic_hidden=(8,)))
    obs = torch.zeros(4096, 1)
    with torch.no_grad():
        step = model.act(obs)
    cost = (step.actions[:, 0] > 0).float()
    adv = (cost - cost.mean())[:, None]  # 1-step episodes: A_c = c - V, V = E[c]
    mu, sigma = adv.mean(0), adv.std(0)
    viol = (cost.mean() - 0.0 + mu) / sigma  # threshold 0: violated
    opt = torch.optim.SGD(model.actor.parameters(), lr=0.05)
    mean0 = model.act_inference(obs[:1]).item()
    for _ in range(10):
        logp = model.distribution(obs).log_prob(step.actions).sum(-1)
        ratio = torch.exp(logp - step.log_prob)
        if form == "relu":
            pen, _ = relu_penalty(ratio, (adv - mu) / sigma, viol[None], torch.ones(1), 0.2)
        else:
            pen, _ = log_barrier_penalty(ratio, adv, cost.mean()[None], torch.tensor([0.2]),
                                         1.0, 1e-2, 0.2)
        opt.zero_grad()
        pen.backward()
        opt.step()
    mean1 = model.act_inference(obs[:1]).item()
    assert mean1 < mean0 - 0.05


def test_kappa_ramp_and_plain_ppo_switch():
    cfg = P3OConfig(cost_names=NAMES, thresholds=(0.0,), kappa_start=(0.1, 0.2, 0.3),
                    kappa_final=(1.0,), kappa_ramp_iterations=10)
    assert cfg.kappa(0) == pytest.approx((0.1, 0.2, 0.3))
    assert cfg.kappa(5) == pytest.approx((0.55, 0.6, 0.65))
    assert cfg.kappa(10) == cfg.kappa(99) == pytest.approx((1.0, 1.0, 1.0))
    assert P3OConfig(kappa_ramp_iterations=0).kappa(0) == (1.0, 1.0, 1.0)
    alg = make_acppo(D, A, N, SMALL, PPOConfig(num_steps_per_env=4),
                     P3OConfig(use_constraint_critic=False))
    assert alg.model.cost_critic is None and alg.storage.K == 3
    with pytest.raises(ValueError, match="constraint critic with 3 heads"):
        ACPPO(ActorCritic(D, A, 0, SMALL), None, P3OConfig(), N)


def test_actor_frozen_for_the_first_iterations():
    torch.manual_seed(0)
    alg = make_acppo(D, A, N, SMALL, PPOConfig(num_steps_per_env=8, freeze_actor_iterations=1),
                     P3OConfig(cost_names=NAMES, thresholds=(0.0,)))
    actor0 = copy.deepcopy(alg.model.actor.state_dict())
    critic0 = copy.deepcopy(alg.model.critic.state_dict())
    fill(alg, 1.0)
    s = alg.update()
    assert s["policy/actor_frozen"] == 1.0
    for k, v in alg.model.actor.state_dict().items():
        assert torch.equal(v, actor0[k]), k
    assert any(not torch.equal(v, critic0[k]) for k, v in alg.model.critic.state_dict().items())
    fill(alg, 1.0, seed=1)
    s = alg.update()
    assert s["policy/actor_frozen"] == 0.0
    assert any(not torch.equal(v, actor0[k]) for k, v in alg.model.actor.state_dict().items())
