"""Errors raised by the library.

Library code never prints or exits; it raises one of these with a message that
names the offending file, key or value in one line. The CLI turns them into
``error: <message>`` on stderr and a non-zero exit status.
"""
from __future__ import annotations


class NearfieldError(Exception):
    """Base class for every error the library raises on purpose."""


class ConfigError(NearfieldError):
    """A configuration file or option is invalid (unknown key, bad value, ...)."""


class FormatError(NearfieldError):
    """A model, dataset or filter file is unreadable, malformed or inconsistent."""


class NumericalError(NearfieldError):
    """A computation cannot be carried out to the requested accuracy
    (for instance an ill-conditioned Gram matrix)."""


class BackendError(NearfieldError):
    """No usable compute backend (libLLVM, Mitsuba variant, OpenGL context)."""


def where(path=None, key=None) -> str:
    """Format a location prefix such as ``model.exr: grid.h``."""
    parts = [str(p) for p in (path, key) if p not in (None, "")]
    return ": ".join(parts)


class CodecError(NumericalError, ValueError):
    """A value cannot be stored in the requested encoding (sRGBE overflow, NaN/Inf).
    Also a ValueError, as numpy-style callers expect."""
