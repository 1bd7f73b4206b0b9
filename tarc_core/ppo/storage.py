"""Rollout storage of one PPO training step: decision sequences, time-major, and their minibatches.

The runner adds one row per decision (every env at once, ``[N, ...]``); after ``unroll_length``
decisions it closes the sequence. The batch is ``[U, S, ...]`` with ``U = unroll_length`` and
``S = N * unrolls`` sequences; a minibatch is a random subset of whole sequences (Brax's
semantics), so the semi-Markov GAE runs along each sequence. Within a sequence, ``next_critic_obs[n]``
is ``critic_obs[n + 1]`` unless decision n ended its episode (then the pre-reset final observation);
the loss relies on it to evaluate the critic once per observation. Finished episodes' statistics are
kept next to the decisions for logging.
"""

from __future__ import annotations

from collections.abc import Iterator

import torch
from torch import Tensor

__all__ = ["RolloutStorage"]

EPISODE_KEYS = ("return", "return_penalized", "length", "queries", "query_ratio")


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

    def minibatches(self, num_minibatches: int, batch_size: int, generator: torch.Generator,
                    device: torch.device) -> Iterator[dict[str, Tensor]]:
        """One shuffled pass: ``num_minibatches`` disjoint sets of ``batch_size`` whole sequences."""
        perm = torch.randperm(self.num_sequences, generator=generator, device=device)
        for m in range(num_minibatches):
            ids = perm[m * batch_size:(m + 1) * batch_size]
            yield {k: v[:, ids] for k, v in self.data.items()}
