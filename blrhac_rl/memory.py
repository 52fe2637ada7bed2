"""Give freed tensor memory back to the operating system (glibc), so a process's RSS follows what it holds.

glibc serves an allocation above its mmap threshold with its own mapping, returned to the OS when freed; below
it, from a heap that keeps freed memory for reuse. The threshold adapts upwards (to 32 MiB) as large blocks are
freed, so a training step's many 8-32 MiB activations end up in the heap, and the process keeps the high-water
mark of every step's fragments: 3.9 GB of RSS for 1.6 GB of live tensors at the authors' size. Fixing the
threshold stops the adaptation.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools

M_MMAP_THRESHOLD = -3  #: mallopt's parameter number (glibc malloc.h)


@functools.lru_cache(maxsize=None)
def return_freed_memory(threshold: int = 128 * 1024) -> bool:
    """Fix glibc's mmap threshold at ``threshold`` bytes for this process; False where there is no glibc."""
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        return bool(libc.mallopt(M_MMAP_THRESHOLD, int(threshold)))
    except (OSError, AttributeError):
        return False
