"""Render noise next to the sensor's noise, per image region, in linear light.

A Monte Carlo render is an estimate: its pixel noise must stay well below what the camera's own
sensor adds, or the benchmark scores the renderer instead of the camera. :func:`noise_budget`
renders a scene's frame with two (or more) seeds, measures the seed-to-seed noise in four regions
and puts the sensor model's noise at the same pixels next to it; with ``reference_spp`` it also
compares each region's mean with a high-spp reference (rendered through crop windows, so a
1024-spp reference of the regions costs a fraction of a full frame).

Regions (:func:`region_masks`; pixel classes from the chief rays of nine points per pixel --
its centre and the corners and edge midpoints of a square of half-side ``0.5 + r`` px, ``r`` the
thin lens's circle-of-confusion radius at that pixel's depth plus ``edge_margin_px`` -- traced
through the mirror onto the floor / marker plane; all nine must agree, so no pixel of a region
sees, through its own area or the lens aperture, another class):

- ``lit_floor``: floor (not the marker sheet) within ``floor_radius_m`` (horizontal) of the
  marker centre, any view, lit: the centre and corners of every light panel (indoor) or the sun
  (outdoor) are unoccluded by the scene's boxes.
- ``marker_white`` / ``marker_black``: the sheet's white (paper, quiet zone included) and black
  (ink) texels, lit.
- ``mirror_view``: lit floor of the mirror (top) view inside a window of ``mirror_window_px``
  (at 960x720; scaled with the frame) centred on the middle of the mirror view's centre column.

Noise, per region (``mean`` over pixels and the three channels):

- ``render_noise_rel``: ``sqrt(mean(var)) / mean``, ``var`` the per-pixel, per-channel variance
  over the seeds (unbiased, ``ddof = 1``), ``mean`` the seeds' mean render: the relative noise of
  ONE render at ``spp``.
- ``sensor_shot_noise_rel``: ``sqrt(mean(e)) / mean(e)``, ``e`` the electrons the sensor model
  (the scene's ``[sensor]`` section, auto exposure converged on this frame, whether or not the
  section is enabled) collects at those pixels from the reference (or the seeds' mean);
  ``sensor_total_noise_rel`` adds read noise and the ADC's quantisation (``1/12`` DN^2).
- ``mean_diff_rel``: ``(mean - reference mean) / reference mean`` (NaN without a reference);
  ``mean_diff_sigma``: that difference over its standard error (the seeds' noise averaged over
  the region's pixels, pixels taken as independent).
"""

from __future__ import annotations

import time

import numpy as np

from mirrorbench.config.tello import REFERENCE_WIDTH_PX
from mirrorbench.errors import InputError
from mirrorbench.markers import marker_model
from mirrorbench.optics import camera_model, camera_mount, mirror_model

#: The regions of :func:`region_masks`, in the order of the table.
REGIONS = ("lit_floor", "marker_white", "marker_black", "mirror_view")
#: Columns of the table :func:`noise_budget` returns (one row per region), a fixed contract.
COLUMNS = ("region", "n_pixels", "mean", "render_noise_rel", "sensor_shot_noise_rel", "sensor_total_noise_rel",
           "noise_ratio", "reference_mean", "mean_diff_rel", "mean_diff_sigma")
#: Unit offsets whose chief rays (scaled by the pixel's half-footprint) classify a pixel.
_SUBPIXEL = np.array([[0.0, 0.0], [-1, -1], [1, -1], [-1, 1], [1, 1], [0, -1], [0, 1], [-1, 0], [1, 0]], float)
_FLOOR, _WHITE, _BLACK, _OTHER = 0, 1, 2, 3


# --------------------------------------------------------------------------- ray geometry
def _box_frames(scene):
    """(T_box_world, half sizes) of the scene's boxes (distractors): axis-aligned in their frame."""
    from mirrorbench.transforms import inv_T, make_T, rot_z

    out = []
    for d in scene.distractors:
        sx, sy, sz = d.size_m
        T = make_T(rot_z(np.radians(d.yaw_deg)), [d.position_m[0], d.position_m[1], d.position_m[2] + sz / 2])
        out.append((inv_T(T), np.array([sx, sy, sz]) / 2))
    return out


