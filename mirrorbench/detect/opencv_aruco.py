"""OpenCV ArUco detection (``cv2.aruco.ArucoDetector``, DICT_5X5_50) on each view of the frame.

Each view region (:mod:`mirrorbench.detect.regions`) is detected separately: the mirror view is
flipped top-to-bottom first (a mirror image of a non-symmetric marker does not decode), and the
corners are mapped back to frame pixels. The mapping keeps corner identity, so corner i is the
image of the printed marker's corner i (TL, TR, BR, BL) in both views, as the ground truth is.
"""

from __future__ import annotations

import threading
import time
from dataclasses import asdict, dataclass

import cv2
import numpy as np

from mirrorbench.detect.regions import ViewLayout, ViewRegion
from mirrorbench.detect.types import Detection, to_gray
from mirrorbench.config.tello import REFERENCE_WIDTH_PX  # the width pixel parameters are quoted for
from mirrorbench.errors import InputError
from mirrorbench.detect.refine import refine_quad_edges
from mirrorbench.markers.nested import CELLS, NestedMarker, aruco_dictionary

_REFINE = {
    "none": cv2.aruco.CORNER_REFINE_NONE,
    "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
    "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
    "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
}


@dataclass(frozen=True)
class ArucoParams:
    """Documented ``cv2.aruco.DetectorParameters`` choices (pixels are of a 960 px wide frame
    and scale with the frame width).

    - ``adaptive_win_min/max/step`` (px): adaptive-threshold window sizes tried, min..max by
      step. OpenCV's default (3, 23, 10) runs 3 thresholdings, each a full pass of candidate
      search; the default here is ONE window of 9 px: on the Table-1 renders
      (``experiments/table1.toml``, 272 frames at 0.7-4.2 m) it found as many markers as the
      earlier two windows (7, 23) -- 115 vs 114 of 192 frames with the marker in view, 113 vs
      112 of the 144 markers >= 40 px -- and on a synthetic sweep of 30-330 px markers, 3 gray
      levels, blur 0-2 px, 154 vs 155 of 180, at half the cost (``experiments/perf/detect_speed.py``).
    - ``fallback_win`` (px, 0 = none): where the main window decodes nothing in a region, one more
      pass with this window (before CRA). Each single window misses some markers the others get
      (a 42 px floor marker at 3.6 m: found with 5, 7, 13, 23, missed with 9 and 11); the fallback
      5 px window raised the Table-1 renders from 122 to 136 of 192 frames (119 -> 130 of the 144
      markers >= 40 px; the two windows 7 + 23 together: 119) and the synthetic sweep from 154 to
      164 of 180, for about 40 % more time on frames where nothing decodes.
    - ``adaptive_constant``: subtracted from the local mean before thresholding (OpenCV: 7).
    - ``min_perimeter_px``: smallest marker perimeter looked for. It is converted to OpenCV's
      ``minMarkerPerimeterRate`` relative to each region's larger side, so a crop (view region,
      tracking ROI) looks for the same absolute size as the full frame. 28.8 px = OpenCV's
      default rate 0.03 of 960 px (a 7 px square, 1 px per cell: the decoding limit).
    - ``max_perimeter_rate``: OpenCV's ``maxMarkerPerimeterRate`` (4 = the region's perimeter).
    - ``corner_refinement``: 'contour' (default; OpenCV fits a line to each side of the
      candidate's contour and intersects them), 'subpix' (``cornerSubPix`` on the gray image),
      'apriltag' or 'none'; the edge-line fit below runs after either. 'subpix' refines from the
      candidate polygon's vertices (``approxPolyDP`` at ``polygonal_approx_rate`` = 3 % of the
      perimeter), and on a near marker seen obliquely that polygon cuts the acute far corner: on
      renders with the camera 30 cm above the floor at 0.7-1.3 m one corner came out 13-20 px off
      in 17 of 57 frames (``experiments/outer_inner.toml``, strict corners 40/57 with 'subpix',
      53/57 with 'contour'); on the Table-1 renders 'contour' also found more (122 vs 115 of 192
      frames, 119 vs 113 of the 144 markers >= 40 px) with fewer false detections (8 vs 15).
      ``corner_refinement_win`` (px half-window cap) and ``relative_refinement_win`` (half-window
      as a fraction of the marker's cell, OpenCV >= 4.9), ``corner_refinement_max_iter``,
      ``corner_refinement_min_accuracy`` (px) apply to 'subpix': OpenCV's (5, 0.3) leaves ~1 px
      errors on small, foreshortened markers (cells of 3 px give a 1 px window); (3, 0.5) gave
      <= 0.6 px from 40 to 200 px sides on synthetic frames.
    - ``subpix_after_contour``: with 'contour', on quads the edge fit below does not refine
      (cells < 3 px), ``cornerSubPix`` (the window rule above, on the mean cell) from the
      contour's corners: the contour lies on the adaptive threshold's boundary, ~1.3 px inside
      the edge on foreshortened far markers (64-spp room renders at 3.8-4.2 m: max corner error
      1.25-1.47 px with 'contour' alone, 0.4-0.9 px with this). On larger quads the edge fit does
      better than cornerSubPix, which the thin quiet zone pulls outward (on the blurred 16-spp
      Table-1 renders cornerSubPix there cost 13 of 136 frames).
    - ``polygonal_approx_rate``: OpenCV's ``polygonalApproxAccuracyRate`` (its default 0.03):
      lower values keep acute corners but lose small markers (the inner one: 27 -> 1 of 55 in the
      top view at 0.015), so the default stays.
    - ``pre_blur_sigma`` (px, 0 = off): Gaussian blur of the view image before OpenCV (fewer noise
      contours, 3x faster candidate search at 1 px) -- it lost 3-7 of 115 frames on the Table-1
      renders, so it is off.
    - ``error_correction_rate``: fraction of the dictionary's correctable bits used (OpenCV 0.6).
    - ``edge_refine``: re-estimate the corners by fitting the border's four edges
      (:mod:`mirrorbench.detect.refine`) after ``cornerSubPix``, for markers with cells >= 3 px.
      ``cornerSubPix`` alone is pulled toward the quiet zone's outer edge when the quiet zone
      (0.49 cell) is thin: on rendered Table-1 frames (960x720, 64 spp) the mean of the max
      corner errors fell from 1.25 to 0.46 px, on synthetic frames from 0.51 to 0.18 px
      (``experiments/perf/detect_speed.py --rendered``).
    - ``use_aruco3``: OpenCV's ArUco3 mode (detect on a downscaled copy, refine at full
      resolution), with ``aruco3_min_side_canonical`` (px) and ``aruco3_min_length_ratio``.
    """

    dictionary: str = "DICT_5X5_50"
    adaptive_win_min: int = 9
    adaptive_win_max: int = 9
    adaptive_win_step: int = 10
    adaptive_constant: float = 7.0
    min_perimeter_px: float = 28.8
    max_perimeter_rate: float = 4.0
    corner_refinement: str = "contour"
    corner_refinement_win: int = 3
    relative_refinement_win: float = 0.5
    corner_refinement_max_iter: int = 30
    corner_refinement_min_accuracy: float = 0.05
    error_correction_rate: float = 0.6
    subpix_after_contour: bool = True
    pre_blur_sigma: float = 0.0
    fallback_win: int = 5
    polygonal_approx_rate: float = 0.03
    use_aruco3: bool = False
    aruco3_min_side_canonical: int = 32
    aruco3_min_length_ratio: float = 0.0
    edge_refine: bool = True

    def __post_init__(self):
        if self.corner_refinement not in _REFINE:
            raise InputError(f"ArucoParams.corner_refinement must be one of {sorted(_REFINE)}, "
                             f"got {self.corner_refinement!r}")
        if not 3 <= self.adaptive_win_min <= self.adaptive_win_max or self.adaptive_win_step < 1:
            raise InputError("ArucoParams: need 3 <= adaptive_win_min <= adaptive_win_max and step >= 1")
        if self.min_perimeter_px <= 0:
            raise InputError(f"ArucoParams.min_perimeter_px must be > 0, got {self.min_perimeter_px}")

    def opencv_parameters(self, region_max_side: int, scale: float = 1.0, min_perimeter_px: float | None = None,
                          max_perimeter_px: float | None = None) -> cv2.aruco.DetectorParameters:
        """``DetectorParameters`` for a region whose larger side is ``region_max_side`` px, in a
        frame ``scale`` = width / 960 times the reference width. ``min_perimeter_px`` /
        ``max_perimeter_px`` (frame pixels, not scaled) replace the perimeter bounds for one
        search (the nested-marker passes of :class:`FusedDetector`)."""
        p = cv2.aruco.DetectorParameters()
        p.adaptiveThreshWinSizeMin = int(self.adaptive_win_min)
        p.adaptiveThreshWinSizeMax = int(self.adaptive_win_max)
        p.adaptiveThreshWinSizeStep = int(self.adaptive_win_step)
        p.adaptiveThreshConstant = float(self.adaptive_constant)
        side = max(1, region_max_side)
        pmin = self.min_perimeter_px * scale if min_perimeter_px is None else float(min_perimeter_px)
        p.minMarkerPerimeterRate = float(min(4.0, pmin / side))
        p.maxMarkerPerimeterRate = float(self.max_perimeter_rate if max_perimeter_px is None
                                         else min(self.max_perimeter_rate, max_perimeter_px / side))
        p.cornerRefinementMethod = _REFINE[self.corner_refinement]
        p.cornerRefinementWinSize = int(self.corner_refinement_win)
        if hasattr(p, "relativeCornerRefinmentWinSize"):
            p.relativeCornerRefinmentWinSize = float(self.relative_refinement_win)
        p.cornerRefinementMaxIterations = int(self.corner_refinement_max_iter)
        p.cornerRefinementMinAccuracy = float(self.corner_refinement_min_accuracy)
        p.errorCorrectionRate = float(self.error_correction_rate)
        p.polygonalApproxAccuracyRate = float(self.polygonal_approx_rate)
        p.useAruco3Detection = bool(self.use_aruco3)
        p.minSideLengthCanonicalImg = int(self.aruco3_min_side_canonical)
        p.minMarkerLengthRatioOriginalImg = float(self.aruco3_min_length_ratio)
        return p

    def to_dict(self) -> dict:
        return asdict(self)


