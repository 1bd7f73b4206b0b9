"""The drift-parking task as environments: a batched torch ``VecEnv`` and a gymnasium single env.

:class:`RCCarVecEnv` simulates N cars with the exact dynamics of :mod:`robots.rccar.sim` and
the task of :mod:`robots.rccar.task`:

* 30 Hz control, 200-step episodes that end by truncation only (no termination);
* a 3-step action delay (the action chosen at step t is applied at step t + 3, the radio link's
  ~100 ms); the last 3 chosen actions are part of the observation, which keeps the delayed system
  Markov;
* observation (13): ``[p_x, p_y, sin theta, cos theta, v_x, v_y, omega, a_{t-1}, a_{t-2}, a_{t-3}]``
  with world-frame velocities; TARC adds t / T through ``tarc_core.wrappers.TimeAdaptiveVecEnv``;
* a new start and new randomised car parameters drawn per env at every reset, from training or
  evaluation starts, with one counter-based random stream per (seed, env, episode)
  (:mod:`robots.common.rng`). This differs from Brax's auto-reset, which returns each env to its
  own first start and car: every episode here sees a new car and start (more variety per run);
* the ``tarc_core.vec_env.VecEnv`` protocol: ``step(action, active)`` leaves inactive envs
  untouched, finished envs auto-reset inside the call (``info["final_obs"]``), and
  ``info["applied_action"]`` / ``info["command_travel"]`` carry the delayed action the motor
  received and the episode's running total of sum_t |u_t - u_{t-1}| of applied actions
  (``info["final_state"]``: the physical state before an auto-reset, valid where done).

:class:`RCCarGymEnv` is the same env with N = 1 behind the gymnasium API.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from robots.common import rng
from robots.rccar import sim, task

__all__ = ["RCCarEnvConfig", "RCCarVecEnv", "RCCarGymEnv", "OBS_DIM", "ACTION_DIM"]

ACTION_DIM = 2
STATE_OBS_DIM = 7


@dataclass
class RCCarEnvConfig:
    """Settings of the simulated task; defaults are the paper's (appendix B)."""

    num_envs: int = 2048
    """Parallel cars (the paper trains on 2048)."""
    max_episode_steps: int = 200
    """Episode length at 30 Hz (about 6.7 s); episodes end by truncation only."""
    action_delay: int = 3
    """Steps between choosing and applying an action (100 ms at 30 Hz)."""
    starts: str = "train"
    """``"train"``: the authors' wide training region; ``"eval"``: nominal pose +- small noise;
    ``"nominal"``: exactly the nominal pose at rest."""
    domain_randomization: bool = True
    """Redraw the car parameters from ``task.DR_RANGES`` at every reset (else the nominal car)."""
    dtype: str = "float32"
    device: str = "cpu"
    compile: bool = False
    """Fuse the whole env step into a few loops over the cars with ``torch.compile`` (an order of
    magnitude faster on CPU for thousands of cars; compiled once per process and batch size)."""
    record: bool = False
    """Keep a per-step trace (state, applied action, reward, active) for plots and metrics."""

    def __post_init__(self):
        if int(self.num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {self.num_envs}")
        if int(self.max_episode_steps) < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {self.max_episode_steps}")
        if int(self.action_delay) < 0:
            raise ValueError(f"action_delay must be >= 0, got {self.action_delay}")
        if self.starts not in task.START_SETS:
            raise ValueError(f"starts must be one of {', '.join(task.START_SETS)}, got {self.starts!r}")
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"dtype must be 'float32' or 'float64', got {self.dtype!r}")


OBS_DIM = STATE_OBS_DIM + ACTION_DIM * RCCarEnvConfig.action_delay


def observe(state: Tensor, history: Tensor) -> Tensor:
    """Policy observation ``[N, 7 + 2 * delay]`` from the state and the pending actions
    ``history`` ``[N, delay, 2]`` (newest first)."""
    th = state[:, 2:3]
    return torch.cat((state[:, :2], torch.sin(th), torch.cos(th), state[:, 3:], history.flatten(1)), dim=-1)


def _advance(state: Tensor, history: Tensor, action: Tensor, params: dict[str, Tensor], active: Tensor,
             last_applied: Tensor, travel: Tensor, t: Tensor, max_steps: int):
    """One env step of every car: apply the oldest pending action, step the simulator, score the next
    state, shift the delay line, count the step and the command travel, flag timeouts. Rows with
    ``active == False`` keep their state, history, counters and travel and get reward 0."""
    action = action.clamp(-1.0, 1.0)
    if history.shape[1] == 0:
        applied = action
        new_history = history
    else:
        applied = history[:, -1]
        new_history = torch.cat((action.unsqueeze(1), history[:, :-1]), dim=1)
    nxt = sim.step(state, applied, params)
    rew = task.reward(nxt, applied)
    a = active.unsqueeze(-1)
    nxt = torch.where(a, nxt, state)
    new_history = torch.where(a.unsqueeze(-1), new_history, history)
    rew = torch.where(active, rew, torch.zeros_like(rew))
    travel = torch.where(a, travel + (applied - last_applied).abs(), travel)
    last_applied = torch.where(a, applied, last_applied)
    t = t + active.long()
    truncated = active & (t >= max_steps)
    return nxt, new_history, applied, rew, observe(nxt, new_history), last_applied, travel, t, truncated


