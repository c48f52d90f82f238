"""The paper's contour recognition algorithm (CRA, Section 3.1): outer-marker quads without IDs.

The five steps, each threshold a named parameter of :class:`CRAParams` with the authors' value
as default (docs/facts.md, "Facts from the authors' public code"):

1. gray -> Otsu threshold, inverted (the black marker becomes foreground);
2. morphological close with a ``close_kernel_px`` square kernel (fills the white data cells of
   a small, blurred marker so it becomes one solid blob);
3. ``cv2.findContours`` (all contours, ``RETR_LIST``);
4. ``cv2.approxPolyDP`` with eps = ``approx_eps_frac`` x perimeter;
5. keep 4-vertex contours with area/perimeter in (``ap_ratio_min``, ``ap_ratio_max``), perimeter
   in (``perimeter_min_px``, ``perimeter_max_px``), bounding box strictly inside the image, and
   "diagonals of similar length" (``diagonal_test``):

   - ``'paper'`` (default, what the paper says): the two diagonals' lengths d1, d2 satisfy
     |d1 - d2| / max(d1, d2) <= ``diag_tol``;
   - ``'authors'`` (what their code runs): the edge vectors a = v0 - v1 and b = v3 - v2 of the
     approximated quad (two OPPOSITE edges), la = sqrt(|ax^2 - ay^2|), lb likewise, accepted when
     |la - lb| < ``authors_threshold_px`` (30 px at 960 px width: an absolute threshold).

Resolution: the pixel thresholds (perimeter, area/perimeter, kernel, the authors' 30 px) are
quoted for a 960 px wide frame and scale linearly with the frame width (perimeter and
area/perimeter are lengths).

Two code paths (:class:`CRAParams`):

- the default (``region='views'``): the five steps on each view region (the mirror view flipped,
  each with its own Otsu threshold), the area/perimeter and bounding-box tests on the
  approximated quad, then the project's additions below; the best-scored quads are reported;
- :meth:`CRAParams.authors`: the authors' whole code path (``region='frame'``): the five steps
  once on the WHOLE, unflipped frame (one Otsu threshold), a 3-channel frame converted as they
  convert the RGB frame djitellopy delivers (``gray_conversion='authors'``: ``COLOR_BGR2RGB``
  then ``COLOR_BGR2GRAY``; on an RGB array the two swaps cancel and the result is the standard
  luma 0.299 R + 0.587 G + 0.114 B), the tests on the RAW contour (``measure_on='contour'``:
  its area, its perimeter, its bounding box), their opposite-edge rule, the LAST passing contour
  in findContours order (``select='last'``, no ranking), the view decided from that quad's first
  vertex (row > H // 2: forward, < H // 2: mirror, = H // 2: neither, as in their code), its
  corners as approxPolyDP returns them (integer pixels, no refinement) put in order by their
  pose code's sort (``corner_order='authors'``, see :func:`authors_corner_order`), and none of
  the additions below.

Beyond the paper (documented additions of the default path, each can be switched off):

- ``approx_eps_fallback`` (off by default, e.g. ``(0.02, 0.03)``): when eps = 1 % leaves more
  than 4 vertices (a blurred marker's rounded corners give an octagon), retry with these;
- false-quad rejection (``verify``): the quad must be convex (``require_convex``), and its border
  ring (the outer cell ring, sampled through the quad's homography) must be darker than the
  quiet zone just outside by ``min_border_contrast`` (fraction of the gray range), else it is not
  a black-bordered marker; and its 5x5 data cells must not be uniform: their 10-90 % spread must
  reach ``min_interior_spread`` of that border contrast (rejects solid dark quads: shadows, boxes);
- corner refinement (``refine_corners``): the contour's vertices sit on boundary pixels of
  the closed binary image (up to ~2 px off); ``cv2.cornerSubPix`` on the gray image with a
  half-window of ``refine_win_frac`` of the shortest side's cell (3..6 px, as
  OpenCV's ``relativeCornerRefinmentWinSize``), then (``edge_refine``, cells >= 3 px) the
  edge-line fit of :mod:`mirrorbench.detect.refine`, as for OpenCV detections moves them to the sub-pixel corner;
- corner order (``corner_order='prior'``): CRA quads carry no ID. When the quad is large enough
  (>= ``decode_min_cell_px`` px per cell) its 5x5 bits are sampled and looked up in the
  dictionary: a match with the outer ID fixes the rotation (and a match with any OTHER ID rejects
  the quad). Otherwise the order comes from the rig's geometry prior: in the view image (the
  mirror view flipped) the printed top faces away from the drone, i.e. up in the image
  (``top_direction``), so TL is the corner whose top edge's outward normal is nearest
  ``top_direction``, and TL -> TR -> BR -> BL runs clockwise on screen.
"""

