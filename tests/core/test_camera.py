"""The camera of setup B (nearfield/camera.py; rendering: acquire/camera.py; detection:
process/targets.py): projection and its exact inverse, pixel footprints on the screen plane,
homography, area-filtered rendering, vignetting, sensor response and noise, ChArUco
intrinsics and screen registration markers."""
from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from nearfield.acquire.camera import charuco_views, render_plane_texture
from nearfield.camera import (CURVES, CameraModel, SensorResponse, charuco_board, charuco_corners_local,
                              registration_markers)
from nearfield.errors import ConfigError, NumericalError
from nearfield.process.targets import calibrate_intrinsics, detect_charuco, detect_markers
from nearfield.schema import config_reader

Z_M = 0.9                                        # screen plane [m]
DIST = (-0.18, 0.04, 0.0012, -0.0008, 0.006)     # modest barrel distortion with tangential terms


def off_axis(width=64, height=48, distortion=(0.0,) * 5, **kw) -> CameraModel:
    """A small camera beside the source looking obliquely at the screen (non-square pixels,
    off-centre principal point, a tilted `up`)."""
    s = width / 64
    return CameraModel(width, height, 70.0 * s, 72.5 * s, 31.7 * s, 23.2 * s, distortion=distortion,
                       position=(0.25, -0.12, 0.05), look_at=(0.02, 0.03, Z_M), up=(0.1, 1.0, 0.0), **kw)


def plane_hits(cam: CameraModel, pixels, z):
    o, d = cam.pixel_rays(pixels)
    t = (z - o[:, 2]) / d[:, 2]
    return o + t[:, None] * d


def shoelace(q):
    """Signed area of polygons (..., n, 2)."""
    x, y = q[..., 0], q[..., 1]
    return 0.5 * np.sum(x * np.roll(y, -1, axis=-1) - np.roll(x, -1, axis=-1) * y, axis=-1)


# ------------------------------------------------------------------------------------
# camera geometry
# ------------------------------------------------------------------------------------

def test_axes_follow_opencv_conventions():
    cam = CameraModel.from_fov(64, 48, 60.0)
    R = cam.rotation
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-15)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(cv2.Rodrigues(cam.rvec)[0], R, atol=1e-14)
    uv = cam.project(np.array([[0.0, 0.0, 2.0], [0.0, 0.1, 1.0], [0.1, 0.0, 1.0], [0.0, 0.0, -1.0]]))
    np.testing.assert_allclose(uv[0], [cam.cx, cam.cy], atol=1e-12)
    assert uv[1, 1] < cam.cy                       # world up (+y) appears up in the image (row ↓)
    assert uv[2, 0] < cam.cx                       # looking along +z with +y up, +x is on the left
    assert np.all(np.isnan(uv[3]))                 # behind the camera
    assert cam.fx == pytest.approx(32 / math.tan(math.radians(30)))
    assert (cam.cx, cam.cy) == (31.5, 23.5)
    # tvec and the pose agree: X_cam = R X + t puts the camera centre at 0
    cam = off_axis()
    np.testing.assert_allclose(cam.rotation @ np.asarray(cam.position) + cam.tvec, 0, atol=1e-15)
    x = np.array([[0.1, 0.2, Z_M]])
    xc = cam.rotation @ x[0] + cam.tvec
    np.testing.assert_allclose(cam.project(x)[0], cam.K[:2, :2] @ (xc[:2] / xc[2]) + cam.K[:2, 2], atol=1e-10)


def test_projection_and_back_projection_round_trip_with_distortion():
    cam = off_axis(640, 480, DIST)
    rng = np.random.default_rng(0)
    px = rng.uniform([-0.5, -0.5], [639.5, 479.5], size=(4000, 2))
    px = np.vstack([px, [[-0.5, -0.5], [639.5, -0.5], [639.5, 479.5], [-0.5, 479.5]]])   # frame corners
    o, d = cam.pixel_rays(px)
    np.testing.assert_array_equal(o, np.broadcast_to(cam.position, o.shape))
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-15)
    pts = o + d * rng.uniform(0.05, 5.0, size=(len(px), 1))
    back = cam.project(pts)                                   # cv2.projectPoints, independent code
    assert np.abs(back - px).max() < 1e-6
    # and the other way round: rays of projected points point at those points
    X = pts + rng.normal(scale=0.01, size=pts.shape)
    _, d2 = cam.pixel_rays(cam.project(X))
    v = X - np.asarray(cam.position)
    np.testing.assert_allclose(d2, v / np.linalg.norm(v, axis=1, keepdims=True), atol=1e-9)
    # the distortion is really there (else the test above proves little)
    ideal = cam.undistort_pixels(px)
    assert np.abs(ideal - px).max() > 20


