"""The authors' detection path ("OpenCV + CRA (authors)") against an independent transcription.

``authors_cra_from_design`` below is written from the text of DESIGN.md ("Their contour
recognition (CRA), exactly as their code runs it"), not from ``mirrorbench.detect``: the preset
``CRAParams.authors()`` must find a quad exactly where it does. Frames: synthetic
(``mirrorbench.detect.synthetic``: the warp's corners are the ground truth), in colour so that
the colour conversion matters.
"""

import math

import cv2
import numpy as np
import pytest

from mirrorbench.detect import CRADetector, CRAParams, FusedDetector, OpenCVArucoDetector
from mirrorbench.detect.authors import AuthorsDetector
from mirrorbench.detect.cra import authors_corner_order, gray_for
from mirrorbench.detect.synthetic import background, paste_marker, square_corners_px
from mirrorbench.markers.nested import CELLS, NestedMarker
from mirrorbench.optics import CameraModel, CameraMount, MirrorModel


def authors_cra_from_design(rgb):
    """DESIGN.md's facts, step by step: (quad (4, 2) in approxPolyDP order, view) or (None, None)."""
    img = cv2.cvtColor(rgb, cv2.COLOR_BGR2RGB)                 # their first conversion ...
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)               # ... then BGR2GRAY
    _, binary = cv2.threshold(gray, 0, 255, cv2.THRESH_BINARY_INV + cv2.THRESH_OTSU)
    closed = cv2.morphologyEx(binary, cv2.MORPH_CLOSE, np.ones((4, 4), np.uint8), iterations=1)
    contours, _ = cv2.findContours(closed, cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE)
    H, W = gray.shape
    last = None
    for contour in contours:
        perimeter = cv2.arcLength(contour, True)
        approx = cv2.approxPolyDP(contour, 0.01 * perimeter, True)
        if len(approx) != 4:
            continue
        area = cv2.contourArea(contour)                        # the RAW contour's area ...
        x, y, w, h = cv2.boundingRect(contour)                 # ... and bounding box
        if not (5 < area / perimeter < 50 and 100 < perimeter < 1000):
            continue
        if not (x > 0 and y > 0 and x + w < W and y + h < H):
            continue
        v = approx.reshape(4, 2).astype(float)
        a, b = v[0] - v[1], v[3] - v[2]                        # two opposite edges
        la, lb = math.sqrt(abs(a[0] ** 2 - a[1] ** 2)), math.sqrt(abs(b[0] ** 2 - b[1] ** 2))
        if abs(la - lb) < 30:                                  # absolute 30 px
            last = v                                           # the LAST passing contour wins
    if last is None:
        return None, None
    if last[0, 1] > H // 2:
        return last, "forward"
    if last[0, 1] < H // 2:
        return last, "mirror"
    return None, None


@pytest.fixture(scope="module")
def rig():
    return CameraModel.tello(), MirrorModel().geometry(CameraMount())


