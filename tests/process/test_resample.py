"""Area-correct resampling of the screen into M cells (process/resample.py), against camera
images rendered from known screen textures (acquire/camera.py): cell means of a smooth texture
to O(pixel²), exactness for linear images, the point-sampling error it avoids on a
sharp texture, coverage at the image border, the lens model's fold, row order."""
from __future__ import annotations

import math

import numpy as np
import pytest

from nearfield.acquire.camera import render_plane_texture
from nearfield.camera import CameraModel
from nearfield.errors import ConfigError, FormatError, NumericalError
from nearfield.geometry import Grid, PixelMapping
from nearfield.process.resample import cells_of, resample_to_cells, screen_to_pixels

Z_M = 0.9
DIST = (-0.12, 0.03, 0.0005, -0.0003, 0.0)
SCREEN = ((-0.36, 0.36), (-0.30, 0.30))
# the smooth screen radiance: 1 + A·cos(ws·s + ps)·cos(wt·t + pt)
A, WS, WT, PS, PT = 0.5, 2 * math.pi / 0.16, 2 * math.pi / 0.13, 0.3, -0.7


def camera(width=240, distortion=DIST):
    """The preset's off-axis camera (fov 56°, looking at the screen centre from the side)."""
    return CameraModel.from_fov(width, width * 3 // 4, 56.0, distortion=distortion,
                                position=(0.32, 0.14, 0.08), look_at=(0.0, 0.0, Z_M))


def smooth(s, t):
    return 1 + A * np.cos(WS * s + PS) * np.cos(WT * t + PT)


def smooth_cell_means(cells):
    """Exact cell means of :func:`smooth` (separable), (n_t, n_s)."""
    (s0, t0), (ps, pt), (ns, nt) = cells
    se = s0 + np.arange(ns + 1) * ps
    te = t0 + np.arange(nt + 1) * pt
    ms = (np.sin(WS * se[1:] + PS) - np.sin(WS * se[:-1] + PS)) / (WS * ps)
    mt = (np.sin(WT * te[1:] + PT) - np.sin(WT * te[:-1] + PT)) / (WT * pt)
    return 1 + A * mt[:, None] * ms[None, :]


def texture_of(f, texels=(1200, 1440)):
    (x0, x1), (y0, y1) = SCREEN
    Ht, Wt = texels
    x = x0 + (np.arange(Wt) + 0.5) * (x1 - x0) / Wt
    y = y0 + (np.arange(Ht) + 0.5) * (y1 - y0) / Ht
    return f(x[None, :], y[:, None])


def texture_lookup(tex, s, t):
    """The renderer's texture: bilinear between texel centres, clamped at the edge texels."""
    (x0, x1), (y0, y1) = SCREEN
    Ht, Wt = tex.shape
    fx = np.clip((s - x0) / (x1 - x0) * Wt - 0.5, 0, Wt - 1)
    fy = np.clip((t - y0) / (y1 - y0) * Ht - 0.5, 0, Ht - 1)
    j0 = np.minimum(np.floor(fx).astype(int), Wt - 2)
    i0 = np.minimum(np.floor(fy).astype(int), Ht - 2)
    wx, wy = fx - j0, fy - i0
    return ((tex[i0, j0] * (1 - wx) + tex[i0, j0 + 1] * wx) * (1 - wy)
            + (tex[i0 + 1, j0] * (1 - wx) + tex[i0 + 1, j0 + 1] * wx) * wy)


def footprint_size(cam, cells):
    """Longest side of the screen footprint of any pixel that sees the cells [m]."""
    q = cam.footprints_on_plane(Z_M)
    sides = np.linalg.norm(q - np.roll(q, 1, axis=2), axis=-1).max(axis=-1)
    c = q.mean(axis=2)
    (s0, t0), (ps, pt), (ns, nt) = cells
    near = ((c[..., 0] > s0 - ps) & (c[..., 0] < s0 + (ns + 1) * ps)
            & (c[..., 1] > t0 - pt) & (c[..., 1] < t0 + (nt + 1) * pt))
    return float(sides[near].max())


CELLS = ((-0.24, -0.20), (0.02, 0.02), (24, 20))       # inside the camera's view


def resample(img, cam, cells=CELLS, **kw):
    return resample_to_cells(img, cam.homography_plane_to_image(Z_M), cam.K, cam.dist_coeffs, cells, **kw)


def test_cells_of_a_pixel_mapping():
    px = PixelMapping.fixed(Grid.centred(3, 2, 0.01), 24, 20, 0.02, 0.02, centre=(0.0, 0.0))
    assert cells_of(px) == ((-0.24, -0.2), (0.02, 0.02), (24, 20))


