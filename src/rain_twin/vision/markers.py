"""The markers on top of the robots (§5.3): SIFT-rich textures, their database views, ArUco.

The overhead webcam sees each 12 cm marker plate about 41 px wide (f = 659 px at
1.91 m), so a marker must carry features that survive that: a few high-contrast
shapes 1.5-5 cm across (5-17 px in the frame), not fine print. Each robot id gets its
own pattern, drawn by ``numpy.random.default_rng(id)`` from nothing but the id, so the
same id always gets the same marker. The random layout is asymmetric, so the SIFT
homography alone fixes the heading; a black bar along the front edge makes the heading
visible to a human too.

Frames (checked in a render, docs/design/vision.md):

* a *design* image has the robot's forward (+x) pointing **up** and its left (+y)
  pointing left, as the robot is seen from above driving up the page;
* the *texture* PNG given to MuJoCo (``RobotSpec(marker_png=...)``) is the design
  turned 90 deg clockwise: on the ``marker_plate`` box MuJoCo maps the PNG's right edge
  to the robot's +x and its top edge to the robot's +y (left);
* a database *view* at orientation ``a`` degrees is the marker as the overhead camera
  sees it when the robot's world heading is ``a`` (CCW from +x = image right, since the
  image's u runs along +x and v along -y): the texture turned ``a`` deg counter-clockwise,
  centred on a square canvas of ``VIEW_CANVAS_PX`` px whose middle ``VIEW_MARKER_FRACTION``
  is the marker's side. :func:`view_scale_m_per_px` gives the metres per pixel of a view.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from rain_twin.core import names

MAX_MARKER_ID = 16
TEXTURE_PX = 256                     # side of the PNG texture
# Database views (§5.3: "immagini campione del marker ... ogniuna con un orientazione
# diversa"): 8 orientations, 45 deg apart, with the marker 64 px wide -- about 1.5 times
# its 41 px in the frame (32 px loses features, 48-128 px match alike; 64 is the fastest).
VIEW_ANGLES_DEG: tuple[float, ...] = tuple(float(a) for a in range(0, 360, 45))
VIEW_MARKER_PX = 64
VIEW_MARKER_FRACTION = 2.0 / 3.0     # marker side / canvas side: any rotation of the marker fits
VIEW_CANVAS_PX = VIEW_MARKER_PX * 3 // 2            # 96
VIEW_BACKGROUND = 96                 # grey of the canvas around the marker (the chassis' blue, as grey)

# ArUco baseline: DICT_4X4_50 holds ids 0..49; the marker id is the robot id.
ARUCO_DICT = cv2.aruco.DICT_4X4_50
ARUCO_CELLS = 6                      # 4 x 4 data bits + a one-cell black border
ARUCO_QUIET_CELLS = 1                # white quiet zone, in cells, inside the 12 cm plate
ARUCO_SIDE_M = names.MARKER_SIZE_M * ARUCO_CELLS / (ARUCO_CELLS + 2 * ARUCO_QUIET_CELLS)   # 9 cm


def _check_id(robot_id: int) -> int:
    if not 1 <= int(robot_id) <= MAX_MARKER_ID:
        raise ValueError(f"marker id {robot_id} outside 1..{MAX_MARKER_ID}")
    return int(robot_id)


def marker_design(robot_id: int, size: int = TEXTURE_PX) -> np.ndarray:
    """The id's marker as a grayscale design image (size x size, forward up).

    White ground, a black front bar (the top 10 %), and a seeded random set of filled
    ellipses, rectangles and triangles in black, dark grey and white, from 4.5 cm down
    to 1.5 cm across. Larger shapes are drawn first so smaller ones sit on them.
    """
    rng = np.random.default_rng(_check_id(robot_id))
    s = 4 * size                      # draw at 4x and area-downsample: antialiased edges
    img = np.full((s, s), 255, np.uint8)
    margin = int(0.06 * s)            # keep clear of the plate edge (texture wrap bleeds there)
    cv2.rectangle(img, (margin, margin), (s - margin, margin + int(0.09 * s)), 0, -1)
    lo, hi = margin, s - margin
    n_shapes = 9
    sizes = np.sort(rng.uniform(0.12, 0.36, n_shapes))[::-1] * s   # fraction of 12 cm
    for k, d in enumerate(sizes):
        r = d / 2
        cx = rng.uniform(lo + r * 0.7, hi - r * 0.7)
        cy = rng.uniform(margin + 0.15 * s + r * 0.5, hi - r * 0.7)
        colour = int(rng.choice([0, 0, 70, 255])) if k > 2 else int(rng.choice([0, 70]))
        kind = rng.integers(3)
        ang = rng.uniform(0, 180)
        if kind == 0:
            axes = (int(r), int(r * rng.uniform(0.45, 1.0)))
            cv2.ellipse(img, (int(cx), int(cy)), axes, ang, 0, 360, colour, -1, cv2.LINE_AA)
        elif kind == 1:
            box = cv2.boxPoints(((cx, cy), (2 * r, 2 * r * rng.uniform(0.35, 0.9)), ang))
            cv2.fillPoly(img, [np.int32(box)], colour, cv2.LINE_AA)
        else:
            a0 = rng.uniform(0, 2 * np.pi)
            angles = a0 + np.array([0.0, rng.uniform(1.6, 2.6), rng.uniform(3.6, 4.8)])
            tri = np.column_stack([cx + r * np.cos(angles), cy + r * np.sin(angles)])
            cv2.fillPoly(img, [np.int32(tri)], colour, cv2.LINE_AA)
    return cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)


def design_to_texture(design: np.ndarray) -> np.ndarray:
    """Turn a design (forward up) into the PNG orientation MuJoCo maps onto the plate (forward right)."""
    return cv2.rotate(design, cv2.ROTATE_90_CLOCKWISE)


def marker_texture(robot_id: int) -> np.ndarray:
    """The SIFT marker's texture image (grayscale, TEXTURE_PX square), as written to the PNG."""
    return design_to_texture(marker_design(robot_id))


