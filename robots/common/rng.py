"""Counter-based random streams: one independent, reproducible stream per (seed, env, episode).

The batched env draws everything random at resets (start pose, initial velocity, car parameters).
A shared ``torch.Generator`` would make env i's next episode depend on when the *other* envs
reset (which differs per env under time-adaptive holds); the ``VecEnv`` protocol instead wants a
paused env's randomness untouched. Hashing the counters gives exactly that, vectorised: episode k
of env i always gets the same draws, whatever the other envs do.

The hash is the 32-bit PCG output permutation (Jarzynski and Olano, "Hash Functions for GPU
Rendering", JCGT 2020), evaluated with int64 tensors and masked to 32 bits.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = ["pcg_hash", "stream_keys", "uniforms", "normals_from_uniforms"]

_MASK = 0xFFFFFFFF


def pcg_hash(x: Tensor) -> Tensor:
    """PCG-RXS-M-XS 32-bit hash of integer tensor ``x`` (values taken mod 2^32), as int64 in [0, 2^32)."""
    state = (x.long() * 747796405 + 2891336453) & _MASK
    shift = (state >> 28) + 4
    word = (((state >> shift) ^ state) * 277803737) & _MASK
    return ((word >> 22) ^ word) & _MASK


def stream_keys(seed: int, env_ids: Tensor, episodes: Tensor) -> Tensor:
    """One 32-bit key per (seed, env, episode); ``env_ids`` and ``episodes`` are int tensors [M]."""
    base = pcg_hash(torch.tensor(int(seed) & _MASK, dtype=torch.long, device=env_ids.device))
    return pcg_hash(pcg_hash(base ^ env_ids.long()) ^ episodes.long())


def uniforms(keys: Tensor, count: int, dtype: torch.dtype = torch.float32) -> Tensor:
    """``count`` uniforms in (0, 1) per key: ``[M] -> [M, count]``, draw j = hash(key ^ hash(j))."""
    j = pcg_hash(torch.arange(count, dtype=torch.long, device=keys.device))
    bits = pcg_hash(keys.unsqueeze(-1) ^ j)
    if dtype == torch.float32:  # 24 bits fill a float32 mantissa exactly
        return ((bits >> 8).to(dtype) + 0.5) * (1.0 / 2**24)
    return (bits.to(dtype) + 0.5) * (1.0 / 2**32)


def normals_from_uniforms(u1: Tensor, u2: Tensor) -> Tensor:
    """Standard normals by the Box-Muller transform of two uniform tensors in (0, 1)."""
    return torch.sqrt(-2.0 * torch.log(u1)) * torch.cos((2.0 * math.pi) * u2)
