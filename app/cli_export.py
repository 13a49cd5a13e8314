"""``nearfield export``: a model's far field as an IES LM-63-2019 or EULUMDAT file, or its
light as an IES TM-25-13 ray file.

Ray files (``--format tm25``): :func:`nearfield.sampling.model_rays` draws ``--rays`` equal-flux
rays on S from max(L̂, 0) (negative lobes clipped, flux renormalised, the clipped fraction
printed and written in the file's description), written by :func:`nearfield.tm25.write_tm25`;
the luminous column is calibrated as the tables are. The accuracy report bins the rays on
planes at 5× and 10× the opening and on the dataset's truth planes against the model's
irradiance (:func:`nearfield.sampling.ray_accuracy`), the rays' own noise beside it.


Computes the type C candela table with :func:`nearfield.photometry.candela_grid` and writes
it with :func:`nearfield.photometry.write_ies` / :func:`~nearfield.photometry.write_ldt`
(atomically), then prints the luminous flux, the peak intensity, the clipped fraction of
negative lobes, the symmetry written, the luminous conversion or calibration
(``--luminous-flux``, else the ``[photometry]`` table of the rig file of the dataset the
model came from), the accuracy of the table against the model's own irradiance
(:func:`nearfield.photometry.far_field_accuracy`: at 5× and 10× the luminous opening and on
that dataset's truth planes) and the time taken. The report beside the model (written by
``process``) also gives the coefficient noise that ``--symmetry auto`` tests against.
Bad values are the library's one-line ConfigError (the ``nearfield`` group prints
``error: …``, exit status 2). ``--json``: one object with the figures (docs/cli.md).

Formats are entries of :data:`FORMATS`: name → :class:`ExportFormat` (file suffix and the
function that writes the file and returns the lines to print), so a further format is one
more entry.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import click

from nearfield import io
from nearfield.errors import ConfigError, FormatError
from nearfield.figures import polar_intensity_figure
from nearfield.modelfile import load_model
from nearfield.photometry import (SYMMETRY_CHOICES, SYMMETRY_SIGMAS, angle_steps, candela_grid,
                                  far_field_accuracy, luminous_calibration, write_ies, write_ldt)

from .output import emit, json_option, output_options, summary

__all__ = ["export_command", "FORMATS", "ExportFormat", "ExportRequest", "model_context", "dataset_folder"]

CONTEXT = {"help_option_names": ["-h", "--help"], "max_content_width": 100}


@dataclass(frozen=True)
class ExportRequest:
    """What the command was asked for, handed to a format's writer.

    model_path, output: files; gamma_step, c_step: angle steps [deg] (as given);
    symmetry: one of :data:`nearfield.photometry.SYMMETRY_CHOICES`; luminous_flux: a measured
    flux [lm] to calibrate to, or None; accuracy: whether to compute the accuracy report;
    context: :func:`model_context` of the model (its report's noise and evaluation planes);
    rays, seed: number of rays and seed of a ray file.
    """

    model_path: Path
    output: Path
    gamma_step: str
    c_step: str
    symmetry: str
    luminous_flux: float | None
    accuracy: bool
    context: dict
    rays: int = 1_000_000
    seed: int = 0


@dataclass(frozen=True)
class ExportFormat:
    """suffix: the file suffix (lower case); export(model, request) writes the file and
    returns (the lines to print, the figures of ``export --json``: a dict)."""

    suffix: str
    export: Callable[[object, ExportRequest], tuple[list[str], dict]]


def dataset_folder(model_path: Path, model, rep: dict | None) -> Path | None:
    """The dataset the model was processed from: the report's ``dataset`` or the model
    header's, relative to the model's folder (as ``process`` writes it) or, for files that
    name it otherwise, as written; None when neither names a folder that exists."""
    names = [rep.get("dataset") if rep else None, (model.metadata or {}).get("dataset")]
    for name in names:
        if isinstance(name, str) and name:
            for base in (model_path.parent / name, Path(name)):
                if base.is_dir():
                    return base
    return None


def model_context(model_path: Path, model) -> dict:
    """What the files around ``model_path`` say that the export uses: from the process
    report beside it ``coefficient_std`` (the coefficient noise [W/m⁴] of an exact model, or
    None), ``noise_source`` (one line) and ``report`` (one line: ok, or why there is none);
    ``dataset`` (the folder the model came from, named by the report or the model header, or None),
    from that dataset
    ``planes`` (its truth planes: z, origin, pitch, shape, label) and ``calibration`` (the
    ``[photometry]`` table of its ``rig.toml``, :attr:`nearfield.rig.Rig.photometry`, or
    None) with ``calibration_source`` (one line)."""
    from nearfield.process.pipeline import report_status
    from nearfield.rig import read_rig
    rep, status = report_status(model_path)
    out = {"coefficient_std": None, "noise_source": "no process report", "planes": [], "report": status,
           "dataset": None,
           "calibration": None, "calibration_source": "none"}
    if rep is not None:
        noise = rep.get("noise") or {}
        std = noise.get("coefficient_std")
        if isinstance(std, (int, float)) and math.isfinite(std) and std >= 0 and model.kind == "exact":
            out["coefficient_std"] = float(std)
        out["noise_source"] = str(noise.get("source", "the report states no noise"))
    ds = dataset_folder(model_path, model, rep)
    out["dataset"] = ds
    if ds is None:
        return out
    f = ds / "dataset.json"
    if f.is_file():
        try:
            planes = (io.read_json(f).get("truth") or {}).get("planes") or []
        except FormatError:
            planes = []
        out["planes"] = [dict(p, label=f"dataset plane {k} (z = {p['z']:g} m)") for k, p in enumerate(planes)
                         if isinstance(p, dict) and all(key in p for key in ("z", "origin", "pitch", "shape"))]
    rig = ds / "rig.toml"
    if rig.is_file():
        try:
            out["calibration"] = read_rig(rig).photometry
            out["calibration_source"] = f"[photometry] of {rig}" if out["calibration"] else "none"
        except (ConfigError, FormatError) as e:
            out["calibration_source"] = f"none: {e}"
    return out


def _export_table(writer) -> Callable[[object, ExportRequest], tuple[list[str], dict]]:
    """The export of a type C candela table written by ``writer`` (IES or EULUMDAT)."""

    def export(model, req: ExportRequest) -> tuple[list[str], dict]:
        ctx = req.context
        grid = candela_grid(model, req.gamma_step, req.c_step, source=str(req.model_path),
                            symmetry=req.symmetry, coefficient_std=ctx["coefficient_std"],
                            luminous_flux=req.luminous_flux, calibration=ctx["calibration"])
        writer(req.output, grid)
        plot = polar_intensity_figure(grid, req.output.with_name(req.output.stem + "_plot.png"),
                                      title=req.output.name)
        origin = ("--luminous-flux" if req.luminous_flux is not None else ctx["calibration_source"])
        lines = [f"wrote {req.output}: {grid.lumens:.6g} lm, peak {grid.peak:.6g} cd, "
                 f"clipped fraction {grid.clipped_fraction:.3g}",
                 f"  polar diagram: {plot}",
                 f"  luminous conversion: {grid.conversion}",
                 f"  calibration: {origin}"]
        if req.symmetry == "auto":
            verdict = "the most symmetric form" if grid.symmetry != "none" else "no symmetric form"
            why = (f"{verdict} within {SYMMETRY_SIGMAS:g} sigma of the coefficient noise, "
                   f"{ctx['noise_source']}" if ctx["coefficient_std"] is not None else
                   f"full table: no coefficient noise known ({ctx['noise_source'] if ctx['report'] == 'ok' else ctx['report']})")
            lines.append(f"  symmetry: {grid.symmetry} ({why})")
        else:
            lines.append(f"  symmetry: {grid.symmetry} (as asked)")
        accuracy = []
        if req.accuracy:
            lines.append("  far field vs the model's irradiance (relative L2, luminous):")
            for a in far_field_accuracy(model, grid, planes=ctx["planes"]):
                lines.append(f"    {a.label:<34s} {a.distance:9.4g} m from the opening  {a.rel_l2:8.3g}")
                accuracy.append({"label": a.label, "distance_m": a.distance, "rel_l2": a.rel_l2})
        return lines, {"plot": plot, "lumens": grid.lumens, "peak_cd": grid.peak, "clipped_fraction": grid.clipped_fraction,
                       "symmetry": grid.symmetry, "conversion": grid.conversion, "calibration": origin,
                       "accuracy": accuracy if req.accuracy else None}

    return export


def _ray_planes(model, ctx: dict, multiples=(5.0, 10.0)) -> list[dict]:
    """Planes the ray file is checked on: ``multiples`` × the opening's largest side above S
    (the extent left to :func:`nearfield.sampling.ray_accuracy`: the rays' 1st–99th percentile
    square) and the truth planes of the model's dataset (their own cells)."""
    g = model.geometry
    (u0, u1), (v0, v1) = g.grid.support_box(model.basis.support)
    size = max(u1 - u0, v1 - v0)
    planes = [{"z": g.z_s + k * size, "label": f"{k:g} x opening"} for k in multiples]
    for pl in ctx["planes"]:
        (x0, y0), (px, py), (nx, ny) = pl["origin"], pl["pitch"], pl["shape"]
        planes.append({"z": float(pl["z"]), "extent": (x0, x0 + nx * px, y0, y0 + ny * py),
                       "bins": (int(nx), int(ny)), "label": pl["label"]})
    return planes


def _export_rays(model, req: ExportRequest) -> tuple[list[str], dict]:
    """TM-25 ray file: ``req.rays`` equal-flux rays from max(L̂, 0) (nearfield.sampling)."""
    from nearfield.sampling import model_rays, ray_accuracy
    from nearfield.tm25 import write_tm25
    ctx = req.context
    # a normalised model is sampled as the shift-invariant model with its coefficients (the same
    # L̂ = Σ L φ χ, so the same rays; LightFieldModel.rendering_model)
    rays, info = model_rays(model.rendering_model(), req.rays, seed=req.seed, source=str(req.model_path))
    calibration = {"luminous_flux": req.luminous_flux} if req.luminous_flux is not None else ctx["calibration"]
    conversion = "683 lm/W x Y of linear sRGB"
    if calibration is not None and rays.luminous_flux is not None:
        scale, conversion = luminous_calibration(model, calibration, info["flux_lm"], str(req.model_path))
        rays = dataclasses.replace(rays, luminous_flux=rays.luminous_flux * scale)
    clipped = info["clipped_fraction"]
    text = (f"nearfield export of {req.model_path.name}: {rays.n} equal-flux rays from max(L, 0) of the "
            f"light-field model (seed {req.seed}); clipped fraction of flux {clipped:.4g} "
            f"(negative lobes, flux renormalised); luminous column: {conversion}")
    write_tm25(req.output, rays, description=text, name=req.model_path.stem,
               rayfile_creator="nearfield", model_creator="nearfield light-field model")
    size = req.output.stat().st_size
    lines = [f"wrote {req.output}: {rays.n:,} rays, {rays.total_flux('W'):.6g} W"
             + (f", {rays.total_flux('lm'):.6g} lm" if rays.luminous_flux is not None else "")
             + f", clipped fraction {clipped:.3g} ± {info['clipped_fraction_se']:.1g}",
             f"  file {size:,} bytes = {size / req.model_path.stat().st_size:.3g} x the model file",
             f"  luminous conversion: {conversion}"]
    accuracy = []
    if req.accuracy:
        lines.append("  rays binned vs the model's irradiance (relative L2; the rays' own noise beside it):")
        planes = _ray_planes(model, ctx)
        for plane, a in zip(planes, ray_accuracy(model, rays, planes, source=str(req.model_path))["planes"]):
            lines.append(f"    {plane['label']:<34s} z = {plane['z']:8.4g} m  {a['rel_l2']:8.3g}  "
                         f"(ray noise {a['noise']:.3g})")
            accuracy.append({"label": plane["label"], "z_m": plane["z"], "rel_l2": a["rel_l2"],
                             "noise": a["noise"]})
    return lines, {"rays": rays.n, "flux_W": rays.total_flux("W"),
                   "lumens": rays.total_flux("lm") if rays.luminous_flux is not None else None,
                   "clipped_fraction": clipped, "clipped_fraction_se": info["clipped_fraction_se"],
                   "bytes": size, "conversion": conversion, "accuracy": accuracy if req.accuracy else None}


#: format name → how it is written
FORMATS: dict[str, ExportFormat] = {"ies": ExportFormat(".ies", _export_table(write_ies)),
                                    "ldt": ExportFormat(".ldt", _export_table(write_ldt)),
                                    "tm25": ExportFormat(".tm25ray", _export_rays)}


def _flux(value: str | None) -> float | None:
    if value is None:
        return None
    try:
        x = float(value)
    except ValueError:
        raise ConfigError(f"--luminous-flux {value!r}: expected a number of lumens") from None
    if not (math.isfinite(x) and x > 0):
        raise ConfigError(f"--luminous-flux {value!r}: expected a measured flux > 0 lm")
    return x


@click.command("export", context_settings=CONTEXT, epilog=(
    "Examples:\n\n\b\n"
    "  nearfield export sp_a/model.exr --format ies -o sp_a.ies\n"
    "  nearfield export sp_a/model.exr --format tm25 --rays 100000 -o sp_a.tm25ray --json"))
@output_options
@json_option
@click.argument("model", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--format", "fmt", required=True, metavar="|".join(FORMATS),
              help="ies: IES LM-63-2019; ldt: EULUMDAT; tm25: IES TM-25-13 ray file (.tm25ray).")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Output file.")
@click.option("--gamma-step", default="2.5", show_default=True,
              help="Vertical angle step [deg], dividing 90.")
@click.option("--c-step", default="5", show_default=True,
              help="Horizontal angle step [deg], dividing 360.")
@click.option("--symmetry", default="auto", show_default=True, metavar="|".join(SYMMETRY_CHOICES),
              help="Symmetric form of the table: auto (the most symmetric one within the noise "
                   "of the model's process report; full table without one), none, or a form.")
@click.option("--luminous-flux", default=None, metavar="LM",
              help="Measured luminous flux [lm] to calibrate the table to (default: the [photometry] "
                   "table of the dataset's rig.toml, else 683 lm/W x Y).")
@click.option("--accuracy/--no-accuracy", default=True, show_default=True,
              help="Compare the export with the model's irradiance and print it (IES/LDT: the far "
                   "field; TM-25: the rays binned on planes).")
@click.option("--rays", "n_rays", default=1_000_000, show_default=True, type=click.IntRange(min=1),
              help="tm25: number of equal-flux rays.")
@click.option("--seed", default=0, show_default=True, type=click.IntRange(0, 2 ** 63 - 1),
              help="tm25: seed of the ray sampling (same seed, same file).")
def export_command(model: Path, fmt: str, output: Path, gamma_step: str, c_step: str, symmetry: str,
                   luminous_flux: str | None, accuracy: bool, n_rays: int, seed: int) -> None:
    """Write MODEL's far-field photometry (type C, absolute) to an IES or EULUMDAT file, or
    its light as a TM-25 ray file (rays started on S, drawn as the Mitsuba emitter draws them)."""
    t0 = time.perf_counter()
    key = fmt.strip().lower()
    if key not in FORMATS:
        raise ConfigError(f"--format {fmt!r}: expected one of {', '.join(FORMATS)}")
    angle_steps(gamma_step, c_step)          # refuse bad steps before reading the model
    sym = symmetry.strip().lower()
    if sym not in SYMMETRY_CHOICES:
        raise ConfigError(f"--symmetry {symmetry!r}: expected one of {', '.join(SYMMETRY_CHOICES)}")
    flux = _flux(luminous_flux)
    spec = FORMATS[key]
    if output.suffix.lower() != spec.suffix:
        raise ConfigError(f"{output}: a {key} file is named *{spec.suffix}")
    if output.exists() and output.is_dir():
        raise ConfigError(f"{output}: is a folder, expected a file name")
    if not model.is_file():
        raise ConfigError(f"{model}: no such model file")
    lm = load_model(model)
    req = ExportRequest(model, output, gamma_step, c_step, sym, flux, accuracy, model_context(model, lm),
                        n_rays, seed)
    lines, figures = spec.export(lm, req)
    seconds = time.perf_counter() - t0
    summary("\n".join([*lines, f"  time {seconds:.2f} s"]))
    files = [output] + ([figures["plot"]] if figures.get("plot") else [])
    emit({"model": model, "format": key, "output": output, **figures, "seconds": seconds, "files": files})