def aruco_design(robot_id: int, size: int = TEXTURE_PX) -> np.ndarray:
    """The ArUco baseline marker (DICT_4X4_50, id = robot id) on a white quiet zone, forward up.

    ArUco's corner 0 is the top-left of the drawn marker, so corner 0 -> corner 1 runs
    along the robot's -y (right) and corner 1 -> corner 2 along -x ... see :func:`aruco_corners_marker`.
    """
    _check_id(robot_id)
    dictionary = cv2.aruco.getPredefinedDictionary(ARUCO_DICT)
    cells = ARUCO_CELLS + 2 * ARUCO_QUIET_CELLS
    inner = int(round(size * ARUCO_CELLS / cells))
    code = cv2.aruco.generateImageMarker(dictionary, robot_id, inner)
    img = np.full((size, size), 255, np.uint8)
    o = (size - inner) // 2
    img[o:o + inner, o:o + inner] = code
    return img


def aruco_texture(robot_id: int) -> np.ndarray:
    """The ArUco marker's texture image, in the PNG orientation of :func:`design_to_texture`."""
    return design_to_texture(aruco_design(robot_id))


def aruco_corners_marker() -> np.ndarray:
    """ArUco's four corners (detector order) in the marker frame (metres, x forward, y left).

    The design has forward up: design top-left = (front, left), top-right = (front, right),
    bottom-right = (back, right), bottom-left = (back, left).
    """
    h = ARUCO_SIDE_M / 2
    return np.array([[h, h], [h, -h], [-h, -h], [-h, h]])


