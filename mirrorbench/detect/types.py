"""The detection record every detector returns, and input validation for detector images.

Pixels: ORIGINAL image pixels, OpenCV pixel-centre convention (pixel (i, j) has its centre at
(u, v) = (i, j)). Corner order: the printed marker's TL, TR, BR, BL in every view: in the
mirror view, corner i is the image of the real marker's corner i (the ground truth's order).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from mirrorbench.errors import InputError
from mirrorbench.optics.coverage import VIEWS  # noqa: F401  (one definition, in the optics stage)

MARKERS = ("outer", "inner", "unknown")
METHODS = ("opencv", "cra")


@dataclass
class Detection:
    """One marker found in one view.

    - ``view``: ``"forward"`` (below the split) or ``"mirror"`` (above it, the top view).
    - ``marker``: ``"outer"``, ``"inner"`` or ``"unknown"`` (an ID that is not the nested marker's).
    - ``id``: decoded dictionary ID, or None (CRA quad whose bits could not be read).
    - ``corners_px``: (4, 2) float64, original image pixels, printed order TL, TR, BR, BL.
    - ``method``: ``"opencv"`` or ``"cra"``; ``score``: higher is more trustworthy (1.0 for an
      OpenCV decode; for CRA the border contrast in [0, 1], +1 when its bits decoded).
    """

    view: str
    marker: str
    id: int | None
    corners_px: np.ndarray
    method: str
    score: float = 1.0
    extra: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self):
        self.corners_px = np.asarray(self.corners_px, dtype=np.float64).reshape(4, 2)
        if self.view not in VIEWS:
            raise InputError(f"Detection.view must be one of {VIEWS}, got {self.view!r}")
        if self.marker not in MARKERS:
            raise InputError(f"Detection.marker must be one of {MARKERS}, got {self.marker!r}")
        if self.method not in METHODS:
            raise InputError(f"Detection.method must be one of {METHODS}, got {self.method!r}")
        if self.id is not None:
            self.id = int(self.id)

    @property
    def centre_px(self) -> np.ndarray:
        return self.corners_px.mean(axis=0)

    @property
    def perimeter_px(self) -> float:
        c = self.corners_px
        return float(np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1).sum())


def to_gray(image, expected_size: tuple[int, int] | None = None, source: str = "image") -> np.ndarray:
    """Validate a detector input and return it as a contiguous uint8 gray image (H, W).

    Accepts uint8 gray (H, W) / (H, W, 1), BGR (H, W, 3) or BGRA (H, W, 4). ``expected_size`` is
    (width, height) of the camera model. Raises :class:`InputError` naming ``source`` otherwise.
    """
    if image is None:
        raise InputError(f"{source}: no image (None)")
    if not isinstance(image, np.ndarray):
        raise InputError(f"{source}: expected a numpy array, got {type(image).__name__}")
    if image.size == 0:
        raise InputError(f"{source}: empty image (shape {image.shape})")
    if image.dtype != np.uint8:
        raise InputError(f"{source}: expected dtype uint8 (8-bit), got {image.dtype}; "
                         "convert float images with e.g. np.clip(img * 255, 0, 255).astype(np.uint8)")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 2:
        gray = image
    elif image.ndim == 3 and image.shape[2] in (3, 4):
        code = cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        gray = cv2.cvtColor(image, code)
    else:
        raise InputError(f"{source}: expected a gray (H, W) or BGR (H, W, 3) image, got shape {image.shape}")
    if expected_size is not None:
        w, h = expected_size
        if gray.shape != (h, w):
            raise InputError(f"{source}: image is {gray.shape[1]}x{gray.shape[0]} but the camera model "
                             f"is {w}x{h}; pass the matching camera (or scale it with CameraModel.scaled)")
    return np.ascontiguousarray(gray)


def read_image(path) -> np.ndarray:
    """Read an image file as uint8 gray; clear :class:`InputError` when missing or corrupt."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: image file not found")
    data = np.fromfile(str(path), dtype=np.uint8)
    if data.size == 0:
        raise InputError(f"{path}: empty file")
    img = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise InputError(f"{path}: not a readable image (corrupt or unsupported format)")
    return img
