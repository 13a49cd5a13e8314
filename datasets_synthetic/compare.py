"""Compare a regenerated dataset folder with a committed one, at a stated tolerance.

The simulator gives byte-identical files for the same seed on the same machine. On another
x86 CPU, Dr.Jit's LLVM backend uses another vector width (AVX2: 8 lanes, AVX-512: 16), so
float32 sums over samples run in another order and the last bits differ. A float32 sum of
N terms in any order differs from another order by at most ~log2(N)·2⁻²⁴ of its magnitude
for blocked sums (N ≤ 10⁷: ≤ 1.4·10⁻⁶), so two runs agree when

* every float image: max |a − b| ≤ RTOL · max |b| over the image (RTOL = 1e-5, ~7× that bound);
* every LDR image (PNG/TIFF codes): codes differ by at most 1 (a value on a rounding edge);
* every JSON/TOML number: |a − b| ≤ RTOL · max(|a|, |b|), and a ``noise`` (a relative
  standard error, dimensionless) also passes when both are ≤ NOISE_FLOOR = 1e-12: a
  deterministic cubature's error estimate is float64 round-off (~1e-16) whose digits
  follow the summation order; all other content identical;
* the same set of files.

    python datasets_synthetic/compare.py COMMITTED REGENERATED   # exit 1 and one line per difference
"""
from __future__ import annotations

import json
import sys
import tomllib
from pathlib import Path

import numpy as np

RTOL = 1e-5
NOISE_FLOOR = 1e-12


def _close_numbers(a, b, where: str, out: list) -> None:
    if isinstance(a, bool) or isinstance(b, bool) or not isinstance(a, (int, float)) \
            or not isinstance(b, (int, float)):
        if isinstance(a, dict) and isinstance(b, dict):
            if a.keys() != b.keys():
                out.append(f"{where}: keys differ ({sorted(a.keys() ^ b.keys())})")
                return
            for k in a:
                _close_numbers(a[k], b[k], f"{where} {k}" if where.endswith(":") else f"{where}.{k}", out)
        elif isinstance(a, list) and isinstance(b, list):
            if len(a) != len(b):
                out.append(f"{where}: lengths differ ({len(a)} vs {len(b)})")
                return
            for n, (x, y) in enumerate(zip(a, b)):
                _close_numbers(x, y, f"{where}[{n}]", out)
        elif a != b:
            out.append(f"{where}: {a!r} != {b!r}")
        return
    if where.endswith(".noise") and max(abs(a), abs(b)) <= NOISE_FLOOR:
        return
    if abs(a - b) > RTOL * max(abs(a), abs(b)):
        out.append(f"{where}: {a!r} vs {b!r} (relative difference above {RTOL:g})")


def _compare_images(a: Path, b: Path, name: str, out: list) -> None:
    from nearfield import io
    x, y = io.read_image(a), io.read_image(b)
    if x.shape != y.shape or x.dtype != y.dtype:
        out.append(f"{name}: {x.shape} {x.dtype} vs {y.shape} {y.dtype}")
        return
    if x.dtype.kind in "ui":
        worst = int(np.max(np.abs(x.astype(np.int64) - y.astype(np.int64)), initial=0))
        if worst > 1:
            out.append(f"{name}: codes differ by up to {worst} (> 1)")
        return
    x, y = x.astype(np.float64), y.astype(np.float64)
    peak = float(np.max(np.abs(y), initial=0.0))
    worst = float(np.max(np.abs(x - y), initial=0.0))
    if worst > RTOL * peak:
        out.append(f"{name}: differs by {worst:.3g} = {worst / peak if peak else float('inf'):.3g} of its peak "
                   f"(> {RTOL:g})")
    meta_a, meta_b = io.read_image_metadata(a), io.read_image_metadata(b)
    if meta_a != meta_b:
        out.append(f"{name}: metadata differ")


def compare(committed: Path, regenerated: Path) -> list[str]:
    """The differences beyond the tolerances above (empty: the folders agree)."""
    committed, regenerated = Path(committed), Path(regenerated)
    files_a = {p.relative_to(committed) for p in committed.rglob("*") if p.is_file()}
    files_b = {p.relative_to(regenerated) for p in regenerated.rglob("*") if p.is_file()}
    out = [f"{f}: only in {committed}" for f in sorted(files_a - files_b)]
    out += [f"{f}: only in {regenerated}" for f in sorted(files_b - files_a)]
    for f in sorted(files_a & files_b):
        a, b = committed / f, regenerated / f
        if a.read_bytes() == b.read_bytes():
            continue
        if f.suffix == ".json":
            _close_numbers(json.loads(a.read_text()), json.loads(b.read_text()), f"{f}:", out)
        elif f.suffix == ".toml":
            _close_numbers(tomllib.loads(a.read_text()), tomllib.loads(b.read_text()), f"{f}:", out)
        elif f.suffix in (".exr", ".png", ".tif", ".tiff"):
            _compare_images(a, b, str(f), out)
        else:
            out.append(f"{f}: bytes differ")
    return out


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__.strip().splitlines()[-1].strip(), file=sys.stderr)
        return 2
    diffs = compare(Path(argv[0]), Path(argv[1]))
    for d in diffs:
        print(d)
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
