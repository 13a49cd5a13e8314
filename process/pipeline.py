"""process: a dataset folder → one model file + a report (DESIGN §4–§6, §9).

Per image, the calibrated irradiance on the M cells through the printed filter:

* setup A: (pixels − mean dark frame) / exposure, divided by the sensor's angular response
  cos^a θ (θ from the filter centre to the pixel centre) when the manifest gives a ≠ 0;
* setup B: HDR merge of the brackets (dark-subtracted, hat-weighted, through the response),
  flat-field gain → screen radiance, undistortion + homography + area-correct resampling
  into the M cells, E = π·L/ρ (see :mod:`.calibration`, :mod:`.resample`).

Then, per position, the signed measurement E = (max⁺·E⁺ − max⁻·E⁻)/h² in float64 (split
pairs) or max⁺·E/h² (a non-negative dual), and by biorthogonality the exact coefficients
L_ijkl = E_ijkl (DESIGN §5); the shift-invariant ones on request. ``process`` never reads
the dataset's ``truth`` or ``config`` blocks.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from nearfield import io
from nearfield.dataset import Dataset, load_dataset
from nearfield.errors import FormatError, NumericalError
from nearfield.filters import SplitFilter
from nearfield.model import LightFieldModel
from nearfield.modelfile import save_model, storage_loss

__all__ = ["process_dataset", "ProcessResult", "calibrated_images", "coefficients_from_images",
           "report_summary"]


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
    from nearfield.schema import Reader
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
        frames.append(img.astype(np.float64))
    if any(f.shape != frames[0].shape for f in frames):
        raise FormatError(f"{where}: calibration.dark: the dark frames differ in size")
    return np.stack(frames)


def _sensor_number(ds: Dataset, key: str, **kw) -> float | None:
    """sensor.<key> of the manifest: None when absent or null, else a checked number."""
    from .setup_b import _block, _opt      # the same manifest-block rules as setup B's
    return _opt(_block(ds, "sensor"), key, None, **kw)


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
    sat = _sensor_number(ds, "saturation", positive=True)
    gain = _sensor_number(ds, "shot_noise_gain", minimum=0.0) or 0.0
    for n, e in enumerate(ds.images):
        img = ds.read(e).astype(np.float64)
        stats = {"saturated": int(np.count_nonzero(img >= sat)) if sat else 0}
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

def _images_b(ds: Dataset, progress):
    from .setup_b import SetupBCalibration
    cal = SetupBCalibration.from_dataset(ds)
    for n, e in enumerate(ds.images):
        E, stats = cal.irradiance(e)
        if progress:
            progress(n + 1, len(ds.images))
        yield (e.index[0], e.index[1], e.sign), E, stats
    calibrated_images.last_calibration = cal.summary()


def calibrated_images(ds: Dataset, progress=None):
    """Calibrated irradiance on the M cells for every image of ``ds`` (generator)."""
    calibrated_images.last_calibration = {}
    if ds.setup == "A":
        yield from _images_a(ds, progress)
    else:
        yield from _images_b(ds, progress)


calibrated_images.last_calibration = {}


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
        lines.append(f"calibration       ChArUco reprojection RMS {cal['reprojection_rms_px']:.3f} px")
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


def process_dataset(path, out_model=None, *, shift_invariant: bool = False, storage: str = "float32",
                    progress: Callable[[int, int], None] | None = None) -> ProcessResult:
    """Calibrate every image of the dataset at ``path``, combine the split pairs into signed
    coefficients and write the model (``out_model``, default ``<dataset>/model.exr``) and
    ``report.json`` beside it. Nothing is written unless everything succeeded."""
    t0 = time.perf_counter()
    ds = load_dataset(path)
    images, stats, nbytes, variances = {}, [], 0, {}
    for key, E, st in calibrated_images(ds, progress):
        if not np.all(np.isfinite(E)):
            raise NumericalError(f"{ds.root}: image {key} has non-finite calibrated values")
        images[key] = E
        if "variance" in st:
            variances[key] = st.pop("variance")
        stats.append(st)
    for e in ds.images:
        nbytes += sum((ds.root / f).stat().st_size for f in e.files)
    E = coefficients_from_images(ds, images)
    meta = {"dataset": str(ds.root), "setup": ds.setup, "dual_kind": ds.filter["dual_kind"],
            "tolerance": ds.filter.get("tolerance"), "basis": ds.filter["basis"]}
    model = LightFieldModel(ds.geometry, ds.filter["basis"], E, "exact", tuple(ds.channels), metadata=meta)
    if shift_invariant:
        model = model.to_shift_invariant()
    noise = _noise_from_variances(ds, E, variances) if variances else dict(NO_NOISE_MODEL)
    cal = {k: v for k, v in calibrated_images.last_calibration.items() if not k.startswith("_")}
    rep = _report(ds, E, stats, cal, noise)
    rep["model_kind"] = model.kind
    out = Path(out_model) if out_model else ds.root / "model.exr"
    loss = storage_loss(model.coefficients, storage, model.channels, source=str(out))
    rep["storage"] = {k: v for k, v in loss.items() if not k.startswith("_")}
    if loss["zero_fraction"] or loss["subnormal_fraction"]:
        rep["warnings"].append(
            f"{storage} storage: {loss['zero_fraction']:.3%} of the non-zero coefficients are stored as 0 "
            f"and {loss['subnormal_fraction']:.3%} as subnormals (relative error up to "
            f"{loss['max_relative_error']:.3g}; at most {loss['max_error_relative_to_peak']:.3g} of "
            "the channel's peak)")
    io.dumps(rep)      # the report must serialise (finite numbers) before anything is written
    save_model(model, out, storage=storage, loss=loss)
    rpath = out.with_name(out.stem + ".report.json")
    io.write_json(rpath, rep)
    return ProcessResult(model, out, rep, rpath, time.perf_counter() - t0, nbytes)


def _jsonable(x):
    return json.loads(io.dumps(x))
