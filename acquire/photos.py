"""``simulate-acquire --as-photos``: what a real rig leaves on disk, and nothing else.

A simulated acquisition is run into a work folder beside the output (``DIR.simulation``,
resumable like any simulation, removed once the photos are written); then ``DIR`` receives

    photos/        the camera files: setup A 16-bit TIFF sensor counts, setup B the camera's
                   own codes (8/16-bit TIFF brackets) or linear half-float EXR, each with its
                   exposure time in the file's metadata (TIFF ExposureTime / EXR expTime);
                   no position tags, no truth
    targets/       charuco.json and registration.json (as ``nearfield targets`` writes them)
    rig.toml       what a person measures at the rig (:mod:`nearfield.rig`)
    captures.csv   one row per file: role, position, sign; exposure left blank where the
                   file carries it

so that ``nearfield dataset init DIR/rig.toml DIR/captures.csv -o DS`` then ``process`` can be
compared with processing the simulated dataset itself.

Setup-A counts: exposure = (counts − black_level)·scale with scale = the largest recorded
value (or the full well) / ``COUNTS_HEADROOM`` and black_level a pedestal that keeps noisy
negative values representable, as a real sensor's offset does; the quantisation step is
thus ~1.5e-5 of the peak.
"""
from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import tomli_w

from nearfield import io
from nearfield.dataset import load_dataset
from nearfield.errors import ConfigError
from nearfield.rig import RIG_FORMAT, RIG_VERSION, write_captures
from nearfield.targets import charuco_document, registration_document

from .config import AcquisitionConfig
from .simulate import SimulationResult, simulate

__all__ = ["simulate_photos", "write_photos", "COUNTS_HEADROOM"]

#: full-scale counts of the setup-A export below the 16-bit maximum (65535): the peak lands at
#: 60000 so that no recorded value clips
COUNTS_HEADROOM = 60000.0


def _work_folder(out: Path) -> Path:
    return out.with_name(out.name + ".simulation")


