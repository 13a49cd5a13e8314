"""process: a dataset folder → one model file + a report (DESIGN §4–§6, §9).

Per image, the calibrated irradiance on the M cells through the printed filter:

* setup A: (pixels − mean dark frame) / exposure, divided by the sensor's angular response
  cos^a θ (θ from the filter centre to the pixel centre) when the manifest gives a ≠ 0;
* setup B: HDR merge of the brackets (dark-subtracted, hat-weighted, through the response),
  flat-field gain → screen radiance, undistortion + homography + area-correct resampling
  into the M cells, E = π·L/ρ (see :mod:`.calibration`, :mod:`.resample`).

Then, per position, the signed measurement E = (max⁺·E⁺ − max⁻·E⁻)/h² in float64 (split
pairs) or max⁺·E/h² (a non-negative dual), and by biorthogonality the exact coefficients
L_ijkl = E_ijkl (DESIGN §5); on request the shift-invariant ones Lᵃ = E/G(c_ij, centre_kl) or the
normalised ones Lⁿ = E/Ḡ_ijkl (Ḡ the measurement of a unit-radiance source through the same
filter and cell, :mod:`nearfield.normalisation`: exact for a constant radiance). ``process`` never reads
the dataset's ``truth`` or ``config`` blocks.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from nearfield import io
from nearfield.basis import get_basis
from nearfield.dataset import Dataset, load_dataset
from nearfield.dual import make_dual
from nearfield.errors import FormatError, NumericalError
from nearfield.filters import SplitFilter
from nearfield.errors import ConfigError
from nearfield.model import MODEL_KINDS, LightFieldModel
from nearfield.normalisation import DualSpec
from nearfield.modelfile import save_model, storage_loss
from nearfield.schema import Reader

from .setup_b import SetupBCalibration, manifest_block, optional_number

__all__ = ["process_dataset", "resolve_model_kind", "ProcessResult", "calibrated_images", "CalibratedImages",
           "coefficients_from_images",
           "report_summary", "pair_consistency", "read_report", "report_status", "report_path"]

#: Smallest calibrated irradiance a split image's peak may have: float32's smallest normal
#: number. A peak below it stores as 0 or as a subnormal in the float32 model (an exposure of
#: 1e308 s, subnormal pixels): such an image carries no measurement.
MIN_PEAK = float(np.finfo(np.float32).tiny)
#: Pair-consistency thresholds (see :func:`pair_consistency`). On the seven committed datasets
#: the relative residual ‖n − n̂‖/‖n‖ is 0.04–0.07 (led_cluster_B, a source reaching past the
#: grid: 0.22) and no single swap lowers it by more than 10 %; one swapped pair at a bright
#: position gives 0.2–0.96, which un-swapping that position brings back to ≤ 0.07.
SWAP_RESIDUAL = 0.15          # residual above which a single swapped pair is looked for
SWAP_GAIN = 0.5               # … and reported when un-swapping it at least halves the residual
INCONSISTENT_RESIDUAL = 0.5   # residual reported even without a single-position explanation
#: The whole-dataset ratio Σ max⁻E⁻ / Σ max⁺E⁺ is reported when outside the range a
#: non-negative source inside the grid can give (point sources, the extreme case) by more
#: than this factor either way.
RATIO_MARGIN = 1.25


@dataclass
class ProcessResult:
    model: LightFieldModel
    model_path: Path | None
    report: dict
    report_path: Path | None
    seconds: float
    input_bytes: int = 0
    extra: dict = field(default_factory=dict)


# --------------------------------------------------------------------------------------
# setup A
# --------------------------------------------------------------------------------------

def _dark_frames(ds: Dataset) -> np.ndarray | None:
    """(K, H, W, C) float64 stack of the dark frames the manifest lists, read once."""
    where = str(ds.root / "dataset.json")
    darks = Reader(ds.extra.get("calibration", {}), where, "calibration").list("dark", [])
    if not darks:
        return None
    frames = []
    for n, d in enumerate(darks):
        name = Reader(d, where, f"calibration.dark[{n}]").string("file")
        path = ds.root / name
        if ds.root.resolve() not in path.resolve().parents:
            raise FormatError(f"{where}: calibration.dark[{n}].file: {name!r} points outside the dataset folder")
        if not path.is_file():
            raise FormatError(f"{path}: dark frame listed in the manifest is missing")
        img = io.read_image(path)
        if img.dtype.kind == "f":
            io.check_finite(img, str(path))
        frames.append(_exposure_a(ds, img, path))
    if any(f.shape != frames[0].shape for f in frames):
        raise FormatError(f"{where}: calibration.dark: the dark frames differ in size")
    return np.stack(frames)


def _sensor_number(ds: Dataset, key: str, **kw) -> float | None:
    """sensor.<key> of the manifest: None when absent or null, else a checked number."""
    return optional_number(manifest_block(ds, "sensor"), key, None, **kw)   # setup B's rules


def _exposure_a(ds: Dataset, img: np.ndarray, path) -> np.ndarray:
    """Setup A pixels → radiometric exposure [J/m²], float64. Float pixels are that already;
    integer counts need the manifest's sensor.scale [J/m² per count] (and sensor.black_level
    [counts]): exposure = (counts − black_level)·scale. See :mod:`nearfield.dataset`."""
    scale = _sensor_number(ds, "scale", positive=True)
    if img.dtype.kind in "ui":
        if scale is None:
            units = (ds.extra.get("sensor") or {}).get("units", "J/m^2")
            raise FormatError(f"{path}: {img.dtype} pixel data, but the manifest describes float radiometric "
                              f"data (sensor.units {units!r}) and gives no sensor.scale (J/m² per count)")
        black = _sensor_number(ds, "black_level", minimum=0.0) or 0.0
        return (img.astype(np.float64) - black) * scale
    if scale is not None:
        raise FormatError(f"{path}: {img.dtype} pixel data, but the manifest gives sensor.scale = {scale:g} "
                          "J/m² per count, which is for integer counts")
    return img.astype(np.float64)


def _saturated_a(ds: Dataset, img: np.ndarray) -> int:
    """Pixels at or above sensor.saturation (counts for integer data, J/m² for float), and,
    for integer data, every pixel at the type's maximum (the ADC clipped it)."""
    sat = _sensor_number(ds, "saturation", positive=True)
    hit = img >= sat if sat else np.zeros(img.shape, bool)
    if img.dtype.kind in "ui":
        hit |= img == np.iinfo(img.dtype).max
    return int(np.count_nonzero(hit))