def test_non_invertible_distortion_is_an_error_naming_the_pixel():
    cam = CameraModel(200, 200, 100.0, 100.0, 99.5, 99.5, distortion=(-1.0, 0, 0, 0, 0))
    cam.pixel_rays(np.array([[99.5, 99.5], [120.0, 110.0]]))          # fine near the centre
    with pytest.raises(NumericalError, match=r"camera\.distortion.*pixel \(u, v\) = \(199\.5, 199\.5\)"):
        cam.pixel_rays(np.array([[100.0, 100.0], [199.5, 199.5]]))


def test_footprints_tile_the_plane_and_match_the_pinhole_area():
    cam = off_axis()
    fp = cam.footprints_on_plane(Z_M)
    assert fp.shape == (48, 64, 4, 2) and fp.dtype == np.float64
    # neighbours share corners exactly: no gaps, no overlaps
    np.testing.assert_array_equal(fp[:, :-1, 1], fp[:, 1:, 0])
    np.testing.assert_array_equal(fp[:, :-1, 2], fp[:, 1:, 3])
    np.testing.assert_array_equal(fp[:-1, :, 3], fp[1:, :, 0])
    np.testing.assert_array_equal(fp[:-1, :, 2], fp[1:, :, 1])
    # corner order is (c−½, r−½), (c+½, r−½), (c+½, r+½), (c−½, r+½) in pixel coordinates
    r, c = 17, 40
    want = plane_hits(cam, np.array([[c - 0.5, r - 0.5], [c + 0.5, r - 0.5], [c + 0.5, r + 0.5],
                                     [c - 0.5, r + 0.5]]), Z_M)[:, :2]
    np.testing.assert_allclose(fp[r, c], want, atol=1e-15)
    area = shoelace(fp)
    assert np.all(area > 0) or np.all(area < 0)               # one orientation: no fold-over
    area = np.abs(area)
    # analytic pinhole area: dA = t² dΩ / |cos θ_M|, dΩ = cos³α du dv / (fx fy), 6×6 Gauss per pixel
    g, w = np.polynomial.legendre.leggauss(6)
    du, dv = np.meshgrid(0.5 * g, 0.5 * g)
    ww = np.outer(0.25 * w, w).ravel()
    v, u = np.mgrid[0:48, 0:64].astype(float)
    U = (u[..., None] + du.ravel()).ravel()
    V = (v[..., None] + dv.ravel()).ravel()
    xn, yn = (U - cam.cx) / cam.fx, (V - cam.cy) / cam.fy
    cos_a = 1 / np.sqrt(1 + xn ** 2 + yn ** 2)
    _, d = cam.pixel_rays(np.stack([U, V], -1))
    t = (Z_M - cam.position[2]) / d[:, 2]
    dA = t ** 2 * cos_a ** 3 / (cam.fx * cam.fy) / np.abs(d[:, 2])
    analytic = (dA.reshape(48, 64, 36) * ww).sum(-1)
    np.testing.assert_allclose(area, analytic, rtol=1e-10)
    # the pixels' union is the quadrilateral of the frame's footprint
    frame = np.array([fp[0, 0, 0], fp[0, -1, 1], fp[-1, -1, 2], fp[-1, 0, 3]])
    assert area.sum() == pytest.approx(abs(shoelace(frame)), rel=1e-12)
    # facing the plane squarely, every footprint is exactly (Z/fx)·(Z/fy)
    flat = CameraModel(16, 12, 40.0, 50.0, 7.1, 6.3, position=(0.1, 0.2, 0.0), look_at=(0.1, 0.2, 1.0))
    np.testing.assert_allclose(np.abs(shoelace(flat.footprints_on_plane(0.8))), 0.8 ** 2 / 2000, rtol=1e-12)


