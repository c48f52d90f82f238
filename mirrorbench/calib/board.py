"""A checkerboard target: its image, its 3D corners, detection and pose (OpenCV).

Board frame (the renderer's textured-plane frame): origin at the board centre, x right, y up
(toward the image's top row), z out of the printed face; metres. Corners are ordered row by row
from the top-left inner corner: row 0 is the top row (largest y), x increasing along a row.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from mirrorbench.colour import srgb_oetf
from mirrorbench.errors import InputError
from mirrorbench.optics.camera import CameraModel
from mirrorbench.transforms import make_T


@dataclass(frozen=True)
class Checkerboard:
    """``cols`` x ``rows`` inner corners, squares of ``square_m``, a white margin of
    ``margin_squares`` around the (cols + 1) x (rows + 1) squares. Use cols != rows parity
    (one odd, one even) so the pattern has no 180-degree ambiguity in OpenCV's detector."""

    cols: int = 9
    rows: int = 6
    square_m: float = 0.05
    margin_squares: float = 1.0

    def __post_init__(self):
        if self.cols < 3 or self.rows < 3 or not self.square_m > 0:
            raise InputError(f"checkerboard needs >= 3x3 inner corners and square_m > 0, got "
                             f"{self.cols}x{self.rows}, {self.square_m}")

    @property
    def pattern_size(self) -> tuple[int, int]:
        """(cols, rows) inner corners, as OpenCV takes it."""
        return (self.cols, self.rows)

    @property
    def size_m(self) -> tuple[float, float]:
        """(width, height) of the printed sheet including the margin, metres."""
        return ((self.cols + 1 + 2 * self.margin_squares) * self.square_m,
                (self.rows + 1 + 2 * self.margin_squares) * self.square_m)

    def corners(self) -> np.ndarray:
        """(cols * rows, 3) inner corners in the board frame (metres), row-major from top-left."""
        xs = (np.arange(self.cols) - (self.cols - 1) / 2.0) * self.square_m
        ys = ((self.rows - 1) / 2.0 - np.arange(self.rows)) * self.square_m
        X, Y = np.meshgrid(xs, ys)
        return np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)

    def image(self, px_per_square: int = 32) -> np.ndarray:
        """uint8 gray image of the sheet (top row = board +y), exactly ``size_m`` at this scale.

        The top-left square is black.
        """
        m = int(round(self.margin_squares * px_per_square))
        nx, ny = self.cols + 1, self.rows + 1
        jj, ii = np.meshgrid(np.arange(nx * px_per_square) // px_per_square,
                             np.arange(ny * px_per_square) // px_per_square)
        squares = np.where((ii + jj) % 2 == 0, 0, 255).astype(np.uint8)
        img = np.full((ny * px_per_square + 2 * m, nx * px_per_square + 2 * m), 255, np.uint8)
        img[m:m + ny * px_per_square, m:m + nx * px_per_square] = squares
        return img


def to_gray_u8(image: np.ndarray) -> np.ndarray:
    """uint8 gray from uint8 gray/BGR or a linear float RGB render (sRGB-encoded here)."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        x = np.clip(img.astype(np.float64), 0.0, 1.0)
        x = srgb_oetf(x)
        img = np.round(x * 255).astype(np.uint8)
        if img.ndim == 3:
            img = cv2.cvtColor(img[..., :3], cv2.COLOR_RGB2GRAY)
    elif img.ndim == 3:
        img = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2GRAY)
    return img


def detect_corners(image: np.ndarray, board: Checkerboard, mask: np.ndarray | None = None,
                   predicted_px: np.ndarray | None = None) -> np.ndarray | None:
    """Inner corners (N, 2) in pixels in :meth:`Checkerboard.corners` order, or None.

    ``mask`` (H, W) bool keeps only those pixels (the rest is set to mid-gray). The detector's
    order is ambiguous by a 180-degree turn (and by a mirror flip in the mirror view): with
    ``predicted_px`` the ordering closest to the prediction is taken, else the one whose first
    corner is nearer the image's top-left.
    """
    gray = to_gray_u8(image)
    if mask is not None:
        gray = np.where(mask, gray, 128).astype(np.uint8)
    ok, c = cv2.findChessboardCornersSB(gray, board.pattern_size,
                                        flags=cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_ACCURACY)
    if not ok:
        ok, c = cv2.findChessboardCornersSB(gray, board.pattern_size, flags=cv2.CALIB_CB_EXHAUSTIVE)
        if not ok:
            return None
    c = c.reshape(board.rows, board.cols, 2).astype(np.float64)
    cands = [c, c[::-1, ::-1], c[::-1, :], c[:, ::-1]]
    if predicted_px is not None:
        p = np.asarray(predicted_px, float).reshape(board.rows, board.cols, 2)
        best = min(cands, key=lambda g: float(np.nansum((g - p) ** 2)))
    else:
        best = min(cands[:2], key=lambda g: float(g[0, 0].sum()))
    return best.reshape(-1, 2)


def board_pose(corners_px: np.ndarray, board: Checkerboard, camera: CameraModel,
               mirrored: bool = False) -> tuple[np.ndarray, float]:
    """``T_cam_board`` (4x4) from detected corners, and the RMS reprojection error (px).

    IPPE (planar) followed by Levenberg-Marquardt refinement. With ``mirrored`` the corners
    are the *virtual* board seen in a mirror: the pose returned is the proper transform of the
    board with its y axis flipped (``T_cam_board_virtual @ diag(1, -1, 1)`` is the improper
    image of the real board).
    """
    obj = board.corners()
    if mirrored:
        obj = obj * np.array([1.0, -1.0, 1.0])
    img = np.asarray(corners_px, float).reshape(-1, 1, 2)
    ok, rvec, tvec = cv2.solvePnP(obj, img, camera.K, camera.dist_array, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise InputError("board_pose: solvePnP failed")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, camera.K, camera.dist_array, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, camera.K, camera.dist_array)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img.reshape(-1, 2)) ** 2, axis=1))))
    return make_T(cv2.Rodrigues(rvec)[0], tvec.ravel()), rms