def _angular_correction(ds: Dataset, i: int, j: int) -> np.ndarray | None:
    a = _sensor_number(ds, "angular_exponent", minimum=0.0) or 0.0
    if a == 0.0:
        return None
    geo = ds.geometry
    s, t = geo.pixels.cell_centres(i, j)
    cu, cv = geo.grid.centre(i, j)
    S, T = np.meshgrid(s, t)
    cos = geo.d / np.sqrt(geo.d ** 2 + (S - cu) ** 2 + (T - cv) ** 2)
    return cos ** a


def _images_a(ds: Dataset, progress):
    """Yield ((i, j, sign), E (n_t, n_s, C) float64, stats) for setup A; with repeated dark
    frames or a shot-noise gain in the manifest, stats["variance"] of E from the sensor's
    noise model: var = signal/g + σ_dark² (signal units), over exposure²."""
    frames = _dark_frames(ds)
    dark = frames.mean(axis=0) if frames is not None else None
    # read + dark-current noise per pixel, from repeated dark frames
    sd = float(np.sqrt(np.mean(frames.var(axis=0, ddof=1)))) if frames is not None and len(frames) >= 2 else 0.0
    gain = _sensor_number(ds, "shot_noise_gain", minimum=0.0) or 0.0
    for n, e in enumerate(ds.images):
        raw = ds.read(e)
        stats = {"saturated": _saturated_a(ds, raw)}
        img = _exposure_a(ds, raw, ds.root / e.files[0])
        if dark is not None:
            if dark.shape != img.shape:
                raise FormatError(f"{ds.root / e.files[0]}: {img.shape} pixels but the dark frame has {dark.shape}")
            img = img - dark
        t = e.exposures[0]
        E = img / t
        if gain > 0 or sd > 0:
            var = (sd * sd + (np.maximum(img, 0.0) / gain if gain > 0 else 0.0)) / (t * t)
            stats["variance"] = var * np.ones_like(E)
        corr = _angular_correction(ds, *e.index)
        if corr is not None:
            E = E / corr[..., None]
            if "variance" in stats:
                stats["variance"] = stats["variance"] / corr[..., None] ** 2
        if progress:
            progress(n + 1, len(ds.images))
        yield (e.index[0], e.index[1], e.sign), E, stats


