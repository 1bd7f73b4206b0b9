"""Time-adaptive wrappers: holding, eq. 3 rewards, stops at termination, k reported (batched and gymnasium)."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from tarc_core.smdp import decision_rewards, penalize
from tarc_core.wrappers import TimeAdaptiveVecEnv, TimeAdaptiveWrapper, fixed_durations
from tests.test_core_envs import PointMassVecEnv


class LoggingPointMass(PointMassVecEnv):
    """Records every inner step (action, active mask, reward, done) to check the wrapper against."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self.log = []

    def step(self, action, active=None):
        out = super().step(action, active)
        self.log.append((action.clone(), active.clone(), out[1].clone(), (out[2] | out[3]).clone()))
        return out


def test_vec_wrapper_holds_and_sums_eq3_per_env():
    gamma, cost, N, H = 0.9, 0.05, 6, 4
    env = LoggingPointMass(num_envs=N, max_episode_steps=23, seed=3)
    w = TimeAdaptiveVecEnv(env, max_hold=H, gamma=gamma)
    obs = w.reset(seed=3)
    assert obs.shape == (N, 3) and torch.all(obs[:, -1] == 0)
    g = torch.Generator().manual_seed(0)
    rewards, durations, ks, Rs = [], [], [], []
    for _ in range(30):
        u = 2 * torch.rand(N, 1, generator=g) - 1
        d = torch.randint(1, H + 1, (N,), generator=g)
        env.log.clear()
        obs, R, te, tr, info = w.step(u, d)
        acts = torch.stack([a[:, 0] for a, *_ in env.log])
        act_mask = torch.stack([m for _, m, *_ in env.log])
        # u is held unchanged for exactly k steps, then the env waits; k <= d, k < d only at an episode end
        assert torch.equal(act_mask.sum(0), info["steps"])
        assert torch.all(act_mask.long().cumsum(0)[-1] == act_mask.sum(0))
        for i in range(N):
            k = int(info["steps"][i])
            assert torch.all(act_mask[:k, i]) and not act_mask[k:, i].any()
            assert torch.all(acts[:k, i] == u[i, 0])
        short = info["steps"] < d
        assert torch.all((te | tr)[short])
        assert torch.all(info["queries"] == 1)
        rewards.append(torch.stack([r for *_, r, _ in env.log]))
        durations.append(d)
        ks.append(info["steps"])
        Rs.append(R)
        # the wrapper returns the unpenalised sum; the learner's penalize(.., 1, c) gives eq. 3's R
        assert info["reward_unpenalized"].dtype == torch.float64 and R.dtype == torch.float32
        assert torch.equal(R, info["reward_unpenalized"].to(torch.float32))
        R_pen = penalize(info["reward_unpenalized"], 1, cost).to(torch.float32)
        # the per-step reward sequence of every env reproduces R and k through decision_rewards (eq. 3)
        per_env = [torch.stack([lg[2][i] for lg in env.log if lg[1][i]]) for i in range(N)]
        dones = [torch.stack([lg[3][i] for lg in env.log if lg[1][i]]) for i in range(N)]
        for i in range(N):
            R_ref, k_ref = decision_rewards(per_env[i].double(), d[i : i + 1], gamma, cost, dones=dones[i])
            assert int(k_ref[0]) == int(info["steps"][i])
            assert abs(float(R_ref[0]) - float(R_pen[i])) < 1e-5
            ref_unpen = sum(gamma**j * float(per_env[i][j]) for j in range(len(per_env[i])))
            assert abs(float(info["reward_unpenalized"][i]) - ref_unpen) < 1e-5
            assert abs(float(info["reward_sum"][i]) - float(per_env[i].sum())) < 1e-5
    assert (torch.stack(ks) < torch.stack(durations)).any()  # some holds were cut by a timeout


