"""The ``nearfield`` command line: parse, call the library, turn its errors into one line.

Every library error (:class:`nearfield.errors.NearfieldError`) becomes ``error: <message>``
on stderr and its class's exit status (:mod:`nearfield.errors`): 2 for bad input or usage
(ConfigError, FormatError, click's usage errors), 1 for a failure while running
(NumericalError, BackendError, an operating-system error such as a read-only or full disk:
``error: <path>: <reason>``, a missing optional stack; an output path that cannot be a file
there, :data:`PATH_ERRNOS`, is bad input). The message is always one line.
Nothing is half-written because the library writes through temporary names. Ctrl-C (at any
point after start-up, also while Mitsuba or Dr.Jit load and wrap it in their own
exceptions) is ``error: interrupted`` and exit status 130. Warnings raised during a command
are shown when it ends; when it fails, numpy's arithmetic RuntimeWarnings are dropped (the
error line says what went wrong). An optional stack that is not installed (Mitsuba, Dr.Jit:
the ``sim`` extra; moderngl, glfw, imgui, trimesh: ``view``) is one line naming the verb and
the extra. Anything else is a bug and keeps its traceback.

``--json`` (process, evaluate, render, info, export, study, simulate-acquire), ``-q`` and
``-v``: :mod:`nearfield.app.output`; every verb, its JSON keys, the exit codes and examples:
``docs/cli.md``. The stages load inside the verbs that use them, so ``nearfield --help`` and
the light verbs start without Mitsuba's, OpenCV's or the GPU renderer's modules.
"""
from __future__ import annotations

import errno
import os
import re
import shlex
import signal
import sys
import threading
import time
import traceback
import warnings
from pathlib import Path

import click
import numpy as np

from nearfield.backend import tune_allocator
from nearfield.cluster import check_cluster_options, open_client
from nearfield.errors import (ERROR_CLASSES, EXIT_FAILURE, EXIT_INTERRUPTED, EXIT_USAGE, BackendError,
                              ConfigError, FormatError, NearfieldError)
from nearfield.model import MODEL_KINDS
from nearfield.modelfile import STORAGES

from . import output
from .cli_export import export_command
from .cli_targets import targets as targets_command
from .output import emit, json_option, output_options, progress_bar, summary
from .output import settings as output_settings

CONTEXT = {"help_option_names": ["-h", "--help"], "max_content_width": 100}
#: operating-system errors that say the path given cannot be used as it is (under a file, a
#: folder where a file is wanted, a missing folder, a name too long): bad input, exit 2; every
#: other OSError (a full or read-only disk, an I/O error, no permission) is a failure while
#: running, exit 1
PATH_ERRNOS = frozenset({errno.ENOTDIR, errno.EISDIR, errno.EEXIST, errno.ENOENT, errno.ENAMETOOLONG})


def examples(*lines: str) -> str:
    """A verb's ``--help`` epilog: the example command lines, kept as written (click's
    ``\\b`` marks a paragraph it must not re-wrap)."""
    return "Examples:\n\n\b\n" + "\n".join(f"  {line}" for line in lines)


def _one_line(text: str) -> str:
    return " ".join(part.strip() for part in str(text).splitlines() if part.strip())


def _interrupt_in_chain(e: BaseException) -> bool:
    """Whether ``e`` is, or was caused by, a KeyboardInterrupt (native libraries re-raise
    it as SystemError, ImportError or RuntimeError with it as cause or in their text)."""
    seen = set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, KeyboardInterrupt) or "KeyboardInterrupt" in str(e):
            return True
        e = e.__cause__ or e.__context__
    return False


#: a library error inside the text of Mitsuba's plugin-construction RuntimeError
_WRAPPED = re.compile(r"^(?:[\w.]+\.)?(" + "|".join(ERROR_CLASSES) + r"): (.+)$")


def _wrapped_library_error(e: BaseException) -> str | None:
    """The one-line message of a NearfieldError that Mitsuba wrapped in a RuntimeError
    holding the plugin's whole traceback (the text's last ``XxxError: message`` line)."""
    found = _wrapped_error(e)
    return found[1] if found else None


def _wrapped_error(e: BaseException) -> tuple[type, str] | None:
    """(class, message) of the NearfieldError whose text ends a wrapping RuntimeError."""
    if not isinstance(e, RuntimeError):
        return None
    for line in reversed(str(e).splitlines()):
        m = _WRAPPED.match(line.strip())
        if m:
            return ERROR_CLASSES[m.group(1)], m.group(2)
    return None


def _interrupted():
    """``error: interrupted``, exit 130. The stack has unwound (temporary files are gone);
    in a real process the interpreter is left at once: a Ctrl-C that landed inside Dr.Jit's
    or Mitsuba's initialisation can make their finalisation abort the process (SIGABRT,
    "PyThreadState_Get: … GIL is released") instead of exiting with 130."""
    click.echo("error: interrupted", err=True)
    output.emit_failure("interrupted", EXIT_INTERRUPTED)
    if sys.stderr is sys.__stderr__:
        for f in (sys.stdout, sys.stderr):
            try:
                f.flush()
            except (OSError, ValueError):
                pass
        os._exit(EXIT_INTERRUPTED)
    sys.exit(EXIT_INTERRUPTED)


def _python_sigint() -> None:
    """Ctrl-C raises KeyboardInterrupt again (the package's start-up handler exits at once;
    from here on the commands clean up their temporary files and say ``interrupted``)."""
    if threading.current_thread() is threading.main_thread():
        if getattr(signal.getsignal(signal.SIGINT), "__name__", "") == "_interrupted_at_start_up":
            signal.signal(signal.SIGINT, signal.default_int_handler)


#: the extra that installs each optional stack (pyproject's [project.optional-dependencies])
EXTRA_OF = {"mitsuba": "sim", "drjit": "sim", "moderngl": "view", "glfw": "view", "imgui_bundle": "view",
            "trimesh": "view"}


def _missing_extra(e: BaseException, verb: str | None) -> str | None:
    """The one line for an optional stack that is not installed (``e`` or its cause a
    ModuleNotFoundError of one of :data:`EXTRA_OF`), naming the verb and the extra."""
    seen = set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, ModuleNotFoundError) and (e.name or "").split(".")[0] in EXTRA_OF:
            top = e.name.split(".")[0]
            extra = EXTRA_OF[top]
            return (f"nearfield {verb or 'this command'} needs the '{extra}' extra (pip install 'nearfield[{extra}]'): "
                    f"No module named {top!r}")
        e = e.__cause__ or e.__context__
    return None


def _fail(e: BaseException, message: str, code: int):
    """``error: <message>`` (one line) on stderr, the JSON failure object under --json, the
    traceback under --verbose, and exit ``code``."""
    line = _one_line(message)
    click.echo(f"error: {line}", err=True)
    if output.settings().verbose:
        click.echo("".join(traceback.format_exception(type(e), e, e.__traceback__)).rstrip(), err=True)
    output.emit_failure(line, code)
    sys.exit(code)


