"""Motion blur and rolling shutter from drone motion + vibration during the exposure.

Time ``t`` (seconds) is measured from the frame's reference instant: the middle of the exposure
(global shutter) or the middle of the centre row's exposure (rolling shutter). The nominal
``T_world_body`` -- the pose the ground truth describes -- is the pose at ``t = 0``.

Body motion over the frame, in the body frame (FRD): constant linear velocity ``v`` and angular
rate ``w``, plus sinusoidal vibration of amplitude ``A`` (per axis, random phase from the frame's
generator) at ``f`` Hz::

    T_world_body(t) = T_world_body @ [ R(w t + A_rot sin(2 pi f t + phi)) | v t + A_lin sin(...) ]

Rolling shutter: row ``r`` of ``H`` starts reading at ``t_r = (r / (H - 1) - 1/2) * readout``
and integrates over ``[t_r - T/2, t_r + T/2]``. Sub-frames are rendered at evenly spaced times
covering the union of all rows' windows; each row is the overlap-weighted mean of the
sub-frames (:func:`row_weights`, :func:`composite_rows`). With ``readout = 0`` every row gets the
same weights: plain motion blur.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from mirrorbench.errors import InputError
from mirrorbench.config.sensor import BlurConfig
from mirrorbench.transforms import make_T


def subframe_times(exposure_time_s: float, subframes: int, readout_time_s: float = 0.0) -> np.ndarray:
    """Centres (s) of evenly spaced sub-frame bins covering ``[-(T + readout)/2, (T + readout)/2]``.

    With a rolling shutter the number of bins grows so that each row's exposure still spans
    about ``subframes`` bins.
    """
    if exposure_time_s <= 0 or subframes < 1:
        raise InputError(f"subframe_times: need exposure_time_s > 0 and subframes >= 1, "
                         f"got {exposure_time_s}, {subframes}")
    span = exposure_time_s + max(0.0, readout_time_s)
    n = max(1, int(math.ceil(subframes * span / exposure_time_s - 1e-9)))
    dt = span / n
    return -span / 2.0 + dt * (np.arange(n) + 0.5)


def body_motion(times_s, cfg: BlurConfig, rng: np.random.Generator | None = None) -> list[np.ndarray]:
    """Body displacement ``T_body0_body(t)`` (4x4) at each time: velocity, rate and vibration."""
    t = np.asarray(times_s, dtype=float)
    phases = (rng.uniform(0.0, 2 * math.pi, size=6) if rng is not None else np.zeros(6))
    v = np.asarray(cfg.velocity_mps, dtype=float)
    w = np.radians(np.asarray(cfg.angular_rate_dps, dtype=float))
    out = []
    for ti in t:
        s = np.sin(2 * math.pi * cfg.vibration_hz * ti + phases)
        rotvec = w * ti + math.radians(cfg.vibration_deg) * s[:3]
        pos = v * ti + cfg.vibration_m * s[3:]
        out.append(make_T(Rotation.from_rotvec(rotvec).as_matrix(), pos))
    return out


def subframe_poses(T_world_body: np.ndarray, times_s, cfg: BlurConfig,
                   rng: np.random.Generator | None = None) -> list[np.ndarray]:
    """World poses ``T_world_body(t)`` of the body at each sub-frame time."""
    T = np.asarray(T_world_body, dtype=float)
    return [T @ D for D in body_motion(times_s, cfg, rng)]


def row_weights(height: int, times_s, exposure_time_s: float, readout_time_s: float = 0.0) -> np.ndarray:
    """Weights (height, n) of each sub-frame in each row: overlap of the sub-frame's time bin with
    the row's exposure window, over the exposure time. Rows sum to 1."""
    t = np.asarray(times_s, dtype=float)
    n = len(t)
    dt = (t[1] - t[0]) if n > 1 else exposure_time_s + readout_time_s
    lo_b, hi_b = t - dt / 2, t + dt / 2
    r = np.arange(height, dtype=float)
    t_row = ((r / (height - 1) if height > 1 else 0.0 * r) - 0.5) * readout_time_s
    lo_r, hi_r = t_row - exposure_time_s / 2, t_row + exposure_time_s / 2
    overlap = np.clip(np.minimum(hi_b[None], hi_r[:, None]) - np.maximum(lo_b[None], lo_r[:, None]), 0.0, None)
    return overlap / overlap.sum(axis=1, keepdims=True)


def composite_rows(images, weights: np.ndarray) -> np.ndarray:
    """Row-wise weighted sum of sub-frame images (n, H, W[, C]) with ``weights`` (H, n)."""
    stack = np.asarray(images, dtype=np.float32)
    if stack.shape[0] != weights.shape[1] or stack.shape[1] != weights.shape[0]:
        raise InputError(f"composite_rows: {stack.shape[0]} images of {stack.shape[1]} rows vs "
                         f"weights {weights.shape}")
    return np.einsum("rk,kr...->r...", weights.astype(np.float32), stack)


def render_with_motion(renderer, T_world_body: np.ndarray, cfg: BlurConfig, exposure_time_s: float,
                       T_world_marker=None, spp: int | None = None, seed: int = 0,
                       rng: np.random.Generator | None = None) -> np.ndarray:
    """Render one frame with motion blur (and rolling shutter if ``cfg.rolling_shutter``).

    Global shutter: one ``renderer.render_subframes`` call over the sub-frame poses. Rolling
    shutter: each sub-frame rendered with ``renderer.render`` at ``spp / subframes`` samples and
    composited row by row. ``cfg.enabled = false`` renders the nominal pose only.
    Returns linear RGB (H, W, 3) float32.
    """
    if not cfg.enabled:
        return renderer.render(T_world_body, T_world_marker=T_world_marker, spp=spp, seed=seed)
    readout = cfg.readout_time_s if cfg.rolling_shutter else 0.0
    times = subframe_times(exposure_time_s, cfg.subframes, readout)
    poses = subframe_poses(T_world_body, times, cfg, rng)
    if readout == 0.0:
        # render_subframes seeds sub-frame i with seed * n + i (uint32): keep that in range.
        sub_seed = int(seed) % max(1, (2**32 - 1) // len(poses) - 1)
        return renderer.render_subframes(poses, T_world_marker=T_world_marker, spp=spp, seed=sub_seed)
    sub_spp = None if spp is None else max(1, int(spp) // cfg.subframes)
    seeds = np.random.SeedSequence([int(seed), 0x5B]).generate_state(len(poses)) >> 1
    imgs = [renderer.render(P, T_world_marker=T_world_marker, spp=sub_spp, seed=int(sk))
            for sk, P in zip(seeds, poses)]
    W = row_weights(imgs[0].shape[0], times, exposure_time_s, readout)
    return composite_rows(imgs, W)
