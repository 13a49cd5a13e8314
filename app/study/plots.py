"""The report's PNG plots: error vs time with the Pareto front, one plot per axis, the
shift-invariant model against the exact one (matplotlib, loaded when a report is written)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from nearfield import io

from .config import SI_BOUND, Axis
from .results import pareto_front, short_label


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path: Path):
    plt = _plt()
    with io.atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)


def _plain_log(ax, which="both"):
    """Log axes with plain tick labels (2, 5, 10, 20 … not 2×10⁰)."""
    from matplotlib.ticker import FuncFormatter, LogLocator
    fmt = FuncFormatter(lambda v, _: f"{v:g}")
    axes = {"x": [ax.xaxis], "y": [ax.yaxis], "both": [ax.xaxis, ax.yaxis]}[which]
    for a in axes:
        a.set_major_locator(LogLocator(base=10, subs=(1.0, 1.5, 2.0, 3.0, 5.0, 7.0)))
        a.set_major_formatter(fmt)
        a.set_minor_formatter(FuncFormatter(lambda v, _: ""))


def plot_pareto(source, recs, front_ids, path: Path):
    plt = _plt()
    have_room = any(r.get("room_rel_l2") is not None for r in recs)
    fig, axes = plt.subplots(1, 2 if have_room else 1, figsize=(13 if have_room else 7, 5.5),
                             constrained_layout=True, squeeze=False)
    for ax, key, title in zip(axes[0], ("plane_error_mean", "room_rel_l2"),
                              ("mean relative L2 on the truth planes", "relative L2 of the room render")):
        pts = [r for r in recs if r.get(key) is not None]
        front = pareto_front(pts, error_key=key)
        for gl, style in ((False, dict(c="0.55", marker="o", label="points (Mitsuba render)")),
                          (True, dict(c="C2", marker="^", label="points (GPU render vs direct-light truth)"))):
            sel = [r for r in pts if (r["render"]["backend"] == "gl") == gl]
            if sel:
                ax.scatter([r["total_s"] for r in sel], [100 * r[key] for r in sel], s=22, **style)
        fr = [pts[k] for k in front]
        ax.plot([r["total_s"] for r in fr], [100 * r[key] for r in fr], "o-", c="C3", mfc="none", ms=9,
                label="Pareto front")
        labelled = {}
        for r in fr + [r for r in pts if ["base", "base"] in r["memberships"]]:
            xy = (round(np.log10(r["total_s"]), 1), round(np.log10(100 * r[key]), 1))   # ~25 % buckets
            labelled.setdefault(xy, (r, []))[1].append(short_label(r))
        for (r, labels) in labelled.values():
            ax.annotate(", ".join(dict.fromkeys(labels)), (r["total_s"], 100 * r[key]), fontsize=7,
                        xytext=(4, 3), textcoords="offset points")
        if key == "room_rel_l2" and any(r.get("room_noise_floor") for r in pts):
            for r in pts:
                if r.get("room_noise_floor"):
                    ax.plot([r["total_s"]], [100 * r["room_noise_floor"]], "_", c="C0", ms=8)
            ax.plot([], [], "_", c="C0", label="Monte Carlo noise floor")
        ax.set_xscale("log")
        ax.set_yscale("log")
        _plain_log(ax)
        ax.set_xlabel("total time: acquisition + processing + render [s]")
        ax.set_ylabel(f"{title} [%]")
        ax.set_title(f"{source}: error vs time (labels: the Pareto front and the base)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    _save(fig, path)


def _axis_x(axis: Axis, r):
    return {"measures": r["measures"], "spp": r["spp"], "render_spp": r["render"]["spp"],
            "resolution": int(r["resolution"].split("x")[0]),
            "noise": 100.0 * r["image_noise"] if r.get("image_noise") else None}.get(axis.x)


def axis_series(axis: Axis, src: str, records, base_rec):
    """(label, record) along an axis for one source, in the axis's order; the base point
    stands in for the value equal to it."""
    out = []
    for v in axis.values:
        for r in records:
            if r["source"] == src and [axis.name, v.label] in r["memberships"]:
                out.append((v.label, r))
                break
    return out


def plot_axis(axis: Axis, series: dict, path: Path):
    plt = _plt()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.5), constrained_layout=True)
    numeric = axis.x != "label"
    for k, (src, pts) in enumerate(series.items()):
        if not pts:
            continue
        xs = [(_axis_x(axis, r) if numeric else n) for n, (lab, r) in enumerate(pts)]
        xs = [np.nan if x is None else x for x in xs]
        e = [100 * r["plane_error_mean"] if r["plane_error_mean"] is not None else np.nan for _, r in pts]
        room = [100 * r["room_rel_l2"] if r.get("room_rel_l2") is not None else np.nan for _, r in pts]
        t = [r["total_s"] for _, r in pts]
        a1.plot(xs, e, "o-", c=f"C{k}", label=f"{src}: truth planes")
        if not all(np.isnan(room)):
            a1.plot(xs, room, "s--", c=f"C{k}", alpha=0.6, label=f"{src}: room render")
        a2.plot(xs, t, "o-", c=f"C{k}", label=src)
        if not numeric:
            for ax in (a1, a2):
                ax.set_xticks(range(len(pts)), [lab for lab, _ in pts], rotation=20, fontsize=8)
    xl = {"measures": "number of measures n_u·n_v", "spp": "samples per pixel (acquisition)",
          "render_spp": "render samples per pixel", "resolution": "pixels / cells per side",
          "noise": "image noise [%] (as measured by the acquisition)", "label": axis.name}[axis.x]
    for ax in (a1, a2):
        ax.set_xlabel(xl)
        ax.grid(True, which="both", alpha=0.3)
        if numeric:
            ax.set_xscale("log")
            _plain_log(ax, "x")
    a1.set_yscale("log")
    _plain_log(a1, "y")
    a1.set_ylabel("relative L2 error [%]")
    a1.set_title(f"error vs {axis.name}")
    a2.set_ylabel("total time [s]")
    a2.set_title(f"time vs {axis.name}")
    a1.legend(fontsize=7)
    a2.legend(fontsize=7)
    _save(fig, path)


def plot_si(records, path: Path):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.5), constrained_layout=True)
    srcs = sorted({r["source"] for r in records})
    for k, s in enumerate(srcs):
        for r in records:
            if r["source"] != s:
                continue
            for p in r["planes"]:
                if "si_vs_exact" in p:
                    ax.scatter([p["z"]], [100 * p["si_vs_exact"]], c=f"C{k}", s=14)
        ax.scatter([], [], c=f"C{k}", label=s)
    ax.axhline(100 * SI_BOUND, c="k", ls="--", lw=1, label="seed: ≤ 8 %")
    ax.set_xscale("log")
    ax.set_yscale("log")
    _plain_log(ax)
    ax.set_xlabel("truth plane z [m]")
    ax.set_ylabel("‖E_shift-invariant − E_exact‖ / ‖E_exact‖ [%]")
    ax.set_title("shift-invariant vs exact model, every point and plane")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    _save(fig, path)


def plot_planes(source: str, titles: list[str], evals: list[list], path: Path):
    """One row per truth plane: the truth, each column's model irradiance (luminance, the
    truth's scale) and each column's signed error in % of the truth's peak (one symmetric
    scale per row). ``evals[c][p]``: the PlaneEvaluation of column c on plane p."""
    from nearfield.figures import luminance
    plt = _plt()
    n_rows, n_cols = len(evals[0]), len(evals)
    fig, axes = plt.subplots(n_rows, 1 + 2 * n_cols, figsize=(2.3 * (1 + 2 * n_cols), 2.4 * n_rows + 0.4),
                             constrained_layout=True, squeeze=False)
    for p in range(n_rows):
        ev0 = evals[0][p]
        truth = luminance(ev0.truth)
        peak = float(np.max(truth)) or 1.0
        errs = [100.0 * (luminance(evals[c][p].irradiance) - truth) / peak for c in range(n_cols)]
        lim = max(float(np.max(np.abs(e))) for e in errs) or 1.0
        ny, nx = truth.shape
        ext = (ev0.origin[0] - 0.5 * ev0.pitch[0], ev0.origin[0] + (nx - 0.5) * ev0.pitch[0],
               ev0.origin[1] - 0.5 * ev0.pitch[1], ev0.origin[1] + (ny - 0.5) * ev0.pitch[1])
        kw = {"origin": "lower", "extent": ext}
        row = axes[p]
        row[0].imshow(truth, cmap="inferno", vmin=0.0, vmax=peak, **kw)
        row[0].set_title(f"truth, z = {ev0.z:g} m", fontsize=8)
        for c in range(n_cols):
            ev = evals[c][p]
            row[1 + c].imshow(luminance(ev.irradiance), cmap="inferno", vmin=0.0, vmax=peak, **kw)
            row[1 + c].set_title(f"{titles[c]}\n{100 * ev.rel_l2:.1f} %" if ev.rel_l2 is not None else titles[c],
                                 fontsize=7)
            im = row[1 + n_cols + c].imshow(errs[c], cmap="coolwarm", vmin=-lim, vmax=lim, **kw)
            row[1 + n_cols + c].set_title(f"error, % of peak\n{titles[c]}", fontsize=7)
        fig.colorbar(im, ax=row[-1], fraction=0.05)
        for a in row:
            a.tick_params(labelsize=6)
    fig.suptitle(f"{source}: prefiltered (dual) against point-sampled (pinhole) acquisitions", fontsize=10)
    _save(fig, path)
