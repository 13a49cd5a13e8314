"""The report's sections on accuracy across points: the time of each stage and the error
per plane of every base point (ci and full sizes side by side), the model kinds, prefiltering
against point sampling, the projection limit and where the rig is blind. Each returns
Markdown lines from the records and the journaled analyses (:meth:`StudyRunner.analyses`)."""
from __future__ import annotations

from .analyses import least_noisy, noise_extrapolation, noise_sweep
from .results import pct, sec

KIND_NAMES = {"exact": "exact", "shift_invariant": "shift-invariant", "normalised": "normalised"}


def _base(recs):
    return next((r for r in recs if ["base", "base"] in r["memberships"]), None)


def _by_z(rec, key="rel_l2"):
    return {p["z"]: p.get(key) for p in rec["planes"]}


def _label(r) -> str:
    return "base" if ["base", "base"] in r["memberships"] else r["label"]


def stages(by_src) -> list[str]:
    """Time per stage and error per plane of each source's base point."""
    L = ["## Time per stage and error per plane", "",
         "Each source's base point: the acquisition's size, its images' measured noise (RMS over "
         "the images of the relative standard error the simulation estimated), the wall-clock seconds "
         "of each stage (CPU seconds of the acquisition in brackets) and the error on every truth plane. "
         "Sources named `…_full` run the shipped full-size presets (their default noise target), the "
         "others the ci presets the sweeps use.", "",
         "| source | setup, grid | images × pixels | image noise | acquisition s (CPU) | truth s | "
         "processing s | evaluation s | room render s | error per plane |",
         "|---|---|---|---|---|---|---|---|---|---|"]
    for s, recs in by_src.items():
        b = _base(recs)
        if b is None:
            continue
        planes = ", ".join(f"{p['z']:g} m: {pct(p['rel_l2'])}" for p in b["planes"])
        L.append(f"| {s} | {b['setup']}, {b['grid']} | {b.get('images') or '–'} × {b['resolution']} | "
                 f"{pct(b.get('image_noise'))} | {sec(b['acquisition_s'])} ({sec(b.get('acquisition_cpu_s'))}) | "
                 f"{sec(b.get('truth_s'))} | {sec(b['processing_s'])} | {sec(b.get('evaluation_s'))} | "
                 f"{sec(b.get('render_s'))} | {planes} |")
    return L + [""]


def model_kinds(by_src) -> list[str]:
    """Exact, shift-invariant and normalised models of each base dataset, per plane."""
    L = ["## Model kinds: exact, shift-invariant, normalised", "",
         "The three kinds are made from the same measurements (the base dataset of each source). "
         "*exact* divides by the geometric term G pointwise, *shift-invariant* by G at the measure "
         "and cell centres, *normalised* each coefficient by the measurement a unit-radiance source "
         "gives through the same filter and cell (exact for constant radiance). The best kind of "
         "each plane is bold.", ""]
    rows = []
    for s, recs in by_src.items():
        b = _base(recs)
        if b is None:
            continue
        kinds = {r["model"]: _by_z(r) for r in recs
                 if r["dataset_key"] == b["dataset_key"] and r["storage"] == "float32"}
        if b["model"] == "exact" and "shift_invariant" not in kinds:
            kinds["shift_invariant"] = _by_z(b, "si_rel_l2")    # the base point's own SI figures
        if len(kinds) < 2:
            continue
        order = [k for k in KIND_NAMES if k in kinds]
        for z in sorted(_by_z(b)):
            errs = {k: kinds[k].get(z) for k in order}
            best = min((e, k) for k, e in errs.items() if e is not None)[1] if any(
                e is not None for e in errs.values()) else None
            cells = [f"**{pct(errs[k])}**" if k == best else pct(errs[k]) for k in order]
            rows.append((s, z, order, cells, best))
    if not rows:
        return []
    wins: dict[str, int] = {}
    for s, z, order, cells, best in rows:
        wins[best] = wins.get(best, 0) + 1
    L += ["| source | z | " + " | ".join(KIND_NAMES.values()) + " |", "|---|---|---|---|---|"]
    for s, z, order, cells, best in rows:
        d = dict(zip(order, cells))
        L.append(f"| {s} | {z:g} m | " + " | ".join(d.get(k, "–") for k in KIND_NAMES) + " |")
    L += ["", "**Verdict:** best on " + ", ".join(f"{n} of {len(rows)} (source, plane) pairs: {KIND_NAMES[k]}"
                                                   for k, n in sorted(wins.items(), key=lambda kv: -kv[1])) +
          ". The normalised kind is exact where the radiance is constant over a support; where a "
          "support holds an edge (the disk's rim, the slide's texture, an LED's lobe) no per-coefficient "
          "divisor helps, and near S the light the rig does not record (below) bounds every kind alike.", ""]
    return L


