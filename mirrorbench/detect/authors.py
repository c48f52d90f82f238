"""The authors' detection loop as their public code runs it: "OpenCV + CRA (authors)".

Per frame (docs/facts.md, "Facts from the authors' public code"; each constant a named parameter):

1. ArUco gray: ``COLOR_BGR2GRAY`` of the frame as given. On the RGB frame djitellopy delivers
   this swaps the red and blue weights (0.114 R + 0.587 G + 0.299 B); a gray frame passes as is;
2. split and flip: a 2 px black line is drawn along row H // 2 (``split_line_px``; their
   ``img_flip`` draws it before flipping), then rows [0, H // 2) are flipped top-to-bottom (the
   split is H // 2, not the mirror geometry's);
3. ``cv2.aruco`` ``detectMarkers`` with OpenCV's default ``DetectorParameters`` (no corner
   refinement) and DICT_5X5_50 on that whole split-and-flipped frame;
4. when it decodes anything: every marker's corners are refined with ``cv2.cornerSubPix`` on the
   split-and-flipped gray image (window 5 x 5, 30 iterations or 0.001 px: what their pose code
   does before R-PnP, ``subpix_win``); the view of ALL of them is decided from the first
   marker's first corner as OpenCV returned it, before that refinement (row > H // 2: forward,
   < H // 2: mirror, = H // 2: neither), and in the
   mirror view rows are mapped back with H // 2 - y - 1;
5. only when nothing decoded: the authors' CRA (:meth:`CRAParams.authors`) on the whole,
   UNFLIPPED frame as given (the RGB frame; their conversion gives the standard luma there):
   the last passing contour, its view from its first vertex, their corner sort.

Decoded IDs other than the nested marker's are dropped unless ``keep_unknown`` (as in
:class:`FusedDetector`; the authors keep whatever decodes), so false positives compare like
with like. Corners are original frame pixels in the printed order TL, TR, BR, BL (ArUco's order
survives the flip point by point; CRA quads take their sort).
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from mirrorbench.detect.cra import CRADetector, CRAParams
from mirrorbench.detect.opencv_aruco import classify
from mirrorbench.detect.types import Detection, to_gray
from mirrorbench.markers.nested import NestedMarker, aruco_dictionary


class AuthorsDetector:
    """OpenCV ArUco on the split-and-flipped frame, then the authors' CRA where nothing decoded.

    Parameters
    ----------
    camera : CameraModel
        Frame size (the authors' split is ``height // 2``; no mirror geometry is used).
    mirror_geometry : MirrorGeometry or None
        Only for the CRA preset's view regions (None: the CRA reports forward-view quads only).
    marker : NestedMarker
        Outer/inner IDs.
    cra_params : CRAParams
        Default :meth:`CRAParams.authors`.
    split_line_px : int
        Thickness of the black line their ``img_flip`` draws along row H // 2 (0: none).
    subpix_win : int
        Half-window of their ``cornerSubPix`` on decoded corners (0: keep OpenCV's corners).
    keep_unknown : bool
        Also report decoded IDs that are not the nested marker's.

    Attributes
    ----------
    frame_input : str
        ``'rgb'``: the frame this loop expects, the RGB array djitellopy delivers (its two colour
        conversions are theirs). The benchmark runner hands it the RGB frame, the other
        detectors the gray one; a gray frame works too (both conversions are then the identity).
    """

    frame_input = "rgb"

    def __init__(self, camera, mirror_geometry=None, marker: NestedMarker | None = None,
                 cra_params: CRAParams | None = None, split_line_px: int = 2, subpix_win: int = 5,
                 keep_unknown: bool = False):
        self.camera = camera
        self.marker = marker or NestedMarker()
        self.split_line_px = int(split_line_px)
        self.subpix_win = int(subpix_win)
        self.keep_unknown = bool(keep_unknown)
        self.aruco = cv2.aruco.ArucoDetector(aruco_dictionary(self.marker.dictionary),
                                             cv2.aruco.DetectorParameters())
        self.cra = CRADetector(camera, mirror_geometry, marker=self.marker,
                               params=cra_params or CRAParams.authors())
        self.stats = {"frames": 0, "time_s": 0.0, "opencv_calls": 0, "opencv_time_s": 0.0,
                      "cra_calls": 0, "cra_time_s": 0.0}

    def split_and_flip(self, gray: np.ndarray) -> np.ndarray:
        """Their ``img_flip`` on a copy: the split line drawn, rows [0, H // 2) flipped."""
        out = gray.copy()
        h, w = out.shape
        half = h // 2
        if self.split_line_px > 0:
            cv2.line(out, (0, half), (w, half), 0, self.split_line_px)
        out[:half] = out[:half][::-1].copy()
        return out

    def _opencv(self, image) -> tuple[list[Detection], bool]:
        """(detections, whether anything decoded): the CRA runs only when nothing decoded."""
        gray = to_gray(image, (self.camera.width, self.camera.height))  # BGR2GRAY of the frame as given
        flipped = self.split_and_flip(gray)
        half = gray.shape[0] // 2
        t0 = time.perf_counter()
        corners, ids, _ = self.aruco.detectMarkers(flipped)
        if ids is not None and len(ids) == 0:
            ids = None  # OpenCV >= 5 returns an empty array where 4.x (theirs) returned None
        # their view test reads OpenCV's first corner before their pose code refines it
        y0 = float(np.asarray(corners[0]).reshape(4, 2)[0, 1]) if ids is not None else 0.0
        if ids is not None and self.subpix_win > 0:
            crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001)
            win = (self.subpix_win, self.subpix_win)
            corners = [cv2.cornerSubPix(flipped, np.asarray(c, np.float32).reshape(4, 1, 2).copy(), win,
                                        (-1, -1), crit) for c in corners]
        self.stats["opencv_calls"] += 1
        self.stats["opencv_time_s"] += time.perf_counter() - t0
        if ids is None:
            return [], False
        view = "forward" if y0 > half else "mirror" if y0 < half else None
        if view is None:
            return [], True
        out = []
        for c, i in zip(corners, ids.ravel()):
            kind = classify(self.marker, int(i))
            if kind == "unknown" and not self.keep_unknown:
                continue
            q = np.asarray(c, dtype=np.float64).reshape(4, 2).copy()
            if view == "mirror":
                q[:, 1] = half - q[:, 1] - 1
            out.append(Detection(view=view, marker=kind, id=int(i), corners_px=q, method="opencv", score=1.0))
        return out, True

    def detect(self, image) -> list[Detection]:
        """Detections of one frame (uint8 gray, or the RGB frame as djitellopy delivers it)."""
        t0 = time.perf_counter()
        to_gray(image, (self.camera.width, self.camera.height))  # validate before anything runs
        out, decoded = self._opencv(image)
        if not decoded:
            t1 = time.perf_counter()
            out = self.cra.detect(image)
            self.stats["cra_calls"] += 1
            self.stats["cra_time_s"] += time.perf_counter() - t1
        self.stats["frames"] += 1
        self.stats["time_s"] += time.perf_counter() - t0
        return out

    def best(self, detections: list[Detection], view: str | None = None) -> Detection | None:
        """The first nested-marker detection (their code uses the first decoded marker)."""
        c = [d for d in detections if d.marker in ("outer", "inner") and (view is None or d.view == view)]
        return c[0] if c else None
