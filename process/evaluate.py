"""evaluate: a model's irradiance on a plane, and its error against the truth (DESIGN §10).

The plane is parallel to S at z = ``distance`` in the model's source frame, facing the source, a
square of ``size`` metres sampled at ``resolution``² cell centres; with a truth dataset the
plane, extent and sampling are the truth plane's own (the one at that z), and the error is
the relative L2 norm ‖E_model − E_true‖₂ / ‖E_true‖₂ over all cells and channels.

A truth plane is either the irradiance at its cell centres or, where it was binned from rays
(``"sampling": "cell mean"``: a ray set's, or a light-traced one), the mean over each cell.
Against a cell mean the model is averaged over the cell too, at the 2 × 2 Gauss–Legendre
points (exact for any bicubic variation within a cell): a point value differs from the cell
mean by ≈ (p²/24)·∇²E, which on the flashlight's 0.5 m plane is as large as the model's error.

Orientation. An evaluation's arrays are indexed [row, column]: column k runs along the
plane's column axis a, row l along its row axis b, row 0 at the smallest b; a plane z = Z
has a = +x, b = +y (row 0 the smallest y, as the dataset's truth planes). Every file
:func:`write_evaluation` writes keeps that order with row 0 at the top (EXR, PNG preview
and figure alike): the picture is the plane **as seen from the source** (looking along −n,
n the plane's normal facing the source: a to the right, b downwards, a × b = −n), which is
also what tev/hdrview show of the EXR. The EXR headers carry the plane's geometry and
units (``docs/formats.md``, *Evaluation images*).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nearfield import figures, io
from nearfield.dataset import TRUTH_CELL_MEAN, load_dataset
from nearfield.errors import ConfigError, FormatError
from nearfield.geometry import check_length
from nearfield.metrics import plane_relative_l2
from nearfield.model import LightFieldModel

__all__ = ["PlaneEvaluation", "evaluate_plane", "evaluate_like", "evaluate_tilted", "plane_frame", "truth_plane",
           "relative_l2", "write_evaluation"]


@dataclass
class PlaneEvaluation:
    z: float
    origin: tuple[float, float]       # centre of cell (0, 0) [m]
    pitch: tuple[float, float]
    irradiance: np.ndarray            # (n_y, n_x, C) model irradiance [W/m²], row 0 at the smallest y
    truth: np.ndarray | None = None
    truth_noise: float | None = None
    rel_l2: float | None = None
    #: the plane's frame in the source frame: ``origin`` and ``pitch`` are along the column
    #: axis a and the row axis b, measured from ``centre`` (the point of plane coordinates
    #: (0, 0)); n is the unit normal facing the source. A plane z = Z: centre (0, 0, Z),
    #: a = +x, b = +y, n = −z.
    column_axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    row_axis: tuple[float, float, float] = (0.0, 1.0, 0.0)
    normal: tuple[float, float, float] = (0.0, 0.0, -1.0)
    centre: tuple[float, float, float] | None = None
    #: the irradiance is each cell's mean (the truth plane's sampling), not its centre value
    cell_mean: bool = False

    @property
    def error(self) -> np.ndarray | None:
        return None if self.truth is None else self.irradiance - self.truth

    @property
    def first_cell(self) -> np.ndarray:
        """(x, y, z) [m] of the centre of cell (0, 0) in the source frame."""
        c = np.array([0.0, 0.0, self.z]) if self.centre is None else np.asarray(self.centre, np.float64)
        return c + self.origin[0] * np.asarray(self.column_axis) + self.origin[1] * np.asarray(self.row_axis)

    def attributes(self, quantity: str = "irradiance") -> dict:
        """EXR header attributes of one of its images (``quantity``: ``irradiance``,
        ``irradiance_truth`` or ``irradiance_error``, the signed model − truth): the plane's
        geometry [m] in the model's source frame (its pose not applied), the unit, the
        row order, and for the model and error images the relative L2 error and the truth's
        noise when known (``docs/formats.md``, *Evaluation images*)."""
        a = {"nearfield:quantity": quantity, "nearfield:unit": "W/m^2", "nearfield:frame": "source",
             "nearfield:plane_z": float(self.z), "nearfield:plane_origin": self.first_cell,
             "nearfield:plane_pitch": tuple(float(p) for p in self.pitch),
             "nearfield:plane_column_axis": tuple(float(v) for v in self.column_axis),
             "nearfield:plane_row_axis": tuple(float(v) for v in self.row_axis),
             "nearfield:plane_normal": tuple(float(v) for v in self.normal),
             "nearfield:row_order": "row 0 at the top, the smallest coordinate along the row axis "
                                    "(the plane seen from the source)"}
        if quantity != "irradiance_truth" and self.rel_l2 is not None:
            a["nearfield:rel_l2"] = float(self.rel_l2)
        if self.truth_noise is not None:
            a["nearfield:truth_noise"] = float(self.truth_noise)
        if self.cell_mean:
            a["nearfield:plane_sampling"] = "cell mean (the model averaged over each cell, as its truth)"
        return a


def relative_l2(estimate: np.ndarray, truth: np.ndarray) -> float:
    """The plane error :func:`nearfield.metrics.plane_relative_l2` (every channel, every
    cell); a truth that is zero on the whole plane is a one-line error."""
    if not np.any(np.asarray(truth)):
        raise ConfigError("the truth irradiance is zero on this plane: relative error undefined")
    return plane_relative_l2(estimate, truth)


def truth_plane(dataset, z: float, tol: float = 1e-6):
    """(plane record, truth image) of a dataset's truth plane at z."""
    from nearfield.schema import Reader
    ds = load_dataset(dataset)
    if not ds.truth:
        raise FormatError(f"{ds.root}: the dataset has no truth section")
    source = str(ds.root / "dataset.json")
    planes = Reader(ds.truth, source, "truth").list("planes", [])
    zs = []
    for n, p in enumerate(planes):
        r = Reader(p, source, f"truth.planes[{n}]")
        zs.append(r.number("z"))
        if abs(zs[-1] - z) > tol * max(1.0, abs(z)):
            continue
        rec = dict(p)
        rec["origin"] = tuple(r.array("origin", (2,)))
        pitch = r.array("pitch", (2,))
        if not np.all(pitch > 0):
            r.fail("pitch", f"must be positive, got {pitch.tolist()}")
        rec["pitch"] = tuple(pitch)
        shape = r.list("shape")
        if len(shape) != 2 or not all(isinstance(k, int) and not isinstance(k, bool) and k >= 1
                                      for k in shape):
            r.fail("shape", f"expected [n_y, n_x] positive integers, got {shape!r}")
        rec["shape"] = tuple(shape)
        rec["noise"] = None if r.raw("noise", None) is None else r.number("noise", minimum=0.0)
        name = r.string("file")
        path = (ds.root / name).resolve()
        if ds.root.resolve() not in path.parents:
            r.fail("file", f"{name!r} points outside the dataset folder")
        img = io.read_image(ds.root / name)
        io.check_finite(img, str(ds.root / name))
        if img.shape[:2] != tuple(shape):
            raise FormatError(f"{ds.root / name}: {img.shape[1]}×{img.shape[0]} pixels, the manifest "
                              f"says {shape[1]}×{shape[0]}")
        return rec, img.astype(np.float64)
    have = ", ".join(f"{v:g}" for v in zs)
    raise ConfigError(f"{ds.root}: no truth plane at z = {z:g} m (it has z = {have})")