from __future__ import annotations

import threading
import time
from dataclasses import asdict, dataclass

import cv2
import numpy as np

from mirrorbench.detect.opencv_aruco import REFERENCE_WIDTH_PX, maybe_edge_refine
from mirrorbench.detect.regions import ViewLayout, ViewRegion
from mirrorbench.detect.types import Detection, to_gray
from mirrorbench.errors import InputError
from mirrorbench.markers.nested import CELLS, NestedMarker, aruco_dictionary


_CHOICES = {
    "diagonal_test": ("paper", "authors"),
    "region": ("views", "frame"),
    "gray_conversion": ("bgr", "authors"),
    "measure_on": ("approx", "contour"),
    "select": ("best", "last"),
    "corner_order": ("prior", "authors"),
}


@dataclass(frozen=True)
class CRAParams:
    """CRA thresholds and code-path switches (pixels of a 960 px wide frame; see the module notes).

    The default is the paper's rule with the project's additions; :meth:`authors` is the authors'
    code path exactly.
    """

    close_kernel_px: int = 4
    approx_eps_frac: float = 0.01
    approx_eps_fallback: tuple = ()
    ap_ratio_min: float = 5.0
    ap_ratio_max: float = 50.0
    perimeter_min_px: float = 100.0
    perimeter_max_px: float = 1000.0
    diagonal_test: str = "paper"
    diag_tol: float = 0.2
    authors_threshold_px: float = 30.0
    # code path
    region: str = "views"
    gray_conversion: str = "bgr"
    measure_on: str = "approx"
    select: str = "best"
    corner_order: str = "prior"
    # additions (see module notes)
    require_convex: bool = True
    verify: bool = True
    min_border_contrast: float = 0.15
    min_interior_spread: float = 0.2
    decode_min_cell_px: float = 3.0
    max_correction_rate: float = 0.6
    top_direction: tuple = (0.0, -1.0)
    max_candidates: int = 8
    refine_corners: bool = True
    refine_win_frac: float = 0.3
    edge_refine: bool = True

    def __post_init__(self):
        for name, allowed in _CHOICES.items():
            if getattr(self, name) not in allowed:
                raise InputError(f"CRAParams.{name} must be one of {allowed}, got {getattr(self, name)!r}")
        if self.close_kernel_px < 1:
            raise InputError(f"CRAParams.close_kernel_px must be >= 1, got {self.close_kernel_px}")
        if not (0 < self.perimeter_min_px < self.perimeter_max_px):
            raise InputError("CRAParams: need 0 < perimeter_min_px < perimeter_max_px")
        if not self.authors_threshold_px > 0:
            raise InputError(f"CRAParams.authors_threshold_px must be > 0, got {self.authors_threshold_px}")
        if self.max_candidates < 1:
            raise InputError(f"CRAParams.max_candidates must be >= 1, got {self.max_candidates}")

    @classmethod
    def authors(cls, **overrides) -> "CRAParams":
        """The authors' CRA code path as their code runs it (docs/facts.md): whole unflipped frame,
        their colour conversion, raw-contour tests, their opposite-edge rule with the absolute
        30 px threshold, the last passing contour, the view from its first vertex, their corner
        sort, no refinement and no extra rejection. ``overrides`` replace single fields."""
        base = dict(region="frame", gray_conversion="authors", measure_on="contour",
                    diagonal_test="authors", authors_threshold_px=30.0, select="last",
                    corner_order="authors", require_convex=False, verify=False,
                    refine_corners=False, edge_refine=False, approx_eps_fallback=(),
                    max_candidates=1)
        base.update(overrides)
        return cls(**base)

    def to_dict(self) -> dict:
        return asdict(self)


