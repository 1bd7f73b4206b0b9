"""glibc malloc settings of the CPU learner: freed blocks are reused instead of page-faulted in anew."""

import ctypes
import subprocess
import sys

import pytest

from tarc_core.allocator import MALLOC_SETTINGS, retain_freed_memory

GLIBC = hasattr(ctypes.CDLL(None), "gnu_get_libc_version")

# three 6 MiB blocks allocated and freed again and again, as a minibatch's activations are: the page faults of the
# last 10 of 20 rounds (the first rounds fault the heap in). The baseline is glibc's initial 128 KiB mmap threshold,
# set explicitly: left alone, glibc raises it as large blocks are freed, by an amount that depends on what importing
# torch happened to free, so the default's faults vary from run to run
_FAULTS = """
import ctypes, resource, sys, torch
from tarc_core.allocator import MALLOC_SETTINGS, retain_freed_memory
if sys.argv[1] == "retain":
    assert retain_freed_memory()
else:
    assert ctypes.CDLL(None).mallopt(MALLOC_SETTINGS["M_MMAP_THRESHOLD"][0], 128 << 10) == 1
for i in range(20):
    if i == 10:
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    blocks = [torch.ones(6 << 18) for _ in range(3)]
    del blocks
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _page_faults(mode: str) -> int:
    out = subprocess.run([sys.executable, "-c", _FAULTS, mode], capture_output=True, text=True, check=True)
    return int(out.stdout.split()[-1])


@pytest.mark.skipif(not GLIBC, reason="mallopt settings are glibc's")
def test_retained_memory_is_reused_without_page_faults():
    pages = 10 * 3 * (6 << 20) // 4096          # every block faulted in anew each round
    assert _page_faults("default") > pages // 4  # glibc's initial threshold hands the blocks back to the kernel
    assert _page_faults("retain") < pages // 100  # kept in the heap and reused


@pytest.mark.skipif(not GLIBC, reason="mallopt settings are glibc's")
def test_retain_freed_memory_applies_every_setting_once():
    assert retain_freed_memory() is True and retain_freed_memory() is True
    assert set(MALLOC_SETTINGS) == {"M_MMAP_THRESHOLD", "M_TRIM_THRESHOLD", "M_TOP_PAD"}
    assert MALLOC_SETTINGS["M_MMAP_THRESHOLD"][1] == 32 << 20  # glibc's 64-bit upper limit: a larger one is refused
