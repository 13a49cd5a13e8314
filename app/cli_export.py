"""``nearfield export``: a model's far field as an IES LM-63-2019 or EULUMDAT file.

Computes the type C candela table with :func:`nearfield.photometry.candela_grid` and writes
it with :func:`nearfield.photometry.write_ies` / :func:`~nearfield.photometry.write_ldt`
(atomically), then prints the luminous flux, the peak intensity, the clipped fraction of
negative lobes and the time taken. Bad values are the library's one-line ConfigError (the
``nearfield`` group prints ``error: …``, exit status 2).
"""
from __future__ import annotations

import time
from pathlib import Path

import click

from nearfield.errors import ConfigError
from nearfield.modelfile import load_model
from nearfield.photometry import angle_steps, candela_grid, write_ies, write_ldt

__all__ = ["export_command", "FORMATS"]

CONTEXT = {"help_option_names": ["-h", "--help"], "max_content_width": 100}
#: format name → (writer, file suffix)
FORMATS = {"ies": (write_ies, ".ies"), "ldt": (write_ldt, ".ldt")}


@click.command("export", context_settings=CONTEXT)
@click.argument("model", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--format", "fmt", required=True, metavar="ies|ldt",
              help="ies: IES LM-63-2019; ldt: EULUMDAT.")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Output file.")
@click.option("--gamma-step", default="2.5", show_default=True,
              help="Vertical angle step [deg], dividing 90.")
@click.option("--c-step", default="5", show_default=True,
              help="Horizontal angle step [deg], dividing 360.")
def export_command(model: Path, fmt: str, output: Path, gamma_step: str, c_step: str) -> None:
    """Write MODEL's far-field photometry (type C, absolute) to an IES or EULUMDAT file."""
    t0 = time.perf_counter()
    key = fmt.strip().lower()
    if key not in FORMATS:
        raise ConfigError(f"--format {fmt!r}: expected one of {', '.join(FORMATS)}")
    angle_steps(gamma_step, c_step)          # refuse bad steps before reading the model
    writer, suffix = FORMATS[key]
    if output.suffix.lower() != suffix:
        raise ConfigError(f"{output}: a {key} file is named *{suffix}")
    if output.exists() and output.is_dir():
        raise ConfigError(f"{output}: is a folder, expected a file name")
    if not model.is_file():
        raise ConfigError(f"{model}: no such model file")
    lm = load_model(model)
    grid = candela_grid(lm, gamma_step, c_step, source=str(model))
    writer(output, grid)
    click.echo(f"wrote {output}: {grid.lumens:.6g} lm, peak {grid.peak:.6g} cd, "
               f"clipped fraction {grid.clipped_fraction:.3g}, {time.perf_counter() - t0:.2f} s")
