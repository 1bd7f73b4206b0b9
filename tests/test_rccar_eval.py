"""The evaluation rollout on the RC car: every env's first episode, its decisions and per-step trace."""

import math

import torch

from robots.common.rollout import first_episodes
from robots.rccar.config import RCCarTrainConfig, make_env


class _HoldPolicy:
    """A fixed command; env i holds it for (i % 4) + 1 steps at every decision."""

    def act(self, obs, deterministic=True, generator=None):
        n = obs.shape[0]
        u = torch.tensor([[0.3, 0.5]], dtype=obs.dtype).expand(n, 2)
        return u, torch.arange(n) % 4 + 1


def test_first_episodes_statistics_match_the_wrapper():
    torch.manual_seed(0)
    cfg = RCCarTrainConfig(variant="tarc", max_hold=4, num_envs=8, compile=False, seed=0)
    env = make_env(cfg, gamma=0.9, starts="eval", record=True)
    roll = first_episodes(_HoldPolicy(), env, seed=5)
    T = env.max_episode_steps
    q = roll.query_flags()
    assert q.shape == (T, 8)
    for i in range(8):
        k = i % 4 + 1
        # one query every k steps from t = 0, as the wrapper counted them
        assert q[:, i].nonzero().squeeze(-1).tolist() == list(range(0, T, k))
        assert int(roll.episode_queries[i]) == math.ceil(T / k)
        # the last hold is cut short by the episode's end: it executes only the steps left
        assert roll.hold_in_effect(i) == [k] * (T - T % k) + [T % k] * (T % k)
    assert sorted(set(roll.holds().tolist())) == [1, 2, 3, 4]
    # the per-step trace of the first episodes adds up to the wrapper's episode return
    rewards = roll.first_episode("reward")
    assert rewards.shape == (T, 8)
    torch.testing.assert_close(rewards.double().sum(0), roll.episode_return, rtol=1e-5, atol=1e-4)
    # envs with short holds finish first and keep stepping; their second episode is not in the trace view
    assert len(roll.trace) > T and roll.first_episode("state").shape == (T, 8, 6)


def test_stochastic_rollout_is_reproducible_per_seed():
    """Sampled actions come from a generator seeded with the evaluation seed, not torch's global RNG."""
    from tarc_core.modules import ActorCritic

    cfg = RCCarTrainConfig(variant="tarc", max_hold=4, num_envs=8, compile=False)
    env = make_env(cfg, gamma=0.9, starts="eval")
    torch.manual_seed(0)
    policy = ActorCritic(obs_dim=env.obs_dim, action_dim=env.action_dim, num_durations=4, policy_hidden=(16,),
                         critic_hidden=(16,))
    runs = []
    for global_seed in (1, 2):
        torch.manual_seed(global_seed)  # must not matter
        roll = first_episodes(policy, env, seed=5, deterministic=False)
        runs.append((roll.episode_return.clone(), roll.holds().clone()))
    assert torch.equal(runs[0][0], runs[1][0]) and torch.equal(runs[0][1], runs[1][1])
    other = first_episodes(policy, env, seed=6, deterministic=False)
    assert not torch.equal(other.holds()[:20], runs[0][1][:20])
