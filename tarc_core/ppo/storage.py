"""Rollout storage of one PPO training step: decision sequences, time-major, and their minibatches.

The runner adds one row per decision (every env at once, ``[N, ...]``); after ``unroll_length``
decisions it closes the sequence. The batch is ``[U, S, ...]`` with ``U = unroll_length`` and
``S = N * unrolls`` sequences; a minibatch is a random subset of whole sequences (Brax's
semantics), so the semi-Markov GAE runs along each sequence. Within a sequence, ``next_critic_obs[n]``
is ``critic_obs[n + 1]`` unless decision n ended its episode (then the pre-reset final observation);
the loss relies on it to evaluate the critic once per observation, and on each minibatch's
``final_index`` (:func:`final_index`) for the few pre-reset final observations. Finished episodes'
statistics are kept next to the decisions for logging.
"""

from __future__ import annotations

from collections.abc import Iterator

import torch
from torch import Tensor

__all__ = ["RolloutStorage", "final_index"]

EPISODE_KEYS = ("return", "return_penalized", "length", "queries", "query_ratio")
MIN_CAPACITY = 64


def capacity_for(count: int) -> int:
    """Padded size for ``count`` ended decisions: the next power of two, at least ``MIN_CAPACITY`` (few
    distinct shapes, so a compiled loss is specialised only a few times per run)."""
    return max(MIN_CAPACITY, 1 << max(int(count) - 1, 0).bit_length())


def final_index(done: Tensor, capacity: int | None = None) -> Tensor:
    """Flat positions (in ``done.flatten()``) of the decisions that ended their episode, padded to
    ``capacity`` with ``done.numel()`` (a slot the loss discards): a fixed-size gather of the final
    observations, free of a data-dependent shape."""
    ids = done.flatten().nonzero().squeeze(-1)
    capacity = capacity_for(ids.numel()) if capacity is None else capacity
    if ids.numel() > capacity:
        raise ValueError(f"{ids.numel()} ended decisions exceed the capacity {capacity}")
    return torch.cat((ids, ids.new_full((capacity - ids.numel(),), done.numel())))


class RolloutStorage:
    """Collects decisions (``add``), sequences (``close_sequence``) and finished episodes (``add_episodes``)."""

    def __init__(self) -> None:
        self._sequence: dict[str, list[Tensor]] = {}
        self._chunks: dict[str, list[Tensor]] = {}
        self._episodes: dict[str, list[Tensor]] = {k: [] for k in EPISODE_KEYS}
        self.data: dict[str, Tensor] = {}
        self.episodes: dict[str, Tensor] = {}

    def add(self, **row: Tensor) -> None:
        """One decision of every env: ``name=[N, ...]`` tensors (the same names at every call)."""
        for k, v in row.items():
            self._sequence.setdefault(k, []).append(v)

    def close_sequence(self) -> None:
        """End the current unroll: its decisions become ``[U, N, ...]`` sequences."""
        for k, v in self._sequence.items():
            self._chunks.setdefault(k, []).append(torch.stack(v))
        self._sequence = {}

    def add_episodes(self, **stats: Tensor) -> None:
        """Statistics of the episodes that just finished (1-D tensors, one entry per episode)."""
        for k, v in stats.items():
            self._episodes[k].append(v)

    def finish(self) -> "RolloutStorage":
        """Concatenate the sequences into ``data[name]`` ``[U, S, ...]`` and the episodes into 1-D tensors."""
        self.data = {k: torch.cat(v, dim=1) for k, v in self._chunks.items()}
        self.episodes = {k: (torch.cat(v) if v else torch.zeros(0)) for k, v in self._episodes.items()}
        return self

    @property
    def num_sequences(self) -> int:
        return next(iter(self.data.values())).shape[1]

    def minibatch_indices(self, num_minibatches: int, batch_size: int, generator: torch.Generator,
                          device: torch.device) -> Iterator[tuple[Tensor, Tensor]]:
        """One shuffled pass: the sequence ids of ``num_minibatches`` disjoint sets of ``batch_size`` sequences
        and each set's ``final_index``, padded to one capacity for the whole pass (a compiled update gathers
        the minibatch itself)."""
        perm = torch.randperm(self.num_sequences, generator=generator, device=device)
        done = self.data["terminated"] | self.data["truncated"]
        used = perm[: num_minibatches * batch_size]
        per_mb = done[:, used].reshape(done.shape[0], num_minibatches, batch_size).sum((0, 2))
        capacity = capacity_for(int(per_mb.max()))
        for m in range(num_minibatches):
            ids = perm[m * batch_size:(m + 1) * batch_size]
            yield ids, final_index(done[:, ids], capacity)

    def minibatches(self, num_minibatches: int, batch_size: int, generator: torch.Generator,
                    device: torch.device) -> Iterator[dict[str, Tensor]]:
        """:meth:`minibatch_indices`' minibatches gathered: ``name=[U, batch_size, ...]`` plus ``final_index``."""
        for ids, at in self.minibatch_indices(num_minibatches, batch_size, generator, device):
            mb = {k: v[:, ids] for k, v in self.data.items()}
            mb["final_index"] = at
            yield mb