# --------------------------------------------------------------------------------------
# setup B
# --------------------------------------------------------------------------------------

class CalibratedImages:
    """The calibrated images of a dataset: iterating gives (i, j, sign), irradiance on the
    M cells, stats for every image; once iterated, :attr:`calibration` holds the summary
    of the camera calibration (setup B; empty for setup A)."""

    def __init__(self, ds: Dataset, progress=None):
        self.ds, self.progress = ds, progress
        self.calibration: dict = {}

    def __iter__(self):
        ds, progress = self.ds, self.progress
        if ds.setup == "A":
            yield from _images_a(ds, progress)
            return
        cal = SetupBCalibration.from_dataset(ds)
        for n, e in enumerate(ds.images):
            E, stats = cal.irradiance(e)
            if progress:
                progress(n + 1, len(ds.images))
            yield (e.index[0], e.index[1], e.sign), E, stats
        self.calibration = cal.summary()


def calibrated_images(ds: Dataset, progress=None) -> CalibratedImages:
    """Calibrated irradiance on the M cells for every image of ``ds`` (see
    :class:`CalibratedImages`)."""
    return CalibratedImages(ds, progress)


# --------------------------------------------------------------------------------------
# coefficients and report
# --------------------------------------------------------------------------------------

def coefficients_from_images(ds: Dataset, images: dict) -> np.ndarray:
    """(n_u, n_v, n_t, n_s, C) float64 signed measurements E_ijkl from calibrated images
    {(i, j, sign): E}: (max⁺E⁺ − max⁻E⁻)/h² for split pairs, max⁺E/h² otherwise."""
    geo = ds.geometry
    g, px = geo.grid, geo.pixels
    scales = np.asarray(ds.filter["scales"], np.float64)
    C = len(ds.channels)
    out = np.zeros((g.n_u, g.n_v, px.n_t, px.n_s, C))
    h2 = g.h_u * g.h_v
    for i in range(g.n_u):
        for j in range(g.n_v):
            sp, sn = scales[i, j]
            if ds.filter["split"]:
                out[i, j] = SplitFilter.combine(images[(i, j, "positive")], images[(i, j, "negative")],
                                                1.0, sp, sn) / h2
            else:
                out[i, j] = sp * np.asarray(images[(i, j, "signed")], np.float64) / h2
    if not np.all(np.isfinite(out)):
        raise NumericalError(f"{ds.root}: non-finite coefficients after combining the split images")
    return out


def _report(ds: Dataset, E: np.ndarray, stats: list[dict], calibration: dict, noise) -> dict:
    geo = ds.geometry
    g, px = geo.grid, geo.pixels
    energy = E.sum(axis=(2, 3)) * g.cell_area * px.cell_area          # (n_u, n_v, C) [W]
    total = energy.sum(axis=(0, 1))
    lum = energy.mean(axis=-1)
    border = np.zeros((g.n_u, g.n_v), bool)
    border[[0, -1], :] = True
    border[:, [0, -1]] = True
    tot_abs = float(np.abs(lum).sum())
    border_frac = float(np.abs(lum[border]).sum() / tot_abs) if tot_abs > 0 and g.n_u > 2 and g.n_v > 2 else 0.0
    neg = E < 0
    warnings = []
    if border_frac > 0.05:
        warnings.append(f"{border_frac:.1%} of the energy is in the grid's border measures: the grid may not "
                        "cover the source (enlarge it)")
    sat = int(sum(s.get("saturated", 0) for s in stats))
    if sat:
        warnings.append(f"{sat} saturated pixels")
    return {
        "dataset": str(ds.root), "setup": ds.setup, "channels": list(ds.channels),
        "grid": [g.n_u, g.n_v], "cells": [px.n_s, px.n_t],
        "flux_W": total.tolist(),
        "energy_per_measure_W": energy.tolist(),
        "negative_coefficients": {"fraction": float(neg.mean()),
                                  "magnitude_relative": float(-E[neg].sum() / max(np.abs(E).sum(), 1e-300))
                                  if neg.any() else 0.0},
        "border_energy_fraction": border_frac,
        "saturated_pixels": sat,
        "clipped_pixels": int(sum(s.get("clipped", 0) for s in stats)),
        "noise": noise,
        "calibration": calibration,
        "warnings": warnings,
    }


