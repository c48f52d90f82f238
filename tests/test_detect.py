"""Detectors against synthetic frames whose ground truth is the warp's own corners.

Frames come from ``mirrorbench.detect.synthetic``: ``NestedMarker.texture()`` warped with
``cv2.warpPerspective`` (4x supersampled, area-averaged) so its outer corners land on chosen
pixels -- those pixels are the ground truth, independent of every detector. A mirror-view
marker is pasted with a reflected corner arrangement (printed top toward the image bottom), as
the mirror shows it.
"""

import cv2
import numpy as np
import pytest

from mirrorbench.detect import (CRADetector, CRAParams, Detection, FusedDetector, OpenCVArucoDetector,
                                ViewLayout, read_image, to_gray)
from mirrorbench.detect.cra import diagonal_ok, order_clockwise, rotate_to_top
from mirrorbench.detect.synthetic import background, paste_marker, square_corners_px
from mirrorbench.errors import InputError
from mirrorbench.markers.nested import NestedMarker, aruco_dictionary
from mirrorbench.optics import CameraModel, CameraMount, MirrorModel


@pytest.fixture(scope="module")
def rig():
    cam = CameraModel.tello()
    geom = MirrorModel().geometry(CameraMount())
    return cam, geom


@pytest.fixture(scope="module")
def bg():
    return background()


FWD = square_corners_px((470, 560), 120, 0.6, rotation_deg=4)
MIR = square_corners_px((480, 190), 130, 0.7, mirrored=True, rotation_deg=-3)


def _match(dets, view, marker="outer"):
    c = [d for d in dets if d.view == view and d.marker == marker]
    assert len(c) == 1, f"expected one {marker} in {view}, got {dets}"
    return c[0]


# ----------------------------------------------------------------------------- regions
def test_split_comes_from_the_mirror_geometry_not_half_height(rig):
    cam, geom = rig
    lay = ViewLayout(cam, geom, overlap_px=0)
    split = geom.split_rows(cam)
    # the layout's split is the geometry's chief-ray transition, checked per pixel with the mask
    for u in (0, 300, 700, 959):
        v = int(np.floor(split[u]))
        assert geom.pixel_in_mirror(cam, np.array([[u, v - 1.0]]))[0]
        assert not geom.pixel_in_mirror(cam, np.array([[u, v + 1.0]]))[0]
        assert lay.view_of(np.array([[u, v - 1.0]]))[0] == "mirror"
        assert lay.view_of(np.array([[u, v + 1.0]]))[0] == "forward"
    # raising the mirror's edge moves the split (and the regions) away from height / 2
    raised = MirrorModel(edge_height_m=0.0015).geometry(CameraMount())
    lay2 = ViewLayout(cam, raised, overlap_px=0)
    assert abs(lay2.region("mirror").r1 - lay.region("mirror").r1) > 50
    assert lay.region("mirror").flip and not lay.region("forward").flip


def test_no_mirror_means_one_forward_view(rig):
    cam, _ = rig
    lay = ViewLayout(cam, None)
    assert [r.view for r in lay.regions] == ["forward"]
    assert lay.regions[0].shape == (cam.height, cam.width)


def test_region_maps_round_trip_and_flip(rig):
    cam, geom = rig
    reg = ViewLayout(cam, geom).region("mirror")
    img = np.arange(cam.height * cam.width, dtype=np.int64).reshape(cam.height, cam.width)
    view = reg.crop(img)
    rng = np.random.default_rng(1)
    xy = np.stack([rng.integers(0, view.shape[1], 50), rng.integers(0, view.shape[0], 50)], 1)
    uv = reg.to_frame(xy).astype(int)
    assert np.array_equal(view[xy[:, 1], xy[:, 0]], img[uv[:, 1], uv[:, 0]])
    assert np.allclose(reg.from_frame(reg.to_frame(xy + 0.25)), xy + 0.25)


# ----------------------------------------------------------------------------- OpenCV ArUco
def test_opencv_subpixel_corners_in_both_views_printed_order(rig, bg):
    cam, geom = rig
    img = paste_marker(paste_marker(bg, FWD), MIR)
    dets = OpenCVArucoDetector(cam, geom).detect(img)
    f, m = _match(dets, "forward"), _match(dets, "mirror")
    assert f.id == 35 and m.id == 35 and f.method == m.method == "opencv"
    # corner i is the ground truth's corner i (TL TR BR BL of the printed marker) in both views
    assert np.abs(f.corners_px - FWD).max() < 0.5
    assert np.abs(m.corners_px - MIR).max() < 0.5
    # the mirror view's quad has the reversed orientation on screen (signed area sign flips)
    def signed_area(c):
        x, y = c[:, 0], c[:, 1]
        return 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    assert signed_area(f.corners_px) * signed_area(m.corners_px) < 0


