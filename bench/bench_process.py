"""bench/process: processing throughput of the full 9×7 split setup-B dataset
(configs/slide_projector_B.toml: 640×480 camera, 3 LDR brackets, every camera effect on),
in input megapixels per second, against a plain numpy read-modify-write pass over the same
files in the same run (read each image, scale it, write it back out), and the peak memory
of the processing run (measured in a fresh subprocess). The dataset is simulated at 4 spp
first (noise does not change the processing cost).

    .venv/bin/python bench/bench_process.py [--keep DIR] [-o bench/results/process.json]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from figures import write_figures  # noqa: E402


def _measure_process(folder: Path) -> dict:
    code = ("import resource, time, json, sys; import nearfield; "
            "from nearfield.process.pipeline import process_dataset; t=time.perf_counter(); "
            f"r=process_dataset({str(folder)!r}); dt=time.perf_counter()-t; "
            "print(json.dumps({'seconds': dt, 'peak_rss_mb': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss/1024}))")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _baseline(folder: Path, files: list[Path]) -> float:
    from nearfield import io
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for n, f in enumerate(files):
            img = io.read_image(f)
            out = (img.astype(np.float32) * 1.0001).astype(img.dtype)
            io.write_image(Path(tmp) / f"{n}{f.suffix}", out)
    return time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keep", default=None, help="simulate into (or reuse) this folder")
    ap.add_argument("-o", "--output", default=str(ROOT / "bench" / "results" / "process.json"))
    args = ap.parse_args(argv)
    import nearfield  # noqa: F401
    from nearfield.acquire.config import load_config
    from nearfield.acquire.simulate import simulate
    from nearfield.dataset import load_dataset

    tmp = tempfile.TemporaryDirectory()
    folder = Path(args.keep) if args.keep else Path(tmp.name) / "sp_b"
    if not (folder / "dataset.json").exists():
        cfg = load_config(ROOT / "configs" / "slide_projector_B.toml",
                          ["simulation.spp=4", "simulation.truth_spp=4", "simulation.truth_max_spp=4",
                           "evaluation.cells=8"])
        t0 = time.perf_counter()
        simulate(cfg, folder)
        print(f"simulated the dataset in {time.perf_counter() - t0:.0f} s")
    ds = load_dataset(folder)
    files = [ds.root / f for e in ds.images for f in e.files]
    mpix = sum(int(np.prod(ds.read(e, k).shape[:2])) for e in ds.images[:1] for k in range(len(e.files)))
    mpix = mpix * len(ds.images) / 1e6
    base = _baseline(folder, files)
    proc = _measure_process(folder)
    res = {"dataset": "slide_projector_B (9×7 split, 640×480, 3 brackets)", "images": len(files),
           "input_megapixels": mpix, "process_seconds": proc["seconds"],
           "throughput_mpix_per_s": mpix / proc["seconds"], "baseline_seconds": base,
           "baseline_mpix_per_s": mpix / base, "ratio_process_over_baseline_time": proc["seconds"] / base,
           "peak_rss_mb": proc["peak_rss_mb"]}
    print(f"process: {mpix:.1f} Mpx in {proc['seconds']:.1f} s = {res['throughput_mpix_per_s']:.2f} Mpx/s; "
          f"numpy read-modify-write of the same files: {base:.1f} s ({res['baseline_mpix_per_s']:.2f} Mpx/s); "
          f"ratio {res['ratio_process_over_baseline_time']:.2f}×; peak RSS {proc['peak_rss_mb']:.0f} MB")
    write_figures(args.output, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
