"""The part of a truth plane that an acquisition records.

A light-field model of a dataset can only be non-zero on the rays the rig saw: a ray leaving
the source crosses S inside the support of some basis function φ_ij and reaches M inside the
cells of image ij (:class:`~.truth.RecordedKernel`). The irradiance those rays alone give on
an evaluation plane, E_rec, splits a model's error on that plane into what the pipeline loses
(model against E_rec) and what the rig never recorded (E − E_rec):

    recorded fraction  f = Σ E_rec / Σ E          (over the plane's cells)

and the cells whose light is fully recorded are those with E_rec ≥ (1 − δ)·E, δ three times
E_rec's relative noise (at least 1 %): there the full truth and the recorded truth agree
within the noise, so the model's error against the truth is its own.

E_rec is estimated with the acquisition's own direct estimator (open plate, point irradiance
at the cell centres, like the truth planes) in rounds until its relative noise reaches
``noise``: a Monte Carlo estimate, because the recorded mask cuts the source's emitting
geometry into pieces no cubature rule follows.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nearfield.basis import get_basis
from nearfield.dataset import load_dataset
from nearfield.errors import ConfigError, FormatError
from nearfield.geometry import TwoPlaneGeometry
from nearfield.metrics import plane_relative_l2
from nearfield.seeds import image_seed

from .config import AcquisitionConfig, load_config
from .estimator import CellGrid
from .simulate import Acquisition
from .transmittance import FilterTransmittance
from .truth import RecordedKernel

__all__ = ["RecordedPlane", "recorded_plane", "recorded_comparison"]

#: smallest relative margin for "fully recorded" (E_rec ≥ (1 − δ)·E)
FULL_MARGIN = 0.01


@dataclass
class RecordedPlane:
    """irradiance: E_rec (n_t, n_s, C) [W m⁻²] at the truth plane's cell centres; noise: its
    relative noise (RMS over cells ≥ 5 % of the max); spp: samples per cell, all rounds."""

    irradiance: np.ndarray
    noise: float
    spp: int

    def fraction(self, truth: np.ndarray) -> float:
        """Σ E_rec / Σ E over the plane (float64; 0 where the truth is dark everywhere)."""
        total = float(np.sum(truth, dtype=np.float64))
        return float(np.sum(self.irradiance, dtype=np.float64)) / total if total > 0 else 0.0

    def fully_recorded(self, truth: np.ndarray) -> np.ndarray:
        """(n_t, n_s) mask of the cells whose light is fully recorded (module docstring)."""
        delta = max(3.0 * self.noise, FULL_MARGIN)
        rec = np.sum(self.irradiance, axis=-1, dtype=np.float64)
        tot = np.sum(truth, axis=-1, dtype=np.float64)
        return (tot > 0) & (rec >= (1.0 - delta) * tot)


def recorded_plane(cfg: AcquisitionConfig, geometry: TwoPlaneGeometry, support: float, plane: dict,
                   *, noise: float = 0.01, seed: int | None = None) -> RecordedPlane:
    """E_rec on a dataset's truth ``plane`` (its record: z, origin = centre of cell (0, 0),
    pitch, shape (n_s, n_t)), for the acquisition ``cfg`` that made the dataset with
    ``geometry`` and the basis ``support`` (half-width in units of h). ``noise``: the relative
    noise target of E_rec; ``seed``: default the config's."""
    src = cfg.source
    if src.rays_given or src.type_name == "reflector_flashlight":
        raise ConfigError(f"source.type = {src.type_name!r}: the recorded part of a truth plane needs a "
                          "source kernel to restrict (ray sets and the traced flashlight have none)")
    if not 0 < noise < 1:
        raise ConfigError(f"recorded truth noise: expected a value in (0, 1), got {noise!r}")
    acq = Acquisition(cfg)
    acq.kernel = RecordedKernel(acq.mi, acq.kernel, geometry, support)
    n_s, n_t = (int(k) for k in plane["shape"])
    ps, pt = (float(p) for p in plane["pitch"])
    cs, ct = (float(c) for c in plane["origin"])
    grid = CellGrid((cs - 0.5 * ps, ct - 0.5 * pt), (ps, pt), (n_s, n_t), float(plane["z"]), jitter=False)
    sim = cfg.simulation
    base = image_seed(sim.seed if seed is None else seed, "recorded", float(plane["z"]))
    est = acq.irradiance(grid, FilterTransmittance.open(), base, sim.truth_spp, noise=noise)
    E = est.mean.reshape(n_t, n_s, -1)
    # stderr of ≥ 2 rounds comes from their spread (estimate_to_noise), so this is E_rec's noise
    return RecordedPlane(E, est.relative_noise(), int(est.spp))


def recorded_truth(dataset, plane: dict, *, noise: float = 0.01) -> RecordedPlane:
    """E_rec on the truth ``plane`` (its record) of the simulated ``dataset`` (a folder),
    from the acquisition config the dataset carries (:func:`recorded_plane`)."""
    ds = load_dataset(dataset)
    cfg_path = ds.root / "config.toml"
    if not cfg_path.is_file():
        raise FormatError(f"{ds.root}: no config.toml (the recorded truth needs the simulated source)")
    cfg = load_config(cfg_path)
    return recorded_plane(cfg, ds.geometry, get_basis(ds.filter["basis"]).support, plane, noise=noise)


def compare_recorded(rec: RecordedPlane, truth: np.ndarray, model_irradiance: np.ndarray) -> dict:
    """A model's irradiance on a truth plane (image ``truth``) split by what the rig
    recorded (``rec``): recorded_fraction, recorded_noise, rel_l2_recorded (model against
    E_rec: the pipeline's own error), fully_recorded_cells, plane_cells, rel_l2_fully_recorded
    (model against the truth on the fully recorded cells; None if there are none). Each
    error is the plane error ``evaluate`` prints (:func:`nearfield.metrics.plane_relative_l2`:
    every channel, dark cells included), so the three compare."""
    full = rec.fully_recorded(truth)
    return {"recorded_fraction": rec.fraction(truth), "recorded_noise": rec.noise,
            "rel_l2_recorded": plane_relative_l2(model_irradiance, rec.irradiance),
            "fully_recorded_cells": int(full.sum()), "plane_cells": int(full.size),
            "rel_l2_fully_recorded": plane_relative_l2(model_irradiance, truth, mask=full) if full.any() else None}


def recorded_comparison(dataset, plane: dict, truth: np.ndarray, model_irradiance: np.ndarray, *,
                        noise: float = 0.01) -> dict:
    """:func:`compare_recorded` of a model's irradiance on a simulated ``dataset``'s truth
    ``plane`` (its record and image ``truth``), E_rec computed here (:func:`recorded_truth`)."""
    return compare_recorded(recorded_truth(dataset, plane, noise=noise), truth, model_irradiance)
