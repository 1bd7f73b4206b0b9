"""Time-adaptive wrappers: the action becomes (u, duration), u is held for the duration (section 3.2).

Both wrappers implement the same mechanism:

* the agent sends ``(u, d)`` with ``d in {1, ..., max_hold}``; u is applied for d env steps or until
  the episode ends, whichever comes first (k = steps executed);
* the returned reward is the unpenalised hold sum of Proposition 1 (eq. 3), ``sum_{j<k} gamma^j r_j``;
  the query cost c is not the wrapper's: the learner applies it once per decision,
  ``R = tarc_core.smdp.penalize(info["reward_unpenalized"], 1, c)`` with c fixed or the dual-ascent
  lambda (eq. 4). A gymnasium user gets eq. 3's R with
  ``gymnasium.wrappers.TransformReward(env, lambda r: r - c)``: one wrapper step is one decision, so
  one query;
* the observation gains the normalised episode time t / T (``time_feature=True``);
* ``fixed_hold=n`` turns the same mechanism into the fixed-rate baseline (action repeat n, no duration
  choice): the duration argument is then ignored. A non-integer n >= 1 (e.g. 2.5: 20 Hz on a 50 Hz
  env) starts decision j of an episode at step ceil(j n), so the holds alternate between floor(n)
  and ceil(n) steps (2.5: 3, 2, 3, 2, ...) and average exactly n.

``info`` keys (per env tensors ``[N]`` for the batched form, Python scalars for the gymnasium form):
``steps`` (k), ``duration`` (requested d), ``queries`` (1 per decision), ``episode_time`` (t at the
start of the decision, for ``tarc_core.smdp.decision_query_ratio``), ``reward_unpenalized``
(sum_j gamma^j r_j; float64 in the batched form, whose returned reward is the same sum in the env's
dtype), ``reward_sum`` (sum_j r_j), ``final_obs`` (last observation of an episode that ended, time
feature included). The batched form adds ``done`` and, where done, the finished episode's
``episode_return`` (undiscounted task reward), ``episode_length``, ``episode_queries`` and
``episode_query_ratio`` ((1 - gamma) sum_t gamma^t q_t, eq. 1 on the ratio scale).
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from torch import Tensor

from tarc_core.vec_env import check_action, validate_vec_env

__all__ = ["TimeAdaptiveVecEnv", "TimeAdaptiveWrapper", "box_to_duration", "fixed_durations"]

_OWN_KEYS = {"final_obs", "privileged_obs", "final_privileged_obs"}


def _check_hold(max_hold: int, fixed_hold: float | None, gamma: float) -> tuple[int, int | float | None]:
    """(max_hold, fixed_hold) validated; a fixed hold gives max_hold = ceil(fixed_hold) and stays an int
    when it is one."""
    if not 0.0 < gamma <= 1.0:
        raise ValueError(f"gamma must be in (0, 1], got {gamma!r}")
    if fixed_hold is not None:
        hold = _as_fraction(fixed_hold)
        if hold is None or hold < 1:
            raise ValueError(f"fixed_hold must be a number >= 1 (a fraction p/q with q <= 1000), got {fixed_hold!r}")
        return math.ceil(hold), int(hold) if hold.denominator == 1 else float(fixed_hold)
    if int(max_hold) != max_hold or max_hold < 1:
        raise ValueError(f"max_hold must be an integer >= 1, got {max_hold!r}")
    return int(max_hold), None


def _as_fraction(x) -> Fraction | None:
    """``x`` as an exact fraction p/q with q <= 1000 (2.5 -> 5/2), or None if it is none."""
    try:
        f = Fraction(x).limit_denominator(1000)
    except (TypeError, ValueError, OverflowError):
        return None
    return f if float(f) == float(x) else None


def fixed_durations(t, fixed_hold: float):
    """Hold (in steps) of the decision that starts at episode step ``t`` (an int or a long tensor) for a
    fixed hold n: decision j starts at step ceil(j n), so this is ceil((j + 1) n) - t with
    j = floor(t / n) (n itself for an integer n at any decision start)."""
    hold = _as_fraction(fixed_hold)
    p, q = hold.numerator, hold.denominator
    return ((t * q // p + 1) * p + q - 1) // q - t


def _hold_step(carry: dict[str, Tensor], extras: dict[str, Tensor], news: dict[str, Tensor], a: Tensor, r: Tensor,
               te: Tensor, tr: Tensor, o: Tensor, final_o: Tensor | None, priv_o: Tensor | None,
               final_priv_o: Tensor | None, gamma: float) -> tuple[dict[str, Tensor], dict[str, Tensor], Tensor]:
    """The wrapper's bookkeeping after one inner step with active mask ``a`` (reward ``r``, flags, observation
    ``o``, the inner info's final / privileged observations and its per-env ``news``): the hold sums, clocks,
    flags, last and final observations and per-env extras of every env, and the next active mask. Element-wise
    and branch-free (a final observation absent from the inner info is never selected: no env is done then),
    so :class:`TimeAdaptiveVecEnv` may run it compiled with the same results."""
    c = dict(carry)
    r = torch.where(a, r.to(torch.float64), torch.zeros_like(c["ret_disc"]))
    te, tr = te & a, tr & a
    c["ret_disc"] = c["ret_disc"] + c["disc"] * r
    c["ret_sum"] = c["ret_sum"] + r
    c["ep_return"] = c["ep_return"] + r
    c["disc"] = torch.where(a, c["disc"] * gamma, c["disc"])
    step = a.long()
    c["steps"] = c["steps"] + step
    c["t"] = c["t"] + step
    done = te | tr
    c["terminated"] = c["terminated"] | te
    c["truncated"] = c["truncated"] | tr
    c["obs"] = torch.where(a.unsqueeze(-1), o, c["obs"])
    if final_o is not None:
        c["final_obs"] = torch.where(done.unsqueeze(-1), final_o, c["final_obs"])
    c["final_t"] = torch.where(done, c["t"], c["final_t"])
    if "priv" in c:
        c["priv"] = torch.where(a.unsqueeze(-1), priv_o, c["priv"])
        if final_priv_o is not None:
            c["final_priv"] = torch.where(done.unsqueeze(-1), final_priv_o, c["final_priv"])
    out = dict(extras)
    for key, val in news.items():
        mask = a.reshape(a.shape[0], *([1] * (val.dim() - 1)))
        out[key] = torch.where(mask, val, extras[key]) if key in extras else val.clone()
    c["remaining"] = c["remaining"] - step
    return c, out, a & ~done & (c["remaining"] > 0)


_COMPILED_HOLD: dict[str, Any] = {}


class TimeAdaptiveVecEnv:
    """Time-adaptive mechanism on a batched ``VecEnv``: every env holds its own u for its own duration.

    One ``step`` call is one decision per env. Envs whose hold is over (or whose episode ended mid-hold)
    wait with ``active=False`` until every env has finished its hold, so k differs per env. Ended
    episodes are reset by the inner env; the wrapper keeps its own episode clock for t / T.

    Args:
        env: the batched env (``tarc_core.vec_env.VecEnv``).
        max_hold: i, the largest duration the agent may pick (durations are 1..max_hold).
        gamma: discount used inside a hold (eq. 3).
        time_feature: append t / T to the (and the privileged) observation.
        fixed_hold: if set, every decision holds this many steps (fixed-rate baseline; a non-integer
            hold alternates floor and ceil, module docstring).
        compile: run the bookkeeping of every held step (:func:`_hold_step`, some 30 element-wise ops) as one
            ``torch.compile`` kernel: the same numbers (element-wise, no reassociation), one dispatch instead
            of thirty. None (default): follow the inner env's ``config.compile`` where it has one (the RC
            car's compiled simulator), else off.
    """

    def __init__(self, env, max_hold: int, gamma: float, time_feature: bool = True,
                 fixed_hold: float | None = None, compile: bool | None = None):
        validate_vec_env(env)
        if compile is None:
            compile = bool(getattr(getattr(env, "config", None), "compile", False))
        self.compile = bool(compile)
        self.max_hold, self.fixed_hold = _check_hold(max_hold, fixed_hold, gamma)
        self.env = env
        self.gamma = float(gamma)
        self.time_feature = bool(time_feature)
        self.num_envs = int(env.num_envs)
        self.action_dim = int(env.action_dim)
        self.max_episode_steps = int(env.max_episode_steps)
        self.device, self.dtype = env.device, env.dtype
        extra = 1 if self.time_feature else 0
        self.obs_dim = int(env.obs_dim) + extra
        self.privileged_obs_dim = int(env.privileged_obs_dim) + extra if env.privileged_obs_dim else 0
        n, dev = self.num_envs, self.device
        self._t = torch.zeros(n, dtype=torch.long, device=dev)
        self._ep_return = torch.zeros(n, dtype=torch.float64, device=dev)
        self._ep_queries = torch.zeros(n, dtype=torch.long, device=dev)
        self._ep_qdisc = torch.zeros(n, dtype=torch.float64, device=dev)
        self._obs: Tensor | None = None
        self._priv: Tensor | None = None

    @property
    def num_durations(self) -> int:
        """Size of the agent's duration choice: 1 for the fixed-rate baseline, else max_hold."""
        return 1 if self.fixed_hold is not None else self.max_hold

    @property
    def episode_time(self) -> Tensor:
        """Current step inside the episode of every env, ``[N]`` long."""
        return self._t.clone()

    def _augment(self, x: Tensor, t: Tensor) -> Tensor:
        if not self.time_feature:
            return x
        tt = (t.to(x.dtype) / self.max_episode_steps).unsqueeze(-1)
        return torch.cat([x, tt], dim=-1)

    def reset(self, seed: int | None = None) -> Tensor:
        self._obs = self.env.reset(seed=seed)
        self._t.zero_()
        self._ep_return.zero_()
        self._ep_queries.zero_()
        self._ep_qdisc.zero_()
        self._priv = self.env.get_privileged_obs() if self.env.privileged_obs_dim else None
        return self._augment(self._obs, self._t)

    def get_privileged_obs(self) -> Tensor:
        if not self.privileged_obs_dim:
            raise RuntimeError("this env has no privileged observation (privileged_obs_dim == 0)")
        return self._augment(self._priv, self._t)

    def _durations(self, duration: Tensor | None) -> Tensor:
        n = self.num_envs
        if isinstance(self.fixed_hold, int):
            return torch.full((n,), self.fixed_hold, dtype=torch.long, device=self.device)
        if self.fixed_hold is not None:
            return fixed_durations(self._t, self.fixed_hold)
        if duration is None:
            raise ValueError("duration is required unless fixed_hold is set")
        d = torch.as_tensor(duration, device=self.device)
        if d.is_floating_point() or tuple(d.shape) != (n,):
            raise ValueError(f"duration must be an integer tensor of shape ({n},), got {d.dtype} {tuple(d.shape)}")
        d = d.long()
        lo, hi = int(d.min()), int(d.max())
        if lo < 1 or hi > self.max_hold:
            raise ValueError(f"duration must be in 1..{self.max_hold}, got values in {lo}..{hi}")
        return d

    def _hold_fn(self):
        if not self.compile:
            return _hold_step
        if "hold" not in _COMPILED_HOLD:  # static shapes: one compilation per batch size and key set; no autograd
            # (nothing here is differentiated), so that steps inside and outside torch.no_grad share the graphs
            _COMPILED_HOLD["hold"] = torch.no_grad()(
                torch.compile(_hold_step, dynamic=False, options={"cpp.threads": 1}))
        return _COMPILED_HOLD["hold"]

    def step(self, action: Tensor, duration: Tensor | None = None):
        """One decision per env: hold ``action`` ``[N, A]`` for ``duration`` ``[N]`` steps.

        Returns ``(obs, reward, terminated, truncated, info)`` with ``reward`` the unpenalised eq.-3
        sum in the env's dtype; see the module docstring for ``info``.
        """
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        check_action(action, self.num_envs, self.action_dim)
        d = self._durations(duration)
        n, dev, g = self.num_envs, self.device, self.gamma
        t0 = self._t.clone()
        remaining = d.clone()
        active = torch.ones(n, dtype=torch.bool, device=dev)
        disc = torch.ones(n, dtype=torch.float64, device=dev)
        ret_disc = torch.zeros(n, dtype=torch.float64, device=dev)
        ret_sum = torch.zeros(n, dtype=torch.float64, device=dev)
        steps = torch.zeros(n, dtype=torch.long, device=dev)
        terminated = torch.zeros(n, dtype=torch.bool, device=dev)
        truncated = torch.zeros(n, dtype=torch.bool, device=dev)
        obs = self._obs.clone()
        final_obs = torch.zeros_like(obs)
        priv = self._priv.clone() if self._priv is not None else None
        final_priv = torch.zeros_like(priv) if priv is not None else None
        final_t = torch.zeros(n, dtype=torch.long, device=dev)
        extras: dict[str, Tensor] = {}
        # episode bookkeeping: the decision is a query at t0 (eq. 1)
        self._ep_queries += 1
        self._ep_qdisc += g ** t0.double()
        carry = dict(disc=disc, ret_disc=ret_disc, ret_sum=ret_sum, ep_return=self._ep_return, steps=steps,
                     t=self._t, terminated=terminated, truncated=truncated, obs=obs, final_obs=final_obs,
                     final_t=final_t, remaining=remaining)
        if priv is not None:
            carry.update(priv=priv, final_priv=final_priv)
        hold = self._hold_fn()
        while bool(active.any()):
            o, r, te, tr, inner = self.env.step(action, active)
            news = {key: val for key, val in inner.items()
                    if key not in _OWN_KEYS and isinstance(val, Tensor) and val.shape[:1] == (n,)}
            carry, extras, active = hold(carry, extras, news, active, r, te, tr, o, inner.get("final_obs"),
                                         inner.get("privileged_obs"), inner.get("final_privileged_obs"), g)
        disc, ret_disc, ret_sum, steps = carry["disc"], carry["ret_disc"], carry["ret_sum"], carry["steps"]
        terminated, truncated = carry["terminated"], carry["truncated"]
        obs, final_obs, final_t = carry["obs"], carry["final_obs"], carry["final_t"]
        self._ep_return, self._t = carry["ep_return"], carry["t"]
        priv, final_priv = carry.get("priv"), carry.get("final_priv")
        done = terminated | truncated
        info: dict[str, Any] = dict(extras)
        info.update(
            steps=steps,
            duration=d,
            queries=torch.ones(n, dtype=torch.long, device=dev),
            episode_time=t0,
            reward_unpenalized=ret_disc,
            reward_sum=ret_sum.to(self.dtype),
            done=done,
            final_obs=self._augment(final_obs, final_t),
            episode_return=self._ep_return.to(self.dtype),
            episode_length=self._t.clone(),
            episode_queries=self._ep_queries.clone(),
            episode_query_ratio=((1.0 - g) * self._ep_qdisc).to(self.dtype),
        )
        # start the clocks of the episodes that just began
        self._t = torch.where(done, torch.zeros_like(self._t), self._t)
        self._ep_return = torch.where(done, torch.zeros_like(self._ep_return), self._ep_return)
        self._ep_queries = torch.where(done, torch.zeros_like(self._ep_queries), self._ep_queries)
        self._ep_qdisc = torch.where(done, torch.zeros_like(self._ep_qdisc), self._ep_qdisc)
        self._obs, self._priv = obs, priv
        if priv is not None:
            info["privileged_obs"] = self._augment(priv, self._t)
            info["final_privileged_obs"] = self._augment(final_priv, final_t)
        return self._augment(obs, self._t), ret_disc.to(self.dtype), terminated, truncated, info

    # --- state for exact resume -------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Wrapper bookkeeping (not the inner env's physics state)."""
        return {"t": self._t.clone(), "ep_return": self._ep_return.clone(), "ep_queries": self._ep_queries.clone(),
                "ep_qdisc": self._ep_qdisc.clone(), "obs": None if self._obs is None else self._obs.clone(),
                "priv": None if self._priv is None else self._priv.clone()}

    def load_state_dict(self, state: dict) -> None:
        dev = lambda x: None if x is None else x.clone().to(self.device)  # noqa: E731
        self._t, self._ep_return = dev(state["t"]), dev(state["ep_return"])
        self._ep_queries, self._ep_qdisc = dev(state["ep_queries"]), dev(state["ep_qdisc"])
        self._obs, self._priv = dev(state["obs"]), dev(state["priv"])


