"""The study's analyses across points (run after the points, each journaled by content):
where the rig is blind (:func:`recorded_analysis`), the projection limit
(:func:`noise_extrapolation`, :func:`model_distances`), the images' noise
(:func:`image_noise_summary`) and the plane pictures of prefiltering against point
sampling (:func:`plane_evaluations`)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from nearfield import io
from nearfield.modelfile import load_model
from nearfield.process.evaluate import PlaneEvaluation, evaluate_plane, relative_l2, truth_plane


def image_noise_summary(folder) -> dict:
    """The acquisition's own measure of its images' noise (``dataset.json`` truth.images):
    image_noise, the RMS over the lit images of each image's relative standard error, and
    inv_spp, the mean over the images of 1/spp (samples per pixel, all rounds) — to which the
    variance of a model made from them is proportional at a fixed per-sample variance."""
    files = io.read_json(Path(folder) / "dataset.json").get("truth", {}).get("images", {}).get("files", {})
    # light-traced images have no samples per pixel (spp None), images not made yet no noise
    noise = np.array([f["noise"] for f in files.values() if (f.get("noise") or 0.0) > 0.0], np.float64)
    spp = np.array([f["spp"] for f in files.values() if (f.get("spp") or 0) > 0], np.float64)
    return {"image_noise": float(np.sqrt(np.mean(noise ** 2))) if noise.size else None,
            "inv_spp": float(np.mean(1.0 / spp)) if spp.size else None}


def plane_evaluations(model_file, folder, model=None) -> list[PlaneEvaluation]:
    """The model ``model_file`` (or the loaded ``model`` of that file) evaluated on every
    truth plane of the dataset ``folder``, with the truth image and the error. A full-size
    model takes minutes per plane, so the evaluations are kept beside the model file
    (``MODEL.planes.pkl``, for that dataset and those planes) and read back from there."""
    import pickle
    from nearfield.dataset import load_dataset
    planes = [p["z"] for p in load_dataset(folder).truth.get("planes", [])]
    cache = Path(str(model_file) + ".planes.pkl")
    key = [str(Path(folder).resolve()), planes, Path(model_file).stat().st_mtime_ns]
    if cache.is_file():
        with open(cache, "rb") as f:
            got = pickle.load(f)
        if got.get("key") == key:
            return got["evaluations"]
    model = load_model(model_file) if model is None else model
    evals = [evaluate_plane(model, z, truth=folder) for z in planes]
    with io.atomic_path(cache) as tmp:
        with open(tmp, "wb") as f:
            pickle.dump({"key": key, "evaluations": evals}, f)
    return evals


def recorded_analysis(folder, models: dict[str, str], *, noise: float = 0.01) -> dict:
    """Where the rig is blind, on each truth plane of the simulated dataset ``folder``: the
    light that reaches the plane through what the acquisition records (E_rec, by
    :func:`nearfield.acquire.recorded.recorded_truth`) against all of it, and for each model
    of ``models`` ({label: model file}, made from that dataset) its error against the full
    truth, against E_rec (what the pipeline loses of what it was given) and on the cells whose
    light is fully recorded. {"planes": [...]} or {"error": why} where the source has no
    kernel to restrict (ray sets, the traced flashlight)."""
    from nearfield.acquire.recorded import compare_recorded, recorded_truth
    from nearfield.dataset import load_dataset
    from nearfield.errors import ConfigError
    evals = {k: plane_evaluations(f, folder) for k, f in models.items()}
    out = []
    for n, plane in enumerate(load_dataset(folder).truth.get("planes", [])):
        rec_plane, truth = truth_plane(folder, plane["z"])
        try:
            rec = recorded_truth(folder, rec_plane, noise=noise)
        except ConfigError as e:
            return {"error": str(e)}
        row = {"z": plane["z"], "models": {}}
        for k, ev in evals.items():
            c = compare_recorded(rec, truth, ev[n].irradiance)
            row.update({key: c[key] for key in ("recorded_fraction", "recorded_noise",
                                                 "fully_recorded_cells", "plane_cells")})
            row["models"][k] = {"rel_l2": ev[n].rel_l2, "rel_l2_recorded": c["rel_l2_recorded"],
                                "rel_l2_fully_recorded": c["rel_l2_fully_recorded"]}
        out.append(row)
    return {"planes": out}


def model_distances(file_a, file_b, folder) -> list[dict]:
    """Per truth plane of ``folder``: ‖E_a − E_b‖ / ‖E_true‖ for two models of the same
    source (the shipped-noise model against the least noisy one), beside each one's error."""
    ea, eb = plane_evaluations(file_a, folder), plane_evaluations(file_b, folder)
    out = []
    for a, b in zip(ea, eb):
        nt = float(np.linalg.norm(np.asarray(a.truth, np.float64)))
        d = float(np.linalg.norm(np.asarray(a.irradiance, np.float64) - np.asarray(b.irradiance, np.float64)))
        out.append({"z": a.z, "distance": d / nt if nt > 0 else None, "rel_l2_a": a.rel_l2, "rel_l2_b": b.rel_l2})
    return out


def noise_sweep(study, recs: list[dict], base: dict) -> list[dict]:
    """A source's noise sweep: its base point and the points of the axes whose x is "spp"
    or "noise", with the base's model kind and storage (so only the measurements' noise
    differs)."""
    axes = {a.name for a in study.axes if a.x in ("spp", "noise")}
    out = [base]
    for r in recs:
        if r is not base and r["model"] == base["model"] and r["storage"] == base["storage"] \
                and any(a in axes for a, _ in r["memberships"]):
            out.append(r)
    return out


def least_noisy(sweep: list[dict]) -> dict | None:
    """The point of ``sweep`` with the most samples per pixel (smallest mean 1/spp)."""
    pts = [r for r in sweep if r.get("inv_spp")]
    return min(pts, key=lambda r: r["inv_spp"]) if len(pts) >= 2 else None


def noise_extrapolation(xs, errors) -> dict | None:
    """The error of noise-free measurements from a noise sweep: measurement noise adds its
    variance to the squared error of the model's expectation, E‖m − t‖² = ‖E m − t‖² + k·x,
    with x ∝ the variance of the measurements (here the mean 1/spp). Least squares of e² on
    (1, x) over the sweep gives b² = ‖E m − t‖²/‖t‖² (the error that remains with no noise:
    the basis, the dual and what the rig does not record) and k. None with fewer than two
    distinct x; b² < 0 (an error that falls faster than the noise model allows) is clamped
    to 0 and flagged."""
    x = np.asarray(xs, np.float64)
    e2 = np.asarray(errors, np.float64) ** 2
    ok = np.isfinite(x) & np.isfinite(e2)
    x, e2 = x[ok], e2[ok]
    if np.unique(x).size < 2:
        return None
    A = np.stack([np.ones_like(x), x], axis=1)
    (b2, k), *_ = np.linalg.lstsq(A, e2, rcond=None)
    clamped = bool(b2 < 0)
    b2 = max(float(b2), 0.0)
    return {"noise_free": math.sqrt(b2), "slope": float(k), "clamped": clamped,
            "residual": float(np.sqrt(np.mean((A @ np.array([b2, k]) - e2) ** 2)))}
