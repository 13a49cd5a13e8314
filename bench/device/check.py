"""The device check: the project's GPU figures on one NVIDIA GPU, in one run under 10 minutes.

1. ``simulate-acquire configs/slide_projector_A.toml`` in ``cuda_ad_rgb`` (the preset as
   shipped), timed, with its mean relative image noise; when that noise is above
   :data:`ONE_PERCENT_LIMIT`, once more with :data:`ONE_PERCENT_SET` (the 1 % target);
2. GL ms/frame at 1920×1080, 63 measures (9×7 synthetic projector model), ``room_detailed.toml``,
   ``lookup=centre`` and K = 16 samples (``bench/bench_gl.py``'s model, renderers and
   frame timer; every timed frame re-renders the shadow maps), then the lighting pass against
   its floor shader at the same size (``bench_gl.floor_ratios``);
3. ``sample_ray`` rays/s of the 5×5×64² and 9×7×300² models (``bench/bench_emitter.py``'s
   models and interleaved timer) in the same variant.

Before that it unpacks the bundle of ``bench/device/build_bundle.py`` (the chunk folders
present under ``bench/device/bundle/``; each unit once, into ``--dest``, reused by later
calls while the machine stays warm), makes ``nearfield`` importable from the working tree
without installing it (a folder of links laid out as ``pyproject.toml``'s package-dir says),
installs the glvnd EGL loaders where ``libEGL.so.1`` is missing (as root, like the device
notes' recipe) and points Dr.Jit at the driver's ``libcuda``/``libnvoptix``.

Each figure runs in its own process with a timeout inside ``--budget``, so one that fails
or hangs costs only its own figures; ``<out>/device_check.json`` is rewritten after each.
``--cpu`` runs the same steps small, in ``llvm_ad_rgb`` on Mesa (the CI preset, 320×180,
25 measures, fewer lanes): the end-to-end proof on a machine without a GPU.

    bench/device_check.sh [--cpu] [--unpack-only] [--budget S] [--out DIR]
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import tarfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
BENCH = ROOT / "bench"
BUNDLE = ROOT / "bench" / "device" / "bundle"
PRESET = ROOT / "configs" / "slide_projector_A.toml"
CPU_PRESET = ROOT / "configs" / "slide_projector_A.ci.toml"
LIGHT_PRESET = ROOT / "configs" / "flashlight_A.toml"
#: a shipped preset whose images carry more mean relative noise than this gets the 1 % run
#: too (1 % target plus a quarter for the noise estimate's own scatter)
ONE_PERCENT_LIMIT = 0.0125
#: the override that asks the simulation for 1 % mean relative standard error per image
ONE_PERCENT_SET = ("simulation.noise=0.01",)
#: device runs: 1920×1080, 63 measures (the README's GPU rows); frames per renderer; lanes per
#: sample_ray launch (2²⁴: long enough that launch overhead is a few % on a GPU)
GPU = {"variant": "cuda_ad_rgb", "size": (1920, 1080), "grid": (9, 7), "scene": "room_detailed.toml",
       "frames": 7, "lanes": 1 << 24, "rounds": 9, "preset": PRESET, "light_rays": 1 << 24}
CPU = {"variant": "llvm_ad_rgb", "size": (320, 180), "grid": (5, 5), "scene": "room.toml",
       "frames": 1, "lanes": 1 << 18, "rounds": 3, "preset": CPU_PRESET, "light_rays": 1 << 20}
#: seconds the GL and emitter steps may take at most; an acquisition gets at least its cap
#: and otherwise what the budget leaves after STEP_RESERVE for each later step
STEP_CAP = {"gl": 150.0, "emitter": 150.0, "acquire": 120.0, "light": 120.0}
STEP_RESERVE = 100.0


def one_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text.splitlines()[0] if text else ''}"


# ----------------------------------------------------------------------------- bundle

def read_manifest(bundle: Path) -> dict:
    """The bundle's manifest (every chunk folder holds the same one)."""
    found = sorted(bundle.glob("chunk*/manifest.json"))
    if not found:
        raise SystemExit(f"error: no bench/device/bundle/chunk*/manifest.json under {bundle}: "
                         "build the bundle (bench/device/build_bundle.py) and carry its chunk folders")
    return json.loads(found[0].read_text())


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def unpack(bundle: Path, dest: Path) -> dict:
    """Unpack every unit of the bundle whose archive is here and that ``dest`` lacks; returns
    {"id", "root", "units": {name: "unpacked" | "present" | "missing (chunkN)"}, "seconds"}."""
    t0 = time.perf_counter()
    man = read_manifest(bundle)
    here = f"{sys.version_info.major}.{sys.version_info.minor}"
    if here != man["python"]:
        raise SystemExit(f"error: the bundle's extensions are built for Python {man['python']}, this is {here} "
                         f"({sys.executable}); rebuild with build_bundle.py --python-version {here}")
    root = dest / man["id"]
    marks = root / "units"
    marks.mkdir(parents=True, exist_ok=True)
    state = {}
    for u in man["units"]:
        mark = marks / f"{u['name']}.{u['sha256'][:16]}"
        archive = bundle / f"chunk{u['chunk']}" / u["archive"]
        if mark.exists():
            state[u["name"]] = "present"
            continue
        if not archive.exists():
            state[u["name"]] = f"missing (chunk{u['chunk']})"
            continue
        if _sha256(archive) != u["sha256"]:
            raise SystemExit(f"error: {archive}: SHA-256 differs from its manifest (a partial copy?)")
        target = root / u["kind"]
        target.mkdir(parents=True, exist_ok=True)
        with tarfile.open(archive, "r:xz") as tar:
            tar.extractall(target, filter="data")
        mark.write_text(u["sha256"] + "\n")
        state[u["name"]] = "unpacked"
    return {"id": man["id"], "root": str(root), "units": state, "versions": man["versions"],
            "python": man["python"], "seconds": time.perf_counter() - t0}