def test_screen_to_pixels_is_the_camera_projection():
    cam = camera()
    pts = np.random.default_rng(0).uniform([-0.3, -0.25], [0.3, 0.25], size=(500, 2))
    got = screen_to_pixels(pts, cam.homography_plane_to_image(Z_M), cam.K, cam.dist_coeffs)
    np.testing.assert_allclose(got, cam.project(np.c_[pts, np.full(len(pts), Z_M)]), atol=1e-8)


def test_points_past_the_fold_of_the_lens_model_are_not_trusted():
    # k1 = −0.3: r·(1 + k1 r²) peaks at r = 1/√0.9; beyond, OpenCV's model maps points back
    # into the image (r = 1.5 → 0.49) — they must read as unseen, not as image content
    K = np.array([[100.0, 0, 50], [0, 100, 50], [0, 0, 1]])
    d = np.array([-0.3, 0, 0, 0, 0])
    H = K.copy()                                   # screen (s, t) = normalised coordinates
    uv = screen_to_pixels(np.array([[0.5, 0.0], [1.0, 0.0], [1.5, 0.0]]), H, K, d)
    assert np.all(np.isfinite(uv[:2])) and np.all(np.isnan(uv[2]))
    np.testing.assert_allclose(uv[1], [50 + 100 * 0.7, 50])


def test_linear_images_through_an_affine_map_are_exact():
    # K = None: H maps the screen straight to pixels; an affine H and an image linear in
    # (u, v) make every cell mean the value at the cell centre, which bilinear lookup and
    # the stratified mean reproduce to round-off
    H = np.array([[410.0, 35.0, 60.0], [-20.0, 380.0, 45.0], [0.0, 0.0, 1.0]])
    v, u = np.mgrid[0:200, 0:260].astype(np.float64)
    img = np.stack([0.3 + 0.01 * u - 0.004 * v, 2.0 - 0.002 * u + 0.007 * v], axis=-1)
    cells = ((0.02, 0.03), (0.013, 0.011), (13, 11))
    for S in (1, 3, 4):
        out, cover = resample_to_cells(img, H, None, None, cells, supersample=S, return_coverage=True)
        assert out.shape == (11, 13, 2) and np.all(cover == 1.0)
        (s0, t0), (ps, pt), (ns, nt) = cells
        s = s0 + (np.arange(ns) + 0.5) * ps
        t = t0 + (np.arange(nt) + 0.5) * pt
        S_, T_ = np.meshgrid(s, t)                 # rows ↔ t, columns ↔ s
        uc = H[0, 0] * S_ + H[0, 1] * T_ + H[0, 2]
        vc = H[1, 0] * S_ + H[1, 1] * T_ + H[1, 2]
        want = np.stack([0.3 + 0.01 * uc - 0.004 * vc, 2.0 - 0.002 * uc + 0.007 * vc], axis=-1)
        np.testing.assert_allclose(out, want, rtol=0, atol=1e-12)
    # a 2D image gives (n_t, n_s)
    assert resample_to_cells(img[..., 0], H, None, None, cells).shape == (11, 13)


def test_rows_follow_t_and_columns_follow_s():
    cam = camera()
    tex = texture_of(lambda s, t: np.stack(np.broadcast_arrays(1 + s, 1 + t), axis=-1), (300, 360))
    img = render_plane_texture(cam, Z_M, tex, SCREEN, supersample=2)
    out = resample(img, cam)
    assert np.all(np.diff(out[..., 0], axis=1) > 0) and np.all(np.diff(out[..., 1], axis=0) > 0)
    (s0, t0), (ps, pt), (ns, nt) = CELLS
    np.testing.assert_allclose(out[0, :, 0], 1 + s0 + (np.arange(ns) + 0.5) * ps, atol=2e-4)
    np.testing.assert_allclose(out[:, 0, 1], 1 + t0 + (np.arange(nt) + 0.5) * pt, atol=2e-4)


def test_smooth_texture_gives_its_cell_means_to_second_order_in_the_pixel_size():
    want = smooth_cell_means(CELLS)
    hess = A * (WS ** 2 + WT ** 2)              # ≥ the spectral norm of ∇²L anywhere
    tex = texture_of(smooth)
    errs = []
    for width in (240, 480):
        cam = camera(width)
        img = render_plane_texture(cam, Z_M, tex, SCREEN, supersample=4)
        S = 4
        out, cover = resample(img, cam, supersample=S, return_coverage=True)
        assert np.all(cover == 1.0)
        err = np.abs(out - want).max()
        # the image is a pixel-box-filtered view (≤ p²/24 per footprint axis), looked up
        # bilinearly (≤ p²/8 per axis), averaged by the S×S midpoint rule (≤ h²/24 per axis)
        p = footprint_size(cam, CELLS)
        h = max(CELLS[1]) / S
        bound = hess * (2 * (1 / 24 + 1 / 8) * p ** 2 + 2 * h ** 2 / 24)
        assert err <= bound, (width, err, bound)
        errs.append(err)
    # and the error is second order: halving the pixel footprint quarters it
    assert 2.5 < errs[0] / errs[1] < 6.0, errs