def test_unflipped_mirror_view_does_not_decode_but_fused_does(rig, bg):
    cam, geom = rig
    # 35's mirror image is not a (rotated) dictionary word: the id is non-symmetric
    d = aruco_dictionary()
    # the bits of 35 from the dictionary's byte list, checked against the rendered marker's cells
    bits = cv2.aruco.Dictionary.getBitsFromByteList(d.bytesList[35:36], d.markerSize)
    cells = cv2.aruco.generateImageMarker(d, 35, 7 * 20)[10::20, 10::20][1:-1, 1:-1]
    assert np.array_equal(bits, (cells > 127).astype(np.uint8))
    assert d.identify(np.ascontiguousarray(bits), 0.0)[0]
    ok, _, _ = d.identify(np.ascontiguousarray(bits[::-1]), 0.0)
    assert not ok
    img = paste_marker(bg, MIR)
    plain = cv2.aruco.ArucoDetector(d, cv2.aruco.DetectorParameters())
    _, ids, _ = plain.detectMarkers(img)
    assert ids is None or 35 not in ids.ravel()
    dets = FusedDetector(cam, geom, use_cra=False).detect(img)
    m = _match(dets, "mirror")
    assert m.id == 35 and np.abs(m.corners_px - MIR).max() < 0.5


def test_marker_in_the_forward_view_is_not_reported_in_the_mirror_view(rig, bg):
    cam, geom = rig
    lay = ViewLayout(cam, geom)
    # a forward marker just below the split lies inside the mirror region's overlap band
    split = geom.split_rows(cam)
    c = square_corners_px((480, split[480] + 40), 100, 0.5)
    dets = OpenCVArucoDetector(cam, geom, layout=lay).detect(paste_marker(bg, c))
    assert [d.view for d in dets] == ["forward"]


def test_inner_marker_classified_and_outer_ranked_first(rig, bg):
    cam, geom = rig
    near = square_corners_px((480, 540), 250, 0.5)  # OpenCV decodes only the inner marker here
    dets = FusedDetector(cam, geom).detect(paste_marker(bg, near))
    inner = [d for d in dets if d.marker == "inner"]
    assert inner and inner[0].id == 18
    # the inner marker fills the outer's centre cell: its centre is the outer's centre
    assert np.linalg.norm(inner[0].centre_px - near.mean(0)) < 1.0
    assert np.linalg.norm(inner[0].corners_px - near.mean(0), axis=1).max() < 250 / 7 * 0.8
    far = square_corners_px((480, 540), 140, 0.5)
    dets = FusedDetector(cam, geom).detect(paste_marker(bg, far))
    assert dets[0].marker == "outer"


# ----------------------------------------------------------------------------- CRA
def test_diagonal_tests_paper_rule_and_the_authors_opposite_edge_rule():
    # hand-computed: the authors' rule takes a = v0 - v1, b = v3 - v2 (opposite edges), la =
    # sqrt(|ax^2 - ay^2|), lb likewise, and accepts |la - lb| < 30 px (absolute, at 960 px width)
    square = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], float)
    trapezoid = np.array([[0, 0], [100, 0], [80, 50], [20, 50]], float)  # la 100, lb 60; diagonals equal
    kite = np.array([[0, 0], [10, -2], [30, 0], [10, 2]], float)         # la 9.80, lb 19.90; diagonals 30 vs 4
    diamond = np.array([[0, -50], [50, 0], [0, 50], [-50, 0]], float)    # 45 deg edges: la = lb = 0
    paper, authors = CRAParams(), CRAParams(diagonal_test="authors")
    assert diagonal_ok(square, paper) and diagonal_ok(square, authors)
    assert diagonal_ok(trapezoid, paper)            # the paper's rule only looks at diagonals
    assert not diagonal_ok(trapezoid, authors)      # |100 - 60| = 40 >= 30
    assert diagonal_ok(trapezoid, authors, scale=2.0)  # 30 px at 960 px is 60 px at 1920 px
    assert not diagonal_ok(kite, paper)
    assert diagonal_ok(kite, authors)               # |9.80 - 19.90| = 10.1 < 30: small quads always pass
    assert diagonal_ok(diamond, authors) and diagonal_ok(diamond, paper)
    near = np.array([[0, 0], [100, 0], [85, 50], [15, 50]], float)       # la 100, lb 70.0...
    assert not diagonal_ok(near, authors)           # |100 - 70| = 30 is not < 30
    assert diagonal_ok(near + [[0, 0], [0, 0], [0.5, 0], [0, 0]], authors)  # lb 70.5: 29.5 < 30