class _Group(click.Group):
    def main(self, *args, **kwargs):
        _python_sigint()
        tune_allocator()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("default")
            failed = True
            try:
                out = super().main(*args, **kwargs)
                failed = False
                return out
            except SystemExit as e:
                failed = e.code not in (0, None)
                raise
            except KeyboardInterrupt:
                _interrupted()
            finally:
                for w in caught:
                    if failed and issubclass(w.category, RuntimeWarning):
                        continue
                    click.echo(warnings.formatwarning(w.message, w.category, w.filename, w.lineno).rstrip(),
                               err=True)

    def make_context(self, *args, **kwargs):
        try:
            return super().make_context(*args, **kwargs)
        except KeyboardInterrupt:
            _interrupted()

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except KeyboardInterrupt:
            _interrupted()
        except click.ClickException as e:       # usage errors: click prints them, exit 2
            output.emit_failure(_one_line(e.format_message()), e.exit_code)
            raise
        except NearfieldError as e:
            if _interrupt_in_chain(e):
                _interrupted()
            missing = _missing_extra(e, ctx.invoked_subcommand)
            _fail(e, missing or str(e), EXIT_FAILURE if missing else e.exit_code)
        except MemoryError:
            raise
        except OSError as e:
            if _interrupt_in_chain(e):
                _interrupted()
            where = f"{e.filename}: " if e.filename else ""
            _fail(e, f"{where}{e.strerror or e}", EXIT_USAGE if e.errno in PATH_ERRNOS else EXIT_FAILURE)
        except Exception as e:
            if _interrupt_in_chain(e):
                _interrupted()
            missing = _missing_extra(e, ctx.invoked_subcommand)
            if missing is not None:
                _fail(e, missing, EXIT_FAILURE)
            wrapped = _wrapped_error(e)
            if wrapped is None:
                raise
            _fail(e, wrapped[1], wrapped[0].exit_code)


def cluster_options(what: str):
    """``--workers N`` / ``--scheduler ADDRESS``: compute ``what`` on a Dask cluster
    (:mod:`nearfield.cluster`, docs/distributed.md); neither: in this process, as always."""
    def deco(f):
        f = click.option("--scheduler", default=None, metavar="ADDRESS",
                         help=f"Compute {what} on the running Dask cluster whose scheduler is at ADDRESS "
                              "(tcp://HOST:PORT, or a scheduler file .json); docs/distributed.md.")(f)
        return click.option("--workers", type=int, default=None, metavar="N",
                            help=f"Compute {what} on a local cluster of N worker processes "
                                 "(same results as without it).")(f)
    return deco


@click.group(cls=_Group, context_settings=CONTEXT,
             epilog="Exit status: 0 success, 1 failure while running, 2 bad input or usage, 130 interrupted "
                    "(docs/cli.md). Each verb's --help ends with examples.")
@click.version_option(package_name="nearfield")
@output_options
def main():
    """Acquire, process and render near-field light-source models."""


# -- filters -------------------------------------------------------------------------

@main.command(context_settings=CONTEXT, epilog=examples(
    "nearfield filters --basis bell --spacing 10mm --grid 9x7 --dpi 1200 -o slides/",
    "nearfield filters --dual finite_grid --grid 5x5 --dpi 600 -o slides_fg/"))
@output_options
@click.option("--basis", default="bell", show_default=True, help="Basis on S (box, tent, bell, cubic).")
@click.option("--dual", "dual_kind", default="shift_invariant", show_default=True,
              type=click.Choice(["shift_invariant", "finite_grid"]), help="Dual kind.")
@click.option("--spacing", default="10mm", show_default=True, help="Grid spacing h, with unit (mm, cm, m, in).")
@click.option("--grid", "grid", default="9x7", show_default=True, help="Positions N_UxN_V.")
@click.option("--dpi", default=1200.0, show_default=True, type=float, help="Print resolution.")
@click.option("--tolerance", default=1e-4, show_default=True, type=float,
              help="Biorthogonality tolerance of the shift-invariant truncation.")
@click.option("--regularization", default=0.0, show_default=True, type=float,
              help="Tikhonov λ for ill-conditioned bases (0 refuses them).")
@click.option("--print-levels", default=0, type=int, help="Printer grey levels (0: continuous).")
@click.option("--print-range", default=None, help="Printer transmittance range T_MIN:T_MAX, e.g. 0.001:0.95.")
@click.option("--density-curve", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="The printer's measured step wedge, lines 'code, density' (code 0…1 sent, optical "
                   "density read): the PNGs then hold the codes to send so that the print has the "
                   "wanted transmittance (sets the range; not with --print-range).")
@click.option("--paper", default="A4", show_default=True,
              type=click.Choice(["A4", "A3", "Letter", "none"], case_sensitive=False),
              help="Pages the slides are tiled on at true size (none: one sheet as large as the set).")
@click.option("--pdf/--no-pdf", default=True, show_default=True,
              help="Also write every page as PDF (8-bit bitmaps at their own pixels).")
@click.option("-o", "--output", required=True, type=click.Path(file_okay=False), help="Output folder.")
def filters(basis, dual_kind, spacing, grid, dpi, tolerance, regularization, print_levels,
            print_range, density_curve, paper, pdf, output):
    """Write printable split-filter slides (16-bit linear PNG at the print dpi), true-size
    pages (SVG and PDF) and filters.json."""
    from nearfield.basis import get_basis
    from nearfield.filters import PrintModel
    from nearfield.filterset import FilterSetSpec, parse_grid, parse_length, read_density_curve, write_filter_set
    get_basis(basis)
    pm = None
    if density_curve is not None:
        if print_range:
            raise ConfigError("--print-range and --density-curve both set the printer's transmittance "
                              "range: give one (the curve's ends are its range)")
        points = read_density_curve(density_curve)
        try:
            pm = PrintModel.from_density_curve([c for c, _ in points], [d for _, d in points], print_levels)
        except ConfigError as e:
            raise ConfigError(f"{density_curve}: {e}") from None
    elif print_levels or print_range:
        lo, hi = 0.0, 1.0
        if print_range:
            try:
                lo, hi = (float(x) for x in print_range.split(":"))
            except ValueError:
                raise ConfigError(f"--print-range {print_range!r}: expected T_MIN:T_MAX") from None
        pm = PrintModel(lo, hi, print_levels)
    spec = FilterSetSpec(basis, dual_kind, parse_length(spacing), parse_grid(grid), dpi, tolerance,
                         regularization, pm, paper, pdf)
    doc = write_filter_set(spec, output, progress=progress_bar("filters"))
    summary(filter_summary(doc, Path(output)))


def filter_summary(doc: dict, where: Path) -> str:
    sp, sn = doc["scale_positive"], doc["scale_negative"]
    if isinstance(sp, list):
        sp = f"{np.min(sp):.6g}…{np.max(sp):.6g}"
        sn = f"{np.min(sn):.6g}…{np.max(sn):.6g}"
    else:
        sp, sn = f"{sp:.6g}", f"{sn:.6g}"
    worst = max(p["printed"]["biorthogonality_error"] for p in doc["positions"])
    size = doc["positions"][0]["printed"]["size_m"]
    lines = [
        f"filter set        {where}",
        f"basis / dual      {doc['basis']} / {doc['dual_kind']}",
        f"grid, spacing     {doc['grid'][0]}×{doc['grid'][1]}, h = {doc['spacing_m'] * 1e3:g} mm",
        f"support           ±{doc['support']:g} h  (= ±{doc['support'] * doc['spacing_m'] * 1e3:g} mm)",
        f"biorthogonality   {doc['biorthogonality_error']:.3g} (1D), {doc['biorthogonality_error_2d']:.3g} (2D), "
        f"{worst:.3g} (printed at {doc['dpi']:g} dpi)",
        f"scales max+/max-  {sp} / {sn}",
        f"slide size        {size[0] * 1e3:.1f} × {size[1] * 1e3:.1f} mm, {len(doc['positions'])} position(s)",
        f"page              {where / doc['page']}",
    ]
    pages = doc.get("pages")
    if pages:   # sets written with a paper size: their pages, the paper and the encoding
        paper = doc["paper"]
        sheet = (f"1 sheet of {pages[0]['size_mm'][0]:.0f} × {pages[0]['size_mm'][1]:.0f} mm"
                 if paper["name"] == "none" else f"{len(pages)} × {paper['name']} {paper['orientation']}")
        lines[-1] = (f"pages             {sheet}: {where / pages[0]['svg']}" + (" …" if len(pages) > 1 else "")
                     + (", .pdf beside each" if all(p.get("pdf") for p in pages) else ""))
        lines.append(f"images            16-bit PNG, {doc['png']['dpi']:g} dpi, {doc['encoding']}")
    return "\n".join(lines)


