"""The documented exit status of the ``nearfield`` command line (docs/cli.md): 0 success,
1 failure while running, 2 bad input or usage, 130 interrupted; one ``error:`` line on
stderr each time, and under ``--json`` one failure object on stdout."""
from __future__ import annotations

import errno
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import nearfield.process.evaluate as evaluate_module
from nearfield.app.cli import _wrapped_error, main
from nearfield.errors import (EXIT_FAILURE, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, BackendError, CodecError,
                              ConfigError, FormatError, NearfieldError, NumericalError)
from nearfield.modelfile import save_model

from conftest import random_model

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "cli.md"


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    return save_model(random_model("A", channels=("R", "G", "B"), dtype=np.float32),
                      tmp_path_factory.mktemp("m") / "m.exr")


def _evaluate(model, tmp_path, *extra):
    return CliRunner().invoke(main, ["evaluate", str(model), "-z", "0.5", "--resolution", "4",
                                     "-o", str(tmp_path / "e.exr"), *extra])


def _one_error_line(r) -> str:
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    return lines[0]


def test_the_classes_carry_the_documented_status():
    assert (EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_INTERRUPTED) == (0, 1, 2, 130)
    assert ConfigError.exit_code == FormatError.exit_code == 2
    assert NumericalError.exit_code == BackendError.exit_code == CodecError.exit_code == 1
    assert NearfieldError.exit_code == 1
    table = DOC.read_text(encoding="utf-8")
    for line in ("| 0 | success", "| 1 | failure while running", "| 2 | bad input or usage", "| 130 | interrupted"):
        assert line in table, line


def test_success_is_0(model, tmp_path):
    r = _evaluate(model, tmp_path)
    assert r.exit_code == 0 and r.stderr == "", r.output


def test_bad_option_value_and_usage_errors_are_2(model, tmp_path):
    r = _evaluate(model, tmp_path, "--normal", "1,x,0")          # ConfigError
    assert r.exit_code == 2 and "--normal" in _one_error_line(r)
    r = CliRunner().invoke(main, ["evaluate", str(tmp_path / "absent.exr"), "-z", "1"])   # FormatError
    assert r.exit_code == 2 and "absent.exr" in _one_error_line(r)
    r = CliRunner().invoke(main, ["evaluate", str(model), "--no-such-option"])             # click usage
    assert r.exit_code == 2 and "No such option" in r.stderr
    r = CliRunner().invoke(main, ["render", str(model), "--scene", "s.toml", "--width", "0", "-o", "x.exr"])
    assert r.exit_code == 2 and "--width" in r.stderr


@pytest.mark.parametrize("error", [NumericalError("the plane's Gram matrix is singular"),
                                   BackendError("no usable libLLVM"),
                                   OSError(errno.ENOSPC, "No space left on device", "e.exr")])
def test_failures_while_running_are_1(model, tmp_path, monkeypatch, error):
    def broken(*a, **k):
        raise error
    monkeypatch.setattr(evaluate_module, "evaluate_plane", broken)
    r = _evaluate(model, tmp_path)
    assert r.exit_code == 1, r.output
    line = _one_error_line(r)
    assert line == (f"error: e.exr: No space left on device" if isinstance(error, OSError) else f"error: {error}")
    assert not (tmp_path / "e.exr").exists()


def test_an_output_path_under_a_file_is_2(model, tmp_path):
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    r = CliRunner().invoke(main, ["evaluate", str(model), "-z", "0.5", "--resolution", "4",
                                  "-o", str(blocker / "e.exr")])
    assert r.exit_code == 2 and str(blocker / "e.exr") in _one_error_line(r)


def test_json_failure_object_and_verbose_traceback(model, tmp_path, monkeypatch):
    def broken(*a, **k):
        raise NumericalError("diverged")
    monkeypatch.setattr(evaluate_module, "evaluate_plane", broken)
    r = _evaluate(model, tmp_path, "--json")
    assert r.exit_code == 1
    assert json.loads(r.stdout) == {"command": "evaluate", "ok": False, "exit_code": 1, "error": "diverged"}
    r = _evaluate(model, tmp_path, "-v")
    assert r.exit_code == 1 and r.stderr.startswith("error: diverged\nTraceback") and "broken" in r.stderr


def test_wrapped_library_errors_keep_their_class_status():
    # Mitsuba wraps a plugin's exception in a RuntimeError whose text ends with the original
    text = "Traceback (most recent call last):\n  File ...\nnearfield.errors.{}: m.exr: bad value"
    assert _wrapped_error(RuntimeError(text.format("FormatError")))[0].exit_code == 2
    assert _wrapped_error(RuntimeError(text.format("NumericalError")))[0].exit_code == 1
    assert _wrapped_error(RuntimeError("unrelated")) is None


def test_interrupt_is_130(model, tmp_path, monkeypatch):
    def interrupted(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(evaluate_module, "evaluate_plane", interrupted)
    r = _evaluate(model, tmp_path, "--json")
    assert r.exit_code == 130 and r.stderr.strip() == "error: interrupted"
    assert json.loads(r.stdout)["exit_code"] == 130


def test_exit_status_of_a_real_process():
    # the installed entry point, not the in-process runner: the status the shell sees
    r = subprocess.run([sys.executable, "-m", "nearfield.app.cli", "info", "/nonexistent/x.exr", "--json"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.strip() == "error: /nonexistent/x.exr: no such file or folder"
    assert json.loads(r.stdout)["ok"] is False
