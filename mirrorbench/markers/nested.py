"""The paper's nested ArUco marker: a texture and its 3D model (marker frame, metres).

Marker frame (OpenCV ArUco convention): origin at the centre, x right, y toward the printed
top edge, z out of the face. Corner order everywhere: top-left, top-right, bottom-right,
bottom-left of the printed marker (as ``cv2.aruco`` returns them).

The outer marker is ``CELLS`` = 7 cells across including its black border; the inner marker
fills the outer's centre cell exactly, so ``inner side = outer side / 7``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mirrorbench.config.marker_facts import AUTHORS_QUIET_ZONE_CELLS
from mirrorbench.errors import InputError

CELLS = 7  # 5x5 data bits + 1-cell black border on each side
DICTIONARY_NAME = "DICT_5X5_50"


def aruco_dictionary(name: str = DICTIONARY_NAME):
    import cv2

    if not hasattr(cv2.aruco, name):
        raise InputError(f"unknown ArUco dictionary '{name}'")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def square_corners(side_m: float) -> np.ndarray:
    """(4, 3) corners of a centred square marker of side ``side_m``: TL, TR, BR, BL (z = 0)."""
    h = side_m / 2.0
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


@dataclass(frozen=True)
class NestedMarker:
    """Outer ArUco ``outer_id`` with ``inner_id`` in its centre cell.

    ``side_m`` is the outer black square's side (the size the paper quotes: 25 cm indoor,
    52.5 cm outdoor); ``quiet_zone_cells`` is the white margin printed around it.
    """

    side_m: float = 0.25
    outer_id: int = 35
    inner_id: int | None = 18
    quiet_zone_cells: float = AUTHORS_QUIET_ZONE_CELLS
    dictionary: str = DICTIONARY_NAME

    def __post_init__(self):
        if not self.side_m > 0:
            raise InputError(f"marker side_m must be > 0, got {self.side_m}")
        n = aruco_dictionary(self.dictionary).bytesList.shape[0]
        for k, v in (("outer_id", self.outer_id), ("inner_id", self.inner_id)):
            if v is not None and not 0 <= v < n:
                raise InputError(f"marker {k} = {v} is outside {self.dictionary} (0..{n - 1})")

    @property
    def inner_side_m(self) -> float:
        return self.side_m / CELLS

    @property
    def sheet_side_m(self) -> float:
        """Side of the printed sheet including the quiet zone."""
        return self.side_m * (1.0 + 2.0 * self.quiet_zone_cells / CELLS)

    def corners(self, which: str = "outer") -> np.ndarray:
        """(4, 3) corners in the marker frame, TL TR BR BL: ``which`` is "outer" or "inner"."""
        if which == "outer":
            return square_corners(self.side_m)
        if which == "inner":
            if self.inner_id is None:
                raise InputError("this marker has no inner marker")
            return square_corners(self.inner_side_m)
        raise InputError(f"marker part must be 'outer' or 'inner', got {which!r}")

    def parts(self) -> list[tuple[str, int, float]]:
        """[(name, id, side_m)] for the outer and (if present) inner marker."""
        out = [("outer", self.outer_id, self.side_m)]
        if self.inner_id is not None:
            out.append(("inner", self.inner_id, self.inner_side_m))
        return out

    def texture(self, px_per_inner_cell: int = 4) -> np.ndarray:
        """Gray uint8 texture of the printed sheet (quiet zone included), square.

        The outer cell is ``7 * px_per_inner_cell`` pixels so the inner marker's cells are whole
        pixels. The image's top row is the marker's top edge (+y in the marker frame).
        """
        import cv2

        d = aruco_dictionary(self.dictionary)
        cell = CELLS * int(px_per_inner_cell)
        outer = cv2.aruco.generateImageMarker(d, self.outer_id, CELLS * cell, borderBits=1)
        if self.inner_id is not None:
            inner = cv2.aruco.generateImageMarker(d, self.inner_id, cell, borderBits=1)
            c0 = (CELLS // 2) * cell
            outer[c0:c0 + cell, c0:c0 + cell] = inner
        q = int(round(self.quiet_zone_cells * cell))
        return cv2.copyMakeBorder(outer, q, q, q, q, cv2.BORDER_CONSTANT, value=255)

    def texture_extent_m(self, px_per_inner_cell: int = 4) -> float:
        """Physical side (m) of :meth:`texture` (its rounded quiet zone included)."""
        cell = CELLS * int(px_per_inner_cell)
        q = int(round(self.quiet_zone_cells * cell))
        return self.side_m * (CELLS * cell + 2 * q) / (CELLS * cell)
