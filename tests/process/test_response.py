"""Response calibration from exposure brackets (process/calibration.py: fit_response,
calibrate_response's methods, 16-bit codes, response_residual, scale_to) and its use by a
setup-B dataset (process/setup_b.py: the manifest's calibration.response block)."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from nearfield import io
from nearfield.camera import SensorResponse
from nearfield.dataset import load_dataset
from nearfield.errors import ConfigError, FormatError, NumericalError
from nearfield.process.calibration import (ResponseFit, calibrate_response, fit_response,
                                           merge_brackets, response_residual, scale_to)
from nearfield.process.pipeline import process_dataset
from nearfield.process.setup_b import SetupBCalibration

COMMITTED = Path(__file__).resolve().parents[2] / "datasets_synthetic"
ONE_STOP = np.array([1 / 8, 1 / 4, 1 / 2, 1, 2])
# a camera's nominal shutter speeds one stop apart: the ratios 2.08/2/2/1.875 are not all equal
NOMINAL = np.array([1 / 125, 1 / 60, 1 / 30, 1 / 15, 1 / 8])
UNEQUAL = np.array([0.25, 0.6, 1.5, 4.0])


def scene(peak, h=120, w=160):
    """(h, w, 3) radiance, log-uniform over 3 decades across the columns, peak ``peak``
    (signal/s at the longest bracket's saturation), a ±30 % row modulation and three channel
    levels, so that every code is hit in some bracket."""
    y, x = np.mgrid[0:h, 0:w]
    L = 10 ** (-3 + 3 * x / (w - 1))[..., None] * np.array([1.0, 0.7, 0.4])
    return peak * L * (1 + 0.3 * np.sin(y / 7))[..., None]


def scaled_error(table, true, lo, hi):
    """max |table/true − 1| over codes lo…hi−1 after the best common scale (geometric mean)."""
    rel = table[lo:hi] / true[lo:hi]
    return float(np.abs(rel / np.exp(np.mean(np.log(rel))) - 1).max())


def half_code_bound(sensor: SensorResponse, z: int) -> float:
    """Relative error of one code's linear value when the signal may lie anywhere within half a
    code of it: |f⁻¹(z ± ½)/f⁻¹(z) − 1|, the quantisation floor of any estimate at code z."""
    f = sensor.inverse
    return float(max(f(z + 0.5) / f(z) - 1, 1 - f(z - 0.5) / f(z)))


KNEE, SLOPE = 0.6, 0.25     # linear up to 60 % of full scale, then a quarter of the slope


def knee_encode(v):
    """16-bit linear-with-knee camera: code/65535 = v up to the knee, KNEE + SLOPE·(v − KNEE)
    above it, clipped at full scale."""
    y = np.where(v <= KNEE, v, KNEE + (v - KNEE) * SLOPE)
    return np.rint(np.clip(y, 0, 1) * 65535).astype(np.uint16)


def knee_table():
    y = np.arange(65536.0) / 65535
    return np.where(y <= KNEE, y, KNEE + (y - KNEE) / SLOPE)


# ------------------------------------------------------------------------------------------
# methods and bit depths
# ------------------------------------------------------------------------------------------

def test_robertson_recovers_an_8_bit_srgb_curve():
    srgb = SensorResponse(bit_depth=8, curve="srgb")
    true = srgb.response_table()
    codes = [srgb.encode(scene(4 / UNEQUAL.max()) * t) for t in UNEQUAL]
    fit = fit_response(codes, UNEQUAL, method="robertson")
    assert isinstance(fit, ResponseFit) and fit.method == "robertson" and fit.solver == "opencv"
    assert fit.table.shape == (256,) and fit.table[128] == 1.0 and np.all(np.diff(fit.table) >= 0)
    # unequal ratios fix the curve; what is left is quantisation: each code's estimate is a
    # mean of samples within half a code, so it is within the half-code bound at the lowest
    # code compared (3.4 % at code 32 of sRGB; measured 0.9 %)
    assert scaled_error(fit.table, true, 32, 224) < half_code_bound(srgb, 32)
    # brackets one stop apart: every ratio 2, so the data fix the curve only up to a factor
    # periodic in ln E (period ln 2) and Robertson keeps what its linear start puts there —
    # measured 1.9 %, bounded by the sRGB curve's departure from linear within one octave
    one = fit_response([srgb.encode(scene(4 / ONE_STOP.max()) * t) for t in ONE_STOP], ONE_STOP,
                       method="robertson")
    assert scaled_error(one.table, true, 32, 224) < 0.03
    # the table is what calibrate_response returns and what merge_brackets can use
    tab = calibrate_response(codes, UNEQUAL, method="robertson")
    np.testing.assert_array_equal(tab, fit.table)
    rate = merge_brackets(codes, UNEQUAL, response=tab).rate
    assert np.all(np.isfinite(rate))


def test_16_bit_srgb_like_gamma_through_the_knot_fit():
    srgb = SensorResponse(bit_depth=16, curve="srgb")
    true = srgb.response_table()
    codes = [srgb.encode(scene(4 / ONE_STOP.max()) * t) for t in ONE_STOP]
    fit = fit_response(codes, ONE_STOP)
    assert fit.solver == "knots" and fit.table.shape == (65536,) and fit.table[32768] == 1.0
    assert fit.table[0] == 0.0 and np.all(np.diff(fit.table) >= 0)
    # the quantisation floor at the lowest code compared (half a code of 300: 0.17 %), and as
    # much again for the smoothness prior: a power law costs it nothing, but just above sRGB's
    # linear toe (code 2651) the log-log slope turns from 1 towards 2.4 and the prior pulls
    # there (measured 0.20 % at code 3315, ≤ 0.05 % elsewhere)
    assert scaled_error(fit.table, true, 300, 60000) < 2 * half_code_bound(srgb, 300)
    # the residual of the fitted curve is at the quantisation level (the true curve: 6e-5)
    assert fit.residual < 1e-3
    # the table merges the brackets (merge_brackets calibrates by itself only 8-bit ones)
    res = merge_brackets(codes, ONE_STOP, response=fit.table)
    assert np.all(np.isfinite(res.rate))


def test_16_bit_linear_with_knee():
    true = knee_table()
    codes = [knee_encode(scene(1.4 / NOMINAL.max()) * t) for t in NOMINAL]
    assert max(int(c.max()) for c in codes) > 55000          # the knee (code 39321) is crossed
    fit = fit_response(codes, NOMINAL)
    # the kink lies inside one knot interval: uniform knots every 1/47 of the code range put
    # Δln z ≈ 0.031 at the knee, where the log-log slope jumps from 1 to 4, so the linear
    # interpolation can be off by up to 3·0.031/4 ≈ 2.3 % there (measured 0.8 % overall)
    assert scaled_error(fit.table, true, 300, 58000) < 0.023
    # away from the knee: at the quantisation floor of code 300 (0.17 %) plus the knee's
    # share of the common scale
    assert scaled_error(fit.table, true, 300, 36000) < 0.01


def test_method_names_and_options_are_checked_in_one_line():
    srgb = SensorResponse(bit_depth=8, curve="srgb")
    codes = [srgb.encode(scene(2.0) * t) for t in UNEQUAL]
    cases = [(dict(method="mitchell"), r"^calibrate_response: method must be one of debevec, robertson; got 'mitchell'$"),
             (dict(method=None), r"^calibrate_response: method must be one of"),
             (dict(samples=10), r"^calibrate_response: samples must be an integer ≥ 64, got 10$"),
             (dict(levels=1024), r"^calibrate_response: 8-bit brackets have 256 levels")]
    for kw, msg in cases:
        with pytest.raises(ConfigError, match=msg) as e:
            calibrate_response(codes, UNEQUAL, **kw)
        assert "\n" not in str(e.value)
    c16 = [c.astype(np.uint16) * 257 for c in codes]
    with pytest.raises(ConfigError, match=r"^calibrate_response: method 'robertson' takes 8-bit brackets only"):
        calibrate_response(c16, UNEQUAL, method="robertson")
    with pytest.raises(FormatError, match=r"^b: brackets hold code 65535, above the 4096 levels given$"):
        calibrate_response(c16, UNEQUAL, levels=4096, source="b")


def test_residual_tells_a_right_curve_from_a_wrong_one_and_scale_to_the_datasheet():
    srgb = SensorResponse(bit_depth=8, curve="srgb")
    codes = [srgb.encode(scene(4 / UNEQUAL.max()) * t) for t in UNEQUAL]
    right = response_residual(codes, UNEQUAL, srgb.response_table())
    wrong = response_residual(codes, UNEQUAL, SensorResponse(bit_depth=8, curve="gamma", gamma=1.8).response_table())
    linear = response_residual(codes, UNEQUAL, np.arange(256.0))
    # sRGB codes through their own curve: quantisation only (≈1.5 %, mostly the low codes);
    # a 1.8 gamma or a linear table make the brackets disagree several times more
    assert right < 0.02 and wrong > 3 * right and linear > 10 * right
    # the residual does not depend on the table's scale
    assert response_residual(codes, UNEQUAL, 7.0 * srgb.response_table()) == pytest.approx(right, rel=1e-12)
    # a calibrated table scaled onto the datasheet's: the scale is recovered and the curves
    # agree over the codes that carry the merge's weight (13…242) to the Robertson accuracy above
    fit = fit_response(codes, UNEQUAL, method="robertson")
    tab, diff = scale_to(fit.table, 3.0 * srgb.response_table(), codes, UNEQUAL)
    assert diff["codes"] == [13, 242] and tab.shape == fit.table.shape
    assert diff["max_relative_difference"] < half_code_bound(srgb, 32)
    assert diff["rms_relative_difference"] <= diff["max_relative_difference"]
    np.testing.assert_allclose(tab[128], 3.0 * srgb.response_table()[128], rtol=0.01)


# ------------------------------------------------------------------------------------------
# the dataset's calibration.response block
# ------------------------------------------------------------------------------------------

def _with_brackets(tmp_path, block_extra=None, exposures=UNEQUAL, camera=True):
    """slide_projector_B (8-bit sRGB PNG brackets) with brackets of a static scene shot through
    the same camera curve and a calibration.response block naming them."""
    ds = tmp_path / "ds"
    shutil.copytree(COMMITTED / "slide_projector_B", ds)
    manifest = json.loads((ds / "dataset.json").read_text())
    cam = SensorResponse(**{k: v for k, v in manifest["camera"]["response"].items()})
    brackets = []
    for n, t in enumerate(exposures):
        name = f"calibration/response_{n}.png"
        io.write_image(ds / name, cam.encode(scene(4 / max(exposures)) * t))
        brackets.append({"file": name, "exposure": float(t)})
    manifest["calibration"]["response"] = {"method": "robertson", "brackets": brackets, **(block_extra or {})}
    if not camera:
        del manifest["camera"]["response"]
    (ds / "dataset.json").write_text(json.dumps(manifest))
    return ds, cam


@pytest.fixture(scope="module")
def bracketed(tmp_path_factory):
    """One bracketed copy of slide_projector_B for the refusal cases (each edits only its
    manifest and puts it back)."""
    return _with_brackets(tmp_path_factory.mktemp("bracketed"))[0]


def test_dataset_response_block_calibrates_and_compares_with_the_datasheet(tmp_path):
    ds, cam = _with_brackets(tmp_path)
    cal = SetupBCalibration.from_dataset(load_dataset(ds))
    info = cal.info["response"]
    assert info["method"] == "robertson" and info["brackets"] == 4 and info["absolute"] is True
    assert info["levels"] == 256 and info["residual_log_rms"] < 0.02
    # scaled onto the datasheet curve (its units carry the flat field and the gain), and as
    # close to it as Robertson's accuracy on these brackets (see the first test)
    d = info["datasheet"]
    assert d["max_relative_difference"] < half_code_bound(cam, 32)
    assert d["residual_log_rms"] < 0.02
    true = cam.response_table()
    assert cal.response.shape == true.shape
    np.testing.assert_allclose(cal.response[32:224] / true[32:224], 1.0, atol=half_code_bound(cam, 32))


def test_dataset_response_block_without_a_datasheet_reaches_the_report(tmp_path):
    ds, _ = _with_brackets(tmp_path, camera=False)
    rep = process_dataset(ds).report
    block = rep["calibration"]["response"]
    assert block["method"] == "robertson" and block["residual_log_rms"] < 0.02
    assert block["absolute"] is False and "datasheet" not in block      # known up to one scale
    on_disk = json.loads((ds / "model.report.json").read_text())
    assert on_disk["calibration"]["response"] == block


@pytest.mark.parametrize("edit, exc, msg", [
    # the manifest's own checks (schema and reader) name the key
    (lambda b: b.update(method="spline"), FormatError, r"calibration\.response\.method: .*spline"),
    (lambda b: b.update(brackets=b["brackets"][:1]), FormatError, r"calibration\.response\.brackets: .*2"),
    (lambda b: b["brackets"][1].update(exposure=-1), FormatError,
     r"calibration\.response\.brackets\[1\]\.exposure: .*-1"),
    (lambda b: b.update(smooth=3), FormatError, r"calibration\.response.*smooth"),
    (lambda b: b["brackets"][0].update(file="calibration/none.png"), FormatError,
     r"none\.png: calibration shot listed in the manifest is missing$"),
    # the calibration's: brackets that are all one exposure cannot determine a curve
    (lambda b: [x.update(exposure=1.0) for x in b["brackets"]], NumericalError,
     r"calibration\.response \(calibration/response_0\.png …\): response calibration needs ≥ 2 distinct exposures"),
])
def test_bad_response_blocks_are_one_line_errors(bracketed, edit, exc, msg):
    manifest_path = bracketed / "dataset.json"
    good = manifest_path.read_text()
    manifest = json.loads(good)
    edit(manifest["calibration"]["response"])
    manifest_path.write_text(json.dumps(manifest))
    try:
        with pytest.raises(exc, match=msg) as e:
            SetupBCalibration.from_dataset(load_dataset(bracketed))
        assert "\n" not in str(e.value)
    finally:
        manifest_path.write_text(good)          # the next case edits the good manifest
