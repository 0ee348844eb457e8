"""Keep the memory a batch job frees for its next batch of draws (glibc's malloc).

A serial's adaptive Monte Carlo allocates and frees some tens of MB of arrays a batch
of 10^4 draws.  glibc gives a freed block of that size back to the kernel (munmap above
``M_MMAP_THRESHOLD``, a trim of the heap's top above ``M_TRIM_THRESHOLD``) and the next
batch faults the same pages in again, each zeroed by the kernel: on the demo lot
≈ 18,000 minor faults and 0.03–0.07 s of system time a serial, and the arrays' first
passes slowed by as much again (docs/performance.md, 2026-12-25).  Raising both
thresholds keeps those pages in the process: the job's peak resident memory is its
high-water mark as before, only no longer handed back between batches.  Elsewhere than
glibc (no ``mallopt``) nothing is changed.
"""
from __future__ import annotations

import ctypes

#: glibc's mallopt parameters (malloc.h)
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
#: free memory at the heap's top kept before trimming, bytes
TRIM_THRESHOLD = 512 << 20
#: blocks up to this size come from the heap (kept when freed), bytes
MMAP_THRESHOLD = 64 << 20


def keep_freed_memory():
    """Raise glibc's trim and mmap thresholds for this process (idempotent).

    Returns
    -------
    bool
        True when both were set (glibc), False where there is no ``mallopt``.
    """
    try:
        mallopt = ctypes.CDLL(None).mallopt     # the C library the interpreter runs on
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD)
                and mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD))
