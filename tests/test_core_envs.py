"""A small batched torch task for tarc_core's tests (robots stay out of tarc_core), and its protocol checks.

PointMassVecEnv: a 1-D point mass pushed by a force u in [-1, 1] toward the origin. Episodes last
``max_episode_steps`` steps (timeout = truncation) and terminate when the mass leaves |p| > bound.
Once the mass rests at the origin, holding u = 0 is optimal, so a time-adaptive policy can save
queries without losing reward: the property the PPO tests check.
"""

from __future__ import annotations

import torch

from tarc_core.vec_env import VecEnv, validate_vec_env


class PointMassVecEnv:
    """Batched 1-D point mass implementing ``tarc_core.vec_env.VecEnv`` exactly (auto-reset, active mask)."""

    def __init__(self, num_envs: int = 16, max_episode_steps: int = 50, dt: float = 0.1, bound: float = 2.0,
                 privileged: bool = False, seed: int = 0, device: str = "cpu", dtype=torch.float32):
        self.num_envs, self.max_episode_steps = num_envs, max_episode_steps
        self.obs_dim, self.action_dim = 2, 1
        self.privileged_obs_dim = 3 if privileged else 0  # [p, v, mass]: the critic may see the mass
        self.device, self.dtype = torch.device(device), dtype
        self.dt, self.bound = dt, bound
        self.gen = torch.Generator(device=self.device).manual_seed(seed)
        self.pos = torch.zeros(num_envs, device=self.device, dtype=dtype)
        self.vel = torch.zeros_like(self.pos)
        self.mass = torch.ones_like(self.pos)
        self.t = torch.zeros(num_envs, dtype=torch.long, device=self.device)

    def _obs(self):
        return torch.stack([self.pos, self.vel], -1)

    def get_privileged_obs(self):
        return torch.stack([self.pos, self.vel, self.mass], -1)

    def _reset_envs(self, mask):
        n = int(mask.sum())
        if n == 0:
            return
        draw = torch.rand(n, 2, generator=self.gen, device=self.device, dtype=self.dtype)
        self.pos[mask] = 2.0 * draw[:, 0] - 1.0
        self.vel[mask] = 0.0
        self.mass[mask] = 0.5 + draw[:, 1]
        self.t[mask] = 0

    def reset(self, seed=None):
        if seed is not None:
            self.gen.manual_seed(seed)
        self._reset_envs(torch.ones(self.num_envs, dtype=torch.bool, device=self.device))
        return self._obs()

    def step(self, action, active=None):
        n = self.num_envs
        active = torch.ones(n, dtype=torch.bool, device=self.device) if active is None else active
        u = action[:, 0].clamp(-1.0, 1.0).to(self.dtype)
        vel = self.vel + self.dt * u / self.mass
        pos = self.pos + self.dt * vel
        self.vel = torch.where(active, vel, self.vel)
        self.pos = torch.where(active, pos, self.pos)
        self.t = self.t + active.long()
        reward = torch.where(active, 1.0 - self.pos.abs().clamp(max=1.0) - 0.05 * u**2, torch.zeros_like(u))
        terminated = active & (self.pos.abs() > self.bound)
        truncated = active & ~terminated & (self.t >= self.max_episode_steps)
        done = terminated | truncated
        applied = torch.where(active, u, torch.zeros_like(u))[:, None]
        info = {"final_obs": self._obs().clone(), "applied_action": applied}
        if self.privileged_obs_dim:
            info["final_privileged_obs"] = self.get_privileged_obs().clone()
        self._reset_envs(done)
        if self.privileged_obs_dim:
            info["privileged_obs"] = self.get_privileged_obs()
        return self._obs(), reward, terminated, truncated, info

    def state_dict(self):
        return {"pos": self.pos.clone(), "vel": self.vel.clone(), "mass": self.mass.clone(), "t": self.t.clone(),
                "gen": self.gen.get_state()}

    def load_state_dict(self, state):
        self.pos, self.vel, self.mass = state["pos"].clone(), state["vel"].clone(), state["mass"].clone()
        self.t = state["t"].clone()
        self.gen.set_state(state["gen"])


def test_point_mass_is_a_vec_env():
    env = PointMassVecEnv(num_envs=4, privileged=True)
    assert isinstance(env, VecEnv)
    validate_vec_env(env)
    obs = env.reset(seed=1)
    assert obs.shape == (4, 2) and env.get_privileged_obs().shape == (4, 3)


def test_inactive_envs_do_not_advance():
    env = PointMassVecEnv(num_envs=4)
    env.reset(seed=0)
    before = env._obs().clone()
    active = torch.tensor([True, False, True, False])
    obs, r, te, tr, info = env.step(torch.ones(4, 1), active)
    assert torch.equal(obs[~active], before[~active])
    assert not torch.equal(obs[active], before[active])
    assert torch.all(r[~active] == 0) and not te[~active].any() and not tr[~active].any()
    assert env.t.tolist() == [1, 0, 1, 0]


def test_auto_reset_returns_final_obs():
    env = PointMassVecEnv(num_envs=3, max_episode_steps=5)
    env.reset(seed=0)
    for i in range(5):
        obs, r, te, tr, info = env.step(torch.zeros(3, 1))
    assert tr.all() and not te.any()
    assert torch.all(env.t == 0)
    assert not torch.equal(info["final_obs"], obs)  # pre-reset vs post-reset
    # termination: push one mass out of bounds
    env.pos[0], env.vel[0] = 1.99, 5.0
    obs, r, te, tr, info = env.step(torch.zeros(3, 1))
    assert te.tolist() == [True, False, False]
    assert info["final_obs"][0, 0] > 2.0 and obs[0, 0].abs() <= 1.0
