"""``report.md`` and the files beside it: :func:`write_report`."""
from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import tomli_w

from nearfield import io

from .claims import claim_grid_fps, claim_polygons, claim_si, headlines
from .config import RESULTS, StudyConfig
from .plots import axis_series, plot_axis, plot_pareto, plot_si
from .sections import blind_spots, model_kinds, point_sampling, projection_limit, stages
from .results import PLANE_COLUMNS, POINT_COLUMNS, axis_of, csv_rows, pareto_front, pct, sec, write_csv

if TYPE_CHECKING:
    from .runner import StudyRunner


def write_report(study: StudyConfig, records: list[dict], out, *, runner: StudyRunner | None = None,
                 command: str | None = None) -> list[Path]:
    """report.md + PNG plots + points.csv, planes.csv, results.json, study.toml in ``out``."""
    out = Path(out)
    failed = [r for r in records if r.get("failed")]
    records = [r for r in records if not r.get("failed")]
    # a point shares a dataset / model when an earlier point (in study order) made it
    seen_d, seen_m = set(), set()
    for r in records:
        r["shared_dataset"] = r["dataset_key"] in seen_d
        r["shared_model"] = r["model_key"] in seen_m
        seen_d.add(r["dataset_key"])
        seen_m.add(r["model_key"])
    files = []
    fronts = {}
    by_src: dict[str, list] = {}
    for r in records:
        by_src.setdefault(r["source"], []).append(r)
    for s, recs in by_src.items():
        fronts[s] = {recs[k]["id"] for k in pareto_front(recs)}
    rows = csv_rows(records, fronts)
    write_csv(out / "points.csv", rows, POINT_COLUMNS)
    prow = []
    for r in records:
        ax, val = axis_of(r)
        for p in r["planes"]:
            prow.append({"source": r["source"], "id": r["id"], "axis": ax, "value": val, **p})
    write_csv(out / "planes.csv", prow, PLANE_COLUMNS)
    files += [out / "points.csv", out / "planes.csv"]
    resolved = study.to_dict(relative_to=out)
    with io.atomic_path(out / "study.toml") as tmp:
        Path(tmp).write_text(f"# resolved study config of {study.path} (paths relative to this folder)\n"
                             + tomli_w.dumps(_toml_clean(resolved)), encoding="utf-8")
    files.append(out / "study.toml")
    truths = {}
    if runner is not None:           # the truth renders this study uses, by source
        for p in runner.points:
            k = runner.truth_key(p, p.choice.render)
            t = runner.journal.get("truths", k)
            if t is not None and k not in truths:
                truths[k] = {"source": p.source.name, **t}
    gl_reason = None
    if runner is not None and runner.backends.get("gl") is not None:
        gl_reason = runner.backends["gl"].available()
    io.write_json(out / RESULTS, {"study": resolved, "points": [_relative_paths(r, out) for r in records],
                                  "failed": failed,
                                  "truth_renders": [{**t, "file": _rel(t.get("file"), out)} for t in truths.values()],
                                  "gl_unavailable": gl_reason, "command": command,
                                  "journal": _portable_journal(runner, out)})
    files.append(out / RESULTS)
    # plots
    plots = {}
    for s, recs in by_src.items():
        p = out / f"pareto_{_slug(s)}.png"
        plot_pareto(s, recs, fronts[s], p)
        plots[("pareto", s)] = p
    for ax in study.axes:
        series = {s: axis_series(ax, s, records, None) for s in by_src}
        if any(len(v) >= 1 for v in series.values()):
            p = out / f"axis_{ax.name}.png"
            plot_axis(ax, series, p)
            plots[("axis", ax.name)] = p
    if any(r.get("si_vs_exact_max") is not None for r in records):
        p = out / "shift_invariant.png"
        plot_si(records, p)
        plots[("si", "")] = p
    files += list(plots.values())
    analyses = {k: runner.analyses(k) if runner is not None else {} for k in ("recorded", "limit", "pictures")}
    files += [out / a["file"] for a in analyses["pictures"].values() if (out / a.get("file", "")).is_file()]
    md = _markdown(study, records, by_src, fronts, plots, truths, gl_reason, command, out, failed, analyses)
    with io.atomic_path(out / "report.md") as tmp:
        Path(tmp).write_text(md, encoding="utf-8")
    files.insert(0, out / "report.md")
    return files


