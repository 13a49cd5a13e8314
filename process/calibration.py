"""Camera calibration for setup B (DESIGN §6): what it takes to turn photographs of the
screen into screen radiance in known screen coordinates.

* :func:`merge_brackets` — HDR merge of LDR exposure brackets in the linear domain: codes are
  linearised through a response table (code → linear signal), the dark level is subtracted,
  each bracket is divided by its exposure, and the brackets are averaged with a hat weight
  that is **zero at the lowest and the highest code** (clipped codes carry no information;
  OpenCV's own triangle weights are 1 there), times t² (see :func:`merge_brackets`).
  :func:`exposure_rate` is the one-image analogue for float (linear) images.
* :func:`calibrate_response` / :func:`fit_response` — the response table from the brackets
  themselves, for cameras whose curve is unknown: Debevec & Malik or Robertson et al. through
  OpenCV for 8-bit codes, a Debevec-style least squares on knots for 16-bit codes; with
  :func:`response_residual`, how consistently a table explains the brackets. The table is
  known only **up to scale** (normalised to 1 at the middle code).
* :func:`intrinsics_from_charuco` — K and the distortion from ChArUco shots (wraps
  :func:`nearfield.process.targets.calibrate_charuco`).
* :func:`screen_homography` — screen plane (s, t) [m] → undistorted pixel coordinates, from
  the ArUco registration markers whose corner positions on the screen the manifest gives.
* :func:`flat_field` — per-pixel gain (signal per second per unit screen radiance), i.e.
  vignetting × the camera's absolute gain, so that L_screen = rate / gain.
* :func:`undistort_pixels` — distorted → undistorted (pinhole) pixel coordinates.

Conventions are those of :mod:`nearfield.camera`: pixel coordinates (u, v) =
(column, row) with the centre of pixel (r, c) at (c, r); OpenCV intrinsics K and distortion
(k1, k2, p1, p2[, k3, …]). Images are (H, W, C) arrays (a 2D array is one channel).
Everything is float64. Nothing here prints; bad input raises
:class:`~nearfield.errors.FormatError` (malformed or inconsistent data) or
:class:`~nearfield.errors.NumericalError` (the data do not determine the answer), with one
line that starts with the ``source`` the caller names (a file or a group of files).
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from nearfield.errors import ConfigError, FormatError, NumericalError


class MarkersNotFound(FormatError):
    """A registration shot in which too few of the screen's markers are detected (bad input:
    exit 2); :mod:`.setup_b` retries such a shot upsampled before giving up."""

from .targets import BOARD_KEYS, board_from_description, calibrate_charuco, detect_markers

__all__ = ["MarkersNotFound", "MergeResult", "merge_brackets", "WEIGHTINGS", "exposure_rate", "hat_weights", "calibrate_response",
           "RESPONSE_METHODS", "ResponseFit", "fit_response", "response_residual", "scale_to",
           "intrinsics_from_charuco", "screen_homography", "undistort_pixels", "flat_field",
           "BOARD_KEYS"]

# Debevec calibration: samples handed to OpenCV (a square number: see _debevec) and the
# smoothness weight λ of its objective. OpenCV solves the dense system by SVD, so the cost
# grows as samples³ (≈0.2 s at 484, ≈15 s at 2000); ~500 samples stratified over the codes
# recover an 8-bit sRGB curve to ~1 % over the mid codes (tests/process/test_process_calibration.py).
_DEBEVEC_SAMPLES = 484
_DEBEVEC_LAMBDA = 50.0
_MIN_SAMPLES = 64
# response calibration methods; Robertson (OpenCV, 8-bit): iterations of its fixed point and the
# samples it gets (its cost is linear in them: 4096 samples × 200 iterations ≈ 0.1 s)
RESPONSE_METHODS = ("debevec", "robertson")
_ROBERTSON_SAMPLES = 4096
_ROBERTSON_ITERATIONS = 200
# 16-bit codes: the knot least squares (_knot_debevec): samples, smoothness weight, knots
# (geometric and uniform in code, merged), and the pixel-channel values response_residual reads
_KNOT_SAMPLES = 4096
_KNOT_LAMBDA = 1e-5
_KNOTS_GEOMETRIC = 48
_KNOTS_UNIFORM = 48
_RESIDUAL_VALUES = 1 << 20
# bracket weights of merge_brackets: "hat_t2" = hat(z)·t², "hat" = hat(z) (Debevec & Malik)
WEIGHTINGS = ("hat_t2", "hat")
# cv2.undistortPoints: iterate to round-off (its default stops at ~1e-4 px)
_UNDIST_CRIT = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-14)


# --------------------------------------------------------------------------------------
# input checks
# --------------------------------------------------------------------------------------

def _as_hwc(a, what: str, source: str) -> np.ndarray:
    try:
        a = np.asarray(a)
    except (TypeError, ValueError):
        raise FormatError(f"{source}: {what} is not an array") from None
    if a.ndim == 2:
        a = a[:, :, None]
    if a.ndim != 3 or a.shape[0] < 1 or a.shape[1] < 1 or a.shape[2] < 1:
        raise FormatError(f"{source}: {what} must have shape (H, W) or (H, W, C), got {a.shape}")
    return a


def _finite(a: np.ndarray, what: str, source: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise NumericalError(f"{source}: {what} holds non-finite values")
    return a


def _brackets(images, source: str) -> list[np.ndarray]:
    if isinstance(images, np.ndarray) and images.ndim == 4:
        images = list(images)
    if not isinstance(images, Sequence) or isinstance(images, (str, bytes)) or len(images) == 0:
        raise FormatError(f"{source}: expected a non-empty list of bracket images")
    out = [_as_hwc(im, f"bracket {n}", source) for n, im in enumerate(images)]
    shape, dtype = out[0].shape, out[0].dtype
    for n, im in enumerate(out):
        if im.dtype.kind not in "ui":
            raise FormatError(f"{source}: bracket {n} holds {im.dtype} values; brackets must be "
                              f"integer codes (uint8/uint16), float images go through exposure_rate")
        if im.shape != shape:
            raise FormatError(f"{source}: bracket {n} is {_shape(im)}, bracket 0 is {_shape(out[0])}")
        if im.dtype != dtype:
            raise FormatError(f"{source}: bracket {n} is {im.dtype}, bracket 0 is {dtype}")
        if im.size and im.min() < 0:
            raise FormatError(f"{source}: bracket {n} holds negative codes")
    return out


def _shape(a: np.ndarray) -> str:
    return f"{a.shape[1]}×{a.shape[0]}×{a.shape[2]}"


def _exposures(exposures, n: int, source: str) -> np.ndarray:
    try:
        t = np.asarray(exposures, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise FormatError(f"{source}: exposures must be numbers, got {exposures!r}") from None
    if t.size != n:
        raise FormatError(f"{source}: {n} images but {t.size} exposures")
    if not np.all(np.isfinite(t)) or np.any(t <= 0):
        raise FormatError(f"{source}: exposures must be finite and > 0 seconds, got {t.tolist()}")
    return t


def _table(response, levels_needed: int, channels: int, source: str) -> np.ndarray:
    """A response table (levels,) or (levels, C), float64, finite, non-decreasing."""
    tab = _finite(response, "response table", source)
    if tab.ndim == 1:
        tab = tab[:, None]
    if tab.ndim != 2 or tab.shape[1] not in (1, channels):
        raise FormatError(f"{source}: response table must have shape (levels,) or (levels, {channels}), "
                          f"got {np.shape(response)}")
    if tab.shape[0] < 2:
        raise FormatError(f"{source}: response table needs ≥ 2 levels, got {tab.shape[0]}")
    if tab.shape[0] < levels_needed:
        raise FormatError(f"{source}: images hold code {levels_needed - 1} but the response table has "
                          f"only {tab.shape[0]} levels")
    if np.any(np.diff(tab, axis=0) < 0):
        raise FormatError(f"{source}: response table must be non-decreasing (code → linear signal)")
    return tab


def _lookup(tab: np.ndarray, codes: np.ndarray) -> np.ndarray:
    """Linear values of (H, W, C) codes through a (levels, 1|C) table."""
    if tab.shape[1] == 1:
        return tab[codes, 0]
    return tab[codes, np.arange(codes.shape[2])]


def hat_weights(levels: int) -> np.ndarray:
    """(levels,) hat weight w(z) = min(z, levels − 1 − z): 0 at the lowest and the highest
    code, peak at the middle. Codes 0 and max are clipped (under/over-exposed) and say only
    that the signal is below/above the range, so they carry no weight at all."""
    z = np.arange(int(levels), dtype=np.float64)
    return np.minimum(z, levels - 1 - z)


# --------------------------------------------------------------------------------------
# HDR merge
# --------------------------------------------------------------------------------------

class MergeResult(tuple):
    """What :func:`merge_brackets` returns: a 3-tuple ``(radiance_rate, weight_sum,
    saturated)`` that also carries

    * ``absolute`` — True when the rate is in the response table's signal units per second;
      False when the table was calibrated from the brackets (:func:`calibrate_response`),
      so the rate is known only **up to one global scale** (the table is 1 at its middle code);
    * ``response`` — the (levels, 1|C) table that was used.
    """

    def __new__(cls, rate, weight_sum, saturated, *, absolute: bool, response: np.ndarray):
        obj = super().__new__(cls, (rate, weight_sum, saturated))
        obj.absolute = bool(absolute)
        obj.response = response
        return obj

    @property
    def rate(self) -> np.ndarray:
        return self[0]

    @property
    def weight_sum(self) -> np.ndarray:
        return self[1]

    @property
    def saturated(self) -> np.ndarray:
        return self[2]


def _dark_levels(dark, exposures: np.ndarray, shape, tab, source: str) -> list:
    """One linear dark level (H, W, C) or None per bracket."""
    if dark is None:
        return [None] * len(exposures)
    if isinstance(dark, Mapping):
        per = []
        keys = [(float(k), v) for k, v in dark.items()]
        for t in exposures:
            match = [v for k, v in keys if abs(k - t) <= 1e-9 * max(abs(k), abs(t))]
            if not match:
                raise FormatError(f"{source}: no dark frames for the exposure of {t:g} s "
                                  f"(dark frames are given for {sorted(k for k, _ in keys)})")
            per.append(match[0])
    elif isinstance(dark, Sequence) and not isinstance(dark, (str, bytes)):
        if len(dark) != len(exposures):
            raise FormatError(f"{source}: {len(exposures)} brackets but {len(dark)} dark entries")
        per = list(dark)
    else:
        raise FormatError(f"{source}: dark must be a list (one entry per bracket) or a mapping "
                          f"exposure → frames")
    return [None if d is None else _dark_level(d, shape, tab, f"{source}: dark for bracket {n}")
            for n, d in enumerate(per)]


def _dark_level(frames, shape, tab, what: str) -> np.ndarray:
    """Mean of dark frames in the linear domain. Integer frames are codes (linearised through
    ``tab`` first); a float array is taken as a linear dark level already."""
    if isinstance(frames, np.ndarray) and frames.ndim == 4:
        frames = list(frames)
    if not isinstance(frames, (list, tuple)):
        frames = [frames]
    if not frames:
        raise FormatError(f"{what}: no frames")
    acc = np.zeros(shape)
    for k, f in enumerate(frames):
        f = np.asarray(f)
        if f.ndim == 2:
            f = f[:, :, None]
        if f.shape != tuple(shape):
            raise FormatError(f"{what}: frame {k} has shape {f.shape}, the images {tuple(shape)}")
        if f.dtype.kind in "ui":
            if tab is None:
                raise FormatError(f"{what}: integer dark frames need a response table")
            if f.size and (f.min() < 0 or f.max() >= tab.shape[0]):
                raise FormatError(f"{what}: frame {k} holds codes outside the response table")
            acc += _lookup(tab, f.astype(np.intp))
        else:
            acc += _finite(f, f"frame {k}", what)
    return acc / len(frames)


def merge_brackets(images, exposures, *, response=None, dark=None, weighting: str = "hat_t2",
                   source: str = "brackets"):
    """HDR merge of exposure brackets in the linear domain.

    images: list of (H, W[, C]) uint8/uint16 code images of one scene; exposures: their
    exposure times [s]. response: code → linear signal table, (levels,) or (levels, C)
    (e.g. :meth:`SensorResponse.response_table`); with None it is calibrated from the
    brackets themselves (:func:`calibrate_response`, 8-bit only), and the result is then
    known **only up to one global scale** (``result.absolute`` is False). dark: per bracket
    None or dark frames of the same exposure (one array, a (K, H, W, C) stack or a list;
    integer codes are linearised and averaged; a float array is taken as a linear dark
    level), either as a list aligned with ``images`` or as a mapping exposure → frames.

    Per pixel and channel, with x_n = (response[z_n] − dark_n)/t_n and the hat
    h(z) = min(z, max − z) (:func:`hat_weights`, zero at code 0 and at the top code):
    rate = Σ w_n·x_n / Σ w_n with w_n = h(z_n)·t_n² (``weighting="hat_t2"``, the default)
    or w_n = h(z_n) (``"hat"``, Debevec & Malik's). x_n carries the noise of its bracket
    amplified by 1/t_n, so the t² factor is the inverse-variance weight for read-noise and
    quantisation-limited codes; the plain hat lets the short brackets dominate dim pixels
    (measured on an 8-bit sRGB sensor with exposures 0.25/1/4 s: twice the noise everywhere
    and +20 % bias at codes ≈ 3/13/34, against 1 % with the t² factor). Where every weight
    is zero the rate falls back to the shortest bracket if the pixel is saturated in all of
    them (a lower bound, flagged in ``saturated``), else to the longest unsaturated bracket
    (≈ the dark level: below range).

    Returns a :class:`MergeResult`, unpacking as (rate (H, W, C) float64 [signal/s],
    weight_sum (H, W, C) = Σ w_n [s² for "hat_t2"; 0 where no bracket is well exposed],
    saturated (H, W, C) bool: top code in every bracket). Raises
    FormatError for inconsistent input and if every pixel is saturated in
    every bracket (messages start with ``source``)."""
    imgs = _brackets(images, source)
    t = _exposures(exposures, len(imgs), source)
    if weighting not in WEIGHTINGS:
        raise ConfigError(f"merge_brackets: weighting must be one of {', '.join(WEIGHTINGS)}, "
                          f"got {weighting!r}")
    shape = imgs[0].shape
    top = max(int(im.max()) for im in imgs)
    if response is None:
        if imgs[0].dtype != np.uint8:
            raise FormatError(f"{source}: {imgs[0].dtype} brackets need a response table (calibrate "
                              f"one from brackets of a static scene with calibrate_response; a "
                              f"linear sensor's table is np.arange(levels))")
        tab = calibrate_response(imgs, t, source=source)[:, None]
        absolute = False
    else:
        tab = _table(response, top + 1, shape[2], source)
        absolute = True
    levels = tab.shape[0]
    zmax = levels - 1
    w = hat_weights(levels)
    darks = _dark_levels(dark, t, shape, tab, source)

    num = np.zeros(shape)
    den = np.zeros(shape)
    sat = np.ones(shape, dtype=bool)
    fallback = np.full(shape, np.nan)
    order = np.argsort(t)
    for n in order[::-1]:            # longest first: the fallback keeps the longest unsaturated
        z = imgs[n].astype(np.intp)
        x = _lookup(tab, z)
        if darks[n] is not None:
            x = x - darks[n]
        x /= t[n]
        wn = w[z] * (t[n] ** 2 if weighting == "hat_t2" else 1.0)
        num += wn * x
        den += wn
        top_code = z == zmax
        sat &= top_code
        fallback = np.where(np.isnan(fallback) & ~top_code, x, fallback)
    if np.all(sat):
        raise FormatError(f"{source}: every pixel is saturated (code {zmax}) in every bracket; "
                             f"shorten the exposures")
    shortest = order[0]
    x0 = _lookup(tab, imgs[shortest].astype(np.intp))
    if darks[shortest] is not None:
        x0 = x0 - darks[shortest]
    fallback = np.where(sat, x0 / t[shortest], fallback)
    with np.errstate(invalid="ignore", divide="ignore"):
        rate = np.where(den > 0, num / np.where(den > 0, den, 1.0), fallback)
    return MergeResult(rate, den, sat, absolute=absolute, response=tab)


def exposure_rate(image, exposure: float, *, dark=None, source: str = "image") -> np.ndarray:
    """Signal rate [signal/s] of one linear (float) image: (image − mean dark)/exposure.
    dark: None, one float frame or a list/stack of frames of the same exposure."""
    img = _finite(_as_hwc(image, "image", source), "image", source)
    t = _exposures([exposure], 1, source)[0]
    if dark is not None:
        if np.asarray(dark[0] if isinstance(dark, (list, tuple)) else dark).dtype.kind in "ui":
            raise FormatError(f"{source}: integer dark frames for a float image; linearise them first")
        img = img - _dark_level(dark, img.shape, None, f"{source}: dark")
    return img / t


# --------------------------------------------------------------------------------------
# response calibration (Debevec & Malik through OpenCV)
# --------------------------------------------------------------------------------------

def _isotonic(y: np.ndarray) -> np.ndarray:
    """Least-squares non-decreasing fit (pool adjacent violators, unit weights)."""
    vals, cnts = [], []
    for v in y:
        vals.append(float(v))
        cnts.append(1)
        while len(vals) > 1 and vals[-2] > vals[-1]:
            c = cnts[-2] + cnts[-1]
            vals[-2] = (vals[-2] * cnts[-2] + vals[-1] * cnts[-1]) / c
            cnts[-2] = c
            vals.pop()
            cnts.pop()
    return np.repeat(vals, cnts)


def _stratified(ref: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of ≤ n samples spread evenly over the codes of ``ref``: round robin over the
    distinct codes (each code's samples in random order), so rare codes are not starved."""
    perm = rng.permutation(ref.size)
    c = ref[perm]
    order = np.argsort(c, kind="stable")
    sc = c[order]
    rank = np.arange(sc.size) - np.searchsorted(sc, sc, side="left")
    pri = np.lexsort((sc, rank))
    return perm[order][pri][:n]


@dataclass(frozen=True)
class ResponseFit:
    """A response calibrated from exposure brackets (:func:`fit_response`).

    table: (levels,) or (levels, C) float64, code → linear signal **up to one scale**
    (1 at the middle code, levels // 2), non-decreasing; method: "debevec" | "robertson";
    solver: "opencv" (8-bit codes, cv2.createCalibrateDebevec / createCalibrateRobertson) or
    "knots" (16-bit codes, :func:`_knot_debevec`); samples: the pixels (× channels when pooled)
    the fit used; residual: :func:`response_residual` of the table on the brackets — the RMS
    [natural-log units ≈ relative] by which one bracket's radiance ln(table[z]/t) differs from the
    pixel's mean over its well-exposed brackets."""

    table: np.ndarray
    method: str
    solver: str
    samples: int
    residual: float

    def to_dict(self) -> dict:
        """JSON-friendly summary (without the table)."""
        return {"method": self.method, "solver": self.solver, "levels": int(self.table.shape[0]),
                "samples": int(self.samples), "residual_log_rms": float(self.residual)}


def _levels_of(imgs, levels, source: str) -> int:
    dtype = imgs[0].dtype
    if dtype not in (np.uint8, np.uint16):
        raise FormatError(f"{source}: response calibration needs 8- or 16-bit brackets, got {dtype}")
    if levels is None:
        return 256 if dtype == np.uint8 else 65536
    if isinstance(levels, bool) or not isinstance(levels, (int, np.integer)):
        raise ConfigError(f"calibrate_response: levels must be an integer, got {levels!r}")
    if dtype == np.uint8:
        if levels != 256:
            raise ConfigError(f"calibrate_response: 8-bit brackets have 256 levels, got levels={levels}")
        return 256
    if not 256 < levels <= 65536:
        raise ConfigError(f"calibrate_response: levels of 16-bit brackets must be in 257…65536, got {levels}")
    top = max(int(im.max()) for im in imgs)
    if top >= levels:
        raise FormatError(f"{source}: brackets hold code {top}, above the {levels} levels given")
    return int(levels)


def fit_response(images, exposures, *, method: str = "debevec", samples: int | None = None,
                 smoothness: float | None = None, per_channel: bool = False, levels: int | None = None,
                 seed: int = 0, source: str = "brackets") -> ResponseFit:
    """The camera's response (code → linear signal, **up to scale**) from exposure brackets of
    a static scene, with its residual (:class:`ResponseFit`).

    images: (H, W[, C]) uint8 or uint16 code images of one scene; exposures [s] (at least two
    distinct). method: "debevec" (Debevec & Malik 1997: least squares on the log response with
    a smoothness prior) or "robertson" (Robertson, Borman & Stevenson 2003: the fixed point of
    alternating irradiance / response estimates, no prior). levels: the number of codes (a
    16-bit container of a 12- or 14-bit sensor may pass 4096 / 16384: its top code is then the
    saturated one), default 256 for uint8 and 65536 for uint16.

    Samples are chosen beforehand, not by OpenCV: only pixels well exposed (code neither 0 nor
    the top code) in at least two brackets, spread round robin over the codes of the middle
    bracket (rare codes are not starved), ``samples`` of them (default 484 for Debevec, 4096
    for Robertson and for 16-bit codes). Channels share one curve (samples pooled) unless
    ``per_channel``. The log curve is made non-decreasing (isotonic least squares) and
    normalised to 1 at the middle code.

    8-bit, Debevec: ``cv2.createCalibrateDebevec`` on the samples (smoothness λ, default 50);
    mid codes of an 8-bit sRGB curve come out to ~1 % (see :func:`calibrate_response`).
    8-bit, Robertson: ``cv2.createCalibrateRobertson`` (its weights are 0 at codes 0 and 255),
    200 iterations from OpenCV's linear start. Its weak spots handled here: OpenCV indexes the
    response as 3-channel whatever the input (a 1-channel input corrupts the heap), so samples
    are handed over as a 3-channel image; codes no sample holds come out NaN (0/0) and are
    filled by interpolation of the log curve, codes 0 and 255 (estimated from clipped
    observations) likewise. Without a prior Robertson cannot resolve the constant-ratio
    ambiguity (Grossberg & Nayar 2003: with every exposure ratio equal to k, the curve is known
    only up to a factor periodic in ln E with period ln k), so its error depends on the bracket
    spacing: on an 8-bit sRGB sensor ≤ 0.6 % over codes 32…224 for ratios 2.4/2.5/2.7, 3 % for
    5 brackets one stop apart, 16 % for 4× steps (Debevec's prior: ~1 % for all three); a linear
    sensor, OpenCV's start, is recovered exactly.
    16-bit: OpenCV's calibrators take 8 bits only; binning 65536 codes into 256 would put up to
    ±128 codes of error into every sample (±13 % at code 1000), so 16-bit codes are fitted by
    :func:`_knot_debevec`, Debevec's objective with the log response piecewise linear in ln z on
    ~90 knots (geometric and uniform in code), exact codes, hat weights, smoothness λ (default 1,
    relative) on its second derivative in ln z. ``method="robertson"`` is 8-bit only (refused
    for 16-bit codes in one line).

    Raises ConfigError for a bad method/samples/smoothness/levels, FormatError for bad brackets
    and NumericalError when fewer than two distinct exposures or too few well-exposed samples
    are given."""
    imgs = _brackets(images, source)
    t = _exposures(exposures, len(imgs), source)
    if not isinstance(method, str) or method not in RESPONSE_METHODS:
        raise ConfigError(f"calibrate_response: method must be one of {', '.join(RESPONSE_METHODS)}; "
                          f"got {method!r}")
    nlev = _levels_of(imgs, levels, source)
    eight = nlev == 256 and imgs[0].dtype == np.uint8
    if not eight and method == "robertson":
        raise ConfigError(f"calibrate_response: method 'robertson' takes 8-bit brackets only (OpenCV); "
                          f"{imgs[0].dtype} brackets are calibrated with 'debevec'")
    if np.unique(t).size < 2:
        raise NumericalError(f"{source}: response calibration needs ≥ 2 distinct exposures, got {t.tolist()}")
    default = (_DEBEVEC_SAMPLES if method == "debevec" else _ROBERTSON_SAMPLES) if eight else _KNOT_SAMPLES
    samples = default if samples is None else samples
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < _MIN_SAMPLES:
        raise ConfigError(f"calibrate_response: samples must be an integer ≥ {_MIN_SAMPLES}, got {samples!r}")
    lam = float((_DEBEVEC_LAMBDA if eight else _KNOT_LAMBDA) if smoothness is None else smoothness)
    if not math.isfinite(lam) or lam <= 0:
        raise ConfigError(f"calibrate_response: smoothness must be > 0, got {smoothness!r}")
    top = nlev - 1
    C = imgs[0].shape[2]
    stack = np.stack([im.reshape(-1, C) for im in imgs])           # (J, P, C)
    groups = [stack[:, :, c] for c in range(C)] if per_channel else [stack.reshape(len(imgs), -1)]
    ref = int(np.argsort(t)[len(t) // 2])
    rng = np.random.default_rng(seed)
    tables, used = [], 0
    for g, codes in enumerate(groups):
        good = ((codes > 0) & (codes < top)).sum(axis=0) >= 2
        idx = np.flatnonzero(good)
        what = f" (channel {g})" if per_channel else ""
        if idx.size < _MIN_SAMPLES:
            raise NumericalError(f"{source}: only {idx.size} pixels{what} are well exposed in two "
                                 f"brackets; response calibration needs ≥ {_MIN_SAMPLES}")
        key = codes[ref, idx]
        if not eight:
            # many distinct codes: round robin over the codes themselves would take the
            # lowest ones only, so it goes over the knot intervals of the fit instead
            ok = key[(key > 0) & (key < top)]
            if ok.size:
                U = _knots(float(ok.min()), float(max(ok.max(), ok.min() + 1)))
                key = np.searchsorted(U, np.log(np.maximum(key, 1).astype(np.float64)))
        pick = idx[_stratified(key, samples, rng)]
        if np.unique(codes[ref, pick]).size < 8:
            raise NumericalError(f"{source}: the brackets{what} span only "
                                 f"{np.unique(codes[ref, pick]).size} codes; the response cannot be "
                                 f"calibrated from so flat a scene")
        if eight:
            side = math.isqrt(pick.size)
            pick = pick[:side * side]
            solve = _debevec if method == "debevec" else _robertson
            tables.append(solve(codes[:, pick], t, side, lam, source))
        else:
            tables.append(_knot_debevec(codes[:, pick].astype(np.int64), t, nlev, lam, source))
        used += pick.size
    table = tables[0] if len(tables) == 1 else np.stack(tables, axis=1)
    return ResponseFit(table, method, "opencv" if eight else "knots", used,
                       response_residual(imgs, t, table, source=source))


def calibrate_response(images, exposures, *, method: str = "debevec", samples: int | None = None,
                       smoothness: float | None = None, per_channel: bool = False,
                       levels: int | None = None, seed: int = 0, source: str = "brackets") -> np.ndarray:
    """The camera's response table (code → linear signal, **up to scale**) from exposure
    brackets of a static scene: :func:`fit_response`'s table (see there for the methods, the
    samples and the weak spots of OpenCV's calibrators handled).

    For 8-bit Debevec (the default): OpenCV samples pixels itself, which starves rare codes,
    and solves its dense system by SVD (cost ∝ samples³); its hat weights are 1, not 0, at
    codes 0 and 255, so pixels clipped in some bracket bend the ends of the curve. Here the
    samples are chosen beforehand: only pixels that are well exposed (codes 1…254) in at least
    two brackets, spread round robin over the codes of the middle bracket, ``samples`` of them
    (rounded down to a square: they are handed to OpenCV as a small image it reads completely).

    Returns (levels,) float64 (or (levels, C) with ``per_channel``), 1 at the middle code.
    Accuracy is limited by the noise and the exposure spread: the mid codes of an sRGB curve
    come out to ~1 %, the lowest codes (where noise and clipping dominate) worse."""
    return fit_response(images, exposures, method=method, samples=samples, smoothness=smoothness,
                        per_channel=per_channel, levels=levels, seed=seed, source=source).table


def _debevec(codes: np.ndarray, t: np.ndarray, side: int, lam: float, source: str) -> np.ndarray:
    # With random=False OpenCV reads a grid of x_points × y_points with
    # x_points = ⌊√(samples·cols/rows)⌋ and steps cols/x_points: on a side × side image with
    # samples = side² that is every pixel, exactly the samples chosen here.
    ims = [np.ascontiguousarray(c.reshape(side, side, 1).astype(np.uint8)) for c in codes]
    cal = cv2.createCalibrateDebevec(samples=side * side, lambda_=lam, random=False)
    try:
        r = np.asarray(cal.process(ims, np.asarray(t, np.float32)), np.float64).reshape(-1)
    except cv2.error as e:
        raise NumericalError(f"{source}: cv2 CalibrateDebevec failed: "
                             f"{str(e).strip().splitlines()[-1]}") from None
    if r.size != 256 or not np.all(np.isfinite(r)) or np.any(r <= 0):
        raise NumericalError(f"{source}: the Debevec response came out non-finite or non-positive")
    g = _isotonic(np.log(r))
    return np.exp(g - g[128])


def _robertson(codes: np.ndarray, t: np.ndarray, side: int, lam: float, source: str) -> np.ndarray:
    """cv2.createCalibrateRobertson on the chosen samples (``lam`` unused: no prior). The
    samples go in as a 3-channel image (OpenCV's implementation writes the response as Vec3f
    for any channel count) and channel 0 of the result is taken (the three are identical)."""
    ims = [np.ascontiguousarray(np.repeat(c.reshape(side, side, 1).astype(np.uint8), 3, axis=2))
           for c in codes]
    cal = cv2.createCalibrateRobertson(max_iter=_ROBERTSON_ITERATIONS, threshold=0.0)
    try:
        r = np.asarray(cal.process(ims, np.asarray(t, np.float32)), np.float64).reshape(256, -1)[:, 0]
    except cv2.error as e:
        raise NumericalError(f"{source}: cv2 CalibrateRobertson failed: "
                             f"{str(e).strip().splitlines()[-1]}") from None
    z = np.arange(256)
    ok = np.isfinite(r) & (r > 0) & (z > 0) & (z < 255)   # 0 and 255: estimated from clipped samples
    if np.count_nonzero(ok) < 8:
        raise NumericalError(f"{source}: the Robertson response came out non-finite or non-positive")
    g = _isotonic(np.interp(z, z[ok], np.log(r[ok])))
    return np.exp(g - g[128])


def _knots(zlo: float, zhi: float) -> np.ndarray:
    """ln of the knot codes in [zlo, zhi]: geometric (fine at low codes, where a log response
    changes fastest) merged with uniform (fine at high codes: knees, shoulders); knots closer
    than 1 % to the previous one are dropped."""
    z = np.unique(np.concatenate([np.geomspace(zlo, zhi, _KNOTS_GEOMETRIC),
                                  np.linspace(zlo, zhi, _KNOTS_UNIFORM)]))
    keep = [z[0]]
    for v in z[1:-1]:
        if v >= keep[-1] * 1.01:
            keep.append(v)
    if z[-1] > keep[-1]:
        if z[-1] < keep[-1] * 1.01 and len(keep) > 1:
            keep[-1] = z[-1]
        else:
            keep.append(z[-1])
    return np.log(np.asarray(keep))


def _knot_debevec(codes: np.ndarray, t: np.ndarray, levels: int, lam: float, source: str) -> np.ndarray:
    """Debevec & Malik's objective for many-level codes, on knots. The log response g(z) is
    piecewise linear in u = ln z between knots U_k (so power laws — linear, gamma — are
    represented exactly); unknowns are g(U_k) and the log irradiance of every sample pixel:

        Σ_ij [w(z_ij)·(g(z_ij) − ln E_i − ln t_j)]² + λ·S·Σ_k g''(U_k)²·ΔU_k

    with w the hat weight (0 at code 0 and at the top code), g'' the second difference in u,
    S = Σ w² / pixels (so λ weighs the roughness against one pixel's worth of data). The ln E_i
    are eliminated exactly (each is the weighted mean of its pixel's g − ln t), leaving a dense
    least squares in the knots (lstsq); the knots are then made non-decreasing (isotonic), g is
    extrapolated as a power law beyond the outer knots (the end intervals' slope in ln z), code 0
    is zero signal, and the table is normalised to 1 at code levels // 2.

    codes: (J, N) int codes of N sample pixels in J brackets."""
    J, N = codes.shape
    top = levels - 1
    w = np.minimum(codes, top - codes).astype(np.float64)
    w[(codes <= 0) | (codes >= top)] = 0.0
    om = w * w                                                     # Debevec squares the weights
    valid = om > 0
    zlo, zhi = float(codes[valid].min()), float(codes[valid].max())
    if zhi <= zlo:
        raise NumericalError(f"{source}: the brackets hold one well-exposed code only")
    U = _knots(zlo, zhi)
    K = U.size
    u = np.log(np.clip(codes, 1, None).astype(np.float64))
    k = np.clip(np.searchsorted(U, u, side="right") - 1, 0, K - 2)
    a = np.clip((u - U[k]) / (U[k + 1] - U[k]), 0.0, 1.0)
    A = np.zeros((J, N, K))
    jj, nn = np.meshgrid(np.arange(J), np.arange(N), indexing="ij")
    A[jj, nn, k] += 1.0 - a
    A[jj, nn, k + 1] += a
    lnt = np.broadcast_to(np.log(t)[:, None], (J, N))
    wsum = om.sum(axis=0)                                          # (N,)
    ok = wsum > 0
    Abar = np.einsum("jn,jnk->nk", om, A) / np.where(ok, wsum, 1.0)[:, None]
    bbar = (om * lnt).sum(axis=0) / np.where(ok, wsum, 1.0)
    sq = np.sqrt(om)
    rows = (sq[..., None] * (A - Abar[None])).reshape(J * N, K)
    rhs = (sq * (lnt - bbar[None])).reshape(J * N)
    # smoothness: second derivative in u at the interior knots, non-uniform spacing
    h = np.diff(U)
    S = om.sum() / max(int(np.count_nonzero(ok)), 1)
    D = np.zeros((K - 2, K))
    for i in range(1, K - 1):
        hl, hr = h[i - 1], h[i]
        D[i - 1, i - 1:i + 2] = (2 / (hl * (hl + hr)), -2 / (hl * hr), 2 / (hr * (hl + hr)))
        D[i - 1] *= math.sqrt(lam * S * (hl + hr) / 2)
    # normal equations (K × K; an SVD of the tall system costs ~10× more), plus one row fixing
    # the free constant (mean of the knots = 0), scaled like the data
    MtM = rows.T @ rows + D.T @ D + np.full((K, K), S / K)
    gk = np.linalg.solve(MtM, rows.T @ rhs)
    if not np.all(np.isfinite(gk)):
        raise NumericalError(f"{source}: the knot response came out non-finite")
    gk = _isotonic(gk)
    z = np.arange(1, levels, dtype=np.float64)
    uz = np.log(z)
    g = np.interp(uz, U, gk)
    lo, hi = uz < U[0], uz > U[-1]
    g[lo] = gk[0] + (uz[lo] - U[0]) * max((gk[1] - gk[0]) / h[0], 0.0)
    g[hi] = gk[-1] + (uz[hi] - U[-1]) * max((gk[-1] - gk[-2]) / h[-1], 0.0)
    mid = levels // 2
    tab = np.concatenate([[0.0], np.exp(g - g[mid - 1])])
    return tab


def response_residual(images, exposures, response, *, source: str = "brackets") -> float:
    """How consistently a response table explains exposure brackets of a static scene: for
    every pixel (and channel) well exposed — code neither 0 nor the table's top code — in at
    least two brackets, the log radiance each bracket gives, x_j = ln(table[z_j]/t_j), against
    the pixel's mean x̄ (hat-weighted, w = :func:`hat_weights`), and

        residual = √( Σ w_j (x_j − x̄)² / Σ w_j )      [natural-log units ≈ relative error]

    over all of them (≤ 2²⁰ pixel-channel values, an even subsample of larger images). A right
    curve leaves the quantisation and noise (for 8-bit sRGB without noise ≈ 0.5 %); a wrong one
    (wrong gamma, a knee it does not know) leaves the brackets disagreeing, typically several %.
    Independent of the table's scale. Raises NumericalError when no pixel is well exposed twice."""
    imgs = _brackets(images, source)
    t = _exposures(exposures, len(imgs), source)
    C = imgs[0].shape[2]
    top = max(int(im.max()) for im in imgs)
    tab = _table(response, top + 1, C, source)
    levels = tab.shape[0]
    P = imgs[0].shape[0] * imgs[0].shape[1]
    step = max(1, -(-P * C // _RESIDUAL_VALUES))
    Z = np.stack([im.reshape(-1, C)[::step] for im in imgs]).astype(np.intp)     # (J, P', C)
    x = np.log(np.maximum(_lookup(tab, Z.transpose(1, 0, 2)).transpose(1, 0, 2), 1e-300)) \
        - np.log(t)[:, None, None]
    w = hat_weights(levels)[Z]
    w[tab[Z, 0 if tab.shape[1] == 1 else np.arange(C)] <= 0] = 0.0
    n = (w > 0).sum(axis=0)
    keep = n >= 2
    if not np.any(keep):
        raise NumericalError(f"{source}: no pixel is well exposed in two brackets; no residual")
    wk = w[:, keep]
    xk = x[:, keep]
    mean = (wk * xk).sum(axis=0) / wk.sum(axis=0)
    return float(np.sqrt((wk * (xk - mean) ** 2).sum() / wk.sum()))


def scale_to(table, reference, images, exposures, *, source: str = "brackets") -> tuple[np.ndarray, dict]:
    """Scale a calibrated (up-to-scale) table onto a reference table (e.g. the datasheet curve)
    over the codes that carry the merge's weight, and say how far the two curves differ there.

    Those codes are the ones the brackets hold whose hat weight is ≥ 10 % of its peak (codes
    13…242 of 256: the ends, where clipping and quantisation rule and every calibration is
    least sure, are left out). The scale s minimises Σ_z n_z·w_z·(ln s·table[z] −
    ln reference[z])² over them (n_z: how often code z occurs, w_z: its hat weight). Returns
    (s·table, {"scale": s, "codes": [first, last], "max_relative_difference",
    "rms_relative_difference"}) where the differences are |s·table/reference − 1| over those
    codes (RMS weighted as the fit)."""
    imgs = _brackets(images, source)
    _exposures(exposures, len(imgs), source)
    C = imgs[0].shape[2]
    top = max(int(im.max()) for im in imgs)
    tab = _table(table, top + 1, C, source)
    ref = _table(reference, top + 1, C, f"{source}: reference")
    n = min(tab.shape[0], ref.shape[0])
    counts = sum(np.bincount(im.reshape(-1), minlength=n)[:n] for im in imgs).astype(np.float64)
    hat = hat_weights(tab.shape[0])[:n]
    w = counts * hat
    a, b = tab[:n], ref[:n]
    good = (w > 0) & (hat >= 0.1 * hat.max()) & np.all(a > 0, axis=1) & np.all(b > 0, axis=1)
    if not np.any(good):
        raise NumericalError(f"{source}: no well-exposed code to compare the response tables on")
    d = np.log(b[good]) - np.log(a[good])                          # (codes, 1|C)
    ww = w[good][:, None]
    ln_s = float((ww * d).sum() / (ww.sum() * d.shape[1]))
    rel = np.abs(np.exp(ln_s - d) - 1.0)
    out = np.asarray(table, dtype=np.float64) * math.exp(ln_s)      # the shape it came in
    zs = np.flatnonzero(good)
    return out, {"scale": math.exp(ln_s), "codes": [int(zs[0]), int(zs[-1])],
                 "max_relative_difference": float(rel.max()),
                 "rms_relative_difference": float(np.sqrt((ww * rel ** 2).sum() / (ww.sum() * rel.shape[1])))}



# --------------------------------------------------------------------------------------
# intrinsics, registration, flat field
# --------------------------------------------------------------------------------------

def intrinsics_from_charuco(images, board_params: Mapping, *, fix_k3: bool = True,
                            source: str = "charuco"):
    """Camera intrinsics from ChArUco shots. board_params: {squares_x, squares_y,
    square_length [m], marker_length [m], dictionary} (the manifest's
    calibration.charuco.board; missing keys take :func:`charuco_board`'s defaults).

    ``fix_k3`` (default True) holds k3 at 0: a handful of shots in which the board never
    reaches the image corners does not determine k2 and k3 together, and the free fit trades
    them off (k2 ≈ −1, k3 ≈ +6 on the 640×480 preset with 8 shots) so that the corners of the
    image — where the screen's registration markers are — undistort several pixels off.
    Set it False for wide-angle lenses shot with many views that fill the frame.

    Returns the :class:`~nearfield.process.targets.CharucoCalibration` (K (3, 3), dist (5,) =
    k1, k2, p1, p2, k3, rms reprojection error [px], views used, the chessboard layout found);
    :func:`nearfield.process.targets.calibrate_charuco` does the work. Raises
    FormatError for a bad board or mismatched images, NumericalError when the board is found
    in too few images."""
    board = board_from_description(board_params, source)
    images = list(images) if not isinstance(images, np.ndarray) or images.ndim == 4 else [images]
    try:
        return calibrate_charuco(images, board, fix_k3=fix_k3)
    except NumericalError as e:
        raise NumericalError(f"{source}: {e}") from None
    except ConfigError as e:
        raise FormatError(f"{source}: {e}") from None


def _intrinsics(K, dist, source: str):
    if K is None:
        if dist is not None and np.any(np.asarray(dist, np.float64) != 0):
            raise FormatError(f"{source}: distortion given without K")
        return None, None
    K = _finite(K, "K", source)
    if K.shape != (3, 3) or K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
        raise FormatError(f"{source}: K must be a 3×3 camera matrix with fx, fy > 0 and last row 0 0 1")
    d = np.zeros(5) if dist is None else _finite(dist, "distortion", source).reshape(-1)
    if d.size not in (4, 5, 8, 12, 14):
        raise FormatError(f"{source}: distortion must have 4, 5, 8, 12 or 14 OpenCV coefficients, got {d.size}")
    return K, d


def undistort_pixels(pixels, K, dist, *, source: str = "pixels") -> np.ndarray:
    """(N, 2) distorted pixel coordinates → (N, 2) undistorted (pinhole, same K) pixel
    coordinates (cv2.undistortPoints with P = K, iterated to round-off)."""
    K, d = _intrinsics(K, dist, source)
    px = _finite(pixels, "pixels", source)
    if px.ndim != 2 or px.shape[1] != 2:
        raise FormatError(f"{source}: pixels must have shape (N, 2), got {px.shape}")
    if K is None or len(px) == 0:
        return px.copy()
    out = cv2.undistortPoints(np.ascontiguousarray(px.reshape(-1, 1, 2)), K, d, P=K, criteria=_UNDIST_CRIT)
    return np.asarray(out, np.float64).reshape(-1, 2)


def _marker_table(markers, source: str) -> dict[int, np.ndarray]:
    if not isinstance(markers, Mapping) or not markers:
        raise FormatError(f"{source}: markers must be a non-empty mapping id → 4 screen corners (s, t)")
    out = {}
    for k, v in markers.items():
        try:
            mid = int(k)
        except (TypeError, ValueError):
            raise FormatError(f"{source}: marker id {k!r} is not an integer") from None
        c = np.asarray(v, dtype=np.float64) if not isinstance(v, str) else np.zeros(0)
        if c.ndim != 2 or c.shape[0] != 4 or c.shape[1] not in (2, 3) or not np.all(np.isfinite(c)):
            raise FormatError(f"{source}: marker {k} must list 4 finite corners (s, t) [m], got shape {c.shape}")
        out[mid] = c[:, :2]
    return out


def screen_homography(image, markers: Mapping, dictionary: str = "DICT_4X4_50", K=None, dist=None,
                      *, min_markers: int = 3, source: str = "registration"):
    """The screen → image homography from a photograph of the registration markers.

    markers: {id: (4, 2) corners (s, t) [m] on the screen plane, in ArUco corner order}
    (the manifest's calibration.registration.markers; string ids are fine). The markers are
    detected (:func:`nearfield.process.targets.detect_markers`, sub-pixel corners); with K
    (and dist) the detected corners are undistorted (:func:`undistort_pixels`) and H maps
    (s, t, 1) to **undistorted** pixel coordinates of that K; without K it maps to raw pixel
    coordinates (right only for a distortion-free lens). H is fitted to all corners of the
    markers found (cv2.findHomography, least squares refined by Levenberg–Marquardt).

    Returns (H (3, 3), scaled so that H[2, 2] = ±1 and w > 0 in (u·w, v·w, w) = H·(s, t, 1)
    on the visible screen, rms reprojection error [px] of the corners in the undistorted
    image). The rms is dominated by ArUco's sub-pixel corners themselves (≈ 0.6 px on the
    rendered 480×360 and 640×480 preset shots, a near-symmetric enlargement of each marker
    that the fit largely averages out: screen points then map to within ≈ 0.07 px mean,
    0.2 px max, of the true pixels). Raises NumericalError when fewer than ``min_markers`` of the
    manifest's markers are found."""
    table = _marker_table(markers, source)
    K, d = _intrinsics(K, dist, source)
    img = _as_hwc(image, "image", source)
    try:
        found = detect_markers(img, dictionary)
    except ConfigError as e:
        raise FormatError(f"{source}: {e}") from None
    except NumericalError as e:
        raise NumericalError(f"{source}: {e}") from None
    ids = sorted(set(found) & set(table))
    need = max(1, int(min_markers))
    if len(ids) < need:
        raise MarkersNotFound(f"{source}: found {len(ids)} of the {len(table)} registration markers "
                             f"{sorted(table)} (detected ids {sorted(found)}); need ≥ {need}")
    src = np.concatenate([table[i] for i in ids])
    dst = undistort_pixels(np.concatenate([found[i] for i in ids]), K, d, source=source)
    if np.linalg.matrix_rank(src - src.mean(0), tol=1e-9 * max(np.abs(src).max(), 1e-300)) < 2:
        raise NumericalError(f"{source}: the marker corners are collinear on the screen")
    H, _ = cv2.findHomography(src, dst, 0)
    if H is None or not np.all(np.isfinite(H)) or abs(H[2, 2]) < 1e-300:
        raise NumericalError(f"{source}: cv2.findHomography failed on {len(src)} marker corners")
    H = np.asarray(H, np.float64) / H[2, 2]
    h = np.c_[src, np.ones(len(src))] @ H.T
    if np.median(h[:, 2]) < 0:        # the visible side of the screen gets w > 0
        H, h = -H, -h
    rms = float(np.sqrt(np.mean(np.sum((h[:, :2] / h[:, 2:] - dst) ** 2, axis=1))))
    return H, rms


def _poly_smooth(a: np.ndarray, degree: int) -> np.ndarray:
    """Least-squares fit of each channel of (H, W, C) by a 2D polynomial (Legendre, total
    degree ≤ ``degree``) in the pixel coordinates scaled to [−1, 1]."""
    Hh, W, C = a.shape
    x = np.linspace(-1, 1, W) if W > 1 else np.zeros(1)
    y = np.linspace(-1, 1, Hh) if Hh > 1 else np.zeros(1)
    Px = np.polynomial.legendre.legvander(x, degree)       # (W, d+1)
    Py = np.polynomial.legendre.legvander(y, degree)       # (H, d+1)
    terms = [(i, j) for i in range(degree + 1) for j in range(degree + 1 - i)]
    A = np.stack([np.outer(Py[:, j], Px[:, i]).ravel() for i, j in terms], axis=1)
    coef, *_ = np.linalg.lstsq(A, a.reshape(-1, C), rcond=None)
    return (A @ coef).reshape(Hh, W, C)


def flat_field(flat_image, exposure: float, radiance, *, dark=None, response=None,
               smooth_degree: int | None = None, source: str = "flat"):
    """Per-pixel gain from a flat-field shot of a uniform screen of known radiance.

    flat_image: (H, W) or (H, W, C) linear signal (float; integer codes need ``response``,
    a table as in :func:`merge_brackets`), or a list of such shots (averaged); exposure [s];
    radiance: the screen radiance of the shot (scalar or per channel). dark: optional dark
    level (frames or a linear level, as in :func:`merge_brackets`). smooth_degree: if given,
    replace the gain by its least-squares 2D polynomial of that total degree per channel
    (suppresses the flat's own noise; vignetting is smooth, pixel-to-pixel sensitivity is not).

    Returns gain, the same shape as one flat image, float64: signal per second per unit
    screen radiance at each pixel (vignetting × the camera's absolute gain), so that
    L_screen = rate / gain. Raises NumericalError where the gain is not positive."""
    shots = list(flat_image) if isinstance(flat_image, (list, tuple)) else [flat_image]
    if not shots:
        raise FormatError(f"{source}: no flat-field image")
    two_d = np.asarray(shots[0]).ndim == 2
    arrs = [_as_hwc(s, f"flat {k}", source) for k, s in enumerate(shots)]
    shape = arrs[0].shape
    tab = None
    if response is not None:
        top = max(int(a.max()) for a in arrs if a.dtype.kind in "ui") if any(
            a.dtype.kind in "ui" for a in arrs) else 0
        tab = _table(response, top + 1, shape[2], source)
    acc = np.zeros(shape)
    for k, a in enumerate(arrs):
        if a.shape != shape:
            raise FormatError(f"{source}: flat {k} is {_shape(a)}, flat 0 is {_shape(arrs[0])}")
        if a.dtype.kind in "ui":
            if tab is None:
                raise FormatError(f"{source}: integer flat-field codes need a response table")
            acc += _lookup(tab, a.astype(np.intp))
        else:
            acc += _finite(a, f"flat {k}", source)
    sig = acc / len(arrs)
    t = _exposures([exposure], 1, source)[0]
    L = _finite(radiance, "radiance", source).reshape(-1)
    if L.size not in (1, shape[2]) or np.any(L <= 0):
        raise FormatError(f"{source}: radiance must be > 0, one value or one per channel "
                          f"({shape[2]}), got {np.asarray(radiance).tolist()}")
    if dark is not None:
        sig = sig - _dark_level(dark, shape, tab, f"{source}: dark")
    gain = sig / (t * L)
    if smooth_degree is not None:
        if isinstance(smooth_degree, bool) or not isinstance(smooth_degree, (int, np.integer)) \
                or not 0 <= smooth_degree <= 16:
            raise ConfigError(f"flat_field: smooth_degree must be an integer in 0…16, got {smooth_degree!r}")
        gain = _poly_smooth(gain, int(smooth_degree))
    if not np.all(gain > 0):
        r, c, ch = np.unravel_index(int(np.flatnonzero(~(gain > 0).ravel())[0]), gain.shape)
        raise NumericalError(f"{source}: flat-field gain is not positive at pixel (row {r}, col {c}"
                             f"{f', channel {ch}' if shape[2] > 1 else ''}); the flat is too dark or "
                             f"the dark level too high")
    return gain[..., 0] if two_d else gain