def write_png(image: np.ndarray, path: Path | str) -> Path:
    """Write a texture (grayscale or BGR) as PNG; MuJoCo loads it as the marker texture."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), image):
        raise OSError(f"could not write {path}")
    return path


def write_marker_png(robot_id: int, folder: Path | str, kind: str = "sift") -> Path:
    """Write robot ``robot_id``'s marker texture as ``<folder>/marker_<kind>_<id>.png``.

    ``kind`` is ``"sift"`` (the thesis's recognisable pattern) or ``"aruco"`` (the baseline).
    """
    if kind == "sift":
        tex = marker_texture(robot_id)
    elif kind == "aruco":
        tex = aruco_texture(robot_id)
    else:
        raise ValueError(f"marker kind {kind!r}: expected 'sift' or 'aruco'")
    return write_png(tex, Path(folder) / f"marker_{kind}_{robot_id:02d}.png")


def marker_view(texture: np.ndarray, angle_deg: float, marker_px: int = VIEW_MARKER_PX) -> np.ndarray:
    """The marker as the camera sees it at world heading ``angle_deg``, on a square canvas.

    The texture is area-downsampled to about ``marker_px`` (as the camera's pixels
    integrate it), then turned ``angle_deg`` counter-clockwise about the canvas centre
    onto a ``VIEW_BACKGROUND`` grey canvas of ``round(1.5 * marker_px)`` px whose middle
    ``VIEW_MARKER_FRACTION`` is exactly the marker (sub-pixel, so any size works).
    """
    tex = texture if texture.ndim == 2 else cv2.cvtColor(texture, cv2.COLOR_BGR2GRAY)
    marker_px = int(marker_px)
    if marker_px < 8:
        raise ValueError(f"marker_px={marker_px}: too small for a marker view")
    canvas_px = int(round(marker_px / VIEW_MARKER_FRACTION))
    side = canvas_px * VIEW_MARKER_FRACTION          # the marker's exact side in the view
    small = cv2.resize(tex, (marker_px, marker_px), interpolation=cv2.INTER_AREA)
    # cv2's positive angle turns counter-clockwise as the image is displayed (v down);
    # the small image's centre goes to the canvas centre, scaled to the exact side
    rot = cv2.getRotationMatrix2D(((marker_px - 1) / 2.0, (marker_px - 1) / 2.0), float(angle_deg),
                                  side / marker_px)
    rot[:, 2] += (canvas_px - marker_px) / 2.0
    return cv2.warpAffine(small, rot, (canvas_px, canvas_px), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=VIEW_BACKGROUND)


def marker_views(robot_id: int, angles_deg: Sequence[float] = VIEW_ANGLES_DEG,
                 marker_px: int = VIEW_MARKER_PX) -> list[tuple[float, np.ndarray]]:
    """The database images of a robot's SIFT marker: ``[(orientation_deg, grayscale view), ...]``.

    This is what ``RobotDB.add_robot(..., markers=...)`` stores and ``RobotDB.markers``
    gives back, and what :class:`rain_twin.vision.recognizer.SiftRecognizer` takes.
    """
    tex = marker_texture(robot_id)
    return [(float(a), marker_view(tex, a, marker_px)) for a in angles_deg]


def view_scale_m_per_px(view: np.ndarray) -> float:
    """Metres per pixel of a database view (its marker spans ``VIEW_MARKER_FRACTION`` of the side)."""
    return names.MARKER_SIZE_M / (view.shape[0] * VIEW_MARKER_FRACTION)


def view_pixels_to_marker(view: np.ndarray, angle_deg: float, uv: np.ndarray) -> np.ndarray:
    """Pixel coordinates in a view at ``angle_deg`` -> marker-frame metres (x forward, y left).

    The view shows the marker world-aligned (u = +x, v = -y) for a robot at heading
    ``angle_deg``; undoing that heading gives the point in the robot's own frame.
    """
    uv = np.asarray(uv, float).reshape(-1, 2)
    c = (view.shape[0] - 1) / 2.0
    s = view_scale_m_per_px(view)
    dx = (uv[:, 0] - c) * s
    dy = -(uv[:, 1] - c) * s
    a = math.radians(angle_deg)
    ca, sa = math.cos(a), math.sin(a)
    return np.column_stack([ca * dx + sa * dy, -sa * dx + ca * dy])


def rotational_self_similarity(design: np.ndarray) -> float:
    """Largest normalised correlation of a design with its own 90/180/270 deg turns.

    A marker whose turns look alike would leave the heading ambiguous; the markers of
    all ids stay well below 1 (tested).
    """
    d = design.astype(np.float32)
    d = (d - d.mean()) / (d.std() + 1e-6)
    best = -1.0
    for rot in (cv2.ROTATE_90_CLOCKWISE, cv2.ROTATE_180, cv2.ROTATE_90_COUNTERCLOCKWISE):
        r = cv2.rotate(d, rot)
        best = max(best, float(np.mean(d * r)))
    return best