def _hits_boxes(o, d, t_max, boxes) -> np.ndarray:
    """(N,) bool: the segments ``o + t d``, ``0 < t < t_max`` (world, N x 3), cross a box."""
    hit = np.zeros(len(o), dtype=bool)
    for T_bw, half in boxes:
        ob = o @ T_bw[:3, :3].T + T_bw[:3, 3]
        db = d @ T_bw[:3, :3].T
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (-half - ob) / db
            t2 = (half - ob) / db
        lo = np.nanmax(np.minimum(t1, t2), axis=1)
        hi = np.nanmin(np.maximum(t1, t2), axis=1)
        hit |= (hi >= np.maximum(lo, 1e-6)) & (lo < t_max)
    return hit


def _light_points(scene) -> tuple[np.ndarray, bool]:
    """Points (M, 3) on the lights (panel centres and corners), or the direction to the sun (1, 3)
    with ``directional = True``."""
    lit = scene.lighting
    if lit.kind == "outdoor":
        el, az = np.radians(lit.sun_elevation_deg), np.radians(lit.sun_azimuth_deg)
        return np.array([[np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)]]), True
    pts = []
    for p in lit.panels:
        c = np.asarray(p.position_m, dtype=float)
        hw, hh = p.size_m[0] / 2 * 0.98, p.size_m[1] / 2 * 0.98
        pts += [c, c + [-hw, -hh, 0], c + [hw, -hh, 0], c + [-hw, hh, 0], c + [hw, hh, 0]]
    return np.array(pts).reshape(-1, 3), False


def _trace(scene, camera, geom, T_world_cam, T_world_marker, uv, want_lit=True):
    """Classify the chief rays through pixels ``uv`` (N, 2): (kind, lit, mirror, p_world); ``lit``
    is all True unless ``want_lit``."""
    from mirrorbench.transforms import inv_T

    rays = camera.pixel_rays(uv)
    n = len(rays)
    zero = np.zeros_like(rays)
    mirror, _, p_m = geom.ray_hits(zero, rays)
    nrm = geom.normal_cam
    d_ref = rays - 2.0 * (rays @ nrm)[:, None] * nrm
    o_c = np.where(mirror[:, None], p_m, zero)
    d_c = np.where(mirror[:, None], d_ref, rays)
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
    o = o_c @ R.T + t
    d = d_c @ R.T
    # The marker's plane, then the floor (z = 0): whichever the ray meets first.
    T_mw = inv_T(T_world_marker)
    om, dm = o @ T_mw[:3, :3].T + T_mw[:3, 3], d @ T_mw[:3, :3].T
    with np.errstate(divide="ignore", invalid="ignore"):
        t_mk = -om[:, 2] / dm[:, 2]
        t_fl = -o[:, 2] / d[:, 2]
    marker = marker_model(scene)
    ppc = int(scene.marker.px_per_inner_cell)
    tex = marker.texture(ppc)
    ext = marker.texture_extent_m(ppc)
    pm = om + t_mk[:, None] * dm
    on_sheet = (t_mk > 0) & (np.abs(pm[:, 0]) <= ext / 2) & (np.abs(pm[:, 1]) <= ext / 2) & (om[:, 2] > 0)
    floor_ok = (t_fl > 0) & (d[:, 2] < 0)
    room = getattr(scene, "room", None)
    p_fl = o + t_fl[:, None] * d
    if room is not None and room.enabled:
        (x0, x1), (y0, y1) = room_bounds(room)
        floor_ok &= (p_fl[:, 0] > x0) & (p_fl[:, 0] < x1) & (p_fl[:, 1] > y0) & (p_fl[:, 1] < y1)
    use_marker = on_sheet & (~floor_ok | (t_mk <= t_fl + 1e-9))
    t_hit = np.where(use_marker, t_mk, t_fl)
    p = o + t_hit[:, None] * d
    kind = np.full(n, _OTHER)
    kind[floor_ok & ~on_sheet] = _FLOOR
    N = tex.shape[0]
    col = np.clip(np.floor((pm[:, 0] + ext / 2) / ext * N).astype(int), 0, N - 1)
    row = np.clip(np.floor((ext / 2 - pm[:, 1]) / ext * N).astype(int), 0, N - 1)
    white = tex[row, col] >= 128
    kind[use_marker & white] = _WHITE
    kind[use_marker & ~white] = _BLACK
    boxes = _box_frames(scene)
    hit_t = np.where(kind != _OTHER, t_hit, np.inf)
    blocked = _hits_boxes(o, d, hit_t, boxes) if boxes else np.zeros(n, dtype=bool)
    kind[blocked] = _OTHER
    # Lit: every light point is visible (boxes only: the room's walls do not shadow the floor).
    lit = np.ones(n, dtype=bool)
    pts, directional = _light_points(scene)
    if boxes and want_lit:
        for q in pts:
            if directional:
                seg_d, seg_t = np.broadcast_to(q, p.shape), np.full(n, np.inf)
            else:
                seg = q - p
                seg_t = np.linalg.norm(seg, axis=1)
                seg_d = seg / np.maximum(seg_t, 1e-12)[:, None]
            lit &= ~_hits_boxes(p + 1e-6 * seg_d, seg_d, seg_t, boxes)
    return kind, lit, mirror, p