#: Below this cell size (px) the quiet zone (~1.5 px) is too thin to locate the border edge.
EDGE_REFINE_MIN_CELL_PX = 3.0


def edge_refinable(corners: np.ndarray, enabled: bool = True) -> bool:
    """Whether :func:`maybe_edge_refine` refines this quad (its smaller cell >= ``EDGE_REFINE_MIN_CELL_PX``)."""
    side = np.linalg.norm(np.roll(corners, -1, axis=0) - corners, axis=1)
    return bool(enabled and side.min() / CELLS >= EDGE_REFINE_MIN_CELL_PX)


def maybe_edge_refine(gray: np.ndarray, corners: np.ndarray, enabled: bool = True) -> np.ndarray:
    """Edge-fit refinement (frame pixels) for quads whose smaller cell is at least
    ``EDGE_REFINE_MIN_CELL_PX``."""
    if not edge_refinable(corners, enabled):
        return corners
    return refine_quad_edges(gray, corners)


def classify(marker: NestedMarker, marker_id: int | None) -> str:
    """'outer' / 'inner' / 'unknown' for a decoded ID of the nested marker."""
    if marker_id is None:
        return "unknown"
    if marker_id == marker.outer_id:
        return "outer"
    if marker.inner_id is not None and marker_id == marker.inner_id:
        return "inner"
    return "unknown"