def report_summary(rep: dict) -> str:
    """A few human lines from a report."""
    flux = ", ".join(f"{x:.4g}" for x in rep["flux_W"])
    lines = [f"flux              {flux} W ({'/'.join(rep['channels'])})",
             f"negative coeffs   {rep['negative_coefficients']['fraction']:.1%} of them, "
             f"{rep['negative_coefficients']['magnitude_relative']:.2%} of Σ|L|",
             f"border energy     {rep['border_energy_fraction']:.2%}",
             f"saturated pixels  {rep['saturated_pixels']}"
             + (f" (and {rep['clipped_pixels']} no bracket exposed)" if rep['setup'] == "B" else "")]
    noise = rep.get("noise") or {}
    if noise.get("coefficient_std") is not None:
        rel = f", {noise['relative_rms']:.2%} of |L| (RMS, |L| ≥ 5 % max)" if noise.get("relative_rms") else ""
        lines.append(f"noise             median σ(L) ≈ {noise['coefficient_std']:.3g} W/m⁴{rel} ({noise['source']})")
    cal = rep.get("calibration") or {}
    if "reprojection_rms_px" in cal:
        layout = ""
        if cal.get("switched_views"):
            layout = (f"; {cal['switched_views']} views found only with the "
                      f"{'legacy' if cal['legacy_pattern'] else 'current'} ChArUco layout, not the board's own")
        lines.append(f"calibration       ChArUco reprojection RMS {cal['reprojection_rms_px']:.3f} px{layout}")
    resp = cal.get("response")
    if resp:
        lines.append(f"response          {resp['method']} from {resp['brackets']} brackets, residual "
                     f"{resp['residual_log_rms']:.2%} (RMS of ln signal across brackets)")
    if "homography_rms_px" in cal:
        lines.append(f"registration      homography RMS {cal['homography_rms_px']:.3f} px")
    for w in rep["warnings"]:
        lines.append(f"warning           {w}")
    return "\n".join(lines)


NO_NOISE_MODEL = {"coefficient_std": None,
                  "source": "no noise model: the manifest gives no shot-noise gain and fewer than two dark frames"}


def _noise_from_variances(ds: Dataset, E: np.ndarray, variances: dict) -> dict:
    """σ of every coefficient from per-cell variances of the split images:
    σ_L² = (max⁺²·σ⁺² + max⁻²·σ⁻²)/h⁴ (the same combination as the signal)."""
    g = ds.geometry.grid
    sc = np.asarray(ds.filter["scales"], np.float64)
    var = np.zeros_like(E)
    for i in range(g.n_u):
        for j in range(g.n_v):
            sp, sn = sc[i, j]
            if ds.filter["split"]:
                var[i, j] = sp ** 2 * variances[(i, j, "positive")] + sn ** 2 * variances[(i, j, "negative")]
            else:
                var[i, j] = sp ** 2 * variances[(i, j, "signed")]
    sig = np.sqrt(var) / (g.h_u * g.h_v)
    m = np.abs(E)
    keep = m >= 0.05 * m.max() if m.max() > 0 else np.zeros(m.shape, bool)
    rel = float(np.sqrt(np.mean((sig[keep] / m[keep]) ** 2))) if keep.any() else None
    return {"coefficient_std": float(np.median(sig)), "relative_rms": rel,
            "source": "shot + read noise model (shot_noise_gain, repeated dark frames), per cell"}


def dataset_reference(dataset_root, model_path) -> str:
    """The dataset folder as a POSIX path relative to the model file's folder ("." for the
    default DATASET/model.exr): the model and its report still find their dataset when
    both are moved together or read from another working folder."""
    return Path(os.path.relpath(Path(dataset_root).resolve(), Path(model_path).resolve().parent)).as_posix()


