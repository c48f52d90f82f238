"""The nested marker matches the authors' image cell for cell and decodes as the paper says."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from mirrorbench.markers import CELLS, NestedMarker, aruco_dictionary

#: The authors' 10000 px marker image (shared/seed, beside the repository, not shipped).
SEED = Path(__file__).resolve().parents[1].parent / "shared" / "seed" / "DICT_5X5_50Marker.png"
#: A 1000 px copy of it, shipped with the tests: cv2.resize(INTER_AREA) to 1000 x 1000, then
#: thresholded at 128 (the original's anti-aliased edges are the only grey). Source sha256
#: 342d344de6f92417927138b554d781126d439caff35cb6e3da1e49308a68340d.
SHIPPED = Path(__file__).resolve().parent / "data" / "authors_marker_1000px.png"
#: The outer black square spans pixels 613-9386 of the original, 61-938 of the copy.
OUTER_PX = {10000: (613, 9386), 1000: (61, 938)}


def _cells(img, x0, x1, n=CELLS):
    size = (x1 - x0 + 1) / n
    return np.array([[img[int(x0 + (i + 0.5) * size), int(x0 + (j + 0.5) * size)] < 128
                      for j in range(n)] for i in range(n)])


def test_matches_authors_image_cell_for_cell():
    seed = cv2.imread(str(SHIPPED), cv2.IMREAD_GRAYSCALE)
    x0, x1 = OUTER_PX[seed.shape[0]]
    k = 6
    m = NestedMarker()
    tex = m.texture(px_per_inner_cell=k)
    cell = CELLS * k
    q = (tex.shape[0] - CELLS * cell) // 2
    assert np.array_equal(_cells(tex, q, q + CELLS * cell - 1), _cells(seed, x0, x1))
    s_cell = (x1 - x0 + 1) / CELLS
    i0 = int(round(x0 + 3 * s_cell))
    inner_seed = _cells(seed, i0, int(round(i0 + s_cell)) - 1)
    inner_tex = _cells(tex, q + 3 * cell, q + 4 * cell - 1)
    assert inner_seed.any() and not inner_seed.all()  # the inner marker's own pattern, not a flat cell
    assert np.array_equal(inner_tex, inner_seed)
    # The quiet zone matches the authors' 613 px of 10000.
    assert q / tex.shape[0] == pytest.approx(x0 / seed.shape[0], abs=0.01)


@pytest.mark.skipif(not SEED.exists(), reason="the authors' original image (shared/seed) is not beside this checkout")
def test_shipped_copy_is_the_authors_image_downsampled():
    original = cv2.imread(str(SEED), cv2.IMREAD_GRAYSCALE)
    small = cv2.resize(original, (1000, 1000), interpolation=cv2.INTER_AREA)
    expected = np.where(small >= 128, 255, 0).astype(np.uint8)
    assert np.array_equal(cv2.imread(str(SHIPPED), cv2.IMREAD_GRAYSCALE), expected)


def test_coarse_to_fine_decoding():
    m = NestedMarker()
    tex = m.texture(px_per_inner_cell=16)
    det = cv2.aruco.ArucoDetector(aruco_dictionary())
    _, ids_hi, _ = det.detectMarkers(tex)
    small = cv2.resize(tex, (100, 100), interpolation=cv2.INTER_AREA)
    _, ids_lo, _ = det.detectMarkers(small)
    assert ids_hi is not None and 18 in ids_hi.ravel()
    assert ids_lo is not None and list(ids_lo.ravel()) == [35]


def test_model_corners_order_and_inner_size():
    m = NestedMarker(side_m=0.525)
    c = m.corners("outer")
    assert np.allclose(c[0], [-0.2625, 0.2625, 0]) and np.allclose(c[2], [0.2625, -0.2625, 0])
    assert m.inner_side_m == pytest.approx(0.075)  # the paper's outdoor inner marker
    # TL -> TR -> BR is clockwise seen from +z (the viewer): negative z cross product.
    assert np.cross(c[1] - c[0], c[2] - c[1])[2] < 0


def test_bad_ids_rejected():
    with pytest.raises(Exception, match="outer_id"):
        NestedMarker(outer_id=77)
