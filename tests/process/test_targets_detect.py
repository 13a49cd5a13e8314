"""The printed targets found where their JSON files say (process/targets.py on rasters of
nearfield/targets.py's sheets): the sheet is rendered by the same drawing code as the PDF
(matplotlib Agg at a known dpi), photographed through a known homography, detected, and the
detections compared with the JSON's metres mapped through the same homography. Also: boards
of either ChArUco chessboard layout are found whichever one is declared, and say which.

Synthetic photograph: the page raster (Agg, exact area coverage) is warped with bilinear
interpolation onto a grid s× finer than the camera's (s = 4 where accuracy is measured, 2–3
elsewhere) and box-averaged down (cv2.INTER_AREA): each camera pixel is the mean of the page
over its footprint, to the interpolation error of a raster pixel.
"""
from __future__ import annotations

import re

import cv2
import numpy as np
import pytest

from nearfield.camera import CameraModel
from nearfield.process.calibration import screen_homography
from nearfield.process.targets import (board_from_description, calibrate_charuco, calibrate_intrinsics,
                                       detect_charuco, detect_markers, find_charuco)
from nearfield.targets import plan_targets, render_sheet

CAMERA = (1280, 960)


def photograph(raster: np.ndarray, to_camera: np.ndarray, size=CAMERA, s: int = 4) -> np.ndarray:
    """uint8 camera image of a page raster; ``to_camera`` maps raster pixels to camera pixels
    (both OpenCV pixel-centre coordinates); paper outside the raster is white."""
    S = np.array([[s, 0.0, (s - 1) / 2], [0.0, s, (s - 1) / 2], [0.0, 0.0, 1.0]])   # camera → s× grid
    big = cv2.warpPerspective(raster.astype(np.float32), S @ to_camera, (size[0] * s, size[1] * s),
                              flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=255.0)
    return np.clip(np.rint(cv2.resize(big, size, interpolation=cv2.INTER_AREA)), 0, 255).astype(np.uint8)


def _apply(H, pts) -> np.ndarray:
    return cv2.perspectiveTransform(np.asarray(pts, np.float64).reshape(-1, 1, 2), H).reshape(-1, 2)


def _board_shot(desc, dpi, quad, s: int = 4):
    """(plan, camera image, page mm → camera px homography, camera px per render pixel) of a
    ChArUco sheet whose board's outer corners land on ``quad`` (4 camera points)."""
    plan = plan_targets(desc, paper="A4")
    sheet, board = plan.charuco, plan.charuco_doc["board"]
    bx, by = sheet.board_origin_mm
    bw, bh = (board[k] * board["square_length"] * 1e3 for k in ("squares_x", "squares_y"))
    page = np.float32([[bx, by], [bx + bw, by], [bx + bw, by + bh], [bx, by + bh]])
    H = cv2.getPerspectiveTransform(page, np.float32(quad)).astype(np.float64)
    A = sheet.raster_transform(dpi)
    img = photograph(render_sheet(sheet, dpi), H @ np.linalg.inv(A), s=s)
    # camera pixels per render pixel, at the board's centre (mean of the two axes)
    c = np.array([bx + bw / 2, by + bh / 2])
    d = _apply(H, [c, c + [25.4 / dpi, 0], c + [0, 25.4 / dpi]])
    return plan, img, H, 0.5 * (np.linalg.norm(d[1] - d[0]) + np.linalg.norm(d[2] - d[0]))


QUAD = [[180, 140], [1100, 210], [1040, 820], [230, 760]]      # an oblique view


def test_charuco_sheet_corners_are_detected_where_charuco_json_says():
    """All 24 corners of a 7 × 5 board of 30 mm squares, 300 dpi render. Bound: half a render
    pixel for the maximum and a quarter for the mean, in camera pixels: a drawing misplaced
    by half a render pixel (pixel snapping, a row offset in the raster transform) fails; the
    saddle-point refinement of CharucoDetector on an area-sampled edge is far more precise
    than that (measured 0.05 px mean, 0.08 px max ≈ 0.13 / 0.22 render pixel)."""
    plan, img, H, px_per_render = _board_shot({"square_length": 0.03, "marker_length": 0.022}, 300.0, QUAD)
    doc = plan.charuco_doc
    bx, by = plan.charuco.board_origin_mm
    board = board_from_description(doc["board"], "charuco.json")
    found = find_charuco(img, board)
    assert found.count == found.possible == len(doc["corners"]) == 24 and not found.switched
    predicted = _apply(H, np.asarray(doc["corners"])[found.ids] * 1e3 + [bx, by])
    err = np.linalg.norm(found.image_points - predicted, axis=1)
    print(f"ChArUco corners: mean {err.mean():.4f} px, max {err.max():.4f} px "
          f"(render pixel = {px_per_render:.3f} camera px)")
    assert err.max() < 0.5 * px_per_render and err.mean() < 0.25 * px_per_render
    # the board's ArUco markers: their own corners (convex corners, ArUco's sub-pixel refinement
    # is biased by the blur across them) within half a camera pixel, their centres (the bias is
    # a symmetric enlargement) within half a render pixel
    markers = detect_markers(img, doc["board"]["dictionary"])
    obj = np.asarray(board.getObjPoints(), np.float64)
    ids = np.asarray(board.getIds()).ravel()
    assert set(markers) == set(ids.tolist())
    errs, centre = [], []
    for mid, o in zip(ids, obj):
        want = _apply(H, o[:, :2] * 1e3 + [bx, by])
        errs.append(np.linalg.norm(markers[int(mid)] - want, axis=1))
        centre.append(np.linalg.norm(markers[int(mid)].mean(0) - want.mean(0)))
    errs = np.concatenate(errs)
    print(f"board marker corners: mean {errs.mean():.4f} px, max {errs.max():.4f} px; "
          f"centres max {max(centre):.4f} px")
    assert errs.max() < 0.5 and max(centre) < 0.5 * px_per_render


