"""The paper's coarse-to-fine detector: OpenCV ArUco first, CRA only where it failed, per view.

Priorities (Section 3.1), applied in each view (forward, mirror) separately:

1. one OpenCV ArUco call on the view region (one adaptive-threshold window); it finds the outer
   marker and, when resolved, the inner one in the same pass. Where no view found the marker, a
   second call with ``ArucoParams.fallback_win`` on the views where the first one rejected some
   candidate (found something marker-like it could not decode). The outer marker ranks before
   the inner one in the output;
2. the nested marker completed (``complete_nested``): OpenCV (>= 4.9) keeps only the INNERMOST
   of nested candidates, so a frame whose inner marker is a candidate loses the enclosing outer
   one (mirror view at 0.9 m: outer 124 px, inner 18 px). When only the inner decoded, the outer
   is looked for in a region of interest around where the inner predicts it (the inner's
   homography scaled by 7, grown by ``nested_margin``), with the perimeter bounds set to
   0.5-2 x the predicted outer perimeter so the inner is no candidate there; when only the outer
   decoded and the inner would be at least ``inner_min_side_px`` on a side, the inner is looked
   for around its predicted place (perimeter 0.5-2 x the inner's, so the outer is none), on a
   copy with the outer's cells around it painted white (two of them are black and touch its top
   corners). Each found marker is decoded from its own pattern and its corners refined on the
   real frame: the outer is reported whenever it is resolvable, and both when both are;
3. only when OpenCV found neither the outer nor the inner marker, CRA runs on the same
   region -- and, with ``single_marker`` (default: the rig has one landing marker), only when
   no view found it, so an empty view costs no CRA while the marker is decoded in the other
   (``use_cra``; ``use_cra=False`` is "OpenCV alone" of the paper's Table 1) and the
   best-scored CRA quad is reported as the outer marker (ID None unless its bits decoded). A CRA
   whose params say ``region='frame'`` (:meth:`CRAParams.authors`) runs once on the whole frame
   instead, when no view found the marker.

Tracking mode (``tracking=True``, one nested marker assumed): the frame is first searched only
in a region of interest around the last detection, in its view (the box grown by
``roi_margin`` of its size plus ``roi_pad_px``), with the same stages (the CRA binarized at the
whole view's Otsu level: the ROI's own histogram is mostly the marker); when the marker is
found there the rest of the frame is skipped, otherwise every view is searched in full. ``stats``
counts every call and its time per stage, so the saving is measurable
(``experiments/perf/detect_speed.py``).
"""

from __future__ import annotations

import dataclasses
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from mirrorbench.detect.cra import CRADetector, CRAParams
from mirrorbench.detect.opencv_aruco import (REFERENCE_WIDTH_PX, ArucoParams, OpenCVArucoDetector,
                                             maybe_edge_refine)
from mirrorbench.detect.regions import ViewLayout, ViewRegion
from mirrorbench.detect.types import Detection, to_gray
from mirrorbench.markers.nested import CELLS, NestedMarker

#: The inner-marker search keeps the image within this many inner cells of the predicted inner square.
INNER_MASK_CELLS = 0.3
_RANK = {("opencv", "outer"): 0, ("opencv", "inner"): 1, ("cra", "outer"): 2}
#: The inner marker's corners in units of its half side (TL, TR, BR, BL; y toward the printed bottom).
_UNIT = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])


def _empty_stats() -> dict:
    return {"frames": 0, "time_s": 0.0,
            "opencv_calls": 0, "opencv_time_s": 0.0, "opencv_pixels": 0,
            "nested_calls": 0, "nested_time_s": 0.0, "nested_found": {"outer": 0, "inner": 0},
            "cra_calls": 0, "cra_time_s": 0.0,
            "roi_searches": 0, "roi_hits": 0, "full_searches": 0,
            "found": {"opencv_outer": 0, "opencv_inner": 0, "cra_outer": 0}}


