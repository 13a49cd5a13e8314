"""Shared by the bench scripts: write a run's figures as JSON (atomically) and say where."""
from __future__ import annotations

from pathlib import Path


def write_figures(path, data) -> Path:
    from nearfield import io
    path = Path(path)
    io.write_json(path, data)
    print(f"figures in {path}")
    return path