def room_bounds(room) -> tuple[tuple[float, float], tuple[float, float]]:
    """((x_min, x_max), (y_min, y_max)) of a room's floor, world metres."""
    cx, cy = room.centre_m
    sx, sy = room.size_m
    return (cx - sx / 2, cx + sx / 2), (cy - sy / 2, cy + sy / 2)


def region_masks(scene, camera=None, T_world_body=None, T_world_marker=None, floor_radius_m: float = 0.75,
                 mirror_window_px=(192, 96), edge_margin_px: float = 0.25) -> dict:
    """Boolean (H, W) masks of :data:`REGIONS` for one frame (see the module docstring).

    ``camera`` defaults to ``camera_model(scene)``, the poses to the scene's.
    """
    camera = camera_model(scene) if camera is None else camera
    T_world_body = scene.T_world_body() if T_world_body is None else np.asarray(T_world_body, float)
    T_world_marker = scene.T_world_marker() if T_world_marker is None else np.asarray(T_world_marker, float)
    mount = camera_mount(scene)
    geom = mirror_model(scene).geometry(mount)
    T_world_cam = T_world_body @ mount.T_body_cam
    H, W = camera.height, camera.width
    vs, us = np.mgrid[0:H, 0:W].astype(float)
    centre = np.stack([us.ravel(), vs.ravel()], axis=1)
    from mirrorbench.transforms import apply_T, inv_T

    # 1. The chief ray of every pixel centre: class, view, world point.
    kind, _, mirror, p = _trace(scene, camera, geom, T_world_cam, T_world_marker, centre, want_lit=False)
    mc = T_world_marker[:3, 3]
    near = np.hypot(p[:, 0] - mc[0], p[:, 1] - mc[1]) <= floor_radius_m
    win = np.zeros((H, W), dtype=bool)
    in_mirror = mirror.reshape(H, W)
    col = int(round(camera.cx))
    rows = np.nonzero(in_mirror[:, col])[0]
    if rows.size:
        r0 = 0.5 * (rows.min() + rows.max())
        sx = camera.width / REFERENCE_WIDTH_PX
        hw, hh = 0.5 * mirror_window_px[0] * sx, 0.5 * mirror_window_px[1] * sx
        win[max(0, int(r0 - hh)):int(r0 + hh) + 1, max(0, int(col - hw)):int(col + hw) + 1] = True
    win = win.ravel()
    cand = np.nonzero(((kind == _FLOOR) & (near | (mirror & win))) | (kind == _WHITE) | (kind == _BLACK))[0]
    # 2. Candidates: lit at the centre, and every point of the pixel's footprint (grown by the
    #    lens blur) in the same class and view.
    kc, lit, mc_, pc = _trace(scene, camera, geom, T_world_cam, T_world_marker, centre[cand])
    p_cam = apply_T(inv_T(T_world_cam), pc)
    z = np.where(mc_, apply_T(geom.reflection_T, p_cam)[:, 2], p_cam[:, 2])
    r = 0.5 * np.nan_to_num(camera.defocus_blur_px(np.where(z > 0, z, 1e9)), nan=0.0)
    half = 0.5 + r + float(edge_margin_px)
    same = lit.copy()
    for off in _SUBPIXEL[1:]:
        k, _, m, _ = _trace(scene, camera, geom, T_world_cam, T_world_marker, centre[cand] + off * half[:, None],
                            want_lit=False)
        same &= (k == kc) & (m == mc_)
    ok = np.zeros(H * W, dtype=bool)
    ok[cand[same]] = True
    masks = {
        "lit_floor": ok & (kind == _FLOOR) & near,
        "marker_white": ok & (kind == _WHITE),
        "marker_black": ok & (kind == _BLACK),
        "mirror_view": ok & (kind == _FLOOR) & mirror & win,
    }
    return {k: masks[k].reshape(H, W) for k in REGIONS}


