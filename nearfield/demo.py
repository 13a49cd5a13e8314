"""``make demo``: the main job end to end on an embedded default.

At this stage of the project: the printable filter set for the seed's bell basis
(9×7 grid, h = 10 mm, 1200 dpi) and a plot of every basis against its dual.
Later stages extend it to simulate → process → render.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np


def plot_bases(path: Path, tolerance: float = 1e-4) -> Path:
    """One panel per basis: φ and its shift-invariant dual φ̃ (x in units of h)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from . import io
    from .basis import BASES
    from .dual import shift_invariant_dual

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


def main(argv=None) -> int:
    from .cli import _filter_summary
    from .filterset import FilterSetSpec, write_filter_set

    out = Path(argv[0] if argv else "demo_out")
    spec = FilterSetSpec(basis="bell", dual_kind="shift_invariant", spacing=0.01, grid=(9, 7), dpi=1200)
    doc = write_filter_set(spec, out / "filters")
    plot = plot_bases(out / "bases_and_duals.png")
    print(_filter_summary(doc, out / "filters"))
    print(f"plot              {plot}")
    print(f"demo output in    {out.resolve()}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
