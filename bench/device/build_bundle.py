"""Build the bundle that ``bench/device_check.sh`` unpacks on the project's GPU machine.

That machine (see ``bench/device/README.md``) runs Python 3.12 with numpy, scipy, click,
tqdm, matplotlib, Pillow, tifffile and opencv-python-headless, reaches no package index,
and receives at most 64 MiB per command (the git working tree included). It lacks Mitsuba,
Dr.Jit, OpenImageIO, moderngl, glcontext and a few pure-Python dependencies of nearfield;
this script brings them as xz-compressed tar archives of an unpacked ``site-packages``
tree, stripped to what the device check runs:

* the manylinux wheels for the *device's* Python (``--python-version``, default 3.12) of
  the versions installed in the interpreter running this script (the ``.venv``: the set
  the test suite passes with), fetched with ``pip download`` into a cache;
* Mitsuba keeps the variants :data:`KEEP_VARIANTS` (``mi.variants()``, compiled into its
  alias module, still names all thirteen; ``mi.set_variant`` of another fails on import)
  and loses :data:`DROP_PLUGINS`; the spectral upsampling table
  ``data/srgb.coeff`` and the sun-sky tables go (only spectral variants and the sunsky
  emitter read them, lazily); C++ headers, CMake and pkg-config files, type annotation files, command
  line tools and documentation go everywhere; shared libraries lose their symbol tables
  (``strip --strip-unneeded``: relocation and dynamic symbols stay, so loading is unchanged);
* the glvnd EGL/GL loader packages :data:`DEBS` (Debian amd64, ``apt-get download``): the
  device image may lack ``libEGL.so.1``; the NVIDIA driver there provides the vendor library.

Each archive (a "unit") holds one distribution or one part of one; units are packed first
fit decreasing into numbered chunk folders ``<out>/chunk<N>/`` of at most ``--max-chunk-mib``
each (default: what fits beside the working tree in one 64 MiB transfer, at most 60 MiB),
each folder with the same ``manifest.json`` (units, chunk numbers, sizes, SHA-256). A device
call carries one or more chunk folders; ``bench/device/check.py`` unpacks each unit once into
a persistent folder there and reuses it while the machine stays warm.

    .venv/bin/python bench/device/build_bundle.py [--out bench/device/bundle] [--plan]
"""
from __future__ import annotations

import argparse
import hashlib
import json
import lzma
import os
import re
import shutil
import subprocess
import sys
import tarfile
import zipfile
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_OUT = ROOT / "bench" / "device" / "bundle"
MIB = 1 << 20
#: the per-command transfer limit of the device machine (tree + carried paths)
TRANSFER_LIMIT = 64 * MIB
#: kept free under TRANSFER_LIMIT for files others add to the tree before the call
TRANSFER_MARGIN = 4 * MIB
#: the largest chunk folder the brief allows
MAX_CHUNK = 60 * MIB

#: distributions the device lacks, with why the check needs each (the device already has
#: numpy, scipy, click, tqdm, matplotlib, Pillow, tifffile, opencv-python-headless)
PACKAGES = {
    "mitsuba": "simulation (cuda_ad_rgb) and the light-field emitter",
    "drjit": "Mitsuba's JIT",
    "OpenImageIO": "nearfield.io reads and writes the EXR images",
    "moderngl": "the GPU renderer",
    "glcontext": "moderngl's headless EGL context",
    "tomli-w": "the simulation writes TOML records",
    "trimesh": "room_detailed.toml's OBJ meshes",
    "jsonschema": "nearfield.validation (dataset, model, rig schemas)",
    "jsonschema-specifications": "jsonschema",
    "referencing": "jsonschema",
    "rpds-py": "referencing",
    "attrs": "jsonschema, referencing",
    "typing_extensions": "referencing on Python < 3.13",
}
#: Mitsuba variants kept: the device check's (cuda), its CPU fallback and automatic
#: selection's second choice (llvm), and scalar_rgb (Mitsuba's scalar helpers)
KEEP_VARIANTS = ("cuda_ad_rgb", "llvm_ad_rgb", "scalar_rgb")
#: Mitsuba plugins of features nearfield never builds (curve, ellipsoid and SDF shapes, sky
#: models, hair, measured, principled and polarisation BSDFs, the MIS volumetric path
#: tracer): no nearfield module or config names them, and Mitsuba loads plugins by name on
#: first use, so the rest loads as before. 26 MiB of the 70 MiB of stripped plugins.
DROP_PLUGINS = ("ellipsoids", "ellipsoidsmesh", "bsplinecurve", "linearcurve", "sdfgrid", "sunsky",
                "timed_sunsky", "hair", "measured", "measured_polarized", "pplastic", "polarizer",
                "retarder", "principled", "principledthin", "volpathmis")