_COMPILED: dict[str, Any] = {}


def compiled_advance():
    """:func:`_advance` (dynamics, reward, delay line, observation, counters) fused by ``torch.compile`` into a
    few loops over the cars, specialised to the batch size (static shapes give the fastest kernels;
    a new N compiles once more; one thread, vectorised: ``sim.COMPILE_OPTIONS``)."""
    if "advance" not in _COMPILED:
        _COMPILED["advance"] = torch.compile(_advance, dynamic=False, options=sim.COMPILE_OPTIONS)
    return _COMPILED["advance"]


def _reset_uniforms(seed: int, idx: Tensor, episodes: Tensor, dtype: torch.dtype) -> Tensor:
    """The uniforms of a reset: ``[M, NUM_START_UNIFORMS + NUM_PARAM_UNIFORMS]`` from the streams of
    (seed, env ``idx``, episode ``episodes``)."""
    count = task.NUM_START_UNIFORMS + task.NUM_PARAM_UNIFORMS
    return rng.uniforms(rng.stream_keys(seed, idx, episodes), count, dtype)


def compiled_reset_uniforms():
    """:func:`_reset_uniforms` (some 50 integer hash operations) as one compiled loop, dynamic in the number
    of resetting envs. The same numbers: integer arithmetic, then an exactly rounded int-to-float conversion.
    Always without autograd, so that resets inside and outside ``torch.no_grad`` share one graph."""
    if "reset_uniforms" not in _COMPILED:
        _COMPILED["reset_uniforms"] = torch.no_grad()(
            torch.compile(_reset_uniforms, dynamic=True, options=sim.COMPILE_OPTIONS))
    return _COMPILED["reset_uniforms"]


class RCCarVecEnv:
    """N RC cars doing the reverse-parking drift (``tarc_core.vec_env.VecEnv``)."""

    action_dim = ACTION_DIM
    privileged_obs_dim = 0
    f_max = 1.0 / sim.DT

    def __init__(self, config: RCCarEnvConfig | None = None, seed: int | None = None, **overrides: Any):
        cfg = config or RCCarEnvConfig()
        if overrides:
            cfg = RCCarEnvConfig(**{**cfg.__dict__, **overrides})
        self.config = cfg
        self.num_envs = int(cfg.num_envs)
        self.max_episode_steps = int(cfg.max_episode_steps)
        self.delay = int(cfg.action_delay)
        self.obs_dim = STATE_OBS_DIM + ACTION_DIM * self.delay
        self.device = torch.device(cfg.device)
        self.dtype = getattr(torch, cfg.dtype)
        self.start_distribution = task.START_SETS[cfg.starts]
        self.seed = 0 if seed is None else int(seed)
        n, dt, dev = self.num_envs, self.dtype, self.device
        self.state = torch.zeros(n, 6, dtype=dt, device=dev)
        self.history = torch.zeros(n, self.delay, ACTION_DIM, dtype=dt, device=dev)
        # one [N, P] table (resets write a row per env in one op); the sim reads its columns by name
        self._param_table = torch.stack(list(sim.as_param_tensors(None, n, dt, dev).values()), dim=-1)
        self.params = dict(zip(sim.PARAM_NAMES, self._param_table.unbind(-1)))
        self.t = torch.zeros(n, dtype=torch.long, device=dev)
        self.episode = torch.zeros(n, dtype=torch.long, device=dev)  # episodes started per env
        self.last_applied = torch.zeros(n, ACTION_DIM, dtype=dt, device=dev)
        self.travel = torch.zeros(n, ACTION_DIM, dtype=dt, device=dev)
        self.trace: list[dict[str, Tensor]] = []
        self._needs_reset = True

    # --- resets ---------------------------------------------------------------------------------
    def _reset_rows(self, idx: Tensor) -> None:
        """Fresh episodes for the envs ``idx``: new start, new car parameters, empty delay line."""
        m = int(idx.numel())
        if m == 0:
            return
        draw = compiled_reset_uniforms() if self.config.compile else _reset_uniforms
        u = draw(self.seed, idx, self.episode[idx], self.dtype)
        self.state[idx] = task.starts_from_uniforms(u[:, : task.NUM_START_UNIFORMS], self.start_distribution)
        ranges = task.DR_RANGES if self.config.domain_randomization else None
        self._param_table[idx] = task.param_table_from_uniforms(u[:, task.NUM_START_UNIFORMS :], ranges)
        self.episode[idx] += 1
        self.history[idx] = 0.0
        self.t[idx] = 0
        self.last_applied[idx] = 0.0
        self.travel[idx] = 0.0

    def reset(self, seed: int | None = None) -> Tensor:
        """Reset every env; a ``seed`` restarts every env's random stream at episode 0 of that seed
        (``None`` continues the streams: the next episode of each env)."""
        if seed is not None:
            self.seed = int(seed)
            self.episode.zero_()
        self._reset_rows(torch.arange(self.num_envs, device=self.device))
        self.trace.clear()
        self._needs_reset = False
        return observe(self.state, self.history)

    def observation(self) -> Tensor:
        return observe(self.state, self.history)

    # --- stepping -------------------------------------------------------------------------------
    def step(self, action: Tensor, active: Tensor | None = None):
        """Advance the active envs by one 30 Hz step; see the module docstring for the semantics."""
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        n = self.num_envs
        if tuple(action.shape) != (n, ACTION_DIM):
            raise ValueError(f"action must have shape ({n}, {ACTION_DIM}), got {tuple(action.shape)}")
        if active is None:
            active = torch.ones(n, dtype=torch.bool, device=self.device)
        else:
            active = active.to(device=self.device, dtype=torch.bool)
            if tuple(active.shape) != (n,):
                raise ValueError(f"active must have shape ({n},), got {tuple(active.shape)}")
        action = action.to(device=self.device, dtype=self.dtype)
        advance = compiled_advance() if self.config.compile else _advance
        (self.state, self.history, applied, reward, obs, self.last_applied, self.travel, self.t,
         truncated) = advance(self.state, self.history, action, self.params, active, self.last_applied,
                              self.travel, self.t, self.max_episode_steps)
        nxt = self.state
        terminated = torch.zeros_like(truncated)
        info: dict[str, Any] = {"applied_action": applied, "command_travel": self.travel.clone()}
        if self.config.record:
            self.trace.append({"state": nxt.clone(), "applied_action": applied.clone(), "reward": reward.clone(),
                               "active": active.clone(), "t": self.t.clone()})
        info["final_obs"], info["final_state"] = obs.clone(), nxt.clone()  # valid where done
        if bool(truncated.any()):
            self._reset_rows(truncated.nonzero().squeeze(-1))
            obs = torch.where(truncated.unsqueeze(-1), observe(self.state, self.history), obs)
        return obs, reward, terminated, truncated, info

    # --- exact resume -----------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {"state": self.state.clone(), "history": self.history.clone(), "t": self.t.clone(),
                "params": {k: v.clone() for k, v in self.params.items()}, "last_applied": self.last_applied.clone(),
                "travel": self.travel.clone(), "seed": self.seed, "episode": self.episode.clone(),
                "needs_reset": self._needs_reset}

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        self.state, self.history, self.t = sd["state"].clone(), sd["history"].clone(), sd["t"].clone()
        self._param_table.copy_(torch.stack([sd["params"][k] for k in sim.PARAM_NAMES], dim=-1))
        self.last_applied, self.travel = sd["last_applied"].clone(), sd["travel"].clone()
        self.seed, self.episode = int(sd["seed"]), sd["episode"].clone()
        self._needs_reset = bool(sd["needs_reset"])