# -- simulate-acquire ----------------------------------------------------------------

@main.command("simulate-acquire", context_settings=CONTEXT, epilog=examples(
    "nearfield simulate-acquire configs/slide_projector_A.toml --explain",
    "nearfield simulate-acquire configs/slide_projector_A.ci.toml -o sp_a/ --set simulation.spp=16 --json",
    "nearfield simulate-acquire configs/slide_projector_A.toml -o sp_a/ --workers 2"))
@output_options
@json_option
@click.argument("config", type=click.Path(dir_okay=False, path_type=Path))
@click.option("-o", "--output", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Dataset folder (default: <config name>_dataset beside the current folder).")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Override a config value (TOML syntax), e.g. --set grid.n_u=5. Repeatable.")
@click.option("--seed", type=int, default=None, help="Base seed (same seed, same files).")
@click.option("--resume", is_flag=True, help="Continue an interrupted run; finished images are kept.")
@click.option("--explain", is_flag=True, help="Print the plan and why, and exit without simulating.")
@click.option("--as-photos", is_flag=True,
              help="Write what a real rig leaves on disk instead of a dataset: camera files with their "
                   "exposure metadata, rig.toml and captures.csv (no dataset.json, no truth); "
                   "`nearfield dataset init` turns them into a dataset.")
@cluster_options("the images")
def simulate_acquire(config, output, overrides, seed, resume, explain, as_photos, workers, scheduler):
    """Simulate acquisition setup A or B for a synthetic source into a dataset folder
    (or, with --as-photos, into the photo folder a real rig would give)."""
    from nearfield.acquire.config import load_config
    from nearfield.acquire.planner import explain as explain_plan
    from nearfield.acquire.planner import make_plan

    check_cluster_options(workers, scheduler)
    overrides = list(overrides) + ([f"simulation.seed={seed}"] if seed is not None else [])
    cfg = load_config(config, overrides)
    plan = make_plan(cfg)
    doc = {"config": config, "estimator": plan.estimator, "camera": plan.camera or None}
    if explain:
        text = explain_plan(cfg, plan)
        summary(text)
        emit({**doc, "explain": text})
        return
    if as_photos:
        from nearfield.acquire.photos import simulate_photos as run
    else:
        from nearfield.acquire.simulate import simulate as run
    out = output or Path(f"{config.stem}_{'photos' if as_photos else 'dataset'}")
    with open_client(workers, scheduler) as client:
        on = {"client": client} if client is not None else {}     # the serial call as it always was
        if not as_photos and plan.estimator == "light":
            on["batch_progress"] = _batch_bars()
        res = run(cfg, out, resume=resume, progress=progress_bar("simulate-acquire", unit="image"), **on)
    noise = res.noise.get("images_mean_relative")
    head = (f"photos            {out}  (rig.toml, captures.csv, photos/)\n" if as_photos else
            f"dataset           {res.folder}\n")
    if cfg.source.rays_given:
        work = f"rays              {cfg.source.bundle.n:,} forward rays traced into every image in {res.seconds:.1f} s"
        why = "the rays' Poisson noise: √Σ(Φt)² per pixel"
    elif plan.estimator == "light" and cfg.simulation.light_in_batches:
        from nearfield.acquire.lightbin import LIGHT_BATCHES
        sim = cfg.simulation
        rays = res.rays or sim.rays
        work = (f"rays              {rays:,} traced from the emitter"
                + (f", each counted at {sim.rotations} rotations ({rays * sim.rotations:,})" if sim.rotations > 1 else "")
                + f", binned into every image in {res.seconds:.1f} s")
        why = (f"the spread of {rays // (sim.rays // LIGHT_BATCHES)} batches of rays per pixel"
               + (f", target {100 * sim.noise:g} % for every image" if sim.noise > 0 else ""))
    elif plan.estimator == "light":
        work = (f"rays              {cfg.simulation.rays:,} traced from the emitter and binned into every image "
                f"in {res.seconds:.1f} s")
        why = "the rays' Poisson noise: √Σ(Φt)² per pixel"
    else:
        work = (f"samples           {res.samples:,} in {res.seconds:.1f} s"
                + (f" ({res.samples / res.seconds / 1e6:.1f} M/s)" if res.seconds > 0 and res.samples else ""))
        target = cfg.simulation.noise
        why = (f"from the spread of independent rounds, target {100 * target:g} %" if target > 0
               else "from the sample variance; stratified sampling does better")
    summary(head +
            f"plan              {plan.estimator}" + (f", camera {plan.camera}" if plan.camera else "") + "\n"
            f"images            {res.computed} computed, {res.skipped} kept from an earlier run\n" + work
            + (f"\nnoise bound       {noise:.2%} mean relative standard error per image ({why})" if noise else ""))
    folder = out if as_photos else res.folder
    emit({**doc, "output": folder, "as_photos": as_photos, "images_computed": res.computed,
          "images_kept": res.skipped, "samples": res.samples, "seconds": res.seconds,
          "rays": cfg.source.bundle.n if cfg.source.rays_given else
          (res.rays or cfg.simulation.rays) if plan.estimator == "light" else None,
          "noise_mean_relative": noise, "files": [folder]})


def _batch_bars():
    """A ``batch_progress(phase, done, planned)`` callback: one progress bar per phase of
    light-traced batches ("images", "truth")."""
    bars: dict = {}

    def update(phase, done, planned):
        if phase not in bars:
            bars[phase] = progress_bar(f"light batches, {phase}", unit="batch")
        bars[phase](done, planned)
    return update


# -- process / evaluate ----------------------------------------------------------------

@main.command(context_settings=CONTEXT, epilog=examples(
    "nearfield process sp_a/",
    "nearfield process sp_a/ -o sp_a16.exr --storage float16 --json",
    "nearfield process sp_a/ -o sp_a_norm.exr --model-kind normalised"))
@output_options
@json_option
@click.argument("dataset", type=click.Path(file_okay=False, path_type=Path))
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Model file (.exr; default: DATASET/model.exr). The report goes beside it.")
@click.option("--model-kind", "model_kind", default=None, type=click.Choice(MODEL_KINDS),
              help="Coefficients to store: exact (L = E, radiance (1/G)·Σ L φ χ; the default), "
                   "shift_invariant (E/G at the support centres, the seed's model) or normalised "
                   "(E divided by a unit-radiance source's measurement through the same filter and "
                   "cell: exact for constant radiance).")
@click.option("--shift-invariant", is_flag=True, help="Alias of --model-kind shift_invariant.")
@click.option("--storage", default="float32", show_default=True, type=click.Choice(STORAGES),
              help="Coefficient storage: float32 (exact) or float16 (one power-of-two scale per file).")
def process(dataset, output, model_kind, shift_invariant, storage):
    """Calibrated images of a dataset → signed light-field coefficients (a model file)."""
    from nearfield.process.pipeline import process_dataset, report_summary, resolve_model_kind
    kind = resolve_model_kind(model_kind, shift_invariant)
    res = process_dataset(dataset, output, model_kind=kind,
                          storage=storage, progress=progress_bar("process", unit="image"))
    summary(f"model             {res.model_path} ({res.model.kind})\n"
            f"report            {res.report_path}\n" + report_summary(res.report) +
            f"\ntime              {res.seconds:.1f} s")
    rep = res.report
    emit({"dataset": dataset, "model": res.model_path, "report": res.report_path, "kind": res.model.kind,
          "storage": storage, "channels": rep.get("channels"), "flux_W": rep.get("flux_W"),
          "negative_coefficients": rep.get("negative_coefficients"),
          "border_energy_fraction": rep.get("border_energy_fraction"),
          "saturated_pixels": rep.get("saturated_pixels"), "clipped_pixels": rep.get("clipped_pixels"),
          "noise": rep.get("noise"), "calibration": rep.get("calibration"),
          "warnings": rep.get("warnings", []), "seconds": res.seconds,
          "files": [f for f in (res.model_path, res.report_path) if f is not None]})