def resolve_model_kind(model_kind: str | None, shift_invariant: bool) -> str:
    """The model kind of ``model_kind`` (one of :data:`nearfield.model.MODEL_KINDS`, None for
    the default ``exact``) and the ``shift_invariant`` alias; a one-line ConfigError when the
    two disagree."""
    if model_kind is not None and model_kind not in MODEL_KINDS:
        raise ConfigError(f"--model-kind {model_kind!r}: expected one of {', '.join(MODEL_KINDS)}")
    if shift_invariant:
        if model_kind not in (None, "shift_invariant"):
            raise ConfigError(f"--shift-invariant (an alias of --model-kind shift_invariant) conflicts with "
                              f"--model-kind {model_kind}")
        return "shift_invariant"
    return model_kind or "exact"


def process_dataset(path, out_model=None, *, shift_invariant: bool = False, storage: str = "float32",
                    progress: Callable[[int, int], None] | None = None,
                    layout: str = "layers", model_kind: str | None = None) -> ProcessResult:
    """Calibrate every image of the dataset at ``path``, combine the split pairs into signed
    coefficients and write the model of ``model_kind`` (:data:`nearfield.model.MODEL_KINDS`,
    default ``exact``; ``shift_invariant=True`` is the same as ``model_kind="shift_invariant"``)
    (``out_model``, default ``<dataset>/model.exr``; ``layout``
    of :data:`nearfield.modelfile.LAYOUTS`, by default one EXR layer per measure so that image
    viewers list the measures by grid position) and
    ``report.json`` beside it. Nothing is written unless everything succeeded."""
    t0 = time.perf_counter()
    kind = resolve_model_kind(model_kind, shift_invariant)
    ds = load_dataset(path)
    out = Path(out_model) if out_model else ds.root / "model.exr"
    images, stats, nbytes, variances = {}, [], 0, {}
    digests: dict[str, list] = {}
    calibrated = calibrated_images(ds, progress)
    for key, E, st in calibrated:
        if not np.all(np.isfinite(E)):
            raise NumericalError(f"{ds.root}: image {key} has non-finite calibrated values")
        if key[2] != "signed":
            _check_signal(ds, key, E)
        if np.any(E):       # black images (a position the light misses: a pinhole off the beam) may repeat
            digests.setdefault(hashlib.sha256(np.ascontiguousarray(E).tobytes()).hexdigest(), []).append(key)
        images[key] = E
        if "variance" in st:
            variances[key] = st.pop("variance")
        stats.append(st)
    for e in ds.images:
        nbytes += sum((ds.root / f).stat().st_size for f in e.files)
    if not any(E.size and float(E.max()) > 0 for E in images.values()):
        raise FormatError(f"{ds.root}: no image holds a positive value after calibration: the dataset "
                          "recorded no light")
    E = coefficients_from_images(ds, images)
    if ds.filter.get("kind") == "pinhole":
        meta, dual = _pinhole_metadata(ds, out, kind)
    else:
        meta = {"dataset": dataset_reference(ds.root, out), "setup": ds.setup, "dual_kind": ds.filter["dual_kind"],
                "tolerance": ds.filter.get("tolerance"), "basis": ds.filter["basis"]}
        dual = DualSpec(ds.filter["dual_kind"], ds.filter.get("tolerance") or 1e-4, ds.filter.get("regularization", 0.0))
    model = LightFieldModel(ds.geometry, ds.filter["basis"], E, "exact", tuple(ds.channels), metadata=meta,
                            dual=dual).to_kind(kind)
    noise = _noise_from_variances(ds, E, variances) if variances else dict(NO_NOISE_MODEL)
    cal = {k: v for k, v in calibrated.calibration.items() if not k.startswith("_")}
    rep = _report(ds, E, stats, cal, noise)
    rep["dataset"] = meta["dataset"]
    rep["warnings"] += _identical_warnings(ds, digests)
    if ds.filter["split"]:
        cons = pair_consistency(ds, images)
        rep["pair_consistency"] = {k: v for k, v in cons.items() if k != "warnings"}
        rep["warnings"] += cons["warnings"]
    rep["model_kind"] = model.kind
    loss = storage_loss(model.coefficients, storage, model.channels, source=str(out))
    rep["storage"] = {k: v for k, v in loss.items() if not k.startswith("_")}
    if loss["zero_fraction"] or loss["subnormal_fraction"]:
        rep["warnings"].append(
            f"{storage} storage: {loss['zero_fraction']:.3%} of the non-zero coefficients are stored as 0 "
            f"and {loss['subnormal_fraction']:.3%} as subnormals (relative error up to "
            f"{loss['max_relative_error']:.3g}; at most {loss['max_error_relative_to_peak']:.3g} of "
            "the channel's peak)")
    if not np.any(loss["_data"]):
        raise NumericalError(f"{out}: every coefficient of the model would be stored as 0 "
                             f"(peak |L| = {float(np.max(np.abs(model.coefficients))):.3g}); nothing written")
    io.dumps(rep)      # the report must serialise (finite numbers) before anything is written
    save_model(model, out, storage=storage, loss=loss, layout=layout)
    # the report names the model file it describes by content, so that a report left from an
    # earlier run (a kill between the two writes) is recognised as stale (read_report)
    rep["model_file"] = out.name
    rep["model_sha256"] = io.sha256_file(out)
    rpath = report_path(out)
    io.write_json(rpath, rep)
    return ProcessResult(model, out, rep, rpath, time.perf_counter() - t0, nbytes)


