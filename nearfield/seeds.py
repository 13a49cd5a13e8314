"""Seeds derived from a base seed: every random stream of the product starts here, so the
same base seed gives the same files and renders whatever runs them in which order.

* :func:`image_seed` — one image or calibration shot of an acquisition, named by a key
  (position, sign, kind …): SHA-256 of the JSON key, so any JSON-able key works.
* :func:`pass_seed` — pass k of a render split into passes (splitmix64 finaliser).
* :func:`chunk_seed` — chunk k of a Monte Carlo estimate split into chunks of lanes.

All are 31-bit non-negative integers (what Mitsuba's samplers and ``mi.render`` accept).
The three mixes differ, and each is fixed: the committed datasets were made with them.
"""
from __future__ import annotations

import hashlib
import json

__all__ = ["image_seed", "pass_seed", "chunk_seed"]

_MASK64 = 0xFFFFFFFFFFFFFFFF
_MASK31 = 0x7FFFFFFF


def image_seed(seed: int, *key) -> int:
    """Deterministic 31-bit seed for one image / shot named by ``key`` (JSON values)."""
    h = hashlib.sha256(json.dumps([int(seed), *key]).encode()).digest()
    return int.from_bytes(h[:4], "little") & _MASK31


def pass_seed(seed: int, k: int) -> int:
    """31-bit seed of pass ``k`` of a render seeded ``seed`` (splitmix64's finaliser)."""
    x = (int(seed) * 0x9E3779B97F4A7C15 + k * 0xD1B54A32D192ED03 + 0x632BE59BD9B4E019) & _MASK64
    x ^= x >> 29
    x = (x * 0xBF58476D1CE4E5B9) & _MASK64
    x ^= x >> 32
    return int(x & _MASK31)


def chunk_seed(seed: int, chunk: int) -> int:
    """31-bit seed of chunk ``chunk`` of an estimate seeded ``seed`` (splitmix-style mixing
    keeps chunk seeds decorrelated and deterministic)."""
    x = (int(seed) * 0x9E3779B97F4A7C15 + chunk * 0xBF58476D1CE4E5B9 + 1) & _MASK64
    x ^= x >> 31
    return int(x & _MASK31)