def test_footprints_with_distortion_still_tile():
    cam = off_axis(distortion=DIST)
    fp = cam.footprints_on_plane(Z_M)
    np.testing.assert_array_equal(fp[:, :-1, 1], fp[:, 1:, 0])
    np.testing.assert_array_equal(fp[:-1, :, 2], fp[1:, :, 1])
    area = np.abs(shoelace(fp))
    loop = np.concatenate([fp[0, :, 0], fp[:, -1, 1], fp[-1, ::-1, 2], fp[::-1, 0, 3]])
    assert area.sum() == pytest.approx(abs(shoelace(loop)), rel=1e-12)
    np.testing.assert_allclose(fp[5, 9], plane_hits(cam, np.array([[8.5, 4.5], [9.5, 4.5], [9.5, 5.5],
                                                                   [8.5, 5.5]]), Z_M)[:, :2], atol=1e-15)


def test_footprints_reject_planes_behind_or_parallel():
    cam = CameraModel.from_fov(64, 48, 60.0)
    with pytest.raises(ConfigError, match=r"behind the camera .*pixel \(row 0, col 0\)"):
        cam.footprints_on_plane(-1.0)
    sideways = CameraModel.from_fov(64, 48, 90.0, look_at=(1.0, 0.0, 0.0), up=(0.0, 0.0, 1.0))
    # the rays through corner row v = 23.5 (between pixel rows 23 and 24) are horizontal
    with pytest.raises(ConfigError,
                       match=r"parallel to the ray .*\(u, v\) = \(-0\.5, 23\.5\).*row 24, col 0\)"):
        sideways.footprints_on_plane(0.5)
    odd = CameraModel.from_fov(64, 47, 90.0, look_at=(1.0, 0.0, 0.0), up=(0.0, 0.0, 1.0))
    with pytest.raises(ConfigError, match=r"behind the camera"):      # no exactly horizontal corner ray
        odd.footprints_on_plane(0.5)


def test_homography_matches_projection():
    cam = off_axis()
    H = cam.homography_plane_to_image(Z_M)
    assert H[2, 2] == pytest.approx(1.0)
    rng = np.random.default_rng(1)
    px = rng.uniform([0, 0], [63, 47], size=(500, 2))
    X = plane_hits(cam, px, Z_M)
    h = np.c_[X[:, :2], np.ones(len(X))] @ H.T
    np.testing.assert_allclose(h[:, :2] / h[:, 2:], cam.project(X), atol=1e-9)
    # with distortion it maps to the undistorted (pinhole) pixel coordinates
    camd = off_axis(distortion=DIST)
    Xd = plane_hits(camd, px, Z_M)
    h = np.c_[Xd[:, :2], np.ones(len(Xd))] @ camd.homography_plane_to_image(Z_M).T
    np.testing.assert_allclose(h[:, :2] / h[:, 2:], camd.undistort_pixels(px), atol=1e-9)
    assert np.abs(camd.undistort_pixels(px) - px).max() > 1


# ------------------------------------------------------------------------------------
# rendering
# ------------------------------------------------------------------------------------

def covering_extent(cam, z, pad=0.05):
    fp = cam.footprints_on_plane(z).reshape(-1, 2)
    lo, hi = fp.min(0) - pad, fp.max(0) + pad
    return (lo[0], hi[0]), (lo[1], hi[1])


def test_render_constant_texture_is_constant():
    cam = off_axis(distortion=DIST)
    ext = covering_extent(cam, Z_M)
    img = render_plane_texture(cam, Z_M, np.full((20, 30), 0.37), ext, supersample=3)
    assert img.shape == (48, 64) and img.dtype == np.float64
    np.testing.assert_allclose(img, 0.37, rtol=1e-14)
    rgb = render_plane_texture(cam, Z_M, np.broadcast_to([0.1, 0.5, 2.0], (7, 9, 3)), ext, supersample=2)
    assert rgb.shape == (48, 64, 3)
    np.testing.assert_allclose(rgb, np.broadcast_to([0.1, 0.5, 2.0], rgb.shape), rtol=1e-14)