class RCCarGymEnv(gym.Env):
    """One car behind the gymnasium API (the batched env with N = 1; no auto-reset: call
    ``reset`` after ``terminated or truncated``). ``info["state"]`` is the physical state."""

    metadata = {"render_modes": [], "render_fps": 30}

    def __init__(self, starts: str = "train", domain_randomization: bool = True, max_episode_steps: int = 200,
                 action_delay: int = 3):
        cfg = RCCarEnvConfig(num_envs=1, starts=starts, domain_randomization=domain_randomization,
                             max_episode_steps=max_episode_steps, action_delay=action_delay)
        self.vec = RCCarVecEnv(cfg)
        self.max_episode_steps = cfg.max_episode_steps
        # [p, sin, cos, v, omega, pending actions]: sin, cos and the (clipped) actions are in [-1, 1]
        high = np.full(self.vec.obs_dim, np.inf, dtype=np.float32)
        high[2:4] = 1.0
        high[STATE_OBS_DIM:] = 1.0
        self.observation_space = gym.spaces.Box(-high, high, dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (ACTION_DIM,), dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs = self.vec.reset(seed=seed)  # seed=None continues the per-env random streams
        return obs[0].numpy().astype(np.float32), {"state": self.vec.state[0].numpy().copy()}

    def step(self, action):
        a = np.asarray(action, dtype=np.float64)
        if a.size != ACTION_DIM:
            raise ValueError(f"action must hold {ACTION_DIM} numbers [steering, throttle], got shape {a.shape}")
        a = torch.as_tensor(a.reshape(1, ACTION_DIM), dtype=self.vec.dtype)
        obs, r, term, trunc, info = self.vec.step(a)
        done = bool(term[0] or trunc[0])
        if done:
            obs = info["final_obs"]
            self.vec._needs_reset = True
        out = {"applied_action": info["applied_action"][0].numpy().copy(),
               "command_travel": info["command_travel"][0].numpy().copy(),
               "state": (info["final_state"] if done else self.vec.state)[0].numpy().copy()}
        return obs[0].numpy().astype(np.float32), float(r[0]), bool(term[0]), bool(trunc[0]), out
