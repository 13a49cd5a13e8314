"""bench/gl: ms/frame of the one-pass GPU renderer against the seed's multi-pass
algorithm (SeedBaselineRenderer) in the same process, split into shadow and lighting passes,
for (25 measures, 512², room.toml, 496 triangles) and (63 measures, 1024×768,
room_detailed.toml, 7696 triangles), with the seed's approximation (lookup=centre) and the
exact K-sample mode; plus the ms/frame of every option at the small size
(tests/render/test_render_gl.py checks the exact mode against Mitsuba and the model's irradiance).

The one-pass renderer fills its depth texture array with one draw per layer (the default;
"layered" = one instanced draw writing gl_Layer is timed too). Every timed frame re-renders
the shadow maps (``invalidate_shadows``), i.e. the light
moves every frame; wall clock after ``ctx.finish()`` (GPU timer queries under-report on
llvmpipe); medians over the frames after one warm-up frame (shader compilation).
Models are synthetic, of the stated sizes (64² cells per measure, a projector-like
geometry: z_s = 2 cm, d = 88 cm, h = 1 cm).

First, the lighting pass against its floor (FloorPass: a bare full-screen shader with one
measure-array tap and one shadow-array compare per measure per pixel, the texture formats and
sizes of the renderer's options) at 25 measures, 512², room.toml, in the same process:
lighting / floor for the viewer default and K = 16 / centre. The renderer only works where
a measure's lookups reach a fragment (lighting_fs.glsl's beam hull), so its ratio to the
floor falls with the lit fraction of the frame (about 10 % here).

Then orbiting in ``view`` (25 measures, 1024×768, room.toml, the view's default options:
lookup=centre, pcf, 1024² shadow layers): one headless viewer, the camera turning 1° about
the target per frame and each pose drawn three ways (ORBIT_VARIANTS, switched outside the
timing; the light still, so the shadow maps and the lightmap stay valid): with the lightmap
cache straight into the 8-bit display target (the view's default), with the cache into the
RGBA32F frame and the display pass over it, and without the cache; per frame the wall
milliseconds and this process's CPU milliseconds (llvmpipe's threads included: the work,
less sensitive than the wall time to other jobs on a shared machine), the frames per second
and the ratios, the load average before and after, the bake's milliseconds, whether the two
cached ways show the same codes, and the cached frame's error against the per-pixel one at
the scene camera for lightmap_texel 10 and 20 mm (relative L2, largest difference / largest
value, fraction of pixels off by more than 1 % of the largest value); then the same orbit for
a 1024×768 window at the view's default render scale on llvmpipe, ½ (512×384 rendered, shown
scaled).

    .venv/bin/python bench/bench_gl.py [-o bench/results/gl.json] [--quick] [--floor-only] [--orbit-only]
"""
from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import time
from functools import partial
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from figures import write_figures  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "configs" / "scenes"
#: the seed's interactive renderer on a 2003 GPU (talk slides): 1.2–3.2 frames per second
SEED_FPS = (1.2, 3.2)


def synthetic_model(n_u: int, n_v: int, cells: int = 64, seed: int = 0):
    """A projector-like exact model: n_u × n_v measures of cells² smooth positive RGB values
    with a little signed ringing (like a bell-basis dual's)."""
    from nearfield.geometry import Grid, PixelMapping, TwoPlaneGeometry
    from nearfield.model import LightFieldModel
    g = Grid.centred(n_u, n_v, 0.01)
    px = PixelMapping.moving(g, cells, cells, 0.5 / cells)
    rng = np.random.default_rng(seed)
    k = np.linspace(-1, 1, cells)
    base = np.exp(-(k[None, :] ** 2 + k[:, None] ** 2) * 2.0)
    c = base[None, None, :, :, None] * (1.0 + 0.3 * rng.standard_normal((n_u, n_v, cells, cells, 3)))
    return LightFieldModel(TwoPlaneGeometry(0.02, 0.88, g, px), "bell", c.astype(np.float32), "exact")