def test_render_extent_edges_and_background():
    cam = off_axis()
    fp = cam.footprints_on_plane(Z_M)
    ext = ((-0.2, 0.15), (-0.1, 0.25))
    img = render_plane_texture(cam, Z_M, np.full((12, 15), 1.0), ext, supersample=4, background=-2.0)
    (x0, x1), (y0, y1) = ext
    x, y = fp[..., 0], fp[..., 1]
    inside = ((x > x0) & (x < x1) & (y > y0) & (y < y1)).all(-1)
    outside = (x < x0).all(-1) | (x > x1).all(-1) | (y < y0).all(-1) | (y > y1).all(-1)   # convex quads
    assert inside.sum() > 100 and outside.sum() > 100
    np.testing.assert_array_equal(img[inside], 1.0)
    np.testing.assert_array_equal(img[outside], -2.0)
    # straddling pixels: the fraction k/16 of their sub-samples that land inside the extent
    k = (img[~inside & ~outside] + 2.0) / 3.0 * 16
    np.testing.assert_allclose(k, np.rint(k), atol=1e-12)
    assert k.min() >= 0 and k.max() <= 16 and np.mean((k > 0) & (k < 16)) > 0.5


def test_render_linear_ramp_equals_the_centre_value_to_second_order():
    cam = off_axis(distortion=DIST)
    (x0, x1), (y0, y1) = ext = covering_extent(cam, Z_M)
    Ht, Wt = 150, 210

    def ramp(x, y):
        return 0.3 + 2.0 * x - 1.5 * y

    xc = x0 + (np.arange(Wt) + 0.5) * (x1 - x0) / Wt
    yc = y0 + (np.arange(Ht) + 0.5) * (y1 - y0) / Ht
    tex = ramp(xc[None, :], yc[:, None])           # row 0 at the smallest y
    S = 4
    img = render_plane_texture(cam, Z_M, tex, ext, supersample=S)
    X = plane_hits(cam, cam.pixel_centres().reshape(-1, 2), Z_M)
    centre = ramp(X[:, 0], X[:, 1]).reshape(48, 64)
    # mean of f over an S×S stratified grid − f(centre) = ½(f_uu + f_vv)(1 − 1/S²)/12 + O(h⁴):
    # bound f_uu, f_vv by the second differences of the centre values
    fuu = np.abs(centre[1:-1, 2:] - 2 * centre[1:-1, 1:-1] + centre[1:-1, :-2])
    fvv = np.abs(centre[2:, 1:-1] - 2 * centre[1:-1, 1:-1] + centre[:-2, 1:-1])
    bound = 1.2 * (fuu + fvv) * (1 - 1 / S ** 2) / 24 + 1e-12
    err = np.abs(img - centre)[1:-1, 1:-1]
    assert np.all(err <= bound)
    assert np.ptp(centre) > 0.1 and bound.max() < 1e-4 * np.ptp(centre)   # a sharp test
    # a half-pixel slip of the sample grid would be first-order and fail by far
    assert np.abs(centre[1:-1, 2:] - centre[1:-1, 1:-1]).min() * 0.5 > 10 * bound.max()


# ------------------------------------------------------------------------------------
# vignetting
# ------------------------------------------------------------------------------------

def test_vignetting_is_one_at_the_centre_and_cos4_off_axis():
    cam = CameraModel.from_fov(65, 49, 70.0)
    V = cam.vignetting_map()
    assert V.shape == (49, 65) and V.dtype == np.float64
    assert V[24, 32] == 1.0 and V.max() == 1.0
    cos2 = 1 / (1 + ((0 - 32) / cam.fx) ** 2 + ((0 - 24) / cam.fy) ** 2)
    assert V[0, 0] == pytest.approx(cos2 ** 2, rel=1e-14)
    assert V[0, 0] < 0.6                                          # genuinely off-axis
    a2, a4 = -0.2, 0.05
    extra = CameraModel.from_fov(65, 49, 70.0, vignetting=(a2, a4))
    r2 = (32 ** 2 + 24 ** 2) / (0.25 * (65 ** 2 + 49 ** 2))
    assert extra.vignetting_map()[0, 0] == pytest.approx((1 + a2 * r2 + a4 * r2 ** 2) * cos2 ** 2, rel=1e-14)
    assert extra.vignetting_map()[24, 32] == 1.0
    flat = CameraModel.from_fov(65, 49, 70.0, vignetting=(a2, a4), natural_vignetting=False)
    assert flat.vignetting_map()[0, 0] == pytest.approx(1 + a2 * r2 + a4 * r2 ** 2, rel=1e-14)
    # with distortion the angle is the true ray's angle to the optical axis
    camd = off_axis(distortion=DIST)
    px = np.array([[0.0, 0.0], [50.0, 7.0]])
    _, d = camd.pixel_rays(px)
    np.testing.assert_allclose(camd.vignetting_at(px), (d @ camd.rotation[2]) ** 4, rtol=1e-13)
    with pytest.raises(ConfigError, match=r"camera\.vignetting .*non-positive"):
        CameraModel.from_fov(65, 49, 70.0, vignetting=(-3.0, 0.0)).vignetting_map()