def test_vec_wrapper_stops_hold_at_termination_and_time_feature():
    env = PointMassVecEnv(num_envs=2, max_episode_steps=50)
    w = TimeAdaptiveVecEnv(env, max_hold=5, gamma=0.9)
    w.reset(seed=0)
    env.pos[0], env.vel[0] = 1.9, 0.6  # leaves |p| > 2 at its 2nd step
    w._obs = env._obs().clone()
    obs, R, te, tr, info = w.step(torch.ones(2, 1), torch.tensor([5, 5]))
    assert info["steps"].tolist() == [2, 5]
    assert te.tolist() == [True, False] and not tr.any()
    assert info["final_obs"][0, 0] > 2.0 and info["final_obs"][0, -1] == pytest.approx(2 / 50)
    assert obs[0, -1] == 0.0 and obs[1, -1] == pytest.approx(5 / 50)  # new episode restarts the clock
    assert info["episode_length"][0] == 2 and info["done"].tolist() == [True, False]
    assert w.episode_time.tolist() == [0, 5]


def test_vec_wrapper_fixed_hold_and_privileged():
    env = PointMassVecEnv(num_envs=3, max_episode_steps=10, privileged=True)
    w = TimeAdaptiveVecEnv(env, max_hold=10, gamma=0.9, fixed_hold=3, time_feature=False)
    assert w.num_durations == 1 and w.obs_dim == 2 and w.privileged_obs_dim == 3
    w.reset(seed=0)
    for _ in range(3):
        obs, R, te, tr, info = w.step(torch.zeros(3, 1))
        assert torch.all(info["steps"] == 3)
        assert info["privileged_obs"].shape == (3, 3)
    mass = env.mass.clone()
    obs, R, te, tr, info = w.step(torch.zeros(3, 1))  # 9 + 3 > 10: cut at the timeout
    assert torch.all(info["steps"] == 1) and tr.all()
    assert torch.all(info["episode_queries"] == 4)
    assert torch.equal(info["final_privileged_obs"][:, 2], mass)  # the finished episode's mass
    assert torch.equal(info["privileged_obs"][:, 2], env.mass) and not torch.equal(env.mass, mass)


@pytest.mark.parametrize("cost", [0.0, 0.1, 0.37, torch.tensor(0.0123, dtype=torch.float32)])
def test_vec_wrapper_penalized_by_the_learner_matches_the_old_in_wrapper_cost(cost):
    """penalize(info["reward_unpenalized"], 1, c) in float32 is bit for bit the reward the wrapper
    returned when it subtracted c itself: (ret_disc - float64(c)).to(float32)."""
    env = PointMassVecEnv(num_envs=64, max_episode_steps=17, seed=1)
    w = TimeAdaptiveVecEnv(env, max_hold=5, gamma=0.97)
    w.reset(seed=1)
    g = torch.Generator().manual_seed(1)
    for _ in range(12):
        obs, R, te, tr, info = w.step(2 * torch.rand(64, 1, generator=g) - 1, torch.randint(1, 6, (64,), generator=g))
        ret_disc = info["reward_unpenalized"]
        old = (ret_disc - torch.as_tensor(cost, dtype=torch.float64)).to(torch.float32)
        assert torch.equal(penalize(ret_disc, 1, cost).to(torch.float32), old)


def test_vec_wrapper_state_dict_resumes_exactly():
    def run(w, g, n):
        return [w.step(2 * torch.rand(4, 1, generator=g) - 1, torch.randint(1, 4, (4,), generator=g)) for _ in range(n)]

    a = TimeAdaptiveVecEnv(PointMassVecEnv(num_envs=4, max_episode_steps=9, seed=2), max_hold=3, gamma=0.9)
    a.reset(seed=2)
    g = torch.Generator().manual_seed(2)
    run(a, g, 5)
    state, inner, gen = a.state_dict(), a.env.state_dict(), g.get_state()
    assert "cost" not in state
    b = TimeAdaptiveVecEnv(PointMassVecEnv(num_envs=4, max_episode_steps=9, seed=99), max_hold=3, gamma=0.9)
    b.env.load_state_dict(inner)
    b.load_state_dict(state)
    ga, gb = g, torch.Generator()
    gb.set_state(gen)
    for (oa, ra, *_, ia), (ob, rb, *_, ib) in zip(run(a, ga, 6), run(b, gb, 6)):
        assert torch.equal(oa, ob) and torch.equal(ra, rb)
        assert torch.equal(ia["episode_return"], ib["episode_return"])
        assert torch.equal(ia["episode_time"], ib["episode_time"])


