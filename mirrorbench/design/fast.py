"""The optics level: a design's objectives from the optics model and the measured detection limits.

No image is rendered. Frames and units as :mod:`mirrorbench.optics.coverage`: world x forward
along the heading, y left, z up, floor z = 0, the lens ``h`` above the origin, the drone level;
a marker lies flat on the floor with its centre ``d`` ahead (horizontal distance, m).

Objectives and what each is computed from:

- ``blind_spot_m``: total length of the floor along the heading that neither view's chief rays
  see, between the nearest and the farthest seen distance, at the flight height
  (:func:`mirrorbench.optics.coverage.view_coverage`; ``blind_near_m`` / ``blind_far_m`` the widest
  gap) -- the quantity reports/coverage tabulates.
- ``range_50_m`` / ``range_90_m``: the farthest distance at which the outer marker, wholly inside
  the forward view, is detected at rate 0.5 / 0.9 (:mod:`.limits`), ``_lo`` / ``_hi`` from the
  limits' interval ends; ``range_limited_by`` says whether pixels or the view's far edge set it.
- ``pose_error_cm``: top-view translation error at the touchdown heights with the marker at the
  centre of the top view's floor footprint (the outer part if it is detected at rate >= 0.5
  there, else the inner): corner noise ``sigma`` (px per coordinate) propagated through the
  pose's Jacobian (first order, ``sigma^2 (J^T J)^-1``), the RMS of the 3-D error; the worst of
  the heights (NaN where no part is detected at one of them).
- ``no_marker_frac``: along the nominal landing (approach at the flight height from
  ``landing.start_distance_m`` until the marker is at the top-view footprint's centre, then the
  straight descent keeping it there down to the lowest touchdown height), the share of the path
  (constant speed: of the time) where no part is detected at rate >= 0.5 in any view.
- ``detect_gap_m``: along the approach, the gap between the farthest top-view detection and the
  nearest forward detection (rate >= 0.5): the blind spot a 25 cm marker really has; the rendered
  level measures the same.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mirrorbench.optics import camera_model, camera_mount, mirror_model
from mirrorbench.optics.coverage import T_world_cam_hover, marker_boundary_cam, view_coverage
from mirrorbench.optics.mirror import points_in_views
from mirrorbench.transforms import apply_T, inv_T, make_T

from mirrorbench.design.space import CELLS_ACROSS, inner_marker_m, mass_g, mirror_frame_share, scene_overrides

#: Flat marker, printed top away from the drone (as ``Scene.T_world_marker`` at tilt 0, yaw 0).
R_WORLD_MARKER_FLAT = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
SAMPLES_PER_EDGE = 8
PAPER_TOP_LEVEL = 0.5


@dataclass
class Context:
    """What every evaluation needs (picklable: sent to worker processes)."""

    space: object
    model: object           # limits.DetectionModel
    corner_sigma_px: float  # per coordinate
    base_scene: object


def corner_sigma_from_detections(path) -> tuple[float, float]:
    """(median corner RMSE px, per-coordinate sigma = RMSE / sqrt 2) of the correct detections of
    a run's ``detections.parquet`` (real detectors only; the ``gt`` pseudo-detector is exact)."""
    import pandas as pd

    d = pd.read_parquet(path, columns=["detector", "correct", "corner_rmse_px"])
    d = d[d["correct"] & (d["detector"] != "gt")]
    rmse = float(d["corner_rmse_px"].median())
    return rmse, rmse / math.sqrt(2.0)


def make_context(space) -> Context:
    from mirrorbench.design.limits import DetectionModel

    f = space.file.fast
    model = DetectionModel.from_csv(space.resolve(f.limits_csv))
    if f.corner_rmse_px > 0:
        sigma = f.corner_rmse_px / math.sqrt(2.0)
    else:
        sigma = corner_sigma_from_detections(space.resolve(f.pose_detections))[1]
    return Context(space=space, model=model, corner_sigma_px=sigma, base_scene=space.base_scene())


def design_scene(ctx: Context, design: dict):
    return ctx.base_scene.with_overrides(scene_overrides(design))