def test_cra_params_choices_and_the_authors_preset():
    with pytest.raises(InputError, match="diagonal_test"):
        CRAParams(diagonal_test="adjacent")
    with pytest.raises(InputError, match="region"):
        CRAParams(region="tiles")
    a = CRAParams.authors()
    assert (a.region, a.gray_conversion, a.measure_on, a.diagonal_test, a.select, a.corner_order) == (
        "frame", "authors", "contour", "authors", "last", "authors")
    assert a.authors_threshold_px == 30.0 and a.approx_eps_frac == 0.01 and a.close_kernel_px == 4
    assert not (a.refine_corners or a.edge_refine or a.verify or a.require_convex)
    d = CRAParams()
    assert (d.region, d.diagonal_test, d.select, d.verify) == ("views", "paper", "best", True)
    assert CRAParams.authors(authors_threshold_px=20.0).authors_threshold_px == 20.0


def test_corner_order_helpers():
    q = np.array([[10, 0], [0, 0], [0, 10], [10, 10]], float)  # scrambled
    cw = order_clockwise(q)
    x, y = cw[:, 0], cw[:, 1]
    assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0  # clockwise with y down
    tl = rotate_to_top(cw)
    assert np.allclose(tl, [[0, 0], [10, 0], [10, 10], [0, 10]])


@pytest.mark.parametrize("rot", [0, 90, 180, 270])
def test_cra_decodes_rotation_in_both_views(rig, bg, rot):
    cam, geom = rig
    f = square_corners_px((470, 560), 120, 0.6, rotation_deg=rot)
    m = square_corners_px((480, 190), 70, 0.7, mirrored=True, rotation_deg=rot)
    dets = CRADetector(cam, geom).detect(paste_marker(paste_marker(bg, f), m))
    df, dm = _match(dets, "forward"), _match(dets, "mirror")
    assert df.method == "cra" and df.id == 35 and dm.id == 35
    assert np.abs(df.corners_px - f).max() < 0.6
    assert np.abs(dm.corners_px - m).max() < 0.6


def test_cra_corner_order_from_the_geometry_prior_when_bits_do_not_decode(rig):
    cam, geom = rig
    floor = background(level=200, noise=3, gradient=5)
    far = square_corners_px((480, 520), 70, 0.2)
    img = _far_frame(floor, far)
    params = CRAParams(decode_min_cell_px=1e9)  # never decode: prior only
    d = _match(CRADetector(cam, geom, params=params).detect(img), "forward")
    assert d.id is None and np.abs(d.corners_px - far).max() < 1.0
    far_m = square_corners_px((480, 200), 70, 0.2, mirrored=True)
    dm = _match(CRADetector(cam, geom, params=params).detect(_far_frame(floor, far_m)), "mirror")
    assert dm.id is None and np.abs(dm.corners_px - far_m).max() < 1.0


def test_cra_rejects_other_ids_and_plain_squares(rig, bg):
    cam, geom = rig
    other = paste_marker(bg, FWD, marker=NestedMarker(outer_id=7, inner_id=None))
    assert not [d for d in CRADetector(cam, geom).detect(other) if d.view == "forward"]
    img = bg.copy()
    cv2.fillConvexPoly(img, np.rint(FWD).astype(np.int32), 20)  # a black quad, no white border
    assert not [d for d in CRADetector(cam, geom).detect(img) if d.view == "forward"]


def _far_frame(bg_light, corners, blur=0.8):
    return cv2.GaussianBlur(paste_marker(bg_light, corners), (0, 0), blur)


def test_cra_finds_the_far_marker_opencv_misses(rig):
    cam, geom = rig
    floor = background(level=200, noise=3, gradient=5)
    far = square_corners_px((480, 520), 70, 0.2)   # 70 x 14 px: 2 px cells vertically, blurred
    img = _far_frame(floor, far)
    plain = OpenCVArucoDetector(cam, geom).detect(img)
    assert not [d for d in plain if d.id == 35]
    fused = FusedDetector(cam, geom)
    dets = fused.detect(img)
    d = _match(dets, "forward")
    assert d.method == "cra" and d.marker == "outer" and d.id in (None, 35)
    # corner order from the bits (CRA samples cell means, more tolerant than OpenCV's decoding)
    # or from the geometry prior (printed top up in the view image)
    assert np.abs(d.corners_px - far).max() < 1.0
    assert fused.stats["cra_calls"] >= 1
    # the same marker mirrored in the top view: order restored there too
    far_m = square_corners_px((480, 200), 70, 0.2, mirrored=True)
    dm = _match(FusedDetector(cam, geom).detect(_far_frame(floor, far_m)), "mirror")
    assert dm.method == "cra" and np.abs(dm.corners_px - far_m).max() < 1.0
    # OpenCV alone finds nothing
    assert FusedDetector(cam, geom, use_cra=False).detect(img) == []