@main.command(context_settings=CONTEXT, epilog=examples(
    "nearfield evaluate sp_a/model.exr -z 3.0 --truth sp_a/ --json",
    "nearfield evaluate sp_a/model.exr -z 2.0 --size 1.5 --resolution 256 -o wall.exr",
    "nearfield evaluate sp_a/model.exr -z 0.01 --truth sp_a/ --model-kind normalised"))
@output_options
@json_option
@click.argument("model", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--distance", "-z", required=True, type=float, help="Plane z = Z [m] in the source frame.")
@click.option("--size", type=float, default=None, help="Side of the square plane [m] (default: a ±45° field).")
@click.option("--resolution", type=int, default=64, show_default=True, help="Cells per side.")
@click.option("--truth", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Dataset with a truth plane at that z: compare on its grid.")
@click.option("--normal", default=None, metavar="NX,NY,NZ",
              help="Tilted plane through (0, 0, Z) with this normal (facing the source: NZ < 0).")
@click.option("--model-kind", "model_kind", default=None, type=click.Choice(MODEL_KINDS),
              help="Evaluate the model converted to this kind from the same measurements "
                   "(default: the file's kind).")
@click.option("--recorded", is_flag=True,
              help="With --truth (a simulated dataset): also the irradiance of the rays the rig recorded "
                   "(Monte Carlo, 1 % noise), the fraction of the plane's light it is, the model's error "
                   "against it, and the error on the cells whose light is fully recorded.")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Irradiance EXR (a PNG is written beside it).")
def evaluate(model, distance, size, resolution, truth, normal, model_kind, recorded, output):
    """Irradiance of a model on a plane; with --truth, the relative L2 error (last line)."""
    from nearfield.modelfile import load_model
    from nearfield.process.evaluate import evaluate_plane, evaluate_tilted, write_evaluation
    t0 = time.perf_counter()
    nv = None
    if normal is not None:
        if truth is not None:
            raise ConfigError("--normal and --truth: the truth planes are parallel to S; drop one")
        try:
            nv = [float(x) for x in normal.split(",")]
        except ValueError:
            raise ConfigError(f"--normal {normal!r}: expected NX,NY,NZ") from None
    if recorded and truth is None:
        raise ConfigError("--recorded splits the error against a truth plane; add --truth DATASET")
    m = load_model(model)
    if model_kind is not None:
        m = m.to_kind(model_kind)
    if nv is not None:
        ev = evaluate_tilted(m, (0.0, 0.0, distance), nv, size=size or distance, resolution=resolution)
    else:
        ev = evaluate_plane(m, distance, size=size, resolution=resolution, truth=truth)
    out = output or model.with_name(f"{model.stem}_z{distance:g}.exr")
    files = write_evaluation(ev, out)
    E = ev.irradiance
    lines = [f"model kind        {m.kind}",
             f"plane             z = {ev.z:g} m, {E.shape[1]}×{E.shape[0]} cells of {ev.pitch[0] * 1e3:.3g} mm",
             f"irradiance        max {E.max():.4g} W/m², mean {E.mean():.4g} W/m²",
             f"files             {', '.join(str(f) for f in files)}"]
    if ev.rel_l2 is not None:
        if ev.truth_noise is not None:
            lines.append(f"truth noise       {ev.truth_noise:.3%}")
        lines.append(f"relative L2 error {ev.rel_l2:.4%}")
    split = _recorded_split(truth, ev) if recorded else {}
    if split:
        full = split["rel_l2_fully_recorded"]
        lines += [f"recorded fraction {split['recorded_fraction']:.2%} of the plane's light reaches it through "
                  f"what the rig records (noise {split['recorded_noise']:.2%})",
                  f"error vs recorded {split['rel_l2_recorded']:.4%} (the model against the recorded light alone)",
                  f"fully recorded    {split['fully_recorded_cells']} of {split['plane_cells']} cells"
                  + (f", error there {full:.4%}" if full is not None else "")]
        lines.append(lines.pop(-4))              # the relative L2 error stays the last line
    summary("\n".join(lines))
    emit({"model": model, "kind": m.kind, "z_m": ev.z, "normal": nv, "cells": [E.shape[1], E.shape[0]],
          "pitch_m": list(ev.pitch), "irradiance_max_W_m2": E.max(), "irradiance_mean_W_m2": E.mean(),
          "rel_l2": ev.rel_l2, "truth_noise": ev.truth_noise, "truth": truth, **split,
          "seconds": time.perf_counter() - t0, "files": files})


def _recorded_split(truth: Path, ev) -> dict:
    """evaluate --recorded: the error split by what the rig recorded (acquire.recorded)."""
    from nearfield.acquire.recorded import recorded_comparison
    from nearfield.process.evaluate import truth_plane
    plane, image = truth_plane(truth, ev.z)
    return recorded_comparison(truth, plane, image, ev.irradiance)


# -- render ----------------------------------------------------------------------------
#: sub-pixels per side of `render --backend gl` unless --option supersample=N says otherwise
RENDER_SUPERSAMPLE = 4


class _BackendChoice(click.Choice):
    """click.Choice over :func:`nearfield.render.backends.backend_names`, read when first
    needed (parsing ``render`` or its --help), so the CLI starts without the render stage."""

    def __init__(self):
        super().__init__(())

    @property
    def choices(self):
        from nearfield.render.backends import backend_names
        return tuple(backend_names())

    @choices.setter
    def choices(self, _value):
        pass


@main.command(context_settings=CONTEXT, epilog=examples(
    "nearfield render sp_a/model.exr --scene configs/scenes/room.toml --spp 64 -o room.exr",
    "nearfield render sp_a/model.exr --scene configs/scenes/room.toml --width 640 --exposure -2 --json -o room.exr"))
@output_options
@json_option
@click.argument("model", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--scene", "scene_path", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Scene file: TOML ([camera], [light], [[objects]]) or a Mitsuba 3 XML scene (*.xml, "
                   "--backend mitsuba; the model replaces --emitter-id or is added, docs/mitsuba.md).")
@click.option("--emitter-id", default=None, metavar="ID",
              help="XML scene: the emitter the model replaces (one on a shape goes with its shape); "
                   "default: the model is added.")
@click.option("--to-world", "to_world", default=None, metavar="16 NUMBERS",
              help="XML scene: the model's rigid pose, model frame -> world, a 4x4 matrix row by row "
                   "(commas or spaces). Default: the replaced point/spot/projector light's frame.")
@click.option("--position", default=None, metavar="X,Y,Z",
              help="XML scene: the model's origin [scene units] (with --look-at; instead of --to-world).")
@click.option("--look-at", "look_at", default=None, metavar="X,Y,Z",
              help="XML scene: a point on the model's +z axis (its main emission axis).")
@click.option("--up", default=None, metavar="X,Y,Z",
              help="XML scene: where the model's +y points (default 0,1,0).")
@click.option("--backend", default="mitsuba", show_default=True, type=_BackendChoice(), help="Renderer.")
@click.option("--width", type=click.IntRange(min=1), default=None,
              help="Image width [pixels] (default: the scene camera's; alone, the height follows its aspect). "
                   "The camera's horizontal field of view is kept.")
@click.option("--height", type=click.IntRange(min=1), default=None,
              help="Image height [pixels] (default: the scene camera's; alone, the width follows its aspect).")
@click.option("--exposure", type=float, default=None,
              help="Exposure of the PNG preview [stops]: radiance × 2^EXPOSURE maps to white (default: "
                   "automatic, the 99th percentile of luminance to white). The EXR is unchanged.")
@click.option("--integrator", default="path", show_default=True,
              type=click.Choice(["path", "volpath", "ptracer"]), help="Mitsuba integrator.")
@click.option("--spp", default=64, show_default=True, type=click.IntRange(min=1), help="Samples per pixel.")
@click.option("--max-depth", default=8, show_default=True, type=click.IntRange(min=1), help="Longest path.")
@click.option("--seed", default=0, show_default=True, type=click.IntRange(0, 2 ** 31 - 1), help="Seed.")
@click.option("--variant", default=None, help="Mitsuba variant (default: automatic).")
@click.option("--truth", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Also render the scene lit by this dataset's original source (IMG_truth.exr) "
                   "and compare the model render with it.")
@click.option("--recorded-only", is_flag=True,
              help="With --truth: keep only the source's rays that the dataset's acquisition records "
                   "(from a filter support on S to a recorded cell on M), separating the model's own "
                   "error from light the rig never saw.")
@click.option("--compare", "compare_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Compare with this reference EXR: relative L2 error (last line), IMG_error.exr.")
@click.option("--option", "gl_options", multiple=True, metavar="KEY=VALUE",
              help="GPU renderer option (--backend gl; repeatable): lookup=centre|footprint|samples, "
                   "filtering=linear|nearest, samples=K, shadows=none|hard|pcf|per_sample, "
                   "storage=float32|float16|srgbe, shadow_size=N, supersample=N "
                   "(default 4 here; the viewer's is 1), cache=auto|none|lightmap (auto: none here), "
                   "lightmap_texel=MM.")
@click.option("--gl-renderer", "gl_renderer", default="onepass", show_default=True,
              type=click.Choice(["onepass", "baseline"]),
              help="--backend gl: the one-pass renderer or the seed's multi-pass baseline.")
@cluster_options("the Mitsuba passes (spp split over the workers, merged as the spp-weighted mean)")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Image (.exr; a tone-mapped .png preview is written beside it).")
def render(model, scene_path, emitter_id, to_world, position, look_at, up, backend, width, height, exposure,
           integrator, spp, max_depth, seed, variant, truth, recorded_only, compare_path, gl_options, gl_renderer,
           output, workers, scheduler):
    """Render a scene lit by a light-field model (EXR + PNG preview).

    --backend mitsuba: global illumination (--integrator, --spp, --max-depth). --backend gl:
    direct lighting on the GPU (EGL headless without a display), deterministic; its
    approximations are set with --option (compare with Mitsuba at --max-depth 2).

    A Mitsuba 3 XML scene (--scene FILE.xml, --backend mitsuba) is rendered from its first
    sensor with --integrator and --max-depth; the model replaces the emitter --emitter-id
    or is added, at --to-world or --position/--look-at/--up (default: the replaced point,
    spot or projector light's own frame)."""
    from nearfield import io
    from nearfield.figures import auto_exposure
    from nearfield.render.backends import RenderOptions
    from nearfield.render.gl.renderer import GLOptions
    from nearfield.render.mitsuba_render import check_image, compare, render_attributes, write_render
    from nearfield.render.scene import load_scene
    from nearfield.render.xml_scene import XmlScene, is_xml_scene

    from .truth_render import render_truth
    xml = is_xml_scene(scene_path)
    pose = _render_pose(to_world, position, look_at, up)
    if not xml and (emitter_id is not None or pose is not None):
        raise ConfigError("--emitter-id, --to-world, --position, --look-at and --up place the model in a "
                          f"Mitsuba XML scene; {scene_path} is TOML, whose [light] table places it")
    if xml and backend != "mitsuba":
        raise ConfigError(f"{scene_path}: a Mitsuba XML scene renders with --backend mitsuba only; "
                          "the GPU renderer reads TOML scenes")
    if xml and truth is not None:
        raise ConfigError(f"--truth renders the dataset's source in a TOML scene; {scene_path} is Mitsuba XML")
    if xml and (width is not None or height is not None):
        raise ConfigError(f"--width/--height resize a TOML scene's camera; {scene_path} is Mitsuba XML, "
                          "whose <film> element sets the image size")
    if exposure is not None and not (np.isfinite(exposure) and -126 <= exposure <= 127):
        raise ConfigError(f"--exposure {exposure}: must lie in [-126, 127] stops (2^exposure is a float32 scale)")
    opts = None
    if backend == "gl":
        # an offline frame is judged against Mitsuba's box-filtered pixels: 4×4 sub-pixels by
        # default (1 aliases edges: ~17 % on a 24×18 test image), still overridable
        opts = GLOptions.parse(gl_options, base=GLOptions(supersample=RENDER_SUPERSAMPLE))
    elif gl_options:
        raise ConfigError("--option sets the GPU renderer; add --backend gl")
    if recorded_only and truth is None:
        raise ConfigError("--recorded-only restricts the --truth render; add --truth DATASET")
    if truth is not None and compare_path is not None:
        raise ConfigError("--truth and --compare both name a reference; give one")
    if output.suffix.lower() != ".exr":
        raise ConfigError(f"{output}: the render is written as OpenEXR; name it *.exr")
    check_cluster_options(workers, scheduler)
    if backend != "mitsuba" and (workers is not None or scheduler is not None):
        raise ConfigError(f"--workers/--scheduler split Mitsuba's samples over a cluster; --backend {backend} "
                          "draws one deterministic frame here")
    scene = XmlScene(scene_path, emitter_id, pose) if xml else load_scene(scene_path).with_size(width, height)
    ref = None
    if compare_path is not None:
        ref = np.asarray(io.read_image(compare_path), np.float64)[..., :3]
        if not xml:
            _render_check_reference(compare_path, ref, scene.camera.width, scene.camera.height)
    kw = dict(integrator=integrator, spp=spp, max_depth=max_depth, seed=seed, variant=variant)
    t0 = time.perf_counter()
    truth_s = None
    with open_client(workers, scheduler) as client:
        img, how = _render(backend, model, scene, RenderOptions(spp, integrator, max_depth, opts or (), variant),
                           seed, gl_renderer, client)
        render_s = time.perf_counter() - t0
        if xml and ref is not None:         # the film's size is known once the scene is loaded
            _render_check_reference(compare_path, ref, img.shape[1], img.shape[0])
        if truth is not None:   # before the first write: a broken truth dataset leaves nothing behind
            t1 = time.perf_counter()
            ref = render_truth(truth, scene, progress=progress_bar("render truth", unit="pass"),
                               recorded_only=recorded_only, client=client, **kw)
            truth_s = time.perf_counter() - t1
    check_image(img, output)            # a NaN/Inf image, render or truth, writes nothing
    truth_out = output.with_name(f"{output.stem}_truth.exr")
    if truth is not None:
        check_image(ref, truth_out)
    attrs = render_attributes(scene, spp=spp, integrator=integrator if backend == "mitsuba" else f"gl {gl_renderer}",
                              seed=seed, max_depth=max_depth, light=str(model))
    files = write_render(img, output, attributes=attrs, exposure=exposure)
    if truth is not None:
        files += write_render(ref, truth_out, exposure=exposure,
                              attributes={**attrs, "nearfield:light": f"the true source of {truth}"})
    seconds = time.perf_counter() - t0
    lum = img @ np.array([0.2126, 0.7152, 0.0722])
    where = (f"{scene_path} (Mitsuba XML, the model {'replaces ' + repr(emitter_id) if emitter_id else 'added'})"
             if xml else f"{scene_path}, {scene.triangle_count()} triangles")
    used_ev = float(exposure) if exposure is not None else auto_exposure(img)
    lines = [f"scene             {where}, {img.shape[1]}×{img.shape[0]} px",
             f"render            {how}, {seconds:.1f} s",
             f"radiance          mean {lum.mean():.4g}, max {lum.max():.4g}",
             f"preview           exposure {used_ev:+.2f} EV ({'as given' if exposure is not None else 'automatic'})",
             f"files             {', '.join(str(f) for f in files)}"]
    rel = None
    if ref is not None:
        rel, err = compare(img, ref)
        err_path = output.with_name(f"{output.stem}_error.exr")
        io.write_image(err_path, err.astype(np.float32), channel_names=("R", "G", "B"))
        files.append(err_path)
        lines += [f"error image       {err_path}", f"relative L2 error {rel:.4%}"]
    summary("\n".join(lines))
    emit({"model": model, "scene": scene_path, "backend": backend, "description": how,
          "width": img.shape[1], "height": img.shape[0], "spp": spp if backend == "mitsuba" else None,
          "integrator": integrator if backend == "mitsuba" else None, "max_depth": max_depth, "seed": seed,
          "radiance_mean": lum.mean(), "radiance_max": lum.max(),
          "exposure": used_ev, "exposure_automatic": exposure is None,
          "render_s": render_s, "truth_render_s": truth_s, "seconds": seconds,
          "rel_l2": rel, "reference": truth or compare_path, "files": files})


def _render_check_reference(path, ref, width: int, height: int) -> None:
    """ConfigError unless the --compare image has the render's size."""
    if ref.shape != (height, width, 3):
        raise ConfigError(f"{path}: {ref.shape[1]}×{ref.shape[0]} pixels, the scene's "
                          f"camera renders {width}×{height}")


def _render_numbers(option: str, text: str, n: int) -> np.ndarray:
    """``n`` finite numbers from an option's text (commas and/or spaces between them)."""
    parts = [p for p in re.split(r"[,\s]+", text.strip()) if p]
    try:
        values = np.array([float(p) for p in parts])
    except ValueError:
        raise ConfigError(f"{option} {text!r}: expected {n} numbers") from None
    if values.size != n or not np.all(np.isfinite(values)):
        raise ConfigError(f"{option} {text!r}: expected {n} finite numbers, got {values.size}")
    return values


def _render_pose(to_world, position, look_at, up):
    """The model's pose in an XML scene (4×4) from --to-world or --position/--look-at/--up;
    None when none is given."""
    if to_world is not None:
        if position is not None or look_at is not None or up is not None:
            raise ConfigError("give either --to-world or --position/--look-at/--up, not both")
        return _render_numbers("--to-world", to_world, 16).reshape(4, 4)
    if position is None and look_at is None:
        if up is not None:
            raise ConfigError("--up orients a model placed with --position and --look-at; add them")
        return None
    if position is None or look_at is None:
        raise ConfigError("--position and --look-at place the model together; give both")
    from nearfield.render.scene import light_matrix
    p = _render_numbers("--position", position, 3)
    forward = _render_numbers("--look-at", look_at, 3) - p
    if not np.linalg.norm(forward) > 0:
        raise ConfigError(f"--look-at {look_at}: equals --position")
    try:
        return light_matrix(p, forward, _render_numbers("--up", up, 3) if up is not None else (0.0, 1.0, 0.0))
    except ConfigError:
        raise ConfigError(f"--up {up or '0,1,0'}: parallel to the model's emission axis (--look-at - --position)") from None


def _render(name: str, model_path, scene, options, seed: int, gl_renderer: str, client=None):
    """One image of ``scene`` lit by the model file through the back end ``name``:
    (image, description). GL: the first frame, shader compilation included. ``client``:
    Mitsuba's passes rendered on that Dask cluster."""
    from nearfield.render.backends import create_backend
    settings = {"warmup": False, "progress": progress_bar("render", unit="pass"), "client": client} \
        if name == "mitsuba" else \
        {"frames": 1, "warmup": 0, "renderer": gl_renderer, "headless": None}
    be = create_backend(name, **settings)
    try:
        img, _ = be.render(model_path, scene, options, seed)
    finally:
        be.release()
    return img, be.last_description


# -- view ----------------------------------------------------------------------------

def _default_scene() -> Path:
    from .presets import default_scene
    here = default_scene()
    if not here.is_file():
        raise ConfigError("view: no default scene (configs/scenes/room.toml) here; give --scene")
    return here


@main.command(context_settings=CONTEXT, epilog=examples(
    "nearfield view sp_a/model.exr",
    "nearfield view sp_a/model.exr --headless --frames 1 --window-size 640 480 --screenshot room.png"))
@output_options
@click.argument("models", nargs=-1, required=True, metavar="MODEL...",
                type=click.Path(dir_okay=False, path_type=Path))
@click.option("--scene", "scene_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Scene file (TOML; default: configs/scenes/room.toml).")
@click.option("--option", "options", multiple=True, metavar="KEY=VALUE",
              help="Initial renderer option (lookup, filtering, samples, shadows, storage, shadow_size, "
                   "supersample, cache=auto|none|lightmap, lightmap_texel=MM; cache=auto caches the diffuse "
                   "surfaces' light while only the camera moves). Repeatable; all of them can be switched "
                   "live in the panel. Without "
                   "lookup/samples options the view starts with lookup=centre (the seed's, fast).")
@click.option("--renderer", "renderer_kind", default="onepass", show_default=True,
              type=click.Choice(["onepass", "baseline"]),
              help="One-pass renderer, or the seed's multi-pass algorithm (for comparison).")
@click.option("--exposure", default=None, type=float, help="Exposure [stops] (default: automatic from the first frame).")
@click.option("--window-size", nargs=2, type=int, default=None, metavar="W H", help="View size in pixels.")
@click.option("--render-scale", type=float, default=None,
              help="Render at this fraction (0, 1] of the window (default 1; ½ in a window on llvmpipe).")
@click.option("--headless", is_flag=True, help="Render with EGL, no window (the default when there is no DISPLAY).")
@click.option("--frames", default=None, type=int, help="Stop after N frames (required with --headless).")
@click.option("--screenshot", default=None, type=click.Path(dir_okay=False, path_type=Path),
              help="PNG of the displayed frame (+ EXR of the linear radiance beside it): written at the "
                   "end of a --frames run, and by the screenshot key (P / F12).")
@click.option("--camera-path", default=None, type=click.Path(dir_okay=False, path_type=Path),
              help="Scripted camera: TOML/JSON keyframes (frame, position, look_at[, fov, up]), linearly interpolated.")
def view(models, scene_path, options, renderer_kind, exposure, window_size, render_scale, headless,
         frames, screenshot, camera_path):
    """Interactive view of a scene lit by light-field models (window, or headless EGL).

    Left drag orbits, middle / shift + left drag pans, the wheel zooms; arrows, PageUp and
    PageDown move the selected light (shift + arrows turn it), 1–9 select it; R / L reset
    camera / lights; P or F12 writes a screenshot; H hides the panel; Esc quits.
    """

    import dataclasses

    from nearfield.modelfile import load_model
    from nearfield.render.gl.orbit import load_camera_path
    from nearfield.render.gl.renderer import GLOptions
    from nearfield.render.gl.viewer import Viewer, has_display, start_gui_import
    from nearfield.render.scene import load_scene
    if frames is not None and frames < 1:
        raise ConfigError(f"--frames {frames}: must be ≥ 1")
    if window_size is not None and (window_size[0] < 1 or window_size[1] < 1):
        raise ConfigError(f"--window-size {window_size[0]} {window_size[1]}: must be positive")
    if screenshot is not None and screenshot.suffix.lower() != ".png":
        raise ConfigError(f"--screenshot {screenshot}: screenshots are PNG; name it *.png")
    if exposure is not None and not -126 <= exposure <= 127:
        raise ConfigError(f"--exposure {exposure}: must lie in [-126, 127] stops (2^exposure is a "
                          "float32 scale in the display shader)")
    if render_scale is not None and not 0 < render_scale <= 1:
        raise ConfigError(f"--render-scale {render_scale}: must lie in (0, 1]")
    headless = headless or not has_display()
    if headless and frames is None:
        raise ConfigError("view: headless (no DISPLAY or --headless) needs --frames N")
    if not headless:
        start_gui_import()       # the panel's modules load while the model and scene do
    # the seed's interactive approximation first (fast on llvmpipe) unless the options ask
    # for the K-sample model; the panel switches it
    given = {o.partition("=")[0].strip(): o.partition("=")[2].strip() for o in options}
    wants_lookup = "lookup" in given or "samples" in given or given.get("shadows") == "per_sample"
    opts = GLOptions.parse(list(options), base=None if wants_lookup else GLOptions(lookup="centre"))
    path = load_camera_path(camera_path) if camera_path is not None else None
    scene = load_scene(scene_path if scene_path is not None else _default_scene())
    loaded = [load_model(m) for m in models]
    viewer = Viewer(loaded, scene, options=opts, size=window_size, headless=headless, exposure=exposure,
                    camera_path=path, renderer=renderer_kind, screenshot=screenshot,
                    render_scale=render_scale, report=lambda line: summary(line))
    summary("options           " + ", ".join(f"{k}={v}" for k, v in dataclasses.asdict(viewer.options).items()))
    try:
        res = viewer.run(frames)
    finally:
        viewer.release()
    summary(f"frames            {res.frames} at {res.size[0]}×{res.size[1]} ({'EGL' if headless else 'window'}), "
               f"exposure {res.exposure:+.2f} EV\n"
               f"first frame ms    shadow pass {res.first_shadow_ms:.1f}, lighting pass {res.first_lighting_ms:.1f} "
               "(shader compilation included)")
    if res.averaged:
        summary(f"ms/frame          shadow {res.shadow_ms:.2f}, lighting {res.lighting_ms:.2f}, total "
                   f"{res.total_ms:.2f} (mean of {res.averaged} frames after the first; shadow 0 = maps "
                   f"reused); {res.fps:.2f} fps")


# -- study ---------------------------------------------------------------------------

@main.command(context_settings=CONTEXT, epilog=examples(
    "nearfield study configs/studies/ci.toml -o study_out/ --list",
    "nearfield study configs/studies/ci.toml -o study_out/ --json"))
@output_options
@json_option
@click.argument("config", type=click.Path(dir_okay=False, path_type=Path))
@click.option("-o", "--output", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Report folder: report.md, PNG plots, points.csv, planes.csv, results.json, study.toml.")
@click.option("--work", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Cache of datasets, models and truth renders (default: OUTPUT/work).")
@click.option("--report-only", is_flag=True, help="Rewrite the report from the finished points; run nothing.")
@click.option("--list", "list_points", is_flag=True, help="List the points the study expands to, and exit.")
@click.option("--strict", is_flag=True, help="Stop at the first failing point (default: report it, go on).")
@cluster_options("the points (side by side; the work folder must be one the workers share)")
def study(config, output, work, report_only, list_points, strict, workers, scheduler):
    """Run the pipeline over a grid of choices: what accuracy costs in time (report.md).

    Rerunning the same command resumes: finished points (DIR/journal.json) are skipped,
    equal acquisitions share one dataset. Progress on stderr: one line per point with the
    points done / total, the elapsed time and the ETA."""
    from .study import StudyRunner, load_study, run_study, write_report
    check_cluster_options(workers, scheduler)
    t0 = time.perf_counter()
    st = load_study(config)
    if list_points:
        runner = StudyRunner(st, output, work=work)
        summary("\n".join([f"{p.id}  {p.source.name:16s} " + ", ".join(f"{a}={v}" for a, v in p.memberships)
                           for p in runner.points] + [f"{len(runner.points)} points"]))
        emit({"config": config, "points": [{"id": p.id, "source": p.source.name,
                                            "memberships": [list(m) for m in p.memberships]}
                                           for p in runner.points], "files": []})
        return
    # the command that makes (and resumes) this study; --report-only only re-renders it
    command = "nearfield " + " ".join(shlex.quote(a) for a in sys.argv[1:] if a != "--report-only")
    if report_only:
        runner = StudyRunner(st, output, work=work)
        recs = [r for p in runner.points if (r := runner.current(p, runner.journal.get("points", p.id))) is not None]
        files = write_report(st, recs, output, runner=runner, command=command)
    else:
        quiet = output_settings().quiet

        def progress(msg):
            if msg.startswith("[") and not quiet:          # one line per point; the steps stay quiet
                click.echo(msg, err=True)
        with open_client(workers, scheduler) as client:
            res = run_study(st, output, work=work, progress=progress, command=command, strict=strict,
                            client=client)
        recs, files = res["points"], res["files"]
    failed = sum(1 for r in recs if r.get("failed"))
    summary(f"points            {len(recs)}" + (f" ({failed} failed: see the report)" if failed else "") +
            f"\nreport            {files[0] if files else '-'}")
    emit({"config": config, "output": output, "points_total": len(recs), "points_failed": failed,
          "report": files[0] if files else None, "seconds": time.perf_counter() - t0,
          "points": [{"id": r.get("id"), "source": r.get("source"), "label": r.get("label"),
                      "failed": r.get("failed"), "plane_error_mean": r.get("plane_error_mean"),
                      "plane_error_max": r.get("plane_error_max"), "room_rel_l2": r.get("room_rel_l2"),
                      "total_s": r.get("total_s")} for r in recs],
          "files": files})


# -- info ----------------------------------------------------------------------------

@main.command(context_settings=CONTEXT, epilog=examples(
    "nearfield info sp_a/model.exr --json",
    "nearfield info --system"))
@output_options
@json_option
@click.argument("path", required=False, type=click.Path())
@click.option("--system", is_flag=True, help="Show versions, libLLVM, Mitsuba variant and GL renderer.")
@click.option("--variant", default=None, help="Mitsuba variant to check instead of the automatic choice.")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Model, .ies or .ldt: also write its polar intensity diagram (C0–C180 and C90–C270 "
                   "planes, candela) to this PNG.")
def info(path, system, variant, plot_path):
    """Summarise a dataset, a model, a filter set, an IES/EULUMDAT file or a ray file (TM-25,
    text ray formats), or the system with --system."""
    doc: dict = {}
    if plot_path is not None:
        if path is None or Path(path).suffix.lower() not in (".exr", ".ies", ".ldt"):
            raise ConfigError(f"--plot: needs a model (.exr), .ies or .ldt PATH, got {path!r}")
        if plot_path.suffix.lower() != ".png":
            raise ConfigError(f"--plot {plot_path}: the diagram is a .png")
    if system:
        from nearfield.backend import format_system_info, system_info
        si = system_info(variant=variant)
        if si.get("variant_error"):
            if variant is not None:     # the user's --variant value cannot be used here
                raise ConfigError(f"--variant {variant}: {si['variant_error']}")
            raise BackendError(si["variant_error"])
        summary(format_system_info(si))
        doc["system"] = si
    elif path is None:
        raise click.UsageError("give a PATH (dataset folder, model .exr, filter set) or --system")
    if path is not None:
        text, figures = describe_data(Path(path))
        summary(text)
        doc.update(figures)
    if plot_path is not None:
        doc["files"] = [_polar_plot(Path(path), plot_path)]
        summary(f"polar diagram     {plot_path}")
    emit(doc)


def _polar_plot(path: Path, out: Path) -> Path:
    """The polar intensity diagram of a model's far field or of an IES/EULUMDAT file."""
    from nearfield.figures import polar_intensity_figure
    if path.suffix.lower() == ".exr":
        from nearfield.modelfile import load_model
        from nearfield.photometry import candela_grid
        source = candela_grid(load_model(path), source=str(path))
    else:
        from nearfield.acquire.ies import read_photometric_file
        source = read_photometric_file(path)
    return polar_intensity_figure(source, out, title=path.name)


def describe(path: Path) -> str:
    """Human summary of whatever ``path`` is."""
    return describe_data(path)[0]


def describe_data(path: Path) -> tuple[str, dict]:
    """(:func:`describe`'s text, its figures for ``info --json``: ``path``, ``kind`` (dataset,
    filter set, model, photometry, rays) and the kind's keys, docs/cli.md)."""
    from nearfield.filterset import load_filter_set

    from .fileinfo import PHOTOMETRY_SUFFIXES, RAY_SUFFIXES, is_ray_file, photometry_info, ray_info
    if not path.exists():
        raise FormatError(f"{path}: no such file or folder")
    if (path / "dataset.json").is_file() or path.name == "dataset.json":
        text, doc = _describe_dataset(path)
        return text, {"path": path, "kind": "dataset", **doc}
    if (path / "filters.json").is_file() or path.name == "filters.json":
        doc = load_filter_set(path)
        folder = path if path.is_dir() else path.parent
        keys = ("basis", "dual_kind", "grid", "spacing_m", "support", "biorthogonality_error",
                "biorthogonality_error_2d", "scale_positive", "scale_negative", "dpi")
        return filter_summary(doc, folder), {"path": path, "kind": "filter set",
                                             **{k: doc.get(k) for k in keys},
                                             "positions": len(doc.get("positions", []))}
    if path.suffix.lower() == ".exr":
        text, doc = _describe_model(path)
        return text, {"path": path, "kind": "model", **doc}
    if path.suffix.lower() in PHOTOMETRY_SUFFIXES:
        text, doc = photometry_info(path)
        return text, {"path": path, "kind": "photometry", **doc}
    if is_ray_file(path):
        text, doc = ray_info(path)
        return text, {"path": path, "kind": "rays", **doc}
    raise FormatError(f"{path}: not a dataset folder, model (.exr), filter set, photometric file "
                      f"({', '.join(PHOTOMETRY_SUFFIXES)}) or ray file ({', '.join(RAY_SUFFIXES)})")


def _describe_model(path: Path) -> tuple[str, dict]:
    from nearfield.modelfile import load_model

    from .fileinfo import describe_model_light
    m = load_model(path)
    g, p = m.geometry.grid, m.geometry.pixels
    c = m.coefficients
    neg = float(np.mean(c < 0)) if c.size else 0.0
    flux = m.flux()
    storage, head = _describe_storage(path)
    report = _describe_report(path)
    light = describe_model_light(path, m)
    text = "\n".join([
        f"model             {path}",
        f"kind / basis      {m.kind} / {m.basis.name}",
        f"channels          {', '.join(m.channels)}",
        f"grid on S         {g.n_u}×{g.n_v}, h = {g.h_u * 1e3:g}×{g.h_v * 1e3:g} mm, z_S = {m.geometry.z_s:g} m",
        f"cells on M        {p.n_s}×{p.n_t}, pitch {p.pitch_s * 1e6:g}×{p.pitch_t * 1e6:g} µm, d = {m.geometry.d:g} m",
        f"coefficients      {c.dtype}, range [{c.min():.4g}, {c.max():.4g}], {100 * neg:.2f} % negative",
        f"flux              {', '.join(f'{x:.6g}' for x in flux)} W",
        storage, report, *light,
    ])
    doc = {"model_kind": m.kind, "basis": m.basis.name, "channels": list(m.channels),
           "grid": [g.n_u, g.n_v], "h_m": [g.h_u, g.h_v], "z_s_m": m.geometry.z_s,
           "cells": [p.n_s, p.n_t], "pitch_m": [p.pitch_s, p.pitch_t], "d_m": m.geometry.d,
           "coefficients": {"dtype": str(c.dtype), "min": c.min(), "max": c.max(), "negative_fraction": neg},
           "flux_W": list(flux), "storage": head.get("storage"), "storage_scale": head.get("storage_scale"),
           "storage_loss": head.get("storage_loss"), "report": report.split(None, 1)[1],
           "light": [line.strip() for line in light]}
    return text, doc


def _describe_report(path: Path) -> str:
    """The processing report beside the model, only when it was written for this very file
    (its recorded model_sha256); a stale or missing one says why."""
    from nearfield.process.pipeline import report_path, report_status
    rep, status = report_status(path)
    if rep is None:
        return f"report            none usable: {status}"
    warn = len(rep.get("warnings", []))
    return f"report            {report_path(path).name} (matches this model file; {warn} warning(s))"


# -- targets, export, dataset ---------------------------------------------------------

main.add_command(targets_command)
main.add_command(export_command)


@main.group("dataset", context_settings=CONTEXT)
@output_options
def dataset_group():
    """Make and check dataset folders from photographs of a real rig."""


@dataset_group.command("init", context_settings=CONTEXT, epilog=examples(
    "nearfield dataset init shoot_a/rig.toml shoot_a/captures.csv -o dataset_a/"))
@output_options
@click.argument("rig", type=click.Path(dir_okay=False, path_type=Path))
@click.argument("captures", type=click.Path(dir_okay=False, path_type=Path))
@click.option("-o", "--output", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="The dataset folder to create (must not exist, or be empty).")
def dataset_init(rig, captures, output):
    """A rig file (RIG, rig.toml) and a captures table (CAPTURES, captures.csv) become a
    validated dataset folder that `nearfield process` reads. Exposure and ISO left blank in
    the table are read from each file's metadata; a disagreement is an error."""
    from nearfield.process.ingest import init_dataset
    res = init_dataset(rig, captures, output)
    summary(f"dataset           {res.folder}\n"
               f"setup             {res.manifest['setup']}\n"
               f"images            {len(res.manifest['images'])} positions × signs from {res.images} files\n"
               f"calibration       {res.calibration_files} files"
               + (f" ({', '.join(sorted(res.manifest.get('calibration', {})))})" if res.manifest.get("calibration") else ""))


def _describe_storage(path: Path) -> tuple[str, dict]:
    """The file's storage format and what it lost (the header's ``storage_loss``): (line,
    the model header)."""
    from nearfield.io import loads_checked, read_image_metadata
    from nearfield.modelfile import ATTRIBUTE, storage_name
    head = loads_checked(read_image_metadata(path)[ATTRIBUTE], f"{path}: model header")
    line = f"storage           {storage_name(head['storage'])}, scale {head['storage_scale']:.6g}"
    loss = head.get("storage_loss")
    if loss:
        line += (f"; {100 * loss['zero_fraction']:.3g} % of non-zero coefficients stored as 0, "
                 f"{100 * loss['subnormal_fraction']:.3g} % subnormal, max relative error "
                 f"{loss['max_relative_error']:.3g}")
    return line, head


def _describe_dataset(path: Path) -> tuple[str, dict]:
    from nearfield.dataset import load_dataset
    ds = load_dataset(path)
    g, p = ds.geometry.grid, ds.geometry.pixels
    n_br = sum(len(e.files) for e in ds.images)
    doc = {"setup": ds.setup, "basis": ds.filter["basis"], "dual_kind": ds.filter["dual_kind"],
           "split": ds.filter["split"], "grid": [g.n_u, g.n_v], "h_m": g.h_u, "z_s_m": ds.geometry.z_s,
           "cells": [p.n_s, p.n_t], "d_m": ds.geometry.d, "images": len(ds.images), "files": n_br,
           "channels": list(ds.channels), "truth": bool(ds.truth)}
    return "\n".join([
        f"dataset           {ds.root}",
        f"setup             {ds.setup}",
        f"filter            {ds.filter['basis']} / {ds.filter['dual_kind']}, split = {ds.filter['split']}",
        f"grid on S         {g.n_u}×{g.n_v}, h = {g.h_u * 1e3:g} mm, z_S = {ds.geometry.z_s:g} m",
        f"cells on M        {p.n_s}×{p.n_t}, d = {ds.geometry.d:g} m",
        f"images            {len(ds.images)} ({n_br} files), channels {', '.join(ds.channels)}",
        f"truth             {'yes' if ds.truth else 'no'}",
    ]), doc


if __name__ == "__main__":  # pragma: no cover
    main()
