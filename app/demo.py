"""``make demo``: the main job end to end on an embedded default.

At this stage of the project: the printable filter set for the seed's bell basis
(9×7 grid, h = 10 mm, 1200 dpi), a plot of every basis against its dual, a simulated
setup-A acquisition of the seed's slide projector (a small size, :data:`DEMO_SIZE`) with a
preview sheet of its images and truth planes, the model processed from it, and its
irradiance at the 3 m focus plane against the truth, and a Mitsuba render of the room
scene lit by the model beside the same room lit by the original source (480×360,
:data:`DEMO_RENDER`); then the GPU
renderer's frame of the room (direct light, exact K-sample mode) beside Mitsuba's
direct-only render of the same model.
"""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

from nearfield import io
from nearfield.acquire.config import load_config
from nearfield.acquire.simulate import simulate
from nearfield.basis import BASES
from nearfield.dataset import load_dataset
from nearfield.dual import shift_invariant_dual
from nearfield.errors import ConfigError
from nearfield.figures import tonemap
from nearfield.filterset import FilterSetSpec, write_filter_set
from nearfield.process.evaluate import evaluate_plane, write_evaluation
from nearfield.process.pipeline import process_dataset, report_summary
from nearfield.render.backends import RenderOptions, create_backend
from nearfield.render.gl.renderer import GLOptions
from nearfield.render.mitsuba_render import compare, render_attributes, write_render
from nearfield.render.scene import load_scene

from .cli import describe, filter_summary
from .presets import presets_dir
from .truth_render import render_truth


def plot_bases(path: Path, tolerance: float = 1e-4) -> Path:
    """One panel per basis: φ and its shift-invariant dual φ̃ (x in units of h)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt


    names = ["box", "tent", "bell", "cubic"]
    fig, axes = plt.subplots(2, 2, figsize=(10, 7), constrained_layout=True)
    for ax, name in zip(axes.flat, names):
        b = BASES[name]
        d = shift_invariant_dual(b, tolerance)
        lo, hi = d.extent()
        x = np.linspace(lo - 0.5, hi + 0.5, 4001)
        ax.axhline(0, color="0.7", lw=0.8)
        ax.plot(x, b.value(x), label="basis φ", lw=2)
        ax.plot(x, d.value(x), label="dual φ̃", lw=1.5)
        ax.set_title(f"{name}: dual support ±{d.support:g} h, biorth. err {d.biorthogonality_error:.1e}")
        ax.set_xlabel("x / h")
        ax.legend(loc="upper right")
    with io.atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)
    return path


PRESETS = presets_dir()


def _show(ax, img: np.ndarray, origin: str) -> None:
    """``img`` on ``ax`` through the product's one tone map, its peak at display white."""
    peak = float(np.max(img))
    t = tonemap(img, -math.log2(peak) if peak > 0 else 0.0)
    ax.imshow(t, origin=origin, **({"cmap": "gray", "vmin": 0, "vmax": 255} if t.ndim == 2 else {}))


