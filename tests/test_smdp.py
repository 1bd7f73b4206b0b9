"""Semi-Markov reward, GAE and TD target (eq. 3 / Proposition 1, appendix A remark)."""

import pytest
import torch

from tarc_core.smdp import (
    decision_query_ratio,
    decision_rewards,
    discounted_query_ratio,
    gae,
    lowest_query_ratio,
    td_target,
)


def _rng(seed=0):
    return torch.Generator().manual_seed(seed)


def test_decision_rewards_hand_example():
    r = torch.tensor([1.0, 2.0, 3.0, 4.0, 5.0])
    d = torch.tensor([2, 1, 5])
    R, k = decision_rewards(r, d, gamma=0.5, cost=0.1)
    # decision 0: 1 + 0.5*2; decision 1: 3; decision 2 clipped to the 2 remaining steps: 4 + 0.5*5
    assert k.tolist() == [2, 1, 2]
    torch.testing.assert_close(R, torch.tensor([2.0 - 0.1, 3.0 - 0.1, 6.5 - 0.1]))


def test_decision_rewards_stop_at_episode_end_and_padding():
    r = torch.tensor([1.0, 1.0, 1.0, 1.0])
    dones = torch.tensor([False, True, False, False])
    d = torch.tensor([3, 4, 1, 1])
    R, k = decision_rewards(r, d, gamma=0.9, cost=0.5, dones=dones)
    # the first hold stops after the terminal step 1; the next decision is the new episode
    assert k.tolist() == [2, 2, 0, 0]
    torch.testing.assert_close(R, torch.tensor([1.9 - 0.5, 1.9 - 0.5, 0.0, 0.0]))


def test_proposition_1_numerically():
    """Discounted return - lambda (discounted queries - K/(1-g)) == sum_n g^{t_n} R_n + lambda K/(1-g)."""
    g = _rng(1)
    T, B, gamma, lam, K = 60, 8, 0.93, 0.37, 0.4
    rewards = torch.randn(T, B, generator=g, dtype=torch.float64)
    durations = torch.randint(1, 7, (T, B), generator=g)  # enough decisions to cover T
    R, k = decision_rewards(rewards, durations, gamma, cost=lam)
    assert torch.all(k.sum(0) == T)
    t_n = torch.cumsum(k, 0) - k  # start time of every decision
    queries = torch.zeros(T, B, dtype=torch.float64)
    valid = k > 0
    for b in range(B):
        queries[t_n[valid[:, b], b], b] = 1.0
    disc = gamma ** torch.arange(T, dtype=torch.float64)[:, None]
    lagrangian = (disc * rewards).sum(0) - lam * ((disc * queries).sum(0) - K / (1 - gamma))
    decomposed = torch.where(valid, gamma ** t_n.double() * R, torch.zeros_like(R)).sum(0) + lam * K / (1 - gamma)
    torch.testing.assert_close(lagrangian, decomposed, rtol=1e-12, atol=1e-12)


def _textbook_gae(rewards, values, last_value, dones, gamma, lam):
    """CleanRL-style GAE over steps: dones[t] marks that step t ended its episode by termination."""
    T = rewards.shape[0]
    adv = torch.zeros_like(rewards)
    lastgaelam = 0
    for t in reversed(range(T)):
        nextnonterminal = 1.0 - dones[t].double()
        nextvalues = last_value if t == T - 1 else values[t + 1]
        delta = rewards[t] + gamma * nextvalues * nextnonterminal - values[t]
        adv[t] = lastgaelam = delta + gamma * lam * nextnonterminal * lastgaelam
    return adv, adv + values


def test_gae_with_unit_holds_equals_textbook_gae_exactly():
    g = _rng(2)
    T, B, gamma, lam = 50, 6, 0.97, 0.9
    rewards = torch.randn(T, B, generator=g, dtype=torch.float64)
    values = torch.randn(T, B, generator=g, dtype=torch.float64)
    last_value = torch.randn(B, generator=g, dtype=torch.float64)
    dones = torch.rand(T, B, generator=g) < 0.1
    next_values = torch.cat([values[1:], last_value[None]])
    steps = torch.ones(T, B, dtype=torch.long)
    adv, ret = gae(rewards, values, next_values, steps, dones, torch.zeros_like(dones), gamma, lam)
    adv_ref, ret_ref = _textbook_gae(rewards, values, last_value, dones, gamma, lam)
    assert torch.equal(adv, adv_ref)
    assert torch.equal(ret, ret_ref)


def _random_smdp_batch(seed, N=40, B=5, max_hold=5):
    g = _rng(seed)
    R = torch.randn(N, B, generator=g, dtype=torch.float64)
    V = torch.randn(N, B, generator=g, dtype=torch.float64)
    V_next = torch.randn(N, B, generator=g, dtype=torch.float64)
    k = torch.randint(1, max_hold + 1, (N, B), generator=g)
    u = torch.rand(N, B, generator=g)
    term, trunc = u < 0.08, (u >= 0.08) & (u < 0.16)
    # where an episode did not end, the next state's value is the next decision's value
    cont = ~(term | trunc)
    V_next[:-1][cont[:-1]] = V[1:][cont[:-1]]
    return R, V, V_next, k, term, trunc


