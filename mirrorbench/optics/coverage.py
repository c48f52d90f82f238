"""View coverage: which ground points the forward view, the mirrored top view, or neither sees.

Computed analytically from the camera model, the camera mount and the mirror geometry (chief
rays, the mirror's Householder reflection and its rectangle; :func:`points_in_views`), never from
an image.

Frames and units: the drone hovers with its lens ``height_m`` above a flat floor (z = 0 in the
world frame: x forward along the heading, y left, z up), body pitch ``pitch_deg`` (nose up
positive, as ``rig.pitch_deg``). Ground distances (m) are horizontal, measured from the point
on the floor straight below the lens, along the heading. With the nominal geometry (mirror 30
deg, camera pitched 10 deg down, 1.5 m) the top view ends near 1.3 m and the forward view starts
near 2.4 m: the blind spot between them is real physics of that rig, not a bug.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mirrorbench.optics.camera import CameraModel
from mirrorbench.optics.mirror import MirrorGeometry, MirrorModel, points_in_views
from mirrorbench.transforms import R_WORLD_BODY_LEVEL as _R_WORLD_BODY_LEVEL
from mirrorbench.transforms import apply_T, inv_T, make_T, rot_x, rot_y
from mirrorbench.optics.scene_models import camera_model, camera_mount, mirror_model

VIEWS = ("forward", "mirror")


@dataclass(frozen=True)
class Coverage:
    """Ground intervals (metres, along the heading from the point below the lens).

    ``forward`` / ``mirror``: intervals ``(near, far)`` seen by each view's chief rays
    (``far`` is ``inf`` when the view still sees the ground at ``max_distance_m``); ``blind``:
    the gaps between the nearest and the farthest seen distance that no view sees (the blind
    spot); ``unseen_near_m``: ground closer than this is seen by neither view.

    The thin lens defocuses the split between the views over ``edge_blur_px`` (the mirror edge's
    circle of confusion), so each view also reaches a little past its chief-ray boundary through
    part of the aperture, blended with the other view at reduced contrast:
    ``forward_partial`` / ``mirror_partial`` are those ground intervals, and ``blind_strict``
    what is left of the blind spot, seen by no ray at all.
    """

    height_m: float
    pitch_deg: float
    forward: tuple
    mirror: tuple
    blind: tuple
    unseen_near_m: float
    max_distance_m: float
    forward_partial: tuple = ()
    mirror_partial: tuple = ()
    blind_strict: tuple = ()
    edge_blur_px: float = 0.0

    def view_at(self, distance_m: float) -> str:
        """'forward', 'mirror', 'both' or 'none' for a ground distance (m) along the heading."""
        f = any(a <= distance_m <= b for a, b in self.forward)
        m = any(a <= distance_m <= b for a, b in self.mirror)
        return "both" if f and m else "forward" if f else "mirror" if m else "none"

    @property
    def blind_spot_m(self) -> tuple | None:
        """The widest blind interval (near, far), or None if the views meet or overlap."""
        return max(self.blind, key=lambda ab: ab[1] - ab[0]) if self.blind else None


def T_world_cam_hover(mount, height_m: float, pitch_deg: float = 0.0, roll_deg: float = 0.0) -> np.ndarray:
    """4x4 camera (OpenCV) -> world for a drone at heading +x with its lens at (0, 0, height_m).

    Body attitude as ``Scene.T_world_body``: ``R_world_body = R_level @ rot_y(pitch) @ rot_x(roll)``.
    """
    T_body_cam = mount.T_body_cam
    R = _R_WORLD_BODY_LEVEL @ rot_y(math.radians(pitch_deg)) @ rot_x(math.radians(roll_deg))
    origin = np.array([0.0, 0.0, height_m]) - R @ T_body_cam[:3, 3]
    return make_T(R, origin) @ T_body_cam


def _geometry(mirror, mount) -> MirrorGeometry:
    return mirror if isinstance(mirror, MirrorGeometry) else mirror.geometry(mount)


def ground_views(camera: CameraModel, mount, mirror, height_m: float, ground_xy: np.ndarray,
                 pitch_deg: float = 0.0, roll_deg: float = 0.0, margin_px: float = 0.0) -> dict:
    """Which view sees each floor point ``ground_xy`` (N, 2) (world x forward, y left, m; lens
    above the origin). Returns ``{"forward": (N,) bool, "mirror": (N,) bool}``.

    ``mirror`` is a :class:`MirrorModel` (placed with ``mount``) or a :class:`MirrorGeometry`.
    """
    xy = np.atleast_2d(np.asarray(ground_xy, dtype=float))
    P_world = np.column_stack([xy, np.zeros(len(xy))])
    T_cam_world = inv_T(T_world_cam_hover(mount, height_m, pitch_deg, roll_deg))
    v = points_in_views(camera, _geometry(mirror, mount), apply_T(T_cam_world, P_world), margin_px)
    return {k: v[k]["visible"] for k in VIEWS}


def split_distance_px(split_rows: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Signed perpendicular distance (pixels) of pixels ``uv`` (N, 2) from the view split given
    by ``split_rows`` (W,) (``MirrorGeometry.split_rows``): positive below it (forward side),
    negative above (mirror side); NaN where there is no split or no pixel."""
    rows = np.asarray(split_rows, dtype=float)
    uv = np.atleast_2d(np.asarray(uv, dtype=float))
    cols = np.arange(len(rows), dtype=float)
    ok = np.isfinite(rows)
    out = np.full(len(uv), np.nan)
    if not ok.any():
        return out
    slope = np.gradient(np.where(ok, rows, np.interp(cols, cols[ok], rows[ok])))
    good = np.isfinite(uv).all(axis=1)
    u = np.clip(uv[good, 0], cols[ok][0], cols[ok][-1])
    s = np.interp(u, cols[ok], rows[ok])
    k = np.interp(u, cols, slope)
    out[good] = (uv[good, 1] - s) / np.sqrt(1.0 + k * k)
    return out


