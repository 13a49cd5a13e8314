"""The true source for a renderer: the synthetic source a dataset was simulated from, as
Mitsuba scene-dict entries placed anywhere in a scene (DESIGN §8).

:func:`true_source` gives the entries that :mod:`.volpath` puts in the rig — one ``disk``
per kernel patch with the ``"nearfield_source"`` Python emitter, or a
``"nearfield_point_source"`` for a point source — at a rigid ``pose`` (source frame →
world); the kernels evaluate radiance in the source frame, so they are wrapped to take
world positions and directions (:class:`PosedKernel`). ``recorded`` restricts the source to
the rays an acquisition records (:class:`RecordedKernel`): what a perfect model of the
dataset would emit. The ``reflector_flashlight`` is not a kernel but traced geometry
(:func:`nearfield.acquire.flashlight.build_scene`), and a ``ray_file`` has only its rays:
:func:`true_source` refuses both.
"""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from nearfield.errors import ConfigError
from nearfield.geometry import TwoPlaneGeometry
from nearfield.mitsuba_emitter import black_bsdf

from .sources import Source
from .volpath import load_with_kernel, rigid_frame, source_emitter

__all__ = ["true_source", "PosedKernel", "RecordedKernel"]


class PosedKernel:
    """A source kernel placed in the world by the rigid ``pose`` (source frame → world):
    positions and directions are taken back to the source frame before evaluation."""

    def __init__(self, mi, kernel, pose: np.ndarray):
        import drjit as dr
        self.mi, self.inner, self.pose = mi, kernel, pose
        self._t = [dr.opaque(mi.Float, float(pose[k, 3])) for k in range(3)]
        self._ax = [[dr.opaque(mi.Float, float(pose[k, a])) for k in range(3)] for a in range(3)]
        if hasattr(kernel, "src") and hasattr(kernel.src, "position"):
            pos = pose @ np.append(np.asarray(kernel.src.position, np.float64), 1.0)
            self.src = SimpleNamespace(position=tuple(pos[:3]))

    def _v(self, w):
        import drjit as dr
        mi = self.mi
        return mi.Vector3f(*(dr.dot(w, mi.Vector3f(*self._ax[a])) for a in range(3)))

    def _p(self, p):
        mi = self.mi
        q = self._v(p - mi.Point3f(*self._t))
        return mi.Point3f(q.x, q.y, q.z)

    def emitted(self, p, index, w, sampler=None, active=True):
        return self.inner.emitted(self._p(p), index, self._v(w), sampler, active)

    def intensity(self, w):
        return self.inner.intensity(self._v(w))