def _pinhole_metadata(ds: Dataset, out: Path, kind: str) -> tuple[dict, None]:
    """Model metadata of a pinhole (point-sampling) dataset, and its dual (none).

    Image ij through a hole of area A_hole = a²·h_u·h_v at c_ij records, at cell kl,
    E_kl = ∫_hole ∫_χ/A G·L ≈ A_hole·G(c_ij, x_kl)·L(c_ij, x_kl); with the manifest's scales
    1/a² the measurement is E_ijkl = E_kl/A_hole ≈ G·L, so the ``shift_invariant`` coefficients
    E_ijkl/G(c_ij, centre_kl) are the point samples L(c_ij, centre_kl) and
    L̂ = Σ L_ijkl φ_ij χ_kl interpolates them on S (tent: bilinear between the centres; box:
    the nearest centre), piecewise constant over each pixel on M. The ``exact`` kind
    interpolates G·L instead and divides by G pointwise. The ``normalised`` kind needs a dual
    basis (Ḡ = ∫ φ̃ χ̃ G), which a pinhole acquisition has none of: refused."""
    if kind == "normalised":
        raise ConfigError(f"{ds.root}: --model-kind normalised needs the printed dual basis; this dataset is "
                          "a pinhole acquisition (filter.kind = \"pinhole\"): use shift_invariant (point samples "
                          "of L) or exact")
    meta = {"dataset": dataset_reference(ds.root, out), "setup": ds.setup, "basis": ds.filter["basis"],
            "filter_kind": "pinhole", "aperture": ds.filter["aperture"]}
    return meta, None


# --------------------------------------------------------------------------------------
# garbage checks
# --------------------------------------------------------------------------------------

def _check_signal(ds: Dataset, key, E: np.ndarray) -> None:
    """A split image is a photograph through a non-negative filter of a non-negative source.
    It may be all zero (that part of the filter saw no light: a small source, a border
    position; a dataset of nothing but zeros is refused as an all-zero model), but not
    negative everywhere, and a positive peak must be one float32 can hold (≥ MIN_PEAK)."""
    e = ds.entry(*key)
    where = ds.root / e.files[0]
    peak = float(E.max()) if E.size else 0.0
    if peak == 0.0 and (not E.size or float(E.min()) == 0.0):
        return
    if not peak > 0:
        raise FormatError(f"{where}: {key[2]} image of position ({key[0]}, {key[1]}) holds no positive "
                          f"value after calibration (max {peak:.3g}): a photograph through a split filter "
                          "cannot be negative everywhere")
    if peak < MIN_PEAK:
        raise FormatError(f"{where}: {key[2]} image of position ({key[0]}, {key[1]}) peaks at {peak:.3g} W/m² "
                          f"after calibration (exposure {e.exposures[0]:g} s), below float32's smallest "
                          f"normal number {MIN_PEAK:.3g}: its values underflow to zero")