#: bytes per evaluated cell: its point and normal (float64 xyz), the irradiance (float64 RGB),
#: the meshgrid and stacking temporaries, the float32 and PNG copies written
CELL_BYTES = 160


def _check_cells(where: str, n_x: int, n_y: int) -> None:
    from nearfield.limits import check_memory
    check_memory(f"{where}: {n_x}×{n_y} cells", float(n_x) * n_y * CELL_BYTES)


def _grid_points(origin, pitch, shape, z):
    xs = origin[0] + np.arange(shape[0]) * pitch[0]
    ys = origin[1] + np.arange(shape[1]) * pitch[1]
    X, Y = np.meshgrid(xs, ys)
    return np.stack([X, Y, np.full_like(X, z)], axis=-1)


#: offsets of the 2 × 2 Gauss–Legendre points of a cell from its centre, in pitches
CELL_NODES = (-0.5 / math.sqrt(3.0), 0.5 / math.sqrt(3.0))


def _is_cell_mean(rec: dict) -> bool:
    """Whether a truth plane's values are cell means: its ``sampling`` says so, or, in a
    dataset written before that key, its method or quantity does (light-traced planes, ray
    sets binned over each cell)."""
    return (rec.get("sampling") == TRUTH_CELL_MEAN or rec.get("method") == "light tracing, cell means"
            or "(cell mean)" in str(rec.get("quantity", "")))


def _plane_irradiance(model, origin, pitch, shape, z, cell_mean: bool) -> np.ndarray:
    """The model's irradiance on a wall facing the source at the cells' centres, or each
    cell's mean (the average over its 2 × 2 Gauss–Legendre points)."""
    normal = np.array([0.0, 0.0, -1.0])
    if not cell_mean:
        return model.irradiance(_grid_points(origin, pitch, shape, z), normal)
    out = None
    for dx in CELL_NODES:
        for dy in CELL_NODES:
            at = (origin[0] + dx * pitch[0], origin[1] + dy * pitch[1])
            e = model.irradiance(_grid_points(at, pitch, shape, z), normal)
            out = e if out is None else out + e
    return 0.25 * out


