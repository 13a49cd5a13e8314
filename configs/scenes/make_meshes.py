"""Generate the small meshes used by the example scenes (run from anywhere):

    python configs/scenes/make_meshes.py

meshes/torus.obj: a torus of major radius 1, minor radius 0.35 in the xz plane (axis +y),
48 × 25 segments = 1200 vertices, 2400 triangles, coordinates to 5 decimals. The output is
deterministic, so re-running it reproduces the committed file byte for byte.
"""
from __future__ import annotations

import math
from pathlib import Path

HERE = Path(__file__).resolve().parent


def torus(n_major: int = 48, n_minor: int = 25, R: float = 1.0, r: float = 0.35):
    verts, faces = [], []
    for i in range(n_major):
        a = 2 * math.pi * i / n_major
        for j in range(n_minor):
            b = 2 * math.pi * j / n_minor
            rho = R + r * math.cos(b)
            verts.append((rho * math.cos(a), r * math.sin(b), rho * math.sin(a)))
    for i in range(n_major):
        for j in range(n_minor):
            v00 = i * n_minor + j
            v10 = ((i + 1) % n_major) * n_minor + j
            v01 = i * n_minor + (j + 1) % n_minor
            v11 = ((i + 1) % n_major) * n_minor + (j + 1) % n_minor
            faces += [(v00, v01, v11), (v00, v11, v10)]
    return verts, faces


def write_obj(path: Path, verts, faces, comment: str) -> None:
    lines = [f"# {comment}"]
    lines += [f"v {x:.5f} {y:.5f} {z:.5f}" for x, y, z in verts]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n", encoding="ascii")


def main() -> None:
    v, f = torus()
    write_obj(HERE / "meshes" / "torus.obj", v, f,
              f"torus R=1 r=0.35, {len(v)} vertices, {len(f)} triangles (make_meshes.py)")


if __name__ == "__main__":
    main()
