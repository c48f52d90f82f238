"""Image-formation measurements of a checkerboard frame, taken the way the real Tello stream
frames were measured (docs/facts.md, "Facts from real Tello stream frames"):

- every board edge: the 10-90 % rise width of the profile across the edge, the profile averaged
  along the edge's middle 40 %, the 10 % and 90 % crossings interpolated linearly between samples;
- every square: a 7x7 patch at its centre; the white squares' spatial std (DN), the black and
  white squares' mean level (DN).

Interpolating the crossings between whole-pixel samples widens an edge by 0 to ~0.2 px depending
on its sub-pixel phase (a 2.2 px edge reads 2.2-2.4 px): a bias of the method, shared by the real
measurement, so simulated and real widths compare like with like.

Frames are uint8 RGB (or grey); measurements are on luma (``cv2.COLOR_RGB2GRAY``, BT.601: the Y
plane the H.264 stream carries, to rounding). Geometry comes in as the board's inner-corner grid
projected into the image (pixels, OpenCV centres): exact ground truth for a rendered board, or
``cv2.findChessboardCornersSB`` on a real frame. Pure functions: arrays in, numbers out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Half-length of the profile across an edge, in pixels (must stay inside the two squares).
PROFILE_HALF_PX = 6
#: Fraction of each edge (its middle) the profile is averaged over.
EDGE_MIDDLE_FRACTION = 0.40
#: Side of the square patch at each square's centre.
PATCH_PX = 7


def luma(img: np.ndarray) -> np.ndarray:
    """uint8 RGB (H, W, 3) or grey (H, W) -> float64 luma (H, W) in DN (BT.601 weights)."""
    a = np.asarray(img)
    if a.ndim == 2:
        return a.astype(np.float64)
    import cv2

    return cv2.cvtColor(np.ascontiguousarray(a[..., :3]), cv2.COLOR_RGB2GRAY).astype(np.float64)


def rise_width_10_90(profile: np.ndarray) -> float:
    """10-90 % rise width (samples) of a monotone-ish step profile, crossings interpolated.

    The plateaus are the means of the first and last two samples; the profile is turned so it
    rises. Returns NaN when the step is under 1 DN or a crossing is missing.
    """
    p = np.asarray(profile, dtype=float)
    lo, hi = p[:2].mean(), p[-2:].mean()
    if hi < lo:
        p, lo, hi = p[::-1], hi, lo
    if hi - lo < 1.0:
        return float("nan")
    s = (p - lo) / (hi - lo)

    def crossing(level):
        idx = np.nonzero((s[:-1] < level) & (s[1:] >= level))[0]
        if idx.size == 0:
            return float("nan")
        i = idx[0]
        return i + (level - s[i]) / (s[i + 1] - s[i])

    return float(crossing(0.9) - crossing(0.1))


@dataclass(frozen=True)
class BoardGeometry:
    """Inner-corner grid of a checkerboard in the image: ``corners`` (rows, cols, 2) pixels, and
    the colour of the square whose top-left corner is inner corner (0, 0) minus one square."""

    corners: np.ndarray          # (n_rows, n_cols, 2) inner corners, (u, v) px
    first_square_black: bool     # the square above-left of corner (0, 0)


def _square_corners(g: BoardGeometry):
    """Corners of every square (including the outer ring) by extrapolating one square outward."""
    c = np.asarray(g.corners, dtype=float)
    # pad the grid by linear extrapolation on each side
    c = np.concatenate([2 * c[:1] - c[1:2], c, 2 * c[-1:] - c[-2:-1]], axis=0)
    c = np.concatenate([2 * c[:, :1] - c[:, 1:2], c, 2 * c[:, -1:] - c[:, -2:-1]], axis=1)
    return c


def square_patches(img_luma: np.ndarray, g: BoardGeometry, patch: int = PATCH_PX):
    """(black_means, white_means, white_stds) of the 7x7 patches at every square's centre, DN."""
    c = _square_corners(g)
    H, W = img_luma.shape
    h = patch // 2
    black_m, white_m, white_s = [], [], []
    for i in range(c.shape[0] - 1):
        for j in range(c.shape[1] - 1):
            centre = c[i:i + 2, j:j + 2].reshape(-1, 2).mean(axis=0)
            u, v = int(round(centre[0])), int(round(centre[1]))
            if not (h <= u < W - h and h <= v < H - h):
                continue
            p = img_luma[v - h:v + h + 1, u - h:u + h + 1]
            black = ((i + j) % 2 == 0) == g.first_square_black
            if black:
                black_m.append(p.mean())
            else:
                white_m.append(p.mean())
                white_s.append(p.std(ddof=1))
    return np.array(black_m), np.array(white_m), np.array(white_s)