def _identical_warnings(ds: Dataset, digests: dict) -> list[str]:
    """Two photographs of a lit source through different filters are never equal pixel for pixel."""
    groups = [keys for keys in digests.values() if len(keys) > 1]
    if not groups:
        return []
    n = len(ds.images)
    if len(groups) == 1 and len(groups[0]) == n:
        return [f"all {n} images are identical after calibration (the same file copied to every entry?)"]
    names = ["; ".join(ds.entry(*k).files[0] for k in g) for g in groups[:3]]
    more = f" and {len(groups) - 3} more groups" if len(groups) > 3 else ""
    return [f"{sum(map(len, groups))} images are identical after calibration in {len(groups)} groups "
            f"({' | '.join(names)}{more}): the same photograph listed twice?"]


def _split_matrices(ds: Dataset, n: int, samples_per_h: int = 400):
    """1D (n, n) matrices P[i, k] = ⟨max(φ̃_i, 0), φ_k⟩ and N[i, k] = ⟨max(−φ̃_i, 0), φ_k⟩ of
    the dataset's dual (unit grid, midpoint rule on samples_per_h points per h: ~1e-5)."""
    b = get_basis(ds.filter["basis"])
    d = make_dual(b, ds.filter["dual_kind"], n, tolerance=ds.filter["tolerance"])
    ext = d.support + b.support
    m = int((2 * ext + n - 1) * samples_per_h)
    x = -ext + (np.arange(m) + 0.5) * ((2 * ext + n - 1) / m)
    dx = (2 * ext + n - 1) / m
    phi = np.stack([b.value(x - k) for k in range(n)])               # (n, m)
    f = np.stack([d.value(x - i, i if d.kind == "finite_grid" else 0) for i in range(n)])
    P = (np.maximum(f, 0.0) @ phi.T) * dx
    N = (np.maximum(-f, 0.0) @ phi.T) * dx
    return P, N, x, f


