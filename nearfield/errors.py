"""Errors raised by the library, and the exit status the command line gives each.

Library code never prints or exits; it raises one of these with a message that
names the offending file, key or value in one line. The CLI turns them into
``error: <message>`` on stderr and the class's :attr:`NearfieldError.exit_code`:

* :data:`EXIT_USAGE` (2) — bad input or usage: :class:`ConfigError` (a configuration
  file, option or command-line value) and :class:`FormatError` (an input file that is
  unreadable, malformed or inconsistent); click's usage errors exit 2 as well;
* :data:`EXIT_FAILURE` (1) — a failure while running on valid input:
  :class:`NumericalError` (and :class:`CodecError`), :class:`BackendError`, and the
  operating system's errors (a full or read-only disk);
* :data:`EXIT_INTERRUPTED` (130 = 128 + SIGINT, as shells report it) — Ctrl-C.
"""
from __future__ import annotations

#: exit status of a command that finished
EXIT_OK = 0
#: exit status of a failure while running (valid input that could not be carried through)
EXIT_FAILURE = 1
#: exit status of bad input or usage (the user's files or command line must change)
EXIT_USAGE = 2
#: exit status of a command stopped by Ctrl-C (128 + SIGINT)
EXIT_INTERRUPTED = 130


class NearfieldError(Exception):
    """Base class for every error the library raises on purpose.

    ``exit_code``: the command line's exit status for this class (see the module docstring)."""

    exit_code = EXIT_FAILURE


class ConfigError(NearfieldError):
    """A configuration file or option is invalid (unknown key, bad value, ...)."""

    exit_code = EXIT_USAGE


class FormatError(NearfieldError):
    """A model, dataset or filter file is unreadable, malformed or inconsistent."""

    exit_code = EXIT_USAGE


class NumericalError(NearfieldError):
    """A computation cannot be carried out to the requested accuracy
    (for instance an ill-conditioned Gram matrix)."""

    exit_code = EXIT_FAILURE


class BackendError(NearfieldError):
    """No usable compute backend (libLLVM, Mitsuba variant, OpenGL context)."""

    exit_code = EXIT_FAILURE


def where(path=None, key=None) -> str:
    """Format a location prefix such as ``model.exr: grid.h``."""
    parts = [str(p) for p in (path, key) if p not in (None, "")]
    return ": ".join(parts)


class CodecError(NumericalError, ValueError):
    """A value cannot be stored in the requested encoding (sRGBE overflow, NaN/Inf).
    Also a ValueError, as numpy-style callers expect."""


#: error class name → class, for errors that reach the CLI only as text (Mitsuba wraps a
#: plugin's exception in a RuntimeError holding its traceback)
ERROR_CLASSES = {c.__name__: c for c in (ConfigError, FormatError, NumericalError, BackendError, CodecError)}