def bounding_box(mask: np.ndarray, pad: int = 1) -> tuple[int, int, int, int] | None:
    """``(x0, y0, w, h)`` of a mask's True pixels, padded and clipped to the image; None if empty."""
    ys, xs = np.nonzero(mask)
    if xs.size == 0:
        return None
    H, W = mask.shape
    x0, y0 = max(0, xs.min() - pad), max(0, ys.min() - pad)
    x1, y1 = min(W, xs.max() + pad + 1), min(H, ys.max() + pad + 1)
    return int(x0), int(y0), int(x1 - x0), int(y1 - y0)


# --------------------------------------------------------------------------- the sensor's noise
def sensor_noise_electrons(scene, linear_rgb: np.ndarray, camera=None) -> dict:
    """The sensor model's signal and noise (electrons) of a linear frame, per pixel and channel.

    Auto exposure (the scene's ``[sensor]``) converged on ``linear_rgb``; returns ``signal_e``,
    ``shot_var_e2`` (= signal), ``total_var_e2`` (shot + read^2 + quantisation) as (H, W, 3)
    arrays and the exposure (``e_per_unit``, ``exposure_time_s``, ``analog_gain``, ``dn_per_e``).
    """
    from mirrorbench.sensor.isp import SensorPipeline, dn_per_electron

    L = np.nan_to_num(np.maximum(np.asarray(linear_rgb, dtype=np.float64), 0.0))
    pipe = SensorPipeline(scene.sensor, camera=camera if camera is not None else camera_model(scene))
    V = pipe._vignetting(*L.shape[:2])
    k_e, t, gain = pipe.current_exposure(L.astype(np.float32), V)
    e = L * (V[..., None] if V is not None else 1.0) * k_e
    g = dn_per_electron(scene.sensor, gain)
    shot = e if scene.sensor.shot_noise else np.zeros_like(e)
    q = (1.0 / g) ** 2 / 12.0 if scene.sensor.quantize else 0.0
    return {"signal_e": e, "shot_var_e2": shot, "total_var_e2": shot + pipe.read_e**2 + q,
            "e_per_unit": float(k_e), "exposure_time_s": float(t), "analog_gain": float(gain), "dn_per_e": float(g)}


