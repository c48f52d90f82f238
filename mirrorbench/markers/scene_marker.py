"""The marker a scene config describes (``[marker]``), as this stage's model."""

from __future__ import annotations

from mirrorbench.markers.nested import NestedMarker


def marker_model(scene) -> NestedMarker:
    """The nested marker of ``scene.marker``: side, outer and inner IDs, quiet zone."""
    m = scene.marker
    return NestedMarker(side_m=m.side_m, outer_id=m.outer_id, inner_id=m.inner_id,
                        quiet_zone_cells=m.quiet_zone_cells)