def test_cra_perimeter_thresholds_scale_with_resolution(rig):
    cam, geom = rig
    small = cam.scaled(0.5)
    det = CRADetector(small, MirrorModel().geometry(CameraMount()))
    assert det.scale == pytest.approx(0.5)
    floor = background(480, 360, level=200, noise=3, gradient=5)
    c = square_corners_px((240, 260), 45, 0.2)  # a far marker at half resolution
    img = cv2.GaussianBlur(paste_marker(floor, c), (0, 0), 0.4)
    d = [x for x in det.detect(img) if x.view == "forward"]
    assert d and np.abs(d[0].corners_px - c).max() < 1.0
    # with unscaled (960 px) thresholds its 108 px perimeter would be ~ at the 100 px limit and
    # its area/perimeter (3.8) below 5: only the scaled thresholds accept it
    assert (45 * 9) / (2 * (45 + 9)) < CRAParams().ap_ratio_min


# ----------------------------------------------------------------------------- fused
def test_priorities_no_cra_when_opencv_found_the_outer(rig, bg):
    cam, geom = rig
    fused = FusedDetector(cam, geom)
    dets = fused.detect(paste_marker(bg, FWD))
    assert _match(dets, "forward").method == "opencv"
    assert fused.stats["cra_calls"] == 0            # also not in the empty mirror view
    assert fused.stats["opencv_calls"] == 2         # one per view, no second inner pass
    fused.detect(bg)                                 # nothing: CRA runs in both views
    assert fused.stats["cra_calls"] == 2
    alone = FusedDetector(cam, geom, use_cra=False)
    alone.detect(bg)
    assert alone.stats["cra_calls"] == 0
    per_view = FusedDetector(cam, geom, single_marker=False)
    per_view.detect(paste_marker(bg, FWD))
    assert per_view.stats["cra_calls"] == 1          # only in the view where OpenCV failed


def test_tracking_searches_the_roi_first_and_falls_back(rig, bg):
    cam, geom = rig
    full = FusedDetector(cam, geom)
    trk = FusedDetector(cam, geom, tracking=True)
    path = [square_corners_px((300 + 8 * k, 560 - 3 * k), 90 + k, 0.5) for k in range(6)]
    for c in path:
        img = paste_marker(bg, c)
        a, b = _match(full.detect(img), "forward"), _match(trk.detect(img), "forward")
        assert np.abs(a.corners_px - b.corners_px).max() < 0.2    # same answer as full frame
        assert np.abs(b.corners_px - c).max() < 0.6
    assert trk.stats["roi_searches"] == 5 and trk.stats["roi_hits"] == 5
    assert trk.stats["opencv_pixels"] < 0.3 * full.stats["opencv_pixels"]
    # the marker jumps to the mirror view: the ROI misses and the full frame finds it
    m = _match(trk.detect(paste_marker(bg, MIR)), "mirror")
    assert np.abs(m.corners_px - MIR).max() < 0.5
    assert trk.stats["roi_searches"] == 6 and trk.stats["roi_hits"] == 5


def test_fused_without_mirror_is_one_forward_view(rig, bg):
    cam, _ = rig
    dets = FusedDetector(cam, None).detect(paste_marker(bg, FWD))
    assert _match(dets, "forward").id == 35


def test_bgr_input_gives_the_same_detection(rig, bg):
    cam, geom = rig
    gray = paste_marker(bg, FWD)
    a = _match(FusedDetector(cam, geom).detect(gray), "forward")
    b = _match(FusedDetector(cam, geom).detect(cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)), "forward")
    assert np.allclose(a.corners_px, b.corners_px)


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("bad,msg", [
    (np.zeros((0, 0), np.uint8), "empty"),
    (np.zeros((720, 960), np.float32), "uint8"),
    (np.zeros((360, 480), np.uint8), "camera model"),
    (np.zeros((720, 960, 2), np.uint8), "shape"),
    (None, "None"),
    ([[1, 2], [3, 4]], "numpy"),
])
def test_bad_images_raise_input_error(rig, bad, msg):
    cam, geom = rig
    for det in (FusedDetector(cam, geom), OpenCVArucoDetector(cam, geom), CRADetector(cam, geom)):
        with pytest.raises(InputError, match=msg):
            det.detect(bad)


