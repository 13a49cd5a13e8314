"""Shared by the bench scripts: write a run's figures as JSON (atomically) and say where; time a call."""
from __future__ import annotations

import time
from pathlib import Path


def write_figures(path, data) -> Path:
    from nearfield import io
    path = Path(path)
    io.write_json(path, data)
    print(f"figures in {path}")
    return path


def best_time(fn, repeat: int = 3):
    """(the shortest of ``repeat`` wall times [s] of ``fn()``, its last result): the least
    disturbed run on a shared machine."""
    best, out = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out