# ------------------------------------------------------------------------------------
# sensor
# ------------------------------------------------------------------------------------

@pytest.mark.parametrize("bits", [8, 16])
@pytest.mark.parametrize("curve", CURVES)
@pytest.mark.parametrize("black", [0.0, 0.04])
def test_encode_inverse_round_trip_within_half_a_code(bits, curve, black):
    s = SensorResponse(bit_depth=bits, curve=curve, gamma=2.4, full_well=3.5, black_level=black)
    codes = np.arange(s.levels)
    np.testing.assert_array_equal(s.encode(s.inverse(codes)), codes)
    table = s.response_table()
    assert table.shape == (s.levels,) and np.all(np.diff(table) > 0)
    np.testing.assert_array_equal(table, s.inverse(codes))
    assert table[-1] == pytest.approx(3.5, rel=1e-14)
    sig = np.random.default_rng(2).uniform(0, 3.5, size=20000)
    c = s.encode(sig)
    assert c.dtype == (np.uint8 if bits == 8 else np.uint16)
    # the code is the nearest one: the signal lies within half a code of it
    tol = 1e-12 * 3.5
    assert np.all(s.inverse(c.astype(float) - 0.5) <= sig + tol)
    assert np.all(sig <= s.inverse(c.astype(float) + 0.5) + tol)
    assert s.encode(0.0) == round(black * s.max_code)


def test_encode_known_values_and_saturation():
    srgb = SensorResponse(bit_depth=8, curve="srgb")
    assert srgb.encode(0.5) == 188                       # 255·(1.055·0.5^(1/2.4) − 0.055) = 187.5…
    assert srgb.encode(0.002) == round(255 * 12.92 * 0.002)
    g = SensorResponse(bit_depth=16, curve="gamma", gamma=2.0, full_well=4.0)
    assert g.encode(1.0) == round(65535 * 0.5)
    assert g.inverse(65535) == 4.0
    lin = SensorResponse(bit_depth=8, full_well=2.0)
    np.testing.assert_array_equal(lin.encode([-1.0, 2.0, 2.5, 1e9]), [0, 255, 255, 255])
    sig = lin.expose(np.array([[0.5, 10.0]]), 1.0, np.random.default_rng(0))
    np.testing.assert_array_equal(sig, [[0.5, 2.0]])               # clipped at the full well
    assert sig.dtype == np.float64


def noisy_sensor(**kw):
    return SensorResponse(full_well=1e6, **kw)


def test_shot_noise_variance_matches_the_gain():
    n, mu, g = 100_000, 2.0, 50.0
    s = noisy_sensor(shot_noise_gain=g)
    x = s.expose(np.full((100, 1000), mu), 1.0, np.random.default_rng(3))
    var = mu / g
    kurt = 1 / (mu * g)                                  # excess kurtosis of Poisson(μg)/g
    assert abs(x.mean() - mu) < 4 * math.sqrt(var / n)
    assert abs(x.var(ddof=1) - var) < 4 * var * math.sqrt(2 / (n - 1) + kurt / n)
    # with read noise and dark current the variances add and the dark signal shifts the mean
    rn, dc, t = 0.1, 0.5, 2.0
    s = noisy_sensor(shot_noise_gain=g, read_noise=rn, dark_current=dc)
    x = s.expose(np.full((n,), mu), t, np.random.default_rng(4))
    m = (mu + dc) * t
    var = m / g + rn ** 2
    kurt = (1 / (m * g)) * ((m / g) / var) ** 2
    assert abs(x.mean() - m) < 4 * math.sqrt(var / n)
    assert abs(x.var(ddof=1) - var) < 4 * var * math.sqrt(2 / (n - 1) + kurt / n)
    # and a wrong gain is caught: half the gain doubles the shot variance
    assert abs(x.var(ddof=1) - (2 * m / g + rn ** 2)) > 4 * var * math.sqrt(2 / (n - 1))