def simulate_photos(cfg: AcquisitionConfig, out_dir, *, resume: bool = False, progress=None,
                    client=None) -> SimulationResult:
    """Simulate ``cfg`` and write its photo folder ``out_dir`` (see the module docstring);
    ``client``: the images computed on a Dask cluster (:func:`~.simulate.simulate`)."""
    out = Path(out_dir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ConfigError(f"{out}: output folder exists and is not empty; choose another -o")
    work = _work_folder(out)
    if work.exists() and not resume:
        raise ConfigError(f"{work}: an interrupted --as-photos run is here; rerun with --resume or remove it")
    res = simulate(cfg, work, resume=resume, progress=progress, client=client)
    write_photos(work, out, cfg)
    shutil.rmtree(work)
    return res


def _counts_scale(ds, cfg: AcquisitionConfig) -> tuple[float, float]:
    """(scale [J/m² per count], black_level [counts]) for the setup-A export."""
    lo, hi = 0.0, 0.0
    files = [f for e in ds.images for f in e.files] + [d["file"] for d in ds.extra.get("calibration", {}).get("dark", [])]
    for f in files:
        a = io.read_image(ds.root / f)
        lo, hi = min(lo, float(a.min())), max(hi, float(a.max()))
    full = cfg.sensor.full_well if cfg.sensor.full_well > 0 else 0.0
    scale = max(hi, full) / COUNTS_HEADROOM if max(hi, full) > 0 else 1.0
    black = float(math.ceil(-lo / scale) + 16) if lo < 0 else 0.0
    if black + max(hi, full) / scale > 65535:
        raise ConfigError(f"{ds.root}: the recorded range ({lo:g} … {hi:g} J/m²) does not fit 16-bit counts")
    return scale, black


def _tiff_counts(src: Path, dst: Path, scale: float, black: float, exposure: float | None) -> None:
    a = io.read_image(src).astype(np.float64)
    counts = np.clip(np.rint(a / scale + black), 0, 65535).astype(np.uint16)
    io.write_image(dst, counts, attributes=_exposure_tag(exposure))


def _exposure_tag(exposure: float | None) -> dict:
    return {} if exposure is None else {"ExposureTime": float(exposure)}


def _camera_file(src: Path, dst_dir: Path, exposure: float | None) -> str:
    """A camera file of the same pixels: integer codes as TIFF, float as half EXR; the name
    of the written file (relative to the photo folder)."""
    a = io.read_image(src)
    if a.dtype.kind in "ui":
        dst = dst_dir / (src.stem + ".tif")
        io.write_image(dst, a, attributes=_exposure_tag(exposure))
    else:
        dst = dst_dir / (src.stem + ".exr")
        io.write_image(dst, a.astype(np.float32), dtype="half" if a.dtype == np.float16 else None,
                       attributes=_exposure_tag(exposure))
    return f"photos/{dst.name}"


def _grid_table(cfg: AcquisitionConfig) -> dict:
    g = cfg.grid
    return {"n_u": g.n_u, "n_v": g.n_v, "h": g.h_u, "h_v": g.h_v, "centre": list(g.middle)}


def _filter_table(cfg: AcquisitionConfig) -> dict:
    f = cfg.filter
    return {"basis": f.basis, "dual_kind": f.dual_kind, "tolerance": f.tolerance,
            "regularization": f.regularization, "split": f.split}


def _rig_a(cfg, ds, scale, black) -> dict:
    s, fx = cfg.sensor, cfg.effects
    sensor = {"n_s": s.n_s, "n_t": s.n_t, "pitch": s.pitch, "pitch_t": s.pitch_t, "offset": list(s.offset),
              "scale": scale, "black_level": black}
    if s.full_well > 0:
        sensor["saturation"] = s.full_well / scale + black
    if fx.sensor_angular_response:
        sensor["angular_exponent"] = s.angular_exponent
    if fx.sensor_noise:
        sensor["shot_noise_gain"] = s.shot_noise_gain
    return {"sensor": sensor}


def _rig_b(cfg, ds) -> dict:
    cam, sc = ds.extra["camera"], cfg.screen
    camera = {"radiance_gain": cam["radiance_gain"], "shot_noise_gain": cam.get("shot_noise_gain", 0.0),
              "response": dict(cam["response"])}
    screen = {"albedo": sc.albedo, "n_s": sc.n_s, "n_t": sc.n_t, "pitch": sc.pitch, "pitch_t": sc.pitch_t,
              "centre": list(sc.centre), "half_size": list(ds.extra["screen"]["half_size"])}
    targets = {"registration": "targets/registration.json"}
    cal = ds.extra["calibration"]
    if "charuco" in cal:
        targets["charuco"] = "targets/charuco.json"
    if "flat" in cal:
        targets["flat_radiance"] = cal["flat"]["radiance"]
    return {"camera": camera, "screen": screen, "targets": targets}


def _captures_a(ds, out: Path, scale: float, black: float) -> list[dict]:
    rows = []
    for e in ds.images:
        name = f"photos/{Path(e.files[0]).stem}.tif"
        _tiff_counts(ds.root / e.files[0], out / name, scale, black, e.exposures[0])
        rows.append({"file": name, "role": "position", "i": e.index[0], "j": e.index[1], "sign": e.sign})
    for d in ds.extra.get("calibration", {}).get("dark", []):
        name = f"photos/{Path(d['file']).stem}.tif"
        _tiff_counts(ds.root / d["file"], out / name, scale, black, d["exposure"])
        rows.append({"file": name, "role": "dark"})
    return rows


def _captures_b(ds, out: Path) -> list[dict]:
    rows = []
    photos = out / "photos"
    for e in ds.images:
        for f, t in zip(e.files, e.exposures):
            rows.append({"file": _camera_file(ds.root / f, photos, t), "role": "position",
                         "i": e.index[0], "j": e.index[1], "sign": e.sign})
    cal = ds.extra["calibration"]
    for d in cal.get("dark", []):
        rows.append({"file": _camera_file(ds.root / d["file"], photos, d["exposure"]), "role": "dark"})
    if "flat" in cal:
        rows.append({"file": _camera_file(ds.root / cal["flat"]["file"], photos, cal["flat"]["exposure"]),
                     "role": "flat"})
    for f in cal.get("charuco", {}).get("files", []):
        rows.append({"file": _camera_file(ds.root / f, photos, None), "role": "charuco"})
    rows.append({"file": _camera_file(ds.root / cal["registration"]["file"], photos, None), "role": "registration"})
    return rows


def _targets(ds, out: Path) -> None:
    cal = ds.extra["calibration"]
    reg = cal["registration"]
    io.write_json(out / "targets" / "registration.json",
                  registration_document(reg["markers"], reg["plane_z"], reg["dictionary"]))
    if "charuco" in cal:
        io.write_json(out / "targets" / "charuco.json", charuco_document(cal["charuco"]["board"]))


def write_photos(dataset_dir, out_dir, cfg: AcquisitionConfig) -> Path:
    """Turn the simulated dataset ``dataset_dir`` (made from ``cfg``) into the photo folder
    ``out_dir``, written as a whole (a temporary folder renamed at the end)."""
    ds = load_dataset(dataset_dir)
    rig = {"format": RIG_FORMAT, "version": RIG_VERSION, "setup": ds.setup, "channels": list(ds.channels),
           "z_s": cfg.setup.z_s, "d": cfg.setup.d, "grid": _grid_table(cfg), "filter": _filter_table(cfg)}
    with io.atomic_dir(out_dir) as tmp:
        if ds.setup == "A":
            scale, black = _counts_scale(ds, cfg)
            rows = _captures_a(ds, tmp, scale, black)
            rig.update(_rig_a(cfg, ds, scale, black))
        else:
            rows = _captures_b(ds, tmp)
            rig.update(_rig_b(cfg, ds))
            _targets(ds, tmp)
        with io.atomic_path(tmp / "rig.toml") as t:
            Path(t).write_text(tomli_w.dumps(rig), encoding="utf-8")
        write_captures(tmp / "captures.csv", rows)
    return Path(out_dir)
