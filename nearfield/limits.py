"""Sizes the machine can hold: estimate the memory of an array before allocating it.

Every stage that allocates in proportion to a number the user gives (sensor pixels, truth
cells, evaluation resolution, a camera's film, a window) checks the estimate first with
:func:`check_memory`, so an impossible size is a one-line error naming the key and the
size instead of a MemoryError (or the kernel's OOM killer) after minutes of work.

The limit is a fraction of the machine's physical memory (:func:`memory_limit`), not of
what happens to be free: the same command gets the same answer on the same machine, and a
size refused here could not run on it at all.
"""
from __future__ import annotations

import os

from .errors import ConfigError

__all__ = ["MEMORY_FRACTION", "memory_limit", "check_memory", "format_bytes", "IMAGE_BYTES_PER_PIXEL"]

#: fraction of the physical memory one array (and its working copies) may take
MEMORY_FRACTION = 0.75
#: bytes per pixel of an image the library computes: float64 RGB estimate, its second
#: moment or noise, a float32 copy for the file, one temporary (4 × 24 B, rounded up)
IMAGE_BYTES_PER_PIXEL = 128


def memory_limit() -> int:
    """Bytes one computation may allocate: :data:`MEMORY_FRACTION` of physical memory
    (``$NEARFIELD_MEMORY_LIMIT`` bytes instead, where set, e.g. to test the refusal)."""
    env = os.environ.get("NEARFIELD_MEMORY_LIMIT")
    if env:
        try:
            return max(int(float(env)), 1)
        except ValueError:
            raise ConfigError(f"$NEARFIELD_MEMORY_LIMIT = {env!r}: expected a number of bytes") from None
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        total = 16 << 30
    return int(MEMORY_FRACTION * total)


def format_bytes(n: float) -> str:
    for unit, k in (("TiB", 1 << 40), ("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= k:
            return f"{n / k:.3g} {unit}"
    return f"{n:.0f} B"


def check_memory(where: str, nbytes: float, *, error=ConfigError) -> None:
    """``error("<where>: needs ~N of memory, more than the M this machine allows …")`` when
    the estimate ``nbytes`` exceeds :func:`memory_limit`."""
    limit = memory_limit()
    if not nbytes <= limit:
        raise error(f"{where}: needs ~{format_bytes(nbytes)} of memory, more than the "
                    f"{format_bytes(limit)} this machine allows ({MEMORY_FRACTION:.0%} of its physical memory)")
