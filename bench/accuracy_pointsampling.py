"""Prefiltering against point sampling: the dual-basis acquisition (bell basis, split
slides, exact and shift-invariant models) against a pinhole acquisition of the same source
(filter.kind = "pinhole": point samples L(c_ij, x_kl) on S, reconstructed by bilinear
interpolation, a shift-invariant model with the tent basis) at the same sensor (pixels,
pitch, distance) and the same sample count per pixel, for two or three grid densities per
source, each model evaluated against the truth on every truth plane (relative L2 over all
cells and channels, :func:`nearfield.process.evaluate.relative_l2`).

The dual acquisition takes two images per position (t⁺, t⁻), the pinhole one; the pinhole is
also run at ≈ the dual's image count (√2 × the positions per axis over the same span of
centres), so each density gives one comparison at equal positions and one at equal images.
Every model of a source is judged on one truth (the first dual run's planes; the truth is
the open plate's irradiance and depends on the source and the planes only).

Writes, under --out (default docs/study/pointsampling/): results.json, results.csv,
table.md, and per source and plane the figures truth / prefiltered / point-sampled / their
signed errors (nearfield.figures): the dual at the density named ``figure`` in CASES, the
pinhole at equal images.

    .venv/bin/python bench/accuracy_pointsampling.py [--only projector,flashlight,led] [--work DIR]

With --work the datasets stay there and a second run only processes and evaluates them.
"""
from __future__ import annotations

import argparse
import copy
import csv
import io as _io
import math
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "study" / "pointsampling"

#: One entry per source: preset config, overrides shared by every run, the grid densities
#: (n per axis, h [m]) — all with the same outer support so that every one covers the
#: source — and which density the figures show. Sizes: the presets' ci sensors.
CASES = {
    "projector": {"config": "slide_projector_A.ci.toml", "setup_a": None, "overrides": [],
                  "densities": [(4, 0.02), (7, 0.01), (11, 0.005)], "figure": (7, 0.01)},
    "flashlight": {"config": "flashlight_A.ci.toml", "setup_a": None, "overrides": [],
                   "densities": [(3, 0.016), (5, 0.008), (9, 0.004)], "figure": (5, 0.008)},
    # setup B (screen + camera) would cost the camera model's resampling on top; the source is
    # the same, so a setup-A variant (a bare 40×40 sensor of 1 cm pixels at the ci screen's
    # distance and extent) keeps the comparison to the acquisition filter alone
    "led": {"config": "led_cluster_B.ci.toml",
            "setup_a": {"sensor": {"n_s": 40, "n_t": 40, "pitch": 0.01}},
            "overrides": [], "densities": [(3, 0.016), (5, 0.008), (9, 0.004)], "figure": (5, 0.008)},
}
PINHOLE_APERTURE = 0.05      # the hole's side / h: a point sample to ~0.2 % of a cell's area


def load_case(case: dict, overrides: list[str]):
    """The case's AcquisitionConfig with ``overrides`` (--set syntax) applied."""
    from nearfield.acquire.config import parse_config, read_config
    path = ROOT / "configs" / case["config"]
    data = read_config(path, list(case["overrides"]) + list(overrides))
    if case["setup_a"] is not None:
        data = copy.deepcopy(data)
        data.pop("screen", None)
        data.pop("camera", None)
        data["setup"]["kind"] = "A"
        for k, v in case["setup_a"].items():
            data.setdefault(k, {}).update(v)
    return parse_config(data, str(path), path.parent)


def grid_set(n: int, h: float, truth: bool) -> list[str]:
    out = [f"grid.n_u={n}", f"grid.n_v={n}", f"grid.h={h!r}"]
    if not truth:
        out.append("evaluation.planes=[]")
    return out


#: The pinhole runs draw the filter window by the "tile" density in MIS with emitter sampling:
#: the presets' "rect" product window gave one sample of weight ~1e28 (an infinite standard
#: error) at a hole on the beam's edge (projector, 10×10 holes, image (5, 7)).
PINHOLE_SET = ['filter.kind="pinhole"', 'filter.basis="tent"', "filter.split=false",
               f"filter.aperture={PINHOLE_APERTURE!r}", 'simulation.window="tile"']


def equal_images_grid(n: int, h: float) -> tuple[int, float]:
    """Pinhole grid with ≈ 2n² positions over the dual grid's span of centres (n−1)·h."""
    m = max(2, int(round(n * math.sqrt(2.0))))
    return m, (n - 1) * h / (m - 1)