def nearfield_shim(dest: Path) -> Path:
    """A folder from which ``import nearfield`` finds this working tree's packages laid out
    as ``pyproject.toml``'s ``[tool.setuptools] package-dir`` maps them (``nearfield.acquire``
    = ``acquire/``, …): a real folder for a package with sub-packages mapped from elsewhere
    (its own entries linked one by one), one link for every other mapping."""
    pd = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    shutil.rmtree(dest, ignore_errors=True)
    dest.mkdir(parents=True)
    for name in sorted(pd, key=lambda n: n.count(".")):
        src = (ROOT / pd[name]).resolve()
        tgt = dest.joinpath(*name.split("."))
        if tgt.exists() or tgt.is_symlink():
            if tgt.resolve() == src:
                continue
            raise SystemExit(f"error: pyproject.toml package-dir {name!r} = {pd[name]!r}: {tgt} is taken")
        foreign = [c for c in pd if c.startswith(name + ".") and not (ROOT / pd[c]).resolve().is_relative_to(src)]
        if foreign:
            tgt.mkdir(parents=True)
            for entry in sorted(src.iterdir()):
                if entry.name != "__pycache__":
                    (tgt / entry.name).symlink_to(entry)
        else:
            tgt.parent.mkdir(parents=True, exist_ok=True)
            tgt.symlink_to(src, target_is_directory=True)
    return dest


