"""The emitter's packed alias-table records (render/emitter.py, ``sample_ray_local``): every
particle's weight is the measure's L_n,c·h_u h_v A·(Σa/a_n) (times G(y, m) for the
shift-invariant model), for signed one- and three-channel models with zero measures."""
from __future__ import annotations

import numpy as np
import pytest

from nearfield.geometry import Grid, PixelMapping, TwoPlaneGeometry
from nearfield.model import LightFieldModel
from nearfield.render import emitter as E

N_S, N_T = 6, 5
#: float32 error of a packed weight relative to Σ_c|w_c|: the scale, the fraction and their
#: product each round once (3 units of 2⁻²⁴), the last channel's 1 − Σ|f_c| adds two
#: subtractions, and the shift-invariant R_n⁴/R⁴ about ten more operations: 32 units bound it
TOL = 32 * 2.0 ** -24


def _model(kind, n_c, seed=0):
    """One measure ij (so that a ray's cell kl names its measure n), 6×5 cells, signed
    coefficients, two zero cells."""
    grid = Grid.centred(1, 1, 0.01)
    px = PixelMapping.fixed(grid, N_S, N_T, 0.5 / N_S)
    c = np.random.default_rng(seed).normal(size=(1, 1, N_T, N_S, n_c)) + 0.3
    c[0, 0, 1, 2] = 0.0
    c[0, 0, 4, 0] = 0.0
    names = ("R", "G", "B") if n_c == 3 else ("Y",)
    return LightFieldModel(TwoPlaneGeometry(0.02, 0.88, grid, px), "bell", c.astype(np.float32), kind, names)


@pytest.mark.parametrize("n_c", [1, 3])
@pytest.mark.parametrize("kind", ["exact", "shift_invariant"])
def test_particle_weights_are_the_measures(mi, kind, n_c):
    model = _model(kind, n_c)
    em = mi.load_dict(E.emitter_dict(model, mi=mi)).emitter()
    n = 20_000
    rng = np.random.default_rng(1)
    u = [mi.Float(rng.random(n, dtype=np.float32)) for _ in range(5)]
    pu, pv, ps, pt, w = em.sample_ray_local(u[0], mi.Point2f(u[1], u[2]), mi.Point2f(u[3], u[4]))
    pu, pv, ps, pt = (np.array(a, np.float64) for a in (pu, pv, ps, pt))
    w = np.array([np.array(a, np.float64) for a in w])          # (n_c, n)
    geo = model.geometry
    o = geo.pixels.origins[0, 0]
    xs, xt = (ps - o[0]) / geo.pixels.pitch_s, (pt - o[1]) / geo.pixels.pitch_t
    k, l = np.floor(xs).astype(int), np.floor(xt).astype(int)
    # rays on a cell edge (float32 round-off of s, t) cannot name their cell: left out
    inside = np.minimum(np.abs(xs - np.rint(xs)), np.abs(xt - np.rint(xt))) > 1e-4
    assert inside.mean() > 0.99
    k, l, w = k[inside], l[inside], w[:, inside]
    meas = model.measurements()[0, 0]                            # (n_t, n_s, n_c)
    a = np.abs(meas).sum(axis=-1)
    assert np.all(a[l, k] > 0), "a zero measure was emitted"
    L = model.coefficients[0, 0].astype(np.float64)[l, k]        # (rays, n_c)
    want = L.T * (geo.grid.cell_area * geo.pixels.cell_area * a.sum() / a[l, k])
    if kind == "shift_invariant":
        r2 = geo.d ** 2 + (ps[inside] - pu[inside]) ** 2 + (pt[inside] - pv[inside]) ** 2
        want = want * geo.d ** 2 / r2 ** 2
    err = np.abs(w - want).max(axis=0) / np.abs(want).sum(axis=0)
    assert err.max() < TOL, err.max()
