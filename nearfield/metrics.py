"""Error and noise metrics shared by the simulator, the tests and the benchmarks (DESIGN §10).

* **Noise metric** for simulated images: relative RMS of an error image over the pixels whose
  reference is at least ``floor`` (default 5 %) of the reference maximum — dim pixels weigh as
  much as bright ones (:func:`relative_rms`).
* **Error metric**: relative L2, ‖E − E_ref‖₂ / ‖E_ref‖₂, over the same pixels
  (:func:`relative_l2`).

Images are (..., C) arrays; channels are averaged before the pixel statistics. Sums run in
float64. A reference with no positive pixel has no bright pixels: both metrics return 0.
"""
from __future__ import annotations

import numpy as np

__all__ = ["BRIGHT_FLOOR", "bright_pixels", "relative_rms", "relative_l2", "half_difference_noise"]

#: pixels below this fraction of the reference maximum are left out of the metrics
BRIGHT_FLOOR = 0.05


def _luma(img) -> np.ndarray:
    a = np.asarray(img, dtype=np.float64)
    return a.mean(axis=-1)


def bright_pixels(ref, floor: float = BRIGHT_FLOOR) -> np.ndarray:
    """Boolean mask of the pixels with channel-mean ≥ floor·max (all False if max ≤ 0)."""
    m = _luma(ref)
    top = m.max() if m.size else 0.0
    if not top > 0:
        return np.zeros(m.shape, bool)
    return m >= floor * top


def plane_relative_l2(est, ref, mask=None) -> float:
    """‖est − ref‖₂ / ‖ref‖₂ over every channel of every cell (dimensionless), or only of
    the cells of the boolean (n_y, n_x) ``mask``: the error of a model on a truth plane,
    dark cells included (a model lighting them is wrong there). 0 where nothing is left or
    both are zero; inf where ``ref`` is zero and ``est`` is not."""
    e, r = np.asarray(est, np.float64), np.asarray(ref, np.float64)
    if mask is not None:
        keep = np.asarray(mask, bool)
        e, r = e[keep], r[keep]
    d, n = float(np.linalg.norm(e - r)), float(np.linalg.norm(r))
    if n > 0:
        return d / n
    return 0.0 if d == 0 else float("inf")


def relative_rms(error, ref, floor: float = BRIGHT_FLOOR) -> float:
    """sqrt(mean((error/ref)²)) over :func:`bright_pixels` of ``ref`` (dimensionless)."""
    keep = bright_pixels(ref, floor)
    if not keep.any():
        return 0.0
    return float(np.sqrt(np.mean((_luma(error)[keep] / _luma(ref)[keep]) ** 2)))


def relative_l2(est, ref, floor: float = BRIGHT_FLOOR, mask=None) -> float:
    """‖est − ref‖₂ / ‖ref‖₂ over :func:`bright_pixels` of ``ref`` (dimensionless), and only
    over the pixels of the boolean image ``mask`` if given (0 if none is left)."""
    keep = bright_pixels(ref, floor)
    if mask is not None:
        keep = keep & np.asarray(mask, bool)
    if not keep.any():
        return 0.0
    m = _luma(ref)[keep]
    return float(np.linalg.norm(_luma(est)[keep] - m) / np.linalg.norm(m))


def half_difference_noise(a, b, floor: float = BRIGHT_FLOOR, *, of: str = "mean") -> float:
    """Relative RMS noise from two independent estimates ``a`` and ``b`` of the same image.

    Their difference has variance 2σ², so σ ≈ (a − b)/√2 for one estimate (``of="single"``)
    and (a − b)/2 for their mean (``of="mean"``), relative to (a + b)/2.
    """
    if of not in ("mean", "single"):
        raise ValueError(f"of must be 'mean' or 'single', got {of!r}")
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    scale = 0.5 if of == "mean" else 1.0 / np.sqrt(2.0)
    return relative_rms(scale * (a - b), 0.5 * (a + b), floor)