#: Relative image noise counted per row: above it an image holds a sample of outlying weight
#: (projector, LED cluster: their sample counts alone give 6–25 %) or too few samples (the
#: flashlight's ci preset, 16 per pixel: 72–76 % for the dual images).
FIREFLY_NOISE = 0.5


def image_noise(folder: Path) -> tuple[float, int]:
    """(RMS over the lit images of each image's relative noise — RMS stderr/mean over its
    pixels ≥ 5 % of its peak, as the manifest's truth.images records it —, the number of
    images above :data:`FIREFLY_NOISE`)."""
    from nearfield import io
    files = io.read_json(folder / "dataset.json")["truth"]["images"]["files"]
    v = np.array([f["noise"] for f in files.values() if f.get("noise", 0.0) > 0.0])
    if not v.size:
        return 0.0, 0
    return float(np.sqrt(np.mean(np.square(np.minimum(v, 1e300))))), int(np.count_nonzero(v > FIREFLY_NOISE))


def run(case_name: str, work: Path, out: Path) -> list[dict]:
    from nearfield.acquire.simulate import simulate
    from nearfield.process.evaluate import evaluate_plane
    from nearfield.process.pipeline import process_dataset

    case = CASES[case_name]
    rows, truth_dir, evals = [], None, {}
    runs = []
    for n, h in case["densities"]:
        runs.append(("dual", n, h, (n, h)))
        runs.append(("pinhole", n, h, (n, h)))
        m, hp = equal_images_grid(n, h)
        runs.append(("pinhole", m, hp, (n, h)))
    for method, n, h, density in runs:
        folder = work / case_name / f"{method}_{n}x{n}_h{h * 1000:.3g}mm"
        want_truth = truth_dir is None
        over = grid_set(n, h, want_truth) + (PINHOLE_SET if method == "pinhole" else [])
        cfg = load_case(case, over)
        t0 = time.perf_counter()
        simulate(cfg, folder, resume=True)     # a --work folder kept from a run is reused
        t_sim = time.perf_counter() - t0
        if want_truth:
            truth_dir = folder
            planes = list(cfg.evaluation.planes)
        noise, fireflies = image_noise(folder)
        kinds = ("exact", "shift_invariant") if method == "dual" else ("shift_invariant",)
        for kind in kinds:
            res = process_dataset(folder, folder / f"model_{kind}.exr", model_kind=kind)
            label = {"dual": {"exact": "prefiltered (bell, exact)",
                              "shift_invariant": "prefiltered (bell, shift-invariant)"},
                     "pinhole": {"shift_invariant": "point-sampled (pinhole, tent)"}}[method][kind]
            row = {"source": case_name, "method": method, "model_kind": kind, "label": label,
                   "n": n, "h_mm": h * 1000.0, "density": f"{density[0]}x{density[0]} h={density[1] * 1000:g}mm",
                   "positions": n * n, "images": n * n * (2 if method == "dual" else 1),
                   "pixels": cfg.sensor.n_s * cfg.sensor.n_t, "spp": cfg.simulation.spp,
                   "image_noise": noise, "firefly_images": fireflies,
                   "simulate_s": round(t_sim, 2), "process_s": round(res.seconds, 2)}
            for z in planes:
                ev = evaluate_plane(res.model, z, truth=truth_dir)
                row[f"rel_l2_z{z:g}"] = ev.rel_l2
                # the figures: the dual at the figure density against the pinhole at equal images
                if density == case["figure"] and ((method, kind) == ("dual", "exact") or
                                                  (method == "pinhole" and n != density[0])):
                    evals[(method, z)] = (ev, f"{n}×{n}, {row['images']} images")
            rows.append(row)
            print(f"{case_name:10s} {label:36s} {n:2d}x{n:<2d} h={h * 1000:5.3g}mm {row['images']:4d} img  " +
                  "  ".join(f"z={z:g}: {row[f'rel_l2_z{z:g}']:.2%}" for z in planes) +
                  f"   sim {t_sim:.0f}s", flush=True)
    write_figures(case_name, planes, evals, out)
    return rows