def _quad_perimeter(q: np.ndarray) -> float:
    return float(np.linalg.norm(q - np.roll(q, -1, axis=0), axis=1).sum())


def diagonal_ok(quad: np.ndarray, params: CRAParams, scale: float = 1.0) -> bool:
    """The 'diagonals of similar length' test on a (4, 2) quad in approxPolyDP's vertex order.

    ``'paper'``: |d1 - d2| <= ``diag_tol`` x max(d1, d2) for the diagonals v0-v2, v1-v3.
    ``'authors'``: a = v0 - v1, b = v3 - v2 (opposite edges), sqrt(|ax^2 - ay^2|) and
    sqrt(|bx^2 - by^2|) differ by less than ``authors_threshold_px`` x ``scale`` pixels.
    """
    q = np.asarray(quad, dtype=np.float64).reshape(4, 2)
    if params.diagonal_test == "paper":
        d1 = np.linalg.norm(q[2] - q[0])
        d2 = np.linalg.norm(q[3] - q[1])
        return bool(abs(d1 - d2) <= params.diag_tol * max(d1, d2, 1e-9))
    a = q[0] - q[1]
    b = q[3] - q[2]
    la = np.sqrt(abs(a[0] ** 2 - a[1] ** 2))
    lb = np.sqrt(abs(b[0] ** 2 - b[1] ** 2))
    return bool(abs(la - lb) < params.authors_threshold_px * scale)


def authors_corner_order(quad: np.ndarray, view: str) -> np.ndarray:
    """The authors' corner sort for an ID-less quad (their pose code), frame pixels (4, 2).

    Forward view: the two vertices with the smallest row first, by column ascending, then the
    other two by column descending. Mirror view (the unflipped frame): the same with the two
    LARGEST rows first. For a floor marker whose printed top faces away from the drone this is
    TL, TR, BR, BL of the printed marker in both views (sorts are stable).
    """
    q = np.asarray(quad, dtype=np.float64).reshape(4, 2)
    key = q[:, 1] if view == "forward" else -q[:, 1]
    q = q[np.argsort(key, kind="stable")]
    first = q[:2][np.argsort(q[:2, 0], kind="stable")]
    last = q[2:][np.argsort(-q[2:, 0], kind="stable")]
    return np.concatenate([first, last])


def gray_for(image, params: CRAParams, expected_size=None, source: str = "image") -> np.ndarray:
    """Validated uint8 gray frame for CRA: ``'bgr'`` converts a 3-channel frame as BGR;
    ``'authors'`` applies ``COLOR_BGR2RGB`` then ``COLOR_BGR2GRAY`` to the array as given (the
    authors' two calls on the RGB frame djitellopy delivers). Gray frames pass unchanged."""
    if (params.gray_conversion == "authors" and isinstance(image, np.ndarray) and image.ndim == 3
            and image.shape[2] in (3, 4) and image.dtype == np.uint8):
        swapped = cv2.cvtColor(np.ascontiguousarray(image[:, :, :3]), cv2.COLOR_BGR2RGB)
        image = cv2.cvtColor(swapped, cv2.COLOR_BGR2GRAY)
    return to_gray(image, expected_size, source)


