"""The batched RC-car env: delay semantics, active-mask semantics, auto-reset, randomisation."""

import math

import numpy as np
import pytest
import torch

from robots.rccar import task
from robots.rccar.env import OBS_DIM, RCCarEnvConfig, RCCarGymEnv, RCCarVecEnv
from tarc_core.vec_env import validate_vec_env


def _actions(steps, n, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(steps, n, 2, generator=g) * 2 - 1


def test_protocol_and_observation_layout():
    env = RCCarVecEnv(num_envs=5, seed=3)
    validate_vec_env(env)
    assert (env.obs_dim, env.action_dim, env.max_episode_steps, env.privileged_obs_dim) == (13, 2, 200, 0)
    assert OBS_DIM == 13
    obs = env.reset()
    assert obs.shape == (5, 13) and obs.dtype == torch.float32
    s = env.state
    torch.testing.assert_close(obs[:, :2], s[:, :2])
    torch.testing.assert_close(obs[:, 2], torch.sin(s[:, 2]))
    torch.testing.assert_close(obs[:, 3], torch.cos(s[:, 2]))
    torch.testing.assert_close(obs[:, 4:7], s[:, 3:])
    assert torch.all(obs[:, 7:] == 0)  # empty delay line at the start of an episode


def test_action_chosen_at_t_is_applied_at_t_plus_3():
    n, steps = 3, 12
    env = RCCarVecEnv(num_envs=n, seed=0)
    env.reset()
    acts = _actions(steps, n)
    for t in range(steps):
        obs, _, _, _, info = env.step(acts[t])
        expected = acts[t - 3] if t >= 3 else torch.zeros(n, 2)
        torch.testing.assert_close(info["applied_action"], expected)
        # the observation carries the pending actions a_t, a_{t-1}, a_{t-2} (newest first)
        pending = [acts[t - j] if t - j >= 0 else torch.zeros(n, 2) for j in range(3)]
        torch.testing.assert_close(obs[:, 7:], torch.cat(pending, dim=-1))


def test_delay_physically():
    """Two identical cars that differ only in the action chosen at t = 5 stay identical through step
    t = 7 and differ from the state after step 8 on (the action is applied at step 8)."""
    env = RCCarVecEnv(num_envs=2, seed=0)
    env.reset()
    env.state[1] = env.state[0]
    for v in env.params.values():
        v[1] = v[0]
    acts = _actions(12, 1).expand(12, 2, 2).clone()
    acts[5, 1] = -acts[5, 0]
    for t in range(12):
        env.step(acts[t])
        same = torch.equal(env.state[0], env.state[1])
        assert same == (t < 8), t


def test_inactive_envs_do_not_advance():
    env = RCCarVecEnv(num_envs=4, seed=1)
    env.reset()
    acts = _actions(6, 4, seed=1)
    for t in range(3):
        env.step(acts[t])
    before = env.state_dict()
    active = torch.tensor([True, False, True, False])
    obs, r, term, trunc, info = env.step(acts[3], active)
    after = env.state_dict()
    for key in ("state", "history", "t", "travel", "last_applied", "episode"):
        assert torch.equal(after[key][~active], before[key][~active]), key
        assert not torch.equal(after[key][active], before[key][active]) or key == "episode", key
    assert torch.all(r[~active] == 0) and not term.any() and not trunc.any()
    assert torch.all(env.t == torch.tensor([4, 3, 4, 3]))
    torch.testing.assert_close(obs[~active], env.observation()[~active])


def test_pausing_an_env_changes_nothing_about_its_trajectory():
    """Env 1's sequence of observations and rewards over its own steps (across an episode boundary,
    so resets and their random draws are included) is the same whether it runs straight through or
    is paused at random steps while the other envs run on."""
    T = 20
    n_steps = 50
    acts = _actions(n_steps, 1, seed=5)[:, 0]

    def run(pauses: bool):
        env = RCCarVecEnv(num_envs=3, seed=9, max_episode_steps=T)
        env.reset()
        g = torch.Generator().manual_seed(2)
        seen, k = [], 0
        while k < n_steps:
            active = torch.ones(3, dtype=torch.bool)
            if pauses:
                active = torch.rand(3, generator=g) < 0.5
            a = torch.rand(3, 2, generator=g) * 2 - 1
            a[1] = acts[k]
            obs, r, _, trunc, info = env.step(a, active)
            if active[1]:
                seen.append((obs[1].clone(), r[1].clone(), bool(trunc[1]), info["final_obs"][1].clone()))
                k += 1
        return seen

    straight, paused = run(False), run(True)
    for (o1, r1, d1, f1), (o2, r2, d2, f2) in zip(straight, paused):
        torch.testing.assert_close(o1, o2, rtol=0, atol=0)
        torch.testing.assert_close(r1, r2, rtol=0, atol=0)
        assert d1 == d2
        if d1:
            torch.testing.assert_close(f1, f2, rtol=0, atol=0)
    assert sum(d for _, _, d, _ in straight) == 2


def test_truncation_and_autoreset():
    n = 6
    env = RCCarVecEnv(num_envs=n, seed=4)
    env.reset()
    params_before = {k: v.clone() for k, v in env.params.items()}
    acts = _actions(200, n, seed=4)
    for t in range(200):
        obs, r, term, trunc, info = env.step(acts[t])
        assert not term.any()
        assert bool(trunc.all()) == (t == 199) and bool(trunc.any()) == (t == 199)
    # final_obs is the last observation of the finished episode ...
    torch.testing.assert_close(info["final_obs"][:, 7:9], acts[199])
    torch.testing.assert_close(info["final_obs"][:, :2], info["final_state"][:, :2])
    # ... and obs the first one of the next episode: empty delay line, fresh start and car
    assert torch.all(obs[:, 7:] == 0)
    torch.testing.assert_close(obs, env.observation())
    assert torch.all(env.t == 0)
    for k, (lo, hi) in task.DR_RANGES.items():
        assert torch.all((env.params[k] >= lo) & (env.params[k] <= hi)), k
        if hi > lo:
            assert not torch.equal(env.params[k], params_before[k]), k
    assert torch.all(env.travel == 0)
    # command travel of the finished episode equals sum_t |u_t - u_{t-1}| of the applied actions
    applied = torch.cat((torch.zeros(3, n, 2), acts[:197]))
    expected = (applied[1:] - applied[:-1]).abs().sum(0) + applied[0].abs()
    torch.testing.assert_close(info["command_travel"], expected)


def test_seeding_and_start_sets():
    a = RCCarVecEnv(num_envs=64, seed=11).reset()
    b = RCCarVecEnv(num_envs=64, seed=11).reset()
    c = RCCarVecEnv(num_envs=64, seed=12).reset()
    assert torch.equal(a, b) and not torch.equal(a, c)
    env = RCCarVecEnv(num_envs=512, seed=0, starts="eval", domain_randomization=False)
    env.reset()
    assert (env.state[:, :2] - torch.tensor(task.NOMINAL_START[:2])).abs().max() <= 0.1 + 1e-6
    err = torch.remainder(env.state[:, 2] - math.pi + math.pi, 2 * math.pi) - math.pi
    assert err.abs().max() <= 0.1 * math.pi + 1e-5
    for k, v in env.params.items():
        assert torch.all(v == v[0]), k
    with pytest.raises(ValueError, match="starts"):
        RCCarEnvConfig(starts="anywhere")


def test_float64_env():
    env = RCCarVecEnv(num_envs=2, seed=0, dtype="float64")
    obs = env.reset()
    obs, r, *_ = env.step(torch.zeros(2, 2))
    assert obs.dtype == torch.float64 and r.dtype == torch.float64 and env.params["m"].dtype == torch.float64


@pytest.mark.filterwarnings("ignore:.*Box observation space:UserWarning")
def test_gymnasium_env_and_time_adaptive_wrapper():
    from gymnasium.utils.env_checker import check_env

    from tarc_core.wrappers import TimeAdaptiveWrapper

    env = RCCarGymEnv()
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert obs.shape == (13,) and obs.dtype == np.float32
    total, steps, done = 0.0, 0, False
    while not done:
        obs, r, term, trunc, info = env.step(np.array([0.2, 0.5], dtype=np.float32))
        total += r
        steps += 1
        done = term or trunc
    assert steps == 200 and trunc and not term
    import gymnasium as gym

    wrapped = TimeAdaptiveWrapper(gym.make("TARC/RCCarPark-v0"), max_hold=4, gamma=0.9)
    obs, _ = wrapped.reset(seed=0)
    assert obs.shape == (14,) and obs[-1] == 0.0
    obs, R, term, trunc, info = wrapped.step((np.zeros(2, dtype=np.float32), 4))
    assert info["steps"] == 4 and obs[-1] == pytest.approx(4 / 200)


@pytest.mark.slow
def test_compiled_step_matches_eager():
    acts = _actions(30, 32, seed=8)
    envs = [RCCarVecEnv(num_envs=32, seed=8, compile=c) for c in (False, True)]
    for e in envs:
        e.reset()
    for t in range(30):
        active = torch.arange(32) % 3 != t % 3
        outs = [e.step(acts[t], active) for e in envs]
        torch.testing.assert_close(outs[0][0], outs[1][0], rtol=1e-4, atol=1e-4)
        torch.testing.assert_close(outs[0][1], outs[1][1], rtol=1e-4, atol=1e-5)


def test_compiled_reset_draws_equal_the_eager_ones():
    """With ``compile=True`` a reset's counter-based uniforms come from one compiled kernel (integer hashing
    and an exactly rounded conversion): starts and car parameters equal the eager env's bit for bit, for
    every number of resetting envs (dynamic shapes), in float32 and float64."""
    from robots.rccar import env as env_mod

    for dtype in ("float32", "float64"):
        envs = [RCCarVecEnv(num_envs=9, seed=4, compile=c, dtype=dtype) for c in (False, True)]
        for e in envs:
            e.reset()
        for idx in ([3], [0, 5, 8], list(range(9)), [2, 7]):
            for e in envs:
                e._reset_rows(torch.tensor(idx))
            assert torch.equal(envs[0].state, envs[1].state) and torch.equal(envs[0]._param_table, envs[1]._param_table)
    assert "reset_uniforms" in env_mod._COMPILED