def plane_frame(normal) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(a, b, n): orthonormal axes of a plane whose unit normal n faces the source
    (n_z < 0); a, b span the plane, a ≈ +x, b = a × n (so a × b = −n: seen from the source,
    a points right and b down, as in :func:`evaluate_plane`'s images; n = −z gives a = +x,
    b = +y)."""
    n = np.asarray(normal, np.float64)
    if n.shape != (3,) or not np.all(np.isfinite(n)) or np.linalg.norm(n) == 0:
        raise ConfigError(f"--normal {normal!r}: expected three finite numbers, not all zero")
    n = n / np.linalg.norm(n)
    if n[2] >= 0:
        raise ConfigError(f"--normal {tuple(normal)}: the plane must face the source (a negative z component)")
    a = np.array([1.0, 0.0, 0.0]) - n[0] * n
    if np.linalg.norm(a) < 1e-6:
        a = np.array([0.0, 1.0, 0.0]) - n[1] * n
    a /= np.linalg.norm(a)
    return a, np.cross(a, n), n


def evaluate_tilted(model: LightFieldModel, centre, normal, *, size: float, resolution: int = 64
                    ) -> PlaneEvaluation:
    """Irradiance on a plane of any pose: centre (x, y, z) [m], unit normal facing the source;
    a size × size square sampled at resolution² cell centres (row 0 at the smallest b;
    axes from :func:`plane_frame`)."""
    a, b, n = plane_frame(normal)
    c = np.asarray(centre, np.float64)
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise ConfigError(f"--centre {centre!r}: expected x, y, z")
    if not size > 0 or resolution < 1:
        raise ConfigError(f"--size must be > 0 and --resolution ≥ 1, got {size}, {resolution}")
    _check_cells(f"--resolution {resolution}", resolution, resolution)
    check_length("--size", size, what="the evaluation")
    check_length("--distance", float(np.max(np.abs(c))), signed=True, what="the evaluation")
    t = (np.arange(resolution) + 0.5) / resolution * size - 0.5 * size
    A, B = np.meshgrid(t, t)
    pts = c + A[..., None] * a + B[..., None] * b
    E = model.irradiance(pts, n)
    return PlaneEvaluation(float(c[2]), (float(t[0]), float(t[0])), (size / resolution,) * 2, E,
                           column_axis=tuple(a), row_axis=tuple(b), normal=tuple(n), centre=tuple(c))


def evaluate_plane(model: LightFieldModel, distance: float, *, size: float | None = None,
                   resolution: int = 64, centre=(0.0, 0.0), truth=None) -> PlaneEvaluation:
    """Model irradiance on the plane z = ``distance`` facing the source (and the error against
    ``truth``, a dataset folder with a truth plane at that z)."""
    z = float(distance)
    check_length("--distance", z, signed=True, what="the evaluation")
    if not np.isfinite(z) or z <= model.geometry.z_s:
        raise ConfigError(f"--distance {distance!r}: the plane must lie beyond S (z_s = {model.geometry.z_s} m)")
    tr = noise = None
    cell_mean = False
    if truth is not None:
        rec, tr = truth_plane(truth, z)
        origin, pitch, shape = tuple(rec["origin"]), tuple(rec["pitch"]), tuple(rec["shape"])
        noise = rec.get("noise")
        cell_mean = _is_cell_mean(rec)
    else:
        if resolution < 1:
            raise ConfigError(f"--resolution must be ≥ 1, got {resolution}")
        _check_cells(f"--resolution {resolution}", resolution, resolution)
        if size is None:
            g = model.geometry.grid
            size = 2 * max(abs(g.u0), abs(g.v0)) + 2 * (z - model.geometry.z_s)   # a ±45° field
        if not size > 0:
            raise ConfigError(f"--size must be > 0, got {size}")
        check_length("--size", size, what="the evaluation")
        pitch = (size / resolution, size / resolution)
        origin = (centre[0] - 0.5 * size + 0.5 * pitch[0], centre[1] - 0.5 * size + 0.5 * pitch[1])
        shape = (resolution, resolution)
    E = _plane_irradiance(model, origin, pitch, shape, z, cell_mean)      # a wall facing the source
    ev = PlaneEvaluation(z, origin, pitch, E, tr, noise, cell_mean=cell_mean)
    if tr is not None:
        if tr.shape != E.shape:
            raise FormatError(f"truth plane at z = {z:g} has {tr.shape}, the model gives {E.shape}")
        ev.rel_l2 = relative_l2(E, tr)
    return ev


def evaluate_like(model: LightFieldModel, ev: PlaneEvaluation) -> PlaneEvaluation:
    """``model`` on the cells of ``ev`` (same plane, grid, truth and truth noise, its error
    against that truth): a second model judged on a truth plane already read, without
    reading the dataset again."""
    shape = (ev.irradiance.shape[1], ev.irradiance.shape[0])   # _grid_points' (n_x, n_y)
    E = _plane_irradiance(model, ev.origin, ev.pitch, shape, ev.z, ev.cell_mean)
    out = PlaneEvaluation(ev.z, ev.origin, ev.pitch, E, ev.truth, ev.truth_noise, column_axis=ev.column_axis,
                          row_axis=ev.row_axis, normal=ev.normal, centre=ev.centre, cell_mean=ev.cell_mean)
    if ev.truth is not None:
        out.rel_l2 = relative_l2(E, ev.truth)
    return out


def _axis_labels(ev: PlaneEvaluation) -> tuple[str, str]:
    if ev.centre is None:
        return "x [m]", "y [m]"
    return ("a [m] (plane axis, ≈ +x)", "b [m] (plane axis a × n)")


def write_evaluation(ev: PlaneEvaluation, out: Path, *, plots: bool = True) -> list[Path]:
    """Write an evaluation beside ``out`` (an .exr); returns the files in this order:

    * ``out`` (model irradiance, float32, W/m²) and ``NAME.png``, its preview;
    * with ``plots``: ``NAME_plot.png``, the irradiance map with metre axes and a colour bar;
    * with truth: ``NAME_truth.exr`` + ``NAME_truth.png``, ``NAME_error.exr`` (signed,
      model − truth) + ``NAME_error.png`` (diverging map centred on zero, ±max |error|), and
      with ``plots`` ``NAME_error_plot.png`` (the same with axes and a colour bar in W/m²
      and in % of the truth's peak).

    Previews are :func:`nearfield.figures.write_preview` at the exposure that maps the peak
    (the truth's when there is one, so model and truth share a scale) to 1, upsampled to a
    readable size; every file has row 0 at the top (module docstring). The EXRs carry
    :meth:`PlaneEvaluation.attributes`. Everything is checked before the first file is
    written; each file is written atomically."""
    out = Path(out)
    if out.suffix.lower() != ".exr":
        raise ConfigError(f"{out}: the output image must be an .exr (a .png is written beside it)")
    for name, a in (("irradiance", ev.irradiance), ("truth", ev.truth)):
        if a is not None:
            io.check_finite(a, f"{out}: {name}")
    with np.errstate(over="ignore"):
        if np.max(np.abs(ev.irradiance)) >= np.finfo(np.float32).max or (
                ev.truth is not None and np.max(np.abs(ev.truth)) >= np.finfo(np.float32).max):
            raise FormatError(f"{out}: irradiance beyond float32's range (≥ 3.4e38 W/m²)")

    def beside(suffix: str) -> Path:
        return out.with_name(out.stem + suffix)
    peak = float(ev.truth.max() if ev.truth is not None else ev.irradiance.max())
    exposure = -float(np.log2(peak)) if peak > 0 else 0.0
    labels = _axis_labels(ev)
    io.write_image(out, ev.irradiance.astype(np.float32), attributes=ev.attributes("irradiance"),
                   channel_names=_channel_names(ev.irradiance))
    files = [out, figures.write_preview(out.with_suffix(".png"), ev.irradiance, exposure)]
    if plots:
        files.append(figures.irradiance_figure(ev.irradiance, ev.origin, ev.pitch, beside("_plot.png"),
                                               title=f"model irradiance, plane z = {ev.z:g} m", axis_labels=labels))
    if ev.truth is not None:
        t, e = beside("_truth.exr"), beside("_error.exr")
        io.write_image(t, ev.truth.astype(np.float32), attributes=ev.attributes("irradiance_truth"),
                       channel_names=_channel_names(ev.truth))
        files += [t, figures.write_preview(beside("_truth.png"), ev.truth, exposure)]
        err = ev.error
        io.write_image(e, err.astype(np.float32), attributes=ev.attributes("irradiance_error"),
                       channel_names=_channel_names(err))
        files += [e, figures.write_signed_preview(beside("_error.png"), err)]
        if plots:
            rel = "" if ev.rel_l2 is None else f", relative L2 {ev.rel_l2:.2%}"
            files.append(figures.signed_error_figure(
                err, ev.origin, ev.pitch, beside("_error_plot.png"), axis_labels=labels,
                reference=float(figures.luminance(ev.truth).max()),
                title=f"error, plane z = {ev.z:g} m{rel}"))
    return files


def _channel_names(a: np.ndarray) -> tuple[str, ...] | None:
    """EXR channel names of an evaluation image: R, G, B (an RGB model) or Y (one channel)."""
    c = a.shape[-1] if a.ndim == 3 else 1
    return {1: ("Y",), 3: ("R", "G", "B")}.get(c)