#: glvnd loaders (libEGL.so.1, libOpenGL.so.0, libGL.so.1 and what they need)
DEBS = ("libegl1", "libglvnd0", "libopengl0", "libgl1", "libglx0")
#: manylinux tags pip may pick for the device (x86-64, glibc ≥ 2.17 and ≤ 2.28)
PLATFORMS = ("manylinux_2_28_x86_64", "manylinux_2_27_x86_64", "manylinux_2_17_x86_64",
             "manylinux2014_x86_64", "manylinux1_x86_64", "manylinux_2_5_x86_64")
#: removed from every unpacked distribution (paths relative to site-packages, as globs)
DROP_GLOBS = ("**/*.pyi", "**/py.typed", "*-stubs", "*/include", "*/cmake", "*/pkgconfig",
              "*/lib/cmake", "*/lib/pkgconfig", "*/bin", "mitsuba/mitsuba", "mitsuba/mitsuba_stubs",
              "**/__pycache__", "mitsuba/data/srgb.coeff", "mitsuba/data/sunsky")


def pinned_versions() -> dict[str, str]:
    """{distribution: version} of :data:`PACKAGES` as installed in this interpreter."""
    out = {}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            sys.exit(f"error: {name} is not installed in {sys.executable}; run this with the project's .venv")
    return out


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "_", name).lower()


def cached_wheel(cache: Path, name: str, version: str, py_tag: str) -> Path | None:
    """The wheel of ``name==version`` for ``py_tag`` (cp312) or any Python in ``cache``."""
    for whl in sorted(cache.glob("*.whl")):
        parts = whl.name[:-4].split("-")
        if _norm(parts[0]) == _norm(name) and parts[1] == version and parts[-3] in (py_tag, "py3", "py2.py3"):
            return whl
    return None


def download_wheels(pins: dict[str, str], cache: Path, python_version: str) -> dict[str, Path]:
    """{name: wheel} for the device's Python, from ``cache`` or ``pip download``."""
    cache.mkdir(parents=True, exist_ok=True)
    py_tag = "cp" + python_version.replace(".", "")
    missing = [f"{n}=={v}" for n, v in pins.items() if cached_wheel(cache, n, v, py_tag) is None]
    if missing:
        cmd = [sys.executable, "-m", "pip", "download", "-q", "--no-deps", "--only-binary=:all:",
               "--python-version", python_version, "--implementation", "cp", "-d", str(cache)]
        for p in PLATFORMS:
            cmd += ["--platform", p]
        print("pip download " + " ".join(missing), flush=True)
        subprocess.run(cmd + missing, check=True)
    out = {}
    for n, v in pins.items():
        whl = cached_wheel(cache, n, v, py_tag)
        if whl is None:
            sys.exit(f"error: no {py_tag} manylinux wheel of {n}=={v} in {cache}")
        out[n] = whl
    return out


def download_debs(cache: Path) -> list[Path]:
    """The :data:`DEBS` (amd64) from ``cache`` or ``apt-get download`` (own package lists
    under ``cache/lists``, so the system's apt state is untouched)."""
    cache.mkdir(parents=True, exist_ok=True)
    have = {p.name.split("_")[0]: p for p in cache.glob("*.deb")}
    missing = [d for d in DEBS if d not in have]
    if missing:
        lists = cache / "lists"
        (lists / "partial").mkdir(parents=True, exist_ok=True)
        o = ["-oAPT::Architecture=amd64", "-oAPT::Architectures=amd64", f"-oDir::State::Lists={lists}"]
        subprocess.run(["apt-get", *o, "-qq", "update"], check=True)
        subprocess.run(["apt-get", *o, "-qq", "download", *missing], check=True, cwd=cache)
        have = {p.name.split("_")[0]: p for p in cache.glob("*.deb")}
    return [have[d] for d in DEBS]


def unpack_wheel(whl: Path, site: Path) -> list[str]:
    """Extract a wheel's importable files into ``site`` (what ``pip install --target`` puts
    there, without scripts or data files); returns its top-level names."""
    tops = set()
    with zipfile.ZipFile(whl) as z:
        for info in z.infolist():
            top = info.filename.split("/", 1)[0]
            if top.endswith(".data") or top == "share" or info.is_dir():
                continue
            z.extract(info, site)
            tops.add(top)
    return sorted(tops)


def drop_unneeded(site: Path) -> int:
    """Remove :data:`DROP_GLOBS`, :data:`DROP_PLUGINS` and Mitsuba's other variants; bytes removed."""
    gone = 0
    victims = [p for g in DROP_GLOBS for p in site.glob(g)]
    mi = site / "mitsuba"
    for so in mi.glob("*.cpython-*.so"):
        variant = so.name.split(".", 1)[0]
        if variant.startswith(("scalar_", "llvm_", "cuda_")) and variant not in KEEP_VARIANTS:
            victims.append(so)
    victims += [mi / "plugins" / f"{name}.so" for name in DROP_PLUGINS]
    for p in victims:
        if not p.exists():
            continue
        if p.is_dir():
            gone += sum(f.stat().st_size for f in p.rglob("*") if f.is_file())
            shutil.rmtree(p)
        else:
            gone += p.stat().st_size
            p.unlink()
    return gone


