"""``nearfield targets``: the printable calibration targets of a setup-B rig.

Writes the ChArUco board (``charuco.pdf``/``.svg`` + ``charuco.json``) and, given the
screen region, the registration markers (``registration_N.pdf``/``.svg`` +
``registration.json``) with :mod:`nearfield.targets`, one line per file written. Errors
are the library's one-line ConfigError (the ``nearfield`` group prints ``error: …``, exit
status 2) or click's usage errors for options that do not parse.
"""
from __future__ import annotations

import re
from pathlib import Path

import click

from nearfield.errors import ConfigError
from nearfield.filterset import parse_grid, parse_length
from nearfield.filterpages import PAPERS
from nearfield.filterpages import SHEET_FORMATS as FORMATS

from .output import output_options, summary

__all__ = ["targets", "parse_screen"]

CONTEXT = {"help_option_names": ["-h", "--help"], "max_content_width": 100}

_NUMBER = re.compile(r"\s*([-+]?)\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(m|cm|mm|um|in)?\s*")


def _signed_length(text: str, what: str) -> float:
    """'-0.36', '0.3', '-360mm', '+30 cm' → metres (a bare number is metres)."""
    m = _NUMBER.fullmatch(text)
    if not m:
        raise ConfigError(f"{what} {text.strip()!r}: expected a number in metres or a length with a unit "
                          "(m, cm, mm, um, in)")
    sign = -1.0 if m.group(1) == "-" else 1.0
    if m.group(3) is None:
        return sign * float(m.group(2))
    return sign * parse_length(m.group(2) + m.group(3)) if float(m.group(2)) else 0.0


def parse_screen(text: str) -> tuple[tuple[float, float], tuple[float, float]]:
    """'x0,x1,y0,y1' (metres, or lengths with units) → ((x0, x1), (y0, y1)) [m]."""
    parts = str(text).split(",")
    if len(parts) != 4:
        raise ConfigError(f"--screen {text!r}: expected x0,x1,y0,y1 (metres), e.g. -0.3,0.3,-0.25,0.25")
    x0, x1, y0, y1 = (_signed_length(p, "--screen value") for p in parts)
    if not (x0 < x1 and y0 < y1):
        raise ConfigError(f"--screen {text!r}: expected x0 < x1 and y0 < y1")
    return (x0, x1), (y0, y1)


@click.command("targets", context_settings=CONTEXT, epilog=(
    "Examples:\n\n\b\n"
    "  nearfield targets -o targets/\n"
    "  nearfield targets -o targets/ --square 30mm --marker 22mm --screen=-0.36,0.36,-0.3,0.3 --plane-z 0.9"))
@output_options
@click.option("-o", "--output", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Output folder.")
@click.option("--board", default="7x5", show_default=True, help="ChArUco squares NXxNY.")
@click.option("--square", default="40mm", show_default=True, help="Side of a chessboard square, with unit.")
@click.option("--marker", default="30mm", show_default=True, help="Side of a board marker, with unit.")
@click.option("--dictionary", default="DICT_4X4_50", show_default=True, help="OpenCV ArUco dictionary.")
@click.option("--legacy-pattern", is_flag=True,
              help="Use OpenCV's chessboard layout from before 4.6 (boards with an even row count).")
@click.option("--screen", default=None, metavar="X0,X1,Y0,Y1",
              help="Screen region the registration markers frame, in metres (or lengths with units); "
                   "without it only the ChArUco board is written.")
@click.option("--plane-z", type=float, default=None, help="z of the screen plane M [m] (with --screen).")
@click.option("--markers", "n_markers", default=4, show_default=True, type=click.IntRange(1, 8),
              help="Registration markers: 4 at the corners, up to 8 adding edge midpoints.")
@click.option("--marker-size", default=None,
              help="Side of a registration marker, with unit (default: 15 % of the shorter screen side).")
@click.option("--marker-dictionary", default=None,
              help="Dictionary of the registration markers (default: --dictionary).")
@click.option("--paper", default="auto", show_default=True,
              type=click.Choice(["auto", *PAPERS], case_sensitive=False),
              help="Paper of every sheet; auto: A4 when everything fits on it, else A3.")
@click.option("--format", "fmt", default="pdf", show_default=True,
              type=click.Choice([*FORMATS, "both"], case_sensitive=False), help="Sheet file format.")
def targets(output, board, square, marker, dictionary, legacy_pattern, screen, plane_z, n_markers,
            marker_size, marker_dictionary, paper, fmt):
    """Write printable, true-size calibration targets: a ChArUco board and the screen's ArUco
    registration markers (PDF/SVG), with charuco.json and registration.json."""
    if screen is not None and plane_z is None:
        raise click.UsageError("--screen needs --plane-z (the z of the screen plane in metres)")
    if screen is None and (plane_z is not None or marker_size is not None or marker_dictionary is not None):
        raise click.UsageError("--plane-z, --marker-size and --marker-dictionary need --screen")
    from nearfield.targets import plan_targets   # matplotlib loads only when sheets are drawn
    sx, sy = parse_grid(board)
    desc = {"squares_x": sx, "squares_y": sy, "square_length": parse_length(square),
            "marker_length": parse_length(marker), "dictionary": dictionary, "legacy_pattern": legacy_pattern}
    plan = plan_targets(desc, screen=parse_screen(screen) if screen is not None else None, plane_z=plane_z,
                        n_markers=n_markers, marker_dictionary=marker_dictionary,
                        marker_size=parse_length(marker_size) if marker_size is not None else None, paper=paper)
    formats = FORMATS if fmt.lower() == "both" else (fmt.lower(),)
    for path, what in plan.write(output, formats):
        summary(f"{path}  {what}")
