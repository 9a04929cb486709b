"""Normaliser statistics, actor std limits, critic heads, strict config building."""

import math

import numpy as np
import pytest
import torch

from wlm.learning.config import ConfigError
from wlm.learning.networks import ActorCritic, GaussianActor, NetworkConfig, ObsNormalizer
from wlm.learning.p3o import P3OConfig
from wlm.learning.ppo import PPOConfig
from wlm.sim.layout import OBS_DIM

OBS_DIM, ACTION_DIM = OBS_DIM, 12  # sim/layout.py


def test_normalizer_running_stats_match_numpy_and_live_in_state_dict():
    g = torch.Generator().manual_seed(0)
    chunks = [torch.randn(n, 5, generator=g) * torch.arange(1, 6) + 3.0 for n in (7, 50, 1, 33)]
    norm = ObsNormalizer(5, clip=None)
    for c in chunks:
        norm.update(c)
    allx = torch.cat(chunks).double().numpy()
    np.testing.assert_allclose(norm.mean.numpy(), allx.mean(0), rtol=1e-5)
    np.testing.assert_allclose(norm.var.numpy(), allx.var(0), rtol=1e-4)
    assert norm.count.item() == 91
    assert {"mean", "var", "count"} <= set(norm.state_dict())
    y = norm(torch.cat(chunks))
    assert y.mean(0).abs().max() < 1e-4 and (y.std(0) - 1).abs().max() < 0.02
    clipped = ObsNormalizer(5, clip=2.0)
    clipped.load_state_dict(norm.state_dict())
    assert clipped(torch.full((1, 5), 1e6)).max().item() == 2.0
    off = ObsNormalizer(5, enabled=False)
    off.update(chunks[0])
    x = torch.randn(3, 5)
    assert torch.equal(off(x), x)


def test_actor_std_initial_and_clamped():
    a = GaussianActor(4, 3, (16,), "tanh", init_std=(0.5, 1.0, 2.0), max_std=0.8)
    assert a.std.tolist() == pytest.approx([0.5, 0.8, 0.8])
    with torch.no_grad():
        a.log_std.fill_(3.0)
    assert a.std.tolist() == pytest.approx([0.8] * 3)
    a.clamp_std_()
    assert a.log_std.tolist() == pytest.approx([math.log(0.8)] * 3)
    d = a.distribution(torch.zeros(2, 4))
    assert d.mean.shape == (2, 3) and torch.allclose(d.stddev, torch.full((2, 3), 0.8))
    with pytest.raises(ValueError, match="init_std"):
        GaussianActor(4, 3, init_std=(1.0, 2.0))


def test_actor_critic_shapes():
    m = ActorCritic(OBS_DIM, ACTION_DIM, 3, NetworkConfig(actor_hidden=(32, 16),
                                                          critic_hidden=(32,)))
    obs = torch.randn(10, OBS_DIM)
    step = m.act(obs)
    assert step.actions.shape == (10, ACTION_DIM) and step.log_prob.shape == (10,)
    assert m.value(obs).shape == (10,) and m.cost_value(obs).shape == (10, 3)
    assert torch.equal(m.act(obs, deterministic=True).actions, m.act_inference(obs))
    # act writes out the sampling and density that the update takes from distribution()
    torch.manual_seed(3)
    step = m.act(obs * 3)
    torch.manual_seed(3)
    dist = m.distribution(obs * 3)
    drawn = dist.sample()
    assert torch.equal(step.actions, drawn)
    torch.testing.assert_close(step.log_prob, dist.log_prob(drawn).sum(-1), rtol=0, atol=1e-6)
    assert ActorCritic(OBS_DIM, ACTION_DIM, 0).cost_value(obs) is None
    # the actor starts near zero mean (small output gain) with the configured std
    assert m.act_inference(obs).abs().max() < 0.5


def test_configs_reject_unknown_keys_and_coerce_lists():
    cfg = PPOConfig.from_dict({"clip_param": 0.1, "num_mini_batches": 2})
    assert cfg.clip_param == 0.1 and cfg.gamma == 0.99
    with pytest.raises(ConfigError, match=r"unknown key\(s\) 'clip_parm'.*valid keys are: .*"
                                          r"clip_param"):
        PPOConfig.from_dict({"clip_parm": 0.1})
    p = P3OConfig.from_dict({"thresholds": [0.0, 0.3, 0.0], "kappa_final": [2.0]})
    assert p.thresholds == (0.0, 0.3, 0.0) and p.per_cost("kappa_final") == (2.0, 2.0, 2.0)
    with pytest.raises(ValueError, match="thresholds has 2 entries"):
        P3OConfig(thresholds=(0.0, 1.0))
    with pytest.raises(ValueError, match="form"):
        P3OConfig(form="lagrangian")


def test_bfloat16_critics_track_float32_and_leave_the_actor_exact():
    """Critic layers in bfloat16 give float32 values within bfloat16 rounding of the float32
    critics, their float32 weights still get gradients, and the actor's output is untouched."""
    torch.manual_seed(0)
    f32 = ActorCritic(OBS_DIM, ACTION_DIM, 3, NetworkConfig(actor_hidden=(64, 32),
                                                            critic_hidden=(64, 32)))
    b16 = ActorCritic(OBS_DIM, ACTION_DIM, 3, NetworkConfig(actor_hidden=(64, 32),
                                                            critic_hidden=(64, 32),
                                                            critic_precision="bfloat16"))
    b16.load_state_dict(f32.state_dict())
    obs = torch.randn(256, OBS_DIM)
    v32, v16 = f32.value(obs), b16.value(obs)
    assert v16.dtype == torch.float32 and b16.cost_value(obs).dtype == torch.float32
    assert not torch.equal(v16, v32)  # the products really ran in bfloat16
    scale = v32.abs().mean() + v32.std()
    assert (v16 - v32).abs().max() < 0.05 * scale
    torch.testing.assert_close(b16.cost_value(obs), f32.cost_value(obs), rtol=0.05, atol=0.05)
    assert torch.equal(b16.act_inference(obs), f32.act_inference(obs))
    b16.value(obs).square().mean().backward()
    grads = [p.grad for p in b16.critic.parameters()]
    assert all(g is not None and g.dtype == torch.float32 and torch.isfinite(g).all()
               for g in grads)
    with pytest.raises(ValueError, match="critic_precision"):
        NetworkConfig(critic_precision="float16")