def box_to_duration(x, max_hold: int):
    """Map the hold coordinate ``x`` of a flat Box action to a duration in ``1..max_hold``.

    ``[-1, 1]`` is cut into ``max_hold`` bins of equal width, ``d = 1 + min(i - 1, floor((x + 1) / 2 * i))``
    with i = max_hold: bin d is ``[-1 + 2 (d - 1) / i, -1 + 2 d / i)`` and ``x = 1`` gives i, so every
    hold is reachable (a floor over ``[1, i]`` would reach i only at the single point x = 1). Values
    outside ``[-1, 1]`` are clipped, as an RL library's unsquashed Gaussian sample may be. Works on
    scalars and arrays; returns int64.
    """
    x = np.asarray(x, dtype=np.float64)
    if np.isnan(x).any():
        raise ValueError(f"the hold coordinate must be a number in [-1, 1], got {x!r}")
    bins = np.floor((np.clip(x, -1.0, 1.0) + 1.0) / 2.0 * max_hold).astype(np.int64)
    return 1 + np.minimum(max_hold - 1, bins)


class TimeAdaptiveWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Time-adaptive mechanism on one gymnasium env (no auto-reset: call ``reset`` after an episode end).

    Action formats (``action_format`` picks ``action_space``; ``step`` takes the tuple and dict forms in
    every format, the flat vector in ``"box"``):

    * ``"tuple"`` (default): ``(u, d)``, space ``Tuple(Box, Discrete(max_hold, start=1))``;
    * ``"dict"``: ``{"action": u, "duration": d}``, space ``Dict(action=Box, duration=Discrete(...))``;
    * ``"box"``: one flat vector ``[u, x]``, space ``Box`` with the inner bounds plus ``x in [-1, 1]``,
      the hold mapped by :func:`box_to_duration`, for RL libraries that only take Box actions.

    With ``fixed_hold`` the action may be just u. The observation (a 1-D Box) gains t / T, with T from
    ``max_episode_steps`` or the env's spec. The reward is the unpenalised eq.-3 sum (module docstring:
    add the query cost with ``TransformReward``). ``info`` holds the inner env's last info plus the keys
    of the module docstring.
    """

    def __init__(self, env, max_hold: int, gamma: float, time_feature: bool = True,
                 fixed_hold: float | None = None, max_episode_steps: int | None = None,
                 action_format: str = "tuple"):
        gym.utils.RecordConstructorArgs.__init__(
            self, max_hold=max_hold, gamma=gamma, time_feature=time_feature, fixed_hold=fixed_hold,
            max_episode_steps=max_episode_steps, action_format=action_format)
        gym.Wrapper.__init__(self, env)
        self.max_hold, self.fixed_hold = _check_hold(max_hold, fixed_hold, gamma)
        if action_format not in ("tuple", "dict", "box"):
            raise ValueError(f"action_format must be 'tuple', 'dict' or 'box', got {action_format!r}")
        inner_act = env.action_space
        if not isinstance(inner_act, spaces.Box):
            raise ValueError(f"the inner env needs a Box action space, got {inner_act}")
        if action_format == "box" and len(inner_act.shape) != 1:
            raise ValueError(f"action_format='box' needs a 1-D Box action space, got shape {inner_act.shape}")
        if not (isinstance(env.observation_space, spaces.Box) and len(env.observation_space.shape) == 1):
            raise ValueError(f"the inner env needs a 1-D Box observation space, got {env.observation_space}")
        T = max_episode_steps or (env.spec.max_episode_steps if env.spec is not None else None)
        if time_feature and not T:
            raise ValueError("time_feature needs max_episode_steps (pass it or register the env with one)")
        self.gamma = float(gamma)
        self.time_feature, self.max_episode_steps = bool(time_feature), T
        self.action_format = action_format
        self._u_shape = inner_act.shape
        hold = spaces.Discrete(self.max_hold, start=1)
        if action_format == "tuple":
            self.action_space = spaces.Tuple((inner_act, hold))
        elif action_format == "dict":
            self.action_space = spaces.Dict({"action": inner_act, "duration": hold})
        else:
            low = np.append(inner_act.low, -1.0).astype(inner_act.dtype)
            high = np.append(inner_act.high, 1.0).astype(inner_act.dtype)
            self.action_space = spaces.Box(low, high, dtype=inner_act.dtype)
        inner = env.observation_space
        if self.time_feature:
            low = np.append(inner.low, 0.0).astype(inner.dtype)
            high = np.append(inner.high, 1.0).astype(inner.dtype)
            self.observation_space = spaces.Box(low, high, dtype=inner.dtype)
        else:
            self.observation_space = inner
        self._t = 0

    def _augment(self, obs, t: int):
        if not self.time_feature:
            return obs
        return np.append(np.asarray(obs), t / self.max_episode_steps).astype(self.observation_space.dtype)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._t = 0
        return self._augment(obs, 0), info

    def _split(self, action) -> tuple[Any, int]:
        n_u = int(np.prod(self._u_shape))
        if isinstance(action, dict):
            u, d = action["action"], action.get("duration")
        elif (isinstance(action, (tuple, list)) and len(action) == 2 and np.ndim(action[1]) == 0
              and np.ndim(action[0]) >= 1):
            u, d = action
        elif self.action_format == "box" and np.shape(action) == (n_u + 1,):
            flat = np.asarray(action)
            u, d = flat[:n_u], int(box_to_duration(flat[n_u], self.max_hold))
        elif self.fixed_hold is not None:
            u, d = action, None
        else:
            forms = {"tuple": "(u, duration)", "dict": "{'action': u, 'duration': duration}",
                     "box": f"a flat vector of {n_u + 1} numbers [u, hold]"}
            raise ValueError(f"action must be {forms[self.action_format]}, got {action!r}")
        if isinstance(self.fixed_hold, int):
            return u, self.fixed_hold
        if self.fixed_hold is not None:
            return u, int(fixed_durations(self._t, self.fixed_hold))
        d_int = int(d)
        if d_int != d or not 1 <= d_int <= self.max_hold:
            raise ValueError(f"duration must be an integer in 1..{self.max_hold}, got {d!r}")
        return u, d_int

    def step(self, action):
        u, d = self._split(action)
        t0, g = self._t, self.gamma
        ret_disc, ret_sum, disc, k = 0.0, 0.0, 1.0, 0
        terminated = truncated = False
        info: dict[str, Any] = {}
        obs = None
        for _ in range(d):
            obs, r, terminated, truncated, info = self.env.step(u)
            ret_disc += disc * float(r)
            ret_sum += float(r)
            disc *= g
            k += 1
            self._t += 1
            if terminated or truncated:
                break
        obs = self._augment(obs, self._t)
        info = dict(info)
        info.update(steps=k, duration=d, queries=1, episode_time=t0, reward_unpenalized=ret_disc,
                    reward_sum=ret_sum)
        if terminated or truncated:
            info["final_obs"] = obs
        return obs, ret_disc, bool(terminated), bool(truncated), info