def test_exposure_is_reproducible_from_the_seed():
    s = SensorResponse(read_noise=0.01, shot_noise_gain=1000.0, dark_current=0.02, black_level=0.02)
    E = np.random.default_rng(9).uniform(0, 0.5, size=(8, 9, 3))
    a = s.expose(E, 0.5, np.random.default_rng(42))
    b = s.expose(E, 0.5, np.random.default_rng(42))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(s.encode(a), s.encode(b))
    assert a.shape == (8, 9, 3)
    assert not np.array_equal(a, s.expose(E, 0.5, np.random.default_rng(43)))
    np.testing.assert_array_equal(SensorResponse().expose(E, 0.5, np.random.default_rng(0)), E * 0.5)
    with pytest.raises(ConfigError, match="exposure_s"):
        s.expose(E, 0.0, np.random.default_rng(0))
    with pytest.raises(NumericalError, match="irradiance"):
        s.expose(-E, 1.0, np.random.default_rng(0))


# ------------------------------------------------------------------------------------
# configuration
# ------------------------------------------------------------------------------------

def test_config_round_trip():
    cam = off_axis(640, 480, DIST, vignetting=(-0.1, 0.02), natural_vignetting=False)
    d = json.loads(json.dumps(cam.to_dict()))
    assert CameraModel.from_config(config_reader(d, "setup.toml")) == cam
    sensor = SensorResponse(8, "gamma", 2.4, 3.0, 0.03, read_noise=0.01, shot_noise_gain=100.0, dark_current=0.2)
    d = json.loads(json.dumps(sensor.to_dict()))
    assert SensorResponse.from_config(config_reader(d, "setup.toml")) == sensor
    assert SensorResponse.from_config(config_reader({}, "x")) == SensorResponse()
    fov = CameraModel.from_config(config_reader({"width": 640, "height": 480, "fov": 60}, "x"))
    assert fov == CameraModel.from_fov(640, 480, 60.0)
    short = CameraModel.from_config(config_reader({"width": 8, "height": 6, "fx": 9,
                                                   "distortion": [0.1, 0, 0, 0]}, "x"))
    assert short.fy == 9.0 and short.distortion == (0.1, 0.0, 0.0, 0.0, 0.0) and short.cx == 3.5


CAM = {"width": 640, "height": 480, "fx": 500.0}


@pytest.mark.parametrize("change, key", [
    ({"fx": -1.0}, "fx"), ({"fy": 0}, "fy"), ({"width": 0}, "width"), ({"height": 2.5}, "height"),
    ({"fov": 60}, "fx"), ({"fz": 1.0}, "fz"), ({"distortion": [0.1, 0.2]}, "distortion"),
    ({"position": [0, 0, 1]}, "look_at"), ({"up": [0, 0, 2]}, "up"), ({"cx": float("nan")}, "cx"),
    ({"vignetting": [0.1]}, "vignetting"), ({"natural_vignetting": 1}, "natural_vignetting"),
])
def test_bad_camera_config_names_the_key(change, key):
    with pytest.raises(ConfigError, match=rf"^setup\.toml: camera\.{key}: ") as e:
        CameraModel.from_config(config_reader({"camera": {**CAM, **change}}, "setup.toml").sub("camera"))
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("change, key", [
    ({"bit_depth": 12}, "bit_depth"), ({"curve": "log"}, "curve"), ({"gamma": 0}, "gamma"),
    ({"black_level": 1.0}, "black_level"), ({"read_noise": -1}, "read_noise"),
    ({"full_well": 0}, "full_well"), ({"iso": 100}, "iso"), ({"shot_noise_gain": "x"}, "shot_noise_gain"),
])
def test_bad_sensor_config_names_the_key(change, key):
    with pytest.raises(ConfigError, match=rf"^setup\.toml: sensor\.{key}: ") as e:
        SensorResponse.from_config(config_reader({"sensor": change}, "setup.toml").sub("sensor"))
    assert "\n" not in str(e.value)


