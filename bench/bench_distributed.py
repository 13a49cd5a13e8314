"""bench/distributed: what ``simulate-acquire --workers 2`` gains over the serial run, and
what one task costs the scheduler (docs/distributed.md).

(a) Speed-up: the projector preset (configs/slide_projector_A.toml: 9×7 split positions,
    126 images and 3 truth planes) simulated once in this process (Dr.Jit's thread pool
    over every core) and once on a local cluster of 2 spawned worker processes (one task
    each at a time, Dr.Jit with cores/2 threads each). The ratio is serial wall time over
    cluster wall time, cluster start-up included and apart; the two datasets are compared
    file by file (they must be byte-identical).
(b) Per-task overhead: the round trip of an empty task (submit → result, one at a time)
    and the scheduler's throughput of empty tasks submitted together, against the time of
    one image of (a): the smallest task worth distributing is some 10× the round trip.
(c) What travels: the pickled config (sent once per run) and one image's result.
(d) Scaling: the serial run again with Dr.Jit's thread pool at one worker's size (cores /
    workers threads), against the cluster run. (a) cannot reach the worker count here: the
    serial process already keeps both cores of this machine busy, so two workers can only
    share them; (d) is what each worker adds where a process cannot use the whole machine
    — more nodes, or one worker per GPU.

By default the sensor is 150×150 pixels at twice the pitch (the same 52.5 cm, a quarter of
the pixels) and each image one round of 64 spp (:data:`REDUCED`); ``--full`` runs the preset
as it is (300×300 pixels to a 1 % noise target; ``nearfield simulate-acquire
configs/slide_projector_A.toml --explain`` predicts its serial time). The machine may be shared with other work while this runs: the
1-minute load average at the start and end of each run and the CPU seconds per task (this
process for the serial run; the workers' and the client's for the cluster run) go beside
the wall times, so a reader can tell a loaded machine from a slow cluster.

    .venv/bin/python bench/bench_distributed.py [--full] [-o bench/results/distributed.json]
"""
from __future__ import annotations

import argparse
import os
import pickle
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from figures import write_figures  # noqa: E402

PRESET = ROOT / "configs" / "slide_projector_A.toml"
#: the default reduced variant: a quarter of the pixels over the same sensor extent, one
#: round of the preset's 64 spp per image (noise = 0; the preset's 1 % noise target takes
#: some 6 rounds, ≈ 27 minutes serially here as --explain predicts)
REDUCED = ["sensor.n_s=150", "sensor.n_t=150", "sensor.pitch=0.0035", "simulation.noise=0"]


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _empty():
    return None


