"""Camera calibration for setup B (process/calibration.py): HDR merge of LDR brackets (hat
weights, dark subtraction, saturation), response calibration (Debevec through OpenCV),
intrinsics from ChArUco shots, the screen homography from registration markers, the flat
field — each against a simulated camera whose truth is known (nearfield/camera.py,
acquire/camera.py)."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from nearfield.acquire.camera import charuco_views, render_plane_texture
from nearfield.camera import CameraModel, SensorResponse, charuco_board, registration_markers
from nearfield.errors import FormatError, NumericalError
from nearfield.process.calibration import (MergeResult, calibrate_response, exposure_rate,
                                           flat_field, hat_weights, intrinsics_from_charuco,
                                           merge_brackets, screen_homography, undistort_pixels)
from nearfield.process.resample import screen_to_pixels

EXPOSURES = [0.25, 1.0, 4.0]
SRGB8 = SensorResponse(bit_depth=8, curve="srgb")
BOARD = {"squares_x": 7, "squares_y": 5, "square_length": 0.04, "marker_length": 0.03,
         "dictionary": "DICT_4X4_50"}
Z_M = 0.9
SCREEN = ((-0.36, 0.36), (-0.30, 0.30))


def radiance_map(lo=1e-3, hi=3.0, h=60, w=80, seed=0):
    """(h, w, 3) radiance [signal/s], log-uniform over [lo, hi] across the columns, with a
    random ±30 % modulation and different channel levels."""
    rng = np.random.default_rng(seed)
    x = np.linspace(0, 1, w)
    base = lo * (hi / lo) ** x
    mod = 1 + 0.3 * rng.uniform(-1, 1, size=(h, w, 1))
    return base[None, :, None] * mod * np.array([1.0, 0.8, 0.6])


def half_code_bounds(sensor: SensorResponse) -> np.ndarray:
    """b(z): how far the linear signal of any input that encodes to code z can be from
    response_table()[z] (half a code either way, through the inverse curve)."""
    z = np.arange(sensor.levels, dtype=np.float64)
    tab = sensor.inverse(z)
    return np.maximum(tab - sensor.inverse(np.maximum(z - 0.5, 0)), sensor.inverse(z + 0.5) - tab)


def weights(z, t, weighting="hat_t2"):
    return hat_weights(256)[z] * (t * t if weighting == "hat_t2" else 1.0)


def merge_bound(codes, exposures, b, extra=None, weighting="hat_t2"):
    """Σ w_n·b(z_n)/t_n / Σ w_n: the worst-case error of the weighted merge when each
    bracket is off by at most b(z_n) (+ extra[n]) in the linear domain."""
    num = np.zeros(codes[0].shape)
    den = np.zeros(codes[0].shape)
    for n, (z, t) in enumerate(zip(codes, exposures)):
        e = b[z] + (0 if extra is None else extra[n])
        w = weights(z, t, weighting)
        num += w * e / t
        den += w
    return num / np.where(den > 0, den, 1), den


# ------------------------------------------------------------------------------------
# HDR merge
# ------------------------------------------------------------------------------------

def test_hat_weights_are_zero_at_the_lowest_and_highest_code():
    w = hat_weights(256)
    assert w[0] == 0 and w[255] == 0 and w[1] == 1 and w[254] == 1 and w.max() == 127
    np.testing.assert_array_equal(w, w[::-1])


@pytest.mark.parametrize("weighting", ["hat_t2", "hat"])
def test_merge_recovers_a_known_radiance_within_the_quantisation_bound(weighting):
    L = radiance_map()
    codes = [SRGB8.encode(L * t) for t in EXPOSURES]
    res = merge_brackets(codes, EXPOSURES, response=SRGB8.response_table(), weighting=weighting,
                         source="pos_00")
    assert isinstance(res, MergeResult) and res.absolute
    rate, wsum, sat = res
    assert rate.shape == L.shape and rate.dtype == np.float64 and sat.dtype == bool
    bound, den = merge_bound(codes, EXPOSURES, half_code_bounds(SRGB8), weighting=weighting)
    np.testing.assert_array_equal(wsum, den)
    ok = den > 0
    assert ok.mean() > 0.99
    err = np.abs(rate - L)
    assert np.all(err[ok] <= bound[ok] * (1 + 1e-9) + 1e-15)
    # the bound is tight enough to mean something: ≲ 1.5 % of the radiance where exposed
    assert np.median(bound[ok] / L[ok]) < 0.015
    # nothing is saturated in the 0.25 s bracket (L·t ≤ 0.75 < full well)
    assert not sat.any()


def test_merge_with_noise_matches_the_predicted_noise_and_is_unbiased():
    sensor = SensorResponse(bit_depth=8, curve="srgb", read_noise=0.002, shot_noise_gain=20000.0)
    L = radiance_map(lo=4e-3, hi=0.9, h=100, w=120, seed=1)
    rng = np.random.default_rng(2)
    codes = [sensor.encode(sensor.expose(L, t, rng)) for t in EXPOSURES]
    rate, wsum, _ = merge_brackets(codes, EXPOSURES, response=sensor.response_table())
    # predicted variance: shot + read + quantisation (one code step through the local slope)
    z = np.arange(256.0)
    step = sensor.inverse(z + 0.5) - sensor.inverse(z - 0.5)
    num, den = np.zeros(L.shape), np.zeros(L.shape)
    for c, t in zip(codes, EXPOSURES):
        sig = L * t
        var = sig / sensor.shot_noise_gain + sensor.read_noise ** 2 + step[c] ** 2 / 12
        w = weights(c, t)
        num += w ** 2 * var / t ** 2
        den += w
    sigma = np.sqrt(num) / den
    zres = (rate - L) / sigma
    assert np.all(wsum > 0)
    rms = np.sqrt(np.mean(zres ** 2))
    assert 0.8 < rms < 1.25, rms
    assert abs(zres.mean()) < 0.05, zres.mean()                  # N = 36000: s.e. 0.005
    rel = (rate - L) / L
    assert np.sqrt(np.mean(rel[L > 0.05] ** 2)) < 0.02          # shot noise ≈ 1 %
    # the plain hat (Debevec's) lets the short brackets' amplified noise into dim pixels
    plain, _, _ = merge_brackets(codes, EXPOSURES, response=sensor.response_table(), weighting="hat")
    dim = L < 0.02
    rel_plain = (plain - L) / L
    assert np.sqrt(np.mean(rel_plain[dim] ** 2)) > 1.5 * np.sqrt(np.mean(rel[dim] ** 2))
    assert np.mean(rel_plain[dim]) > 0.01 > abs(np.mean(rel[dim]))


def test_a_bracket_saturated_in_a_region_is_ignored_there():
    L = radiance_map(lo=0.05, hi=0.9, seed=3)
    codes = [SRGB8.encode(L * t) for t in EXPOSURES]
    region = codes[2] == 255                        # the 4 s bracket clips where L > 0.25
    assert 0.3 < region.mean() < 0.9
    rate, wsum, sat = merge_brackets(codes, EXPOSURES, response=SRGB8.response_table())
    two, wsum2, _ = merge_brackets(codes[:2], EXPOSURES[:2], response=SRGB8.response_table())
    # bit for bit what the two unsaturated brackets give: the clipped code has zero weight
    np.testing.assert_array_equal(rate[region], two[region])
    np.testing.assert_array_equal(wsum[region], wsum2[region])
    bound, _ = merge_bound(codes[:2], EXPOSURES[:2], half_code_bounds(SRGB8))
    assert np.all(np.abs(rate - L)[region] <= bound[region] * (1 + 1e-9))
    assert not sat.any()
    # a weight of one code step at 255 (OpenCV's triangle weights) would bias these pixels low
    w = hat_weights(256)
    w[255] = 1.0
    tab = SRGB8.response_table()
    num = sum(w[c] * t * tab[c] for c, t in zip(codes, EXPOSURES))
    naive = num / sum(w[c] * t * t for c, t in zip(codes, EXPOSURES))
    assert np.mean((naive - L)[region] / L[region]) < -0.003


def test_pixels_saturated_in_every_bracket_are_flagged_with_a_lower_bound():
    L = radiance_map(lo=0.05, hi=20.0, seed=4)
    codes = [SRGB8.encode(np.minimum(L * t, SRGB8.full_well)) for t in EXPOSURES]
    rate, wsum, sat = merge_brackets(codes, EXPOSURES, response=SRGB8.response_table())
    want = L * min(EXPOSURES) >= SRGB8.inverse(254.5)
    np.testing.assert_array_equal(sat, want)
    assert np.all(wsum[sat] == 0)
    # the full well over the shortest exposure: within half a code of L or below it
    np.testing.assert_allclose(rate[sat], SRGB8.full_well / min(EXPOSURES))
    assert np.all(rate[sat] <= L[sat] * SRGB8.full_well / SRGB8.inverse(254.5))


def test_dark_frames_are_subtracted_in_the_linear_domain():
    # a black level (so the dark pedestal is not clipped at code 0) and a strong dark current
    sensor = SensorResponse(bit_depth=8, curve="srgb", black_level=0.02, dark_current=0.05)
    L = radiance_map(lo=0.01, hi=0.8, seed=5)
    rng = np.random.default_rng(0)
    codes = [sensor.encode(sensor.expose(L, t, rng)) for t in EXPOSURES]
    darks = [[sensor.encode(sensor.expose(np.zeros_like(L), t, rng))] * 3 for t in EXPOSURES]
    tab = sensor.response_table()
    raw, _, _ = merge_brackets(codes, EXPOSURES, response=tab)
    # without the dark frames the rate carries the dark current (+ black level offsets)
    assert np.mean(raw - L) > 0.8 * sensor.dark_current
    rate, wsum, _ = merge_brackets(codes, EXPOSURES, response=tab, dark=darks)
    b = half_code_bounds(sensor)
    dark_err = [b[d[0]] for d in darks]
    bound, _ = merge_bound(codes, EXPOSURES, b, extra=dark_err)
    ok = wsum > 0
    assert np.all(np.abs(rate - L)[ok] <= bound[ok] * (1 + 1e-9) + 1e-15)
    # the same through a mapping exposure → frames, and through a (K, H, W, C) stack
    by_exposure = {t: np.stack(d) for t, d in zip(EXPOSURES, darks)}
    again, _, _ = merge_brackets(codes, EXPOSURES, response=tab, dark=by_exposure)
    np.testing.assert_array_equal(again, rate)
    with pytest.raises(FormatError, match=r"^pos_07: no dark frames for the exposure of 4 s"):
        merge_brackets(codes, EXPOSURES, response=tab, dark={0.25: darks[0], 1.0: darks[1]},
                       source="pos_07")


def test_merge_without_a_response_calibrates_it_and_is_right_up_to_scale():
    L = radiance_map(lo=2e-3, hi=0.9, h=120, w=160, seed=6)
    codes = [SRGB8.encode(L * t) for t in EXPOSURES]
    res = merge_brackets(codes, EXPOSURES)
    assert not res.absolute and res.response.shape == (256, 1)
    rate, wsum, _ = res
    exact, _, _ = merge_brackets(codes, EXPOSURES, response=SRGB8.response_table())
    ratio = rate / exact                     # the calibration's part of the error only
    scale = np.median(ratio)
    assert np.percentile(np.abs(ratio / scale - 1), 99) < 0.01
    assert np.abs(ratio / scale - 1).max() < 0.03
    # 16-bit brackets have no Debevec calibration: a table is required
    with pytest.raises(FormatError, match=r"^b16: uint16 brackets need a response table"):
        merge_brackets([c.astype(np.uint16) for c in codes], EXPOSURES, source="b16")


def test_exposure_rate_of_float_images():
    rng = np.random.default_rng(0)
    img = rng.uniform(0.1, 1.0, (6, 5, 3))
    dark = [np.full((6, 5, 3), 0.01), np.full((6, 5, 3), 0.03)]
    np.testing.assert_allclose(exposure_rate(img, 2.0, dark=dark), (img - 0.02) / 2.0, rtol=1e-15)
    with pytest.raises(FormatError, match=r"^x.exr: exposures must be finite and > 0"):
        exposure_rate(img, 0.0, source="x.exr")


def test_bad_brackets_raise_one_line_errors_naming_the_source():
    L = radiance_map()
    codes = [SRGB8.encode(L * t) for t in EXPOSURES]
    tab = SRGB8.response_table()
    cases = [
        (dict(images=[codes[0], codes[1][:-1]], exposures=EXPOSURES[:2]), FormatError,
         r"^pos_01: bracket 1 is 80×59×3, bracket 0 is 80×60×3$"),
        (dict(images=codes, exposures=EXPOSURES[:2]), FormatError, r"^pos_01: 3 images but 2 exposures$"),
        (dict(images=[c.astype(np.float32) for c in codes], exposures=EXPOSURES), FormatError,
         r"^pos_01: bracket 0 holds float32 values"),
        (dict(images=codes, exposures=EXPOSURES, response=tab[:200]), FormatError,
         r"^pos_01: images hold code \d+ but the response table has only 200 levels$"),
        (dict(images=codes, exposures=EXPOSURES, response=tab[::-1]), FormatError,
         r"^pos_01: response table must be non-decreasing"),
        (dict(images=[np.full((4, 4, 3), 255, np.uint8)] * 3, exposures=EXPOSURES, response=tab),
         FormatError, r"^pos_01: every pixel is saturated \(code 255\) in every bracket"),
        (dict(images=codes, exposures=EXPOSURES, response=tab, dark=[None, None]), FormatError,
         r"^pos_01: 3 brackets but 2 dark entries$"),
        (dict(images=codes, exposures=EXPOSURES, response=tab, dark=[codes[0][:2], None, None]),
         FormatError, r"^pos_01: dark for bracket 0: frame 0 has shape"),
        (dict(images=[], exposures=[]), FormatError, r"^pos_01: expected a non-empty list"),
    ]
    for kw, exc, msg in cases:
        with pytest.raises(exc, match=msg) as info:
            merge_brackets(**kw, source="pos_01")
        assert "\n" not in str(info.value)


# ------------------------------------------------------------------------------------
# response calibration
# ------------------------------------------------------------------------------------

def calibration_scene(h=120, w=160):
    y, x = np.mgrid[0:h, 0:w]
    L = 10 ** (-3 + 3 * x / (w - 1))[..., None] * np.array([1.0, 0.7, 0.4])
    return L * (1 + 0.3 * np.sin(y / 7))[..., None]


def scaled_error(table, true, lo, hi):
    rel = table[lo:hi] / true[lo:hi]
    scale = np.exp(np.mean(np.log(rel)))
    return np.abs(rel / scale - 1).max()


@pytest.mark.parametrize("noisy", [False, True])
def test_calibrated_response_matches_the_true_curve_up_to_scale(noisy):
    sensor = SensorResponse(bit_depth=8, curve="srgb", read_noise=0.002 if noisy else 0.0,
                            shot_noise_gain=20000.0 if noisy else 0.0)
    rng = np.random.default_rng(7)
    L = calibration_scene()
    codes = [sensor.encode(sensor.expose(L, t, rng)) for t in EXPOSURES]
    table = calibrate_response(codes, EXPOSURES)
    true = sensor.response_table()
    assert table.shape == (256,) and table[128] == 1.0
    assert np.all(np.diff(table) >= 0) and np.all(table > 0)
    if noisy:        # measured over 8 seeds: ≤ 4.6 % and ≤ 2.0 %
        assert scaled_error(table, true, 32, 224) < 0.06
        assert scaled_error(table, true, 64, 224) < 0.03
    else:            # measured over 8 seeds: ≤ 0.5 %
        assert scaled_error(table, true, 16, 240) < 0.01
    per = calibrate_response(codes, EXPOSURES, per_channel=True)
    assert per.shape == (256, 3) and np.all(np.diff(per, axis=0) >= 0)


def test_response_calibration_needs_exposure_spread_and_texture():
    L = calibration_scene(40, 60)
    codes = [SRGB8.encode(L * t) for t in EXPOSURES]
    with pytest.raises(NumericalError, match=r"^br: response calibration needs ≥ 2 distinct exposures"):
        calibrate_response(codes, [1.0, 1.0, 1.0], source="br")
    flat = [SRGB8.encode(np.full((40, 60, 3), 0.2) * t) for t in EXPOSURES]
    with pytest.raises(NumericalError, match=r"^br: .*(well exposed|span only)"):
        calibrate_response(flat, EXPOSURES, source="br")


# ------------------------------------------------------------------------------------
# intrinsics
# ------------------------------------------------------------------------------------

def test_intrinsics_from_eight_charuco_views():
    # the preset's 640×480 camera; 8 shots through an 8-bit sRGB sensor with noise (≈3 s)
    cam = CameraModel(640, 480, 560.0, 555.0, 322.3, 236.8, distortion=(-0.12, 0.03, 0.0005, -0.0003, 0.0))
    _, tex, ext = charuco_board(**BOARD)
    views = charuco_views(cam, tex, ext, 8, np.random.default_rng(0), supersample=2)
    sensor = SensorResponse(bit_depth=8, curve="srgb", read_noise=0.002, shot_noise_gain=20000.0)
    rng = np.random.default_rng(1)
    shots = [sensor.encode(sensor.expose(0.7 * im * cam.vignetting_map(), 1.0, rng))[..., None]
             for im, _ in views]
    lens = intrinsics_from_charuco(shots, BOARD, source="calibration/charuco_*.png")
    K, dist, rms = lens.K, lens.dist, lens.rms
    assert rms < 0.3 and lens.views_used == lens.views and not lens.pattern_switched
    # measured over 6 pose seeds: fx, fy ≤ 0.3 %, principal point ≤ 4 px (0.6 % of the width)
    np.testing.assert_allclose([K[0, 0], K[1, 1]], [cam.fx, cam.fy], rtol=0.01)
    assert np.all(np.abs(K[:2, 2] - [cam.cx, cam.cy]) < 0.01 * cam.width)
    assert abs(dist[0] - cam.distortion[0]) < 0.03 and dist[4] == 0.0       # k3 held at 0
    # what matters downstream (a plane seen through the lens): the undistorted image of any
    # plane is the true one up to a homography, which the screen registration absorbs.
    # Over the central 80 % of the frame (the shots rarely reach the corners) that residual
    # is ≤ 0.9 px over 6 seeds; a free k3 gives up to 5 px.
    uv = np.stack(np.meshgrid(np.linspace(64, 575, 16), np.linspace(48, 431, 12)), -1).reshape(-1, 2)
    ideal = cam.undistort_pixels(uv)
    got = undistort_pixels(uv, K, dist)
    G, _ = cv2.findHomography(got, ideal, 0)
    h = np.c_[got, np.ones(len(got))] @ G.T
    assert np.abs(h[:, :2] / h[:, 2:] - ideal).max() < 1.0


def test_intrinsics_errors_name_the_source():
    with pytest.raises(FormatError, match=r"^dataset.json: calibration.charuco: unknown board key 'size'"):
        intrinsics_from_charuco([], {**BOARD, "size": 3}, source="dataset.json: calibration.charuco")
    with pytest.raises(FormatError, match=r"^cal: charuco.marker_length must be < square_length"):
        intrinsics_from_charuco([], {**BOARD, "marker_length": 0.05}, source="cal")
    blank = [np.full((90, 120, 1), 128, np.uint8)] * 4
    with pytest.raises(NumericalError, match=r"^cal: calibrate_intrinsics: the ChArUco board was found"):
        intrinsics_from_charuco(blank, BOARD, source="cal")


# ------------------------------------------------------------------------------------
# screen homography
# ------------------------------------------------------------------------------------

DIST = (-0.12, 0.03, 0.0005, -0.0003, 0.0)


def registration_shot(cam, n=4, hide=()):
    tex, ext, corners = registration_markers(SCREEN, Z_M, n=n)
    if hide:      # paint over some markers (white screen), e.g. occluded by the source
        tex = tex.copy()
        (x0, x1), (y0, y1) = ext
        Ht, Wt = tex.shape
        for i in hide:
            c = corners[i]
            cols = np.round((np.array([c[:, 0].min(), c[:, 0].max()]) - x0) / (x1 - x0) * Wt).astype(int)
            rows = np.round((np.array([c[:, 1].min(), c[:, 1].max()]) - y0) / (y1 - y0) * Ht).astype(int)
            tex[rows[0]:rows[1], cols[0]:cols[1]] = 1.0
    img = render_plane_texture(cam, Z_M, tex, ext, supersample=3) * cam.vignetting_map()
    codes = SRGB8.encode(0.7 * img)[..., None]
    markers = {str(k): v[:, :2].tolist() for k, v in corners.items()}          # as in the manifest
    return codes, markers


def preset_camera(distortion=DIST):
    return CameraModel.from_fov(480, 360, 56.0, distortion=distortion, position=(0.32, 0.14, 0.08),
                                look_at=(0.0, 0.0, Z_M), vignetting=(-0.15, 0.02))


def test_screen_homography_maps_the_screen_to_the_true_pixels():
    cam = preset_camera()
    img, markers = registration_shot(cam)
    H, rms = screen_homography(img, markers, "DICT_4X4_50", cam.K, cam.dist_coeffs)
    assert H.shape == (3, 3) and abs(H[2, 2]) == 1.0
    assert rms < 0.8          # ArUco's sub-pixel corners of a rendered target (≈0.6 px here)
    pts = np.random.default_rng(0).uniform([-0.33, -0.27], [0.33, 0.27], size=(400, 2))
    h = np.c_[pts, np.ones(len(pts))] @ H.T
    undist = h[:, :2] / h[:, 2:]
    want_undist = np.c_[pts, np.ones(len(pts))] @ cam.homography_plane_to_image(Z_M).T
    want_undist = want_undist[:, :2] / want_undist[:, 2:]
    assert np.abs(undist - want_undist).max() < 0.5
    dist_px = screen_to_pixels(pts, H, cam.K, cam.dist_coeffs)
    want = cam.project(np.c_[pts, np.full(len(pts), Z_M)])
    assert np.abs(dist_px - want).max() < 0.5


def test_screen_homography_without_a_lens_model_on_an_ideal_lens():
    cam = preset_camera(distortion=(0.0,) * 5)
    img, markers = registration_shot(cam, n=6)
    H, rms = screen_homography(img, {int(k): v for k, v in markers.items()})
    pts = np.random.default_rng(1).uniform([-0.33, -0.27], [0.33, 0.27], size=(200, 2))
    got = screen_to_pixels(pts, H)
    assert np.abs(got - cam.project(np.c_[pts, np.full(len(pts), Z_M)])).max() < 0.5


def test_too_few_markers_is_an_error_naming_the_file():
    cam = preset_camera()
    img, markers = registration_shot(cam, hide=(1, 2))
    with pytest.raises(FormatError, match=r"^calibration/registration.png: found 2 of the 4 "
                                             r"registration markers \[0, 1, 2, 3\] \(detected ids \[0, 3\]\); need ≥ 3$"):
        screen_homography(img, markers, K=cam.K, dist=cam.dist_coeffs, source="calibration/registration.png")
    H, _ = screen_homography(img, markers, K=cam.K, dist=cam.dist_coeffs, min_markers=2)
    assert np.all(np.isfinite(H))
    with pytest.raises(FormatError, match=r"^reg: marker 0 must list 4 finite corners"):
        screen_homography(img, {"0": [[0, 0], [1, 0]]}, source="reg")
    with pytest.raises(FormatError, match=r"^reg: dictionary must name an OpenCV ArUco dictionary"):
        screen_homography(img, markers, "DICT_NOPE", source="reg")


def test_undistort_pixels_inverts_the_lens_model():
    cam = preset_camera()
    uv = np.random.default_rng(2).uniform([0, 0], [479, 359], size=(300, 2))
    np.testing.assert_allclose(undistort_pixels(uv, cam.K, cam.dist_coeffs), cam.undistort_pixels(uv), atol=1e-8)
    np.testing.assert_array_equal(undistort_pixels(uv, None, None), uv)


# ------------------------------------------------------------------------------------
# flat field
# ------------------------------------------------------------------------------------

def test_flat_field_is_the_vignetting_map_times_the_gain():
    cam = CameraModel.from_fov(240, 180, 56.0, distortion=DIST, vignetting=(-0.15, 0.02))
    gain0, L = 20000.0, 0.05
    rate = gain0 * cam.vignetting_map()[..., None] * L * np.ones(3)
    exposure = 0.5 / rate.max()
    gain = flat_field(rate * exposure, exposure, L, source="calibration/flat.exr")
    assert gain.shape == (180, 240, 3)
    np.testing.assert_allclose(gain, gain0 * cam.vignetting_map()[..., None] * np.ones(3), rtol=1e-12)
    # per-channel radiance, 2D input
    g2 = flat_field(rate[..., 0] * exposure, exposure, [L])
    assert g2.shape == (180, 240)
    # a noisy flat (1 % shot noise per pixel): a smooth fit (45 terms over 43200 pixels)
    # brings it to ≲ 0.1 % rms, ≲ 1 % at the corners where the fit has the most leverage
    sensor = SensorResponse(bit_depth=16, read_noise=0.002, shot_noise_gain=20000.0)
    noisy = sensor.expose(rate * exposure, 1.0, np.random.default_rng(3))
    raw = flat_field(noisy, exposure, L)
    smooth = flat_field(noisy, exposure, L, smooth_degree=8)
    truth = gain0 * cam.vignetting_map()[..., None]
    assert 0.005 < np.std(raw / truth - 1) < 0.02
    assert np.sqrt(np.mean((smooth / truth - 1) ** 2)) < 0.001
    assert np.abs(smooth / truth - 1).max() < 0.01
    # noise-free, degree 8 represents this vignetting to < 0.1 %
    assert np.abs(flat_field(rate * exposure, exposure, L, smooth_degree=8) / truth - 1).max() < 0.001


def test_flat_field_bad_input():
    with pytest.raises(NumericalError, match=r"^calibration/flat.exr: flat-field gain is not positive at "
                                             r"pixel \(row 0, col 1, channel 0\)"):
        flat_field(np.array([[[1.0, 1, 1], [0, 1, 1]]]), 1.0, 1.0, source="calibration/flat.exr")
    with pytest.raises(FormatError, match=r"^f: radiance must be > 0"):
        flat_field(np.ones((2, 2, 3)), 1.0, [1.0, 2.0], source="f")
    with pytest.raises(FormatError, match=r"^f: integer flat-field codes need a response table"):
        flat_field(np.ones((2, 2, 3), np.uint8), 1.0, 1.0, source="f")
    with pytest.raises(NumericalError, match=r"^f: flat 0 holds non-finite values"):
        flat_field(np.full((2, 2, 3), np.nan), 1.0, 1.0, source="f")