def point_sampling(by_src, pictures: dict) -> list[str]:
    """The dual (prefiltering) acquisition against pinhole (point-sampling) ones."""
    L = ["## Prefiltering against point sampling", "",
         "A pinhole acquisition (`filter.kind = \"pinhole\"`: an opaque plate with one small square "
         "hole per position, one image each) records point samples L(c_ij, x) on S, as a near-field "
         "goniophotometer or a luminance camera does; its model interpolates them (tent basis, "
         "shift-invariant: bilinear on S). The dual acquisition records the projection of L on the "
         "basis through the printed dual filters (prefiltering). Same source, sensor, sample count "
         "and truth planes; *images* counts the exposures (the dual takes two per position, t⁺ and t⁻).", ""]
    any_rows = False
    for s, recs in by_src.items():
        b = _base(recs)
        holes = sorted((r for r in recs if r.get("filter_kind") == "pinhole"), key=lambda r: r.get("images") or 0)
        if b is None or not holes:
            continue
        any_rows = True
        si = next((r for r in recs if r["dataset_key"] == b["dataset_key"] and r["model"] == "shift_invariant"
                   and r["storage"] == "float32"), None)
        cols = [("dual, exact", b)] + ([("dual, shift-invariant", si)] if si else []) + \
               [(f"pinhole {r['grid']}", r) for r in holes]
        L += [f"### {s}", "",
              "| z | " + " | ".join(f"{n} ({r.get('images') or '?'} images)" for n, r in cols) + " |",
              "|---|" + "---|" * len(cols)]
        for z in sorted(_by_z(b)):
            L.append(f"| {z:g} m | " + " | ".join(pct(_by_z(r).get(z)) for _, r in cols) + " |")
        L.append("| image noise | " + " | ".join(pct(r.get("image_noise")) for _, r in cols) + " |")
        L.append("")
        pic = pictures.get(s)
        if pic and pic.get("file"):
            L += [f"![{s}: truth, dual and pinhole models]({pic['file']})", ""]
    if not any_rows:
        return []
    L += ["What to look for in the pictures: a point sample sees the radiance at one point of S, so "
          "whatever varies faster than the hole spacing aliases — each LED's beam splits into one "
          "bundle per hole, the flashlight's beam into ghost copies on the lattice of holes, the "
          "projector's lens rim becomes a polygon — where the dual filters average it over the "
          "support first. Small holes also pass little light: their images are noisier at equal "
          "samples per pixel (last row).", ""]
    return L


