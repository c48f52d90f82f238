"""The authors' row ("OpenCV + CRA (authors)") on rendered frames, against their loop written out.

``their_loop`` below is the authors' per-frame loop written out step by step from DESIGN.md
("Facts from the authors' public code") and the steps listed in ``mirrorbench/detect/authors.py``
-- it calls OpenCV only, none of ``mirrorbench.detect``. Their CRA is
``authors_cra_from_design`` of ``test_detect_authors`` (the same kind of transcription). On
frames rendered from the Table 1 scenes (the indoor one through Table 1's image pipeline: sensor,
H.264; the open one clean) at 0.9 and 1.1 m (mirror view) and at Table 1 distances (forward view),
the detector must return what their loop returns: the same branch, view and IDs, every corner
within 1 px (it is the same OpenCV calls, so in practice bit for bit).
"""

import cv2
import numpy as np
import pytest

from test_detect_authors import authors_cra_from_design

pytestmark = pytest.mark.render

#: (scene, image pipeline on, distances in m): 0.9 / 1.1 m put the marker in the mirror view;
#: 2.6 m is Table 1's nearest distance with the marker in the forward view (their ArUco misses it
#: there on the indoor frames and their CRA finds it), 3.4 m one where their ArUco decodes it.
CASES = (("scenes/table1_indoor.toml", True, (0.9, 1.1, 2.6, 3.4)),
         ("scenes/table1_open.toml", False, (0.9, 1.1, 2.6)))
NESTED_IDS = (35, 18)


def their_sort(quad, view):
    """Their pose code's order for an ID-less quad (frame pixels): forward view, the two smallest
    rows first; mirror view, the two largest; each pair by column, the first pair ascending, the
    second descending."""
    q = np.asarray(quad, float).reshape(4, 2)
    rows = q[:, 1] if view == "forward" else -q[:, 1]
    q = q[np.argsort(rows, kind="stable")]
    top, bottom = q[:2], q[2:]
    return np.vstack([top[np.argsort(top[:, 0], kind="stable")], bottom[np.argsort(-bottom[:, 0], kind="stable")]])


def their_loop(rgb):
    """One frame through the authors' loop: (branch, view, [(id, corners (4, 2))]) in original
    frame pixels; branch 'aruco', 'cra' or None (nothing returned)."""
    H, W = rgb.shape[:2]
    half = H // 2
    gray = cv2.cvtColor(rgb, cv2.COLOR_BGR2GRAY)          # ArUco's gray: BGR2GRAY of the RGB frame
    cv2.line(gray, (0, half), (W, half), 0, 2)            # their split line ...
    gray[:half] = cv2.flip(gray[:half], 0).copy()         # ... and the top half flipped
    detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_50),
                                       cv2.aruco.DetectorParameters())
    corners, ids, _ = detector.detectMarkers(gray)
    if ids is not None and len(ids) > 0:
        first_row = corners[0][0][0][1]                   # OpenCV's first corner, unrefined
        if first_row > half:
            view = "forward"
        elif first_row < half:
            view = "mirror"
        else:
            return None, None, []
        out = []
        for c, i in zip(corners, ids.ravel()):
            pts = cv2.cornerSubPix(gray, c[0].astype(np.float32), (5, 5), (-1, -1),
                                   (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001))
            pts = pts.astype(float)
            if view == "mirror":
                pts[:, 1] = half - pts[:, 1] - 1          # their H // 2 - y - 1
            out.append((int(i), pts))
        return "aruco", view, out
    quad, view = authors_cra_from_design(rgb)             # only when nothing decoded
    if quad is None:
        return None, None, []
    return "cra", view, [(None, their_sort(quad, view))]


@pytest.fixture(scope="module")
def frames():
    """[(label, rgb uint8 as djitellopy delivers it)], 960x720 at 16 spp, one frame per case."""
    from mirrorbench.config.scene import load_scene
    from mirrorbench.dataset.writer import linear_to_srgb8
    from mirrorbench.render.renderer import Renderer
    from mirrorbench.sensor.pipeline import make_postprocess

    out, rig = [], None
    for path, pipeline, dists in CASES:
        ov = ["render.max_depth=3"]
        if pipeline:   # experiments/table1.toml's image pipeline
            ov += ["sensor.enabled=true", "video.codec=h264", "sensor.blur.enabled=false"]
        with Renderer(load_scene(path, ov)) as r:
            for k, d in enumerate(dists):
                scene = load_scene(path, ov + [f"rig.distance_m={d}"])
                linear = r.render(scene.T_world_body(), spp=16, seed=k + 1)
                if pipeline:
                    pp = make_postprocess(scene, r.camera)
                    img = pp(linear, 0)
                    pp.close()
                else:
                    img = linear_to_srgb8(linear)
                out.append((f"{path.split('/')[-1]} {d} m", img))
            rig = rig or (r.camera, r.mirror_geometry)
    return out, rig


def test_their_cra_quad_for_quad_and_corner_for_corner(frames):
    from mirrorbench.detect import CRADetector, CRAParams

    imgs, (cam, geom) = frames
    det = CRADetector(cam, geom, params=CRAParams.authors())
    found = set()
    for label, rgb in imgs:
        quad, view = authors_cra_from_design(rgb)
        dets = det.detect(rgb)
        if quad is None:
            assert dets == [], label
            continue
        assert len(dets) == 1 and dets[0].view == view and dets[0].method == "cra", (label, dets)
        err = np.abs(dets[0].corners_px - their_sort(quad, view)).max()
        assert err <= 1.0, (label, err)          # corner i = their corner i
        found.add(view)
    assert found == {"mirror", "forward"}, found  # both views exercised: not vacuous


def test_their_cra_binarizes_the_whole_frame_once(frames):
    """Their one whole-frame Otsu level is not either half's (so a per-view binarization is not
    their code path): the mirror half's level is well above the whole frame's at 0.9 m."""
    imgs, _ = frames
    for label, rgb in imgs:
        if not label.endswith(" 0.9 m"):
            continue
        gray = cv2.cvtColor(cv2.cvtColor(rgb, cv2.COLOR_BGR2RGB), cv2.COLOR_BGR2GRAY)
        otsu = [cv2.threshold(np.ascontiguousarray(g), 0, 255, cv2.THRESH_BINARY_INV + cv2.THRESH_OTSU)[0]
                for g in (gray, gray[:360], gray[360:])]
        assert otsu[1] - otsu[0] >= 10, (label, otsu)


def test_authors_detector_is_their_loop_on_renders(frames):
    from mirrorbench.detect.authors import AuthorsDetector

    imgs, (cam, geom) = frames
    det = AuthorsDetector(cam, geom)
    branches = []
    for label, rgb in imgs:
        branch, view, theirs = their_loop(rgb)
        theirs = [(i, c) for i, c in theirs if i is None or i in NESTED_IDS]  # ours drops other IDs
        dets = det.detect(rgb)
        assert [d.id for d in dets] == [i for i, _ in theirs], (label, branch, dets)
        assert {"aruco": "opencv", "cra": "cra", None: None}[branch] in ({d.method for d in dets} or {None}), label
        for d, (_, c) in zip(dets, theirs):
            assert d.view == view, label
            err = np.abs(d.corners_px - c).max()
            assert err <= 1.0, (label, d.id, err)
        branches.append(branch)
    # both branches of their loop, on frames with the marker in each view
    assert branches.count("aruco") >= 3 and "cra" in branches, branches
