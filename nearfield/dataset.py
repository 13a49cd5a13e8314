"""The dataset folder (DESIGN §9): what a rig (real or simulated) hands to ``process``.

``dataset.json`` (version 1) is specified by the JSON Schema ``nearfield/schemas/
dataset.schema.json`` (published as ``docs/schemas/``; prose, tables and examples in
``docs/formats.md``); :func:`load_dataset` validates against it before anything else. In short::

    format       "nearfield-dataset"
    version      1
    setup        "A" | "B"
    channels     ["R", "G", "B"] or ["Y"]
    geometry     {z_s, d, grid{…}, pixels{…}}   (the model file's block; for setup A
                 pixels.origins are the sensor cells of each image, for setup B the M cells
                 that processing resamples the screen into)
    filter       {basis, dual_kind, tolerance, split, scales[, kind, aperture]}   scales: (n_u, n_v, 2) = max⁺, max⁻;
                 kind "dual" (default) or "pinhole" (point sampling, hole side aperture·h)
    images       [{index: [i, j], sign: "positive"|"negative"|"signed",
                   file: "…" , exposure: seconds}            one float image, or
                  {index, sign, brackets: [{file, exposure}, …]}  LDR exposure brackets;
                   optional pixel_to_m: 2×3 affine]
    calibration  optional {dark, flat, charuco, registration, response}: shots read by process
    sensor       optional, setup A: units, scale, black_level, saturation, angular_exponent, …
    camera       optional, setup B: width, height, format, radiance_gain, shot_noise_gain, response
    screen       optional, setup B: albedo, plane_z, half_size
    truth, config  optional free-form objects of simulated datasets (never read by process)

Unknown keys are refused, at the top level and inside every block except truth and config.

File names are relative to the folder and must stay inside it, and no file may be named by two
entries (images, brackets or calibration shots; compared after path normalisation): a second
entry would count one photograph twice.

Setup A pixel data. Float images (EXR) hold the radiometric exposure in J/m² (irradiance ×
exposure, ``sensor.units``). Integer images (uint8/uint16 counts of a raw sensor) are accepted
only with a declared conversion in the ``sensor`` block:

    sensor.scale        J/m² per count (> 0); required for integer pixels, refused for float ones
    sensor.black_level  counts of zero exposure (default 0), subtracted before scaling
    sensor.saturation   the clipping level, in counts for integer pixels (J/m² for float ones);
                        pixels at the type's maximum (255, 65535) are counted as saturated too

so that exposure = (counts − black_level) · scale [J/m²]. Setup B images are the camera's own
codes (PNG/TIFF brackets through ``camera.response``) or float EXR.

File metadata. A position image may carry the attributes ``nearfield:position`` = "I,J" and
``nearfield:sign`` = "positive" | "negative" | "signed" (the simulator writes them); when present
they must agree with the manifest entry naming the file (:meth:`Dataset.read` checks them).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import io
from .errors import FormatError
from .geometry import TwoPlaneGeometry
from .modelfile import geometry_block
from .validation import DATASET_SCHEMA, shaped_array, validate

__all__ = ["Dataset", "ImageEntry", "load_dataset", "write_manifest", "DATASET_FORMAT", "TRUTH_CELL_MEAN",
           "DATASET_VERSION", "SIGNS", "POSITION_TAG", "SIGN_TAG"]

DATASET_FORMAT = "nearfield-dataset"
DATASET_VERSION = 1
MANIFEST = "dataset.json"
SIGNS = ("positive", "negative", "signed")
OPTIONAL_BLOCKS = ("calibration", "sensor", "camera", "screen", "truth", "config")
POSITION_TAG = "nearfield:position"     # file attribute "I,J": the grid index the image was taken at
SIGN_TAG = "nearfield:sign"             # file attribute: which split filter ("positive", …)
#: truth.planes[].sampling of a plane binned from rays: each value is its cell's mean
#: irradiance (absent: the irradiance at the cell centres)
TRUTH_CELL_MEAN = "cell mean"


@dataclass(frozen=True)
class ImageEntry:
    index: tuple[int, int]
    sign: str
    files: tuple[str, ...]
    exposures: tuple[float, ...]

    @property
    def bracketed(self) -> bool:
        return len(self.files) > 1


@dataclass(frozen=True)
class Dataset:
    """A validated dataset manifest plus the folder it lives in."""

    root: Path
    setup: str
    channels: tuple[str, ...]
    geometry: TwoPlaneGeometry
    filter: dict
    images: tuple[ImageEntry, ...]
    extra: dict = field(default_factory=dict)

    def entry(self, i: int, j: int, sign: str) -> ImageEntry:
        for e in self.images:
            if e.index == (i, j) and e.sign == sign:
                return e
        raise FormatError(f"{self.root / MANIFEST}: no {sign} image for position ({i}, {j})")

    def read(self, entry: ImageEntry, bracket: int = 0) -> np.ndarray:
        """Pixels of one image file, (H, W, C), with shape and finiteness checked."""
        path = self.root / entry.files[bracket]
        img, tags = io.read_image_and_attributes(path, (POSITION_TAG, SIGN_TAG))
        px = self.geometry.pixels
        if self.setup == "A" and img.shape[:2] != (px.n_t, px.n_s):
            raise FormatError(f"{path}: image is {img.shape[1]}×{img.shape[0]}, manifest says "
                              f"{px.n_s}×{px.n_t}")
        if img.shape[2] != len(self.channels):
            raise FormatError(f"{path}: {img.shape[2]} channels, manifest says {len(self.channels)}")
        if img.dtype.kind == "f":
            io.check_finite(img, str(path))
        self.check_tags(entry, path, tags)
        return img

    def check_tags(self, entry: ImageEntry, path: Path, tags: dict) -> None:
        """Refuse a file whose ``nearfield:position`` / ``nearfield:sign`` attributes (``tags``,
        read with its pixels) name another position or sign than the manifest entry (a
        mislabelled or misplaced file); files without the attributes pass."""
        pos, sign = tags.get(POSITION_TAG), tags.get(SIGN_TAG)
        if pos is None and sign is None:
            return
        got_ij = entry.index
        if pos is not None:
            try:
                got_ij = tuple(int(x) for x in str(pos).split(","))
            except ValueError:
                got_ij = ()
            if len(got_ij) != 2:
                raise FormatError(f"{path}: file attribute {POSITION_TAG} = {pos!r} is not \"I,J\"")
        got_sign = entry.sign if sign is None else str(sign)
        if got_sign not in SIGNS:
            raise FormatError(f"{path}: file attribute {SIGN_TAG} = {sign!r} is not one of {', '.join(SIGNS)}")
        if got_ij != entry.index or got_sign != entry.sign:
            raise FormatError(
                f"{path}: the manifest lists it as (i, j, sign) = ({entry.index[0]}, {entry.index[1]}, "
                f"{entry.sign}) but the file's metadata says ({got_ij[0]}, {got_ij[1]}, {got_sign})")

    @property
    def truth(self) -> dict | None:
        return self.extra.get("truth")


def _image_entry(e: dict, n: int, root: Path, grid, manifest: Path) -> ImageEntry:
    """One ``images`` entry that passed the schema: the index must lie inside the grid and
    every file inside the folder, present."""
    i, j = (int(x) for x in e["index"])
    if not (i < grid.n_u and j < grid.n_v):
        raise FormatError(f"{manifest}: images[{n}].index: [{i}, {j}] outside the {grid.n_u}×{grid.n_v} grid")
    if "brackets" in e:
        named = [(f"images[{n}].brackets[{b}].file", s["file"]) for b, s in enumerate(e["brackets"])]
        exposures = [float(s["exposure"]) for s in e["brackets"]]
    else:
        named = [(f"images[{n}].file", e["file"])]
        exposures = [float(e.get("exposure", 1.0))]
    for key, f in named:
        p = (root / f).resolve()
        if root.resolve() not in p.parents:
            raise FormatError(f"{manifest}: {key}: {f!r} points outside the dataset folder")
        if not p.is_file():
            raise FormatError(f"{root / f}: image file listed in {manifest} is missing")
    return ImageEntry((i, j), e["sign"], tuple(f for _, f in named), tuple(exposures))


def load_dataset(path) -> Dataset:
    """Read and validate ``path/dataset.json`` (or the manifest path itself): first against
    the published schema (``nearfield/schemas/dataset.schema.json``, see
    :mod:`nearfield.validation`), then what depends on other values or on the folder (shapes
    n_u × n_v, indices inside the grid, files inside the folder and present, every position
    covered once, no file named twice). Any problem is a one-line :class:`FormatError`."""
    path = Path(path)
    manifest = path if path.suffix == ".json" else path / MANIFEST
    root = manifest.parent
    doc = io.read_json(manifest)
    validate(doc, DATASET_SCHEMA, manifest)
    geo = geometry_block(doc["geometry"], str(manifest))
    g = geo.grid
    f = doc["filter"]
    filt = {"basis": f["basis"], "dual_kind": f["dual_kind"], "tolerance": float(f["tolerance"]),
            "split": f["split"],
            "scales": shaped_array(f["scales"], (g.n_u, g.n_v, 2), manifest, "filter.scales", "n_u × n_v × 2"),
            "kind": f.get("kind", "dual")}
    if filt["kind"] == "pinhole":
        if "aperture" not in f:
            raise FormatError(f"{manifest}: filter.aperture: missing (a pinhole filter needs its hole's side)")
        if filt["split"]:
            raise FormatError(f"{manifest}: filter.split: a pinhole filter is not split (one signed image per position)")
        filt["aperture"] = float(f["aperture"])
    elif "aperture" in f:
        raise FormatError(f"{manifest}: filter.aperture: only a pinhole filter (filter.kind = \"pinhole\") has one")
    images = tuple(_image_entry(e, n, root, g, manifest) for n, e in enumerate(doc["images"]))
    extra = {key: doc[key] for key in OPTIONAL_BLOCKS if key in doc}
    _check_coverage(images, geo, filt["split"], manifest)
    _check_distinct_files(images, extra.get("calibration", {}), root, manifest)
    return Dataset(root, doc["setup"], tuple(doc["channels"]), geo, filt, images, extra)


def _check_coverage(images, geo, split: bool, manifest) -> None:
    seen = {}
    for e in images:
        key = (e.index, e.sign)
        if key in seen:
            raise FormatError(f"{manifest}: images: duplicate {e.sign} image for position {list(e.index)}")
        seen[key] = e
    need = ("positive", "negative") if split else ("signed",)
    for i in range(geo.grid.n_u):
        for j in range(geo.grid.n_v):
            have = [s for s in need if ((i, j), s) in seen]
            if split and len(have) == 1:
                raise FormatError(f"{manifest}: images: position [{i}, {j}] has a {have[0]} image "
                                  f"but no {'negative' if have[0] == 'positive' else 'positive'} one")
            if not have:
                raise FormatError(f"{manifest}: images: no image for position [{i}, {j}]")


def _calibration_files(obj, where: str):
    """(entry label, file name) for every ``file`` / ``files`` value in the calibration block."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            if k == "file" and isinstance(v, str):
                yield f"{where}.file", v
            elif k == "files" and isinstance(v, list):
                yield from ((f"{where}.files[{n}]", f) for n, f in enumerate(v) if isinstance(f, str))
            else:
                yield from _calibration_files(v, f"{where}.{k}")
    elif isinstance(obj, list):
        for n, v in enumerate(obj):
            yield from _calibration_files(v, f"{where}[{n}]")


def _check_distinct_files(images, calibration, root: Path, manifest) -> None:
    """No file named by two entries (after resolving ``.``, ``..``, symlinks)."""
    named = [(f"images[{n}]" + (f".brackets[{b}]" if e.bracketed else ""), f)
             for n, e in enumerate(images) for b, f in enumerate(e.files)]
    named += list(_calibration_files(calibration, "calibration"))
    seen = {}
    for label, name in named:
        key = (root / name).resolve()
        if key in seen:
            first, first_name = seen[key]
            raise FormatError(f"{manifest}: {first} ({first_name!r}) and {label} ({name!r}) name the same "
                              f"file {key.relative_to(root.resolve()) if root.resolve() in key.parents else key}")
        seen[key] = (label, name)


def write_manifest(folder, manifest: dict) -> Path:
    """Write ``dataset.json`` atomically (validated by :func:`load_dataset` on read)."""
    path = Path(folder) / MANIFEST
    io.write_json(path, {"format": DATASET_FORMAT, "version": DATASET_VERSION, **manifest})
    return path