def _rel(path, out: Path):
    return os.path.relpath(path, out) if isinstance(path, str) and os.path.isabs(path) else path


def _relative_paths(rec: dict, out: Path) -> dict:
    """A point record as results.json keeps it: its preset and GL scenes relative to the
    report folder (as study.toml names them), so that the file does not carry the folder
    the checkout lay in."""
    gl = {k: {**g, "scene": _rel(g.get("scene"), out)} for k, g in (rec.get("gl") or {}).items()}
    return {**rec, "config": _rel(rec.get("config"), out), **({"gl": gl} if rec.get("gl") else {})}


def _portable_journal(runner, out: Path) -> dict:
    """The runner's portable journal sections with the paths they name relative to ``out``."""
    if runner is None:
        return {}
    j = runner.portable_journal()
    return {**j, "gl": {k: {**g, "scene": _rel(g.get("scene"), out)} for k, g in j["gl"].items()},
            "truths": {k: {**t, "file": _rel(t.get("file"), out)} for k, t in j["truths"].items()}}


def _toml_clean(d):
    if isinstance(d, dict):
        return {k: _toml_clean(v) for k, v in d.items() if v is not None}
    if isinstance(d, (list, tuple)):
        return [_toml_clean(v) for v in d]
    return d


def _slug(s: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in s)


