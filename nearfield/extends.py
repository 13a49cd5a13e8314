"""TOML files that extend another: ``extends = "base.toml"`` (relative to the file) puts this
file over that one. One reader for every such file (acquisition configs, scene files), each
kind with its own merge rule and its own per-file preparation."""
from __future__ import annotations

import copy
from pathlib import Path
from typing import Callable

from . import io
from .errors import ConfigError

__all__ = ["read_extending", "deep_merge"]


def deep_merge(base: dict, over: dict) -> dict:
    """``over`` put over ``base``: tables merge key by key, at every depth; anything else
    in ``over`` replaces what ``base`` has (copies: neither input is changed)."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def read_extending(path, what: str = "config", *, merge: Callable[[dict, dict], dict] = deep_merge,
                   prepare: Callable[[dict, Path], None] | None = None, _seen=()) -> dict:
    """The TOML file ``path`` merged over the chain of files it ``extends`` (``merge(base,
    over)``); ``prepare(data, path)`` sees each file's own table first (e.g. to resolve
    the file names in it relative to that file). One-line ConfigError naming the file for
    a missing or invalid file, an ``extends`` that is not a file name, or a cycle."""
    path = Path(path)
    data = io.read_toml(path, what)
    base = data.pop("extends", None)
    if prepare is not None:
        prepare(data, path)
    if base is None:
        return data
    if not isinstance(base, str):
        raise ConfigError(f"{path}: extends: expected a file name, got {base!r}")
    bpath = (path.parent / base).resolve()
    if bpath in _seen:
        raise ConfigError(f"{path}: extends: {base!r} includes itself")
    return merge(read_extending(bpath, what, merge=merge, prepare=prepare,
                                _seen=_seen + (path.resolve(),)), data)