def test_area_sampling_beats_point_sampling_on_a_sharp_texture():
    cam = camera(480)
    # a checkerboard of 27 mm squares (cells are 20 mm): most cells are cut by an edge
    checker = lambda s, t: ((np.floor((s + 0.5) / 0.027) + np.floor((t + 0.5) / 0.027)) % 2).astype(np.float64)
    tex = texture_of(checker, (1200, 1440))
    img = render_plane_texture(cam, Z_M, tex, SCREEN, supersample=4)
    # true cell means of the texture as rendered (bilinear between texel centres): 64² points
    (s0, t0), (ps, pt), (ns, nt) = CELLS
    n = 64
    off = (np.arange(n) + 0.5) / n
    s = s0 + (np.arange(ns)[:, None] + off[None, :]).ravel() * ps
    t = t0 + (np.arange(nt)[:, None] + off[None, :]).ravel() * pt
    Sg, Tg = np.meshgrid(s, t)
    want = texture_lookup(tex, Sg, Tg).reshape(nt, n, ns, n).mean(axis=(1, 3))
    area = resample(img, cam, supersample=6)
    point = resample(img, cam, supersample=1)
    e_area = np.sqrt(np.mean((area - want) ** 2))
    e_point = np.sqrt(np.mean((point - want) ** 2))
    assert e_area < 0.05            # what the camera's own pixel blur leaves at the edges
    assert e_point > 4 * e_area, (e_area, e_point)


def test_coverage_of_cells_beyond_the_image():
    cam = camera(160)
    cells = ((-0.7, -0.6), (0.05, 0.05), (28, 24))   # 1.4 × 1.2 m: well past the frame
    img = np.ones(cam.shape + (3,))
    S = 4
    out, cover = resample_to_cells(img, cam.homography_plane_to_image(Z_M), cam.K, cam.dist_coeffs,
                                   cells, supersample=S, return_coverage=True, fill=-1.0)
    assert cover.shape == (24, 28)
    assert (cover == 0).any() and (cover == 1).any() and ((cover > 0) & (cover < 1)).any()
    # coverage counts the samples that the camera itself projects inside the frame
    (s0, t0), (ps, pt), (ns, nt) = cells
    off = (np.arange(S) + 0.5) / S
    s = s0 + (np.arange(ns)[:, None] + off[None, :]).ravel() * ps
    t = t0 + (np.arange(nt)[:, None] + off[None, :]).ravel() * pt
    Sg, Tg = np.meshgrid(s, t)
    uv = cam.project(np.c_[Sg.ravel(), Tg.ravel(), np.full(Sg.size, Z_M)])
    inside = ((uv[:, 0] >= -0.5) & (uv[:, 0] <= cam.width - 0.5) & (uv[:, 1] >= -0.5)
              & (uv[:, 1] <= cam.height - 0.5)).reshape(nt, S, ns, S)
    np.testing.assert_allclose(cover, inside.mean(axis=(1, 3)), atol=1e-12)
    np.testing.assert_allclose(out[cover > 0], 1.0, rtol=1e-14)
    np.testing.assert_array_equal(out[cover == 0], -1.0)


def test_bad_input_names_the_source():
    cam = camera(80)
    H = cam.homography_plane_to_image(Z_M)
    img = np.ones(cam.shape + (3,))
    with pytest.raises(NumericalError, match=r"^images/pos_00_00_positive: image holds non-finite values$"):
        bad = img.copy()
        bad[3, 4, 1] = np.nan
        resample_to_cells(bad, H, cam.K, cam.dist_coeffs, CELLS, source="images/pos_00_00_positive")
    with pytest.raises(FormatError, match=r"^im: the screen → pixel homography must be a finite"):
        resample_to_cells(img, np.zeros((3, 3)), cam.K, cam.dist_coeffs, CELLS, source="im")
    with pytest.raises(FormatError, match=r"^im: cells need a finite origin and pitches > 0"):
        resample_to_cells(img, H, cam.K, cam.dist_coeffs, ((0, 0), (0.0, 0.01), (3, 3)), source="im")
    with pytest.raises(FormatError, match=r"^im: cell counts must be positive integers"):
        resample_to_cells(img, H, cam.K, cam.dist_coeffs, ((0, 0), (0.01, 0.01), (3, 0)), source="im")
    with pytest.raises(FormatError, match=r"^im: distortion given without K"):
        resample_to_cells(img, H, None, cam.dist_coeffs, CELLS, source="im")
    with pytest.raises(FormatError, match=r"^im: image must have shape"):
        resample_to_cells(np.ones(5), H, cam.K, cam.dist_coeffs, CELLS, source="im")
    with pytest.raises(ConfigError, match=r"supersample must be an integer ≥ 1"):
        resample_to_cells(img, H, cam.K, cam.dist_coeffs, CELLS, supersample=0)
