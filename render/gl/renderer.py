"""One-pass moderngl renderer of scenes lit by light-field models (DESIGN §8).

Each measure ij of each model is a projective-textured light at c_ij with its own shadow
map (one layer of a GL_DEPTH_COMPONENT32F texture array, all layers filled by one
instanced draw through a layered framebuffer, see :mod:`.context`); the measure images
live in one texture array (one layer per measure); one lighting pass sums every measure
(``shaders/lighting_fs.glsl`` has the formulas and their derivation from
:mod:`nearfield.model`). The approximations are compile-time ``#define`` switches
(:class:`GLOptions`; DESIGN §11: no uniform ``if``).

Camera: Mitsuba's ``perspective`` sensor (horizontal ``fov``, look-at frame, pixel centres
at (k + ½)/W) and box pixel filter: the image is rendered at ``supersample``² sub-pixels
per pixel (regular grid) and box-averaged, so with ``supersample`` > 1 silhouettes approach
Mitsuba's pixel integrals; smooth regions agree at any ``supersample``.

Units: the image is linear radiance [W m⁻² sr⁻¹ in the model's units], like
:func:`nearfield.render.mitsuba_render.render_model` (direct lighting only: that function
with ``max_depth=2``). Each model's S rectangle is drawn black (Mitsuba's render gives it
a black BSDF) and casts no shadow (light leaves S toward +z).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, fields, replace
from importlib import resources
from typing import Sequence

import numpy as np

from nearfield.errors import ConfigError
from nearfield.model import LightFieldModel
from nearfield.modelfile import float16_scale
from nearfield.render.scene import Camera, Scene
from nearfield.srgbe import encode

from .context import RawGL, check_framebuffer_size, gl_size_limit
from .lightmap import BAKE_FORMAT, FRAME_FORMAT, build_atlas
from .meshes import VERTEX_FLOATS, VERTEX_FORMAT, plastic_rows, scene_batches, with_black

__all__ = ["GLOptions", "OPTION_CHOICES", "FrameTimings", "GLRenderer", "camera_matrices",
           "basis_nodes", "shader_source", "rough_plastic_table", "rough_reflectance"]

#: Allowed values of every :class:`GLOptions` field (the GUI builds its panel from it).
OPTION_CHOICES: dict[str, tuple] = {
    "lookup": ("centre", "footprint", "samples"),
    "filtering": ("linear", "nearest"),
    "samples": (1, 4, 9, 16, 25, 36, 64),
    "shadows": ("none", "hard", "pcf", "per_sample"),
    "storage": ("float32", "float16", "srgbe"),
    "shadow_size": (256, 512, 1024, 2048),
    "supersample": (1, 2, 3, 4, 6, 8),
    "cache": ("auto", "none", "lightmap"),
    "lightmap_texel": (10, 2, 5, 20, 50, 100),
}

#: shadow-pass strategies into the one depth texture array: "per_layer" (one draw per layer,
#: no state change but the attached layer; faster on llvmpipe, bench/bench_gl.py) or
#: "layered" (one instanced draw, gl_Layer from the vertex or geometry shader)
SHADOW_DRAWS = ("per_layer", "layered")
#: shadow map depth format: 24-bit normalised linear depth (steps of 6e-8 of the scene depth,
#: ~0.3 µm at 5 m), the format moderngl's own depth textures (the baseline's) use
DEPTH_BITS = 24
#: most bytes the per-sample shadow maps may take (their size shrinks to fit)
PER_SAMPLE_BYTES = 512 * 2 ** 20


@dataclass(frozen=True)
class GLOptions:
    """Compile-time switches of the GPU renderer (each becomes a ``#define``)."""

    lookup: str = "samples"
    """``centre``: the seed's shift-invariant approximation, texture L^a at the cell hit from
    the measure centre c_ij (point light); ``footprint``: the same point light, texture
    averaged over the support's image on M (mip level, the seed's mip-map/summed-area
    idea); ``samples``: K product nodes per basis support, the exact model's integral
    (converges to the exact direct lighting as K grows)."""
    filtering: str = "linear"
    """``linear``: bilinear texture filtering (``samples``: each node's stratum averaged
    exactly over its image on M); ``nearest``: one cell (the seed's blocky look; for
    ``samples`` the midpoint rule)."""
    samples: int = 16
    """K nodes per support for ``lookup="samples"`` (a perfect square, √K per axis)."""
    shadows: str = "pcf"
    """``none``; ``hard`` (one shadow map at c_ij per measure, one depth test);
    ``pcf`` (the same maps, percentage-closer filter: 4 bilinear compares at ±½ texel =
    a 3×3-texel tent); ``per_sample``
    (``samples`` only: one shadow map per node, sizes shrink to fit 512 MiB)."""
    storage: str = "float32"
    """Measure texture format: ``float32``, ``float16``, ``srgbe`` (8-bit RGBA signed RGBE,
    decoded in the shader before filtering)."""
    shadow_size: int = 1024
    """Shadow map side [texels]."""
    supersample: int = 1
    """Sub-pixels per pixel side (box-averaged, like Mitsuba's box filter)."""
    cache: str = "auto"
    """``lightmap``: the diffuse surfaces' outgoing radiance is computed once into a
    world-space atlas (:mod:`.lightmap`: both sides of every point, the same shader) and each
    frame looks it up bilinearly, so frames that only move the camera skip the light's work;
    recomputed when a light pose or another option changes; glossy and rough-plastic
    surfaces are shaded per pixel. ``none``: every frame shades every pixel. ``auto``:
    ``lightmap`` in the viewer, ``none`` elsewhere (``render --backend gl``)."""
    lightmap_texel: int = 10
    """Largest lightmap sample spacing on a surface [mm] (coarser when the scene's atlas would
    exceed :data:`.lightmap.LIGHTMAP_TEXELS`; :attr:`GLRenderer.lightmap_texel` says)."""

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if v not in OPTION_CHOICES[f.name] or (isinstance(v, bool)):
                raise ConfigError(f"GL option {f.name}={v!r}: expected one of "
                                  f"{', '.join(str(c) for c in OPTION_CHOICES[f.name])}")
        if self.shadows == "per_sample" and self.lookup != "samples":
            raise ConfigError("GL option shadows=per_sample needs lookup=samples")

    @property
    def nodes_per_axis(self) -> int:
        return int(round(np.sqrt(self.samples))) if self.lookup == "samples" else 1

    def defines(self) -> dict[str, str]:
        """The ``#define``s these options compile to."""
        return {f"LOOKUP_{self.lookup.upper()}": "1", f"FILTER_{self.filtering.upper()}": "1",
                "KA": str(self.nodes_per_axis), f"SHADOW_{self.shadows.upper()}": "1",
                f"STORAGE_{self.storage.upper()}": "1", "SHADOW_SIZE": str(self.shadow_size),
                "SUPERSAMPLE": str(self.supersample)}

    @classmethod
    def parse(cls, items: Sequence[str], base: "GLOptions | None" = None) -> "GLOptions":
        """Options from ``key=value`` strings (the CLI's ``--option``), on top of ``base``."""
        kw = {}
        names = {f.name: f for f in fields(cls)}
        for item in items:
            key, sep, value = str(item).partition("=")
            key, value = key.strip(), value.strip()
            if not sep or key not in names:
                raise ConfigError(f"--option {item!r}: expected key=value with key one of {', '.join(names)}")
            choices = OPTION_CHOICES[key]
            if isinstance(choices[0], int):
                try:
                    value = int(value)
                except ValueError:
                    raise ConfigError(f"--option {key}={value!r}: expected one of "
                                      f"{', '.join(map(str, choices))}") from None
            if value not in choices:
                raise ConfigError(f"--option {key}={value!r}: expected one of {', '.join(map(str, choices))}")
            kw[key] = value
        return replace(base or cls(), **kw)


@dataclass
class FrameTimings:
    """Wall-clock milliseconds of one frame, each pass timed after ``ctx.finish()`` (GPU
    timer queries under-report on llvmpipe); ``shadow_ms`` is 0 when the maps were reused,
    ``bake_ms`` (the lightmap, ``cache="lightmap"``) 0 when it was."""
    shadow_ms: float
    lighting_ms: float
    total_ms: float
    bake_ms: float = 0.0


def shader_source(name: str) -> str:
    return resources.files("nearfield.render.gl").joinpath("shaders", name).read_text(encoding="utf-8")


def compose_shader(name: str, defines: dict[str, str]) -> str:
    from nearfield.srgbe import GLSL_DECODE
    head = "#version 450 core\n" + "".join(f"#define {k} {v}\n" for k, v in defines.items())
    return head + (shader_source(name).replace("SRGBE_DECODE", GLSL_DECODE)
                   .replace("DISPLAY_ENCODE", shader_source("display_encode.glsl")))


def camera_matrices(camera: Camera, near: float = 1e-2, far: float = 1e3, aspect_size=None):
    """(view_proj 4×4, camera position): Mitsuba's perspective sensor (``fov`` horizontal,
    frame from look_at/up) as a GL projection (NDC y up: row 0 of the GL image is the
    bottom)."""
    o = np.asarray(camera.position, np.float64)
    f = np.asarray(camera.look_at, np.float64) - o
    f /= np.linalg.norm(f)
    left = np.cross(np.asarray(camera.up, np.float64), f)
    left /= np.linalg.norm(left)
    up = np.cross(f, left)
    right = -left
    V = np.eye(4)
    V[0, :3], V[1, :3], V[2, :3] = right, up, -f
    V[:3, 3] = -V[:3, :3] @ o
    w, h = aspect_size or (camera.width, camera.height)
    sx = 1.0 / np.tan(np.radians(camera.fov) / 2)
    sy = sx * w / h
    P = np.zeros((4, 4))
    P[0, 0], P[1, 1] = sx, sy
    P[2, 2], P[2, 3] = -(far + near) / (far - near), -2 * far * near / (far - near)
    P[3, 2] = -1.0
    return P @ V, o


def basis_nodes(basis, ka: int) -> np.ndarray:
    """(ka, 4) rows (ξ, Δξ, weight, 0), units of h: stratum a = [F⁻¹(a/ka), F⁻¹((a+1)/ka)]
    of the basis CDF F (mass 1/ka each), ξ its φ-weighted centroid (so the linear factor
    n·(y − x) is integrated exactly per stratum), Δξ its width."""
    edges = basis.inverse_cdf(np.arange(ka + 1) / ka)
    edges[0], edges[-1] = -basis.support, basis.support
    mass = basis.interval_integral(edges[:-1], edges[1:])
    centroid = basis.interval_moment(edges[:-1], edges[1:]) / mass
    out = np.zeros((ka, 4))
    out[:, 0], out[:, 1], out[:, 2] = centroid, np.diff(edges), mass / basis.integral
    return out


def _fresnel(cos_i, eta):
    """Unpolarised dielectric Fresnel reflectance (eta = n_t/n_i; 1 on total reflection)."""
    s2 = (1 - cos_i ** 2) / eta ** 2
    ct = np.sqrt(np.maximum(1 - s2, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):   # 0/0 at grazing: masked below
        rs = (cos_i - eta * ct) / (cos_i + eta * ct)
        rp = (eta * cos_i - ct) / (eta * cos_i + ct)
    return np.where(s2 >= 1, 1.0, np.nan_to_num(0.5 * (rs ** 2 + rp ** 2), nan=1.0))


def rough_reflectance(mu, alpha: float, eta: float, n: int = 256) -> np.ndarray:
    """Directional albedo of the GGX dielectric interface's reflection lobe,
    R(μ) = ∫ F(w_i·m) D(m) G(w_i, w_o) / (4 cos θ_i) dω_o (Mitsuba's
    ``MicrofacetDistribution::eval_reflectance``), for incidence cos θ_i = μ. With
    dω_o = 4 (w_i·m) dω_m and m drawn from D(m) cos θ_m (tan²θ_m = α² u/(1 − u)) on an
    n × n/4 midpoint grid: R = E[F·G·(w_i·m)/(μ cos θ_m)]."""
    mu = np.atleast_1d(np.asarray(mu, np.float64))
    u = (np.arange(n) + 0.5) / n
    ph = 2 * np.pi * (np.arange(n // 4) + 0.5) / (n // 4)
    t2 = alpha ** 2 * u / (1 - u)
    ct = 1 / np.sqrt(1 + t2)
    st = np.sqrt(1 - ct ** 2)
    m = np.stack([np.outer(st, np.cos(ph)), np.outer(st, np.sin(ph)), np.outer(ct, np.ones_like(ph))], -1)
    out = np.empty(mu.shape)

    def g1(v, vm):
        t2v = (1 - v[..., 2] ** 2) / v[..., 2] ** 2 * alpha ** 2
        return np.where(vm * v[..., 2] > 0, 2 / (1 + np.sqrt(1 + t2v)), 0.0)
    for k, c in enumerate(mu):
        wi = np.array([np.sqrt(1 - c * c), 0.0, c])
        d = m @ wi
        wo = 2 * d[..., None] * m - wi
        ok = (d > 0) & (wo[..., 2] > 0)
        G = g1(np.broadcast_to(wi, wo.shape), d) * g1(np.where(ok[..., None], wo, [0, 0, 1.0]), d)
        val = _fresnel(np.clip(d, 0, 1), eta) * G * d / (c * m[..., 2])
        out[k] = np.where(ok, val, 0.0).mean()
    return out


def rough_plastic_table(alpha: float, ior: float) -> np.ndarray:
    """(65,) float32: Mitsuba 3 roughplastic's external transmittance t(μ_i) = 1 − R(μ_i, η)
    at μ_i = max(i/63, 1e-6), i < 64, then its internal reflectance
    R_int = 2·mean_i(R(μ_i, 1/η)·μ_i); η = ior / 1.000277 (air outside).

    The integration costs ~0.15 s of CPU (2 × 64 × 16 384 GGX evaluations), so the table is
    kept per process and on disk (:func:`plastic_cache_dir`; one ``.npy`` per (α, ior),
    keyed by the exact float values and by the bytecode of the functions that compute
    it, so a change to the maths is never served a stale table). The cached bytes are the
    computed ones: the result does not depend on the cache."""
    return _plastic_table_cached(float(alpha), float(ior)).copy()


def plastic_cache_dir():
    """Folder of the on-disk cache of :func:`rough_plastic_table`: ``$NEARFIELD_CACHE_DIR``
    (empty: no disk cache), else ``$XDG_CACHE_HOME/nearfield``, else ``~/.cache/nearfield``;
    None when disabled."""
    import os
    from pathlib import Path
    env = os.environ.get("NEARFIELD_CACHE_DIR")
    if env is not None:
        return Path(env) if env.strip() else None
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "nearfield"


def _plastic_code_key() -> str:
    import hashlib
    import marshal
    h = hashlib.sha256(np.__version__.encode())
    for f in (_fresnel, rough_reflectance, _rough_plastic_table_uncached):
        c = f.__code__
        h.update(marshal.dumps((c.co_code, c.co_consts, c.co_names)))
    return h.hexdigest()[:16]


_PLASTIC_TABLES: dict[tuple[float, float], np.ndarray] = {}


def _plastic_table_cached(alpha: float, ior: float) -> np.ndarray:
    key = (alpha, ior)
    if key in _PLASTIC_TABLES:
        return _PLASTIC_TABLES[key]
    folder = plastic_cache_dir()
    path = None
    if folder is not None:
        path = folder / f"rough_plastic_{alpha.hex()}_{ior.hex()}_{_plastic_code_key()}.npy"
        try:
            tab = np.load(path, allow_pickle=False)
            if tab.dtype == np.float32 and tab.shape == (65,) and np.isfinite(tab).all():
                _PLASTIC_TABLES[key] = tab
                return tab
        except (OSError, ValueError, EOFError):
            pass                  # absent or unreadable: compute (and rewrite) it
    tab = _rough_plastic_table_uncached(alpha, ior)
    _PLASTIC_TABLES[key] = tab
    if path is not None:
        try:
            from nearfield.io import atomic_path
            with atomic_path(path) as tmp:
                with open(tmp, "wb") as f:
                    np.save(f, tab, allow_pickle=False)
        except OSError:
            pass                  # a read-only or full cache only costs the next start time
    return tab


def _rough_plastic_table_uncached(alpha: float, ior: float) -> np.ndarray:
    eta = ior / 1.000277
    mu = np.maximum(np.arange(64) / 63.0, 1e-6)
    t = 1 - rough_reflectance(mu, alpha, eta)
    r_int = 2 * np.mean(rough_reflectance(mu, alpha, 1 / eta) * mu)
    return np.append(t, r_int).astype(np.float32)


def _variance_width(basis) -> float:
    """√(12·Var φ): the width of the box with φ's variance (units of h)."""
    b = basis.support
    x = np.linspace(-b, b, 4001)
    w = basis.value(x)
    var = np.trapezoid(w * x * x, x) / np.trapezoid(w, x)
    return float(np.sqrt(12 * var))


def _pow2(n: int) -> int:
    return 1 << max(int(n) - 1, 0).bit_length()


def _frustum(l, r, b, t, n, f) -> np.ndarray:
    """World-from-view frustum with the view looking along +Z (clip w = Z)."""
    P = np.zeros((4, 4))
    P[0, 0], P[0, 2] = 2 * n / (r - l), -(r + l) / (r - l)
    P[1, 1], P[1, 2] = 2 * n / (t - b), -(t + b) / (t - b)
    P[2, 2], P[2, 3] = (f + n) / (f - n), -2 * f * n / (f - n)
    P[3, 2] = 1.0
    return P


def vertex_attributes(prog, vbo, layout: str = VERTEX_FORMAT, attributes=("in_pos", "in_nrm", "in_rgb", "in_par")):
    """(vbo, format, names…) for the vertex ``layout`` (default :data:`VERTEX_FORMAT`) with
    the attribute names ``attributes``, skipping (padding over) those the compiler dropped
    from ``prog``."""
    fmt, names = [], []
    for f, name in zip(layout.split(), attributes):
        if name in prog:
            fmt.append(f)
            names.append(name)
        else:
            fmt.append(f"{int(f[0]) * 4}x")
    return (vbo, " ".join(fmt), *names)


class GLRenderer:
    """Direct lighting of ``scene`` by ``models`` (see the module docstring).

    ``poses``: 4×4 rigid transforms per model (default ``scene.light`` for each); the
    model frame → world is ``pose @ model.pose`` (:func:`nearfield.render.emitter.model_to_world`).
    """

    #: whether the shadow pass draws with this class's shadow programs (the seed baseline
    #: has its own)
    _uses_onepass_shadows = True

    #: texture units: 0 measures, 1 shadow array, 2 shadow matrices, 3-5 baseline maps
    def __init__(self, ctx, scene: Scene, models: Sequence[LightFieldModel],
                 poses: Sequence[np.ndarray] | None = None, options: GLOptions = GLOptions(), *,
                 shadow_draws: str = "per_layer"):
        from nearfield.model import check_float32_model
        from nearfield.render.emitter import model_to_world
        if shadow_draws not in SHADOW_DRAWS:
            raise ConfigError(f"shadow_draws must be one of {', '.join(SHADOW_DRAWS)}, got {shadow_draws!r}")
        #: how the shadow pass fills the depth array: one draw per layer
        #: (glFramebufferTextureLayer) or one instanced draw into the layered attachment
        self.shadow_draws = shadow_draws
        self._model_to_world = model_to_world
        self.ctx = ctx
        self.gl = RawGL(ctx)
        self.scene = scene
        self.models = list(models)
        if not self.models:
            raise ConfigError("the GL renderer needs at least one light-field model")
        for k, m in enumerate(self.models):
            if m.n_channels not in (1, 3):
                raise ConfigError(f"model {k}: {m.n_channels} channels; the renderer takes 1 (Y) or 3 (RGB)")
            check_float32_model(m, f"GL renderer: model {k}")
        poses = [scene.light] * len(self.models) if poses is None else list(poses)
        if len(poses) != len(self.models):
            raise ConfigError(f"{len(poses)} poses for {len(self.models)} models")
        self._poses = [np.asarray(p, np.float64) for p in poses]
        self._world = [model_to_world(m, p) for m, p in zip(self.models, self._poses)]
        self._options = options
        self._camera = scene.camera
        self._layers = [m.geometry.grid.n_u * m.geometry.grid.n_v for m in self.models]
        self._first = np.concatenate([[0], np.cumsum(self._layers)[:-1]]).astype(int)
        self.n_layers = int(sum(self._layers))
        self._tex_size = (_pow2(max(m.geometry.pixels.n_s for m in self.models)),
                          _pow2(max(m.geometry.pixels.n_t for m in self.models)))
        self._w_phi = [_variance_width(m.basis) for m in self.models]
        self._build_geometry()
        self._res = {}            # GL objects by role
        self._tex_key = self._prog_key = self._shadow_key = None
        self._shadow_dirty = True
        self._fb_size = None
        #: shadow passes rendered so far (a pass is skipped when nothing moved)
        self.shadow_passes = 0
        #: lightmap bakes so far (``cache="lightmap"``: one per light / option change)
        self.lightmap_bakes = 0
        self._atlas = None
        self._atlas_texel = None       # the texel [m] the atlas was built for
        self._bake_key = None
        self._lightmap_dirty = True
        self._pp_key = None            # the programs the per-pixel split's VAOs were made with
        #: the camera of the last frame when it went straight to a display target
        #: (:meth:`render_display`): its RGBA32F frame is drawn on demand (:meth:`image`)
        self._pending_camera = None
        self._lm_order_cam = None      # the camera the lightmap draws' order was made for
        #: with the cache, draw frames per pixel while the lightmap is stale instead of baking
        #: it first (the viewer: a light move shows at once; :meth:`bake` when the camera moves)
        self.defer_bake = False
        self._setup()

    # -- public -------------------------------------------------------------------------
    @property
    def options(self) -> GLOptions:
        return self._options

    def set_options(self, options: GLOptions) -> None:
        """Switch options: recompiles programs / re-uploads textures / re-allocates shadow
        maps only where the change needs it."""
        if not isinstance(options, GLOptions):
            raise ConfigError(f"expected GLOptions, got {type(options).__name__}")
        self._draw_pending_image()
        self._options = options
        self._setup()

    def set_light_pose(self, index: int, matrix) -> None:
        """Place model ``index`` with the rigid 4×4 ``matrix`` (model frame → world is
        ``matrix @ model.pose``); the shadow maps are re-rendered on the next frame."""
        if not 0 <= index < len(self.models):
            raise ConfigError(f"light index {index} out of range (0..{len(self.models) - 1})")
        M = np.asarray(matrix, np.float64)
        self._draw_pending_image()
        self._world[index] = self._model_to_world(self.models[index], M)
        self._poses[index] = M
        self._build_emitter_quads()
        self._shadow_dirty = True
        self._lightmap_dirty = True
        self._setup_shadow_matrices()

    def invalidate_shadows(self) -> None:
        """Re-render the shadow maps on the next frame (benchmarks time every pass)."""
        self._shadow_dirty = True

    def invalidate_cache(self) -> None:
        """Recompute the lightmap (``cache="lightmap"``) on the next frame, as a light move
        would (benchmarks and tests: the recomputed frame equals the cached one)."""
        self._draw_pending_image()
        self._lightmap_dirty = True

    @property
    def bake_pending(self) -> bool:
        """Whether the lightmap is enabled and stale (the next cached frame bakes it first)."""
        return self.cache_enabled and self._lightmap_dirty

    def bake(self) -> float:
        """Bake the lightmap now if :attr:`bake_pending` (shadow maps first where stale);
        returns the milliseconds it took (0 when nothing was pending)."""
        if not self.bake_pending:
            return 0.0
        ctx = self.ctx
        if self._shadow_dirty and self._options.shadows != "none":
            self._shadow_pass()
            self.shadow_passes += 1
        self._shadow_dirty = False
        t0 = time.perf_counter()
        self._bake()
        self._split_per_pixel()
        ctx.finish()
        self._lightmap_dirty = False
        return (time.perf_counter() - t0) * 1e3

    @property
    def cache_enabled(self) -> bool:
        """Whether frames look the diffuse surfaces up in the lightmap."""
        return self._options.cache == "lightmap" and self._atlas is not None

    @property
    def lightmap_texel(self) -> float | None:
        """The lightmap's sample spacing bound [m] (None without the cache)."""
        return self._atlas.texel if self.cache_enabled else None

    @property
    def lightmap_size(self) -> tuple[int, int] | None:
        """(width, height) texels of each lightmap side (None without the cache)."""
        return self._atlas.size if self.cache_enabled else None

    @property
    def lightmap_atlas(self):
        """The :class:`.lightmap.Atlas` (charts, sample spacing) or None without the cache."""
        return self._atlas if self.cache_enabled else None

    @property
    def lightmap_texture(self):
        """The RGBA32F lightmap the frames read: rows [0, H) the side the normals point to,
        [H, 2H) the other side (radiance, W m⁻² sr⁻¹); None without the cache."""
        return self._res.get("lm_both") if self.cache_enabled else None

    def light_pose(self, index: int) -> np.ndarray:
        return self._poses[index].copy()

    def set_camera(self, camera: Camera) -> None:
        """New camera; a size change re-allocates the frame buffers."""
        p = self._pending_camera
        if p is not None and (p.width, p.height) != (camera.width, camera.height):
            self._draw_pending_image()
        self._camera = camera
        self._alloc_framebuffers()

    @property
    def camera(self) -> Camera:
        return self._camera

    @property
    def color_texture(self):
        """RGBA32F linear radiance of the last frame (GL orientation: row 0 at the bottom);
        after :meth:`render_display` drawn first, on this call."""
        self._draw_pending_image()
        return self._res["color"] if "color" in self._res else self._res["hires"]

    @property
    def triangle_count(self) -> int:
        """Scene triangles drawn (equals ``scene.triangle_count()``; the models' black S
        rectangles come on top)."""
        return self.scene.triangle_count()

    @property
    def shadow_layers(self) -> int:
        return self._shadow_layers

    @property
    def effective_shadow_size(self) -> int:
        return self._shadow_size

    def render(self) -> FrameTimings:
        """Shadow pass (skipped when nothing moved: ``shadow_ms`` = 0), the lightmap bake
        where the cache is on and stale (unless :attr:`defer_bake`: then this frame is drawn
        per pixel), and the lighting pass into the RGBA32F frame buffer, then the box resolve
        into :attr:`color_texture`."""
        ctx = self.ctx
        t0 = time.perf_counter()
        shadow_ms, bake_ms, cached = self._prepare_frame(t0)
        t1 = time.perf_counter()
        if cached:
            self._cached_lighting_pass()
        else:
            self._lighting_pass()
        if self._options.supersample > 1:
            self._resolve()
        ctx.finish()
        self._pending_camera = None
        t2 = time.perf_counter()
        return FrameTimings(shadow_ms, (t2 - t1) * 1e3, (t2 - t0) * 1e3, bake_ms)

    @property
    def frame_is_cached(self) -> bool:
        """Whether the next frame looks the diffuse surfaces up in the lightmap (the cache on
        and its bake not deferred)."""
        return self.cache_enabled and not (self._lightmap_dirty and self.defer_bake)

    def render_display(self, fbo, scale: float) -> FrameTimings | None:
        """A cached frame drawn straight into the display target ``fbo`` (8-bit colour with a
        depth attachment, the camera's size) as the display pass would encode the RGBA32F
        frame (``display_encode.glsl``: × ``scale`` = 2^exposure, clipped, sRGB OETF): the
        lightmap lookups and the per-pixel surfaces' lighting shader encode their own
        radiance (``TONEMAP``), so neither the RGBA32F frame, its clear, nor the display pass
        over it are drawn. Returns None and draws nothing where the frame would not be a
        cached one (:attr:`frame_is_cached`) or has sub-pixels (the box resolve averages
        radiance, not codes): then :meth:`render` and the display pass. :meth:`image` and
        :attr:`color_texture` draw the RGBA32F frame of this camera on demand."""
        if not self.frame_is_cached or self._options.supersample != 1:
            return None
        c = self._camera
        if tuple(fbo.size) != (c.width, c.height) or fbo.depth_attachment is None:
            raise ValueError(f"display target {fbo.size}: needs the camera's size {c.width}×{c.height} "
                             "and a depth attachment")
        ctx = self.ctx
        t0 = time.perf_counter()
        shadow_ms, bake_ms, _ = self._prepare_frame(t0)
        t1 = time.perf_counter()
        self._cached_lighting_pass((fbo, float(scale)))
        ctx.finish()
        self._pending_camera = c
        t2 = time.perf_counter()
        return FrameTimings(shadow_ms, (t2 - t1) * 1e3, (t2 - t0) * 1e3, bake_ms)

    def _prepare_frame(self, t0: float):
        """The shadow pass where stale, the bake where due; returns (shadow ms, bake ms,
        whether the frame is a cached one)."""
        ctx = self.ctx
        shadow_ms = 0.0
        if self._shadow_dirty and self._options.shadows != "none":
            self._shadow_pass()
            self.shadow_passes += 1
            ctx.finish()
            shadow_ms = (time.perf_counter() - t0) * 1e3
        self._shadow_dirty = False
        bake_ms = 0.0
        cached = self.frame_is_cached
        if cached and self._lightmap_dirty:
            bake_ms = self.bake()
        elif cached and self._pp_key != self._prog_key:
            self._split_per_pixel()           # programs recompiled without a new bake
        return shadow_ms, bake_ms, cached

    def _draw_pending_image(self):
        """After :meth:`render_display`: the RGBA32F frame of its camera (of the current
        camera's size: a size change draws it first), before anything else it depends on
        changes (the lightmap and the shadow maps are still the frame's)."""
        cam = self._pending_camera
        if cam is None:
            return
        self._pending_camera = None
        current = self._camera
        if cam != current:
            self.set_camera(cam)
        self._cached_lighting_pass()
        self.ctx.finish()
        if cam != current:
            self.set_camera(current)

    def image(self) -> np.ndarray:
        """(H, W, 3) float32 linear radiance of the last frame, row 0 at the top."""
        tex = self.color_texture
        c = self._camera
        raw = tex.read(alignment=1)
        a = np.frombuffer(raw, np.float32).reshape(c.height, c.width, 4)
        return np.ascontiguousarray(a[::-1, :, :3])

    def measure_image(self, model_index: int, i: int, j: int) -> np.ndarray:
        """(n_t, n_s, C) coefficients of measure ij of model ``model_index`` as stored in
        the model (row l ↔ t)."""
        m = self.models[model_index]
        g = m.geometry.grid
        if not (0 <= i < g.n_u and 0 <= j < g.n_v):
            raise ConfigError(f"measure ({i}, {j}) outside the {g.n_u}×{g.n_v} grid")
        return np.array(m.coefficients[i, j])

    def release(self) -> None:
        """Free every GL object this renderer made (the context stays)."""
        for key, obj in list(self._res.items()):
            if key in ("shadow_tex",):
                self.gl.delete_texture(obj)
            elif key in ("shadow_fbo",):
                self.gl.delete_framebuffer(obj)
            elif key == "shadow_layer_fbos":
                for f in obj:
                    self.gl.delete_framebuffer(f)
            elif isinstance(obj, list):
                for o in obj:
                    o.release()
            elif isinstance(obj, dict):
                for o in obj.values():
                    o.release()
            elif obj is not None and hasattr(obj, "release"):
                obj.release()
        self._res.clear()
        for obj in list(self._res_geo.values()) + list(self._scene_vbos.values()) + [self._emitter_vbo]:
            obj.release()
        self._res_geo, self._scene_vbos, self._emitter_vbo = {}, {}, None
        self._atlas = None

    # -- set-up --------------------------------------------------------------------------
    def _build_geometry(self):
        ctx = self.ctx
        self._build_emitter_quads()
        casters = [b.vertices[b.casts, 0:3] for b in self._batches.values()]
        caster = np.ascontiguousarray(np.concatenate(casters), np.float32)
        self._res_geo = {"caster_vbo": ctx.buffer(caster.tobytes())}
        self._caster_count = len(caster)
        rows = plastic_rows(self.scene)
        if rows:
            tab = np.stack([rough_plastic_table(a, ior) for a, ior in rows])
            t = ctx.texture((65, len(rows)), 1, tab.tobytes(), dtype="f4")
            t.filter = (self._nearest(), self._nearest())
            self._res_geo["plastic_tables"] = t
        lo, hi = caster.min(axis=0), caster.max(axis=0)
        self._bbox = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])

    def _build_emitter_quads(self):
        from nearfield.render.emitter import support_rectangle
        quads = []
        for m, W in zip(self.models, self._world):
            cu, cv, hu, hv = support_rectangle(m)
            z = m.geometry.z_s
            p = np.array([[cu - hu, cv - hv, z], [cu + hu, cv - hv, z], [cu + hu, cv + hv, z], [cu - hu, cv + hv, z]])
            pw = p @ W[:3, :3].T + W[:3, 3]
            tri = pw[[[0, 1, 2], [0, 2, 3]]]
            nrm = np.broadcast_to(W[:3, 2], tri.shape).copy()
            quads.append((tri, nrm))
        if getattr(self, "_object_batches", None) is None:
            self._object_batches = scene_batches(self.scene)     # meshes read once
        self._batches = with_black(self._object_batches, quads)
        ctx = self.ctx
        old = getattr(self, "_scene_vbos", {})
        for b in old.values():
            b.release()
        self._scene_vbos = {k: ctx.buffer(np.ascontiguousarray(b.vertices).tobytes()) for k, b in self._batches.items()}
        # the S rectangles alone (black, per pixel with the cache: they move with the light)
        if getattr(self, "_emitter_vbo", None) is not None:
            self._emitter_vbo.release()
        self._emitter_vbo = ctx.buffer(np.ascontiguousarray(with_black({}, quads)["diffuse"].vertices).tobytes())
        self._res_vaos_dirty = True

    def _setup(self):
        o = self._options
        tex_key = (o.lookup == "samples", o.storage, o.lookup == "footprint")
        if tex_key != self._tex_key:
            self._upload_measures()
            self._tex_key = tex_key
        self._setup_sampler()
        ka = o.nodes_per_axis
        sh_key = (o.shadows, o.shadow_size, ka if o.shadows == "per_sample" else 0)
        if sh_key != self._shadow_key:
            self._alloc_shadows()
            self._shadow_key = sh_key
            self._shadow_dirty = True
        # the programs depend on the #defines only (the cache options are none)
        prog_key = tuple(sorted(o.defines().items()))
        if prog_key != self._prog_key:
            self._compile()
            self._prog_key = prog_key
        self._setup_shadow_matrices()
        self._alloc_framebuffers()
        if o.cache == "lightmap":
            self._setup_lightmap()

    # -- the lightmap (cache="lightmap", render/gl/lightmap.py) ----------------------------------
    def _setup_lightmap(self):
        """Atlas (per texel size), its bake and frame programs (per lighting #defines), and
        whether the baked contents still hold (same #defines, texel and light poses)."""
        ctx = self.ctx
        texel = self._options.lightmap_texel * 1e-3
        if texel != self._atlas_texel:
            self._release_lightmap()
            diffuse = self._object_batches.get("diffuse")
            self._atlas_texel = texel
            if diffuse is None:           # nothing diffuse to cache: every surface per pixel
                self._atlas = None
                return
            atlas = build_atlas(diffuse.vertices, texel, gl_size_limit(ctx))
            import moderngl
            # the combined atlas (2 sides) + the bake's two targets, RGBA32F
            check_framebuffer_size(ctx, (atlas.size[0], 2 * atlas.size[1]), "the lightmap atlas",
                                   bytes_per_pixel=32)
            both = ctx.texture((atlas.size[0], 2 * atlas.size[1]), 4, dtype="f4")
            both.filter = (moderngl.LINEAR, moderngl.LINEAR)
            both.repeat_x = both.repeat_y = False
            self._res["lm_both"] = both
            self._res["lm_both_fbo"] = ctx.framebuffer([both])
            cp = ctx.program(vertex_shader=compose_shader("resolve_vs.glsl", {}),
                             fragment_shader=compose_shader("lightmap_copy_fs.glsl", {}))
            self._res["lm_copy_prog"] = cp
            self._res["lm_copy_vao"] = ctx.vertex_array(cp, [])
            self._res["lm_bake_vbo"] = ctx.buffer(atlas.bake.tobytes())
            self._res["lm_frame_vbo"] = ctx.buffer(atlas.frame.tobytes())
            # the triangles whose three normals are equal (their side is decided per
            # triangle, SIDE_PER_TRIANGLE) and the others, each in the atlas's order
            N = atlas.frame[:, 3:6].reshape(-1, 3, 3)
            flat = (N == N[:, :1]).all(axis=(1, 2))
            self._lm_groups = {}
            for key, tris in (("lm_flat_ibo", np.flatnonzero(flat)), ("lm_smooth_ibo", np.flatnonzero(~flat))):
                if len(tris):
                    self._lm_groups[key] = tris
                    self._res[key] = ctx.buffer(reserve=12 * len(tris))     # _order_lightmap fills it
            self._lm_tri_pos = atlas.frame[:, 0:3].reshape(-1, 3, 3)
            self._lm_order_cam = None
            self._atlas = atlas
            self._bake_key = None
        if self._atlas is None:
            return
        defines = self._lighting_defines("diffuse")
        defines.pop("SUPERSAMPLE")        # the bake's texels have no sub-pixels
        key = (tuple(sorted(defines.items())), texel)
        if key != self._bake_key:
            for k in ("lm_bake_vao", "lm_bake_prog"):
                v = self._res.pop(k, None)
                if v is not None:
                    v.release()
            defines["BAKE"] = "1"
            prog = ctx.program(vertex_shader=compose_shader("lightmap_bake_vs.glsl", {}),
                               fragment_shader=compose_shader("lighting_fs.glsl", defines))
            names = ("in_uv", "in_xy", "in_p0", "in_e1", "in_e2", "in_n0", "in_n1", "in_n2", "in_kind",
                     "in_rgb", "in_par")
            self._res["lm_bake_prog"] = prog
            self._res["lm_bake_vao"] = ctx.vertex_array(
                prog, [vertex_attributes(prog, self._res["lm_bake_vbo"], BAKE_FORMAT, names)])
            self._bake_key = key
            self._lightmap_dirty = True

    def _release_lightmap(self):
        for k in ("lm_bake_vao", "lm_bake_prog", "lm_vaos", "lm_progs", "lm_flat_ibo", "lm_smooth_ibo",
                  "lm_bake_vbo", "lm_frame_vbo", "lm_copy_vao", "lm_copy_prog", "lm_both_fbo", "lm_both"):
            v = self._res.pop(k, None)
            for o in (v.values() if isinstance(v, dict) else [v]):
                if o is not None:
                    o.release()
        self._atlas = None
        self._atlas_texel = None
        self._bake_key = None
        self._lightmap_dirty = True

    def _bake(self):
        """The lighting shader at every atlas texel, both sides (two colour attachments of
        this bake only), copied into the frames' atlas."""
        import moderngl
        ctx = self.ctx
        sides = [ctx.texture(self._atlas.size, 4, dtype="f4") for _ in range(2)]
        for t in sides:
            t.filter = (self._nearest(), self._nearest())
        fbo = ctx.framebuffer(sides)
        fbo.use()
        ctx.viewport = (0, 0) + fbo.size
        ctx.disable(moderngl.DEPTH_TEST | moderngl.BLEND | moderngl.CULL_FACE)
        fbo.clear(0.0, 0.0, 0.0, 0.0)
        self._bind_lighting_textures()
        # only the charts some beam hull reaches: the shader gives the others' texels exactly
        # 0, the cleared value (dark_triangles)
        a = self._atlas
        lit = np.zeros(a.charts, bool)
        lit[a.chart_of[~self.dark_triangles(a.frame)]] = True
        rows = np.repeat(lit, 6)
        if rows.any():
            vbo = self._res["lm_bake_vbo"]
            data = np.ascontiguousarray(a.bake[rows])
            vbo.orphan(data.nbytes)
            vbo.write(data.tobytes())
            vao = self._res["lm_bake_vao"]
            self._common_uniforms(vao.program)
            vao.render(moderngl.TRIANGLES, vertices=len(data))
        self._res["sampler"].clear(0)
        # both sides into the one atlas the frames read (an exact texel copy)
        W, H = self._atlas.size
        self._res["lm_both_fbo"].use()
        cp = self._res["lm_copy_vao"]
        for k, side in enumerate(sides):
            ctx.viewport = (0, k * H, W, H)
            side.use(0)
            cp.program["row0"].value = k * H
            cp.render(moderngl.TRIANGLES, vertices=3)
        for o in (fbo, *sides):
            o.release()
        self.lightmap_bakes += 1

    def _beam_reach(self, mi: int) -> float:
        """r_h of lighting_fs.glsl for model ``mi`` under the current lookup [units of h]."""
        o = self._options
        if o.lookup == "samples":
            nd = basis_nodes(self.models[mi].basis, o.nodes_per_axis)[:, 0]
            return float(max(abs(nd[0]), abs(nd[-1])))
        return 2.0 * self._w_phi[mi] if o.lookup == "footprint" else 0.0

    def dark_triangles(self, vertices: np.ndarray) -> np.ndarray:
        """(T,) bool: the triangles of (3T, ≥3) world vertices that no model's beam hull
        (lighting_fs.glsl ``in_beam``) reaches at any point, so that the lighting shader gives
        them exactly 0. Per model, with β = Δz/d (Δz the model-frame height above S) the
        shader's test at x reads, per axis, x ≥ min_i(β·m_lo − (β − 1)·s_i) and x ≤
        max_i(β·m_hi − (β − 1)·s_i) (s_i the two ends of the widened box of the centres on S,
        m the box on M); each side is a union of two half-spaces linear in x, so a triangle
        whose three vertices lie outside both (by more than TOL, the shader's float32
        round-off) fails it everywhere; so does one entirely at Δz < −TOL."""
        TOL = 1e-4          # [m]: ≫ float32 round-off of positions and of the test (~1e-6 m)
        P = np.asarray(vertices, np.float64)[:, :3].reshape(-1, 3, 3)
        dark = np.ones(len(P), bool)
        u = self._model_uniforms() if self._static_uniforms is None else self._static_uniforms
        beam = np.asarray(u["model_beam"], np.float64)
        for mi, m in enumerate(self.models):
            g = m.geometry
            Winv = np.linalg.inv(self._world[mi])
            x = P @ Winv[:3, :3].T + Winv[:3, 3]
            dz = x[..., 2] - g.z_s
            beta = dz / g.d
            r_h = self._beam_reach(mi)
            h = np.array([g.grid.h_u, g.grid.h_v])
            s_lo, s_hi = beam[2 * mi, :2] - r_h * h, beam[2 * mi, 2:] + r_h * h
            m_lo, m_hi = beam[2 * mi + 1, :2], beam[2 * mi + 1, 2:]
            out = (dz < -TOL).all(axis=1)     # below S: the shader skips the model
            for k in range(2):
                xk, b = x[..., k], beta
                lo = [xk - b * m_lo[k] + (b - 1) * si for si in (s_lo[k], s_hi[k])]
                hi = [b * m_hi[k] - (b - 1) * si - xk for si in (s_lo[k], s_hi[k])]
                for f in (lo, hi):
                    out |= ((f[0] < -TOL) & (f[1] < -TOL)).all(axis=1)
            dark &= out
        return dark

    def _split_per_pixel(self):
        """VBOs of the per-pixel surfaces the beams reach (by material) and of those they do
        not, which the cached pass draws black (:meth:`dark_triangles`; the S rectangles are
        black anyway); rebuilt with each bake (light poses, lookup)."""
        ctx = self.ctx
        for key in ("pp_tm_vaos", "pp_vaos", "pp_vbos"):
            for v in (self._res.pop(key, None) or {}).values():
                v.release()
        dark_parts = [np.frombuffer(self._emitter_vbo.read(), np.float32).reshape(-1, VERTEX_FLOATS)]
        vbos, vaos = {}, {}
        for mat, b in self._batches.items():
            if mat == "diffuse":
                continue
            d = np.repeat(self.dark_triangles(b.vertices), 3)
            dark_parts.append(b.vertices[d])
            if (~d).any():
                vbos[mat] = ctx.buffer(np.ascontiguousarray(b.vertices[~d]).tobytes())
        dark = np.ascontiguousarray(np.concatenate(dark_parts), np.float32)
        vbos["dark"] = ctx.buffer(dark.tobytes())
        dp = self._res["depth_prog"]
        for mat, vbo in vbos.items():
            if mat == "dark":
                p = self._res["black_prog"]
                vaos["dark"] = ctx.vertex_array(p, [vertex_attributes(p, vbo)])
            else:
                p = self._res["progs"][mat]
                vaos[mat] = ctx.vertex_array(p, [vertex_attributes(p, vbo)])
                vaos[mat + " depth"] = ctx.vertex_array(dp, [vertex_attributes(dp, vbo)])
        self._res["pp_vbos"], self._res["pp_vaos"] = vbos, vaos
        self._pp_key = self._prog_key

    def _cached_lighting_pass(self, display=None):
        """The dark surfaces (0) and the depth of those shaded per pixel — glossy, rough
        plastic, the models' S rectangles — first, then the lightmapped diffuse surfaces
        (one bilinear tap, depth written) front to back (:meth:`_order_lightmap`), so that
        few of their fragments are shaded and then covered (a depth pre-pass of them costs
        more than the lookups it saves); last the per-pixel surfaces where their depth is
        the frame's, so the lighting shader runs once per visible sub-pixel of them.
        ``display`` = (fbo, scale): into that 8-bit target with the TONEMAP programs
        (:meth:`render_display`); the dark surfaces' 0 encodes to 0 there too."""
        import moderngl
        ctx = self.ctx
        fbo = self._clear_frame(None if display is None else display[0])
        vp = self._view_proj()
        lm = self._lightmap_vaos(tonemap=display is not None)
        shaded = self._res["pp_vaos"] if display is None else self._tonemap_vaos()
        if display is not None:
            for v in lm + list(shaded.values()):
                self._set(v.program, "u_scale", display[1])
        pp = self._res["pp_vaos"]
        self._set(pp["dark"].program, "view_proj", vp)
        pp["dark"].render(moderngl.TRIANGLES)          # what the lighting shader gives 0
        per_pixel = [m for m in self._res["pp_vbos"] if m != "dark"]
        fbo.color_mask = (False, False, False, False)
        self._set(self._res["depth_prog"], "view_proj", vp)
        for m in per_pixel:
            pp[m + " depth"].render(moderngl.TRIANGLES)
        fbo.color_mask = (True, True, True, True)
        self._order_lightmap()
        cam = tuple(float(x) for x in self._camera.position)
        self._res["lm_both"].use(7)
        for v in lm:
            self._set(v.program, "view_proj", vp)
            self._set(v.program, "cam_pos", cam)
            v.render(moderngl.TRIANGLES)
        fbo.depth_mask = False
        ctx.depth_func = "<="
        self._bind_lighting_textures()
        for m in per_pixel:
            self._common_uniforms(shaded[m].program)
            shaded[m].render(moderngl.TRIANGLES)
        self._end_lighting(fbo)

    def _order_lightmap(self):
        """The lightmap draws' triangles front to back for this camera: charts by the distance
        to their nearest vertex (a chart's triangles stay together, each draw's in its
        group); rewritten only when the camera moved. The order decides only which of two
        fragments at exactly the same depth is kept ("<": the first)."""
        cam = np.asarray(self._camera.position, np.float32)
        key = tuple(cam)
        if key == self._lm_order_cam:
            return
        a = self._atlas
        d = np.sqrt(((self._lm_tri_pos - cam) ** 2).sum(axis=-1)).min(axis=1)
        per_chart = np.full(a.charts, np.inf, np.float32)
        np.minimum.at(per_chart, a.chart_of, d)
        for ibo, tris in self._lm_groups.items():
            t = tris[np.argsort(per_chart[a.chart_of[tris]], kind="stable")]
            self._res[ibo].write((3 * t[:, None] + np.arange(3)).astype(np.uint32).tobytes())
        self._lm_order_cam = key

    def _lightmap_vaos(self, tonemap: bool) -> list:
        """The lightmap lookup's draws (the flat triangles with SIDE_PER_TRIANGLE, then the
        others), into the RGBA32F frame or (``tonemap``) the display target, made on first
        use."""
        ctx = self.ctx
        vaos = self._res.setdefault("lm_vaos", {})
        progs = self._res.setdefault("lm_progs", {})
        out = []
        for ibo, per_triangle in (("lm_flat_ibo", True), ("lm_smooth_ibo", False)):
            key = (tonemap, per_triangle)
            if ibo in self._res and key not in vaos:
                d = {"SIDE_PER_TRIANGLE": "1"} if per_triangle else {}
                progs[key] = p = ctx.program(
                    vertex_shader=compose_shader("lightmap_vs.glsl", d),
                    fragment_shader=compose_shader("lightmap_fs.glsl", {**d, **({"TONEMAP": "1"} if tonemap else {})}))
                vaos[key] = ctx.vertex_array(p, [vertex_attributes(p, self._res["lm_frame_vbo"], FRAME_FORMAT,
                                                                   ("in_pos", "in_nrm", "in_lm"))],
                                             index_buffer=self._res[ibo], index_element_size=4)
            if key in vaos:
                out.append(vaos[key])
        return out

    def _tonemap_vaos(self) -> dict:
        """The per-pixel materials' lighting programs compiled with TONEMAP, made on the first
        display frame after a compile / per-pixel split: {material: VAO}."""
        ctx = self.ctx
        progs = self._res.setdefault("tm_progs", {})
        vaos = self._res.setdefault("pp_tm_vaos", {})
        for mat in self._res["pp_vbos"]:
            if mat == "dark" or mat in vaos:
                continue
            if mat not in progs:
                progs[mat] = ctx.program(vertex_shader=compose_shader("scene_vs.glsl", {}),
                                         fragment_shader=compose_shader("lighting_fs.glsl", {
                                             **self._lighting_defines(mat), "TONEMAP": "1"}))
            vaos[mat] = ctx.vertex_array(progs[mat], [vertex_attributes(progs[mat], self._res["pp_vbos"][mat])])
        return vaos

    def _layer_images(self, model: LightFieldModel, shift_invariant: bool) -> np.ndarray:
        model = model.rendering_model()      # normalised: its L^n reconstruct like L^a
        c = model.to_shift_invariant().coefficients if shift_invariant else model.coefficients
        c = np.asarray(c, np.float64)
        if c.shape[-1] == 1:
            c = np.repeat(c, 3, axis=-1)
        g, p = model.geometry.grid, model.geometry.pixels
        W, H = self._tex_size
        out = np.zeros((g.n_u * g.n_v, H, W, 3))
        out[:, :p.n_t, :p.n_s] = c.reshape(g.n_u * g.n_v, p.n_t, p.n_s, 3)
        return out

    def _upload_measures(self):
        o = self._options
        exact_samples = o.lookup == "samples"
        imgs = np.concatenate([self._layer_images(m, shift_invariant=not exact_samples or m.kind != "exact")
                               for m in self.models])
        # kinds of what is uploaded: 0 exact (E), 1 shift-invariant (L^a)
        self._kinds = [0.0 if (exact_samples and m.kind == "exact") else 1.0 for m in self.models]
        mips = o.lookup == "footprint"
        #: texture value × tex_scale = coefficient (float16 only ≠ 1)
        self._tex_scale = 1.0
        W, H = self._tex_size
        n = imgs.shape[0]
        old = self._res.pop("meas", None)
        if old is not None:
            old.release()
        ctx = self.ctx
        if o.storage == "srgbe":
            tex = ctx.texture_array((W, H, n), 4, encode(imgs, overflow="clip").tobytes(), dtype="f1")
            if mips:
                tex.build_mipmaps()      # allocates the levels; their contents are written below
                lvl, a = 0, imgs
                while a.shape[1] > 1 or a.shape[2] > 1:
                    hh, ww = max(a.shape[1] // 2, 1), max(a.shape[2] // 2, 1)
                    a = a[:, :2 * hh, :2 * ww].reshape(n, hh, a.shape[1] // hh, ww, a.shape[2] // ww, 3).mean(axis=(2, 4))
                    lvl += 1
                    self.gl.write_array_level(tex.glo, lvl, encode(a, overflow="clip"), ww, hh, n)
        else:
            dt = "f4" if o.storage == "float32" else "f2"
            npdt = np.float32 if o.storage == "float32" else np.float16
            if o.storage == "float16":
                # the model file's float16 rule: a power-of-two scale (exact, undone in the
                # shader) keeps the largest |value| below 65504 and small ones normal
                self._tex_scale = 1.0 / float16_scale(imgs)
            rgba = np.zeros(imgs.shape[:3] + (4,), npdt)
            rgba[..., :3] = imgs / self._tex_scale
            tex = ctx.texture_array((W, H, n), 4, rgba.tobytes(), dtype=dt)
            if mips:
                tex.build_mipmaps()
        tex.repeat_x = tex.repeat_y = False
        self._res["meas"] = tex
        self._has_mips = mips

    def _setup_sampler(self):
        import moderngl
        old = self._res.pop("sampler", None)
        if old is not None:
            old.release()
        lin = self._options.filtering == "linear" and self._options.storage != "srgbe"
        if self._has_mips:
            f = (moderngl.LINEAR_MIPMAP_LINEAR if lin else moderngl.NEAREST_MIPMAP_NEAREST,
                 moderngl.LINEAR if lin else moderngl.NEAREST)
        else:
            f = (moderngl.LINEAR, moderngl.LINEAR) if lin else (moderngl.NEAREST, moderngl.NEAREST)
        self._res["sampler"] = self.ctx.sampler(repeat_x=False, repeat_y=False, filter=f,
                                               border_color=(0.0, 0.0, 0.0, 0.0))

    def _shadow_lights(self):
        """Per shadow layer: (model index, light position on S in the model frame (2,),
        pad [m]). Layers: one per measure, or one per node (per_sample)."""
        o = self._options
        out = []
        nodes_ka = o.nodes_per_axis
        for mi, m in enumerate(self.models):
            g = m.geometry.grid
            b = m.basis.support
            nodes = basis_nodes(m.basis, nodes_ka)[:, 0] if o.shadows == "per_sample" else None
            for i in range(g.n_u):
                for j in range(g.n_v):
                    cu, cv = g.centre(i, j)
                    if nodes is None:
                        out.append((mi, i, j, float(cu), float(cv), 2 * b * max(g.h_u, g.h_v)))
                    else:
                        for a in range(nodes_ka):
                            for bb in range(nodes_ka):
                                out.append((mi, i, j, float(cu + g.h_u * nodes[a]), float(cv + g.h_v * nodes[bb]),
                                            b * max(g.h_u, g.h_v)))
        return out

    def _alloc_shadows(self):
        o = self._options
        for key in ("shadow_mfbo", "shadow_layer_mfbos"):
            v = self._res.pop(key, None)
            for f in (v if isinstance(v, list) else [v] if v is not None else []):
                f.release()
        for fbo in self._res.pop("shadow_layer_fbos", []):
            self.gl.delete_framebuffer(fbo)
        for key, rel in (("shadow_fbo", self.gl.delete_framebuffer), ("shadow_tex", self.gl.delete_texture)):
            v = self._res.pop(key, None)
            if v is not None:
                rel(v)
        self._lights = self._shadow_lights()
        self._shadow_layers = len(self._lights)
        size = o.shadow_size
        if o.shadows == "per_sample":
            if self._shadow_layers > 2048:
                raise ConfigError(f"shadows=per_sample needs {self._shadow_layers} shadow maps "
                                  "(> 2048 array layers); use fewer samples")
            size = min(size, int(np.sqrt(PER_SAMPLE_BYTES / (4 * self._shadow_layers))))
        self._shadow_size = int(size)
        if o.shadows == "none":
            return
        tex = self.gl.depth_array(self._shadow_size, self._shadow_layers,
                                  linear=o.shadows != "hard", bits=DEPTH_BITS)
        self._res["shadow_tex"] = tex
        # moderngl wrappers of the raw framebuffers, so that moderngl's own state tracking
        # (use / clear / viewport) applies to them
        if self.shadow_draws == "layered":
            self._res["shadow_fbo"] = self.gl.layered_depth_framebuffer(tex)
            self._res["shadow_mfbo"] = self.ctx.detect_framebuffer(self._res["shadow_fbo"])
        else:
            fbos = [self.gl.layer_framebuffer(tex, k) for k in range(self._shadow_layers)]
            self._res["shadow_layer_fbos"] = fbos
            self._res["shadow_layer_mfbos"] = [self.ctx.detect_framebuffer(f) for f in fbos]

    def _setup_shadow_matrices(self):
        """P·V per shadow layer (world → clip of a frustum from the light position looking
        along the model's +z through image ij's rectangle on M, padded), and the linear
        depth range."""
        mats = []
        far = 0.0
        for W in self._world:
            Winv = np.linalg.inv(W)
            zc = (self._bbox @ Winv[:3, :3].T + Winv[:3, 3])[:, 2]
            far = max(far, float(zc.max()))
        self._shadow_far = max(far * 1.02, 1e-3)
        self._static_uniforms = None      # rebuilt on the next frame (_common_uniforms)
        self._texel_angle = []
        per_model = {}
        for (mi, i, j, pu, pv, pad) in self._lights:
            m = self.models[mi]
            geo = m.geometry
            px = geo.pixels
            d = geo.d
            s0, t0 = px.origins[i, j]
            l, r = s0 - pu - pad, s0 + px.n_s * px.pitch_s - pu + pad
            b, t = t0 - pv - pad, t0 + px.n_t * px.pitch_t - pv + pad
            n = min(1e-3, 0.01 * d)
            P = _frustum(l * n / d, r * n / d, b * n / d, t * n / d, n, self._shadow_far)
            T = np.eye(4)
            T[:3, 3] = [-pu, -pv, -geo.z_s]
            mats.append(P @ T @ np.linalg.inv(self._world[mi]))
            per_model[mi] = max(per_model.get(mi, 0.0), max(r - l, t - b) / d / self._shadow_size)
        self._texel_angle = [per_model.get(k, 0.0) for k in range(len(self.models))]
        data = np.stack([M.T for M in mats]).astype(np.float32) if mats else np.zeros((1, 4, 4), np.float32)
        old = self._res.pop("shadow_mats", None)
        if old is not None:
            old.release()
        tex = self.ctx.texture((4, len(data)), 4, data.tobytes(), dtype="f4")
        tex.filter = (self._nearest(), self._nearest())
        self._res["shadow_mats"] = tex

    @staticmethod
    def _nearest():
        import moderngl
        return moderngl.NEAREST

    def _model_defines(self) -> dict[str, str]:
        return {"N_MODELS": str(len(self.models)), "N_LAYERS": str(self.n_layers)}

    def _lighting_defines(self, material: str) -> dict[str, str]:
        d = dict(self._options.defines())
        d.update(self._model_defines())
        d[f"MATERIAL_{material.upper()}"] = "1"
        return d

    def _release_resources(self, *keys: str) -> None:
        """Release the GL objects held under ``keys`` (one object or a dict of them) and
        forget them, so the next frame compiles them again."""
        for key in keys:
            v = self._res.pop(key, None)
            for x in (v.values() if isinstance(v, dict) else [v] if v is not None else []):
                x.release()

    def _compile(self):
        ctx = self.ctx
        self._release_resources("pp_tm_vaos", "tm_progs", "pp_vaos", "vaos", "depth_vaos", "progs", "depth_prog",
                                "black_prog", "shadow_vao", "shadow_prog", "shadow_vao1", "shadow_prog1",
                                "resolve_vao", "resolve_prog")
        o = self._options
        progs = {}
        for mat in self._batches:
            progs[mat] = ctx.program(vertex_shader=compose_shader("scene_vs.glsl", {}),
                                     fragment_shader=compose_shader("lighting_fs.glsl", self._lighting_defines(mat)))
        self._res["progs"] = progs
        self._res["depth_prog"] = ctx.program(vertex_shader=compose_shader("scene_vs.glsl", {}),
                                              fragment_shader=compose_shader("depth_fs.glsl", {}))
        self._res["black_prog"] = ctx.program(vertex_shader=compose_shader("scene_vs.glsl", {}),
                                              fragment_shader=compose_shader("dark_fs.glsl", {}))
        self._make_vaos()
        # only the shadow program this renderer's shadow pass draws with (start-up time:
        # every program costs a compile, on llvmpipe a slow one)
        if o.shadows == "none":
            pass
        elif self.shadow_draws == "layered":
            if "GL_ARB_shader_viewport_layer_array" in ctx.extensions:   # no geometry shader
                sp = ctx.program(vertex_shader=compose_shader("shadow_vs.glsl", {"LAYERED": "1", "VS_LAYER": "1"}),
                                 fragment_shader=compose_shader("shadow_fs.glsl", {}))
            else:
                sp = ctx.program(vertex_shader=compose_shader("shadow_vs.glsl", {"LAYERED": "1"}),
                                 geometry_shader=compose_shader("shadow_gs.glsl", {}),
                                 fragment_shader=compose_shader("shadow_fs.glsl", {}))
            self._res["shadow_prog"] = sp
            self._res["shadow_vao"] = ctx.vertex_array(sp, [(self._res_geo["caster_vbo"], "3f", "in_pos")])
        elif self._uses_onepass_shadows:
            sp1 = ctx.program(vertex_shader=compose_shader("shadow_vs.glsl", {}),
                              fragment_shader=compose_shader("shadow_fs.glsl", {}))
            self._res["shadow_prog1"] = sp1
            self._res["shadow_vao1"] = ctx.vertex_array(sp1, [(self._res_geo["caster_vbo"], "3f", "in_pos")])
        rp = ctx.program(vertex_shader=compose_shader("resolve_vs.glsl", {}),
                         fragment_shader=compose_shader("resolve_fs.glsl", {"SUPERSAMPLE": str(o.supersample)}))
        self._res["resolve_prog"] = rp
        self._res["resolve_vao"] = ctx.vertex_array(rp, [])

    def _make_vaos(self):
        ctx = self.ctx
        for key in ("vaos", "depth_vaos", "emitter_vaos"):
            for v in (self._res.pop(key, None) or {}).values():
                v.release()
        self._res["vaos"] = {mat: ctx.vertex_array(p, [vertex_attributes(p, self._scene_vbos[mat])])
                             for mat, p in self._res["progs"].items()}
        dp = self._res["depth_prog"]
        self._res["depth_vaos"] = {mat: ctx.vertex_array(dp, [vertex_attributes(dp, vbo)])
                                   for mat, vbo in self._scene_vbos.items()}
        # the S rectangles alone, diffuse (black): the cached pass shades them per pixel
        p = self._res["progs"]["diffuse"]
        self._res["emitter_vaos"] = {"shade": ctx.vertex_array(p, [vertex_attributes(p, self._emitter_vbo)]),
                                     "depth": ctx.vertex_array(dp, [vertex_attributes(dp, self._emitter_vbo)])}
        self._res_vaos_dirty = False

    def _alloc_framebuffers(self):
        c = self._camera
        ss = self._options.supersample
        key = (c.width, c.height, ss)
        if key == self._fb_size:
            return
        for k in ("hires_fbo", "hires", "depth", "color_fbo", "color"):
            v = self._res.pop(k, None)
            if v is not None:
                v.release()
        ctx = self.ctx
        hi = (c.width * ss, c.height * ss)
        # RGBA32F + depth32 per sub-pixel, RGBA32F + its float64 RGB read-back per pixel
        check_framebuffer_size(ctx, hi, f"camera {c.width}×{c.height} × supersample {ss}",
                               bytes_per_pixel=20 + (16 + 24) / (ss * ss))
        try:
            self._res["hires"] = ctx.texture(hi, 4, dtype="f4")
            self._res["hires"].filter = (self._nearest(), self._nearest())
            self._res["depth"] = ctx.depth_renderbuffer(hi)
            self._res["hires_fbo"] = ctx.framebuffer([self._res["hires"]], self._res["depth"])
            if ss > 1:      # at one sub-pixel the box resolve is the identity: no copy
                self._res["color"] = ctx.texture((c.width, c.height), 4, dtype="f4")
                self._res["color"].filter = (self._nearest(), self._nearest())
                self._res["color_fbo"] = ctx.framebuffer([self._res["color"]])
        except Exception as e:      # moderngl.Error: the driver could not allocate it
            for k in ("hires_fbo", "hires", "depth", "color_fbo", "color"):
                v = self._res.pop(k, None)
                if v is not None:
                    v.release()
            self._fb_size = None
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise ConfigError(f"camera {c.width}×{c.height} × supersample {ss}: the OpenGL driver cannot "
                              f"allocate a {hi[0]}×{hi[1]} RGBA32F frame ({first}); use a smaller size") from None
        self._fb_size = key

    # -- uniforms ------------------------------------------------------------------------
    def _set(self, prog, name, value):
        if name in prog:
            u = prog[name]
            if isinstance(value, np.ndarray):
                u.write(np.ascontiguousarray(value, np.float32).tobytes())
            else:
                u.value = value

    def _common_uniforms(self, prog):
        c = self._camera
        ss = self._options.supersample
        VP, cam = camera_matrices(c, *self._clip_range(), aspect_size=(c.width * ss, c.height * ss))
        self._set(prog, "view_proj", VP.T.astype(np.float32).copy())
        self._set(prog, "cam_pos", tuple(float(x) for x in cam))
        if self._static_uniforms is None:
            self._static_uniforms = self._model_uniforms()
        for name, value in self._static_uniforms.items():
            self._set(prog, name, value)

    def _model_uniforms(self) -> dict:
        """The camera-independent lighting uniforms (model frames, layer rectangles, basis
        nodes, shadow constants), built once per :meth:`_setup_shadow_matrices` (options
        or light pose change) instead of per frame and material."""
        W2M, geo, info, shadow, beam = [], [], [], [], []
        px, cc, nodes = [], [], []
        ka = self._options.nodes_per_axis
        first_shadow = 0
        for mi, m in enumerate(self.models):
            W2M.append(np.linalg.inv(self._world[mi]).T)
            g = m.geometry
            geo.append([g.z_s, g.d, g.grid.h_u, g.grid.h_v])
            info.append([self._first[mi], self._layers[mi], self._kinds[mi], self._w_phi[mi]])
            shadow.append([self._texel_angle[mi], first_shadow, 0, 0])
            first_shadow += self._layers[mi] * (ka * ka if self._options.shadows == "per_sample" else 1)
            p = g.pixels
            # the beam hull (lighting_fs.glsl in_beam): the box of the centres c_ij on S and
            # the box on M of every layer's texels [0, tex_size] widened by 2 texels (the
            # shader's largest lookup reach r_t)
            cu, cv = g.grid.centre(np.arange(g.grid.n_u)[:, None], np.arange(g.grid.n_v)[None, :])
            beam.append([np.min(cu), np.min(cv), np.max(cu), np.max(cv)])
            o = p.origins.reshape(-1, 2)
            ps = np.array([p.pitch_s, p.pitch_t])
            beam.append(np.concatenate([o.min(axis=0) - 2 * ps,
                                        o.max(axis=0) + (np.asarray(self._tex_size) + 2) * ps]))
            for i in range(g.grid.n_u):
                for j in range(g.grid.n_v):
                    s0, t0 = p.origins[i, j]
                    px.append([s0, t0, 1.0 / p.pitch_s, 1.0 / p.pitch_t])
                    u, v = g.grid.centre(i, j)
                    cc.append([u, v, mi, 0.0])
            nodes.append(basis_nodes(m.basis, ka))
        f32 = lambda a: np.ascontiguousarray(a, np.float32)   # what _set uploads
        return {"world_to_model": f32(W2M), "model_geo": f32(geo),
                "model_info": f32(info), "model_shadow": f32(shadow), "model_beam": f32(beam),
                "layer_px": f32(px), "layer_c": f32(cc),
                "nodes": f32(np.concatenate(nodes)), "shadow_far": float(self._shadow_far),
                "shadow_size": float(self._shadow_size),
                "tex_size": tuple(float(x) for x in self._tex_size),
                "tex_scale": float(self._tex_scale)}

    def _clip_range(self):
        cam = np.asarray(self._camera.position, np.float64)
        dist = np.linalg.norm(self._bbox - cam, axis=1).max()
        return 1e-3 * dist + 1e-4, 2.0 * dist + 1.0

    # -- passes --------------------------------------------------------------------------
    def _shadow_pass(self):
        import moderngl
        ctx = self.ctx
        s = self._shadow_size
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.disable(moderngl.BLEND | moderngl.CULL_FACE)
        ctx.depth_func = "<"
        self._res["shadow_mats"].use(2)
        if self.shadow_draws == "layered":
            fbo = self._res["shadow_mfbo"]
            fbo.use()
            ctx.viewport = (0, 0, s, s)
            fbo.clear(depth=1.0)   # a layered attachment: clears every layer
            prog = self._res["shadow_prog"]
            self._set(prog, "shadow_far", float(self._shadow_far))
            self._res["shadow_vao"].render(moderngl.TRIANGLES, instances=self._shadow_layers)
            return
        self._draw_shadow_layers(self._res["shadow_prog1"], self._res["shadow_vao1"],
                                 self._res["shadow_layer_mfbos"])

    def _draw_shadow_layers(self, prog, vao, fbos):
        """One draw of the casters per shadow layer k into ``fbos[k]`` (uniform ``layer``)."""
        import moderngl
        s = self._shadow_size
        self._set(prog, "shadow_far", float(self._shadow_far))
        for k, fbo in enumerate(fbos):
            fbo.use()
            self.ctx.viewport = (0, 0, s, s)
            fbo.clear(depth=1.0)
            prog["layer"].value = k
            vao.render(moderngl.TRIANGLES)

    def _bind_lighting_textures(self):
        if "plastic_tables" in self._res_geo:
            self._res_geo["plastic_tables"].use(6)
        self._res["meas"].use(0)
        self._res["sampler"].use(0)
        self._res["shadow_mats"].use(2)
        if "shadow_tex" in self._res:
            self.gl.bind_array(1, self._res["shadow_tex"])

    def _clear_frame(self, fbo=None):
        """The supersampled frame buffer (or a display target ``fbo``), bound and cleared
        (colour 0, depth 1; a display target's alpha 1, as the display pass writes it), depth
        test "<" without blending or culling; returns it."""
        import moderngl
        ctx = self.ctx
        if self._res_vaos_dirty:
            self._make_vaos()
        alpha = 0.0 if fbo is None else 1.0
        fbo = self._res["hires_fbo"] if fbo is None else fbo
        fbo.use()
        ctx.viewport = (0, 0) + fbo.size
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.disable(moderngl.BLEND | moderngl.CULL_FACE)
        ctx.depth_func = "<"
        fbo.clear(0.0, 0.0, 0.0, alpha, depth=1.0)
        return fbo

    def _begin_lighting(self):
        """Clear the supersampled frame buffer, depth pre-pass, bind the lighting
        textures; returns the frame buffer (depth test ≤ without writes from here on)."""
        fbo = self._clear_frame()
        self._depth_prepass(fbo)
        self._bind_lighting_textures()
        return fbo

    def _end_lighting(self, fbo):
        fbo.depth_mask = True
        self.ctx.depth_func = "<"
        self._res["sampler"].clear(0)

    def _lighting_pass(self):
        import moderngl
        fbo = self._begin_lighting()
        for mat, vao in self._res["vaos"].items():
            self._common_uniforms(vao.program)
            vao.render(moderngl.TRIANGLES)
        self._end_lighting(fbo)

    def _depth_prepass(self, fbo):
        """Depth only (colour masked), then depth test ≤ without writes: the expensive
        lighting shader runs once per visible sub-pixel (``invariant gl_Position`` makes
        both passes' depths equal)."""
        import moderngl
        ctx = self.ctx
        fbo.color_mask = (False, False, False, False)
        for vao in self._res["depth_vaos"].values():
            self._set(vao.program, "view_proj", self._view_proj())
            vao.render(moderngl.TRIANGLES)
        fbo.color_mask = (True, True, True, True)
        fbo.depth_mask = False
        ctx.depth_func = "<="

    def _view_proj(self) -> np.ndarray:
        c = self._camera
        ss = self._options.supersample
        VP, _ = camera_matrices(c, *self._clip_range(), aspect_size=(c.width * ss, c.height * ss))
        return VP.T.astype(np.float32).copy()

    def _resolve(self):
        import moderngl
        ctx = self.ctx
        fbo = self._res["color_fbo"]
        fbo.use()
        ctx.viewport = (0, 0) + fbo.size
        ctx.disable(moderngl.DEPTH_TEST | moderngl.BLEND)
        self._res["hires"].use(0)
        self._res["resolve_vao"].render(moderngl.TRIANGLES, vertices=3)