# ----------------------------------------------------------------------------- marker images
def marker_views(camera, mount, geom, heights, distances, side_m: float) -> dict:
    """Per sample (height h_i, marker centre d_i ahead, flat) and view: ``in_view`` (the whole
    square), ``g_px`` (sqrt of the projected area), ``c`` (short / long side), ``short_px``,
    ``depth_m`` (the marker centre's depth along the (virtual) optical axis) and ``corners``
    (N, 4, 2). Arrays of shape (N,)."""
    h = np.atleast_1d(np.asarray(heights, float))
    d = np.atleast_1d(np.asarray(distances, float))
    h, d = np.broadcast_arrays(h, d)
    n = len(h)
    X = marker_boundary_cam(np.eye(4), side_m, SAMPLES_PER_EDGE)          # marker frame
    T0 = T_world_cam_hover(mount, 0.0)
    R_cw = T0[:3, :3].T
    Pw = (R_WORLD_MARKER_FLAT @ X.T).T[None, :, :] + np.stack([d, np.zeros(n), np.zeros(n)], 1)[:, None, :]
    o = T0[:3, 3][None, :] + np.stack([np.zeros(n), np.zeros(n), h], 1)
    P = np.einsum("ij,nkj->nki", R_cw, Pw - o[:, None, :])                 # (n, k, 3) camera frame
    k = P.shape[1]
    with np.errstate(invalid="ignore", divide="ignore"):
        v = points_in_views(camera, geom, P.reshape(-1, 3))
    centre = P.mean(axis=1)
    out = {}
    for view in ("forward", "mirror"):
        vis = v[view]["visible"].reshape(n, k).all(axis=1)
        px = v[view]["px"].reshape(n, k, 2)[:, ::SAMPLES_PER_EDGE]            # the 4 corners
        e = np.linalg.norm(np.roll(px, -1, axis=1) - px, axis=2)
        sa, sb = 0.5 * (e[:, 0] + e[:, 2]), 0.5 * (e[:, 1] + e[:, 3])
        x, y = px[..., 0], px[..., 1]
        area = 0.5 * np.abs((x * np.roll(y, -1, 1) - np.roll(x, -1, 1) * y).sum(1))
        cen = centre if view == "forward" else apply_T(geom.reflection_T, centre)
        with np.errstate(invalid="ignore", divide="ignore"):
            out[view] = {"in_view": vis, "g_px": np.sqrt(area), "c": np.minimum(sa, sb) / np.maximum(sa, sb),
                         "short_px": np.minimum(sa, sb), "depth_m": cen[:, 2], "corners": px}
    return out


def part_rates(ctx: Context, camera, mount, geom, design, heights, distances, kind="nominal") -> dict:
    """{(part, view): rate (N,)} for the outer and (nested) inner part; 0 where not wholly in view."""
    parts = [("outer", float(design["outer_marker_m"]))]
    if inner_marker_m(design) > 0:
        parts.append(("inner", inner_marker_m(design)))
    cells = CELLS_ACROSS[design["dictionary"]]
    dic = design["dictionary"]
    out = {}
    for part, side in parts:
        mv = marker_views(camera, mount, geom, heights, distances, side)
        for view, m in mv.items():
            blur = camera.defocus_blur_px(np.where(m["depth_m"] > 0, m["depth_m"], np.nan))
            p = ctx.model.rate(dic, m["g_px"], m["c"], np.nan_to_num(blur, nan=np.inf), m["short_px"] / cells, kind)
            out[(part, view)] = np.where(m["in_view"], p, 0.0)
    return out


# ----------------------------------------------------------------------------- pose error
def _corners_image(camera, geom, t, rotvec, R0, X, view):
    from scipy.spatial.transform import Rotation

    P = t[None, :] + (Rotation.from_rotvec(rotvec).as_matrix() @ R0 @ X.T).T
    if view == "mirror":
        P = apply_T(geom.reflection_T, P)
    return camera.project(P).ravel()


def pose_error_cm(camera, geom, T_cam_marker: np.ndarray, side_m: float, sigma_px: float, view: str = "mirror") -> float:
    """RMS 3-D translation error (cm) of a square marker's pose from its 4 corners with i.i.d.
    Gaussian corner noise ``sigma_px`` per coordinate, to first order (``sigma^2 (J^T J)^-1``,
    J: corner pixels w.r.t. the marker centre (camera frame) and a rotation vector about it)."""
    h = side_m / 2.0
    X = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
    R0, t0 = T_cam_marker[:3, :3], T_cam_marker[:3, 3]
    x0 = np.zeros(6)
    J = np.zeros((8, 6))
    for i in range(6):
        eps = 1e-6
        dp, dm = x0.copy(), x0.copy()
        dp[i] += eps
        dm[i] -= eps
        J[:, i] = (_corners_image(camera, geom, t0 + dp[:3], dp[3:], R0, X, view)
                   - _corners_image(camera, geom, t0 + dm[:3], dm[3:], R0, X, view)) / (2 * eps)
    try:
        cov = sigma_px ** 2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return math.nan
    return float(100.0 * math.sqrt(max(0.0, np.trace(cov[:3, :3]))))