def _cpu_s() -> float:
    """CPU seconds of this process so far (every thread; children excluded)."""
    import resource
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def overhead(client, n: int = 200) -> dict:
    """Round trip of an empty task one at a time (median of ``n``), and ``n`` empty tasks
    submitted together (wall time / n)."""
    client.submit(_empty, pure=False).result()            # first contact
    trips = []
    for _ in range(n):
        t = time.perf_counter()
        client.submit(_empty, pure=False).result()
        trips.append(time.perf_counter() - t)
    t = time.perf_counter()
    futures = [client.submit(_empty, pure=False) for _ in range(n)]
    client.gather(futures)
    batch = (time.perf_counter() - t) / n
    return {"round_trip_s": statistics.median(trips), "batched_per_task_s": batch, "tasks": n}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--full", action="store_true", help="the preset as it is (300×300 sensor)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("-o", "--output", default=str(ROOT / "bench" / "results" / "distributed.json"))
    args = ap.parse_args()

    from nearfield.acquire.config import load_config
    from nearfield.acquire.simulate import simulate
    from nearfield.cluster import open_client

    overrides = [] if args.full else REDUCED
    cfg = load_config(PRESET, overrides)
    work = Path(tempfile.mkdtemp(prefix="bench_distributed_"))
    try:
        load = {"serial_start": os.getloadavg()[0]}
        t, c = time.perf_counter(), _cpu_s()
        serial = simulate(cfg, work / "serial")
        serial_s, serial_cpu = time.perf_counter() - t, _cpu_s() - c
        load["serial_end"] = os.getloadavg()[0]
        images = serial.computed
        print(f"serial            {serial_s:.1f} s, {images} tasks ({serial_s / images:.2f} s per task, "
              f"{serial_cpu / images:.2f} CPU s per task)")

        t = time.perf_counter()
        with open_client(workers=args.workers) as client:
            start_s = time.perf_counter() - t
            load["cluster_start"] = os.getloadavg()[0]
            t1, c1, w1 = time.perf_counter(), _cpu_s(), client.run(_cpu_s)
            simulate(cfg, work / "cluster", client=client)
            run_s = time.perf_counter() - t1
            w2 = client.run(_cpu_s)
            # the workers' CPU (a replaced worker's would be missing: none is here) + the client's
            cluster_cpu = sum(w2[k] - w1.get(k, 0.0) for k in w2) + _cpu_s() - c1
            load["cluster_end"] = os.getloadavg()[0]
            oh = overhead(client)
        total_s = start_s + run_s
        print(f"CPU per task      serial {serial_cpu / images:.2f} s, cluster {cluster_cpu / images:.2f} s "
              f"(workers + client); 1-min load average {load}")
        same = _files(work / "serial") == _files(work / "cluster")
        print(f"--workers {args.workers}       {total_s:.1f} s ({start_s:.1f} s cluster start-up, {run_s:.1f} s run)")
        print(f"speed-up          {serial_s / total_s:.2f}× with start-up, {serial_s / run_s:.2f}× without "
              f"(target ≥ 1.6×)")
        print(f"byte-identical    {same} ({len(_files(work / 'serial'))} files)")
        per_task = serial_s / images
        print(f"empty task        round trip {1e3 * oh['round_trip_s']:.2f} ms, batched "
              f"{1e3 * oh['batched_per_task_s']:.2f} ms/task; an image takes {per_task:.2f} s: "
              f"overhead/image = {oh['round_trip_s'] / per_task:.2e}")

        import drjit as dr
        threads = max(1, (os.cpu_count() or 1) // args.workers)
        pool = dr.thread_count()
        dr.set_thread_count(threads)
        try:
            load["narrow_start"] = os.getloadavg()[0]
            t = time.perf_counter()
            narrow = simulate(cfg, work / "narrow")
            narrow_s = time.perf_counter() - t
            load["narrow_end"] = os.getloadavg()[0]
        finally:
            dr.set_thread_count(pool)
        same_narrow = _files(work / "serial") == _files(work / "narrow")
        print(f"serial, {threads} thread{'s' if threads > 1 else ''}  {narrow_s:.1f} s ({narrow.computed} tasks): "
              f"scaling over {args.workers} workers {narrow_s / run_s:.2f}× without start-up "
              f"(byte-identical to the serial run: {same_narrow})")

        from nearfield.acquire.simulate import compute_task
        import hashlib
        import tomli_w
        chash = hashlib.sha256(tomli_w.dumps(cfg.to_dict()).encode()).hexdigest()
        name = "images/pos_04_03_positive.exr"
        out = compute_task(cfg, chash, name)
        sizes = {"config_pickled_bytes": len(pickle.dumps(cfg)),
                 "task_arguments_pickled_bytes": len(pickle.dumps((chash, name))),
                 "image_result_pickled_bytes": len(pickle.dumps(out))}
        print(f"shipped           config {sizes['config_pickled_bytes'] / 1e3:.0f} kB once per run, "
              f"{sizes['task_arguments_pickled_bytes']} B per task, "
              f"{sizes['image_result_pickled_bytes'] / 1e6:.2f} MB back per image")
        write_figures(args.output, {
            "config": str(PRESET.relative_to(ROOT)), "overrides": overrides, "full": args.full,
            "workers": args.workers, "cores": os.cpu_count(), "tasks": images,
            "serial_s": serial_s, "cluster_start_s": start_s, "cluster_run_s": run_s,
            "speedup_with_startup": serial_s / total_s, "speedup_without_startup": serial_s / run_s,
            "byte_identical": same, "seconds_per_task_serial": per_task, **oh,
            "serial_cpu_s": serial_cpu, "cluster_cpu_s": cluster_cpu, "load_average_1min": load,
            "overhead_per_image": oh["round_trip_s"] / per_task, **sizes,
            "serial_one_worker_threads": threads, "serial_one_worker_threads_s": narrow_s,
            "scaling_without_startup": narrow_s / run_s, "byte_identical_one_worker_threads": same_narrow,
            "note": "a 2-core machine (2 vCPUs) shared with other engineers' work while this ran: the "
                    "times carry their load (load_average_1min)"})
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
