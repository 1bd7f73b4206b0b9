"""Keep freed CPU memory in the process for reuse: glibc ``malloc`` settings for training on the CPU.

Every PPO minibatch allocates the same multi-megabyte activations and gradients and frees them again. With
glibc's defaults a block above its mmap threshold (128 KiB, raised only as such blocks are freed) is mapped
fresh from the kernel and unmapped on ``free``, and a heap whose free top exceeds the trim threshold is
shrunk; either way the next minibatch page-faults the same memory in again. At 2048 RC cars that is over a
million page faults per training step, about a third of the CPU update's time. :func:`retain_freed_memory`
raises the mmap threshold to glibc's limit and the trim threshold and top pad, so freed blocks stay in the
heap and are reused. Only where memory comes from changes, never the arithmetic: results are bit for bit
the same.
"""

from __future__ import annotations

import ctypes
import functools

__all__ = ["retain_freed_memory", "MALLOC_SETTINGS"]

_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_THRESHOLD = -1, -2, -3  # mallopt parameter numbers (malloc.h)
MALLOC_SETTINGS = {
    "M_MMAP_THRESHOLD": (_M_MMAP_THRESHOLD, 32 << 20),  # blocks below 32 MiB (glibc's 64-bit limit) come from the heap
    "M_TRIM_THRESHOLD": (_M_TRIM_THRESHOLD, 1 << 30),   # the heap keeps up to 1 GiB of free top
    "M_TOP_PAD": (_M_TOP_PAD, 64 << 20),                # and grows by 64 MiB beyond each request
}
"""What :func:`retain_freed_memory` sets: name -> (mallopt parameter, value in bytes)."""


@functools.cache
def retain_freed_memory() -> bool:
    """Apply :data:`MALLOC_SETTINGS` to this process (once; later calls return the first answer). Returns
    whether the C library took them all: False where it has no ``mallopt`` (not glibc) or refuses one, and
    nothing else changes then."""
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError, TypeError):  # no C library handle, or one without mallopt
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return all([mallopt(param, value) == 1 for param, value in MALLOC_SETTINGS.values()])  # a list: every one is tried
