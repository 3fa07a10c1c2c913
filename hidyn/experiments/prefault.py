"""Copy-on-write pages broken before a forked real-time loop starts.

After ``os.fork`` every private writable page is shared by the two processes until one of them
writes it; the first write then takes a page fault and a page copy. The two-process loop
(:mod:`hidyn.experiments.parallel`) paid those in its first control ticks, so tick 0 took
several times the serial loop's CPU time and missed the 1 ms deadline. A real-time process
pre-faults its memory before its loop (the usual advice with ``mlockall``; ``mlockall`` itself
would fault in every mapped page, untouched reservations included, and needs a memory-lock
limit unprivileged users lack).

:func:`break_copy_on_write` asks the kernel (``madvise(MADV_POPULATE_WRITE)``, Linux >= 5.14)
to write-fault exactly the pages that are present and not exclusively mapped in this process's
private writable mappings (``/proc/self/pagemap`` bits 63 and 56, readable without privileges):
the shared copy-on-write pages, nothing that was never touched; it returns the bytes copied
and the time taken. Where the kernel or the platform lacks any of it, nothing happens and the
reason is returned.
"""

from __future__ import annotations

import ctypes
import os
import sys
import time

import numpy as np

__all__ = ["break_copy_on_write"]

#: Linux's MADV_POPULATE_WRITE (include/uapi/asm-generic/mman-common.h)
MADV_POPULATE_WRITE = 23
_PRESENT = np.uint64(1 << 63)
_EXCLUSIVE = np.uint64(1 << 56)


def _shared_runs(page: int, exclusive: bool = False) -> list[tuple[int, int]]:
    """(address, length) of the runs of present, not exclusively mapped pages in this
    process's private writable mappings (``exclusive``: the present pages, exclusive or not)."""
    runs: list[tuple[int, int]] = []
    with open("/proc/self/maps") as maps, open("/proc/self/pagemap", "rb") as pagemap:
        for line in maps:
            fields = line.split()
            if len(fields) < 2 or fields[1] != "rw-p":
                continue
            lo, hi = (int(x, 16) for x in fields[0].split("-"))
            pages = (hi - lo) // page
            pagemap.seek(lo // page * 8)
            entries = np.frombuffer(pagemap.read(pages * 8), dtype=np.uint64)
            present = (entries & _PRESENT) != 0
            shared = np.flatnonzero(present if exclusive else present & ((entries & _EXCLUSIVE) == 0))
            if shared.size == 0:
                continue
            breaks = np.flatnonzero(np.diff(shared) != 1)
            starts = np.r_[shared[0], shared[breaks + 1]]
            ends = np.r_[shared[breaks], shared[-1]] + 1
            runs.extend((lo + int(s) * page, int(e - s) * page)
                        for s, e in zip(starts, ends, strict=True))
    return runs


def break_copy_on_write(exclusive: bool = False) -> tuple[int, float, str]:
    """Write-fault this process's shared copy-on-write pages now (call right after a fork).

    Args:
        exclusive: write-fault the exclusively mapped present pages too. Call it so in the
            process whose fork partner has broken its copy-on-write pages already: those pages
            are then this process's alone, still write-protected, and the write fault only
            makes them writable again (no copy: the data and the caches stay as they were).

    Returns:
        ``(bytes copied, seconds taken, reason)``; ``reason`` is empty when it worked, else
        why nothing (or not everything) was done. Never raises.
    """
    start = time.perf_counter()
    if not sys.platform.startswith("linux"):
        return 0, 0.0, f"not on Linux ({sys.platform})"
    try:
        page = os.sysconf("SC_PAGE_SIZE")
        runs = _shared_runs(page, exclusive)
        libc = ctypes.CDLL(None, use_errno=True)
        madvise = libc.madvise
        madvise.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
        madvise.restype = ctypes.c_int
    except (OSError, ValueError, AttributeError) as e:
        return 0, time.perf_counter() - start, f"{type(e).__name__}: {e}"
    done, failed = 0, 0
    for address, length in runs:
        if madvise(address, length, MADV_POPULATE_WRITE) == 0:
            done += length
        else:  # EINVAL on kernels before 5.14, EFAULT on a mapping that went away
            failed += 1
    reason = "" if not failed else (f"madvise(MADV_POPULATE_WRITE) failed on {failed} of "
                                    f"{len(runs)} runs (errno {ctypes.get_errno()})")
    return done, time.perf_counter() - start, reason
