"""The soft query cost's optional warm-up: c ramps linearly from 0 over the first env steps, then stays."""

import pytest

from tarc_core.ppo import PPOConfig, PPORunner
from tarc_core.wrappers import TimeAdaptiveVecEnv
from tests.test_core_envs import PointMassVecEnv


def _runner(**kw):
    cfg = PPOConfig(num_envs=8, batch_size=8, num_minibatches=2, unroll_length=5, num_updates_per_batch=1,
                    gamma=0.95, policy_hidden=(8,), critic_hidden=(8,), seed=0, **kw)
    env = TimeAdaptiveVecEnv(PointMassVecEnv(num_envs=8, max_episode_steps=30, seed=0), max_hold=4, gamma=cfg.gamma)
    return PPORunner(env, cfg, progress=False)


def test_cost_ramps_from_zero_over_the_warmup_then_stays():
    runner = _runner(cost=0.2, cost_warmup=200)
    assert runner.cost == 0.0
    hist = runner.learn(400)
    for h in hist:  # each batch is charged the cost at the env steps before it
        assert h["cost"] == pytest.approx(0.2 * min(1.0, (h["env_steps"] - h["batch_env_steps"]) / 200))
    assert [h["cost"] for h in hist] == sorted(h["cost"] for h in hist)  # non-decreasing
    assert hist[0]["cost"] == 0.0 and hist[-1]["cost"] == 0.2 and runner.cost == 0.2
    assert _runner(cost=0.2).cost == 0.2  # no warm-up: the paper's constant c from the first batch
    with pytest.raises(ValueError, match="cost_warmup"):
        PPOConfig(cost_warmup=-1)