def T_cam_marker_flat(mount, height_m: float, distance_m: float) -> np.ndarray:
    """The flat marker ``distance_m`` ahead of a level drone with its lens ``height_m`` up."""
    return inv_T(T_world_cam_hover(mount, height_m)) @ make_T(R_WORLD_MARKER_FLAT, [distance_m, 0.0, 0.0])


# ----------------------------------------------------------------------------- footprints
def mirror_centre_fn(camera, mount, geom, h_lo: float, h_hi: float):
    """x_c(h): the centre of the top view's floor footprint along the heading (m). Every chief ray
    has a fixed direction in the body frame, so each footprint edge is affine in the height: two
    coverages give it exactly (None if the top view misses the floor)."""
    pts = []
    for h in (h_lo, h_hi if h_hi > h_lo else h_lo + 1.0):
        cov = view_coverage(camera, mount, geom, h, max_distance_m=max(5.0, 6 * h), resolution_m=1e-4)
        if not cov.mirror:
            return None
        a, b = max(cov.mirror, key=lambda ab: ab[1] - ab[0])
        pts.append((h, 0.5 * (a + b)))
    (h1, x1), (h2, x2) = pts
    return lambda h: x1 + (np.asarray(h, float) - h1) * (x2 - x1) / (h2 - h1)


# ----------------------------------------------------------------------------- evaluation
def evaluate_design(ctx: Context, design: dict) -> dict:
    """Every optics-level column of one design (see the module doc)."""
    sp = ctx.space.file
    scene = design_scene(ctx, design)
    cam, mount = camera_model(scene), camera_mount(scene)
    geom = mirror_model(scene).geometry(mount)
    H = float(design["height_m"])
    row = {"inner_marker_m": inner_marker_m(design), "mass_g": mass_g(design, sp.mass),
           "mirror_frame_share": mirror_frame_share(scene)}
    cov = view_coverage(cam, mount, geom, H, max_distance_m=sp.fast.max_distance_m, resolution_m=1e-3)
    row["blind_spot_m"] = float(sum(b - a for a, b in cov.blind))
    wide = cov.blind_spot_m
    row["blind_near_m"], row["blind_far_m"] = (wide if wide else (math.nan, math.nan))
    top = max(cov.mirror, key=lambda ab: ab[1] - ab[0]) if cov.mirror else (math.nan, math.nan)
    fwd = max(cov.forward, key=lambda ab: ab[1] - ab[0]) if cov.forward else (math.nan, math.nan)
    row.update(top_near_m=top[0], top_far_m=top[1], forward_near_m=fwd[0], forward_far_m=min(fwd[1], sp.fast.max_distance_m))
    row["has_top_view"] = bool(cov.mirror)

    # the approach at the flight height
    step = sp.fast.distance_step_m
    d = np.arange(step, sp.fast.max_distance_m + 1e-9, step)
    rates = {kind: part_rates(ctx, cam, mount, geom, design, H, d, kind) for kind in ("nominal", "hard", "easy")}
    r = rates["nominal"]
    fwd_p = {kind: np.max([v for (p, vw), v in rates[kind].items() if vw == "forward"], axis=0) for kind in rates}
    top_p = np.max([v for (p, vw), v in r.items() if vw == "mirror"], axis=0)
    outer_fwd_vis = marker_views(cam, mount, geom, H, d, float(design["outer_marker_m"]))["forward"]["in_view"]
    for q, tag in ((0.5, "50"), (0.9, "90")):
        for kind, suf in (("nominal", ""), ("hard", "_lo"), ("easy", "_hi")):
            ok = fwd_p[kind] >= q
            row[f"range_{tag}{suf}_m"] = float(d[ok].max()) if ok.any() else 0.0
        i = np.flatnonzero(fwd_p["nominal"] >= q)
        row[f"range_{tag}_limited_by"] = ("none" if not len(i) else
                                          "view" if i[-1] + 1 < len(d) and not outer_fwd_vis[i[-1] + 1] else "pixels")
    top_far = float(d[top_p >= PAPER_TOP_LEVEL].max()) if (top_p >= PAPER_TOP_LEVEL).any() else 0.0
    fwd_ok = fwd_p["nominal"] >= PAPER_TOP_LEVEL
    fwd_near = float(d[fwd_ok].min()) if fwd_ok.any() else math.nan
    row["detect_gap_m"] = max(0.0, fwd_near - top_far) if math.isfinite(fwd_near) else math.nan
    row["top_detect_far_m"], row["forward_detect_near_m"] = top_far, fwd_near
    fx = float(cam.fx)
    u50, u90 = ctx.model.upright_range_m(design["dictionary"], fx, float(design["outer_marker_m"]))
    row["range_upright_50_m"], row["range_upright_90_m"] = u50, u90

    # touchdown: pose error with the marker at the top view's centre
    td = sorted(sp.landing.touchdown_heights_m)
    xc = mirror_centre_fn(cam, mount, geom, td[0], H)
    errs, parts_used = [], []
    for ht in td:
        if xc is None:
            errs.append(math.nan)
            parts_used.append("none")
            continue
        x = float(xc(ht))
        rt = part_rates(ctx, cam, mount, geom, design, ht, x)
        part = next((p for p in ("outer", "inner") if rt.get((p, "mirror"), [0.0])[0] >= PAPER_TOP_LEVEL), None)
        if part is None:
            errs.append(math.nan)
            parts_used.append("none")
            continue
        side = float(design["outer_marker_m"]) if part == "outer" else inner_marker_m(design)
        errs.append(pose_error_cm(cam, geom, T_cam_marker_flat(mount, ht, x), side, ctx.corner_sigma_px))
        parts_used.append(part)
    for ht, e, p in zip(td, errs, parts_used):
        row[f"pose_error_h{round(ht * 100):03d}_cm"] = e
    row["pose_parts"] = " ".join(parts_used)
    row["pose_error_cm"] = float(max(errs)) if all(math.isfinite(e) for e in errs) else math.nan

    # the nominal landing path
    if xc is None:
        row["no_marker_frac"] = 1.0
    else:
        hs, ds = landing_path(sp.landing, H, xc)
        rp = part_rates(ctx, cam, mount, geom, design, hs, ds)
        seen = np.max(list(rp.values()), axis=0) >= PAPER_TOP_LEVEL
        row["no_marker_frac"] = float(1.0 - seen.mean())
        row["landing_path_m"] = float(path_length(hs, ds))
    return row