class OpenCVArucoDetector:
    """ArUco detection per view (mirror view flipped), corners in frame pixels.

    Parameters
    ----------
    camera : CameraModel
        The frame's camera (size check and the view split).
    mirror_geometry : MirrorGeometry or None
        The mirror in the camera frame; None = no mirror (the whole frame is the forward view).
    marker : NestedMarker
        Which IDs are 'outer' / 'inner'.
    params : ArucoParams
    layout : ViewLayout, optional
        Reuse a precomputed layout (otherwise built from ``camera`` and ``mirror_geometry``).
    """

    def __init__(self, camera, mirror_geometry=None, marker: NestedMarker | None = None,
                 params: ArucoParams | None = None, layout: ViewLayout | None = None):
        self.camera = camera
        self.marker = marker or NestedMarker()
        self.params = params or ArucoParams()
        self.layout = layout or ViewLayout(camera, mirror_geometry)
        self.scale = camera.width / REFERENCE_WIDTH_PX
        self._dictionary = aruco_dictionary(self.params.dictionary)
        self._detectors: dict[tuple, cv2.aruco.ArucoDetector] = {}
        self._lock = threading.Lock()
        self.stats = {"calls": 0, "pixels": 0, "time_s": 0.0}

    def _detector(self, max_side: int, min_perimeter_px=None, max_perimeter_px=None,
                  window: int | None = None) -> cv2.aruco.ArucoDetector:
        # one detector per thread (views may be searched concurrently) and parameter set
        key = (threading.get_ident(), max_side,
               None if min_perimeter_px is None else round(float(min_perimeter_px), 1),
               None if max_perimeter_px is None else round(float(max_perimeter_px), 1), window)
        det = self._detectors.get(key)
        if det is None:
            p = self.params.opencv_parameters(max_side, self.scale, key[2], key[3])
            if window:
                p.adaptiveThreshWinSizeMin = p.adaptiveThreshWinSizeMax = int(window)
            det = cv2.aruco.ArucoDetector(self._dictionary, p)
            with self._lock:
                if len(self._detectors) > 64:  # tracking ROIs vary in size: keep the cache small
                    self._detectors.clear()
                self._detectors[key] = det
        return det

    def _subpix(self, gray: np.ndarray, corners: np.ndarray) -> np.ndarray:
        """``cv2.cornerSubPix`` from the contour-refined corners, OpenCV's window rule (half-window
        ``relative_refinement_win`` of the mean cell, at most ``corner_refinement_win``, at least
        1 px); a corner that moves by more than a cell keeps the contour's position."""
        p = self.params
        cell = float(np.linalg.norm(corners - np.roll(corners, -1, axis=0), axis=1).mean()) / CELLS
        win = int(max(1, min(p.corner_refinement_win, p.relative_refinement_win * cell)))
        pts = corners.astype(np.float32).reshape(-1, 1, 2).copy()
        crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, p.corner_refinement_max_iter,
                p.corner_refinement_min_accuracy)
        ref = cv2.cornerSubPix(gray, pts, (win, win), (-1, -1), crit).reshape(4, 2).astype(np.float64)
        ok = np.linalg.norm(ref - corners, axis=1) <= max(1.0, cell)
        return np.where(ok[:, None], ref, corners)

    def detect_region(self, gray: np.ndarray, region: ViewRegion, min_perimeter_px: float | None = None,
                      max_perimeter_px: float | None = None, image: np.ndarray | None = None,
                      window: int | None = None, fallback: bool = True, info: dict | None = None) -> list[Detection]:
        """Detect in one view region of a validated gray frame; corners in frame pixels.

        Keeps only quads whose centre lies on the region's side of the split. ``min_perimeter_px``
        / ``max_perimeter_px`` (frame pixels) bound the marker perimeter for this search only;
        ``image`` replaces the region's view image (same shape; e.g. masked), the refinement
        still runs on ``gray``; ``window`` replaces the adaptive-threshold windows by one;
        ``fallback``: run the ``fallback_win`` pass when nothing decoded but some candidate was
        rejected (a caller that schedules it itself passes False); ``info`` (a dict) receives
        ``rejected``: the number of candidates OpenCV found but could not decode.
        """
        h, w = region.shape
        if h < 8 or w < 8:
            return []
        img = region.crop(gray) if image is None else image
        t0 = time.perf_counter()
        if self.params.pre_blur_sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), self.params.pre_blur_sigma)
        corners, ids, rejected = self._detector(max(h, w), min_perimeter_px, max_perimeter_px, window).detectMarkers(img)
        if (ids is None or len(ids) == 0) and len(rejected) and fallback and window is None and self.params.fallback_win:
            corners, ids, rejected = self._detector(max(h, w), min_perimeter_px, max_perimeter_px,
                                                    self.params.fallback_win).detectMarkers(img)
        if info is not None:
            info["rejected"] = len(rejected)
        with self._lock:
            self.stats["time_s"] += time.perf_counter() - t0
            self.stats["calls"] += 1
            self.stats["pixels"] += h * w
        out = []
        if ids is None:
            return out
        for c, i in zip(corners, ids.ravel()):
            frame_c = region.to_frame(np.asarray(c, dtype=np.float64).reshape(4, 2))
            if not self.layout.owns(region.view, frame_c):
                continue
            if (self.params.corner_refinement == "contour" and self.params.subpix_after_contour
                    and not edge_refinable(frame_c, self.params.edge_refine)):
                frame_c = self._subpix(gray, frame_c)
            frame_c = maybe_edge_refine(gray, frame_c, self.params.edge_refine)
            out.append(Detection(view=region.view, marker=classify(self.marker, int(i)), id=int(i),
                                 corners_px=frame_c, method="opencv", score=1.0))
        return out

    def detect(self, image) -> list[Detection]:
        """All markers of the dictionary in both views of ``image`` (uint8 gray or BGR)."""
        gray = to_gray(image, (self.camera.width, self.camera.height))
        out = []
        for region in self.layout.regions:
            out.extend(self.detect_region(gray, region))
        return out