def pair_consistency(ds: Dataset, images: dict) -> dict:
    """Do the negative images fit the positive ones? Per position ij, p_ij = max⁺ΣE⁺ and
    n_ij = max⁻ΣE⁻ (summed over cells and channels) are the non-negative source seen through
    the positive and negative parts of φ̃_ij; s = p − n are its coefficients (biorthogonality),
    so μ ≈ Σ s_kl φ_kl and the negative energies follow from the positive ones:
    n̂_ij = Σ_kl s_kl (P_ik N_jl + N_ik P_jl), the 2D negative part of φ̃_i(u)φ̃_j(v) being
    φ̃_i⁺φ̃_j⁻ + φ̃_i⁻φ̃_j⁺ (:func:`_split_matrices`). A swapped pair at ij maps (p, n) to
    (n·max⁺/max⁻, p·max⁻/max⁺) and breaks n ≈ n̂; a position whose un-swapping cuts the relative
    residual ‖n − n̂‖/‖n‖ by SWAP_GAIN is reported. Also the whole-dataset ratio Σn/Σp against
    the range [min, max] over u, v in the grid (≥ one h inside its outer positions) of the
    point-source ratio
    (P(u)N(v) + N(u)P(v))/(P(u)P(v) + N(u)N(v)), P(u) = Σ_i max(φ̃_i(u), 0), N likewise:
    every non-negative source inside the grid gives a ratio in that range."""
    g = ds.geometry.grid
    sc = np.asarray(ds.filter["scales"], np.float64)
    p = np.zeros((g.n_u, g.n_v))
    n = np.zeros_like(p)
    for i in range(g.n_u):
        for j in range(g.n_v):
            p[i, j] = sc[i, j, 0] * float(np.sum(images[(i, j, "positive")]))
            n[i, j] = sc[i, j, 1] * float(np.sum(images[(i, j, "negative")]))
    Pu, Nu, xu, fu = _split_matrices(ds, g.n_u)
    Pv, Nv, xv, fv = (Pu, Nu, xu, fu) if g.n_v == g.n_u else _split_matrices(ds, g.n_v)

    def residual(p, n):
        s = p - n
        nh = Pu @ s @ Nv.T + Nu @ s @ Pv.T
        return float(np.linalg.norm(n - nh) / max(np.linalg.norm(n), 1e-300))

    def band(x, f, m):
        # points at least one h inside the outer positions (a source nearer the grid's edge is
        # reported by the border-energy warning); the positions' own cells when it has < 3
        inside = (x >= 1) & (x <= m - 2) if m >= 3 else (x >= -0.5) & (x <= m - 0.5)
        return np.maximum(f, 0).sum(0)[inside], np.maximum(-f, 0).sum(0)[inside]

    PU, NU = band(xu, fu, g.n_u)
    PV, NV = band(xv, fv, g.n_v)
    R = (PU[:, None] * NV[None] + NU[:, None] * PV[None]) / (PU[:, None] * PV[None] + NU[:, None] * NV[None])
    lo, hi = (float(R.min()), float(R.max())) if R.size and np.all(np.isfinite(R)) else (None, None)
    with np.errstate(all="ignore"):
        ratio = float(n.sum() / p.sum())
    if not (math.isfinite(ratio) and p.sum() > 0):
        ratio = None                                    # no positive energy: nothing to compare
    r0 = residual(p, n)
    warnings, suspects = [], []
    if r0 > SWAP_RESIDUAL:
        f = sc[..., 1] / sc[..., 0]
        for i in range(g.n_u):
            for j in range(g.n_v):
                p2, n2 = p.copy(), n.copy()
                p2[i, j], n2[i, j] = n[i, j] / f[i, j], p[i, j] * f[i, j]
                r = residual(p2, n2)
                if r < SWAP_GAIN * r0:
                    suspects.append(([i, j], r))
    for (i, j), r in sorted(suspects, key=lambda t: t[1])[:3]:
        e = ds.entry(i, j, "positive")
        warnings.append(f"position ({i}, {j}) looks like a swapped positive/negative pair ({e.files[0]}): its "
                        f"negative image does not fit the positive images (residual {r0:.2f} of the negative "
                        f"energy, {r:.2f} with the pair swapped)")
    if not suspects and r0 > INCONSISTENT_RESIDUAL:
        warnings.append(f"the negative images do not fit the positive ones: they differ from what the positive "
                        f"images predict by {r0:.0%} of their energy (mislabelled images?)")
    if None not in (lo, ratio) and not lo / RATIO_MARGIN <= ratio <= hi * RATIO_MARGIN:
        warnings.append(f"the scaled negative images carry {ratio:.3g} × the energy of the positive ones; a "
                        f"source inside the grid gives {lo:.3g}…{hi:.3g} through these filters "
                        "(swapped or mislabelled signs?)")
    return {"negative_to_positive": ratio, "expected_range": None if lo is None else [lo, hi], "residual": r0,
            "suspected_swaps": [s[0] for s in suspects], "warnings": warnings}


# --------------------------------------------------------------------------------------
# model ↔ report
# --------------------------------------------------------------------------------------

def report_path(model_path) -> Path:
    """Where ``process`` writes the report of a model file: ``<stem>.report.json`` beside it."""
    model_path = Path(model_path)
    return model_path.with_name(model_path.stem + ".report.json")


def report_status(model_path) -> tuple[dict | None, str]:
    """(report, status) of the report beside ``model_path``: the report only when its
    ``model_sha256`` is the model file's content hash; status is "ok" or one line saying
    why there is none (absent, unreadable, written for another model file)."""
    model_path = Path(model_path)
    rpath = report_path(model_path)
    if not rpath.is_file():
        return None, f"{rpath}: no report beside the model"
    try:
        rep = io.read_json(rpath)
    except FormatError as e:
        return None, f"{e}"
    want = rep.get("model_sha256")
    if not isinstance(want, str):
        return None, f"{rpath}: the report records no model_sha256, so it cannot be matched to {model_path.name}"
    if not model_path.is_file():
        return None, f"{model_path}: model file not found"
    if io.sha256_file(model_path) != want:
        return None, (f"{rpath}: stale report: it was written for another {model_path.name} (model_sha256 "
                      "differs from the file's); rerun process")
    return rep, "ok"


def read_report(model_path) -> dict | None:
    """The report of ``model_path`` when it belongs to that very file, else None
    (see :func:`report_status` for the reason)."""
    return report_status(model_path)[0]


def _jsonable(x):
    return json.loads(io.dumps(x))