def test_gae_equals_brute_force_per_decision_sum():
    gamma, lam = 0.9, 0.95
    R, V, V_next, k, term, trunc = _random_smdp_batch(3)
    adv, ret = gae(R, V, V_next, k, term, trunc, gamma, lam)
    N = R.shape[0]
    gk = gamma ** k.double()
    delta = R + gk * V_next * (~term).double() - V
    ref = torch.zeros_like(R)
    for n in range(N):
        weight = torch.ones_like(R[0])
        for m in range(n, N):
            ref[n] += weight * delta[m]
            weight = weight * gk[m] * lam * (~(term[m] | trunc[m])).double()
    torch.testing.assert_close(adv, ref, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(ret, ref + V)


def test_gae_lambda_one_is_step_level_monte_carlo_return():
    """lam = 1: returns are per-step discounted returns of the episode, minus the discounted costs of
    the decisions, bootstrapped with V(final state) at a timeout and with nothing at termination."""
    g = _rng(4)
    gamma, c, T, B = 0.9, 0.2, 80, 4
    r = torch.randn(T, B, generator=g, dtype=torch.float64)
    u = torch.rand(T, B, generator=g)
    term_step, trunc_step = u < 0.03, (u >= 0.03) & (u < 0.06)
    trunc_step[-1] = ~term_step[-1]  # the rollout ends in a timeout-like cut (bootstrap)
    durations = torch.randint(1, 6, (T, B), generator=g)
    R, k = decision_rewards(r, durations, gamma, cost=c, dones=term_step | trunc_step)
    N = int((k > 0).sum(0).max())
    for b in range(B):
        kb = k[:, b][k[:, b] > 0]
        n_dec = kb.shape[0]
        ends = torch.cumsum(kb, 0) - 1  # last step of every decision
        starts = ends - kb + 1
        term = term_step[ends, b]
        trunc = trunc_step[ends, b]
        V = torch.randn(n_dec, generator=g, dtype=torch.float64)
        V_final = torch.randn(n_dec, generator=g, dtype=torch.float64)  # V(pre-reset final state)
        cont = ~(term | trunc)
        V_next = torch.where(cont, torch.cat([V[1:], V[:1]]), V_final)
        _, ret = gae(R[:n_dec, b], V, V_next, kb, term, trunc, gamma, 1.0)
        for n in range(n_dec):
            m, G, t0 = n, 0.0, int(starts[n])
            while True:
                G -= c * gamma ** (int(starts[m]) - t0)
                if not cont[m]:
                    break
                m += 1
            end = int(ends[m])
            G += sum(gamma ** (t - t0) * float(r[t, b]) for t in range(t0, end + 1))
            if trunc[m]:
                G += gamma ** (end + 1 - t0) * float(V_final[m])
            assert abs(float(ret[n]) - G) < 1e-9
    assert N > 10


def test_td_target():
    R = torch.tensor([1.0, 1.0, 1.0])
    k = torch.tensor([1, 3, 2])
    term = torch.tensor([False, False, True])
    q = torch.tensor([2.0, 2.0, 2.0])
    torch.testing.assert_close(td_target(R, k, term, q, 0.5), torch.tensor([2.0, 1.25, 1.0]))


def test_discounted_query_ratio():
    gamma, T = 0.9, 200
    full = discounted_query_ratio(torch.ones(T, 3, dtype=torch.bool), gamma)
    torch.testing.assert_close(full, torch.full((3,), 1 - gamma**T))
    q = torch.zeros(T)
    q[::4] = 1  # one query every 4 steps
    expected = (1 - gamma) / (1 - gamma**4) * (1 - gamma ** T)
    torch.testing.assert_close(discounted_query_ratio(q, gamma), torch.tensor(expected))


@pytest.mark.parametrize("gamma", [0.9, 1.0])
def test_decision_query_ratio_matches_episode_ratio(gamma):
    g = _rng(5)
    T = 120
    d = torch.randint(1, 8, (T,), generator=g)
    _, k = decision_rewards(torch.zeros(T), d, gamma)
    k = k[k > 0]
    t_n = torch.cumsum(k, 0) - k
    q = torch.zeros(T)
    q[t_n] = 1
    if gamma < 1:
        expected = discounted_query_ratio(q, gamma) / (1 - gamma**T)
    else:
        expected = q.mean()
    torch.testing.assert_close(decision_query_ratio(t_n, k, gamma), expected.float())
    # a fixed-rate controller queries every step: ratio exactly 1
    ones = torch.ones(T, dtype=torch.long)
    torch.testing.assert_close(decision_query_ratio(torch.arange(T), ones, gamma), torch.tensor(1.0))


def test_bad_durations_rejected():
    with pytest.raises(ValueError, match="durations must be >= 1"):
        decision_rewards(torch.zeros(4), torch.tensor([1, 0]), 0.9)


@pytest.mark.parametrize("gamma", [0.97, 1.0])
def test_lowest_query_ratio_is_every_decision_held_longest(gamma):
    # the batch ratio of any mix of holds 1..4 lies above it; holding 4 every time realises it
    g = _rng(7)
    floor = lowest_query_ratio(4, gamma)
    for _ in range(20):
        k = torch.randint(1, 5, (200,), generator=g)
        t_n = torch.cumsum(k, 0) - k
        assert decision_query_ratio(t_n, k, gamma).item() >= floor - 1e-6
    k = torch.full((200,), 4)
    assert abs(decision_query_ratio(torch.cumsum(k, 0) - k, k, gamma).item() - floor) < 1e-6
    assert lowest_query_ratio(1, gamma) == pytest.approx(1.0)
    if gamma < 1:  # the Go1's gamma: TARC-4 can go down to 0.262, a hold of at most 3 only to 0.344
        assert (round(lowest_query_ratio(4, gamma), 3), round(lowest_query_ratio(3, gamma), 3)) == (0.262, 0.344)
    with pytest.raises(ValueError, match="max_hold must be >= 1, got 0"):
        lowest_query_ratio(0, gamma)