def strip_libraries(site: Path) -> int:
    """``strip --strip-unneeded`` every shared library; bytes saved (0 without ``strip``)."""
    if shutil.which("strip") is None:
        print("no strip: libraries keep their symbol tables")
        return 0
    saved = 0
    for so in sorted(site.rglob("*.so*")):
        if so.is_file() and not so.is_symlink():
            before = so.stat().st_size
            subprocess.run(["strip", "--strip-unneeded", str(so)], check=True)
            saved += before - so.stat().st_size
    return saved


def _tar_xz(dest: Path, base: Path, paths: list[Path]) -> None:
    """A reproducible xz tar of ``paths`` (relative to ``base``): sorted, mtime 0, root-owned."""
    files = []
    for p in paths:
        files += [p] + sorted(p.rglob("*")) if p.is_dir() else [p]
    tmp = dest.with_name(dest.name + ".part")
    with lzma.open(tmp, "wb", preset=9) as xz, tarfile.open(fileobj=xz, mode="w", format=tarfile.PAX_FORMAT) as tar:
        for f in files:
            ti = tar.gettarinfo(str(f), arcname=str(f.relative_to(base)))
            ti.mtime, ti.uid, ti.gid, ti.uname, ti.gname = 0, 0, 0, "", ""
            if ti.isreg():
                with open(f, "rb") as fh:
                    tar.addfile(ti, fh)
            else:
                tar.addfile(ti)
    os.replace(tmp, dest)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(MIB), b""):
            h.update(block)
    return h.hexdigest()


def units_of(site: Path, tops: dict[str, list[str]]) -> list[tuple[str, list[Path]]]:
    """(unit name, paths) per distribution; Mitsuba in two (plugins apart), so that no unit
    comes near a chunk's size."""
    units = []
    for name, names in tops.items():
        paths = [site / t for t in names]
        if name == "mitsuba":
            plugins = site / "mitsuba" / "plugins"
            core = [p for p in sorted((site / "mitsuba").iterdir()) if p != plugins]
            units.append(("mitsuba-plugins", [plugins]))
            units.append(("mitsuba", core + [p for p in paths if p.name != "mitsuba"]))
        else:
            units.append((_norm(name), paths))
    return units


def pack_chunks(units: list[dict], max_bytes: int) -> list[list[dict]]:
    """First fit decreasing by archive size into chunks of at most ``max_bytes``."""
    chunks: list[list[dict]] = []
    for u in sorted(units, key=lambda u: -u["bytes"]):
        if u["bytes"] > max_bytes:
            sys.exit(f"error: unit {u['name']} is {u['bytes'] / MIB:.1f} MiB, over the chunk size "
                     f"{max_bytes / MIB:.1f} MiB")
        for c in chunks:
            if sum(x["bytes"] for x in c) + u["bytes"] <= max_bytes:
                c.append(u)
                break
        else:
            chunks.append([u])
    return chunks


def tree_bytes() -> int:
    """Bytes of the git working tree that travels with every device command: tracked and
    untracked-not-ignored files (the device tool's rule)."""
    out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                         cwd=ROOT, check=True, capture_output=True).stdout
    total = 0
    for rel in out.decode().split("\0"):
        p = ROOT / rel
        if rel and p.is_file() and not p.is_symlink():
            total += p.stat().st_size
    return total