def _markdown(study, records, by_src, fronts, plots, truths, gl_reason, command, out: Path,
              failed=(), analyses=None) -> str:
    L = [f"# Study: {study.name}", ""]
    if study.description:
        L += [study.description, ""]
    if command:
        L += ["Made by", "", "```sh", command, "```", ""]
    n_acq = len({r["dataset_key"] for r in records})
    n_mod = len({r["model_key"] for r in records})
    L += [f"{len(records)} points over {len(by_src)} source(s): {n_acq} acquisitions simulated, "
          f"{n_mod} models processed (points with equal acquisition configs share one dataset, "
          "equal models one model file). Design: a base point per source plus one-axis-at-a-time "
          "sweeps" + (" and the explicit products " + ", ".join("×".join(p.axes) for p in study.products)
                      if study.products else "") + " (not the full factorial).", ""]
    L += ["**Reading the figures.** *acq* is the simulated acquisition (the filter images; the truth "
          "planes are timed apart and not counted), *proc* processing (incl. the storage codec), "
          "*render* the room render (Mitsuba: wall clock of one image incl. scene load, after an untimed "
          "1-spp render that compiles the kernels; GL: median frame time); *total* = acq + proc + render. Times are wall-clock seconds on a "
          "shared 2-core machine (noisy; use them as ratios and trends); *CPU s* is the process CPU time "
          "(all threads, + child processes) of the same acq + proc + render spans (GL: mean per frame), "
          "which the machine's other load does not inflate (– where not recorded). *planes* is the mean "
          "relative L2 error ‖E_model − E_true‖₂/‖E_true‖₂ over the evaluation planes (all points "
          "of a source use the same planes, pinned to its base configuration); *SI vs exact* the "
          "largest deviation of the shift-invariant model from the exact one over those planes; "
          "*room* the relative L2 between the room lit by the model and by the true source at equal "
          "settings (GL: against the Mitsuba direct-light render, path at depth 2, since the GPU renderer "
          "computes direct light only), with its Monte Carlo noise floor (truth-half difference, scaled to "
          "the model render's spp; GL: the truth's alone): a room error near its floor is noise, not model "
          "error.", ""]
    if failed:
        L += [f"**{len(failed)} point(s) failed** (retried by a rerun):", ""]
        L += [f"- {r['source']}, " + ", ".join(f"{a}={v}" for a, v in r["memberships"]) + f": {r['failed']}"
              for r in failed]
        L.append("")
    if gl_reason:
        L += [f"**GPU renderer:** not run — {gl_reason}. GL points and the GL claims are skipped; "
              "rerunning the same command once it is available adds them (finished points are kept).", ""]
    L += headlines(by_src, fronts)
    # claims
    L += ["## The seed's claims", ""]
    L += claim_si(records)
    L += claim_polygons(records, gl_reason)
    L += claim_grid_fps(records, study, gl_reason)
    an = analyses or {}
    L += stages(by_src)
    L += point_sampling(by_src, an.get("pictures", {}))
    L += projection_limit(study, by_src, an.get("limit", {}))
    L += blind_spots(by_src, an.get("recorded", {}))
    L += model_kinds(by_src)
    for s, recs in by_src.items():
        L += [f"## {s}", ""]
        base = next((r for r in recs if ["base", "base"] in r["memberships"]), None)
        if base:
            L += [f"Base point: setup {base['setup']}, grid {base['grid']} (h = {base['h_mm']:.3g} mm), "
                  f"{base['basis']} / {base['dual_kind']}, {base['resolution']} cells, {base['spp']} spp, "
                  f"effects: {', '.join(base['effects']) or 'none'}; model {base['model']} / {base['storage']}; "
                  f"render {base['render']['backend']} {base['render']['integrator']} "
                  f"{base['render']['spp']} spp. Config `{os.path.relpath(base['config'], out)}`.", ""]
            if base.get("render_note"):
                L += [f"Room render: {base['render_note']}.", ""]
        if ("pareto", s) in plots:
            L += [f"![Pareto {s}]({plots[('pareto', s)].name})", ""]
        front = fronts.get(s, set())
        L += ["| axis | value | grid | acq s | proc s | render s | total s | CPU s | planes | SI vs exact | room (noise floor) | Pareto |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in recs:
            for a, v in (r["memberships"] if r["memberships"] else [("?", "?")]):
                room = pct(r.get("room_rel_l2"), 1)
                if r.get("room_noise_floor") is not None:
                    room += f" ({pct(r['room_noise_floor'], 1)})"
                if r.get("gl_ms_per_frame") is not None:
                    room += f", {r['gl_ms_per_frame']:.1f} ms/frame"
                L.append(f"| {a} | {v} | {r['grid']} | {sec(r['acquisition_s'])}"
                         f"{'*' if r.get('acquisition_time_estimated') else ''}"
                         f"{' (shared)' if r.get('shared_dataset') else ''} | "
                         f"{sec(r['processing_s'])} | {sec(r['render_s'])} | {sec(r['total_s'])} | "
                         f"{sec(r.get('total_cpu_s'))} | {pct(r['plane_error_mean'])} | {pct(r.get('si_vs_exact_max'))} | {room} | "
                         f"{'●' if r['id'] in front else ''} |")
                break
        L.append("")
        plane_z = sorted({p["z"] for r in recs for p in r["planes"]})
        if plane_z:
            L += ["Relative L2 error per truth plane:", "",
                  "| axis | value | " + " | ".join(f"z = {z:g} m" for z in plane_z) + " |",
                  "|---|---|" + "---|" * len(plane_z)]
            for r in recs:
                a, v = ("base", "base") if ["base", "base"] in r["memberships"] else axis_of(r)
                by_z = {p["z"]: p["rel_l2"] for p in r["planes"]}
                L.append(f"| {a} | {v} | " + " | ".join(pct(by_z.get(z)) for z in plane_z) + " |")
            L.append("")
        notes = sorted({r["render_note"] for r in recs if r.get("render_note")})
        if notes:
            L += ["Notes: " + "; ".join(notes) + ".", ""]
    L += ["## Sweeps", ""]
    for ax in study.axes:
        if ("axis", ax.name) in plots:
            L += [f"### {ax.name} ({ax.kind})", "", f"![{ax.name}]({plots[('axis', ax.name)].name})", ""]
    if truths:
        L += ["## Truth renders (room lit by the true source)", "",
              "| source | integrator / depth | spp | seconds | noise (relative L2) | note |",
              "|---|---|---|---|---|---|"]
        for t in truths.values():
            if "error" in t:
                L.append(f"| {t.get('source', '–')} | – | – | – | – | {t['error']} |")
            else:
                L.append(f"| {t.get('source', '–')} | {t['integrator']} / {t['max_depth']} | {t['spp']} | "
                         f"{sec(t['seconds'])} | {pct(t['noise'])} | |")
        L.append("")
    L += ["Raw figures: `points.csv` (one row per point), `planes.csv` (one row per point and plane), "
          "`results.json` (everything, incl. the overrides of every point), `study.toml` (the resolved "
          "study config). " + ("* acquisition time scaled from a resumed simulation." if any(
              r.get("acquisition_time_estimated") for r in records) else ""), ""]
    return "\n".join(L)
