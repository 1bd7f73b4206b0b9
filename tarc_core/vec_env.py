"""The batched torch environment protocol every TARC robot implements.

One object simulates ``num_envs`` independent copies of a task with torch tensors (batch first,
``[N, ...]``). Environments reset themselves: data flows one way, env -> wrapper -> agent -> trainer.

Semantics of ``step(action, active)``:

* ``active`` (bool ``[N]``, default all True): envs with ``active[i] == False`` do not advance at all.
  Their state, step counter and random draws are untouched, their reward is 0 and their flags False.
  This lets ``tarc_core.wrappers.TimeAdaptiveVecEnv`` hold a different duration in every env.
* An env whose episode ends in this step (``terminated | truncated``) is reset inside the same call:
  the returned ``obs`` row is the first observation of the next episode and ``info["final_obs"]``
  holds the last observation of the finished one (rows valid where the env is done).
* If ``privileged_obs_dim > 0`` (an asymmetric critic's observation), ``info["privileged_obs"]`` and
  ``info["final_privileged_obs"]`` follow the same rule, and the env has a method
  ``get_privileged_obs() -> [N, privileged_obs_dim]`` (the current one, e.g. right after ``reset``).
* ``truncated`` marks a timeout at ``max_episode_steps`` (the value function bootstraps there),
  ``terminated`` a true end of the task (no bootstrap).
* An env may add more per-env tensors ``[N, ...]`` to ``info`` (e.g. ``"applied_action"``).
* ``state_dict()`` / ``load_state_dict(state)`` capture and restore everything that determines the
  future (physics state, episode counters, random streams), so a resumed training run continues bit
  for bit; the state holds tensors, numbers and nested dicts/lists of them (``torch.save``-able with
  ``weights_only=True``).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch
from torch import Tensor

__all__ = ["VecEnv", "check_action", "validate_vec_env"]


@runtime_checkable
class VecEnv(Protocol):
    """Batched torch env with auto-reset (see the module docstring for the exact semantics)."""

    num_envs: int
    obs_dim: int
    action_dim: int
    max_episode_steps: int
    privileged_obs_dim: int  # 0 when there is no privileged critic observation
    device: torch.device
    dtype: torch.dtype

    def reset(self, seed: int | None = None) -> Tensor:
        """Reset every env; returns obs ``[N, obs_dim]``."""
        ...

    def step(
        self, action: Tensor, active: Tensor | None = None
    ) -> tuple[Tensor, Tensor, Tensor, Tensor, dict]:
        """Advance the active envs one step with ``action`` ``[N, action_dim]`` (in [-1, 1]).

        Returns obs ``[N, obs_dim]``, reward ``[N]``, terminated ``[N]`` bool, truncated ``[N]`` bool
        and info (``"final_obs"`` and optional extras, see the module docstring).
        """
        ...

    def state_dict(self) -> dict:
        """Everything an exact resume needs (see the module docstring)."""
        ...

    def load_state_dict(self, state: dict) -> None:
        """Restore a ``state_dict()``."""
        ...


def validate_vec_env(env) -> None:
    """Raise a one-line TypeError/ValueError if ``env`` does not look like a ``VecEnv``."""
    missing = [a for a in ("num_envs", "obs_dim", "action_dim", "max_episode_steps",
                           "privileged_obs_dim", "device", "dtype", "reset", "step", "state_dict",
                           "load_state_dict") if not hasattr(env, a)]
    if missing:
        raise TypeError(f"{type(env).__name__} is not a VecEnv: missing {', '.join(missing)}")
    for name in ("num_envs", "obs_dim", "action_dim", "max_episode_steps"):
        if int(getattr(env, name)) < 1:
            raise ValueError(f"{type(env).__name__}.{name} must be >= 1, got {getattr(env, name)}")


def check_action(action: Tensor, num_envs: int, action_dim: int) -> None:
    """One-line ValueError for a wrongly shaped action batch."""
    if tuple(action.shape) != (num_envs, action_dim):
        raise ValueError(f"action must have shape ({num_envs}, {action_dim}), got {tuple(action.shape)}")
