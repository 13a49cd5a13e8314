"""An atomic JSON record of finished work, so an interrupted run resumes where it stopped.

:class:`Journal` keeps one JSON document (``data``) in a file and rewrites it atomically
(:func:`nearfield.io.write_json`) on every :meth:`~Journal.save`; a damaged or foreign file
is the caller's to judge from :meth:`~Journal.load`. :func:`file_record` and
:func:`file_intact` tie a finished file to its record by size and SHA-256 content hash, so a
file whose bytes changed since (zeroed, bit-flipped, truncated) counts as unfinished.
"""
from __future__ import annotations

from pathlib import Path

from . import io

__all__ = ["Journal", "file_record", "file_intact"]


class Journal:
    """The JSON document ``data`` kept at ``path`` (see the module docstring)."""

    def __init__(self, path, data: dict):
        self.path = Path(path)
        self.data = data

    def exists(self) -> bool:
        return self.path.exists()

    def load(self) -> dict:
        """The document on disk (FormatError if it is not valid JSON)."""
        return io.read_json(self.path)

    def save(self) -> None:
        """Rewrite the file atomically with :attr:`data`."""
        io.write_json(self.path, self.data)


def file_record(path, info: dict | None = None) -> dict:
    """{"size", "sha256", **info} of the file at ``path``."""
    path = Path(path)
    return {"size": path.stat().st_size, "sha256": io.sha256_file(path), **(info or {})}


def file_intact(path, record: dict | None) -> bool:
    """Whether the file at ``path`` is the one ``record`` (from :func:`file_record`) describes."""
    path = Path(path)
    if record is None or not (path.is_file() and path.stat().st_size == record.get("size")):
        return False
    return record.get("sha256") == io.sha256_file(path)