def _partial_views(camera, geom, P_cam, split_rows, blur_px) -> dict:
    """(N,) bool per view: the point's image lies beyond the split on the other view's side but
    within half the edge blur of it (seen through part of the aperture only), inside the image."""
    out = {}
    for view, Q in (("forward", P_cam), ("mirror", apply_T(geom.reflection_T, P_cam))):
        uv = camera.project(Q)
        inside = ((Q[:, 2] > 0) & np.isfinite(uv).all(axis=1) & (uv[:, 0] >= -0.5)
                  & (uv[:, 0] <= camera.width - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= camera.height - 0.5))
        sd = split_distance_px(split_rows, uv)
        beyond = -sd if view == "forward" else sd  # > 0: on the other view's side
        out[view] = inside & (beyond > 0) & (beyond < blur_px / 2.0)
    if not geom.enabled:
        out = {k: np.zeros(len(P_cam), bool) for k in VIEWS}
    return out


def _runs(d: np.ndarray, mask: np.ndarray) -> list[tuple[int, int]]:
    """Index runs [i, j] (inclusive) where ``mask`` is True."""
    idx = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return [(int(a), int(b) - 1) for a, b in zip(idx[::2], idx[1::2])]


def view_coverage(camera: CameraModel, mount, mirror, height_m: float, pitch_deg: float = 0.0,
                  roll_deg: float = 0.0, max_distance_m: float = 50.0, resolution_m: float = 1e-4,
                  margin_px: float = 0.0) -> Coverage:
    """Ground intervals along the heading seen by each view, and the blind spot between them.

    The heading line is sampled (geometrically, 1 mm near the drone), each run boundary is
    then refined by bisection to ``resolution_m``. Returns a :class:`Coverage`.
    """
    if height_m <= 0:
        raise ValueError(f"height_m must be > 0, got {height_m}")
    geom = _geometry(mirror, mount)
    rows = geom.split_rows(camera) if geom.enabled else np.full(camera.width, np.nan)
    blur = geom.edge_blur_px(camera) if geom.enabled else 0.0
    T_cam_world = inv_T(T_world_cam_hover(mount, height_m, pitch_deg, roll_deg))
    d = np.unique(np.concatenate([np.arange(0.0, min(10.0, max_distance_m), 1e-3),
                                  np.geomspace(min(10.0, max_distance_m), max_distance_m, 2000)]))

    def vis(view, dist):
        dist = np.atleast_1d(dist)
        if view.endswith("_partial"):
            P = apply_T(T_cam_world, np.column_stack([dist, np.zeros_like(dist), np.zeros_like(dist)]))
            return _partial_views(camera, geom, P, rows, blur)[view.removesuffix("_partial")]
        pts = np.column_stack([dist, np.zeros_like(dist)])
        return ground_views(camera, mount, geom, height_m, pts, pitch_deg, roll_deg, margin_px)[view]

    def refine(view, a, b, a_in):
        """Boundary between d=a and d=b (one inside, one outside)."""
        while b - a > resolution_m:
            m = 0.5 * (a + b)
            if bool(vis(view, m)[0]) == a_in:
                a = m
            else:
                b = m
        return 0.5 * (a + b)

    out = {}
    for view in (*VIEWS, "forward_partial", "mirror_partial"):
        mask = vis(view, d)
        ivs = []
        for i, j in _runs(d, mask):
            near = d[i] if i == 0 else refine(view, d[i - 1], d[i], False)
            far = math.inf if j == len(d) - 1 else refine(view, d[j], d[j + 1], True)
            ivs.append((float(near), float(far)))
        out[view] = tuple(ivs)
    seen = sorted(out["forward"] + out["mirror"])
    blind, unseen_near = [], (seen[0][0] if seen else math.inf)
    reach = seen[0][1] if seen else math.inf
    for a, b in seen[1:]:
        if a > reach:
            blind.append((float(reach), float(a)))
        reach = max(reach, b)
    strict = []
    for a, b in blind:  # remove the partially seen parts from each blind interval
        pieces = [(a, b)]
        for pa, pb in out["forward_partial"] + out["mirror_partial"]:
            pieces = [q for (x, y) in pieces for q in ((x, min(y, pa)), (max(x, pb), y)) if q[1] > q[0]]
        strict += pieces
    return Coverage(height_m=float(height_m), pitch_deg=float(pitch_deg), forward=out["forward"],
                    mirror=out["mirror"], blind=tuple(blind), unseen_near_m=float(unseen_near),
                    max_distance_m=float(max_distance_m), forward_partial=out["forward_partial"],
                    mirror_partial=out["mirror_partial"], blind_strict=tuple(strict),
                    edge_blur_px=float(blur))