def write_figures(case_name: str, planes, evals: dict, out: Path) -> None:
    """Per plane: truth, prefiltered and point-sampled irradiance, and both signed errors
    (model − truth) with the error's percentage of the truth's peak on the colour bar."""
    from nearfield import figures
    for z in planes:
        if ("dual", z) not in evals or ("pinhole", z) not in evals:
            continue
        (d, d_grid), (p, p_grid) = evals[("dual", z)], evals[("pinhole", z)]
        base = out / f"{case_name}_z{z:g}"
        peak = float(np.max(figures.luminance(d.truth)))
        figures.irradiance_figure(d.truth, d.origin, d.pitch, f"{base}_truth.png", title=f"{case_name}: truth, z = {z:g} m")
        figures.irradiance_figure(d.irradiance, d.origin, d.pitch, f"{base}_prefiltered.png",
                                  title=f"prefiltered (bell, exact) {d_grid}: {d.rel_l2:.1%}")
        figures.irradiance_figure(p.irradiance, p.origin, p.pitch, f"{base}_pointsampled.png",
                                  title=f"point-sampled (pinhole, tent) {p_grid}: {p.rel_l2:.1%}")
        figures.signed_error_figure(d.error, d.origin, d.pitch, f"{base}_prefiltered_error.png",
                                    title="prefiltered − truth", reference=peak)
        figures.signed_error_figure(p.error, p.origin, p.pitch, f"{base}_pointsampled_error.png",
                                    title="point-sampled − truth", reference=peak)


def write_tables(rows: list[dict], out: Path, meta: dict) -> None:
    """results.json/.csv and table.md; rows of sources not run this time are kept from the
    results.json already there (each source's rows come from one run)."""
    from nearfield import io
    old = out / "results.json"
    if old.is_file():
        done = {r["source"] for r in rows}
        prev = io.read_json(old)
        rows = [r for r in prev.get("rows", []) if r["source"] not in done] + rows
        runs = [m for m in prev.get("runs", []) if m.get("sources") != meta["sources"]]
    else:
        runs = []
    order = list(CASES)
    rows.sort(key=lambda r: order.index(r["source"]) if r["source"] in order else len(order))
    meta = {"runs": runs + [meta]}
    io.write_json(out / "results.json", {**meta, "rows": rows})
    keys = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    buf = _io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    with io.atomic_path(out / "results.csv") as tmp:
        Path(tmp).write_text(buf.getvalue(), encoding="utf-8")
    lines = []
    for src in dict.fromkeys(r["source"] for r in rows):
        rs = [r for r in rows if r["source"] == src]
        zs = [k for k in rs[0] if k.startswith("rel_l2_z")]
        lines += [f"**{src}**", "", "| model | grid | positions | images | image noise (RMS) | "
                  f"images > {FIREFLY_NOISE:.0%} noise | " + " | ".join(f"z = {k[8:]} m" for k in zs) + " |",
                  "|---|---|---:|---:|---:|---:|" + "---:|" * len(zs)]
        for r in rs:
            noise = f"{100 * r['image_noise']:.1f} %" if "image_noise" in r else "–"
            lines.append(f"| {r['label']} | {r['n']}×{r['n']}, h = {r['h_mm']:.3g} mm | {r['positions']} | "
                         f"{r['images']} | {noise} | {r.get('firefly_images', '–')} | "
                         + " | ".join(f"{100 * r[k]:.2f} %" for k in zs) + " |")
        lines.append("")
    with io.atomic_path(out / "table.md") as tmp:
        Path(tmp).write_text("\n".join(lines), encoding="utf-8")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", default=",".join(CASES), help="comma-separated sources: " + ", ".join(CASES))
    ap.add_argument("--work", type=Path, default=None, help="folder for the datasets (default: a temporary one)")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    names = [s for s in args.only.split(",") if s]
    bad = [s for s in names if s not in CASES]
    if bad:
        print(f"error: --only: unknown source {bad[0]!r} (known: {', '.join(CASES)})", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        rows = []
        for name in names:
            rows += run(name, work, args.out)
    meta = {"sources": names, "command": "bench/accuracy_pointsampling.py --only " + ",".join(names),
            "machine": f"{platform.machine()}, {platform.processor() or 'cpu'}, "
                       f"{__import__('os').cpu_count()} cores, {platform.system()} {platform.release()}",
            "pinhole_aperture": PINHOLE_APERTURE, "seconds": round(time.perf_counter() - t0, 1)}
    write_tables(rows, args.out, meta)
    print(f"wrote {args.out} in {meta['seconds']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