FLOOR_FS = """#version 450 core
// The floor of the lighting pass: per measure exactly one measure-array tap and one
// shadow-array depth compare, nothing else (no geometry, BSDF, shadow matrix or branch).
layout(binding = 0) uniform sampler2DArray meas;
layout(binding = 1) uniform sampler2DArrayShadow shadow_tex;
uniform vec2 frame_size;
out vec4 frag;
void main() {
    vec2 uv = gl_FragCoord.xy / frame_size;     // the frame spans every texture layer once
    vec3 acc = vec3(0.0);
    for (int L = 0; L < N_LAYERS; ++L) {
        // a per-layer shift of a few texels so that no two layers read the same addresses
        vec2 q = uv + vec2(L) * (1.0 / 256.0);
        acc += texture(meas, vec3(q, float(L))).rgb * texture(shadow_tex, vec4(q, float(L), 0.5));
    }
    frag = vec4(acc, 1.0);
}
"""


class FloorPass:
    """The bare full-screen shader with the texture traffic of a lighting pass with
    ``options``: ``n_layers`` measure layers of ``tex_size`` texels in the renderer's format
    (float32 / float16 RGBA, or RGBA8 for srgbe; linear or nearest) and ``n_layers``
    shadow layers of ``options.shadow_size``² 24-bit depth with the renderer's filter
    (linear for pcf, nearest for hard), one tap of each per layer per pixel of a
    ``size`` RGBA32F frame: the least any renderer of this algorithm can cost here."""

    def __init__(self, ctx, options, n_layers: int, tex_size, size):
        import moderngl
        from nearfield.render.gl.context import GL_DEPTH_COMPONENT, GL_FLOAT, GL_TEXTURE_2D_ARRAY, RawGL
        from nearfield.render.gl.renderer import DEPTH_BITS, compose_shader
        self.ctx, self.gl = ctx, RawGL(ctx)
        rng = np.random.default_rng(1)
        W, H = tex_size
        dt = {"float32": "f4", "float16": "f2", "srgbe": "f1"}[options.storage]
        npdt = {"f4": np.float32, "f2": np.float16, "f1": np.uint8}[dt]
        vals = rng.random((n_layers, H, W, 4)) * (255 if dt == "f1" else 1)
        self.meas = ctx.texture_array((W, H, n_layers), 4, vals.astype(npdt).tobytes(), dtype=dt)
        lin = options.filtering == "linear" and options.storage != "srgbe"
        f = moderngl.LINEAR if lin else moderngl.NEAREST
        self.meas.filter = (f, f)
        s = options.shadow_size
        self.shadow = self.gl.depth_array(s, n_layers, linear=options.shadows == "pcf", bits=DEPTH_BITS)
        depth = np.ascontiguousarray(rng.random((n_layers, s, s)), np.float32)   # half the compares pass
        self.gl.ActiveTexture(0x84C0)
        self.gl.BindTexture(GL_TEXTURE_2D_ARRAY, self.shadow)
        self.gl.TexSubImage3D(GL_TEXTURE_2D_ARRAY, 0, 0, 0, 0, s, s, n_layers, GL_DEPTH_COMPONENT, GL_FLOAT,
                              depth.ctypes.data)
        self.gl.BindTexture(GL_TEXTURE_2D_ARRAY, 0)
        self.prog = ctx.program(vertex_shader=compose_shader("resolve_vs.glsl", {}),
                                fragment_shader=FLOOR_FS.replace("#version 450 core\n",
                                                                 f"#version 450 core\n#define N_LAYERS {n_layers}\n"))
        self.prog["frame_size"].value = tuple(float(x) for x in size)
        self.vao = ctx.vertex_array(self.prog, [])
        self.color = ctx.texture(tuple(size), 4, dtype="f4")
        self.fbo = ctx.framebuffer([self.color])

    def render(self) -> float:
        """One full-screen pass; wall-clock ms after ``ctx.finish()``."""
        import moderngl
        ctx = self.ctx
        ctx.finish()
        t0 = time.perf_counter()
        self.fbo.use()
        ctx.viewport = (0, 0) + self.fbo.size
        ctx.disable(moderngl.DEPTH_TEST | moderngl.BLEND)
        self.meas.use(0)
        self.gl.bind_array(1, self.shadow)
        self.vao.render(moderngl.TRIANGLES, vertices=3)
        ctx.finish()
        return (time.perf_counter() - t0) * 1e3

    def release(self) -> None:
        for o in (self.vao, self.prog, self.fbo, self.color, self.meas):
            o.release()
        self.gl.delete_texture(self.shadow)


