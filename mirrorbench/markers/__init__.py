"""Nested ArUco marker generation and 3D model.

Flat public API: ``NestedMarker``, ``square_corners``, ``aruco_dictionary``, ``CELLS`` and
``marker_model(scene)`` (a scene config's marker)."""

from mirrorbench.markers.nested import NestedMarker, square_corners, aruco_dictionary, CELLS
from mirrorbench.markers.scene_marker import marker_model

__all__ = ["NestedMarker", "square_corners", "aruco_dictionary", "CELLS", "marker_model"]