def test_corrupt_and_missing_files(tmp_path):
    bad = tmp_path / "frame.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n not really a png")
    with pytest.raises(InputError, match="corrupt"):
        read_image(bad)
    with pytest.raises(InputError, match="not found"):
        read_image(tmp_path / "missing.png")
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(InputError, match="empty"):
        read_image(tmp_path / "empty.png")
    good = tmp_path / "ok.png"
    cv2.imwrite(str(good), np.full((4, 5, 3), 7, np.uint8))
    assert read_image(good).shape == (4, 5)


def test_detection_validates_its_fields():
    c = np.zeros((4, 2))
    with pytest.raises(InputError):
        Detection("side", "outer", 1, c, "opencv")
    with pytest.raises(InputError):
        Detection("forward", "outer", 1, c, "magic")
    d = Detection("mirror", "inner", np.int32(18), c.astype(np.float32), "cra")
    assert d.id == 18 and type(d.id) is int and d.corners_px.dtype == np.float64
    assert to_gray(np.zeros((2, 3, 1), np.uint8)).shape == (2, 3)


def test_edge_refinement_removes_the_thin_quiet_zone_bias(rig):
    from mirrorbench.detect import ArucoParams

    cam, geom = rig
    dark_floor = background(level=80, noise=3, gradient=5)
    c = square_corners_px((476, 650), 75, 0.5, rotation_deg=2)  # 5.4 px cells, 2.6 px quiet zone
    img = cv2.GaussianBlur(paste_marker(dark_floor, c), (0, 0), 0.6)
    plain = _match(FusedDetector(cam, geom, aruco_params=ArucoParams(corner_refinement="subpix",
                                                                      edge_refine=False)).detect(img), "forward")
    edges = _match(FusedDetector(cam, geom).detect(img), "forward")
    e_plain = np.linalg.norm(plain.corners_px - c, axis=1).max()
    e_edges = np.linalg.norm(edges.corners_px - c, axis=1).max()
    assert e_plain > 1.0            # cornerSubPix pulled toward the quiet zone's outer edge
    assert e_edges < 0.4 and e_edges < 0.3 * e_plain


@pytest.mark.parametrize("level", [80, 200])
def test_refine_quad_edges_recovers_perturbed_corners(level):
    from mirrorbench.detect.refine import refine_quad_edges

    floor = background(level=level, noise=2, gradient=5)
    c = square_corners_px((480, 500), 110, 0.45, rotation_deg=7)
    img = paste_marker(floor, c)
    rng = np.random.default_rng(3)
    start = c + rng.uniform(-0.8, 0.8, c.shape)
    out = refine_quad_edges(img, start)
    assert np.linalg.norm(out - c, axis=1).max() < 0.15
    # the mirrored arrangement (reversed orientation) works the same way
    cm = square_corners_px((480, 200), 110, 0.45, mirrored=True, rotation_deg=7)
    out = refine_quad_edges(paste_marker(floor, cm), cm + rng.uniform(-0.8, 0.8, c.shape))
    assert np.linalg.norm(out - cm, axis=1).max() < 0.15


def test_contour_refinement_keeps_the_acute_far_corner_of_a_near_oblique_marker(rig):
    from mirrorbench.detect import ArucoParams

    cam, geom = rig
    # a near marker seen obliquely (the forward view 30 cm above the floor): the far edge short,
    # its far-left corner acute. OpenCV's candidate polygon (approxPolyDP at 3 % of the
    # perimeter) often cuts that tip: cornerSubPix then starts 12-17 px away along the top edge;
    # the contour refinement fits lines to the contour's sides instead. 8 noise seeds.
    c = np.array([[390.0, 500.0], [590.0, 508.0], [670.0, 580.0], [355.0, 570.0]])
    fused = FusedDetector(cam, geom)
    subpix = FusedDetector(cam, geom, aruco_params=ArucoParams(corner_refinement="subpix"))
    sub_fail = 0
    for seed in range(8):
        img = cv2.GaussianBlur(paste_marker(background(level=106, noise=7.25, seed=seed), c), (0, 0), 1.1)
        img = np.clip(img + np.random.default_rng(seed).normal(0, 4.67, img.shape), 0, 255).astype(np.uint8)
        d = _match(fused.detect(img), "forward")
        assert np.linalg.norm(d.corners_px - c, axis=1).max() < 0.6, seed
        s = [x for x in subpix.detect(img) if x.marker == "outer"]
        sub_fail += not s or np.linalg.norm(s[0].corners_px - c, axis=1).max() > 5.0
    assert sub_fail >= 5