def order_clockwise(quad: np.ndarray) -> np.ndarray:
    """Reorder (4, 2) vertices to run clockwise on screen (image y down)."""
    c = quad.mean(axis=0)
    ang = np.arctan2(quad[:, 1] - c[1], quad[:, 0] - c[0])
    return quad[np.argsort(ang)]  # increasing atan2 with y down = clockwise on screen


def rotate_to_top(quad_cw: np.ndarray, top_direction=(0.0, -1.0)) -> np.ndarray:
    """Roll a clockwise quad so vertex 0 is TL: edge 0->1 is the one facing ``top_direction``."""
    c = quad_cw.mean(axis=0)
    t = np.asarray(top_direction, dtype=float)
    t = t / np.linalg.norm(t)
    mids = 0.5 * (quad_cw + np.roll(quad_cw, -1, axis=0)) - c
    k = int(np.argmax(mids @ t))
    return np.roll(quad_cw, -k, axis=0)


class CRADetector:
    """The contour recognition algorithm: outer-marker quads without IDs.

    Default (``params.region='views'``): on each view (mirror view flipped). With
    ``CRAParams.authors()`` (``region='frame'``): once on the whole unflipped frame, as the
    authors' code runs it (see the module notes).

    Parameters
    ----------
    camera, mirror_geometry, marker, layout : as :class:`OpenCVArucoDetector`.
    params : CRAParams
    """

    def __init__(self, camera, mirror_geometry=None, marker: NestedMarker | None = None,
                 params: CRAParams | None = None, layout: ViewLayout | None = None):
        self.camera = camera
        self.marker = marker or NestedMarker()
        self.params = params or CRAParams()
        self.layout = layout or ViewLayout(camera, mirror_geometry)
        self.scale = camera.width / REFERENCE_WIDTH_PX
        self._dictionary = aruco_dictionary(self.marker.dictionary)
        k = max(1, int(round(self.params.close_kernel_px * self.scale)))
        self._kernel = np.ones((k, k), np.uint8)
        self._lock = threading.Lock()
        self.stats = {"calls": 0, "contours": 0, "quads": 0, "time_s": 0.0}

    def _count(self, **kv) -> None:
        with self._lock:
            for k, v in kv.items():
                self.stats[k] += v

    # ------------------------------------------------------------------ steps 1-5
    def _contours(self, img: np.ndarray, threshold: float | None = None):
        """Steps 1-3: Otsu (inverted; or the given gray ``threshold``), close,
        ``findContours(RETR_LIST, CHAIN_APPROX_SIMPLE)``."""
        if threshold is None:
            _, binary = cv2.threshold(img, 0, 255, cv2.THRESH_BINARY_INV | cv2.THRESH_OTSU)
        else:
            _, binary = cv2.threshold(img, float(threshold), 255, cv2.THRESH_BINARY_INV)
        closed = cv2.morphologyEx(binary, cv2.MORPH_CLOSE, self._kernel)
        contours, _ = cv2.findContours(closed, cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE)
        return contours

    def _approx(self, c, per: float):
        p = self.params
        for eps in (p.approx_eps_frac,) + tuple(p.approx_eps_fallback):
            approx = cv2.approxPolyDP(c, eps * per, True)
            if len(approx) <= 4:
                break
        return approx

    def _stage(self, c, approx, per: float, shape) -> str:
        """Which of step 5's tests a contour with ``approx`` (4 vertices) fails first, or 'pass'."""
        p, s = self.params, self.scale
        h, w = shape
        pmin, pmax = p.perimeter_min_px * s, p.perimeter_max_px * s
        rmin, rmax = p.ap_ratio_min * s, p.ap_ratio_max * s
        raw = p.measure_on == "contour"
        shape_c = c if raw else approx
        per_s = per if raw else cv2.arcLength(approx, True)
        if not pmin < per_s < pmax:
            return "perimeter"
        if not rmin < cv2.contourArea(shape_c) / per_s < rmax:
            return "area/perimeter"
        x, y, bw, bh = cv2.boundingRect(shape_c)
        if x <= 0 or y <= 0 or x + bw >= w or y + bh >= h:
            return "bounding box"
        if p.require_convex and not cv2.isContourConvex(approx):
            return "convex"
        if not diagonal_ok(approx.reshape(4, 2), p, s):
            return "diagonals"
        return "pass"

    def candidate_quads(self, img: np.ndarray, threshold: float | None = None) -> list[np.ndarray]:
        """The paper's five steps on a gray image: (4, 2) float quads (approxPolyDP's vertices, in
        its order) passing step 5's filter, in findContours order. ``threshold``: binarize at
        this gray level instead of the image's own Otsu threshold."""
        p, s = self.params, self.scale
        contours = self._contours(img, threshold)
        self._count(contours=len(contours))
        pmin, pmax = p.perimeter_min_px * s, p.perimeter_max_px * s
        out = []
        for c in contours:
            if len(c) < 4:
                continue
            per = cv2.arcLength(c, True)
            if not pmin < per < pmax:  # the raw perimeter bounds both variants' perimeters
                continue
            approx = self._approx(c, per)
            if len(approx) != 4 or self._stage(c, approx, per, img.shape) != "pass":
                continue
            out.append(approx.reshape(4, 2).astype(np.float64))
        self._count(quads=len(out))
        return out

    def contour_census(self, image, quad_px: np.ndarray, view: str) -> dict:
        """What this CRA makes of a marker whose outer corners are ``quad_px`` (frame pixels, e.g.
        the ground truth) in ``view``: the contour that outlines it in the binarization this CRA
        uses (the whole frame, or the view image), its approxPolyDP vertex count and the first
        step-5 test it fails (``stage``: 'pass', 'vertices', 'perimeter', 'area/perimeter',
        'bounding box', 'convex', 'diagonals', or 'no contour' when no contour's bounding box
        is within max(3 px, 15 % of the side) of the marker's). A diagnostic: detection never
        sees the ground truth."""
        gray = gray_for(image, self.params, (self.camera.width, self.camera.height))
        q = np.asarray(quad_px, dtype=np.float64).reshape(4, 2)
        if self.params.region == "frame":
            img = gray
        else:
            region = self.layout.region(view)
            if region is None:
                return {"vertices": -1, "stage": "no contour"}
            img = np.ascontiguousarray(region.crop(gray))
            q = region.from_frame(q)
        lo, hi = q.min(axis=0), q.max(axis=0)
        side = float(np.linalg.norm(q - np.roll(q, -1, axis=0), axis=1).mean())
        tol = max(3.0, 0.15 * side)
        best, best_d = None, np.inf
        for c in self._contours(img):
            x, y, bw, bh = cv2.boundingRect(c)
            d = max(abs(x - lo[0]), abs(y - lo[1]), abs(x + bw - 1 - hi[0]), abs(y + bh - 1 - hi[1]))
            if d <= tol and d < best_d:
                best, best_d = c, d
        if best is None:
            return {"vertices": -1, "stage": "no contour"}
        per = cv2.arcLength(best, True)
        approx = self._approx(best, per)
        if len(approx) != 4:
            return {"vertices": int(len(approx)), "stage": "vertices"}
        return {"vertices": 4, "stage": self._stage(best, approx, per, img.shape)}

    # ------------------------------------------------------------------ verification and order
    def _cells(self, img: np.ndarray, quad_cw: np.ndarray, px: int = 6) -> np.ndarray:
        """Mean gray of each of the 9x9 cells (7x7 marker + the quiet-zone ring) of a quad."""
        n = CELLS + 2
        src = quad_cw.astype(np.float32)
        a, b = px - 0.5, px * (CELLS + 1) - 0.5
        dst = np.array([[a, a], [b, a], [b, b], [a, b]], np.float32)
        H = cv2.getPerspectiveTransform(src, dst)
        warped = cv2.warpPerspective(img, H, (n * px, n * px), flags=cv2.INTER_LINEAR,
                                     borderMode=cv2.BORDER_REPLICATE).astype(np.float32)
        m = px // 4  # ignore cell margins (blur across cell edges)
        cells = warped.reshape(n, px, n, px)[:, m:px - m, :, m:px - m].mean(axis=(1, 3))
        return cells

    def verify_and_order(self, img: np.ndarray, quad: np.ndarray) -> tuple[np.ndarray, int | None, float] | None:
        """(ordered quad TL TR BR BL in view-image px, decoded id or None, score) or None if rejected."""
        p = self.params
        q = order_clockwise(quad)
        cells = self._cells(img, q)
        ring_out = np.concatenate([cells[0, :], cells[-1, :], cells[1:-1, 0], cells[1:-1, -1]])
        ring_in = np.concatenate([cells[1, 1:-1], cells[-2, 1:-1], cells[2:-2, 1], cells[2:-2, -2]])
        contrast = (np.median(ring_out) - np.median(ring_in)) / 255.0
        if contrast < p.min_border_contrast:
            return None
        data = cells[2:-2, 2:-2]
        spread = (np.percentile(data, 90) - np.percentile(data, 10)) / 255.0
        if spread < p.min_interior_spread * contrast:
            return None  # a uniformly dark quad (shadow, box face), not a marker's bit pattern
        side = _quad_perimeter(q) / 4.0
        if side / CELLS >= p.decode_min_cell_px:
            thr = 0.5 * (np.median(ring_out) + np.median(ring_in))
            bits = (data > thr).astype(np.uint8)
            ok, idx, rot = self._dictionary.identify(bits, p.max_correction_rate)
            if ok:
                if idx != self.marker.outer_id:
                    return None  # a different marker (or a mirrored one): not ours
                # identify(): rotation r means the bits are the dictionary's rotated r times
                # clockwise; the printed TL sits at vertex r of the clockwise quad.
                return np.roll(q, int(rot), axis=0), int(idx), 1.0 + float(contrast)
        return rotate_to_top(q, p.top_direction), None, float(contrast)

    def _refine(self, img: np.ndarray, quad: np.ndarray) -> np.ndarray:
        cell = float(np.linalg.norm(quad - np.roll(quad, -1, axis=0), axis=1).min()) / CELLS
        win = int(np.clip(round(self.params.refine_win_frac * cell), 3, 6))
        pts = quad.astype(np.float32).reshape(-1, 1, 2).copy()
        crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 30, 0.01)
        refined = cv2.cornerSubPix(img, pts, (win, win), (-1, -1), crit).reshape(4, 2).astype(np.float64)
        # keep the refinement only where it stayed near the contour corner
        moved = np.linalg.norm(refined - quad, axis=1) <= max(3.0, 0.75 * cell)
        return np.where(moved[:, None], refined, quad)

    def _finish(self, gray: np.ndarray, img, region: ViewRegion, quad: np.ndarray,
                check_owner: bool = True) -> Detection | None:
        """Refine, verify and order one candidate quad of ``region``'s view image ``img`` (a
        callable returning it, built on first use); None when rejected."""
        p = self.params
        idx, score = None, 0.0
        if p.refine_corners or p.verify:
            view_img = img()
            if p.refine_corners:
                quad = self._refine(view_img, quad)
            if p.verify:
                res = self.verify_and_order(view_img, quad)
                if res is None:
                    return None
                quad, idx, score = res
        if not p.verify and p.corner_order == "prior":
            quad = rotate_to_top(order_clockwise(quad), p.top_direction)
        frame_q = region.to_frame(quad)
        if check_owner and not self.layout.owns(region.view, frame_q):
            return None
        if p.refine_corners:
            frame_q = maybe_edge_refine(gray, frame_q, p.edge_refine)
        if p.corner_order == "authors":
            frame_q = authors_corner_order(frame_q, region.view)
        return Detection(view=region.view, marker="outer", id=idx, corners_px=frame_q, method="cra",
                         score=score)

    # ------------------------------------------------------------------ detection
    def otsu_threshold(self, gray: np.ndarray, region: ViewRegion) -> float:
        """Otsu's gray threshold of a region of the frame (step 1's level)."""
        t, _ = cv2.threshold(np.ascontiguousarray(region.crop(gray)), 0, 255,
                             cv2.THRESH_BINARY_INV | cv2.THRESH_OTSU)
        return float(t)

    def detect_region(self, gray: np.ndarray, region: ViewRegion, threshold: float | None = None) -> list[Detection]:
        """CRA in one view region of a validated gray frame (the view image's own Otsu
        threshold, or ``threshold``: e.g. the whole view's level for a tracking ROI, whose own
        histogram is mostly the marker and its quiet zone); best-scored quads first
        (``select='last'``: the last passing one only)."""
        h, w = region.shape
        if h < 8 or w < 8:
            return []
        img = np.ascontiguousarray(region.crop(gray))
        t0 = time.perf_counter()
        quads = self.candidate_quads(img, threshold)
        if self.params.select == "last":
            quads = quads[-1:]
        found = [d for d in (self._finish(gray, lambda: img, region, q) for q in quads) if d is not None]
        found = _drop_duplicates(found)
        if self.params.select == "best":
            found.sort(key=lambda d: -d.score)
        self._count(time_s=time.perf_counter() - t0, calls=1)
        return found[: self.params.max_candidates]

    def detect_frame(self, gray: np.ndarray) -> list[Detection]:
        """CRA once on the whole unflipped frame (``region='frame'``, the authors' way): one Otsu
        threshold; a quad's view is decided from its first vertex's row against H // 2."""
        t0 = time.perf_counter()
        half = gray.shape[0] // 2
        quads = self.candidate_quads(gray)
        if self.params.select == "last":
            quads = quads[-1:]
        found = []
        for q in quads:
            y0 = q[0, 1]
            view = "forward" if y0 > half else "mirror" if y0 < half else None
            region = self.layout.region(view) if view else None
            if region is None:
                continue  # the first vertex on row H // 2 (their code takes neither branch), or no such view
            crop = []

            def img(region=region, crop=crop):
                if not crop:
                    crop.append(np.ascontiguousarray(region.crop(gray)))
                return crop[0]

            d = self._finish(gray, img, region, region.from_frame(q), check_owner=False)
            if d is not None:
                found.append(d)
        if self.params.select == "best":
            found = sorted(_drop_duplicates(found), key=lambda d: -d.score)
        self._count(time_s=time.perf_counter() - t0, calls=1)
        return found[: self.params.max_candidates]

    def detect(self, image) -> list[Detection]:
        """CRA quads of ``image`` (uint8 gray, or 3-channel converted per ``gray_conversion``):
        per view, or on the whole frame with ``region='frame'``."""
        gray = gray_for(image, self.params, (self.camera.width, self.camera.height))
        if self.params.region == "frame":
            return self.detect_frame(gray)
        out = []
        for region in self.layout.regions:
            out.extend(self.detect_region(gray, region))
        return out


def _drop_duplicates(dets: list[Detection], tol_frac: float = 0.1) -> list[Detection]:
    """Contours of both sides of one border (RETR_LIST) give near-identical quads: keep one."""
    keep: list[Detection] = []
    for d in sorted(dets, key=lambda d: -d.score):
        side = d.perimeter_px / 4.0
        if any(np.linalg.norm(d.centre_px - k.centre_px) < tol_frac * side
               and abs(d.perimeter_px - k.perimeter_px) < 2 * tol_frac * d.perimeter_px for k in keep):
            continue
        keep.append(d)
    return keep
