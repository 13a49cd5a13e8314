"""The figures of a study's records: Pareto fronts, the CSV tables and the short
formatting every table and plot shares."""
from __future__ import annotations

import csv
from pathlib import Path

from nearfield import io


def pareto_front(points, time_key="total_s", error_key="plane_error_mean") -> list[int]:
    """Indices of the non-dominated points (minimising both time and error), in order of
    increasing time. A point is dominated when another is no slower and no worse, and
    strictly better in one; points without both figures are ignored; exact duplicates are
    all kept."""
    idx = [k for k, p in enumerate(points)
           if p.get(time_key) is not None and p.get(error_key) is not None]
    front = []
    for k in idx:
        tk, ek = points[k][time_key], points[k][error_key]
        dominated = any(points[j][time_key] <= tk and points[j][error_key] <= ek and
                        (points[j][time_key] < tk or points[j][error_key] < ek) for j in idx if j != k)
        if not dominated:
            front.append(k)
    return sorted(front, key=lambda k: (points[k][time_key], points[k][error_key]))


POINT_COLUMNS = ["source", "axis", "value", "id", "setup", "grid", "measures", "h_mm", "basis",
                 "dual_kind", "resolution", "spp", "effects", "model", "storage", "render_backend",
                 "render_spp", "render_integrator", "acquisition_s", "truth_s", "processing_s",
                 "evaluation_s", "render_s", "total_s", "acquisition_cpu_s", "processing_cpu_s",
                 "render_cpu_s", "total_cpu_s", "plane_error_mean", "plane_error_max",
                 "si_vs_exact_max", "room_rel_l2", "room_noise_floor", "gl_ms_per_frame",
                 "model_bytes", "shared_dataset", "shared_model", "pareto"]
PLANE_COLUMNS = ["source", "id", "axis", "value", "z", "rel_l2", "si_rel_l2", "si_vs_exact", "truth_noise"]


def axis_of(rec) -> tuple[str, str]:
    for a, v in rec["memberships"]:
        if a != "base":
            return a, v
    return "base", "base"


def csv_rows(records, fronts):
    rows = []
    for r in records:
        ax, val = axis_of(r)
        pareto = r["id"] in fronts.get(r["source"], set())
        row = {**r, "axis": ax if ("base", "base") not in map(tuple, r["memberships"]) else "base",
               "value": val if ("base", "base") not in map(tuple, r["memberships"]) else "base",
               "effects": "+".join(r["effects"]) or "none", "render_backend": r["render"]["backend"],
               "render_spp": r["render"]["spp"], "render_integrator": r["render"]["integrator"],
               "pareto": pareto}
        rows.append(row)
    return rows


def write_csv(path: Path, rows, cols):
    with io.atomic_path(path) as tmp:
        with open(tmp, "w", newline="", encoding="utf-8") as f:
            w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
            w.writeheader()
            for row in rows:
                w.writerow({k: _csv_value(row.get(k)) for k in cols})


def _csv_value(v):
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.6g}"
    return v

def pct(x, digits=2):
    return "–" if x is None else f"{100 * x:.{digits}f} %"


def sec(x):
    return "–" if x is None else (f"{x:.2f}" if x < 10 else f"{x:.1f}")

def short_label(r) -> str:
    a, v = axis_of(r)
    return "base" if ["base", "base"] in r["memberships"] else v