def refine_inner_corners(gray: np.ndarray, corners_px: np.ndarray, edge_refine: bool = True) -> np.ndarray:
    """Sub-pixel corners of an inner marker found on a masked copy: ``cv2.cornerSubPix`` on the
    real frame (half-window 2 px below 4 px cells, else 3; the outer's cells around the inner make
    its corners L- or X-junctions, which cornerSubPix locates), then the edge fit for cells >= 3 px.
    On renders at 0.6-1.0 m (inner 17-21 px) this took the error from 0.8-1.7 px to 0.3-0.8 px."""
    import cv2

    q = np.asarray(corners_px, np.float64).reshape(4, 2)
    cell = float(np.linalg.norm(q - np.roll(q, -1, axis=0), axis=1).min()) / CELLS
    win = 2 if cell < 4 else 3
    pts = q.astype(np.float32).reshape(-1, 1, 2).copy()
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 30, 0.01)
    ref = cv2.cornerSubPix(gray, pts, (win, win), (-1, -1), crit).reshape(4, 2).astype(np.float64)
    ok = np.linalg.norm(ref - q, axis=1) <= max(2.0, cell)
    q = np.where(ok[:, None], ref, q)
    return maybe_edge_refine(gray, q, edge_refine)


def nested_prediction(corners_px: np.ndarray, factor: float) -> np.ndarray | None:
    """(4, 2) pixels of a concentric square ``factor`` times the size of the quad ``corners_px``
    (TL TR BR BL), through the quad's homography (exact for a planar marker seen by a pinhole
    camera; factor CELLS: the outer marker from the inner one, 1 / CELLS the reverse)."""
    import cv2

    H = cv2.getPerspectiveTransform(_UNIT.astype(np.float32), np.asarray(corners_px, np.float32))
    p = cv2.perspectiveTransform((_UNIT * factor).reshape(-1, 1, 2), H).reshape(4, 2)
    return p if np.isfinite(p).all() else None