def preview_dataset(folder: Path, path: Path, positions=3) -> Path:
    """A contact sheet: a few split images (E⁺, E⁻) and every truth plane of a dataset."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt


    ds = load_dataset(folder)
    g = ds.geometry.grid
    picks = [((g.n_u - 1) // 2, (g.n_v - 1) // 2), (0, 0), (g.n_u - 1, g.n_v // 2)][:positions]
    planes = ds.truth["planes"] if ds.truth else []
    cols = max(len(picks), len(planes))
    fig, axes = plt.subplots(3, cols, figsize=(3.2 * cols, 9), constrained_layout=True, squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    for c, (i, j) in enumerate(picks):
        for r, sign in enumerate(("positive", "negative")):
            e = ds.entry(i, j, sign)
            img = ds.read(e, len(e.files) // 2).astype(np.float64)
            _show(axes[r, c], img, origin="lower" if ds.setup == "A" else "upper")
            axes[r, c].set_title(f"position ({i}, {j}) {sign}", fontsize=9)
    for c, p in enumerate(planes):
        E = io.read_image(folder / p["file"]).astype(np.float64)
        _show(axes[2, c], E, origin="upper")      # row 0 (the smallest y) on top, as the EXR shows it
        axes[2, c].set_title(f"truth irradiance z = {p['z']:g} m", fontsize=9)
    with io.atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)
    return path


#: the demo's size of the seed's projector: 7×7 positions (the grid covers the aperture),
#: 96² pixels of 5.5 mm on the sensor at 0.9 m, 64 spp (about 20 s on two cores)
DEMO_SIZE = ["grid.n_u=7", "grid.n_v=7", "sensor.n_s=96", "sensor.n_t=96", "sensor.pitch=0.0055",
             "evaluation.cells=48"]


#: the demo's room renders: the room camera (70° horizontal field of view) at 480×360
#: pixels, 16 samples per pixel (path tracing, max depth 8)
DEMO_RENDER = (480, 360)
DEMO_SPP = 16
#: sub-pixels per side of the GPU frame: 2×2 at 480×360 already puts an edge's error below the
#: Monte Carlo noise of the direct-light reference, and costs a quarter of 4×4 on llvmpipe
DEMO_GL_SUPERSAMPLE = 2
#: the model-vs-source comparison is also made on DEMO_BIN × DEMO_BIN pixel means (120×90
#: at 256 samples each), where the two renders' Monte Carlo noise is DEMO_BIN× smaller
DEMO_BIN = 4


def binned(img, k: int = DEMO_BIN) -> np.ndarray:
    """Means over k × k pixel blocks of an (H, W, C) image (H, W multiples of k)."""
    h, w = img.shape[0] // k * k, img.shape[1] // k * k
    a = np.asarray(img, np.float64)[:h, :w]
    return a.reshape(h // k, k, w // k, k, -1).mean(axis=(1, 3))


def simulate_preset(name: str, out: Path, overrides=()) -> Path:
    """Run ``configs/<name>.toml`` into ``out`` (a finished run is kept: resume is a no-op)."""
    path = PRESETS / f"{name}.toml"
    if not path.is_file():
        raise ConfigError(f"{path}: preset not found")
    cfg = load_config(path, list(overrides))
    res = simulate(cfg, out, resume=out.exists())
    return res.folder


def gl_room(model, scene, out: Path, spp: int = 32) -> float:
    """The GPU renderer's frame of ``scene`` (default options: K-sample exact model, PCF
    shadows) against Mitsuba's direct-light render (max depth 2, ``spp`` samples per pixel)
    of the same model."""
    opts = GLOptions(supersample=DEMO_GL_SUPERSAMPLE)
    gl = create_backend("gl", frames=1, warmup=0, headless=None)
    try:
        img, first = gl.render(model, scene, RenderOptions(gl=opts), seed=0)
        renderer = gl.last_info["gl_renderer"]
    finally:
        gl.release()
    mitsuba = create_backend("mitsuba", warmup=False)
    direct, _ = mitsuba.render(model, scene, RenderOptions(spp=spp, max_depth=2), 3)
    write_render(img, out / "room_gl.exr", attributes=render_attributes(
        scene, spp=opts.supersample ** 2, integrator="gl (direct light)", seed=0))
    write_render(direct, out / "room_direct.exr", attributes=render_attributes(
        scene, spp=spp, integrator="path", seed=3, max_depth=2))
    rel, _ = compare(img, direct)
    print(f"GPU render        {out / 'room_gl.png'} ({renderer}, lookup={opts.lookup}, K={opts.samples}, "
          f"shadows={opts.shadows}, supersample {opts.supersample}; first frame {first:.2f} s incl. compile)")
    print(f"relative L2       {rel:.2%} GPU vs Mitsuba direct light ({out / 'room_direct.png'}, {spp} spp, "
          "max depth 2)")
    return rel


def main(argv=None) -> int:
    out = Path(argv[0] if argv else "demo_out")
    spec = FilterSetSpec(basis="bell", dual_kind="shift_invariant", spacing=0.01, grid=(9, 7), dpi=1200)
    doc = write_filter_set(spec, out / "filters")
    plot = plot_bases(out / "bases_and_duals.png")
    print(filter_summary(doc, out / "filters"))
    print(f"plot              {plot}")
    ds = simulate_preset("slide_projector_A", out / "slide_projector_A", DEMO_SIZE)
    sheet = preview_dataset(ds, out / "slide_projector_A.png")
    print(describe(ds))
    print(f"preview           {sheet}")
    # process the images into a model and judge it at the projector's focus plane (3 m)
    res = process_dataset(ds, out / "slide_projector_A_model.exr")
    print(f"model             {res.model_path}")
    print(report_summary(res.report))
    ev = evaluate_plane(res.model, 3.0, truth=ds)
    files = write_evaluation(ev, out / "slide_projector_A_z3.exr")
    print(f"evaluation        {files[1]} (model), {', '.join(str(f) for f in files if f.name.endswith('_plot.png'))} "
          "(figures: irradiance, signed error)")
    print(f"relative L2 error {ev.rel_l2:.2%} at the 3 m focus plane (7×7 grid, 96² pixels: the demo size)")
    # global illumination: the room lit by the processed model, beside the room lit by the source
    width, height = DEMO_RENDER
    scene = load_scene(PRESETS / "scenes" / "room.toml").with_size(width, height)
    t0 = time.perf_counter()
    img, _ = create_backend("mitsuba", warmup=False).render(res.model, scene, RenderOptions(spp=DEMO_SPP), 1)
    ref = render_truth(ds, scene, spp=DEMO_SPP, seed=2)
    write_render(img, out / "room_model.exr", attributes=render_attributes(
        scene, spp=DEMO_SPP, integrator="path", seed=1, light=str(res.model_path)))
    write_render(ref, out / "room_truth.exr", attributes=render_attributes(
        scene, spp=DEMO_SPP, integrator="path", seed=2, light=f"the true source of {ds}"))
    rel, _ = compare(img, ref)
    print(f"room renders      {out / 'room_model.png'} (model), {out / 'room_truth.png'} (true source), "
          f"{width}×{height}, {DEMO_SPP} spp, path, {time.perf_counter() - t0:.0f} s")
    rel_binned, _ = compare(binned(img), binned(ref))
    print(f"relative L2       {rel:.2%} model vs source render per pixel, {rel_binned:.2%} on {DEMO_BIN}×{DEMO_BIN} "
          "pixel means (both include the renders' Monte Carlo noise)")
    t0 = time.perf_counter()
    gl_room(res.model, scene, out)
    print(f"GPU vs direct     {time.perf_counter() - t0:.0f} s")
    print(f"demo output in    {out.resolve()}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