#: the floor comparisons (25 measures, 512², room.toml): the default viewer mode
#: (``view``: lookup=centre, pcf, 1024² shadow layers), the issue's cheap centre mode
#: (hard shadows, 256²) and the exact K = 16 mode (``render --backend gl``'s default)
FLOOR_MODES = {"viewer default (centre)": dict(lookup="centre"),
               "centre, hard, 256": dict(lookup="centre", shadows="hard", shadow_size=256),
               "samples K=16": dict(lookup="samples", samples=16)}


def floor_ratios(ctx, scene, model, frames: int) -> dict:
    """Lighting-pass ms of each FLOOR_MODES renderer beside its FloorPass (same options'
    texture formats and sizes), frames interleaved; ratios lighting / floor and K=16 / centre."""
    from nearfield.render.gl.renderer import GLOptions, GLRenderer
    w, h = scene.camera.width, scene.camera.height
    rend, floors = {}, {}
    for label, kw in FLOOR_MODES.items():
        o = GLOptions(**kw)
        rend[label] = GLRenderer(ctx, scene, [model], options=o)
        # the renderer's layer size: each side rounded up to a power of two
        tex = tuple(1 << (n - 1).bit_length() for n in (model.geometry.pixels.n_s, model.geometry.pixels.n_t))
        floors[label] = FloorPass(ctx, o, rend[label].n_layers, tex, (w, h))
    for label in FLOOR_MODES:
        rend[label].render()               # compiles, first shadow pass
        floors[label].render()
    light = {k: [] for k in FLOOR_MODES}
    flo = {k: [] for k in FLOOR_MODES}
    for _ in range(frames):
        for label in FLOOR_MODES:
            light[label].append(rend[label].render().lighting_ms)   # shadow maps reused
            flo[label].append(floors[label].render())
    for label in FLOOR_MODES:
        rend[label].release()
        floors[label].release()
    med = lambda xs: float(statistics.median(xs))   # noqa: E731
    out = {"frames": frames, "size": [w, h], "measures": model.geometry.grid.n_u * model.geometry.grid.n_v,
           "modes": {}}
    for label, kw in FLOOR_MODES.items():
        lm, fm = med(light[label]), med(flo[label])
        out["modes"][label] = {"options": kw, "lighting_ms": lm, "floor_ms": fm, "lighting_over_floor": lm / fm}
    c, k = out["modes"]["viewer default (centre)"], out["modes"]["samples K=16"]
    out["viewer_default_over_floor"] = c["lighting_over_floor"]
    out["k16_over_centre"] = k["lighting_ms"] / c["lighting_ms"]
    return out


#: the orbit figure's size and its goal (frames per second, cached, llvmpipe)
ORBIT_SIZE = (1024, 768)
ORBIT_GOAL_FPS = 30.0


#: the orbit's frame variants: (cache, Viewer.fused_display); "lightmap" is the view's default
#: (cached frames straight into the 8-bit target), "lightmap, display pass" the cached RGBA32F
#: frame and the display pass over it, "none" every pixel shaded (then the display pass)
ORBIT_VARIANTS = {"lightmap": ("lightmap", True), "lightmap, display pass": ("lightmap", False),
                  "none": ("none", False)}


