"""Setup B calibration chain: camera photos of the screen → irradiance on the M cells.

Everything comes from what a rig records (DESIGN §6): the manifest's camera block (size,
datasheet response curve, nominal gain), the calibration shots (dark frames per exposure,
a flat field of known radiance, ChArUco views, a registration view of markers on the
screen plane, exposure brackets of a static scene for the response) and the images.

The response (code → linear signal) of integer images comes from ``camera.response`` (the
datasheet curve: bit depth, curve, gamma, full well, black level) or is calibrated from
``calibration.response`` = {"method": "debevec" | "robertson", "brackets": [{"file": …,
"exposure": s}, …]} (:func:`~.calibration.fit_response`). With both, the calibrated curve is
used, scaled onto the datasheet curve (so the datasheet's signal units, and with them the flat
field's and the gain's, still hold), and the report's ``calibration.response`` gives the fit's
residual, the datasheet curve's residual on the same brackets and how far the two curves
differ. With the brackets alone the curve is known only up to one scale (1 at the middle
code), and so are the irradiances (``absolute`` false in the report). Per image:

    rate   = HDR merge of the brackets (dark-subtracted, hat·t² weights, through the response)
    L      = rate / gain          gain from the flat field (vignetting × absolute gain), else
                                  the nominal camera gain
    L_cell = mean of L over each M cell's footprint (undistort with the ChArUco intrinsics,
             registration homography, area-correct resampling: :class:`~.resample.CellResampler`)
    E      = π·L_cell/ρ           (Lambertian screen of albedo ρ)
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from nearfield import io
from nearfield.camera import SensorResponse
from nearfield.dataset import Dataset, ImageEntry
from nearfield.errors import ConfigError, FormatError
from nearfield.modelfile import table
from nearfield.schema import Reader

from .calibration import (RESPONSE_METHODS, MarkersNotFound, exposure_rate, fit_response, flat_field,
                          intrinsics_from_charuco, merge_brackets, response_residual, scale_to,
                          screen_homography)
from .resample import CellResampler, cells_of

__all__ = ["SetupBCalibration", "manifest_block", "optional_number"]


def _read(ds: Dataset, name: str) -> np.ndarray:
    path = ds.root / name
    if ds.root.resolve() not in path.resolve().parents:
        raise FormatError(f"{ds.root / 'dataset.json'}: calibration file {name!r} points outside "
                          "the dataset folder")
    if not path.is_file():
        raise FormatError(f"{path}: calibration shot listed in the manifest is missing")
    img = io.read_image(path)
    if img.dtype.kind == "f":
        io.check_finite(img, str(path))
    return img


def manifest_block(ds: Dataset, key: str):
    """Reader over an optional manifest block (the blocks are written by simulate-acquire or
    a rig's own tool: every value process reads is checked, one-line FormatError)."""
    return Reader(ds.extra.get(key, {}), str(ds.root / "dataset.json"), key)


def optional_number(r, key: str, default: float, **kw) -> float:
    """A number that may be absent or JSON null (meaning: not given)."""
    if not r.has(key) or r.raw(key) is None:
        return default
    return r.number(key, **kw)


def _file(r, key: str = "file") -> str:
    return r.string(key)


def _to_8bit(img: np.ndarray) -> np.ndarray:
    """A grey 8-bit view of a calibration photo for the marker detectors (which expect 8 bits)."""
    a = np.asarray(img)
    if a.ndim == 3:
        a = a.mean(axis=2) if a.shape[2] > 1 else a[..., 0]
    if a.dtype == np.uint8:
        return a
    a = a.astype(np.float64)
    top = 65535.0 if np.asarray(img).dtype == np.uint16 else max(float(a.max()), 1e-300)
    return np.clip(np.rint(a / top * 255.0), 0, 255).astype(np.uint8)


def _homography(img, markers, dictionary, K, dist, source):
    """screen → pixel homography; small markers (a low-resolution camera) are retried on the
    image upsampled ×2 (pixel centres: x_up = 2x + ½), then mapped back."""
    try:
        return screen_homography(img, markers, dictionary, K, dist, source=source)
    except MarkersNotFound:
        import cv2
        up = cv2.resize(img, None, fx=2, fy=2, interpolation=cv2.INTER_CUBIC)
        S = np.array([[2.0, 0.0, 0.5], [0.0, 2.0, 0.5], [0.0, 0.0, 1.0]])
        K_up = S @ K if K is not None else None
        H_up, rms = screen_homography(up, markers, dictionary, K_up, dist, source=source)
        H = np.linalg.inv(S) @ H_up
        return H / H[2, 2], rms / 2.0


def _calibrated_response(ds: Dataset, cal, datasheet: np.ndarray | None) -> tuple[np.ndarray, dict]:
    """The response table from the manifest's ``calibration.response`` brackets, and the block
    the report gets (method, residual, samples, levels; with a datasheet curve the scale onto it
    and the two curves' difference). One-line FormatError naming the key or file."""
    where = ds.root / "dataset.json"
    r = table(cal, "response")
    method = r.string("method", choices=RESPONSE_METHODS)
    items = r.list("brackets")
    if len(items) < 2:
        r.fail("brackets", f"expected ≥ 2 exposure brackets [{{file, exposure}}, …], got {len(items)}")
    files, exposures = [], []
    for n, b in enumerate(items):
        br = Reader(b, str(where), f"calibration.response.brackets[{n}]")
        files.append(_file(br))
        exposures.append(br.number("exposure", positive=True))
        br.done()
    r.done()
    imgs = [_read(ds, f) for f in files]
    src = f"{where}: calibration.response ({files[0]} …)"
    try:
        fit = fit_response(imgs, exposures, method=method, source=src)
    except ConfigError as e:        # e.g. robertson on 16-bit brackets: a manifest value
        raise FormatError(f"{where}: calibration.response: {e}") from None
    block = {"source": "calibrated from exposure brackets", **fit.to_dict(), "brackets": len(files),
             "absolute": datasheet is not None}
    tab = fit.table
    if datasheet is not None:
        tab, diff = scale_to(fit.table, datasheet, imgs, exposures, source=src)
        block["datasheet"] = {"residual_log_rms": response_residual(imgs, exposures, datasheet, source=src),
                              **diff}
    return tab, block


@dataclass
class SetupBCalibration:
    ds: Dataset
    response: np.ndarray | None            # code → linear signal table (None: float images)
    darks: dict                            # exposure → list of frames
    gain: np.ndarray | float               # signal per second per unit radiance
    K: np.ndarray | None
    dist: np.ndarray | None
    H: np.ndarray
    resampler: CellResampler
    albedo: float
    info: dict = field(default_factory=dict)
    _w2: object = field(default=None, repr=False)

    @classmethod
    def from_dataset(cls, ds: Dataset) -> "SetupBCalibration":
        cam, cal, scr = manifest_block(ds, "camera"), manifest_block(ds, "calibration"), manifest_block(ds, "screen")
        where = ds.root / "dataset.json"
        if not cal.has("registration"):
            raise FormatError(f"{where}: calibration.registration: setup B needs a registration view of "
                              "markers on the screen")
        if not scr.has("albedo"):
            raise FormatError(f"{where}: screen.albedo: setup B needs the screen's albedo")
        albedo = scr.number("albedo", positive=True, maximum=1.0)
        info = {}
        response = None
        if cam.has("response") and cam.raw("response") is not None:
            r = table(cam, "response")
            try:
                # integers as the schema validated them: 8 and 8.0 alike (JSON has one number type)
                response = SensorResponse(int(r.number("bit_depth")), r.string("curve"),
                                          optional_number(r, "gamma", 2.2), optional_number(r, "full_well", 1.0),
                                          optional_number(r, "black_level", 0.0)).response_table()
            except ConfigError as e:   # the datasheet's own checks, reported against the manifest
                raise FormatError(f"{where}: camera.response: {e}") from None
        if cal.has("response"):
            response, info["response"] = _calibrated_response(ds, cal, response)
        darks = {}
        for n, d in enumerate(cal.list("dark", [])):
            dr = Reader(d, str(where), f"calibration.dark[{n}]")
            darks.setdefault(dr.number("exposure", positive=True), []).append(_read(ds, _file(dr)))
        K = dist = None
        if cal.has("charuco"):
            ch = table(cal, "charuco")
            files = ch.list("files")
            if not all(isinstance(f, str) for f in files):
                ch.fail("files", "expected a list of file names")
            board = ch.raw("board")
            views = [_to_8bit(_read(ds, f)) for f in files]
            try:
                lens = intrinsics_from_charuco(views, board, source=str(ds.root / "calibration/charuco"))
            except (KeyError, TypeError, ValueError) as e:
                raise FormatError(f"{where}: calibration.charuco.board: unusable board description "
                                  f"({type(e).__name__}: {e})") from None
            K, dist = lens.K, lens.dist
            info.update(lens.report())      # reprojection error, views used, the ChArUco layout found
            info["intrinsics"] = {"K": K.tolist(), "dist": list(map(float, dist))}
        reg = table(cal, "registration")
        reg_file = _file(reg)
        img = _to_8bit(_read(ds, reg_file))
        mk = reg.raw("markers")
        markers = {}
        if not isinstance(mk, dict) or not mk:
            reg.fail("markers", "expected {id: [[x, y] × 4 corners on M]}")
        for k, v in mk.items():
            try:
                corner = np.asarray(v, np.float64)
                ident = int(k)
            except (TypeError, ValueError):
                reg.fail("markers", f"marker {k!r}: expected an integer id and 4 [x, y] corners")
            if corner.shape != (4, 2) or not np.all(np.isfinite(corner)):
                reg.fail("markers", f"marker {k!r}: expected 4 finite [x, y] corners, got shape {corner.shape}")
            markers[ident] = corner
        H, hrms = _homography(img, markers, reg.string("dictionary", "DICT_4X4_50"), K, dist,
                              str(ds.root / reg_file))
        info["homography_rms_px"] = float(hrms)
        gain = optional_number(cam, "radiance_gain", 1.0, positive=True)
        if cal.has("flat"):
            f = table(cal, "flat")
            flat_file = _file(f)
            flat = _read(ds, flat_file).astype(np.float64)
            gain = flat_field(flat, f.number("exposure", positive=True), f.number("radiance", positive=True),
                              smooth_degree=8, source=str(ds.root / flat_file))
            info["flat_field"] = "polynomial degree 8 fit of the flat shot"
        px = ds.geometry.pixels
        shape = (int(cam.number("height", img.shape[0], minimum=1)), int(cam.number("width", img.shape[1], minimum=1)))
        info["_shot_noise_gain"] = optional_number(cam, "shot_noise_gain", 0.0, minimum=0.0)
        rs = CellResampler(H, K if K is not None else np.eye(3), dist if dist is not None else np.zeros(5),
                           cells_of(px), shape, supersample=4, source=str(ds.root))
        cov = rs.coverage
        info["cells_fully_seen"] = float(np.mean(cov >= 1.0))
        return cls(ds, response, darks, gain, K, dist, H, rs, albedo, info)

    def _read_noise(self) -> float:
        """σ of the linear signal from repeated dark frames (0 without two of one exposure)."""
        if "_read_noise" not in self.info:
            sd = 0.0
            for frames in self.darks.values():
                if len(frames) >= 2:
                    st = np.stack([self._linear(f) for f in frames])
                    sd = float(np.sqrt(np.mean(st.var(axis=0, ddof=1))))
                    break
            self.info["_read_noise"] = sd
        return self.info["_read_noise"]

    def _linear(self, frame) -> np.ndarray:
        f = np.asarray(frame)
        if f.dtype.kind in "ui" and self.response is not None:
            return self.response[f.astype(np.int64)]
        return f.astype(np.float64)

    def rate_variance(self, rate: np.ndarray, t_best: np.ndarray) -> np.ndarray:
        """Variance of the measured rate per pixel from a shot + read noise model, using the
        longest well-exposed bracket t* (conservative: the merge averages several):
        var = rate/(g·t*) + σ_read²/t*², g = camera.shot_noise_gain (0: no shot term)."""
        g = float(self.info.get("_shot_noise_gain", 0.0))
        v = self._read_noise() ** 2 / t_best ** 2
        if g > 0:
            v = v + np.maximum(rate, 0.0) / (g * t_best)
        return v

    def rate(self, e: ImageEntry) -> tuple[np.ndarray, dict]:
        """Camera signal rate [signal/s] of one image (merged brackets or one float image),
        with the per-pixel longest well-exposed exposure in stats["t_best"]."""
        src = str(self.ds.root / e.files[0])
        if e.bracketed:
            imgs = [self.ds.read(e, n) for n in range(len(e.files))]
            dark = [self.darks.get(float(t)) for t in e.exposures]
            res = merge_brackets(imgs, list(e.exposures), response=self.response,
                                 dark=dark if any(d is not None for d in dark) else None, source=src)
            rate, w, sat = res
            top = (1 << 8) - 1 if imgs[0].dtype == np.uint8 else (1 << 16) - 1
            t_best = np.full(rate.shape, float(min(e.exposures)))
            for img, t in sorted(zip(imgs, e.exposures), key=lambda p: p[1]):
                ok = np.asarray(img).reshape(rate.shape) < top
                t_best = np.where(ok, float(t), t_best)
            # clipped: no bracket exposed the pixel well (dark in every one, or saturated)
            return rate, {"saturated": int(np.count_nonzero(sat)),
                          "clipped": int(np.count_nonzero((w <= 0) & ~sat)), "t_best": t_best}
        img = self.ds.read(e).astype(np.float64)
        dark = self.darks.get(float(e.exposures[0]))
        if dark is not None and np.asarray(dark[0]).dtype.kind in "ui" and self.response is not None:
            dark = [self.response[np.asarray(d, np.int64)] for d in dark]
        rate = exposure_rate(img, e.exposures[0], dark=[np.asarray(d, np.float64) for d in dark]
                             if dark is not None else None, source=src)
        return rate, {"saturated": 0, "t_best": np.full(rate.shape, float(e.exposures[0]))}

    def _squared_weights(self):
        """The resampling matrix with squared entries (variance propagation), built once."""
        if self._w2 is None:
            self._w2 = self.resampler.matrix.multiply(self.resampler.matrix).tocsr()
        return self._w2

    def irradiance(self, e: ImageEntry) -> tuple[np.ndarray, dict]:
        """E on the M cells (n_t, n_s, C) [W m⁻²] for one image; stats["variance"] is the
        variance of each cell from the noise model, resampled with squared weights
        (independent pixels: var(Σ w_j x_j) = Σ w_j² var_j)."""
        rate, stats = self.rate(e)
        g = self.gain if np.ndim(self.gain) == 0 else np.asarray(self.gain)
        if np.ndim(g) == 2:
            g = g[..., None]
        gg = np.maximum(g, 1e-300)
        L = rate / gg
        cells = self.resampler(L)
        var_L = self.rate_variance(rate, stats.pop("t_best")) / gg ** 2
        W2 = self._squared_weights()
        var_cells = np.stack([W2 @ var_L[..., c].ravel() for c in range(var_L.shape[2])], axis=-1)
        k = math.pi / self.albedo
        stats["variance"] = (k * k) * var_cells.reshape(cells.shape)
        return k * cells, stats

    def summary(self) -> dict:
        return dict(self.info)
