"""What the ``nearfield`` verbs print, and where: the human summary, ``--json``, progress.

* **stdout** holds the result: the human summary, or with ``--json`` exactly one JSON object
  (:func:`emit`; ``{"command": …, "ok": true, …figures}``, or on failure
  ``{"command": …, "ok": false, "exit_code": n, "error": "…"}``). With ``--json`` the human
  summary goes to stderr instead, so stdout stays parseable.
* **stderr** holds the logs: progress, warnings, the one-line ``error: …``.
* ``-q/--quiet`` drops the human summary and the progress (warnings, errors and the JSON
  object remain); ``-v/--verbose`` adds the full traceback after an error line and a
  progress line per step where there is one per 10 %.

Progress (:func:`progress_bar`): on a terminal a :mod:`tqdm` bar with rate and ETA; when
stderr is not a terminal (a log file, a pipe, CI), one line per 10 % of the work once it has
run :data:`PROGRESS_DELAY` seconds (every step with ``-v``, at once), formatted by
:meth:`tqdm.tqdm.format_meter`: ``process:  40% 4/10 image [00:12<00:18, 3.00s/image]``.

The settings live in the root click context's ``meta`` (:func:`settings`), set by the group's
and each verb's options, so ``nearfield -q process …`` and ``nearfield process -q …`` agree.
"""
from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import click
import numpy as np

__all__ = ["Settings", "settings", "output_options", "json_option", "summary", "emit", "progress_bar",
           "plain", "PROGRESS_STEP", "PROGRESS_FORMAT"]

#: share of the work between two progress lines when stderr is not a terminal
PROGRESS_STEP = 0.10
#: seconds of work before the first progress line off a terminal: short work (most runs of
#: the small presets, a refusal found early) prints no progress, so its log is the result
PROGRESS_DELAY = 5.0
#: the non-terminal progress line (tqdm.format_meter fields)
PROGRESS_FORMAT = "{desc}: {percentage:3.0f}% {n_fmt}/{total_fmt} {unit} [{elapsed}<{remaining}, {rate_fmt}]"

_KEY = "nearfield.output"


@dataclass
class Settings:
    """json: print one JSON object on stdout; quiet / verbose: see the module docstring;
    command: the verb's name where no click context gives it; emitted: whether the object
    was printed (one per run)."""
    json: bool = False
    quiet: bool = False
    verbose: bool = False
    command: str | None = None
    emitted: bool = False


def settings(ctx: click.Context | None = None) -> Settings:
    """The run's output settings (a default object outside a click command)."""
    ctx = ctx or click.get_current_context(silent=True)
    if ctx is None:
        return Settings()
    root = ctx.find_root()
    if _KEY not in root.meta:
        root.meta[_KEY] = Settings()
    return root.meta[_KEY]


def _set(name):
    def callback(ctx, _param, value):
        if value:
            setattr(settings(ctx), name, True)
        return value
    return callback


def output_options(f):
    """``-q/--quiet`` and ``-v/--verbose`` (on the group and on every verb)."""
    f = click.option("-v", "--verbose", is_flag=True, expose_value=False, is_eager=True, callback=_set("verbose"),
                     help="More on stderr: a progress line per step, the traceback after an error line.")(f)
    return click.option("-q", "--quiet", is_flag=True, expose_value=False, is_eager=True, callback=_set("quiet"),
                        help="No summary and no progress (warnings, errors and --json remain).")(f)


def json_option(f):
    """``--json``: the verb's figures as one JSON object on stdout (keys in docs/cli.md)."""
    return click.option("--json", "as_json", is_flag=True, expose_value=False, is_eager=True,
                        callback=_set("json"),
                        help="Print one JSON object with the figures on stdout (logs stay on stderr; "
                             "keys: docs/cli.md).")(f)


def summary(text: str) -> None:
    """The human summary: stdout, or stderr under --json; nothing under --quiet."""
    s = settings()
    if s.quiet:
        return
    click.echo(text, err=s.json)


def plain(x):
    """``x`` as JSON-ready Python: paths as text, numpy scalars and arrays as numbers and
    lists, non-finite floats as None (JSON has no NaN), tuples as lists."""
    if isinstance(x, dict):
        return {str(k): plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return plain(x.tolist())
    if isinstance(x, Path):
        return str(x)
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        v = float(x)
        return v if math.isfinite(v) else None
    return x


def emit(doc: dict) -> None:
    """Under --json, print ``{"command": verb, "ok": true, **doc}`` as one line on stdout
    (once per run)."""
    s = settings()
    if not s.json or s.emitted:
        return
    s.emitted = True
    ctx = click.get_current_context(silent=True)
    command = " ".join(ctx.command_path.split()[1:]) if ctx is not None else s.command
    click.echo(json.dumps(plain({"command": command or s.command, "ok": True, **doc}), ensure_ascii=False))


def emit_failure(message: str, code: int) -> None:
    """Under --json, the failed run's object on stdout (the error line goes to stderr too)."""
    s = settings()
    if not s.json or s.emitted:
        return
    s.emitted = True
    ctx = click.get_current_context(silent=True)     # the group's: the verb's context has closed
    command = getattr(ctx, "invoked_subcommand", None) or s.command
    click.echo(json.dumps({"command": command, "ok": False, "exit_code": code, "error": message},
                          ensure_ascii=False))


def _stderr_is_terminal() -> bool:
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False


def progress_bar(label: str, unit: str = "pos"):
    """A ``progress(done, total)`` callback: a tqdm bar on a terminal, else one line per
    :data:`PROGRESS_STEP` of the total on stderr after :data:`PROGRESS_DELAY` seconds (each
    call with --verbose); silent with --quiet."""
    from tqdm import tqdm       # loaded by the verbs that report progress, not at start-up
    s = settings()
    state: dict = {}
    if s.quiet:
        return lambda done, total: None
    if _stderr_is_terminal():
        def update(done, total):
            if "bar" not in state:
                state["bar"] = tqdm(total=total, desc=label, unit=unit, leave=False, file=sys.stderr)
            state["bar"].total = total            # a noise target can plan more work as it goes
            state["bar"].n = done
            state["bar"].refresh()
            if done >= total:
                state["bar"].close()
        return update

    state["t0"], state["next"] = time.perf_counter(), PROGRESS_STEP

    def line(done, total):
        if total <= 0:
            return
        share = done / total
        elapsed = time.perf_counter() - state["t0"]
        grew = state.setdefault("total", total) != total      # more work planned: a line now
        state["total"] = total
        if elapsed < PROGRESS_DELAY and not s.verbose:
            return
        if not (s.verbose or grew or share >= state["next"] or done >= total) or state.get("finished"):
            return
        state["next"] = (math.floor(share / PROGRESS_STEP + 1e-9) + 1) * PROGRESS_STEP
        state["finished"] = done >= total
        click.echo(tqdm.format_meter(done, total, elapsed, prefix=label, unit=unit,
                                     bar_format=PROGRESS_FORMAT), err=True)
    return line
