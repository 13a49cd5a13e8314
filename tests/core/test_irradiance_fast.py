"""The banded irradiance (``LightFieldModel.irradiance``: per point and measure only the cells
whose preimage on S meets the basis support) against the dense reference path
(``_irradiance_dense``: every cell of every measure) — the same sums up to the order of the
additions, for exact and shift-invariant models, facing, tilted and grazing normals, points
near S, between S and M, on M and beyond.

Tolerance: both paths add the same products L_ijkl·w (w from the same basis integrals, the
same floats) in another order, so they differ by a few ulp of Σ|L·w| (bounded in
``_tolerance``); 64 ε covers sums of ≲ 10³ reordered terms with margin (round-off of a
reordered sum grows like √terms·ε in practice)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from conftest import random_model

import nearfield.model as model_module

EPS = np.finfo(np.float64).eps


def _points(model, rng, n_pts, near_s=False):
    """Points over the whole grid at heights between S and M, on M and beyond (and
    at 1e-3·d above S with ``near_s``), with facing, tilted and grazing normals."""
    geo = model.geometry
    d = geo.d
    heights = [0.3 * d, 0.7 * d, d, 1.6 * d, 4.0 * d] + ([1e-3 * d] if near_s else [])
    z = geo.z_s + rng.choice(heights, n_pts)
    (u_lo, u_hi), (v_lo, v_hi) = geo.grid.support_box(model.basis.support)
    x = np.stack([rng.uniform(1.5 * u_lo, 1.5 * u_hi, n_pts), rng.uniform(1.5 * v_lo, 1.5 * v_hi, n_pts), z], 1)
    nrm = rng.normal(size=(n_pts, 3))
    nrm[:, 2] = -np.abs(nrm[:, 2]) * rng.choice([0.02, 1.0, 8.0], n_pts)   # grazing … facing S
    nrm[: n_pts // 4] = (0.0, 0.0, -1.0)
    return x, nrm / np.linalg.norm(nrm, axis=1, keepdims=True)


def _tolerance(model, x, nrm):
    """64 ε · Σ|L·w| per point, Σ|L·w| bounded by the model with |L| seen by a surface
    facing S (normal −z, weight n·(y − x) = Δz) times (|A| + (|n_u| + |n_v|)·ext)/Δz, since
    |A·Pu·Pv + n_u·Qu·Pv + n_v·Pu·Qv| ≤ Pu·Pv·(|A| + (|n_u| + |n_v|)·ext) with |y| ≤ ext
    on every support."""
    geo = model.geometry
    absm = replace(model, coefficients=np.abs(model.coefficients))
    facing = np.abs(absm.irradiance(x, [0.0, 0.0, -1.0])).max(axis=1)
    (u_lo, u_hi), (v_lo, v_hi) = geo.grid.support_box(model.basis.support)
    ext = max(abs(u_lo), abs(u_hi), abs(v_lo), abs(v_hi))
    dz = np.maximum(x[:, 2] - geo.z_s, 1e-9 * geo.d)
    A = np.abs(nrm[:, 0] * x[:, 0] + nrm[:, 1] * x[:, 1] + nrm[:, 2] * dz)
    bound = facing * (A + (np.abs(nrm[:, 0]) + np.abs(nrm[:, 1])) * ext) / dz
    return 64 * EPS * bound + 1e-300


@pytest.mark.parametrize("kind", ["exact", "shift_invariant"])
def test_banded_irradiance_equals_the_dense_sums(setup, kind):
    """2 × 2 measures of 24 × 20 cells: most bands are a few cells, so the banded path runs."""
    model = random_model(setup, seed=5, channels=("R", "G", "B"), n_u=2, n_v=2, n_s=24, n_t=20)
    if kind == "shift_invariant":
        model = model.to_shift_invariant()
    rng = np.random.default_rng(7)
    x, nrm = _points(model, rng, 32, near_s=True)
    fast = model.irradiance(x, nrm)
    ref = model._irradiance_dense(x, nrm)
    tol = _tolerance(model, x, nrm)
    assert np.all(np.isfinite(fast))
    assert np.all(np.abs(fast - ref).max(axis=1) <= tol), np.max(np.abs(fast - ref).max(axis=1) / tol)
    assert np.abs(ref).max() > 0


def test_banded_path_on_small_sensors_and_subdivisions(setup, monkeypatch):
    """The test models' 4 × 3 sensors normally take the dense sum (at most _DENSE_CELLS
    cells); with that threshold at 0 the band runs there too, each image only a few cells
    wide, and with explicit sub-blocks (the horizon split and the shift-invariant midpoint
    rule on nsub² blocks per support)."""
    monkeypatch.setattr(model_module, "_DENSE_CELLS", 0)
    rng = np.random.default_rng(3)
    for kind, subdivisions in (("exact", 3), ("shift_invariant", None)):
        model = random_model(setup, seed=9, kind=kind, channels=("R", "G", "B"), n_u=2, n_v=2)
        x, nrm = _points(model, rng, 16)
        fast = model.irradiance(x, nrm, subdivisions=subdivisions)
        ref = model._irradiance_dense(x, nrm, subdivisions=subdivisions)
        tol = _tolerance(model, x, nrm)
        assert np.all(np.abs(fast - ref).max(axis=1) <= tol), (kind, subdivisions)


def test_banded_irradiance_on_m_and_chunks():
    """Points exactly on M (α = 1: the cell under x takes the whole support) and across
    chunk boundaries: the banded path agrees with the dense one, and E on M is
    Σ_ij L_ij,kl(x)·∫φ_ij(y)·n·(y − x) dy·(d²/Δz³) — positive for a positive model."""
    model = random_model("A", seed=2, n_s=24, n_t=20)
    model = replace(model, coefficients=np.abs(model.coefficients))
    geo = model.geometry
    rng = np.random.default_rng(1)
    x = np.stack([rng.uniform(-0.05, 0.05, 30), rng.uniform(-0.05, 0.05, 30), np.full(30, geo.z_s + geo.d)], 1)
    nrm = np.array([0.0, 0.0, -1.0])
    fast = model.irradiance(x, nrm, chunk=7)
    ref = model._irradiance_dense(x, nrm)
    assert np.all(np.abs(fast - ref) <= 64 * EPS * np.abs(ref).max(axis=1, keepdims=True) + 1e-300)
    assert np.count_nonzero(ref > 0) > 10


@pytest.mark.parametrize("kind", ["exact", "shift_invariant"])
def test_threads_give_the_same_bits(setup, kind, monkeypatch):
    """The measures summed on 1, 2 or 5 threads (more threads than CPUs and than the
    model's 6 measures) give E to the bit: each measure's part is added in measure order.
    3 × 2 measures of 24 × 20 cells, tilted and grazing normals (the horizon split), points
    near S (the dense branch inside the banded path), chunks of 9 points; the threshold
    below which a chunk stays on one thread is set to 0 so that the threads run."""
    from nearfield.errors import ConfigError
    monkeypatch.setattr(model_module, "_THREADED_CELLS", 0)
    calls = []
    real = model_module.ThreadPoolExecutor
    monkeypatch.setattr(model_module, "ThreadPoolExecutor",
                        lambda *a, **k: calls.append(a) or real(*a, **k))
    model = random_model(setup, seed=11, kind=kind, channels=("R", "G", "B"), n_u=3, n_v=2, n_s=24, n_t=20)
    x, nrm = _points(model, np.random.default_rng(4), 40, near_s=True)
    one = model.irradiance(x, nrm, threads=1, chunk=9)
    assert np.count_nonzero(one) > 40
    assert not calls
    for threads in (2, 5):
        assert np.array_equal(model.irradiance(x, nrm, threads=threads, chunk=9), one), threads
    assert {a[0] for a in calls} == {2, 5}
    with pytest.raises(ConfigError, match="threads must be ≥ 1, got 0"):
        model.irradiance(x, nrm, threads=0)


def test_default_threads_take_a_cluster_workers_share(monkeypatch):
    """In a local cluster's worker (THREADS_ENV set by open_client) the sums take that
    share of the cores; elsewhere every CPU the process may use."""
    from nearfield.cluster import THREADS_ENV
    monkeypatch.delenv(THREADS_ENV, raising=False)
    every = model_module.default_threads()
    assert every >= 1
    monkeypatch.setenv(THREADS_ENV, "3")
    assert model_module.default_threads() == 3
    monkeypatch.setenv(THREADS_ENV, "0")
    assert model_module.default_threads() == every