def landing_path(landing, H: float, xc) -> tuple[np.ndarray, np.ndarray]:
    """(heights, marker distances ahead) sampled every ``landing.path_step_m`` along the nominal
    landing: the approach at ``H`` from ``start_distance_m`` to ``xc(H)``, then the straight
    descent (``xc`` is affine) to ``xc(h_min)`` at the lowest touchdown height."""
    h_min = min(landing.touchdown_heights_m)
    x_top = float(xc(H))
    x_end = float(xc(h_min))
    step = landing.path_step_m
    a_len = max(0.0, landing.start_distance_m - x_top)
    n_a = max(1, int(round(a_len / step)))
    da = np.linspace(landing.start_distance_m, x_top, n_a, endpoint=False) if a_len > 0 else np.zeros(0)
    d_len = math.hypot(H - h_min, x_top - x_end)
    n_d = max(2, int(round(d_len / step)) + 1)
    t = np.linspace(0.0, 1.0, n_d)
    hs = np.concatenate([np.full(len(da), H), H + t * (h_min - H)])
    ds = np.concatenate([da, x_top + t * (x_end - x_top)])
    return hs, ds


def path_length(hs, ds) -> float:
    return float(np.hypot(np.diff(hs), np.diff(ds)).sum())


def approach_rate_curves(ctx: Context, design: dict, step_m: float = 0.05):
    """Predicted detection rate along the approach at the flight height, per view (the best
    part), nominal and the limits' interval ends: DataFrame ``distance_m, p_forward, p_forward_lo,
    p_forward_hi, p_top, p_top_lo, p_top_hi``."""
    import pandas as pd

    scene = design_scene(ctx, design)
    cam, mount = camera_model(scene), camera_mount(scene)
    geom = mirror_model(scene).geometry(mount)
    d = np.arange(step_m, ctx.space.file.fast.max_distance_m + 1e-9, step_m)
    out = {"distance_m": d}
    for kind, suf in (("nominal", ""), ("hard", "_lo"), ("easy", "_hi")):
        r = part_rates(ctx, cam, mount, geom, design, float(design["height_m"]), d, kind)
        out[f"p_forward{suf}"] = np.max([v for (p, vw), v in r.items() if vw == "forward"], axis=0)
        out[f"p_top{suf}"] = np.max([v for (p, vw), v in r.items() if vw == "mirror"], axis=0)
    return pd.DataFrame(out)
