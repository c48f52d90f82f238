"""The face-on checkerboard of the real-stream measurements, rendered through a scene's camera.

The real captures (docs/facts.md, "Facts from real Tello stream frames") show a 9x7 inner-corner
board (10 x 8 squares) at 0.5-0.9 m, indoors. Here the board is printed like the marker (toner
:data:`~mirrorbench.render.scene_builder.INK_REFLECTANCE` on paper
:data:`~mirrorbench.render.scene_builder.PAPER_REFLECTANCE`, one square of white margin), held
face-on on the camera's optical axis at a given distance, in the scene's room and light, with the
mirror off (the captures were taken with the bare camera).

Frames: board frame x right, y up (the printed top), z out of the face toward the camera; the
camera frame is OpenCV's. Units: metres, pixels.
"""

from __future__ import annotations

import numpy as np

from mirrorbench.bench.stream_metrics import BoardGeometry
from mirrorbench.transforms import make_T

#: Squares across and down (9 x 7 inner corners), and the square side of the captures' board (m).
BOARD_SQUARES = (10, 8)
SQUARE_M = 0.025
MARGIN_SQUARES = 1
#: Texels per square of the board's texture (nearest filtering: the print's edges are sharp).
TEXELS_PER_SQUARE = 32


def board_reflectance(squares=BOARD_SQUARES, margin: int = MARGIN_SQUARES, texels: int = TEXELS_PER_SQUARE):
    """(H, W) float32 linear reflectance of the printed board with its white margin; square (0, 0)
    at the top left is black."""
    from mirrorbench.render.scene_builder import INK_REFLECTANCE, PAPER_REFLECTANCE

    nx, ny = squares
    r, c = np.mgrid[0:ny + 2 * margin, 0:nx + 2 * margin]
    inside = (r >= margin) & (r < ny + margin) & (c >= margin) & (c < nx + margin)
    black = inside & ((r - margin + c - margin) % 2 == 0)
    cells = np.where(black, INK_REFLECTANCE, PAPER_REFLECTANCE).astype(np.float32)
    return np.kron(cells, np.ones((texels, texels), dtype=np.float32))


def board_size_m(squares=BOARD_SQUARES, margin: int = MARGIN_SQUARES, square_m: float = SQUARE_M):
    """(width, height) of the printed sheet, metres."""
    return ((squares[0] + 2 * margin) * square_m, (squares[1] + 2 * margin) * square_m)


def T_cam_board(distance_m: float) -> np.ndarray:
    """The board face-on on the optical axis, ``distance_m`` in front of the lens: board x = camera
    x, board y = -camera y (printed top up in the image), board z = -camera z (facing the lens)."""
    return make_T(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, float(distance_m)])


def inner_corners_board(squares=BOARD_SQUARES, square_m: float = SQUARE_M) -> np.ndarray:
    """(rows, cols, 3) inner corners in the board frame, row 0 at the top, metres."""
    nx, ny = squares
    xs = (np.arange(1, nx) - nx / 2) * square_m
    ys = (ny / 2 - np.arange(1, ny)) * square_m
    X, Y = np.meshgrid(xs, ys)
    return np.stack([X, Y, np.zeros_like(X)], axis=-1)


def board_geometry(camera, T_cam_board_: np.ndarray, squares=BOARD_SQUARES, square_m: float = SQUARE_M) -> BoardGeometry:
    """The exact image of the board's inner-corner grid (through the camera's distortion)."""
    p = inner_corners_board(squares, square_m)
    pc = (T_cam_board_[:3, :3] @ p.reshape(-1, 3).T).T + T_cam_board_[:3, 3]
    uv = camera.project(pc).reshape(p.shape[0], p.shape[1], 2)
    return BoardGeometry(corners=uv, first_square_black=True)


def board_plane(scene, distance_m: float, renderer_T_world_cam: np.ndarray) -> dict:
    """The ``textured_planes`` entry of the board in front of the camera at ``distance_m``."""
    return {"name": "board", "image": None, "reflectance": board_reflectance(),
            "size_m": board_size_m(), "T_world_plane": renderer_T_world_cam @ T_cam_board(distance_m)}
