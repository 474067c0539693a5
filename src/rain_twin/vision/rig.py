"""The calibration rig's geometry: the checkerboard, where it is shown, and which cameras can see it so.

engine/calib_scene.py renders the board where this module says (held at many poses under the
camera, then laid flat at three places on the floor) and vision/calibration.py finds it in the
images. The placement is written here, without OpenCV or MuJoCo, so that a scenario's
``[[cameras]]`` can be checked against it when the file is read (:func:`calibration_problem`): a
camera the rig cannot calibrate is refused in one line before anything is built, instead of
failing after the run's folder was made.

What a camera needs (each figure measured on the rig's renders, docs/design/vision.md):

* the board lying flat at the three floor places inside its image, the checker and half its
  white border (:data:`FLOOR_BORDER_SEEN`): a low or narrow camera sees too little floor;
* the board's squares on the floor at least :data:`MIN_FLOOR_SQUARE_PX` pixels wide, or
  cv2.findChessboardCorners misses one of the three floor boards: a high, wide or coarse camera
  sees them too small;
* room to hold the board at its lowest held height, :data:`HELD_LOWEST_M`: the camera's view
  there at least :data:`HELD_MIN_VIEW_M` across half its height.
"""

from __future__ import annotations

import math

from rain_twin.core import geometry, units

# 9 x 7 inner corners (10 x 8 squares of 4 cm = 40 x 32 cm, 48 x 40 cm with the white border): at
# 2 m a square spans ~13 px, enough for cornerSubPix, and the board still fits the frame when
# raised to ~1 m below the camera for the tilted views.
BOARD_INNER_CORNERS = (9, 7)       # (columns, rows), as cv2.findChessboardCorners wants them
BOARD_SQUARE_M = 0.04
BOARD_BORDER_SQUARES = 1          # white margin around the checker, as findChessboardCorners needs
BOARD_THICKNESS_M = 0.004

# Where the board lies flat on the floor for the extrinsics: three known places (x, y, yaw) laid
# out for the 2 m overhead camera, spread over the frame so that solvePnP sees a wide,
# non-degenerate set of floor points; another camera gets the same places in its image.
FLOOR_PLACES: tuple[tuple[float, float, float], ...] = ((0.0, 0.0, 0.0), (-0.55, 0.32, 0.25), (0.55, -0.32, -0.2))
REFERENCE_VIEW = (units.CAMERA_HEIGHT_M, units.CAMERA_FOVY_DEG, units.RESOLUTION_X, units.RESOLUTION_Y)

# Half the floor a held board needs in view at its highest (m): the board's half-diagonal
# tilted (0.48 x 0.40 m -> ~0.3 m) and a margin; the 2 m camera has 0.33 m there.
HELD_MIN_VIEW_M = 0.32
HELD_LOWEST_M = 0.15              # the lowest held board (m above the floor)

# The narrowest square on the floor at which all three floor boards were found, in both arenas
# (2, 1.2 and 2.4 m cameras of 40, 50 and 80 deg from 1280 x 960 down to 160 x 120): every view with
# squares of 9.5 px or more was found, and boards were missed at 8.2 px (2 m, 400 x 300), 7.2 and
# 6.0 px; 10 px keeps a margin over the largest miss.
MIN_FLOOR_SQUARE_PX = 10.0
# Of each floor board, the checker and this much of its white border (a fraction of the border's
# width) lie inside the image, FLOOR_MARGIN_PX from its edge at least: findChessboardCorners needs
# white around the outer squares, not the whole border (a 0.5 m, 90 deg camera, whose outer edge
# reaches 1 px past the frame, calibrates for every seed tried).
FLOOR_BORDER_SEEN = 0.5
FLOOR_MARGIN_PX = 1.0


