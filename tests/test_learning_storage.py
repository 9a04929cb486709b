"""GAE against a plain reference loop (dones, time-out bootstrap), the buffer and minibatches."""

import pytest
import torch

from wlm.learning.networks import ActorCritic, NetworkConfig
from wlm.learning.ppo import PPO, PPOConfig
from wlm.learning.storage import RolloutStorage, compute_gae


def reference_gae(rewards, values, terminated, truncated, final_values, last_values, gamma, lam):
    """Per-env scalar loop, written from the definition: a terminal step has no future; a
    time-out step's future is its final observation's value and no further trace."""
    T, N = rewards.shape
    adv = torch.zeros(T, N, dtype=torch.float64)
    for n in range(N):
        running = 0.0
        for t in reversed(range(T)):
            if terminated[t, n]:
                target, running = rewards[t, n], 0.0
            elif truncated[t, n]:
                target, running = rewards[t, n] + gamma * final_values[t, n], 0.0
            else:
                nxt = last_values[n] if t == T - 1 else values[t + 1, n]
                target = rewards[t, n] + gamma * nxt
            delta = target - values[t, n]
            running = delta + gamma * lam * running
            adv[t, n] = running
    return adv


def random_episode_data(T=9, N=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    r = torch.randn(T, N, generator=g, dtype=torch.float64)
    v = torch.randn(T, N, generator=g, dtype=torch.float64)
    term = torch.rand(T, N, generator=g) < 0.15
    trunc = (torch.rand(T, N, generator=g) < 0.15) & ~term
    final_v = torch.randn(T, N, generator=g, dtype=torch.float64)
    last_v = torch.randn(N, generator=g, dtype=torch.float64)
    return r, v, term, trunc, final_v, last_v


@pytest.mark.parametrize("gamma,lam", [(0.99, 0.95), (0.9, 1.0), (0.5, 0.0)])
def test_gae_matches_reference_loop(gamma, lam):
    r, v, term, trunc, final_v, last_v = random_episode_data()
    assert term.any() and trunc.any()
    adv, ret = compute_gae(r, v, term | trunc, last_v, gamma, lam, final_v * trunc)
    ref = reference_gae(r, v, term, trunc, final_v, last_v, gamma, lam)
    torch.testing.assert_close(adv, ref)
    torch.testing.assert_close(ret, ref + v)


def test_gae_per_cost_channel_equals_separate_runs():
    r, v, term, trunc, final_v, last_v = random_episode_data(seed=1)
    r2, v2, _, _, f2, l2 = random_episode_data(seed=2)
    rk, vk = torch.stack([r, r2], -1), torch.stack([v, v2], -1)
    fk, lk = torch.stack([final_v, f2], -1), torch.stack([last_v, l2], -1)
    done = term | trunc
    adv, _ = compute_gae(rk, vk, done, lk, 0.97, 0.9, fk * trunc[..., None])
    for k, (rr, vv, ff, ll) in enumerate([(r, v, final_v, last_v), (r2, v2, f2, l2)]):
        ref = reference_gae(rr, vv, term, trunc, ff, ll, 0.97, 0.9)
        torch.testing.assert_close(adv[..., k], ref)


def test_storage_keeps_truncation_apart_and_bootstraps_final_obs():
    """The PPO glue: a time-out uses V(final_obs), a termination nothing, both cut the trace."""
    torch.manual_seed(0)
    N, D, A, K = 3, 4, 2, 2
    model = ActorCritic(D, A, K, NetworkConfig(actor_hidden=(8,), critic_hidden=(8,)))
    alg = PPO(model, PPOConfig(num_steps_per_env=2, gamma=0.9, lam=0.8), N, K)
    obs0, final = torch.randn(N, D), torch.randn(N, D)
    alg.act(obs0)
    term = torch.tensor([True, False, True])
    trunc = torch.tensor([False, True, True])  # env 2 both: counts as terminated
    alg.process_env_step(torch.ones(N), torch.ones(N, K), term, trunc, final_obs=final)
    st = alg.storage
    assert st.dones[0].tolist() == [True, True, True]
    assert st.truncated[0].tolist() == [False, True, False]
    obs1 = torch.randn(N, D)
    alg.act(obs1)
    alg.process_env_step(torch.zeros(N), torch.zeros(N, K), torch.zeros(N, dtype=torch.bool),
                         torch.zeros(N, dtype=torch.bool))
    alg.compute_returns(torch.randn(N, D))  # the critics evaluate the whole rollout here
    with torch.no_grad():
        v_final, c_final = model.value(final), model.cost_value(final)
    assert st.bootstrap_values[0].tolist() == pytest.approx([0.0, v_final[1].item(), 0.0])
    assert st.bootstrap_cost_values[0, 1].tolist() == pytest.approx(c_final[1].tolist())
    assert st.bootstrap_cost_values[0, 0].abs().sum() == 0
    with torch.no_grad():
        v0 = model.value(obs0)
    # step 0 of env 1 (time-out): A = 1 + 0.9 V(final) - V(obs0), no trace from step 1
    assert st.advantages[0, 1].item() == pytest.approx(1 + 0.9 * v_final[1].item() - v0[1].item(),
                                                       abs=1e-5)
    assert st.advantages[0, 0].item() == pytest.approx(1 - v0[0].item(), abs=1e-5)


def test_minibatches_cover_every_transition_once_per_epoch():
    T, N = 4, 6
    st = RolloutStorage(T, N, obs_dim=1, action_dim=1, num_costs=1, num_cost_values=1)
    for t in range(T):
        st.add(obs=(t * N + torch.arange(N, dtype=torch.float32))[:, None],
               actions=torch.zeros(N, 1), log_probs=torch.zeros(N), action_mean=torch.zeros(N, 1),
               action_std=torch.ones(1), rewards=torch.zeros(N), costs=torch.zeros(N, 1),
               terminated=torch.zeros(N, dtype=torch.bool), truncated=torch.zeros(N, dtype=torch.bool),
               values=torch.zeros(N), cost_values=torch.zeros(N, 1))
    with pytest.raises(RuntimeError, match="full"):
        st.add(obs=torch.zeros(N, 1), actions=torch.zeros(N, 1), log_probs=torch.zeros(N),
               action_mean=torch.zeros(N, 1), action_std=torch.ones(1), rewards=torch.zeros(N),
               costs=torch.zeros(N, 1), terminated=torch.zeros(N, dtype=torch.bool),
               truncated=torch.zeros(N, dtype=torch.bool), values=torch.zeros(N),
               cost_values=torch.zeros(N, 1))
    st.compute_returns(torch.zeros(N), torch.zeros(N, 1), 0.99, 0.95)
    batches = list(st.minibatches(num_mini_batches=4, num_epochs=2,
                                  generator=torch.Generator().manual_seed(0)))
    assert len(batches) == 8 and batches[0].obs.shape == (6, 1)
    assert batches[0].cost_advantages.shape == (6, 1)
    for e in range(2):
        seen = torch.cat([b.obs[:, 0] for b in batches[4 * e:4 * e + 4]]).sort().values
        assert seen.tolist() == list(range(T * N))