def test_dataclasses_validate_their_fields():
    with pytest.raises(ConfigError, match=r"^camera\.fx must be > 0, got -1$"):
        CameraModel(640, 480, -1, 500, 320, 240)
    with pytest.raises(ConfigError, match=r"^camera\.distortion must have 4 or 5 entries"):
        CameraModel(640, 480, 500, 500, 320, 240, distortion=(0.1,))
    with pytest.raises(ConfigError, match=r"^camera\.up must not be parallel"):
        CameraModel(640, 480, 500, 500, 320, 240, up=(0, 0, -1))
    with pytest.raises(ConfigError, match=r"^camera\.fov must be < 180"):
        CameraModel.from_fov(640, 480, 180)
    with pytest.raises(ConfigError, match=r"^sensor\.bit_depth must be 8 or 16, got 12$"):
        SensorResponse(bit_depth=12)
    with pytest.raises(ConfigError, match=r"^sensor\.black_level must be < 1\.0"):
        SensorResponse(black_level=1.0)
    with pytest.raises(ConfigError, match=r"^sensor\.curve must be one of"):
        SensorResponse(curve="log")
    with pytest.raises(ConfigError, match=r"charuco\.marker_length"):
        charuco_board(square_length=0.03, marker_length=0.03)
    with pytest.raises(ConfigError, match=r"charuco\.dictionary"):
        charuco_board(dictionary="DICT_NOPE")


# ------------------------------------------------------------------------------------
# ChArUco intrinsics
# ------------------------------------------------------------------------------------

def test_charuco_board_texture_matches_the_board_frame():
    board, img, ext = charuco_board()
    assert img.shape == (5 * 120 + 120, 7 * 120 + 120) and img.min() == 0.0 and img.max() == 1.0
    assert ext == ((-0.16, 0.16), (-0.12, 0.12))
    obj, pix, ids = detect_charuco(img, board)          # the flat texture, one texel = one pixel
    assert len(ids) == 24
    loc = charuco_corners_local(board)[ids]
    texel = 0.32 / img.shape[1]
    want = np.stack([(loc[:, 0] + 0.16) / texel - 0.5, (loc[:, 1] + 0.12) / texel - 0.5], -1)
    np.testing.assert_allclose(pix, want, atol=0.01)
    np.testing.assert_allclose(obj - [0.14, 0.1, 0.0], loc, atol=1e-7)


def test_charuco_views_are_detected_where_the_pose_says():
    cam = CameraModel(400, 300, 350.0, 346.0, 201.3, 147.9, distortion=(-0.1, 0.02, 0, 0, 0))
    board, tex, ext = charuco_board()
    views = charuco_views(cam, tex, ext, 2, np.random.default_rng(11))
    assert len(views) == 2
    (x0, x1), (y0, y1) = ext
    outline = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]])
    for img, pose in views:
        assert img.shape == (300, 400) and img.dtype == np.float64
        assert 0.0 <= img.min() and img.max() <= 1.0
        P = pose["plane_to_world"]
        # the OpenCV pose and the world pose describe the same placement
        np.testing.assert_allclose(cv2.Rodrigues(pose["rvec"])[0], cam.rotation @ P[:3, :3], atol=1e-12)
        np.testing.assert_allclose(pose["tvec"], cam.rotation @ P[:3, 3] + cam.tvec, atol=1e-12)
        tilt = math.degrees(math.acos(abs(P[:3, 2] @ cam.rotation[2])))
        assert tilt < 45
        uv = cam.project(outline @ P[:3, :3].T + P[:3, 3])
        assert np.all((uv >= 0) & (uv <= [399, 299]))
        span = max(np.ptp(uv[:, 0]) / 400, np.ptp(uv[:, 1]) / 300)
        assert 0.28 <= span <= 0.8
        obj, pix, ids = detect_charuco(img, board)
        assert len(ids) >= 16
        truth = cam.project(charuco_corners_local(board)[ids] @ P[:3, :3].T + P[:3, 3])
        err = np.linalg.norm(pix - truth, axis=1)
        assert err.max() < 1.0 and np.sqrt(np.mean(err ** 2)) < 0.4
    # same seed, same shots
    again = charuco_views(cam, tex, ext, 1, np.random.default_rng(11))
    np.testing.assert_array_equal(again[0][0], views[0][0])