def board_size_m() -> tuple[float, float]:
    """The board's sides (m), the white border included."""
    cols, rows = BOARD_INNER_CORNERS
    return ((cols + 1 + 2 * BOARD_BORDER_SQUARES) * BOARD_SQUARE_M,
            (rows + 1 + 2 * BOARD_BORDER_SQUARES) * BOARD_SQUARE_M)


def floor_places(x: float, y: float, height_m: float, fovy_deg: float, width: int, height: int,
                 yaw_deg: float) -> list[tuple[float, float, float]]:
    """:data:`FLOOR_PLACES` moved under the camera over (x, y), scaled to its footprint and turned
    with it: the same three places in its image (exactly FLOOR_PLACES for the overhead camera)."""
    ref_u, ref_v = geometry.camera_half_extent(*REFERENCE_VIEW)
    hu, hv = geometry.camera_half_extent(height_m, fovy_deg, width, height)
    a = math.radians(yaw_deg)
    c, s = math.cos(a), math.sin(a)
    out = []
    for x0, y0, yaw in FLOOR_PLACES:
        du, dv = x0 * (hu / ref_u), y0 * (hv / ref_v)
        out.append((x + (c * du - s * dv), y + (s * du + c * dv), yaw + a))
    return out


def floor_square_px(height_m: float, fovy_deg: float, height: int) -> float:
    """A board square's width (px) lying on the floor under a straight-down pinhole camera."""
    return BOARD_SQUARE_M * (height / 2) / math.tan(math.radians(fovy_deg) / 2) / (height_m - BOARD_THICKNESS_M)


def calibration_problem(height_m: float, fovy_deg: float, width: int, height: int) -> str | None:
    """None if the rig can calibrate a camera so mounted, else what it lacks (the module's docstring)."""
    tan = math.tan(math.radians(fovy_deg) / 2)
    f_px = (height / 2) / tan
    depth = height_m - BOARD_THICKNESS_M
    square = floor_square_px(height_m, fovy_deg, height)
    if square < MIN_FLOOR_SQUARE_PX:
        return (f"the calibration board's 4 cm squares on the floor at least {MIN_FLOOR_SQUARE_PX:g} px wide "
                f"(here {square:.1f} px: lower, narrower or more pixels)")
    cols, rows = BOARD_INNER_CORNERS
    seen = 2 * FLOOR_BORDER_SEEN * BOARD_BORDER_SQUARES * BOARD_SQUARE_M
    wx, wy = (cols + 1) * BOARD_SQUARE_M + seen, (rows + 1) * BOARD_SQUARE_M + seen
    hu, hv = geometry.camera_half_extent(height_m, fovy_deg, width, height)
    ref_u, ref_v = geometry.camera_half_extent(*REFERENCE_VIEW)
    for x0, y0, yaw in FLOOR_PLACES:
        du, dv = x0 * (hu / ref_u), y0 * (hv / ref_v)
        reach_u = abs(du) + wx / 2 * abs(math.cos(yaw)) + wy / 2 * abs(math.sin(yaw))
        reach_v = abs(dv) + wx / 2 * abs(math.sin(yaw)) + wy / 2 * abs(math.cos(yaw))
        u_px, v_px = reach_u * f_px / depth, reach_v * f_px / depth       # from the image's centre
        if u_px > width / 2 - FLOOR_MARGIN_PX or v_px > height / 2 - FLOOR_MARGIN_PX:
            return (f"a view of the {100 * wx:g} x {100 * wy:g} cm calibration checker (with half its white "
                    f"border) lying on the floor at each of its three places (here {2 * hu:.2f} x {2 * hv:.2f} m "
                    f"of floor: higher or wider)")
    view = (height_m - HELD_LOWEST_M) * tan
    if view < HELD_MIN_VIEW_M:
        return (f"room to hold the calibration board {HELD_LOWEST_M:g} m above the floor: a view of at least "
                f"+-{HELD_MIN_VIEW_M:g} m there (here +-{view:.2f} m: higher or wider)")
    return None
