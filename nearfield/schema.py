"""Strict readers for JSON/TOML documents: unknown or missing keys, wrong types and
non-finite numbers become one-line :class:`FormatError` / :class:`ConfigError`
messages that name the file and the key path."""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from .errors import ConfigError, FormatError

__all__ = ["Reader"]


class Reader:
    """A view of one mapping inside a document, remembering where it is.

    ``Reader(doc, "model.exr", "geometry")["grid"]`` → a Reader for ``geometry.grid``.
    """

    def __init__(self, data: Any, source: str, path: str = "", error=FormatError):
        self.source, self.path, self.error = source, path, error
        if not isinstance(data, dict):
            raise error(f"{self._where()}: expected a table/object, got {type(data).__name__}")
        self.data = data
        self._seen: set[str] = set()

    def _where(self, key: str | None = None) -> str:
        p = ".".join(x for x in (self.path, key) if x)
        return f"{self.source}: {p}" if p else str(self.source)

    def fail(self, key: str | None, message: str):
        raise self.error(f"{self._where(key)}: {message}")

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default=..., *, required: bool = True):
        self._seen.add(key)
        if key not in self.data:
            if default is not ...:
                return default
            self.fail(key, "missing required key")
        return self.data[key]

    def sub(self, key: str, default=...) -> "Reader | None":
        v = self.raw(key, default)
        if v is None:
            return None
        return Reader(v, self.source, ".".join(x for x in (self.path, key) if x), self.error)

    def number(self, key: str, default=..., *, positive=False, minimum=None, maximum=None) -> float:
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self.fail(key, f"expected a number, got {v!r}")
        v = float(v)
        if not math.isfinite(v):
            self.fail(key, f"expected a finite number, got {v!r}")
        if positive and v <= 0:
            self.fail(key, f"must be > 0, got {v!r}")
        if minimum is not None and v < minimum:
            self.fail(key, f"must be ≥ {minimum}, got {v!r}")
        if maximum is not None and v > maximum:
            self.fail(key, f"must be ≤ {maximum}, got {v!r}")
        return v

    def integer(self, key: str, default=..., *, minimum=None) -> int:
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(key, f"expected an integer, got {v!r}")
        if minimum is not None and v < minimum:
            self.fail(key, f"must be ≥ {minimum}, got {v!r}")
        return int(v)

    def string(self, key: str, default=..., *, choices=None) -> str:
        v = self.raw(key, default)
        if not isinstance(v, str):
            self.fail(key, f"expected a string, got {v!r}")
        if choices is not None and v not in choices:
            self.fail(key, f"must be one of {', '.join(map(str, choices))}; got {v!r}")
        return v

    def boolean(self, key: str, default=...) -> bool:
        v = self.raw(key, default)
        if not isinstance(v, bool):
            self.fail(key, f"expected true/false, got {v!r}")
        return v

    def array(self, key: str, shape: tuple | None = None, default=...) -> np.ndarray:
        """Numeric array; ``shape`` entries of None match any size."""
        v = self.raw(key, default)
        try:
            a = np.asarray(v, dtype=np.float64)
        except (TypeError, ValueError):
            self.fail(key, "expected a numeric array")
        if shape is not None and (a.ndim != len(shape) or any(
                s is not None and s != n for s, n in zip(shape, a.shape))):
            want = "×".join("N" if s is None else str(s) for s in shape)
            self.fail(key, f"expected shape {want}, got {'×'.join(map(str, a.shape)) or 'scalar'}")
        if not np.all(np.isfinite(a)):
            self.fail(key, "holds non-finite values (NaN/Inf)")
        return a

    def list(self, key: str, default=...) -> list:
        v = self.raw(key, default)
        if not isinstance(v, list):
            self.fail(key, f"expected a list, got {type(v).__name__}")
        return v

    def done(self) -> None:
        """Reject keys nobody asked for."""
        unknown = sorted(set(self.data) - self._seen)
        if unknown:
            self.fail(unknown[0], "unknown key" + (f" (and {len(unknown) - 1} more)" if len(unknown) > 1 else ""))


def config_reader(data, source) -> Reader:
    return Reader(data, source, error=ConfigError)