class RecordedKernel:
    """A source kernel (source frame) whose radiance is kept only on the rays that an
    acquisition of ``geometry`` records: a ray leaving the source at p in direction ω
    (ω_z > 0) counts iff, for some position ij, it crosses S (z = z_s) inside the support of
    φ_ij (centre c_ij ± ``support``·h per axis, ``support`` in units of h) and M
    (z = z_s + d) inside the cells of image ij. Setup B (every image on the same cells):
    one S box (grid extent ± support) times one M box; setup A: one pair of boxes per
    position (unrolled; a few hundred at most). Rays with ω_z ≤ 0 give 0."""

    def __init__(self, mi, kernel, geometry: TwoPlaneGeometry, support: float):
        self.mi, self.inner = mi, kernel
        for name in ("src", "patches", "pmf"):
            if hasattr(kernel, name):
                setattr(self, name, getattr(kernel, name))
        g, px = geometry.grid, geometry.pixels
        self.z_s, self.z_m = float(geometry.z_s), float(geometry.z_s + geometry.d)
        ext_s, ext_t = px.n_s * px.pitch_s, px.n_t * px.pitch_t
        boxes = []
        for i in range(g.n_u):
            for j in range(g.n_v):
                (u0, u1), (v0, v1) = g.support_box(support, i, j)
                s0, t0 = (float(x) for x in px.origins[i, j])
                boxes.append(((u0, u1), (v0, v1), (s0, s0 + ext_s), (t0, t0 + ext_t)))
        if np.all(px.origins == px.origins[0, 0]):      # setup B: the union is a product
            b = np.array(boxes)
            boxes = [((b[:, 0, 0].min(), b[:, 0, 1].max()), (b[:, 1, 0].min(), b[:, 1, 1].max()),
                      boxes[0][2], boxes[0][3])]
        self.boxes = boxes

    def __getattr__(self, name):
        # sampling (sample_emission, patches, …) is the inner kernel's: only radiance is masked
        inner = self.__dict__.get("inner")
        if inner is None:
            raise AttributeError(name)
        return getattr(inner, name)

    def recorded(self, p, w):
        """Mask (Dr.Jit Bool) of the rays (p, w) (source frame) the acquisition records."""
        import drjit as dr
        mi = self.mi
        fwd = w.z > 0
        wz = dr.select(fwd, w.z, 1.0)
        a, b = (self.z_s - p.z) / wz, (self.z_m - p.z) / wz
        yu, yv = dr.fma(a, w.x, p.x), dr.fma(a, w.y, p.y)
        xs, xt = dr.fma(b, w.x, p.x), dr.fma(b, w.y, p.y)
        ok = mi.Bool(False)
        for (u0, u1), (v0, v1), (s0, s1), (t0, t1) in self.boxes:
            ok |= ((yu >= u0) & (yu <= u1) & (yv >= v0) & (yv <= v1)
                   & (xs >= s0) & (xs <= s1) & (xt >= t0) & (xt <= t1))
        return fwd & ok

    def emitted(self, p, index, w, sampler=None, active=True):
        import drjit as dr
        return dr.select(self.recorded(p, w), self.inner.emitted(p, index, w, sampler, active), 0.0)

    def intensity(self, w):
        import drjit as dr
        mi = self.mi
        p = mi.Point3f(*(float(x) for x in self.src.position))
        return dr.select(self.recorded(p, w), self.inner.intensity(w), 0.0)


def true_source(mi, source: Source, pose=None, *, recorded: tuple | None = None,
                name: str = "nearfield_truth") -> dict:
    """Scene-dict entries (name → dict or loaded emitter) of ``source`` placed by the rigid
    4×4 ``pose`` (source frame → world; default identity), in metres. Area sources: one
    black ``disk`` per kernel patch, entries ``{name}_{k}``; point sources: one point
    emitter ``{name}``. ``recorded``: (geometry, support) of an acquisition whose recorded
    rays alone are kept (:class:`RecordedKernel`; support in units of h)."""
    if source.type_name == "reflector_flashlight":
        raise ConfigError("the reflector_flashlight's truth is its traced geometry "
                          "(nearfield.acquire.flashlight.build_scene), not a source kernel")
    if source.rays_given:
        raise ConfigError(f"source.type = {source.type_name!r}: a ray set has no radiance function to "
                          "place in a scene; its truth is the rays binned on the truth planes")
    pose = np.eye(4) if pose is None else np.asarray(pose, np.float64)
    T = mi.ScalarTransform4f
    inner = source.kernel(mi)
    if recorded is not None:
        geometry, support = recorded
        inner = RecordedKernel(mi, inner, geometry, support)
    kernel = PosedKernel(mi, inner, pose)
    if source.delta:
        return {name: load_with_kernel(mi, kernel, {"type": "nearfield_point_source",
                                                    "units_per_metre": 1.0})}
    out = {}
    R = pose[:3, :3]
    for k, (centre, normal, radius, pmf) in enumerate(kernel.inner.patches):
        c = pose[:3, :3] @ np.asarray(centre, np.float64) + pose[:3, 3]
        n = R @ np.asarray(normal, np.float64)
        M = rigid_frame(c, n, 1.0)
        out[f"{name}_{k}"] = {
            "type": "disk", "bsdf": black_bsdf(),
            "to_world": T(M) @ T().scale([radius, radius, 1.0]),
            "emitter": source_emitter(mi, kernel, k, c, n, radius, pmf, 1.0)}
    return out