class FusedDetector:
    """Coarse-to-fine detector over both views.

    Parameters
    ----------
    camera : CameraModel
        Camera of the frames (size check, view split).
    mirror_geometry : MirrorGeometry or None
        The mirror in the camera frame (None: no mirror, the whole frame is the forward view).
    use_cra : bool
        Run CRA where OpenCV failed (False: OpenCV alone).
    tracking : bool
        Search a ROI around the last detection of each view first.
    marker : NestedMarker
        Outer/inner IDs.
    aruco_params, cra_params : ArucoParams, CRAParams
    keep_unknown : bool
        Also report decoded IDs that are not the nested marker's (as marker 'unknown').
    roi_margin, roi_pad_px : float
        Tracking ROI: the last quad's box grown by ``roi_margin`` x its larger side plus
        ``roi_pad_px`` (pixels of a 960 px wide frame, scaled with the width) on each side:
        room for the marker to move by a quarter of its size plus 16 px between frames (at
        30 fps a hovering or slowly approaching drone moves it a few pixels); a miss falls back
        to the full search.
    overlap_px : int
        How far each view region reaches past the split (see :mod:`mirrorbench.detect.regions`).
    single_marker : bool
        One nested marker in the scene: skip CRA in the other views once OpenCV found it in one.
    complete_nested : bool
        Look for the outer marker around a decoded inner one (and the inner inside a decoded
        outer one) when OpenCV returned only one of them (see the module notes).
    nested_margin : float
        The outer's search region: the predicted outer's box grown by this x its larger side.
    inner_min_side_px : float
        Smallest predicted inner side (pixels of a 960 px wide frame) worth an inner search
        (OpenCV needs about 2 px per cell: 14 px for 7 cells).
    threads : int
        Views searched concurrently (OpenCV releases the GIL): 2 searches the two views side by
        side, 1 one after the other. Results are the same either way.
    """

    def __init__(self, camera, mirror_geometry=None, use_cra: bool = True, tracking: bool = False,
                 marker: NestedMarker | None = None, aruco_params: ArucoParams | None = None,
                 cra_params: CRAParams | None = None, keep_unknown: bool = False,
                 roi_margin: float = 0.25, roi_pad_px: float = 16.0, overlap_px: int = 16,
                 single_marker: bool = True, complete_nested: bool = True, nested_margin: float = 0.3,
                 inner_min_side_px: float = 12.0, threads: int = 2):
        self.camera = camera
        self.mirror_geometry = mirror_geometry
        self.marker = marker or NestedMarker()
        self.use_cra = bool(use_cra)
        self.tracking = bool(tracking)
        self.keep_unknown = bool(keep_unknown)
        self.single_marker = bool(single_marker)
        self.roi_margin = float(roi_margin)
        self.roi_pad_px = float(roi_pad_px) * camera.width / REFERENCE_WIDTH_PX
        self.complete_nested = bool(complete_nested) and self.marker.inner_id is not None
        self.nested_margin = float(nested_margin)
        self.inner_min_side_px = float(inner_min_side_px) * camera.width / REFERENCE_WIDTH_PX
        self.layout = ViewLayout(camera, mirror_geometry, overlap_px=overlap_px)
        self.opencv = OpenCVArucoDetector(camera, marker=self.marker, params=aruco_params, layout=self.layout)
        # the inner marker inside a decoded outer one is small (2-3 px cells at 0.8-1.0 m on the
        # Table 1 rig): OpenCV's own small windows (3, 13) found it most often on renders; its
        # corners are refined afterwards on the real (unmasked) image (see _nested_search)
        self._inner_opencv = OpenCVArucoDetector(
            camera, marker=self.marker, layout=self.layout,
            params=dataclasses.replace(self.opencv.params, adaptive_win_min=3, adaptive_win_max=13,
                                       adaptive_win_step=10, corner_refinement="none", edge_refine=False))
        self.cra = CRADetector(camera, marker=self.marker, params=cra_params, layout=self.layout)
        self._last_view: str | None = None
        self._last_corners: np.ndarray | None = None
        self.threads = max(1, int(threads))
        self._pool: ThreadPoolExecutor | None = None
        self._lock = threading.Lock()
        self.stats = _empty_stats()

    def _add(self, **kv) -> None:
        """Add to ``stats`` (thread-safe: views may run concurrently)."""
        with self._lock:
            for k, v in kv.items():
                self.stats[k] += v

    def _map(self, fn, regions) -> list:
        """``[fn(r) for r in regions]``, the regions after the first on the worker threads."""
        regions = list(regions)
        if self.threads == 1 or len(regions) < 2:
            return [fn(r) for r in regions]
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=self.threads - 1, thread_name_prefix="mirrorbench-view")
        futures = [self._pool.submit(fn, r) for r in regions[1:]]
        first = fn(regions[0])
        return [first] + [f.result() for f in futures]

    def close(self) -> None:
        """Stop the worker threads (also at interpreter exit)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def reset(self) -> None:
        """Forget the tracking state and zero the counters."""
        self._last_view = self._last_corners = None
        self.stats = _empty_stats()

    # ------------------------------------------------------------------ stages
    def _opencv(self, gray, region: ViewRegion, fallback: bool = False, info: dict | None = None) -> list[Detection]:
        """OpenCV on a region (``fallback``: the ``fallback_win`` pass instead of the main one),
        then the nested marker completed; ``info['rejected']``: candidates OpenCV could not decode."""
        t0 = time.perf_counter()
        window = self.opencv.params.fallback_win if fallback else None
        if fallback and not window:
            return []
        dets = self.opencv.detect_region(gray, region, window=window, fallback=False, info=info)
        self._add(opencv_calls=1, opencv_time_s=time.perf_counter() - t0,
                  opencv_pixels=region.shape[0] * region.shape[1])
        dets = [d for d in dets if d.marker != "unknown" or self.keep_unknown]
        if self.complete_nested:
            dets = self._complete(gray, region.view, dets)
        return dets

    def _nested_search(self, gray, view: str, predicted: np.ndarray, want: str) -> Detection | None:
        """OpenCV on the part of ``view`` around a predicted quad, looking only for markers of
        0.5-2 x its perimeter; the ``want`` ('outer' | 'inner') detection nearest it, or None.

        For the inner marker the outer's cells around it are painted white first (outside the
        predicted inner square grown by ``INNER_MASK_CELLS`` of its cells): two of them are black
        and touch the inner's top corners, which merges its border with them in the threshold."""
        import cv2

        full = self.layout.region(view)
        lo, hi = predicted.min(axis=0), predicted.max(axis=0)
        if full is None or lo[0] < full.c0 or lo[1] < full.r0 or hi[0] > full.c1 - 1 or hi[1] > full.r1 - 1:
            return None  # not all of it inside the view: nothing to decode
        size = float((hi - lo).max())
        grow = (self.nested_margin if want == "outer" else 1.0) * size + 2.0
        roi = full.sub_region((lo[0] - grow, lo[1] - grow, hi[0] + grow, hi[1] + grow))
        per = float(np.linalg.norm(predicted - np.roll(predicted, -1, axis=0), axis=1).sum())
        t0 = time.perf_counter()
        if want == "outer":
            dets = self.opencv.detect_region(gray, roi, min_perimeter_px=0.5 * per, max_perimeter_px=2.0 * per)
        else:
            view_img = roi.crop(gray).astype(np.float32)
            q = roi.from_frame(predicted)
            c = q.mean(axis=0)
            q = c + (q - c) * (1.0 + 2.0 * INNER_MASK_CELLS / CELLS)
            mask = np.zeros(view_img.shape, np.uint8)
            cv2.fillConvexPoly(mask, np.rint(q * 16).astype(np.int32), 255, lineType=cv2.LINE_8, shift=4)
            if mask.any():
                view_img[mask == 0] = np.percentile(view_img[mask > 0], 90)
            dets = self._inner_opencv.detect_region(gray, roi, min_perimeter_px=0.5 * per, max_perimeter_px=2.0 * per,
                                                    image=np.clip(view_img, 0, 255).astype(np.uint8))
            for d in dets:
                d.corners_px = refine_inner_corners(gray, d.corners_px, self.opencv.params.edge_refine)
        self._add(nested_calls=1, nested_time_s=time.perf_counter() - t0, opencv_pixels=roi.shape[0] * roi.shape[1])
        side = per / 4.0
        c = [d for d in dets if d.marker == want
             and np.linalg.norm(d.centre_px - predicted.mean(axis=0)) < 0.25 * side]
        if not c:
            return None
        with self._lock:
            self.stats["nested_found"][want] += 1
        return c[0]

    def _complete(self, gray, view: str, dets: list[Detection]) -> list[Detection]:
        """Add the outer marker around a decoded inner one, or the inner inside a decoded outer."""
        kinds = {d.marker for d in dets}
        if "inner" in kinds and "outer" not in kinds:
            inner = next(d for d in dets if d.marker == "inner")
            pred = nested_prediction(inner.corners_px, CELLS)
            outer = None if pred is None else self._nested_search(gray, view, pred, "outer")
            return dets + [outer] if outer is not None else dets
        if "outer" in kinds and "inner" not in kinds:
            outer = next(d for d in dets if d.marker == "outer")
            pred = nested_prediction(outer.corners_px, 1.0 / CELLS)
            if pred is None:
                return dets
            sides = np.linalg.norm(pred - np.roll(pred, -1, axis=0), axis=1)
            if sides.min() < self.inner_min_side_px:
                return dets
            inner = self._nested_search(gray, view, pred, "inner")
            return dets + [inner] if inner is not None else dets
        return dets

    def _cra(self, gray, region: ViewRegion, threshold: float | None = None) -> list[Detection]:
        t0 = time.perf_counter()
        dets = self.cra.detect_region(gray, region, threshold)
        self._add(cra_calls=1, cra_time_s=time.perf_counter() - t0)
        return dets[:1]

    def _search(self, gray, region: ViewRegion, view_region: ViewRegion | None = None) -> list[Detection]:
        """The two-stage search in one region: OpenCV, then CRA only if OpenCV found no nested
        marker (binarized at ``view_region``'s Otsu level when the region is a part of it)."""
        info = {}
        dets = self._opencv(gray, region, info=info)
        if not any(d.marker in ("outer", "inner") for d in dets) and info.get("rejected"):
            dets = dets + self._opencv(gray, region, fallback=True)
        if any(d.marker in ("outer", "inner") for d in dets):
            return dets
        if self.use_cra and self.cra.params.region == "views":
            thr = None if view_region is None else self.cra.otsu_threshold(gray, view_region)
            return dets + self._cra(gray, region, thr)
        return dets

    def _roi(self, region: ViewRegion, corners: np.ndarray) -> ViewRegion:
        lo, hi = corners.min(axis=0), corners.max(axis=0)
        grow = self.roi_margin * float((hi - lo).max()) + self.roi_pad_px
        return region.sub_region((lo[0] - grow, lo[1] - grow, hi[0] + grow, hi[1] + grow))

    def _track(self, gray: np.ndarray) -> list[Detection]:
        region = self.layout.region(self._last_view)
        if region is None:
            return []
        self.stats["roi_searches"] += 1
        dets = self._search(gray, self._roi(region, self._last_corners), region)
        if any(d.marker in ("outer", "inner") for d in dets):
            self.stats["roi_hits"] += 1
            return dets
        return []

    def _full(self, gray: np.ndarray) -> list[Detection]:
        """OpenCV on every view; then CRA on the views where it failed (with ``single_marker``:
        only when no view found the nested marker; a whole-frame CRA only when none did)."""
        self.stats["full_searches"] += 1
        infos = {r.view: {} for r in self.layout.regions}
        per_view = dict(zip([r.view for r in self.layout.regions],
                            self._map(lambda r: self._opencv(gray, r, info=infos[r.view]), self.layout.regions)))
        found = {v for v, ds in per_view.items() if any(d.marker in ("outer", "inner") for d in ds)}
        if self.opencv.params.fallback_win and not (self.single_marker and found):
            # the second window only where the first found nothing but rejected some candidate
            # (something marker-like that did not decode; on the Table-1 renders 349 of 352 views
            # without a marker had none) and, with single_marker, only when no view found it
            todo = [r for r in self.layout.regions if r.view not in found and infos[r.view].get("rejected")]
            for r, ds in zip(todo, self._map(lambda r: self._opencv(gray, r, fallback=True), todo)):
                per_view[r.view] = per_view[r.view] + ds
            found = {v for v, ds in per_view.items() if any(d.marker in ("outer", "inner") for d in ds)}
        if self.use_cra and self.cra.params.region == "frame":
            if not found:
                t0 = time.perf_counter()
                for d in self.cra.detect_frame(gray)[:1]:
                    per_view[d.view] = per_view.get(d.view, []) + [d]
                self._add(cra_calls=1, cra_time_s=time.perf_counter() - t0)
        elif self.use_cra and not (self.single_marker and found):
            todo = [r for r in self.layout.regions if r.view not in found]
            for r, dets in zip(todo, self._map(lambda r: self._cra(gray, r), todo)):
                per_view[r.view] = per_view[r.view] + dets
        return [d for ds in per_view.values() for d in ds]

    def detect(self, image) -> list[Detection]:
        """Detections in both views of ``image`` (uint8 gray or BGR): mirror view first, then
        forward; in each view OpenCV outer, OpenCV inner, CRA."""
        t0 = time.perf_counter()
        gray = to_gray(image, (self.camera.width, self.camera.height))
        out: list[Detection] = []
        if self.tracking and self._last_view is not None:
            out = self._track(gray)
        if not out:
            out = self._full(gray)
        order = {r.view: k for k, r in enumerate(self.layout.regions)}
        out.sort(key=lambda d: (order.get(d.view, 9), _RANK.get((d.method, d.marker), 3)))
        best = self.best(out)
        if best is not None:
            self._last_view, self._last_corners = best.view, best.corners_px.copy()
            key = f"{best.method}_{best.marker}"
            self.stats["found"][key] = self.stats["found"].get(key, 0) + 1
        else:
            self._last_view = self._last_corners = None
        self.stats["frames"] += 1
        self.stats["time_s"] += time.perf_counter() - t0
        return out

    def best(self, detections: list[Detection], view: str | None = None) -> Detection | None:
        """The highest-priority nested-marker detection (optionally in one view)."""
        c = [d for d in detections if d.marker in ("outer", "inner") and (view is None or d.view == view)]
        return min(c, key=lambda d: (_RANK.get((d.method, d.marker), 3), -d.score)) if c else None
