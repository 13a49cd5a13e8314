"""A ChArUco sheet that ``nearfield targets`` prints, hung in the simulator's scene and
photographed by its camera model (acquire.camera.render_plane_texture: the renderer of the
simulated calibration shots), is found by process.targets where charuco.json says, to a
fraction of a camera pixel. The page raster is the PDF's own drawing (matplotlib Agg at a
known dpi), placed on the plane at true size."""
from __future__ import annotations

import numpy as np

from nearfield.acquire.camera import render_plane_texture
from nearfield.camera import CameraModel
from nearfield.process.targets import board_from_description, find_charuco
from nearfield.targets import plan_targets, render_sheet

DPI = 300.0
Z = 0.45            # the sheet's plane [m]


def test_printed_board_photographed_in_the_simulator_is_found_where_its_json_says():
    plan = plan_targets({"square_length": 0.03, "marker_length": 0.022}, paper="A4")
    sheet, doc = plan.charuco, plan.charuco_doc
    raster = render_sheet(sheet, DPI).astype(np.float64) / 255.0
    rows, cols = raster.shape
    s = DPI / 25.4                                   # raster pixels per mm
    w_mm, h_mm = sheet.size_mm
    # plane (x, y) = page millimetres / 1000 (page y runs down the sheet, texture row 0 is the
    # smallest y); the raster's edges in page mm follow Sheet.raster_transform (Agg truncates
    # the canvas at the top)
    extent = ((0.0, cols / s * 1e-3), ((h_mm * s - rows) / s * 1e-3, h_mm * 1e-3))
    middle = np.array([0.5 * w_mm, 0.5 * h_mm]) * 1e-3
    cam = CameraModel.from_fov(960, 720, 45.0, position=(middle[0] + 0.06, middle[1] - 0.04, 0.0),
                               look_at=(middle[0], middle[1], Z), up=(0.0, -1.0, 0.0))
    img = render_plane_texture(cam, Z, raster, extent, supersample=4, background=1.0)
    photo = np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)
    board = board_from_description(doc["board"], "charuco.json")
    found = find_charuco(photo, board)
    assert found.count == found.possible == len(doc["corners"]) and not found.switched
    bx, by = sheet.board_origin_mm
    page_m = (np.asarray(doc["corners"])[found.ids] * 1e3 + [bx, by]) * 1e-3
    want = cam.project(np.column_stack([page_m, np.full(len(page_m), Z)]))
    err = np.linalg.norm(found.image_points - want, axis=1)
    print(f"printed board in the simulator: mean {err.mean():.3f} px, max {err.max():.3f} px")
    # sub-pixel: one raster pixel (0.085 mm) is ~0.2 camera pixels here; the renderer's 4×4
    # box-filtered bilinear samples and the detector's saddle refinement stay well inside half
    # a camera pixel, while a misplaced drawing (a raster row offset, a mirrored page, a wrong
    # square length in the JSON) moves corners by one or more pixels
    assert err.max() < 0.5 and err.mean() < 0.2