def orbit_fps(scene, model, frames: int, texels=(10, 20), render_scale: float = 1.0) -> dict:
    """Frames per second of a headless viewer orbiting the camera in each ORBIT_VARIANTS way
    (one viewer, one GL context, the option switched between frames outside the timing: the
    lightmap stays valid; median frame time), whether the first two show the same codes at
    the scene camera, and the cached frame's error against the per-pixel frame there for
    each lightmap texel size [mm]. ``render_scale``: the viewer's (½ is its default for a
    window on llvmpipe)."""
    from nearfield.render.gl.renderer import GLOptions
    from nearfield.render.gl.viewer import Viewer
    opts = {k: GLOptions(lookup="centre", cache=c) for k, (c, _) in ORBIT_VARIANTS.items()}
    v = Viewer([model], scene, options=opts["lightmap"], size=ORBIT_SIZE, headless=True, exposure=0.0,
               render_scale=render_scale)
    try:
        v.render_frame()                         # compiles, shadow pass, a per-pixel frame
        r = v.renderer
        r.bake()                                 # the first bake (llvmpipe compiles its variant)
        r.invalidate_cache()
        bake_ms = r.bake()
        r.set_options(opts["none"])
        r.render()
        ref = r.image().astype(np.float64)
        top = float(ref.max())
        errors = {}
        for mm in texels:
            r.set_options(GLOptions(lookup="centre", cache="lightmap", lightmap_texel=mm))
            r.bake()
            r.render()
            d = np.abs(r.image().astype(np.float64) - ref)
            errors[f"{mm} mm"] = {"texel_m": r.lightmap_texel, "atlas": list(r.lightmap_size),
                                  "rel_l2": float(np.linalg.norm(d) / np.linalg.norm(ref)),
                                  "max_over_peak": float(d.max() / top),
                                  "pixels_over_1pct": float((d.max(axis=-1) > 0.01 * top).mean())}
        v.set_options(opts["lightmap"])
        r.bake()                                 # the default texel's lightmap again
        shown = {}
        for k in ("lightmap", "lightmap, display pass"):   # also compiles the TONEMAP programs
            v.fused_display = ORBIT_VARIANTS[k][1]
            v.controls.moved = True
            v.render_frame()
            shown[k] = v.displayed_image()
        same_codes = bool(np.array_equal(*shown.values()))
        bakes = r.lightmap_bakes
        ms = {k: [] for k in opts}
        cpu = {k: [] for k in opts}              # CPU time of this process (llvmpipe's threads too)
        rend = {k: [] for k in opts}             # the renderer's part of each frame
        fused = {k: 0 for k in opts}
        load = [os.getloadavg()[0]]
        for _ in range(frames):
            v.orbit.orbit(np.radians(1.0), 0.0)     # one pose per frame, drawn every way
            for k, o in opts.items():
                v.set_options(o)
                v.fused_display = ORBIT_VARIANTS[k][1]
                v.controls.moved = True
                v.ctx.finish()
                c0, t0 = _cpu_s(), time.perf_counter()
                v.render_frame()
                ms[k].append((time.perf_counter() - t0) * 1e3)
                cpu[k].append((_cpu_s() - c0) * 1e3)
                rend[k].append(v._timings.total_ms)
                fused[k] += v.last_fused
        load.append(os.getloadavg()[0])
        bakes = r.lightmap_bakes - bakes
    finally:
        v.release()
    med = {k: float(statistics.median(x)) for k, x in ms.items()}
    rmed = {k: float(statistics.median(x)) for k, x in rend.items()}
    cmed = {k: float(statistics.median(x)) for k, x in cpu.items()}
    c, p = "lightmap", "lightmap, display pass"
    return {"size": list(ORBIT_SIZE), "render_size": list(v.render_size), "frames": frames, "measures": model.geometry.grid.n_u * model.geometry.grid.n_v,
            "options": "lookup=centre (the view's default), pcf, shadow_size 1024",
            "variants": {k: {"cache": cv, "fused_display": fd, "ms": med[k], "fps": 1e3 / med[k],
                             "cpu_ms": cmed[k], "renderer_ms": rmed[k], "frames_fused": fused[k]}
                         for k, (cv, fd) in ORBIT_VARIANTS.items()},
            "cached_ms": med[c], "uncached_ms": med["none"],
            "cached_fps": 1e3 / med[c], "uncached_fps": 1e3 / med["none"],
            "speedup": med["none"] / med[c], "goal_fps": ORBIT_GOAL_FPS,
            "cached_display_pass_ms": med[p], "fused_speedup": med[p] / med[c],
            "fused_same_codes": same_codes,
            "cached_renderer_ms": rmed[c], "uncached_renderer_ms": rmed["none"],
            "bake_ms": bake_ms, "bakes_while_orbiting": bakes, "errors": errors,
            "load_average": load[-1], "load_average_before": load[0]}


def _cpu_s() -> float:
    """CPU seconds of this process so far, every thread (llvmpipe's rasteriser threads
    included): the work of a frame, less sensitive than its wall time to other jobs."""
    u = resource.getrusage(resource.RUSAGE_SELF)
    return u.ru_utime + u.ru_stime


