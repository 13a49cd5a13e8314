"""The report's verdicts on the seed's claims (shift-invariant error bound, polygons vs
frame time, grid size vs frame rate) and the per-source headlines."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .config import SI_BOUND
from .results import pct, sec, short_label


def headlines(by_src, fronts) -> list[str]:
    """Per source: the base point, the most accurate point, the Pareto front (truth planes)."""
    L = ["## Headlines", "",
         "Mean relative L2 error on the truth planes and total time (acquisition + processing + render):", ""]
    for s, recs in by_src.items():
        ok = [r for r in recs if r.get("plane_error_mean") is not None]
        base = next((r for r in ok if ["base", "base"] in r["memberships"]), None)
        if not ok or base is None:
            continue
        best = min(ok, key=lambda r: (r["plane_error_mean"], r["total_s"]))
        front = [r for r in ok if r["id"] in fronts.get(s, set())]
        front.sort(key=lambda r: r["total_s"])
        room = [r for r in ok if r.get("room_rel_l2") is not None and r["render"]["backend"] == "mitsuba"]
        L.append(f"- **{s}**: base {pct(base['plane_error_mean'], 1)} in {sec(base['total_s'])} s; most accurate "
                 f"{short_label(best)} {pct(best['plane_error_mean'], 1)} in {sec(best['total_s'])} s; Pareto front "
                 + " → ".join(f"{short_label(r)} ({pct(r['plane_error_mean'], 1)}, {sec(r['total_s'])} s)" for r in front)
                 + (f"; room render (Mitsuba) {pct(min(r['room_rel_l2'] for r in room), 1)}…"
                    f"{pct(max(r['room_rel_l2'] for r in room), 1)}" if room else "; no room truth render")
                 + ".")
    L.append("")
    return L


def claim_si(records) -> list[str]:
    L = ["### Shift-invariant error bound (seed: constant geometric term, error ≤ 8 %)", ""]
    rows = [(r, p) for r in records for p in r["planes"] if "si_vs_exact" in p]
    if not rows:
        return L + ["Not checked: no point has an exact model.", ""]
    L += ["For every point with an exact model, the shift-invariant model (G taken at the measure and "
          "cell centres) is evaluated on the same planes; the table gives its largest deviation from "
          "the exact model, and its error against the truth beside the exact model's.", "",
          "| source | points | planes | max ‖SI − exact‖/‖exact‖ | at | worst SI error vs truth (exact) | within 8 % |",
          "|---|---|---|---|---|---|---|"]
    for s in sorted({r["source"] for r, _ in rows}):
        rs = [(r, p) for r, p in rows if r["source"] == s]
        worst_r, worst_p = max(rs, key=lambda rp: rp[1]["si_vs_exact"])
        tr, tp = max(rs, key=lambda rp: rp[1]["si_rel_l2"] - rp[1]["rel_l2"])
        n_in = sum(p["si_vs_exact"] <= SI_BOUND for _, p in rs)
        L.append(f"| {s} | {len({r['id'] for r, _ in rs})} | {len(rs)} | {pct(worst_p['si_vs_exact'])} | "
                 f"{short_label(worst_r)}, z = {worst_p['z']:g} m | {pct(tp['si_rel_l2'])} ({pct(tp['rel_l2'])}) | "
                 f"{n_in}/{len(rs)} |")
    over = [(r, p) for r, p in rows if p["si_vs_exact"] > SI_BOUND]
    if not over:
        verdict = "holds for every point and plane of this study."
    else:
        zs = sorted({p["z"] for _, p in over})
        verdict = (f"exceeded on {len(over)} of {len(rows)} (point, plane) pairs, at z = "
                   + ", ".join(f"{z:g}" for z in zs) + " m: " +
                   "; ".join(f"{r['source']} {short_label(r)} z = {p['z']:g} m: {pct(p['si_vs_exact'])}"
                             for r, p in sorted(over, key=lambda rp: -rp[1]["si_vs_exact"])[:6]) + ".")
    L += ["", "**Verdict:** " + verdict, "", "![shift-invariant](shift_invariant.png)", ""]
    return L


def claim_polygons(records, gl_reason) -> list[str]:
    L = ["### \"20× more polygons ⇒ 2× slower\" (GPU renderer)", ""]
    rows = [r for r in records if ["base", "base"] in r["memberships"] and len(r.get("gl") or {}) >= 2]
    if not rows:
        why = gl_reason or "no base point has GL timings in two scenes"
        return L + [f"Not checked: {why}.", ""]
    g0 = next(iter(rows[0]["gl"].values()))
    size = g0.get("size", ["?", "?"])
    L += [f"The base model of each source in both scenes, default GPU options, {size[0]}×{size[1]} pixels, "
          "median wall-clock ms per frame (after `ctx.finish()`). *static light*: the shadow maps are "
          "reused (lighting pass only); *moving light*: every frame redoes the shadow maps, as the "
          "seed's renderer did.", "",
          "| source | scene | triangles | measures | static light ms | moving light ms |", "|---|---|---|---|---|---|"]
    ratios = []
    for r in rows:
        items = sorted(r["gl"].values(), key=lambda g: g["triangles"])
        for g in items:
            L.append(f"| {r['source']} | {Path(g['scene']).name} | {g['triangles']} | {r['measures']} | "
                     f"{g['median_ms']:.1f} | {g.get('moving_median_ms', float('nan')):.1f} |")
        lo, hi = items[0], items[-1]
        ratios.append((hi["triangles"] / lo["triangles"], hi["median_ms"] / lo["median_ms"],
                       hi.get("moving_median_ms", np.nan) / lo.get("moving_median_ms", np.nan)))
    tri = ratios[0][0]
    st = [x for _, x, _ in ratios]
    mv = [x for _, _, x in ratios]
    L += ["", f"**Verdict:** {tri:.1f}× more triangles ⇒ {min(mv):.2f}–{max(mv):.2f}× the frame time with a "
          f"moving light, {min(st):.2f}–{max(st):.2f}× with a static one (seed: 20× ⇒ 2×). " +
          ("Consistent with the seed (at most ~2× for ~20× the geometry): the cost per frame is dominated "
           "by the per-measure lighting, not the triangles." if max(mv) <= 2.5 else
           "Geometry costs more here than the seed found (software rasteriser: llvmpipe)."), ""]
    return L


def claim_grid_fps(records, study, gl_reason) -> list[str]:
    L = ["### Grid size vs frame rate", ""]
    pts = [r for r in records if (r.get("gl") or {})]
    first = Path(study.gl.scenes[0]).stem if study.gl.scenes else None
    rows = sorted({(r["source"], r["measures"], r["grid"], r["gl"][first]["median_ms"],
                    r["gl"][first].get("moving_median_ms", float("nan")))
                   for r in pts if first in r["gl"]})
    mits = sorted({(r["source"], r["measures"], r["grid"], r["render_s"]) for r in records
                   if r["render"]["backend"] == "mitsuba" and r.get("render_s") is not None
                   and r["model"] == "exact" and r["storage"] == "float32"
                   and r["render"] == records[0]["render"]})
    if rows:
        L += [f"GL frame time of the models of the grid sweep in `{first}` (default options, "
              f"{study.gl.width}×{study.gl.height}):", "",
              "| source | grid | measures | static light ms | fps | moving light ms | fps |", "|---|---|---|---|---|---|---|"]
        L += [f"| {s} | {g} | {m} | {ms:.1f} | {1000 / ms:.2f} | {mv:.1f} | {1000 / mv:.2f} |"
              for s, m, g, ms, mv in rows]
        L.append("")
        slopes = []
        for s in sorted({x[0] for x in rows}):
            xs = [(m, ms, mv) for src, m, _, ms, mv in rows if src == s]
            if len(xs) >= 2:
                (m0, t0, v0), (m1, t1, v1) = xs[0], xs[-1]
                slope = np.polyfit(np.log([x[0] for x in xs]), np.log([x[1] for x in xs]), 1)[0]
                slopes.append(slope)
                L.append(f"- {s}: {m1 / m0:.1f}× the measures ⇒ {t1 / t0:.2f}× the frame time (static light), "
                         f"{v1 / v0:.2f}× (moving light); log-log slope {slope:.2f} (1 = linear in the "
                         "number of measures).")
        if slopes:
            lo, hi = min(slopes), max(slopes)
            L += ["", f"**Verdict:** frame time ∝ (measures)^{lo:.2f}…{hi:.2f} (static light) — " +
                  ("close to linear: each measure is one more projective light to sum, so the grid size "
                   "sets the frame rate." if lo > 0.6 else
                   "clearly sub-linear here: fixed per-frame costs still weigh at these sizes." if hi > 0.2 else
                   "almost flat here: fixed per-frame costs dominate at these sizes.")]
        L.append("")
    else:
        L += [f"GL frame times: not measured ({gl_reason or 'no GL timings'})."]
        L.append("")
    if mits:
        L += ["For reference, the Mitsuba room render time (base render settings) against the number of "
              "measures — this is not the seed's claim, which is about the GPU renderer:", "",
              "| source | grid | measures | Mitsuba render s |", "|---|---|---|---|"]
        seen = set()
        for s, m, g, t in mits:
            if (s, m) in seen:
                continue
            seen.add((s, m))
            L.append(f"| {s} | {g} | {m} | {sec(t)} |")
        L.append("")
    return L