def test_vec_wrapper_rejects_bad_durations():
    w = TimeAdaptiveVecEnv(PointMassVecEnv(num_envs=2), max_hold=4, gamma=0.9)
    w.reset(seed=0)
    with pytest.raises(ValueError, match=r"duration must be in 1\.\.4, got values in 0\.\.5"):
        w.step(torch.zeros(2, 1), torch.tensor([0, 5]))
    with pytest.raises(ValueError, match="max_hold must be an integer >= 1"):
        TimeAdaptiveVecEnv(PointMassVecEnv(), max_hold=0, gamma=0.9)


class CountingEnv(gym.Env):
    """Reward 1, 2, 3, ... per step; terminates after `term_at` steps; records the actions it got."""

    def __init__(self, term_at=7):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.term_at, self.actions, self.n = term_at, [], 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.n = 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.actions.append(np.array(action))
        self.n += 1
        return np.array([self.n], np.float32), float(self.n), self.n >= self.term_at, False, {"inner": self.n}


@pytest.mark.parametrize("fmt", ["tuple", "dict"])
def test_gym_wrapper_holds_sums_and_stops_at_termination(fmt):
    env = CountingEnv(term_at=7)
    w = TimeAdaptiveWrapper(env, max_hold=5, gamma=0.5, max_episode_steps=10, action_format=fmt)
    assert w.observation_space.shape == (2,)
    assert w.action_space.sample() is not None
    obs, _ = w.reset(seed=0)
    u = np.array([0.3, -0.7], np.float32)
    act = (u, 4) if fmt == "tuple" else {"action": u, "duration": 4}
    obs, R, te, tr, info = w.step(act)
    assert info["steps"] == 4 and len(env.actions) == 4 and all(np.array_equal(a, u) for a in env.actions)
    assert R == info["reward_unpenalized"] == pytest.approx(1 + 0.5 * 2 + 0.25 * 3 + 0.125 * 4)
    assert info["reward_sum"] == 10 and info["episode_time"] == 0 and obs[-1] == pytest.approx(0.4)
    # the next hold of 5 stops at termination after 3 steps (steps 5, 6, 7)
    obs, R, te, tr, info = w.step((u, 5))
    assert te and info["steps"] == 3 and info["episode_time"] == 4
    assert info["reward_unpenalized"] == pytest.approx(5 + 0.5 * 6 + 0.25 * 7)
    assert "final_obs" in info and info["inner"] == 7
    with pytest.raises(ValueError, match=r"duration must be an integer in 1\.\.5"):
        w.step((u, 6))


def test_gym_wrapper_on_pendulum_equals_manual_repeat():
    a = TimeAdaptiveWrapper(gym.make("Pendulum-v1"), max_hold=4, gamma=0.9)
    b = gym.make("Pendulum-v1")
    oa, _ = a.reset(seed=5)
    ob, _ = b.reset(seed=5)
    np.testing.assert_allclose(oa[:-1], ob)
    g = np.random.default_rng(0)
    for _ in range(10):
        u = g.uniform(-2, 2, size=(1,)).astype(np.float32)
        d = int(g.integers(1, 5))
        oa, R, *_ , info = a.step((u, d))
        ret = 0.0
        for j in range(d):
            ob, r, *_ = b.step(u)
            ret += 0.9**j * r
        np.testing.assert_allclose(oa[:-1], ob, rtol=1e-6)
        assert R == pytest.approx(ret) and info["steps"] == d
    assert oa[-1] == pytest.approx(a._t / 200)


def test_gym_wrapper_fixed_hold_takes_plain_u():
    env = CountingEnv(term_at=100)
    w = TimeAdaptiveWrapper(env, max_hold=1, gamma=1.0, fixed_hold=3, time_feature=False)
    w.reset(seed=0)
    obs, R, te, tr, info = w.step([0.1, 0.2])  # a plain 2-D u, not (u, duration)
    assert info["steps"] == 3 and R == 1 + 2 + 3
    assert all(np.allclose(a, [0.1, 0.2]) for a in env.actions)