def projection_limit(study, by_src, limits: dict) -> list[str]:
    """What noise costs against what the basis cannot represent, per plane."""
    L = ["## The projection limit: noise against representation", "",
         "Measurement noise adds its variance to the squared error of the model's expectation: "
         "E‖m − t‖² = ‖E m − t‖² + k·x, with x the mean of 1/spp over the images (proportional to the "
         "images' variance). A least-squares fit of e² on x over each source's noise sweep (the base "
         "point and the `spp` / `noise` axes) gives the error of noise-free measurements — what the "
         "basis, the dual and the rig's coverage allow — and the share of the base point's squared "
         "error that noise causes (the pipeline's loss to noise). *‖m − m_best‖* is the base model's "
         "distance to the least noisy model of the sweep, relative to the truth.", ""]
    any_rows = False
    for s, recs in by_src.items():
        b = _base(recs)
        if b is None:
            continue
        sweep = sorted(noise_sweep(study, recs, b), key=lambda r: -(r.get("inv_spp") or 0))
        if len(sweep) < 2 or any(r.get("inv_spp") is None for r in sweep):
            continue
        any_rows = True
        best = least_noisy(sweep)
        dist = {p["z"]: p["distance"] for p in (limits.get(s) or {}).get("planes", [])}
        heads = [(_label(r) if "spp" in _label(r) else f"{_label(r)}, {1 / r['inv_spp']:.0f} spp") +
                 f" (noise {pct(r.get('image_noise'), 1)})" for r in sweep]
        L += [f"### {s}", "",
              "| z | " + " | ".join(heads) + " | noise-free (fit) | noise share at base | ‖m − m_best‖ |",
              "|---|" + "---|" * (len(sweep) + 3)]
        for z in sorted(_by_z(b)):
            errs = [_by_z(r).get(z) for r in sweep]
            fit = noise_extrapolation([r["inv_spp"] for r in sweep], errs)
            eb = _by_z(b).get(z)
            if fit is not None and eb:
                share = max(0.0, min(1.0, 1.0 - fit["noise_free"] ** 2 / eb ** 2))
                nf = pct(fit["noise_free"]) + (" (clamped)" if fit["clamped"] else "")
            else:
                share, nf = None, "–"
            L.append(f"| {z:g} m | " + " | ".join(pct(e) for e in errs) +
                     f" | {nf} | {pct(share, 0)} | {pct(dist.get(z)) if best is not None else '–'} |")
        L.append("")
    return L if any_rows else []


def blind_spots(by_src, recorded: dict) -> list[str]:
    """The recorded fraction of each plane's light and the errors split by it."""
    L = ["## Where the rig is blind", "",
         "The light reaching a truth plane through what the acquisition records — rays from a filter "
         "support on S to a recorded pixel or screen cell — against all of it (*recorded*, with its "
         "Monte Carlo noise), computed by the acquisition's own estimator restricted to those rays "
         "(`nearfield evaluate --truth DATASET --recorded` prints the same). Each model kind's error "
         "against the full truth, against the recorded light (what the pipeline loses of what it was "
         "given) and on the cells whose light is fully recorded.", ""]
    rows = 0
    for s in by_src:
        a = recorded.get(s)
        if not a:
            continue
        if "error" in a:
            L += [f"- {s}: not computed — {a['error']}", ""]
            continue
        kinds = [k for k in KIND_NAMES if any(k in p["models"] for p in a["planes"])]
        L += [f"### {s}", "",
              "| z | recorded | fully recorded cells | " +
              " | ".join(f"{KIND_NAMES[k]}: truth / recorded / fully recorded cells" for k in kinds) + " |",
              "|---|---|---|" + "---|" * len(kinds)]
        for p in a["planes"]:
            cells = []
            for k in kinds:
                m = p["models"].get(k, {})
                cells.append(f"{pct(m.get('rel_l2'))} / {pct(m.get('rel_l2_recorded'))} / "
                             f"{pct(m.get('rel_l2_fully_recorded'))}")
            L.append(f"| {p['z']:g} m | {pct(p['recorded_fraction'], 1)} (± {pct(p['recorded_noise'], 1)}) | "
                     f"{p['fully_recorded_cells']}/{p['plane_cells']} | " + " | ".join(cells) + " |")
            rows += 1
        L.append("")
    return L if rows or len(L) > 2 else []