def edge_widths(img_luma: np.ndarray, g: BoardGeometry, half: int = PROFILE_HALF_PX,
                middle: float = EDGE_MIDDLE_FRACTION) -> np.ndarray:
    """10-90 % width (px) of every board edge between two squares of the grid (outer ring included).

    Each edge runs between two neighbouring grid corners. Near-vertical edges are profiled along
    image rows, near-horizontal ones along columns: at each integer row (column) within the middle
    ``middle`` of the edge, the pixels from ``edge - half`` to ``edge + half`` around the edge's
    rounded position are taken, and these profiles are averaged before the crossings are found.
    """
    c = _square_corners(g)
    H, W = img_luma.shape
    widths = []
    for i in range(c.shape[0]):
        for j in range(c.shape[1]):
            for di, dj in ((0, 1), (1, 0)):
                i2, j2 = i + di, j + dj
                if i2 >= c.shape[0] or j2 >= c.shape[1]:
                    continue
                # an edge between two squares: not on the padded ring's outside
                if (di == 0 and (i == 0 or i == c.shape[0] - 1)) or (dj == 0 and (j == 0 or j == c.shape[1] - 1)):
                    continue
                a, b = c[i, j], c[i2, j2]
                w = _edge_width(img_luma, a, b, half, middle, H, W)
                if np.isfinite(w):
                    widths.append(w)
    return np.array(widths)


def _edge_width(img, a, b, half, middle, H, W) -> float:
    d = b - a
    vertical = abs(d[1]) > abs(d[0])  # the edge runs along v: profile along rows (u)
    along = 1 if vertical else 0
    t0, t1 = 0.5 - middle / 2, 0.5 + middle / 2
    s0, s1 = a[along] + t0 * d[along], a[along] + t1 * d[along]
    lo, hi = int(np.ceil(min(s0, s1))), int(np.floor(max(s0, s1)))
    profiles = []
    for s in range(lo, hi + 1):
        t = (s - a[along]) / d[along]
        x = a[1 - along] + t * d[1 - along]  # edge position across
        xc = int(round(x))
        if xc - half < 0 or s < 0 or s >= (H if vertical else W) or xc + half >= (W if vertical else H):
            return float("nan")
        profiles.append(img[s, xc - half:xc + half + 1] if vertical else img[xc - half:xc + half + 1, s])
    if not profiles:
        return float("nan")
    return rise_width_10_90(np.mean(profiles, axis=0))


def edge_profile(img_luma: np.ndarray, g: BoardGeometry, half: int = PROFILE_HALF_PX,
                 middle: float = EDGE_MIDDLE_FRACTION, upsample: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """The mean normalised edge profile over every near-vertical board edge, aligned on each
    row's exact edge position: (offset px, level 0..1 dark to bright) at ``1/upsample`` px steps
    (for the figure that lays the simulated profile over the real one)."""
    c = _square_corners(g)
    offs = np.arange(-half * upsample, half * upsample + 1) / upsample
    acc, n = np.zeros_like(offs), 0
    for i in range(c.shape[0] - 1):
        for j in range(1, c.shape[1] - 1):
            a, b = c[i, j], c[i + 1, j]
            d = b - a
            v0, v1 = a[1] + (0.5 - middle / 2) * d[1], a[1] + (0.5 + middle / 2) * d[1]
            for v in range(int(np.ceil(v0)), int(np.floor(v1)) + 1):
                x = a[0] + (v - a[1]) / d[1] * d[0]
                xs = np.arange(int(x) - half - 1, int(x) + half + 3)
                if xs[0] < 0 or xs[-1] >= img_luma.shape[1] or not 0 <= v < img_luma.shape[0]:
                    continue
                prof = np.interp(x + offs, xs, img_luma[v, xs])
                lo, hi = prof[:upsample].mean(), prof[-upsample:].mean()
                if abs(hi - lo) < 1.0:
                    continue
                if hi < lo:
                    prof, lo, hi = prof[::-1], hi, lo
                acc += (prof - lo) / (hi - lo)
                n += 1
    return offs, (acc / max(n, 1))


@dataclass(frozen=True)
class StreamMeasurement:
    """The four quantities of one frame (or the medians over several frames)."""

    edge_10_90_px: float
    white_std_dn: float
    black_dn: float
    white_dn: float
    n_edges: int


def measure_board(img: np.ndarray, g: BoardGeometry) -> StreamMeasurement:
    """The four quantities of one checkerboard frame: median edge width, median white-patch std,
    median black and white patch levels (DN), and the number of edges measured."""
    y = luma(img)
    w = edge_widths(y, g)
    bm, wm, ws = square_patches(y, g)
    return StreamMeasurement(float(np.median(w)) if w.size else float("nan"),
                             float(np.median(ws)) if ws.size else float("nan"),
                             float(np.median(bm)) if bm.size else float("nan"),
                             float(np.median(wm)) if wm.size else float("nan"), int(w.size))