def test_transform_reward_adds_the_query_cost_of_eq3():
    """gymnasium's TransformReward(env, r - c) on the wrapper gives eq. 3's R per decision."""
    gamma, c = 0.8, 0.3
    inner = CountingEnv(term_at=11)
    w = gym.wrappers.TransformReward(TimeAdaptiveWrapper(inner, max_hold=4, gamma=gamma, max_episode_steps=20),
                                     lambda r: r - c)
    w.reset(seed=0)
    durations, Rs, ks = [3, 4, 1, 4, 4], [], []
    for d in durations:
        _, R, te, tr, info = w.step((np.zeros(2, np.float32), d))
        Rs.append(R)
        ks.append(info["steps"])
        if te or tr:
            break
    assert te and ks == [3, 4, 1, 3]  # the last hold is cut by the termination at step 11
    rewards = torch.arange(1, 12, dtype=torch.float64)
    dones = rewards == 11
    R_ref, k_ref = decision_rewards(rewards, torch.tensor(durations[: len(Rs)]), gamma, c, dones=dones)
    assert k_ref.tolist() == ks
    np.testing.assert_allclose(Rs, R_ref.numpy(), rtol=1e-12)


def test_fractional_fixed_hold_alternates_and_averages_exactly():
    """fixed_hold=2.5 (20 Hz on a 50 Hz env): decision j starts at step ceil(2.5 j), holds 3, 2, 3, 2,
    ..., 4 queries per 10 steps; the clock restarts with each episode; the gym form agrees."""
    env = PointMassVecEnv(num_envs=2, max_episode_steps=10)
    w = TimeAdaptiveVecEnv(env, max_hold=1, gamma=0.9, fixed_hold=2.5, time_feature=False)
    assert w.fixed_hold == 2.5 and w.max_hold == 3 and w.num_durations == 1
    w.reset(seed=0)
    steps = [w.step(torch.zeros(2, 1))[4]["steps"].tolist() for _ in range(8)]
    assert steps == [[3, 3], [2, 2], [3, 3], [2, 2]] * 2
    assert fixed_durations(torch.tensor([0, 3, 5, 8, 10]), 2.5).tolist() == [3, 2, 3, 2, 3]
    assert fixed_durations(7, 4) == 1 and fixed_durations(8, 4) == 4
    with pytest.raises(ValueError, match="fixed_hold must be a number >= 1"):
        TimeAdaptiveVecEnv(env, max_hold=1, gamma=0.9, fixed_hold=0.5)
    g = TimeAdaptiveWrapper(gym.make("Pendulum-v1"), max_hold=1, gamma=1.0, fixed_hold=2.5, time_feature=False)
    g.reset(seed=0)
    assert [g.step(np.zeros(1, np.float32))[4]["steps"] for _ in range(4)] == [3, 2, 3, 2]


@pytest.mark.parametrize("privileged", [False, True])
def test_vec_wrapper_compiled_bookkeeping_gives_the_same_numbers(privileged):
    """``compile=True`` runs the held steps' bookkeeping through torch.compile: element-wise ops only, so every
    returned tensor equals the eager wrapper's bit for bit (holds, sums, flags, final observations, extras)."""
    from tarc_core import wrappers

    ws = [TimeAdaptiveVecEnv(PointMassVecEnv(num_envs=6, max_episode_steps=9, privileged=privileged, seed=2),
                             max_hold=4, gamma=0.9, compile=c) for c in (False, True)]
    assert [w.compile for w in ws] == [False, True]
    outs = [[w.reset(seed=2)] for w in ws]
    g = torch.Generator().manual_seed(1)
    for _ in range(12):
        u, d = 2 * torch.rand(6, 1, generator=g) - 1, torch.randint(1, 5, (6,), generator=g)
        for w, out in zip(ws, outs):
            out.append(w.step(u, d))
    assert "hold" in wrappers._COMPILED_HOLD
    flat = [torch.utils._pytree.tree_leaves(o) for o in outs]
    assert len(flat[0]) == len(flat[1])
    for a, b in zip(*flat):
        assert torch.equal(a, b) if isinstance(a, torch.Tensor) else a == b
