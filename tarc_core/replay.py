"""Replay buffer of semi-Markov decision transitions for off-policy learners (SAC).

One entry is one *decision* of a time-adaptive policy, not one env step:
``(obs, action, G, k, terminated, next_obs)`` where ``G = sum_{j<k} gamma^j r_j`` is the
unpenalised reward of eq. 3 (Proposition 1) accumulated over the ``k`` env steps the decision was
actually held, and ``next_obs`` is the observation at the next decision point. The learner
subtracts the query cost at update time (``tarc_core.sac.SAC.update``) and discounts the bootstrap
by ``gamma**k`` (``tarc_core.smdp.td_target``).

Observations are dicts of tensors (e.g. a uint8 image and a float proprio vector); each key is
stored in its own preallocated ring array with its own dtype, so 64x64 images stay uint8.
Sampling uses the buffer's own seeded ``torch.Generator``, which is part of ``state_dict`` so a
resumed run samples exactly the batches the uninterrupted run would have sampled.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = ["Transition", "ReplayBuffer"]


@dataclass
class Transition:
    """A batch of decision transitions, batch-first ``[B, ...]`` (no time axis: one row = one decision)."""

    obs: dict[str, Tensor]
    action: Tensor  # [B, A]
    reward: Tensor  # [B] float32, the unpenalised hold return G of eq. 3 (the learner subtracts c)
    steps: Tensor  # [B] int64, k = env steps actually executed
    terminated: Tensor  # [B] bool, True only at a true termination (success), never at a timeout
    next_obs: dict[str, Tensor]

    def to(self, device: torch.device | str) -> Transition:
        return Transition(
            obs={k: v.to(device) for k, v in self.obs.items()},
            action=self.action.to(device),
            reward=self.reward.to(device),
            steps=self.steps.to(device),
            terminated=self.terminated.to(device),
            next_obs={k: v.to(device) for k, v in self.next_obs.items()},
        )

    def split(self, size: int) -> list[Transition]:
        """Consecutive batches of ``size`` rows (views, no copies)."""
        parts = [self.action.split(size), self.reward.split(size), self.steps.split(size), self.terminated.split(size)]
        obs = {k: v.split(size) for k, v in self.obs.items()}
        next_obs = {k: v.split(size) for k, v in self.next_obs.items()}
        return [Transition(obs={k: v[i] for k, v in obs.items()}, action=a, reward=r, steps=s, terminated=t,
                           next_obs={k: v[i] for k, v in next_obs.items()})
                for i, (a, r, s, t) in enumerate(zip(*parts))]


class ReplayBuffer:
    """Fixed-capacity FIFO ring buffer of decision transitions.

    Args:
        capacity: maximum number of decisions kept (DSRL keeps 25k query-level transitions).
        obs_spec: ``{key: (shape, dtype)}`` of one observation (without batch dim).
        action_dim: size of the flat action vector.
        seed: seed of the sampling generator.
    """

    def __init__(
        self,
        capacity: int,
        obs_spec: dict[str, tuple[tuple[int, ...], torch.dtype]],
        action_dim: int,
        seed: int = 0,
    ):
        if capacity < 1:
            raise ValueError(f"replay capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.obs_spec = {k: (tuple(shape), dtype) for k, (shape, dtype) in obs_spec.items()}
        self.action_dim = int(action_dim)
        # torch.empty does not touch the pages, so a large capacity costs memory only as it fills.
        self._obs = {k: torch.empty((self.capacity, *s), dtype=d) for k, (s, d) in self.obs_spec.items()}
        self._next_obs = {k: torch.empty((self.capacity, *s), dtype=d) for k, (s, d) in self.obs_spec.items()}
        self._action = torch.empty((self.capacity, self.action_dim), dtype=torch.float32)
        self._reward = torch.empty(self.capacity, dtype=torch.float32)
        self._steps = torch.empty(self.capacity, dtype=torch.int64)
        self._terminated = torch.empty(self.capacity, dtype=torch.bool)
        self.ptr = 0  # next write position
        self.size = 0  # number of valid entries
        self.total_added = 0
        self.generator = torch.Generator().manual_seed(int(seed))

    def __len__(self) -> int:
        return self.size

    def add(
        self,
        obs: dict[str, Tensor],
        action: Tensor,
        reward: Tensor,
        steps: Tensor,
        terminated: Tensor,
        next_obs: dict[str, Tensor],
    ) -> None:
        """Append a batch of ``B`` decisions (one per env), each tensor batch-first."""
        n = int(action.shape[0])
        if n == 0:
            return
        if n > self.capacity:
            raise ValueError(f"cannot add {n} transitions to a buffer of capacity {self.capacity}")
        for name, src in (("obs", obs), ("next_obs", next_obs)):
            if set(src) != set(self.obs_spec):
                raise KeyError(f"{name} keys {sorted(src)} do not match the buffer's {sorted(self.obs_spec)}")
        idx = (self.ptr + torch.arange(n)) % self.capacity
        for k in self.obs_spec:
            self._obs[k][idx] = obs[k].detach().to("cpu", self._obs[k].dtype)
            self._next_obs[k][idx] = next_obs[k].detach().to("cpu", self._next_obs[k].dtype)
        self._action[idx] = action.detach().to("cpu", torch.float32).reshape(n, self.action_dim)
        self._reward[idx] = reward.detach().to("cpu", torch.float32).reshape(n)
        self._steps[idx] = steps.detach().to("cpu", torch.int64).reshape(n)
        self._terminated[idx] = terminated.detach().to("cpu", torch.bool).reshape(n)
        self.ptr = (self.ptr + n) % self.capacity
        self.size = min(self.size + n, self.capacity)
        self.total_added += n

    def sample(self, batch_size: int) -> Transition:
        """Uniform sample with replacement of ``batch_size`` decisions."""
        return self.sample_batches(1, batch_size)[0]

    def sample_batches(self, count: int, batch_size: int, device: torch.device | str | None = None) -> list[Transition]:
        """``count`` uniform batches of ``batch_size`` (what ``count`` calls of :meth:`sample` return, from the
        same generator stream), drawn and gathered at once and moved to ``device`` in one copy."""
        if self.size == 0:
            raise RuntimeError("cannot sample from an empty replay buffer")
        idx = torch.randint(0, self.size, (int(count) * int(batch_size),), generator=self.generator)
        batch = self._gather(idx)
        return (batch if device is None else batch.to(device)).split(int(batch_size))

    def _gather(self, idx: Tensor) -> Transition:
        return Transition(
            obs={k: v[idx] for k, v in self._obs.items()},
            action=self._action[idx],
            reward=self._reward[idx],
            steps=self._steps[idx],
            terminated=self._terminated[idx],
            next_obs={k: v[idx] for k, v in self._next_obs.items()},
        )

    def last(self, n: int) -> Transition:
        """The ``n`` most recently added decisions, oldest first (for inspection and tests)."""
        n = min(int(n), self.size)
        idx = (self.ptr - n + torch.arange(n)) % self.capacity
        return self._gather(idx)

    # ------------------------------------------------------------------ checkpointing
    def state_dict(self) -> dict[str, Tensor]:
        """Flat tensor dict (safetensors-ready): the filled rows in storage order, the write pointer and
        the sampling generator, so a restored buffer samples exactly what the original would have."""
        n = self.size
        out: dict[str, Tensor] = {}
        for k in self.obs_spec:
            out[f"obs.{k}"] = self._obs[k][:n].clone()
            out[f"next_obs.{k}"] = self._next_obs[k][:n].clone()
        out["action"] = self._action[:n].clone()
        out["reward"] = self._reward[:n].clone()
        out["steps"] = self._steps[:n].clone()
        out["terminated"] = self._terminated[:n].clone()
        out["meta"] = torch.tensor([self.capacity, self.size, self.ptr, self.total_added], dtype=torch.int64)
        out["generator_state"] = self.generator.get_state()
        return out

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        capacity, size, ptr, total = (int(x) for x in state["meta"].tolist())
        if capacity != self.capacity:
            raise ValueError(f"checkpoint replay capacity {capacity} != this buffer's {self.capacity}")
        for k in self.obs_spec:
            self._obs[k][:size] = state[f"obs.{k}"]
            self._next_obs[k][:size] = state[f"next_obs.{k}"]
        self._action[:size] = state["action"]
        self._reward[:size] = state["reward"]
        self._steps[:size] = state["steps"]
        self._terminated[:size] = state["terminated"]
        self.size = size
        self.ptr = ptr
        self.total_added = total
        self.generator.set_state(state["generator_state"])