def test_even_row_board_of_either_layout_is_found_whichever_is_declared():
    """A 7 × 6 board printed with the legacy layout (and one with the ≥ 4.6 layout), declared
    either way: the declared layout alone finds nothing when wrong; find_charuco finds every
    corner, at the same places, and reports the layout it used."""
    dpi = 150.0
    for legacy in (True, False):
        desc = {"squares_y": 6, "square_length": 0.025, "marker_length": 0.018, "legacy_pattern": legacy}
        plan, img, H, px_per_render = _board_shot(desc, dpi, QUAD, s=2)
        doc = plan.charuco_doc
        right = board_from_description(doc["board"], "right")
        wrong = board_from_description({**doc["board"], "legacy_pattern": not legacy}, "wrong")
        assert len(detect_charuco(img, right)[2]) == 30 and len(detect_charuco(img, wrong)[2]) == 0
        a, b = find_charuco(img, right), find_charuco(img, wrong)
        assert (a.legacy_pattern, a.switched) == (legacy, False)
        assert (b.legacy_pattern, b.switched, b.declared_legacy_pattern) == (legacy, True, not legacy)
        assert a.count == b.count == 30 and np.array_equal(a.ids, b.ids)
        assert np.allclose(a.image_points, b.image_points, atol=1e-9)
        assert np.allclose(a.object_points, b.object_points, atol=1e-7)   # float32 board points
        bx, by = plan.charuco.board_origin_mm
        err = np.linalg.norm(b.image_points - _apply(H, np.asarray(doc["corners"])[b.ids] * 1e3 + [bx, by]), axis=1)
        assert err.max() < 0.5 * px_per_render


def test_calibration_reports_a_switched_layout_and_keeps_its_return_value():
    """Intrinsics from three views of a legacy board declared as ≥ 4.6: every view is found
    with the legacy layout, calibrate_charuco says so, calibrate_intrinsics still returns
    (K, dist, rms) and warns. The views are pure homographies of a plane (a pinhole camera
    without distortion), so the rms is the corner noise (< 0.1 px)."""
    desc = {"squares_y": 6, "square_length": 0.025, "marker_length": 0.018, "legacy_pattern": True}
    plan = plan_targets(desc, paper="A4")
    sheet = plan.charuco
    dpi = 150.0
    raster = render_sheet(sheet, dpi)
    A = sheet.raster_transform(dpi)
    bx, by = sheet.board_origin_mm
    cam = CameraModel.from_fov(*CAMERA, 60.0)
    views = []
    for k, (tilt, yaw, dist) in enumerate(((0.35, 0.0, 0.45), (0.0, 0.4, 0.5), (-0.3, -0.3, 0.42))):
        # the board plane (board frame in m, centred) rotated and placed `dist` metres ahead
        R = cv2.Rodrigues(np.array([tilt, yaw, 0.05 * k]))[0]
        t = np.array([0.0, 0.0, dist])
        centre = np.array([bx + 87.5, by + 75.0])                     # the 175 × 150 mm board's centre [mm]
        to_plane = np.array([[1e-3, 0, -centre[0] * 1e-3], [0, 1e-3, -centre[1] * 1e-3], [0, 0, 1]])
        H = cam.K @ np.column_stack([R[:, 0], R[:, 1], t]) @ to_plane
        views.append(photograph(raster, H @ np.linalg.inv(A), s=2))
    declared = board_from_description({**plan.charuco_doc["board"], "legacy_pattern": False}, "declared")
    c = calibrate_charuco(views, declared, fix_k3=True)
    assert (c.views_used, c.switched_views, c.legacy_pattern, c.declared_legacy_pattern) == (3, 3, True, False)
    assert c.pattern_switched and c.report()["legacy_pattern"] is True
    assert c.rms < 0.1
    assert np.allclose(c.K[[0, 1], [0, 1]], cam.K[[0, 1], [0, 1]], rtol=0.02)
    with pytest.warns(UserWarning, match=r"found with the legacy \(OpenCV < 4\.6\) one in 3 of 3 views"):
        K, dist, rms = calibrate_intrinsics(views, declared, fix_k3=True)
    assert np.array_equal(K, c.K) and rms == c.rms and dist.shape == (5,)