def test_calibration_needs_enough_detections():
    board, _, _ = charuco_board()
    blank = [np.full((120, 160), 0.5) for _ in range(4)]
    with pytest.raises(NumericalError, match=r"found .* in 0 of 4 images"):
        calibrate_intrinsics(blank, board)


@pytest.mark.slow
def test_calibrate_intrinsics_recovers_the_camera():
    cam = CameraModel(640, 480, 560.0, 555.0, 322.3, 236.8, distortion=(-0.12, 0.05, 0.0005, -0.0003, 0.0))
    board, tex, ext = charuco_board()
    views = charuco_views(cam, tex, ext, 10, np.random.default_rng(0))
    K, dist, rms = calibrate_intrinsics([im for im, _ in views], board)
    assert rms < 0.5
    for got, want in [(K[0, 0], cam.fx), (K[1, 1], cam.fy), (K[0, 2], cam.cx), (K[1, 2], cam.cy)]:
        assert abs(got - want) < 0.01 * want
    assert abs(dist[0] - cam.distortion[0]) < 0.05
    # through a sensor too (8-bit sRGB with noise), as a real rig gives
    s = SensorResponse(bit_depth=8, curve="srgb", read_noise=0.004, shot_noise_gain=2000.0)
    rng = np.random.default_rng(1)
    shots = [s.encode(s.expose(im * cam.vignetting_map(), 1.0, rng)) for im, _ in views]
    K2, dist2, _ = calibrate_intrinsics(shots, board)
    np.testing.assert_allclose(np.diag(K2)[:2], [cam.fx, cam.fy], rtol=0.01)
    assert abs(dist2[0] - cam.distortion[0]) < 0.05


# ------------------------------------------------------------------------------------
# registration markers
# ------------------------------------------------------------------------------------

def detected_homography(cam, z, screen, mirrored=False):
    tex, ext, corners = registration_markers(screen, z, mirrored=mirrored)
    img = render_plane_texture(cam, z, tex, ext, supersample=3)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), params)
    found, ids, _ = det.detectMarkers(np.clip(np.rint(img * 255), 0, 255).astype(np.uint8))
    assert ids is not None and sorted(ids.ravel()) == [0, 1, 2, 3]
    src = np.concatenate([corners[int(i)][:, :2] for i in ids.ravel()])
    dst = np.concatenate([c.reshape(4, 2) for c in found])
    H, _ = cv2.findHomography(src, dst)
    return H, corners, img


@pytest.mark.parametrize("behind", [False, True])
def test_registration_markers_give_the_screen_homography(behind):
    screen = ((-0.3, 0.3), (-0.22, 0.22))
    if behind:   # rear-projection: camera beyond the screen, markers printed mirrored
        cam = CameraModel.from_fov(400, 300, 55.0, position=(-0.3, 0.15, 1.8), look_at=(0, 0, Z_M))
    else:
        cam = CameraModel.from_fov(400, 300, 55.0, position=(0.35, 0.2, 0.1), look_at=(0, 0, Z_M))
    H, corners, img = detected_homography(cam, Z_M, screen, mirrored=behind)
    for c in corners.values():
        assert c.shape == (4, 3) and np.all(c[:, 2] == Z_M)
        assert np.all((c[:, 0] > -0.3) & (c[:, 0] < 0.3) & (c[:, 1] > -0.22) & (c[:, 1] < 0.22))
    pts = np.random.default_rng(5).uniform([-0.3, -0.22], [0.3, 0.22], size=(300, 2))
    h = np.c_[pts, np.ones(len(pts))] @ H.T
    want = cam.project(np.c_[pts, np.full(len(pts), Z_M)])
    assert np.abs(h[:, :2] / h[:, 2:] - want).max() < 0.5
    # the library's own detector agrees
    assert sorted(detect_markers(img)) == [0, 1, 2, 3]


def test_unmirrored_markers_are_unreadable_from_behind():
    cam = CameraModel.from_fov(400, 300, 55.0, position=(-0.3, 0.15, 1.8), look_at=(0, 0, Z_M))
    tex, ext, _ = registration_markers(((-0.3, 0.3), (-0.22, 0.22)), Z_M)
    assert detect_markers(render_plane_texture(cam, Z_M, tex, ext, supersample=2)) == {}
