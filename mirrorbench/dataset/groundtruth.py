"""Exact per-frame ground truth, computed analytically from the scene (never from the image).

One record per marker part (``outer``, ``inner``) x view (``forward``, ``mirror``). Frames:
world (x forward, y left, z up, floor z = 0), body FRD, camera OpenCV, virtual camera (the
camera reflected in the mirror, y flipped: ``MirrorGeometry.T_cam_vcam``), marker (x right, y to
the printed top, z out of the face). Units: metres, pixels (OpenCV pixel-centre convention).

Columns (numpy arrays here; flattened row-major into Parquet list columns by the writer):

- ``marker`` ('outer'|'inner'), ``marker_id`` (int), ``side_m`` (float), ``view``
  ('forward'|'mirror').
- ``corners_px`` (4, 2): distorted pixels of the printed corners TL, TR, BR, BL. Mirror rows:
  the pixels of the *reflected real* corners (``camera.project(D @ P)``), so corner i is still
  the image of the real corner i and the order in the image is mirrored. NaN where the corner
  has no image in that view (behind the lens).
- ``corner_visible`` (4,) bool: inside the image, on the view's side of the mirror edge (chief
  ray), for the mirror view reflected by the mirror's rectangle, and the printed face turned
  toward the lens (the virtual lens for the mirror view). ``in_view``: all four.
- ``edge_margin_px`` (float): the smallest signed distance (pixels) of the four corners from the
  split line between views, positive on this view's side. The split is defocused by the thin
  lens over ``edge_blur_px`` (the circle-of-confusion diameter of the mirror edge): a corner
  with ``edge_margin_px < edge_blur_px / 2`` lies in the blended band.
- ``T_cam_marker``, ``T_vcam_marker``, ``T_body_marker``, ``T_world_marker``, ``T_world_body``,
  ``T_world_cam`` (4, 4): the real marker in the real camera, in the virtual camera (the pose a
  mirror-view PnP on the flipped image would see; same value on both rows of a part), in the
  body; the body and camera in the world.
- ``side_px`` (float): mean edge length of ``corners_px`` (NaN if a corner has no image).
- ``distance_m`` (float): optical path from the lens to the marker centre in this view
  (forward: ``|t_cam_marker|``; mirror: via the mirror, ``|t_vcam_marker|``).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from mirrorbench.optics.camera import CameraModel
from mirrorbench.optics.coverage import split_distance_px
from mirrorbench.optics.mirror import MirrorGeometry, points_in_views
from mirrorbench.transforms import apply_T, inv_T
from mirrorbench.markers import marker_model
from mirrorbench.optics import camera_model, camera_mount, mirror_model

VIEWS = ("forward", "mirror")
#: Column order of a ground-truth record (the writer adds ``frame`` and ``image`` in front).
COLUMNS = ("marker", "marker_id", "side_m", "view", "in_view", "corners_px", "corner_visible",
           "edge_margin_px", "edge_blur_px", "side_px", "distance_m", "T_cam_marker", "T_vcam_marker",
           "T_body_marker", "T_world_marker", "T_world_body", "T_world_cam")
#: Shapes of the array columns (Parquet stores them flattened, row-major).
ARRAY_SHAPES = {"corners_px": (4, 2), "corner_visible": (4,), "T_cam_marker": (4, 4),
                "T_vcam_marker": (4, 4), "T_body_marker": (4, 4), "T_world_marker": (4, 4),
                "T_world_body": (4, 4), "T_world_cam": (4, 4)}


@lru_cache(maxsize=32)
def _split_rows(camera: CameraModel, mirror, mount) -> np.ndarray:
    """Per-column split row (W,) of the chief-ray views, cached per geometry (~60 ms to find)."""
    rows = mirror.geometry(mount).split_rows(camera)
    rows.setflags(write=False)
    return rows


def frame_ground_truth(scene, T_world_body: np.ndarray, T_world_marker: np.ndarray | None = None,
                       camera: CameraModel | None = None) -> list[dict]:
    """Ground-truth records for one frame (see the module docstring for the columns).

    Parameters
    ----------
    scene : Scene
        Gives the camera mount, the mirror and the marker.
    T_world_body : (4, 4)
        Body (FRD) -> world.
    T_world_marker : (4, 4), optional
        Marker -> world; defaults to ``scene.T_world_marker()``.
    camera : CameraModel, optional
        The camera at the render resolution; defaults to ``camera_model(scene)``.
    """
    camera = camera_model(scene) if camera is None else camera
    T_world_marker = scene.T_world_marker() if T_world_marker is None else np.asarray(T_world_marker, float)
    T_world_body = np.asarray(T_world_body, dtype=float)
    mount, mirror, marker = camera_mount(scene), mirror_model(scene), marker_model(scene)
    geom: MirrorGeometry = mirror.geometry(mount)
    T_body_cam = mount.T_body_cam
    T_world_cam = T_world_body @ T_body_cam
    T_cam_marker = inv_T(T_world_cam) @ T_world_marker
    T_vcam_marker = inv_T(geom.T_cam_vcam) @ T_cam_marker
    T_body_marker = T_body_cam @ T_cam_marker
    blur = geom.edge_blur_px(camera) if geom.enabled else 0.0
    path = {"forward": float(np.linalg.norm(T_cam_marker[:3, 3])),
            "mirror": float(np.linalg.norm(T_vcam_marker[:3, 3]))}
    # The printed face must face the (real or virtual) lens: a marker seen from behind is not in view.
    n_face, centre = T_cam_marker[:3, 2], T_cam_marker[:3, 3]
    facing = {"forward": bool(n_face @ (np.zeros(3) - centre) > 0),
              "mirror": bool(geom.enabled and n_face @ (geom.T_cam_vcam[:3, 3] - centre) > 0)}
    records = []
    for name, mid, side in marker.parts():
        P_cam = apply_T(T_cam_marker, marker.corners(name))
        vis = points_in_views(camera, geom, P_cam)
        for view in VIEWS:
            px = vis[view]["px"]
            if geom.enabled:
                sd = split_distance_px(_split_rows(camera, mirror, mount), px)
                margin = float(np.min(sd if view == "forward" else -sd))
            else:
                margin = float("inf") if view == "forward" else float("nan")
            edges = np.linalg.norm(px - np.roll(px, -1, axis=0), axis=1)
            visible = np.asarray(vis[view]["visible"], dtype=bool) & facing[view]
            records.append({
                "marker": name, "marker_id": int(mid), "side_m": float(side), "view": view,
                "in_view": bool(visible.all()), "corners_px": px.astype(float), "corner_visible": visible,
                "edge_margin_px": margin, "edge_blur_px": float(blur), "side_px": float(edges.mean()),
                "distance_m": path[view], "T_cam_marker": T_cam_marker.copy(),
                "T_vcam_marker": T_vcam_marker.copy(), "T_body_marker": T_body_marker.copy(),
                "T_world_marker": T_world_marker.copy(), "T_world_body": T_world_body.copy(),
                "T_world_cam": T_world_cam.copy(),
            })
    return records