def _printed_mounting(sheet, mid):
    """page mm → screen m of marker ``mid`` as a user mounts it from what the sheet prints:
    the page's arrow directions become the screen's +x and +y, the marker's page centre goes
    to the printed centre."""
    fig = sheet.figure
    by_gid = {a.get_gid(): a for a in fig.findobj(lambda a: a.get_gid() is not None)}
    axes = []
    for axis in ("x", "y"):
        arrow = by_gid[f"axis-{axis}-{mid}"]
        d = np.subtract(arrow.xy, arrow.xyann)
        axes.append(d / np.linalg.norm(d))
    xc, yc = (float(v) for v in re.findall(r"[-+][0-9.]+", by_gid[f"centre-{mid}"].get_text().replace("−", "-")))
    R = np.array(axes) * 1e-3                    # rows: page → screen x, y [m per mm]
    pc = np.asarray(sheet.marker_centres_mm[mid])
    return np.vstack([np.column_stack([R, np.array([xc, yc]) * 1e-3 - R @ pc]), [0, 0, 1]])


def test_mounted_registration_sheets_give_the_screen_homography():
    """Registration sheets cut apart and mounted as printed (arrows, centres), photographed by
    an off-axis camera on the source side: the markers are found at the corners
    registration.json lists, and the homography process/setup_b.py fits from that file
    (screen_homography) maps the screen to the camera as the true one does. Bounds: corners
    within half a camera pixel (ArUco's convex-corner bias); the fitted homography averages
    16 corners, within 0.2 px over the screen (the centres are printed to 0.01 mm ≈ 0.02 px)."""
    screen = ((-0.3, 0.3), (-0.25, 0.25))
    z = 0.9
    plan = plan_targets({"square_length": 0.03, "marker_length": 0.022}, screen=screen, plane_z=z, paper="A4")
    doc = plan.registration_doc
    cam = CameraModel.from_fov(*CAMERA, 56.0, position=(0.32, 0.14, 0.08), look_at=(0.0, 0.0, z))
    Hs = cam.homography_plane_to_image(z)                  # screen (x, y) [m] → camera px
    dpi, s = 150.0, 3
    ink = np.zeros((CAMERA[1] * s, CAMERA[0] * s), np.float32)
    S = np.array([[s, 0.0, (s - 1) / 2], [0.0, s, (s - 1) / 2], [0.0, 0.0, 1.0]])
    for sheet in plan.registration:
        raster = 255.0 - render_sheet(sheet, dpi).astype(np.float32)
        A = sheet.raster_transform(dpi)
        for mid, (x0, y0, x1, y1) in sheet.marker_cells_mm.items():
            (c0, r0), (c1, r1) = np.rint(_apply(A, [[x0, y0], [x1, y1]])).astype(int)
            crop = np.ascontiguousarray(raster[r0:r1, c0:c1])       # the cut-out cell
            shift = np.array([[1.0, 0, c0], [0, 1.0, r0], [0, 0, 1.0]])
            M = S @ Hs @ _printed_mounting(sheet, mid) @ np.linalg.inv(A) @ shift
            # warp into the cell's bounding box on the fine camera grid only
            box = _apply(M, [[0, 0], [crop.shape[1], 0], [crop.shape[1], crop.shape[0]], [0, crop.shape[0]]])
            (u0, v0), (u1, v1) = np.floor(box.min(0)).astype(int) - 1, np.ceil(box.max(0)).astype(int) + 1
            u0, v0 = max(u0, 0), max(v0, 0)
            u1, v1 = min(u1, ink.shape[1]), min(v1, ink.shape[0])
            to_box = np.array([[1.0, 0, -u0], [0, 1.0, -v0], [0, 0, 1.0]])
            ink[v0:v1, u0:u1] += cv2.warpPerspective(crop, to_box @ M, (u1 - u0, v1 - v0), flags=cv2.INTER_LINEAR,
                                                     borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    photo = np.clip(np.rint(255.0 - cv2.resize(ink, CAMERA, interpolation=cv2.INTER_AREA)), 0, 255).astype(np.uint8)
    found = detect_markers(photo, doc["dictionary"])
    assert set(found) == {int(k) for k in doc["markers"]}
    err = np.concatenate([np.linalg.norm(found[int(k)] - _apply(Hs, v), axis=1) for k, v in doc["markers"].items()])
    H, rms = screen_homography(photo, doc["markers"], doc["dictionary"])
    (sx0, sx1), (sy0, sy1) = screen
    g = np.stack(np.meshgrid(np.linspace(sx0, sx1, 9), np.linspace(sy0, sy1, 9)), -1).reshape(-1, 2)
    herr = np.linalg.norm(_apply(H, g) - _apply(Hs, g), axis=1)
    print(f"registration marker corners: mean {err.mean():.4f} px, max {err.max():.4f} px; "
          f"fitted homography over the screen: mean {herr.mean():.4f} px, max {herr.max():.4f} px")
    assert err.max() < 0.5 and herr.max() < 0.2