# --------------------------------------------------------------------------- the budget
def noise_budget(scene, spp: int | None = None, seeds=(1, 2), reference_spp: int | None = None,
                 reference_seed: int = 0, T_world_body=None, T_world_marker=None, renderer=None,
                 floor_radius_m: float = 0.75, mirror_window_px=(192, 96), edge_margin_px: float = 0.25):
    """Render noise vs the sensor model's noise, per region; one row per region of :data:`REGIONS`.

    Parameters
    ----------
    scene : Scene
        The scene (its camera, lights, ``[render]`` settings and ``[sensor]`` section).
    spp : int, optional
        Samples per pixel of the measured renders (default: ``scene.render.spp``).
    seeds : sequence of int
        At least two sampler seeds; each renders the full frame once.
    reference_spp : int, optional
        Also render each region's bounding box at this spp (``reference_seed``) and compare means.
    T_world_body, T_world_marker : (4, 4), optional
        The frame's poses (default: the scene's).
    renderer : Renderer, optional
        A renderer of ``scene`` to reuse (else one is built and closed here).
    floor_radius_m, mirror_window_px, edge_margin_px
        Region sizes (see :func:`region_masks`).

    Returns
    -------
    pandas.DataFrame
        Columns :data:`COLUMNS`; ``attrs`` holds ``spp``, ``seeds``, ``reference_spp``,
        ``render_s`` (seconds per measured render), ``reference_s``, the sampler and the sensor
        exposure (``e_per_unit``, ``exposure_time_s``, ``analog_gain``).
    """
    import pandas as pd

    seeds = [int(s) for s in seeds]
    if len(seeds) < 2 or len(set(seeds)) != len(seeds):
        raise InputError(f"noise_budget: seeds must be at least two distinct integers, got {seeds}")
    if reference_spp is not None and int(reference_spp) < 1:
        raise InputError(f"noise_budget: reference_spp must be >= 1, got {reference_spp}")
    own = renderer is None
    if own:
        from mirrorbench.render.renderer import Renderer

        renderer = Renderer(scene)
    try:
        camera = renderer.camera
        T_wb = scene.T_world_body() if T_world_body is None else np.asarray(T_world_body, float)
        T_wm = scene.T_world_marker() if T_world_marker is None else np.asarray(T_world_marker, float)
        spp = int(scene.render.spp if spp is None else spp)
        masks = region_masks(scene, camera, T_wb, T_wm, floor_radius_m, mirror_window_px, edge_margin_px)
        imgs, times = [], []
        for s in seeds:
            t0 = time.perf_counter()
            imgs.append(renderer.render(T_wb, T_wm, spp=spp, seed=s).astype(np.float64))
            times.append(time.perf_counter() - t0)
        stack = np.stack(imgs)
        mean_img = stack.mean(axis=0)
        var_img = stack.var(axis=0, ddof=1)
        refs, ref_s = {}, 0.0
        ref_full = mean_img.copy()
        if reference_spp is not None:
            boxes = {name: bounding_box(masks[name]) for name in REGIONS}
            done = []  # (box, image): a region inside an already rendered window reuses it
            for name in sorted((n for n in REGIONS if boxes[n]), key=lambda n: -boxes[n][2] * boxes[n][3]):
                x0, y0, w, h = boxes[name]
                hit = next(((b, im) for b, im in done if b[0] <= x0 and b[1] <= y0 and x0 + w <= b[0] + b[2]
                            and y0 + h <= b[1] + b[3]), None)
                if hit is None:
                    t0 = time.perf_counter()
                    im = renderer.render(T_wb, T_wm, spp=int(reference_spp), seed=reference_seed, crop=boxes[name])
                    ref_s += time.perf_counter() - t0
                    hit = (boxes[name], im.astype(np.float64))
                    done.append(hit)
                (bx, by, bw, bh), im = hit
                m = masks[name][by:by + bh, bx:bx + bw]
                ref_full[by:by + bh, bx:bx + bw][m] = im[m]
                refs[name] = True
        # The AE meters the whole frame (the seeds' mean); the noise is evaluated at the region's
        # pixels with the reference's values where there is one.
        sens = sensor_noise_electrons(scene, mean_img, camera)
        k = sens["e_per_unit"]
        V = sens["signal_e"] / np.maximum(mean_img * k, 1e-300)  # vignetting factor per pixel
        V = np.where(mean_img > 0, V, 1.0)
        rows = []
        for name in REGIONS:
            m = masks[name]
            n = int(m.sum())
            row = {"region": name, "n_pixels": n}
            if n == 0:
                row.update({c: float("nan") for c in COLUMNS[2:]})
                rows.append(row)
                continue
            mu = float(mean_img[m].mean())
            var = float(var_img[m].mean())
            sig = ref_full[m] * V[m] * k
            shot = sig if scene.sensor.shot_noise else np.zeros_like(sig)
            tot = shot + (sens["total_var_e2"][m] - sens["shot_var_e2"][m])
            s_mean = float(sig.mean())
            row["mean"] = mu
            row["render_noise_rel"] = float(np.sqrt(var) / mu) if mu > 0 else float("nan")
            row["sensor_shot_noise_rel"] = float(np.sqrt(shot.mean()) / s_mean) if s_mean > 0 else float("nan")
            row["sensor_total_noise_rel"] = float(np.sqrt(tot.mean()) / s_mean) if s_mean > 0 else float("nan")
            row["noise_ratio"] = row["render_noise_rel"] / row["sensor_shot_noise_rel"] \
                if row["sensor_shot_noise_rel"] > 0 else float("nan")
            if name in refs:
                rm = float(ref_full[m].mean())
                # Standard error of the difference: the seeds' mean and the reference (whose
                # variance is the measured one scaled by spp / reference_spp).
                se = np.sqrt(var * (1.0 / len(seeds) + spp / float(reference_spp)) / (3 * n))
                row["reference_mean"] = rm
                row["mean_diff_rel"] = (mu - rm) / rm if rm > 0 else float("nan")
                row["mean_diff_sigma"] = (mu - rm) / se if se > 0 else float("nan")
            else:
                row.update(reference_mean=float("nan"), mean_diff_rel=float("nan"), mean_diff_sigma=float("nan"))
            rows.append(row)
        df = pd.DataFrame(rows, columns=list(COLUMNS))
        df.attrs.update({"spp": spp, "seeds": seeds, "reference_spp": reference_spp,
                         "render_s": float(np.mean(times)), "reference_s": ref_s,
                         "sampler": scene.render.sampler, "width": camera.width, "height": camera.height,
                         "e_per_unit": k, "exposure_time_s": sens["exposure_time_s"],
                         "analog_gain": sens["analog_gain"]})
        return df
    finally:
        if own:
            renderer.close()