def _tinted(gray, rgb_gain=(1.15, 1.0, 0.7)):
    """An RGB frame (channel 0 = red) from a gray one: a warm tint, so red and blue differ."""
    g = gray.astype(np.float32)
    return np.clip(np.stack([g * k for k in rgb_gain], axis=2), 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def sweep():
    return _synthetic_sweep()


def _synthetic_sweep():
    """(name, rgb) frames: far, blurred floor markers in both halves (the mirror half reflected),
    marker-free frames with dark boxes, and frames with both."""
    rng = np.random.default_rng(11)
    floor = background(level=200, noise=3, gradient=5)
    out = []
    for side in (50, 70, 95, 130):
        for fs in (0.2, 0.35, 0.6):
            for blur in (0.6, 1.1):
                mirrored = bool(rng.integers(2))
                cy = 180 if mirrored else 540
                c = square_corners_px((480 + rng.uniform(-250, 250), cy + rng.uniform(-60, 60)), side, fs,
                                      mirrored=mirrored, rotation_deg=rng.uniform(-12, 12))
                out.append((f"marker {side} {fs} {blur}", cv2.GaussianBlur(paste_marker(floor, c, supersample=2),
                                                                          (0, 0), blur)))
    for s in range(8):
        img = background(level=200, noise=3, gradient=5, seed=s + 1)
        for _ in range(5):
            x, y = rng.uniform(60, 860), rng.uniform(40, 640)
            w, h = rng.uniform(40, 160), rng.uniform(10, 80)
            cv2.rectangle(img, (int(x), int(y)), (int(x + w), int(y + h)), int(rng.uniform(10, 90)), -1)
        if s % 2:
            img = paste_marker(img, square_corners_px((480, 560 if s % 4 == 1 else 170), 90, 0.4,
                                                       mirrored=s % 4 != 1))
        out.append((f"boxes {s}", img))
    return [(n, _tinted(g)) for n, g in out]


def _same_quad(a, b, tol=1.0):
    """Every vertex of ``a`` within ``tol`` px of a distinct vertex of ``b`` (order-free)."""
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    return all(sorted(d[i])[0] <= tol for i in range(4)) and len({int(np.argmin(d[i])) for i in range(4)}) == 4


def test_authors_preset_matches_the_design_transcription_on_the_synthetic_sweep(rig, sweep):
    cam, geom = rig
    det = CRADetector(cam, geom, params=CRAParams.authors())
    found = {"forward": 0, "mirror": 0}
    for name, rgb in sweep:
        quad, view = authors_cra_from_design(rgb)
        dets = det.detect(rgb)
        if quad is None:
            assert dets == [], name
            continue
        assert len(dets) == 1, name
        d = dets[0]
        assert d.view == view and d.method == "cra" and d.marker == "outer" and d.id is None, name
        assert _same_quad(quad, d.corners_px), (name, quad, d.corners_px)
        # exactly their vertices (integer pixels, no refinement), in their pose code's order
        assert np.array_equal(d.corners_px, authors_corner_order(quad, view)), name
        found[view] += 1
    # the sweep exercises both views (the test cannot pass on empty results)
    assert found["forward"] >= 4 and found["mirror"] >= 4, found


def test_authors_cra_passes_dark_boxes_that_the_project_cra_rejects(rig, sweep):
    cam, geom = rig
    authors = CRADetector(cam, geom, params=CRAParams.authors())
    ours = CRADetector(cam, geom)
    boxes = {"authors": 0, "ours": 0}
    for name, rgb in sweep:
        if name.startswith("boxes") and int(name.split()[1]) % 2 == 0:  # marker-free frames
            boxes["authors"] += len(authors.detect(rgb))
            boxes["ours"] += len(ours.detect(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)))
    assert boxes["authors"] >= 2 and boxes["ours"] == 0, boxes


def test_authors_colour_conversion_is_the_luma_of_an_rgb_frame():
    rng = np.random.default_rng(2)
    rgb = rng.integers(0, 256, (6, 7, 3), dtype=np.uint8)
    r, g, b = (rgb[..., k].astype(float) for k in range(3))
    luma = 0.299 * r + 0.587 * g + 0.114 * b            # ITU-R BT.601, written out
    ours = gray_for(rgb, CRAParams.authors())
    assert np.abs(ours - luma).max() <= 1.0
    # the ArUco branch of their loop takes BGR2GRAY of the same RGB array: red and blue swapped
    swapped = 0.114 * r + 0.587 * g + 0.299 * b
    assert np.abs(cv2.cvtColor(rgb, cv2.COLOR_BGR2GRAY) - swapped).max() <= 1.0
    # a gray frame passes unchanged
    gray = rgb[..., 1].copy()
    assert np.array_equal(gray_for(gray, CRAParams.authors()), gray)


def test_authors_corner_order_is_printed_order_for_floor_markers():
    fwd = square_corners_px((480, 550), 100, 0.4, rotation_deg=6)
    mir = square_corners_px((480, 150), 100, 0.4, mirrored=True, rotation_deg=6)
    rng = np.random.default_rng(0)
    for gt, view in ((fwd, "forward"), (mir, "mirror")):
        shuffled = gt[rng.permutation(4)]
        assert np.allclose(authors_corner_order(shuffled, view), gt)