def time_frames(renderers: dict, frames: int) -> dict:
    """Median timings per renderer; frames are interleaved across the renderers so that
    load changes on a shared machine hit them alike."""
    for r in renderers.values():
        r.render()                        # compiles, first shadow pass
    rows = {k: [] for k in renderers}
    for _ in range(frames):
        for k, r in renderers.items():
            r.invalidate_shadows()
            rows[k].append(r.render())
    med = lambda xs: float(statistics.median(xs))   # noqa: E731
    return {k: {"shadow_ms": med([t.shadow_ms for t in v]), "lighting_ms": med([t.lighting_ms for t in v]),
                "total_ms": med([t.total_ms for t in v]), "frames": frames} for k, v in rows.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default=str(ROOT / "bench" / "results" / "gl.json"))
    ap.add_argument("--quick", action="store_true", help="one timed frame each, small config only")
    ap.add_argument("--floor-only", action="store_true", help="only the lighting pass against its floor")
    ap.add_argument("--orbit-only", action="store_true", help="only the orbit figure (cached vs uncached)")
    args = ap.parse_args(argv)
    from nearfield.render.gl.baseline import SeedBaselineRenderer
    from nearfield.render.gl.context import create_context
    from nearfield.render.gl.renderer import GLOptions, GLRenderer
    from nearfield.render.scene import load_scene

    ctx = create_context()
    out = {"gl_renderer": ctx.info["GL_RENDERER"], "gl_version": ctx.info["GL_VERSION"],
           "seed_fps_2003": SEED_FPS, "configs": {}}
    print(f"GL: {out['gl_renderer']} ({out['gl_version']})", flush=True)
    for key, scale, texels in (("orbit_1024x768_25_measures", 1.0, (10, 20)),
                               ("orbit_1024x768_window_render_scale_half", 0.5, ())):
        if args.floor_only:
            break
        orb = orbit_fps(load_scene(SCENES / "room.toml"), synthetic_model(5, 5), 3 if args.quick else 15,
                        texels=texels, render_scale=scale)
        out[key] = orb
        print(f"orbit {orb['size'][0]}×{orb['size'][1]} (rendered {orb['render_size'][0]}×{orb['render_size'][1]}), "
              f"{orb['measures']} measures: cached {orb['cached_ms']:.1f} ms "
              f"({orb['cached_fps']:.1f} fps, goal ≥ {ORBIT_GOAL_FPS:.0f}), uncached {orb['uncached_ms']:.1f} ms "
              f"({orb['uncached_fps']:.2f} fps): {orb['speedup']:.1f}×; load average {orb['load_average_before']:.1f} → "
              f"{orb['load_average']:.1f}; bake {orb['bake_ms']:.0f} ms, "
              f"{orb['bakes_while_orbiting']} bake(s) in {orb['frames']} orbit frames", flush=True)
        for k, t in orb["variants"].items():
            print(f"  {k:24s} {t['ms']:7.1f} ms ({t['fps']:6.2f} fps), CPU {t['cpu_ms']:7.1f} ms, "
                  f"the renderer's part {t['renderer_ms']:7.1f} ms, "
                  f"{t['frames_fused']}/{orb['frames']} frames straight into the 8-bit target", flush=True)
        print(f"  cached with the display pass / straight into the target: {orb['fused_speedup']:.2f}×; "
              f"same codes at the scene camera: {orb['fused_same_codes']}", flush=True)
        for mm, e in orb["errors"].items():
            print(f"lightmap {mm:6s} atlas {e['atlas'][0]}×{e['atlas'][1]}: rel L2 {e['rel_l2']:.2%}, largest "
                  f"{e['max_over_peak']:.2%} of the peak, {e['pixels_over_1pct']:.2%} of pixels > 1 %", flush=True)
    if args.orbit_only:
        write_figures(args.output, out)
        return 0
    scene = load_scene(SCENES / "room.toml").with_camera(width=512, height=512)
    fl = floor_ratios(ctx, scene, synthetic_model(5, 5), 1 if args.quick else 5)
    out["floor_25_measures_512"] = fl
    for label, t in fl["modes"].items():
        print(f"floor {label:26s} lighting {t['lighting_ms']:8.1f} ms  floor {t['floor_ms']:8.1f} ms  "
              f"ratio {t['lighting_over_floor']:.2f}×", flush=True)
    print(f"viewer default / floor {fl['viewer_default_over_floor']:.2f}× (goal ≤ 1.3×); "
          f"K=16 / centre {fl['k16_over_centre']:.2f}× (goal ≤ 3×)", flush=True)
    if args.floor_only:
        write_figures(args.output, out)
        return 0
    configs = [("25 measures, 512², room.toml", (5, 5), "room.toml", (512, 512), 5),
               ("63 measures, 1024×768, room_detailed.toml", (9, 7), "room_detailed.toml", (1024, 768), 3)]
    if args.quick:
        configs = [(n, g, s, r, 1) for n, g, s, r, _ in configs[:1]]
    for name, (nu, nv), scene_file, (w, h), frames in configs:
        scene = load_scene(SCENES / scene_file).with_camera(width=w, height=h)
        model = synthetic_model(nu, nv)
        res = {"measures": nu * nv, "triangles": scene.triangle_count(), "size": [w, h]}
        runs = {"onepass centre": (GLRenderer, GLOptions(lookup="centre")),
                "onepass samples K=16": (GLRenderer, GLOptions(lookup="samples", samples=16)),
                "onepass seed options": (GLRenderer, GLOptions(lookup="centre", filtering="nearest",
                                                              storage="srgbe", shadows="hard")),
                "onepass seed options, layered shadow draw": (
                    partial(GLRenderer, shadow_draws="layered"),
                    GLOptions(lookup="centre", filtering="nearest", storage="srgbe", shadows="hard")),
                "seed multi-pass baseline": (SeedBaselineRenderer, GLOptions())}
        rend = {label: cls(ctx, scene, [model], options=opts) for label, (cls, opts) in runs.items()}
        timed = time_frames(rend, frames)
        for label, r in rend.items():
            r.release()
            t = timed[label]
            t["fps"] = 1000.0 / t["total_ms"]
            res[label] = t
            print(f"{name:42s} {label:41s} shadow {t['shadow_ms']:8.1f} ms  lighting {t['lighting_ms']:8.1f} ms  "
                  f"total {t['total_ms']:8.1f} ms  ({t['fps']:.2f} fps)", flush=True)
        base = res["seed multi-pass baseline"]["total_ms"]
        res["speedup_onepass_seed_options"] = base / res["onepass seed options"]["total_ms"]
        res["speedup_onepass_centre"] = base / res["onepass centre"]["total_ms"]
        res["shadow_speedup"] = res["seed multi-pass baseline"]["shadow_ms"] / res["onepass seed options"]["shadow_ms"]
        res["lighting_speedup"] = (res["seed multi-pass baseline"]["lighting_ms"]
                                   / res["onepass seed options"]["lighting_ms"])
        print(f"{name}: baseline / one-pass (same options) {res['speedup_onepass_seed_options']:.2f}× "
              f"(shadow {res['shadow_speedup']:.2f}×, lighting {res['lighting_speedup']:.2f}×); "
              f"baseline / one-pass centre (float32, linear, pcf) {res['speedup_onepass_centre']:.2f}×; "
              f"seed on a 2003 GPU: {SEED_FPS[0]}–{SEED_FPS[1]} fps", flush=True)
        out["configs"][name] = res
    # ms/frame of every option at the small configuration (errors: tests/render/test_render_gl.py)
    modes = {"samples K=1": dict(samples=1), "samples K=4": dict(samples=4), "samples K=16": dict(samples=16),
             "samples K=64": dict(samples=64), "samples K=16 nearest": dict(samples=16, filtering="nearest"),
             "centre": dict(lookup="centre"), "centre nearest": dict(lookup="centre", filtering="nearest"),
             "footprint": dict(lookup="footprint"), "K=16 float16": dict(samples=16, storage="float16"),
             "K=16 srgbe": dict(samples=16, storage="srgbe"), "K=16 shadows=none": dict(samples=16, shadows="none"),
             "K=16 shadows=hard": dict(samples=16, shadows="hard"),
             "K=16 shadows=per_sample": dict(samples=16, shadows="per_sample")}
    if args.quick:
        modes = dict(list(modes.items())[:2])
    scene = load_scene(SCENES / "room.toml").with_camera(width=512, height=512)
    model = synthetic_model(5, 5)
    out["modes_25_measures_512"] = {}
    for label, kw in modes.items():
        r = GLRenderer(ctx, scene, [model], options=GLOptions(**kw))
        t = time_frames({label: r}, 1 if args.quick else 3)[label]
        r.release()
        out["modes_25_measures_512"][label] = t
        print(f"mode {label:24s} shadow {t['shadow_ms']:8.1f}  lighting {t['lighting_ms']:8.1f}  "
              f"total {t['total_ms']:8.1f} ms", flush=True)
    write_figures(args.output, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
