"""glibc ``malloc`` settings for torch on a CPU: keep freed memory for reuse.

By default glibc serves large blocks (above a dynamic threshold of at most 32 MB) with ``mmap``
and returns them to the system when freed, and trims the heap top above 128 kB. A network
forward allocates and frees the same multi-MB intermediates every block, so each block's
buffers are fresh pages again: about 6,600 page faults per 2-block forward of the default
model in ``bench/bench_block.py`` (about 1,000 with this setting; ``--glibc-malloc`` compares),
a fifth of the forward's best time on the development machine. Raising the
mmap and trim thresholds makes those blocks come from the heap and stay there; the process keeps
its peak memory instead of giving it back between blocks. Blocks above 32 MB (glibc's largest
mmap threshold) would still be mapped and unmapped each time: whole-scan arrays of a
10-million-point scan (120-240 MB each, several per step of thinning and labelling) then fault
in afresh on every use, which on the development VM costs seconds (``mmap_max=0`` below: thinning
a 10M-point scan 7.5-10 s -> 4.3 s once warm). So mmap is switched off too: every block comes
from the heap, and freed ones are reused. Only the CLI calls this (a library should not change
its host's allocator); elsewhere, or on a non-glibc system, it does nothing.
"""

from __future__ import annotations

import ctypes

M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
M_MMAP_MAX = -4
MMAP_THRESHOLD = 32 * 1024 * 1024  # glibc's maximum on 64-bit systems
TRIM_THRESHOLD = 1024 * 1024 * 1024


def keep_freed_memory() -> bool:
    """Apply the settings; True if glibc accepted them."""
    try:
        mallopt = ctypes.CDLL(None).mallopt  # the C library the interpreter runs on (no ldconfig call)
    except (OSError, AttributeError, TypeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return (bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD))
            and bool(mallopt(M_MMAP_MAX, 0)))