def test_authors_detector_split_flip_and_view_rule(rig):
    cam, geom = rig
    bg = background()
    H = cam.height
    # mirror half: the marker reflected (as the mirror shows it), well inside rows [0, H // 2)
    m = square_corners_px((470, 170), 120, 0.7, mirrored=True, rotation_deg=-4)
    det = AuthorsDetector(cam, geom)
    d = det.detect(_tinted(paste_marker(bg, m)))
    # their cornerSubPix (11 x 11 window) is pulled ~1 px toward the thin quiet zone's outer edge
    assert len(d) == 1 and d[0].view == "mirror" and d[0].id == 35 and d[0].method == "opencv"
    assert np.abs(d[0].corners_px - m).max() < 1.5
    # the flip is mapped back with H // 2 - y - 1: exactly OpenCV's corners on the flipped frame
    raw = AuthorsDetector(cam, geom, subpix_win=0)
    gray = cv2.cvtColor(_tinted(paste_marker(bg, m)), cv2.COLOR_BGR2GRAY)
    corners, ids, _ = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_50),
                                              cv2.aruco.DetectorParameters()).detectMarkers(raw.split_and_flip(gray))
    want = corners[0].reshape(4, 2).astype(float)
    want[:, 1] = H // 2 - want[:, 1] - 1
    assert np.array_equal(raw.detect(gray)[0].corners_px, want)
    # forward half
    f = square_corners_px((480, 560), 110, 0.6, rotation_deg=3)
    d = det.detect(paste_marker(bg, f))
    assert len(d) == 1 and d[0].view == "forward" and np.abs(d[0].corners_px - f).max() < 1.5
    # their split is H // 2, not the mirror geometry's: the flip maps row y < H // 2 to H // 2 - 1 - y
    img = np.zeros((H, cam.width), np.uint8)
    img[10] = 200
    flipped = det.split_and_flip(img)
    assert flipped[H // 2 - 1 - 10].min() == 200 and flipped[H // 2].max() == 0  # the drawn split line
    # one view for every decoded marker: the first marker's first corner decides
    other = square_corners_px((480, 560), 110, 0.6)
    two = paste_marker(paste_marker(bg, m), other, marker=NestedMarker(outer_id=18, inner_id=None))
    d = det.detect(two)
    assert len(d) == 2 and len({x.view for x in d}) == 1


def test_authors_detector_runs_their_cra_only_when_nothing_decodes(rig):
    cam, geom = rig
    floor = background(level=200, noise=3, gradient=5)
    far = square_corners_px((480, 540), 70, 0.2)
    img = cv2.GaussianBlur(paste_marker(floor, far), (0, 0), 0.8)
    det = AuthorsDetector(cam, geom)
    d = det.detect(img)
    quad, view = authors_cra_from_design(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    assert quad is not None and view == "forward"
    assert len(d) == 1 and d[0].method == "cra" and d[0].view == "forward" and _same_quad(quad, d[0].corners_px)
    assert det.stats["cra_calls"] == 1
    # a decoded marker: no CRA
    det.detect(paste_marker(background(), square_corners_px((480, 560), 110, 0.6)))
    assert det.stats["cra_calls"] == 1 and det.stats["frames"] == 2


# ----------------------------------------------------------------------------- nested marker
def test_fused_reports_the_outer_when_opencv_decoded_only_the_inner(rig):
    cam, geom = rig
    c = square_corners_px((480, 540), 220, 1.0, rotation_deg=20)
    img = paste_marker(background(), c)
    inner_gt = (c - c.mean(0)) / CELLS + c.mean(0)
    plain = [d.marker for d in OpenCVArucoDetector(cam, geom).detect(img)]
    assert plain == ["inner"]       # OpenCV keeps only the innermost of nested candidates
    fused = FusedDetector(cam, geom)
    dets = fused.detect(img)
    outer = [d for d in dets if d.marker == "outer"]
    inner = [d for d in dets if d.marker == "inner"]
    assert len(outer) == 1 and outer[0].id == 35 and np.abs(outer[0].corners_px - c).max() < 0.3
    assert len(inner) == 1 and np.abs(inner[0].corners_px - inner_gt).max() < 0.3
    assert fused.best(dets).marker == "outer" and fused.stats["nested_found"]["outer"] == 1
    assert [d.marker for d in FusedDetector(cam, geom, complete_nested=False).detect(img)] == ["inner"]


@pytest.mark.parametrize("mirrored", [False, True])
def test_fused_reports_both_markers_when_both_are_resolvable(rig, mirrored):
    cam, geom = rig
    c = square_corners_px((480, 170 if mirrored else 540), 230, 0.65, mirrored=mirrored, rotation_deg=7)
    img = paste_marker(background(), c)
    inner_gt = (c - c.mean(0)) / CELLS + c.mean(0)
    assert [d.marker for d in OpenCVArucoDetector(cam, geom).detect(img)] == ["outer"]
    dets = FusedDetector(cam, geom).detect(img)
    assert sorted(d.marker for d in dets) == ["inner", "outer"]
    inner = next(d for d in dets if d.marker == "inner")
    assert inner.id == 18 and inner.view == ("mirror" if mirrored else "forward")
    assert np.abs(inner.corners_px - inner_gt).max() < 0.5


def test_no_outer_search_when_the_predicted_outer_leaves_the_view(rig):
    cam, geom = rig
    # the inner marker near the bottom edge: its outer would reach past row 720
    c = square_corners_px((480, 640), 260, 1.0, rotation_deg=20)
    img = paste_marker(background(), c)
    fused = FusedDetector(cam, geom)
    dets = fused.detect(img)
    assert [d.marker for d in dets] == ["inner"] and fused.stats["nested_calls"] == 0


def test_contour_census_reports_vertices_and_the_failing_test(rig):
    cam, geom = rig
    floor = background(level=200, noise=3, gradient=5)
    far = square_corners_px((480, 540), 70, 0.2)
    sharp = cv2.GaussianBlur(paste_marker(floor, far), (0, 0), 0.8)
    cra = CRADetector(cam, geom)
    assert cra.contour_census(sharp, far, "forward") == {"vertices": 4, "stage": "pass"}
    # the same contour reaches the authors' filters in their whole-frame binarization
    authors = CRADetector(cam, geom, params=CRAParams.authors())
    assert authors.contour_census(sharp, far, "forward") == {"vertices": 4, "stage": "pass"}
    # blur rounds a foreshortened blob's corners: more than 4 vertices at eps = 1 %, out at step 4
    wide = square_corners_px((480, 540), 100, 0.3, rotation_deg=10)
    c = cra.contour_census(cv2.GaussianBlur(paste_marker(floor, wide), (0, 0), 2.0), wide, "forward")
    assert c["stage"] == "vertices" and c["vertices"] > 4
    # nothing there
    assert cra.contour_census(floor, far, "forward") == {"vertices": -1, "stage": "no contour"}


# ----------------------------------------------------------------------------- what the runner hands it
def test_runner_hands_the_authors_loop_the_rgb_frame_and_the_others_gray(tmp_path, monkeypatch):
    from mirrorbench.bench import runner
    from mirrorbench.bench.experiment import load_experiment
    from mirrorbench.config.scene import load_scene
    from mirrorbench.dataset.writer import encode_png
    import pandas as pd

    assert AuthorsDetector.frame_input == "rgb"
    rgb = _tinted(paste_marker(background(), square_corners_px((480, 560), 110, 0.6)))
    (tmp_path / "f.png").write_bytes(encode_png(rgb))        # the dataset writer's PNG (RGB)
    seen = {}

    class Recorder:
        def __init__(self, name):
            self.name = name
            self.frame_input = "rgb" if name == "opencv+cra_authors" else "gray"

        def detect(self, img):
            seen[self.name] = img
            return []

    monkeypatch.setattr(runner, "make_detector", lambda name, *a: Recorder(name))
    exp = load_experiment("experiments/table1.toml")
    gt = pd.DataFrame([{"frame": 0, "image": "f.png", "marker": "outer", "marker_id": 35, "view": "forward",
                        "in_view": True, "side_px": 110.0, "distance_m": 2.0,
                        "corners_px": square_corners_px((480, 560), 110, 0.6).ravel().tolist()}])
    rows = ([], [], [])
    runner._evaluate_point(exp, 0, load_scene("scenes/table1_indoor.toml"), tmp_path, gt, *rows)
    assert np.array_equal(seen["opencv+cra_authors"], rgb)   # as djitellopy delivers it
    gray = cv2.imread(str(tmp_path / "f.png"), cv2.IMREAD_GRAYSCALE)
    for name in set(exp.detectors) - {"opencv+cra_authors"}:
        assert np.array_equal(seen[name], gray), name         # unchanged: the PNG's gray
    assert len(rows[0]) == len(exp.detectors)