def _ldconfig_has(lib: str) -> bool:
    try:
        out = subprocess.run(["ldconfig", "-p"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.TimeoutExpired):
        return False
    return any(line.strip().startswith(lib + " ") for line in out.splitlines())


def gl_loaders(debs: Path) -> str:
    """Install the bundle's glvnd loaders into / when ``libEGL.so.1`` is missing (root only:
    the device runs commands as root; the device notes' recipe, ``dpkg -x`` then ``ldconfig``)."""
    if _ldconfig_has("libEGL.so.1") and _ldconfig_has("libGL.so.1"):
        return "system libEGL.so.1 and libGL.so.1"
    if os.geteuid() != 0 or shutil.which("dpkg") is None:
        return "libEGL.so.1 missing and no root dpkg to install the bundle's loaders"
    files = sorted(debs.rglob("*.deb"))
    for f in files:
        subprocess.run(["dpkg", "-x", str(f), "/"], check=True)
    subprocess.run(["ldconfig"], check=True)
    return "installed " + ", ".join(f.name for f in files)


def _first_library(name: str, dirs) -> str | None:
    for d in dirs:
        hits = sorted(Path(d).glob(name + "*")) if Path(d).is_dir() else []
        if hits:
            return str(hits[0])
    return None


def driver_env() -> dict:
    """Environment for Dr.Jit's CUDA/OptiX backends and glvnd's EGL vendor on an NVIDIA
    machine: Dr.Jit opens the unversioned ``libcuda.so`` unless ``DRJIT_LIBCUDA_PATH`` names
    one, and a driver mounted outside the loader's folders needs its EGL vendor file named."""
    env = {}
    dirs = ("/usr/local/nvidia/lib64", "/usr/local/nvidia/lib", "/usr/lib/x86_64-linux-gnu", "/usr/lib64")
    for var, lib in (("DRJIT_LIBCUDA_PATH", "libcuda.so"), ("DRJIT_LIBOPTIX_PATH", "libnvoptix.so")):
        if not os.environ.get(var):
            path = _first_library(lib, dirs)
            if path:
                env[var] = path
    vendor = Path("/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json")
    if vendor.exists() and not os.environ.get("__EGL_VENDOR_LIBRARY_FILENAMES") \
            and not list(Path("/usr/share/glvnd/egl_vendor.d").glob("*nvidia*")):
        env["__EGL_VENDOR_LIBRARY_FILENAMES"] = str(vendor)
    return env


def gpu_info() -> list[str] | str:
    """``nvidia-smi``'s name, memory and driver of each card (or why there is none)."""
    if shutil.which("nvidia-smi") is None:
        return "no nvidia-smi"
    try:
        r = subprocess.run(["nvidia-smi", "--query-gpu=name,memory.total,driver_version", "--format=csv,noheader"],
                           capture_output=True, text=True, timeout=60)
    except subprocess.TimeoutExpired:
        return "nvidia-smi timed out"
    return r.stdout.strip().splitlines() if r.returncode == 0 else f"nvidia-smi failed: {r.stderr.strip()[:200]}"


# ----------------------------------------------------------------------------- steps (child processes)

def step_gl(a) -> dict:
    """ms/frame of the centre and K = 16 renderers, then lighting against its floor."""
    sys.path.insert(0, str(BENCH))
    import bench_gl
    from nearfield.render.gl.context import create_context
    from nearfield.render.gl.renderer import GLOptions, GLRenderer
    from nearfield.render.scene import load_scene
    ctx = create_context()
    w, h = a.size
    nu, nv = a.grid
    scene = load_scene(bench_gl.SCENES / a.scene).with_camera(width=w, height=h)
    model = bench_gl.synthetic_model(nu, nv)
    out = {"gl_renderer": ctx.info["GL_RENDERER"], "gl_version": ctx.info["GL_VERSION"],
           "backend": ctx.extra["backend"], "size": [w, h], "measures": nu * nv, "scene": a.scene,
           "triangles": scene.triangle_count()}
    print(f"GL: {out['gl_renderer']} ({out['gl_version']}), {w}×{h}, {nu * nv} measures, {a.scene}", flush=True)
    rend = {"centre": GLRenderer(ctx, scene, [model], options=GLOptions(lookup="centre")),
            "samples K=16": GLRenderer(ctx, scene, [model], options=GLOptions(lookup="samples", samples=16))}
    timed = bench_gl.time_frames(rend, a.frames)
    for r in rend.values():
        r.release()
    for label, t in timed.items():
        t["fps"] = 1000.0 / t["total_ms"]
        print(f"  {label:14s} shadow {t['shadow_ms']:8.2f} ms  lighting {t['lighting_ms']:8.2f} ms  "
              f"total {t['total_ms']:8.2f} ms  ({t['fps']:.1f} fps)", flush=True)
    out["renderers"] = timed
    out["k16_over_centre_total"] = timed["samples K=16"]["total_ms"] / timed["centre"]["total_ms"]
    out["k16_over_centre_lighting"] = timed["samples K=16"]["lighting_ms"] / timed["centre"]["lighting_ms"]
    _write_step(a, out)
    try:
        fl = bench_gl.floor_ratios(ctx, scene, model, a.frames)
        out["floor"] = fl
        for label, t in fl["modes"].items():
            print(f"  floor {label:26s} lighting {t['lighting_ms']:8.2f} ms  floor {t['floor_ms']:8.2f} ms  "
                  f"ratio {t['lighting_over_floor']:.2f}×", flush=True)
    except Exception as e:   # the floor is a second figure: its failure keeps the first
        out["floor_error"] = one_line(e)
        print(f"  floor failed: {out['floor_error']}", flush=True)
    return out


def step_emitter(a) -> dict:
    """sample_ray rays/s of both model sizes, interleaved (bench_emitter.interleaved)."""
    sys.path.insert(0, str(BENCH))
    import bench_emitter

    import nearfield  # noqa: F401
    from nearfield.backend import import_mitsuba
    mi = import_mitsuba(a.variant)
    models = {"small_5x5x64x64": bench_emitter.model(5, 5, 64), "large_9x7x300x300": bench_emitter.model(9, 7, 300)}
    res = bench_emitter.interleaved(mi, models, lanes=a.lanes, rounds=a.rounds)
    small, large = res["small_5x5x64x64"], res["large_9x7x300x300"]
    res.update({"variant": mi.variant(), "ratio_small_over_large": large["median_ratio_to_first"]})
    print(f"sample_ray ({mi.variant()}, {a.lanes:,} lanes): {small['rays_per_second'] / 1e6:.1f} M rays/s "
          f"({small['measures']:,} measures) vs {large['rays_per_second'] / 1e6:.1f} M rays/s "
          f"({large['measures']:,} measures): ratio {res['ratio_small_over_large']:.2f}", flush=True)
    return res


def step_light(a) -> dict:
    """Light tracing of the flashlight preset (simulation.estimator = "light") in the check's
    variant: rays traced per second (the cuda variant traces them on the card), seconds of
    binning per ray and image (numpy, on the host), and each probe image's noise with
    ``a.lanes`` rays and the rays its 1 % needs (:func:`nearfield.acquire.planner.predict_light`)."""
    import nearfield  # noqa: F401
    from nearfield.acquire.config import load_config
    from nearfield.acquire.planner import make_plan, predict_light
    cfg = load_config(LIGHT_PRESET, ['simulation.estimator="light"', "simulation.noise=0",
                                     f"simulation.rays={a.lanes}", f'simulation.variant="{a.variant}"'])
    res = predict_light(cfg, make_plan(cfg), rays=a.lanes)
    res.update({"variant": a.variant, "rays": a.lanes, "preset": LIGHT_PRESET.name})
    probes = "; ".join(f"{p['image']}: {p['noise']:.2%}, 1 % at {p['rays_for_1pct']:.2g} rays" for p in res["probes"])
    print(f"light tracing ({a.variant}, {a.lanes:,} rays): {1 / res['trace_seconds_per_ray'] / 1e6:.2f} M rays/s traced, "
          f"{res['bin_seconds_per_ray_image'] * 1e9:.0f} ns of binning per ray and image; {probes}", flush=True)
    return res


STEPS = {"gl": step_gl, "emitter": step_emitter, "light": step_light}


def _write_step(a, doc) -> None:
    from nearfield import io
    io.write_json(Path(a.step_out), doc)


# ----------------------------------------------------------------------------- the parent

def summary_rows(doc: dict) -> list[str]:
    """README performance-table rows (markdown) for the figures ``doc`` holds, naming the card."""
    card = doc.get("gpu")
    card = card[0].split(",")[0].strip() if isinstance(card, list) and card else "no NVIDIA card (CPU mode)"
    script = "`bench/device_check.sh`"
    rows = []
    for key in ("acquire", "acquire_1pct"):
        a = doc.get(key) or {}
        if a.get("seconds") is not None and a.get("noise_mean_relative") is not None:
            what = "preset as shipped" if key == "acquire" else " ".join(a.get("overrides", []))
            rows.append(f"| {doc.get('variant')} acquisition, {a.get('preset')} ({what}), "
                        f"{a.get('images_computed')} images, {card} | {a['seconds']:.1f} s at "
                        f"{a['noise_mean_relative']:.2%} mean relative noise | {script} |")
    g = doc.get("gl") or {}
    r = g.get("renderers") or {}
    if "centre" in r and "samples K=16" in r:
        w, h = g["size"]
        rows.append(f"| GL ms/frame (shadow maps re-rendered), {g['measures']} measures, {w}×{h}, {g['scene']}, "
                    f"{card} | centre {r['centre']['total_ms']:.2f} ms, K = 16 {r['samples K=16']['total_ms']:.2f} ms "
                    f"({g['k16_over_centre_total']:.2f}×) | {script} |")
    fl = (g.get("floor") or {}).get("modes", {}).get("viewer default (centre)")
    if fl:
        rows.append(f"| GPU lighting pass, viewer default, {g['measures']} measures, {g['size'][0]}×{g['size'][1]}, "
                    f"{card} | {fl['lighting_over_floor']:.2f}× its floor shader | {script} |")
    e = doc.get("emitter") or {}
    if "small_5x5x64x64" in e and "large_9x7x300x300" in e:
        sm, lg = e["small_5x5x64x64"], e["large_9x7x300x300"]
        rows.append(f"| Mitsuba emitter `sample_ray` ({e.get('variant')}), {lg['table_bytes'] / 2**20:.0f} MiB vs "
                    f"{sm['table_bytes'] / 2**20:.0f} MiB table, {card} | {lg['rays_per_second'] / 1e6:.1f} vs "
                    f"{sm['rays_per_second'] / 1e6:.1f} M rays/s ({e['ratio_small_over_large']:.2f}×) | {script} |")
    lt = doc.get("light") or {}
    if lt.get("trace_seconds_per_ray"):
        worst = max(p["rays_for_1pct"] for p in lt["probes"])
        rows.append(f"| light tracing ({lt.get('variant')}), {lt.get('preset')}, {lt['rays']:,} rays, {card} | "
                    f"{1 / lt['trace_seconds_per_ray'] / 1e6:.1f} M rays/s traced, "
                    f"{lt['bin_seconds_per_ray_image'] * 1e9:.0f} ns of binning per ray and image; 1 % needs "
                    f"{worst:.2g} rays | {script} |")
    return rows


class Check:
    """Runs the steps in child processes inside one wall-clock budget and keeps the JSON."""

    def __init__(self, args, env, out: Path, work: Path, started: float):
        self.args, self.env, self.out, self.work = args, env, out, work
        self.deadline = started + args.budget     # time.monotonic() at the start of the run
        self.doc: dict = {}

    def left(self) -> float:
        return self.deadline - time.monotonic()

    def save(self) -> None:
        from nearfield import io
        io.write_json(self.out / "device_check.json", self.doc)

    def child(self, cmd, timeout: float, capture: bool = False) -> dict:
        """Run ``cmd`` (cwd: the work folder, so that the tree's own ``nearfield/`` folder does
        not shadow the shim) within ``timeout`` s: rc, wall seconds, stdout if captured."""
        t0 = time.perf_counter()
        rec = {"timeout_s": round(timeout, 1)}
        try:
            r = subprocess.run(cmd, cwd=self.work, env=self.env, timeout=timeout,
                               stdout=subprocess.PIPE if capture else None, text=True)
            rec.update(rc=r.returncode, stdout=r.stdout if capture else None)
        except subprocess.TimeoutExpired:
            rec.update(rc=None, error=f"timed out after {timeout:.0f} s")
        rec["wall_s"] = time.perf_counter() - t0
        return rec

    def step(self, name: str, extra: list[str]) -> None:
        cap = STEP_CAP[name]
        timeout = min(cap, self.left() - 5.0)
        if timeout < 10.0:
            self.doc[name] = {"error": f"skipped: {self.left():.0f} s of the budget left"}
            self.save()
            return
        step_out = self.work / f"{name}.json"
        step_out.unlink(missing_ok=True)
        cmd = [sys.executable, str(Path(__file__).resolve()), "--step", name, "--step-out", str(step_out)] + extra
        print(f"== {name} (at most {timeout:.0f} s)", flush=True)
        rec = self.child(cmd, timeout)
        if step_out.exists():
            rec.update(json.loads(step_out.read_text()))
        if rec.get("rc") not in (0, None) and "error" not in rec:
            rec["error"] = f"exit status {rec['rc']} (see the log)"
        rec.pop("stdout", None)
        self.doc[name] = rec
        self.save()

    def acquire(self, key: str, preset: Path, sets: tuple[str, ...], reserve: float) -> dict:
        """simulate-acquire ``preset`` with ``sets`` in the check's variant, leaving ``reserve``
        seconds of the budget to the steps after it; its figures under ``key``."""
        timeout = max(STEP_CAP["acquire"], self.left() - 5.0 - reserve)
        timeout = min(timeout, self.left() - 5.0)
        if timeout < 20.0:
            self.doc[key] = {"error": f"skipped: {self.left():.0f} s of the budget left"}
            self.save()
            return self.doc[key]
        folder = self.work / key
        shutil.rmtree(folder, ignore_errors=True)
        cmd = [sys.executable, "-m", "nearfield.app.cli", "simulate-acquire", str(preset), "-o", str(folder),
               "--set", f"simulation.variant={self.args.variant}", "--json", "-q"]
        for s in sets:
            cmd += ["--set", s]
        print(f"== {key}: simulate-acquire {' '.join([preset.name, *sets])} in {self.args.variant} "
              f"(at most {timeout:.0f} s)", flush=True)
        rec = self.child(cmd, timeout, capture=True)
        rec.update(preset=preset.name, overrides=list(sets))
        lines = [ln for ln in (rec.pop("stdout", None) or "").splitlines() if ln.startswith("{")]
        if lines:
            res = json.loads(lines[-1])
            rec.update({k: res[k] for k in ("ok", "estimator", "images_computed", "samples", "seconds",
                                            "noise_mean_relative", "error") if k in res})
        if rec.get("rc") not in (0, None) and not rec.get("error"):
            rec["error"] = f"exit status {rec['rc']} (see the log)"
        if rec.get("seconds") is not None:
            n = rec.get("noise_mean_relative")
            print(f"   {rec.get('images_computed')} images in {rec['seconds']:.1f} s (wall {rec['wall_s']:.1f} s); "
                  + (f"mean relative noise {n:.2%}" if n is not None else "no noise estimate"), flush=True)
        self.doc[key] = rec
        self.save()
        return rec


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cpu", action="store_true", help="llvm_ad_rgb on Mesa, small sizes (no GPU needed)")
    ap.add_argument("--unpack-only", action="store_true", help="unpack the chunks carried and stop")
    ap.add_argument("--budget", type=float, default=480.0, help="wall-clock seconds for everything (default 480)")
    ap.add_argument("--out", type=Path, default=Path(os.environ.get("OUT") or ROOT / "bench" / "results" / "device"),
                    help="where device_check.json goes (default: $OUT, else bench/results/device)")
    ap.add_argument("--dest", type=Path, default=BUNDLE / "unpacked", help="persistent folder of the unpacked bundle")
    ap.add_argument("--steps", default="acquire,gl,emitter,light", help="comma-separated subset, in this order")
    ap.add_argument("--summary", type=Path, metavar="JSON",
                    help="print the README rows of a device_check.json and exit")
    # a child process's own step
    ap.add_argument("--step", choices=sorted(STEPS), help=argparse.SUPPRESS)
    ap.add_argument("--step-out", help=argparse.SUPPRESS)
    ap.add_argument("--variant", help=argparse.SUPPRESS)
    ap.add_argument("--size", type=int, nargs=2, help=argparse.SUPPRESS)
    ap.add_argument("--grid", type=int, nargs=2, help=argparse.SUPPRESS)
    ap.add_argument("--scene", help=argparse.SUPPRESS)
    ap.add_argument("--frames", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--lanes", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--rounds", type=int, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.step:
        _write_step(a, STEPS[a.step](a))
        return 0
    if a.summary:
        print("\n".join(summary_rows(json.loads(a.summary.read_text()))))
        return 0

    t_start, started = time.perf_counter(), time.monotonic()
    mode = CPU if a.cpu else GPU
    a.variant = mode["variant"]
    steps = [s for s in a.steps.split(",") if s]
    unknown = [s for s in steps if s not in ("acquire", "gl", "emitter", "light")]
    if unknown:
        raise SystemExit(f"error: --steps: unknown step(s) {', '.join(unknown)} (acquire, gl, emitter, light)")
    bundle = unpack(BUNDLE, a.dest.resolve())
    print(f"bundle {bundle['id']}: " + ", ".join(f"{k} {v}" for k, v in bundle["units"].items())
          + f" ({bundle['seconds']:.1f} s)", flush=True)
    missing = [k for k, v in bundle["units"].items() if v.startswith("missing")]
    if a.unpack_only:
        print("unpack only: " + ("all units present" if not missing else f"still missing {', '.join(missing)}"))
        return 0
    if missing:
        raise SystemExit("error: bundle units missing (carry their chunk folders): "
                         + ", ".join(f"{k} {bundle['units'][k]}" for k in missing))
    root = Path(bundle["root"])
    shim = nearfield_shim(a.dest.resolve() / "src")
    paths = [str(root / "site"), str(shim)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(paths), NEARFIELD_VARIANT=a.variant, PYTHONUNBUFFERED="1")
    sys.path[:0] = paths[:2]
    loaders = "not needed (--cpu)" if a.cpu else gl_loaders(root / "debs")
    if not a.cpu:
        env.update(driver_env())
    work = a.dest.resolve() / "work"
    work.mkdir(parents=True, exist_ok=True)
    a.out.mkdir(parents=True, exist_ok=True)
    chk = Check(a, env, a.out, work, started)
    import numpy
    chk.doc = {"mode": "cpu" if a.cpu else "gpu", "variant": a.variant, "gpu": gpu_info(),
               "host": {"python": platform.python_version(), "numpy": numpy.__version__,
                        "machine": platform.machine(), "cpus": os.cpu_count()},
               "bundle": {k: bundle[k] for k in ("id", "versions", "seconds")}, "gl_loaders": loaders,
               "driver_env": {k: v for k, v in env.items() if k.startswith(("DRJIT_", "__EGL"))},
               "budget_s": a.budget}
    print(f"card: {chk.doc['gpu']}; GL loaders: {loaders}", flush=True)
    chk.save()
    common = ["--variant", a.variant]
    for i, s in enumerate(steps + ["acquire_1pct"]):
        try:       # a fault here in the parent costs this step's figures, not the others'
            if s == "acquire":
                chk.acquire("acquire", mode["preset"], (), reserve=STEP_RESERVE * len(steps[i + 1:]))
            elif s == "gl":
                chk.step("gl", common + ["--size", *map(str, mode["size"]), "--grid", *map(str, mode["grid"]),
                                         "--scene", mode["scene"], "--frames", str(mode["frames"])])
            elif s == "emitter":
                chk.step("emitter", common + ["--lanes", str(mode["lanes"]), "--rounds", str(mode["rounds"])])
            elif s == "light":
                chk.step("light", common + ["--lanes", str(mode["light_rays"])])
            else:
                noise = chk.doc.get("acquire", {}).get("noise_mean_relative")
                if noise is not None and noise > ONE_PERCENT_LIMIT:
                    print(f"the shipped preset's images carry {noise:.2%} mean relative noise: once more at 1 %",
                          flush=True)
                    chk.acquire("acquire_1pct", mode["preset"], ONE_PERCENT_SET, reserve=0.0)
        except Exception as e:
            chk.doc[s] = {"error": one_line(e)}
            print(f"{s} failed: {chk.doc[s]['error']}", flush=True)
            chk.save()
    chk.doc["total_wall_s"] = time.perf_counter() - t_start
    chk.save()
    failed = [k for k in ("acquire", "gl", "emitter", "light", "acquire_1pct") if chk.doc.get(k, {}).get("error")]
    print("README performance rows:\n" + "\n".join(summary_rows(chk.doc)), flush=True)
    print(f"device check done in {chk.doc['total_wall_s']:.0f} s; figures in {a.out / 'device_check.json'}"
          + (f"; failed: {', '.join(failed)}" if failed else ""), flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
