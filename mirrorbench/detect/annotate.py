"""Draw detections on a frame: quads, corner 0 (TL), IDs, view, method and the marker's axes.

Axes are drawn where the marker is SEEN: for a mirror-view detection the real marker's axes
(``T_cam_marker``, real camera) are reflected with the mirror (``D``) before projection, so they
land on the mirrored marker in the top view. Red = marker x, green = y (printed top), blue = z.
"""

from __future__ import annotations

import cv2
import numpy as np

from mirrorbench.transforms import apply_T

_COLORS = {("opencv", "outer"): (0, 255, 0), ("opencv", "inner"): (255, 255, 0),
           ("cra", "outer"): (0, 165, 255)}


def draw_split(img: np.ndarray, split_rows: np.ndarray) -> None:
    """The chief-ray split between views (per column), dashed gray, in place."""
    cols = np.arange(len(split_rows))
    ok = np.isfinite(split_rows) & (split_rows > -0.5) & (split_rows < img.shape[0] - 0.5)
    for u in cols[ok][::6]:
        v = int(round(split_rows[u]))
        cv2.line(img, (int(u), v), (int(min(u + 3, len(split_rows) - 1)), v), (128, 128, 128), 1)


def draw_detections(image: np.ndarray, detections, camera=None, mirror_geometry=None, poses=None,
                    axis_length_m=None, split_rows=None) -> np.ndarray:
    """A BGR copy of ``image`` with ``detections`` drawn.

    ``poses``: optional list (same length) of 4x4 ``T_cam_marker`` (real marker, real camera)
    or None; drawn as axes of length ``axis_length_m`` (per detection, or half the marker side
    given as ``axis_length_m`` list) when ``camera`` is given.
    """
    img = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image.copy()
    if split_rows is not None:
        draw_split(img, split_rows)
    for k, d in enumerate(detections):
        color = _COLORS.get((d.method, d.marker), (200, 0, 200))
        pts = np.rint(d.corners_px).astype(np.int32)
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], True, color, 1, cv2.LINE_AA)
        cv2.circle(img, tuple(int(x) for x in pts[0]), 3, (0, 0, 255), -1, cv2.LINE_AA)  # TL
        label = f"{d.view[0].upper()} {d.marker} {'?' if d.id is None else d.id} {d.method}"
        org = (int(pts[:, 0].min()), int(max(12, pts[:, 1].min() - 4)))
        cv2.putText(img, label, org, cv2.FONT_HERSHEY_SIMPLEX, 0.4, color, 1, cv2.LINE_AA)
        T = None if poses is None else poses[k]
        if T is None or camera is None:
            continue
        L = axis_length_m[k] if isinstance(axis_length_m, (list, tuple)) else (axis_length_m or 0.05)
        P = apply_T(np.asarray(T, float), np.array([[0, 0, 0], [L, 0, 0], [0, L, 0], [0, 0, L]], float))
        if d.view == "mirror" and mirror_geometry is not None:
            P = apply_T(mirror_geometry.reflection_T, P)
        uv = camera.project(P)
        if not np.isfinite(uv).all():
            continue
        o = tuple(int(round(x)) for x in uv[0])
        for j, c in ((1, (0, 0, 255)), (2, (0, 255, 0)), (3, (255, 0, 0))):
            cv2.line(img, o, tuple(int(round(x)) for x in uv[j]), c, 2, cv2.LINE_AA)
    return img