def print_plan(out: Path) -> int:
    """Print the chunk folders of the bundle in ``out`` and the device calls they need."""
    manifests = sorted(out.glob("chunk*/manifest.json"))
    if not manifests:
        print(f"error: no bundle under {out}; build it first (without --plan)")
        return 2
    man = json.loads(manifests[0].read_text())
    tree = tree_bytes()
    sizes = {}
    for u in man["units"]:
        sizes[u["chunk"]] = sizes.get(u["chunk"], 0) + u["bytes"]
        print(f"  chunk{u['chunk']}  {u['name']:28s} {u['raw_bytes'] / MIB:7.1f} MiB unpacked  "
              f"{u['bytes'] / MIB:6.1f} MiB xz")
    total = sum(sizes.values())
    rel = out.relative_to(ROOT) if out.is_relative_to(ROOT) else out
    print(f"working tree {tree / MIB:.1f} MiB; chunks " +
          ", ".join(f"chunk{c} {b / MIB:.1f} MiB" for c, b in sorted(sizes.items())) + f" (all {total / MIB:.1f} MiB)")
    if tree + total <= TRANSFER_LIMIT - TRANSFER_MARGIN:
        print(f"one call: carry {[f'{rel}/chunk{c}' for c in sorted(sizes)]} "
              f"({(tree + total) / MIB:.1f} of {TRANSFER_LIMIT / MIB:.0f} MiB)")
    else:
        for c, b in sorted(sizes.items()):
            ok = "fits" if tree + b <= TRANSFER_LIMIT - TRANSFER_MARGIN else "DOES NOT FIT"
            print(f"call {c}: carry ['{rel}/chunk{c}'] ({(tree + b) / MIB:.1f} of {TRANSFER_LIMIT / MIB:.0f} MiB, {ok})")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="bundle folder (ignored by git)")
    ap.add_argument("--python-version", default="3.12", help="the device's Python (major.minor)")
    ap.add_argument("--max-chunk-mib", type=float, default=None,
                    help="largest chunk folder (default: 64 MiB − working tree − 4 MiB, at most 60)")
    ap.add_argument("--plan", action="store_true", help="only print the existing bundle's chunks and calls")
    args = ap.parse_args(argv)
    out = args.out.resolve()
    if args.plan:
        return print_plan(out)
    if not re.fullmatch(r"3\.\d+", args.python_version):
        sys.exit(f"error: --python-version {args.python_version!r}: expected major.minor, e.g. 3.12")
    tree = tree_bytes()
    max_bytes = (int(args.max_chunk_mib * MIB) if args.max_chunk_mib is not None
                 else min(MAX_CHUNK, TRANSFER_LIMIT - TRANSFER_MARGIN - tree))
    if max_bytes <= 4 * MIB:
        sys.exit(f"error: chunk size {max_bytes / MIB:.1f} MiB: the working tree ({tree / MIB:.1f} MiB) "
                 "leaves no room in a 64 MiB transfer")

    pins = pinned_versions()
    wheels = download_wheels(pins, out / "cache" / "wheels", args.python_version)
    debs = download_debs(out / "cache" / "debs")

    stage = out / "stage"
    shutil.rmtree(stage, ignore_errors=True)
    site = stage / "site"
    site.mkdir(parents=True)
    raw = 0
    tops = {}
    for name, whl in wheels.items():
        tops[name] = unpack_wheel(whl, site)
        raw += whl.stat().st_size
    unpacked = sum(f.stat().st_size for f in site.rglob("*") if f.is_file())
    dropped = drop_unneeded(site)
    saved = strip_libraries(site)
    print(f"wheels {raw / MIB:.1f} MiB, unpacked {unpacked / MIB:.1f} MiB; dropped {dropped / MIB:.1f} MiB, "
          f"strip saved {saved / MIB:.1f} MiB", flush=True)

    debdir = stage / "debs"
    debdir.mkdir()
    for d in debs:
        shutil.copy2(d, debdir / d.name)

    units = []
    unit_dir = stage / "units"
    unit_dir.mkdir()
    for name, paths in units_of(site, tops) + [("gl-debs", [debdir])]:
        kind = "debs" if name == "gl-debs" else "site"
        base = stage if kind == "debs" else site
        dest = unit_dir / f"{name}.tar.xz"
        paths = [p for p in paths if p.exists()]
        _tar_xz(dest, base, paths)
        rawb = sum(f.stat().st_size for p in paths for f in ([p] if p.is_file() else p.rglob("*")) if f.is_file())
        units.append({"name": name, "kind": kind, "archive": dest.name, "bytes": dest.stat().st_size,
                      "raw_bytes": rawb, "sha256": _sha256(dest)})
        print(f"  {name:28s} {rawb / MIB:7.1f} MiB → {dest.stat().st_size / MIB:6.1f} MiB", flush=True)

    chunks = pack_chunks(units, max_bytes)
    for old in out.glob("chunk*"):
        shutil.rmtree(old)
    for i, c in enumerate(chunks, 1):
        for u in c:
            u["chunk"] = i
    manifest = {"python": args.python_version, "versions": pins, "keep_variants": list(KEEP_VARIANTS),
                "debs": [d.name for d in debs], "chunks": len(chunks),
                "units": sorted(units, key=lambda u: (u["chunk"], u["name"]))}
    manifest["id"] = hashlib.sha256(json.dumps(manifest["units"], sort_keys=True).encode()).hexdigest()[:16]
    for i, c in enumerate(chunks, 1):
        folder = out / f"chunk{i}"
        folder.mkdir()
        for u in c:
            os.replace(unit_dir / u["archive"], folder / u["archive"])
        (folder / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    shutil.rmtree(stage)
    print(f"bundle {manifest['id']} in {out} (chunks of at most {max_bytes / MIB:.1f} MiB)")
    return print_plan(out)


if __name__ == "__main__":
    sys.exit(main())