def scene_coverage(scene, height_m: float | None = None, pitch_deg: float | None = None, **kw) -> Coverage:
    """:func:`view_coverage` for a scene's camera, mount and mirror (rig height/pitch by default)."""
    return view_coverage(camera_model(scene), camera_mount(scene), mirror_model(scene),
                         scene.rig.height_m if height_m is None else height_m,
                         scene.rig.pitch_deg if pitch_deg is None else pitch_deg, **kw)


def ground_coverage_map(camera: CameraModel, mount, mirror, height_m: float, x_m=(0.0, 10.0),
                        y_m=(-3.0, 3.0), step_m: float = 0.02, pitch_deg: float = 0.0,
                        roll_deg: float = 0.0) -> dict:
    """Per-floor-point coverage on a grid (world x forward, y left, metres, lens above origin).

    Returns ``{"x": (nx,), "y": (ny,), "forward": (ny, nx) bool, "mirror": (ny, nx) bool}``.
    """
    xs = np.arange(x_m[0], x_m[1] + 1e-12, step_m)
    ys = np.arange(y_m[0], y_m[1] + 1e-12, step_m)
    X, Y = np.meshgrid(xs, ys)
    v = ground_views(camera, mount, mirror, height_m, np.column_stack([X.ravel(), Y.ravel()]),
                     pitch_deg, roll_deg)
    return {"x": xs, "y": ys, **{k: v[k].reshape(X.shape) for k in VIEWS}}


def marker_boundary_cam(T_cam_marker: np.ndarray, side_m: float, samples_per_edge: int = 8) -> np.ndarray:
    """(4 * samples_per_edge, 3) points on the square's boundary (corners included), camera frame."""
    h = side_m / 2.0
    c = np.array([[-h, h], [h, h], [h, -h], [-h, -h]])
    t = np.linspace(0.0, 1.0, samples_per_edge, endpoint=False)[:, None]
    pts = np.concatenate([c[i] + t * (c[(i + 1) % 4] - c[i]) for i in range(4)])
    return apply_T(T_cam_marker, np.column_stack([pts, np.zeros(len(pts))]))


def marker_fully_seen(camera: CameraModel, geometry: MirrorGeometry, T_cam_marker: np.ndarray,
                      side_m: float, margin_px: float = 0.0, samples_per_edge: int = 8) -> dict:
    """Whether the whole square marker (side ``side_m``, pose ``T_cam_marker``: marker -> real
    camera) is seen in each view: ``{"forward": bool, "mirror": bool}``.

    Every sample of the marker's boundary must be visible in that view; the regions involved
    (image, mirror cone) are convex in the corresponding space, so the interior follows.
    """
    P = marker_boundary_cam(T_cam_marker, side_m, samples_per_edge)
    v = points_in_views(camera, geometry, P, margin_px)
    return {k: bool(v[k]["visible"].all()) for k in VIEWS}


def plot_coverage(camera: CameraModel, mount, mirror, heights_m=None, pitch_deg: float = 0.0,
                  max_distance_m: float = 12.0, ax=None, path=None):
    """Bar plot of the ground intervals of each view and the blind spot vs drone height.

    ``heights_m`` defaults to 0.5-3 m every 0.25 m. Returns the matplotlib Figure; saves it to
    ``path`` when given.
    """
    import matplotlib

    if ax is None:
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    heights = np.arange(0.5, 3.0 + 1e-9, 0.25) if heights_m is None else np.asarray(heights_m, float)
    fig, ax = (plt.subplots(figsize=(8, 5)) if ax is None else (ax.figure, ax))
    bar = 0.8 * (heights[1] - heights[0] if len(heights) > 1 else 0.2)
    colours = {"mirror": "tab:blue", "forward": "tab:green", "blind": "tab:red"}
    labels = {"mirror": "top view (mirror)", "forward": "forward view", "blind": "blind spot"}
    used = set()
    for h in heights:
        cov = view_coverage(camera, mount, mirror, float(h), pitch_deg, max_distance_m=max_distance_m)
        for key in ("mirror", "forward", "blind", "mirror_partial", "forward_partial"):
            base = key.split("_")[0]
            partial = key.endswith("_partial")
            for a, b in getattr(cov, key):
                b = min(b, max_distance_m)
                if b <= a:
                    continue
                lab = (f"{labels[base]}, defocused edge" if partial else labels[base])
                ax.barh(h, b - a, left=a, height=bar * (0.5 if base == "blind" else 1.0),
                        color=colours[base], alpha=0.35 if partial else 0.8, hatch="//" if partial else None,
                        label=None if lab in used else lab)
                used.add(lab)
    ax.set_xlabel("ground distance along the heading from below the lens (m)")
    ax.set_ylabel("camera height above the floor (m)")
    ax.set_xlim(0, max_distance_m)
    ax.set_title(f"View coverage (body pitch {pitch_deg:g} deg)")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=3, fontsize="small", frameon=False)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig
