"""Fit the Tello's rc response: rc gain, dead time and time constant (the logs that feed it, and
the TOML it writes, are :mod:`.rclog`; the command is ``mirrorbench landing fit-dynamics``).

Model: first order plus dead time (FOPDT), per rc channel, from the rc value to the ground
speed along that channel::

    tau dv/dt (t) = K u(t - theta) - v(t),     u = rc / 100 (zero-order hold between rc samples)

``K`` (m/s at |rc| = 100), ``theta`` (s, the dead time: link, flight controller, state report)
and ``tau`` (s) are found by least squares (:func:`fit_rc_fopdt`): a coarse grid over
(theta, tau) with ``K`` and the segments' initial speeds solved exactly (the model is linear in
them: variable projection), refined by ``scipy.optimize.least_squares``. The response is
integrated exactly between events (rc changes shifted by theta, velocity samples), so theta is
continuous, not a multiple of the sample period.

Which samples count: only those inside *segments* where the channel's rc is non-zero. With every
channel at 0 the drone's own position hold (VPS) acts, not the rc response, so each segment
starts from its own initial speed (a linear parameter fitted with ``K``: taking the one noisy
sample at the onset instead biases tau low and the dead time high), and samples outside
segments (and samples the log marks invalid: the drone on the ground or flying an SDK
primitive) are never compared. Segments shorter than ``min_segment_s`` are dropped.

This module supersedes :func:`mirrorbench.flight.dynamics.fit_rc_response` (first order, no dead
time), which is kept unchanged because ``dynamics.py`` is part of the validated flight code.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CHANNELS = ("fb", "lr", "ud")
#: A channel whose measured speed stays below this in every rc segment has no response to fit
#: (the state's vgx/vgy/vgz resolve 0.1 m/s; rc inside the deadband moves nothing).
MIN_PEAK_MPS = 0.05


# =============================================================================== the fit
@dataclass(frozen=True)
class RcFit:
    """A fitted rc response of one channel.

    ``gain_mps``: steady ground speed at |rc| = 100 (m/s); ``dead_time_s``; ``tau_s`` (time
    constant); ``n_samples`` velocity samples compared in ``n_segments`` rc segments;
    ``rmse_mps`` the fit residual (root mean square, m/s) and ``r2`` the share of the samples'
    variance it explains; ``rc_levels`` the distinct non-zero rc values flown (the TOML records
    their range and number).
    """

    channel: str
    gain_mps: float
    dead_time_s: float
    tau_s: float
    n_samples: int
    n_segments: int
    rmse_mps: float
    r2: float
    rc_levels: tuple = ()

    def speed_mps(self, rc: float) -> float:
        """Steady-state speed at ``rc`` (linear in rc)."""
        return self.gain_mps * float(rc) / 100.0

    def to_dict(self) -> dict:
        return {"rc_gain_mps": self.gain_mps, "dead_time_s": self.dead_time_s, "tau_s": self.tau_s,
                "n_samples": self.n_samples, "n_segments": self.n_segments, "rmse_mps": self.rmse_mps,
                "r2": self.r2, "rc_range": [int(min(self.rc_levels)), int(max(self.rc_levels))],
                "rc_levels": len(self.rc_levels)}


@dataclass
class _Problem:
    t_u: np.ndarray        # rc sample times (sorted)
    u: np.ndarray          # rc / 100 in force from t_u[k]
    t_y: np.ndarray        # velocity sample times (sorted)
    y: np.ndarray          # measured velocity (m/s)
    use: np.ndarray        # bool: compared samples
    t_reset: np.ndarray    # segment onsets
    seg: np.ndarray        # segment of each compared sample (index into t_reset)

    def simulate(self, theta: float, tau: float) -> np.ndarray:
        """The response at every velocity sample to the input delayed by ``theta`` with K = 1 and
        zero state at each segment onset (the onset's own velocity is fitted separately)."""
        times = np.concatenate([self.t_u + theta, self.t_reset, self.t_y])
        kind = np.concatenate([np.zeros(len(self.t_u), int), np.ones(len(self.t_reset), int),
                               np.full(len(self.t_y), 2)])
        idx = np.concatenate([np.arange(len(self.t_u)), np.arange(len(self.t_reset)), np.arange(len(self.t_y))])
        order = np.lexsort((kind, times))
        times, kind, idx = times[order], kind[order], idx[order]
        a = np.exp(-np.diff(times, prepend=times[0]) / tau).tolist()
        u_list = self.u.tolist()
        y1 = [0.0] * len(self.t_y)
        s1 = cur = 0.0
        for j, (k, i) in enumerate(zip(kind.tolist(), idx.tolist())):
            s1 = cur + (s1 - cur) * a[j]
            if k == 0:
                cur = u_list[i]
            elif k == 1:
                s1 = 0.0
            else:
                y1[i] = s1
        return np.asarray(y1)

    def solve(self, theta: float, tau: float) -> tuple[float, np.ndarray, np.ndarray]:
        """For fixed (theta, tau) the model ``K y1 + c_s exp(-(t - t_on_s)/tau)`` is linear in the
        gain K and each segment's initial speed c_s: solved exactly (variable projection).
        Returns ``(K, c, residuals)``."""
        m = self.use
        y1, d, s = self.simulate(theta, tau)[m], self.y[m], self.seg
        z = np.exp(-(self.t_y[m] - self.t_reset[s]) / tau)
        n = len(self.t_reset)
        zz = np.bincount(s, z * z, n)
        zz[zz == 0] = 1.0

        def proj(x):
            return x - z * (np.bincount(s, z * x, n) / zz)[s]

        py, pd_ = proj(y1), proj(d)
        den = float(np.dot(py, py))
        K = float(np.dot(py, pd_) / den) if den > 0 else 0.0
        c = np.bincount(s, z * (d - K * y1), n) / zz
        return K, c, K * py - pd_


def _problem(t_rc, rc, t_v, v, valid, min_segment_s: float) -> tuple[_Problem, int, tuple]:
    t_rc = np.asarray(t_rc, float)
    rc = np.asarray(rc, float)
    t_v = np.asarray(t_v, float)
    v = np.asarray(v, float)
    if t_rc.shape != rc.shape or t_v.shape != v.shape:
        raise ValueError("fit_rc_fopdt: t_rc/rc and t_v/v must have the same lengths")
    valid = np.ones(len(t_v), bool) if valid is None else np.asarray(valid, bool)
    ok_rc = np.isfinite(t_rc) & np.isfinite(rc)
    t_rc, rc = t_rc[ok_rc], rc[ok_rc]
    o = np.argsort(t_rc, kind="stable")
    t_rc, rc = t_rc[o], rc[o]
    ok_v = np.isfinite(t_v) & np.isfinite(v)
    t_v, v, valid = t_v[ok_v], v[ok_v], valid[ok_v]
    o = np.argsort(t_v, kind="stable")
    t_v, v, valid = t_v[o], v[o], valid[o]
    if len(t_rc) == 0 or len(t_v) == 0:
        raise ValueError("fit_rc_fopdt: no rc or no velocity samples")
    # segments: maximal runs of non-zero rc (in the order of the rc samples)
    nz = rc != 0
    segs = []
    k = 0
    while k < len(rc):
        if not nz[k]:
            k += 1
            continue
        j = k
        while j + 1 < len(rc) and nz[j + 1]:
            j += 1
        t_on = t_rc[k]
        t_off = t_rc[j + 1] if j + 1 < len(rc) else t_v[-1] + 1e-9
        segs.append((t_on, t_off, k, j))
        k = j + 1
    use = np.zeros(len(t_v), bool)
    seg_of = np.full(len(t_v), -1)
    t_reset, kept, levels = [], 0, set()
    for t_on, t_off, k, j in segs:
        if t_off - t_on < min_segment_s:
            continue
        inside = (t_v >= t_on) & (t_v < t_off) & valid
        if inside.sum() < 3:
            continue
        use |= inside
        seg_of[inside] = kept
        t_reset.append(t_on)
        levels.update(int(round(x)) for x in rc[k:j + 1])
        kept += 1
    if kept == 0:
        raise ValueError(f"fit_rc_fopdt: no segment of non-zero rc lasting >= {min_segment_s:g} s "
                         "with >= 3 valid velocity samples")
    peak = float(np.max(np.abs(v[use])))
    if peak < MIN_PEAK_MPS:
        raise ValueError(f"fit_rc_fopdt: the measured speed never exceeds {MIN_PEAK_MPS:g} m/s while the rc is "
                         f"non-zero (peak {peak:.3f} m/s; rc levels {sorted(levels)}): no response to fit")
    prob = _Problem(t_rc, rc / 100.0, t_v, v, use, np.asarray(t_reset, float), seg_of[use])
    return prob, kept, tuple(sorted(levels))


def fit_rc_fopdt(t_rc, rc, t_v, v, *, valid=None, channel: str = "fb", min_segment_s: float = 0.5,
                 max_dead_time_s: float = 1.5, tau_bounds_s=(0.02, 10.0)) -> RcFit:
    """Fit gain, dead time and time constant of one rc channel (see the module docstring).

    ``t_rc`` (M,) times at which ``rc`` (M,) was sent (each value holds until the next);
    ``t_v`` (N,) times of the velocity samples ``v`` (N,, m/s along the channel's positive
    direction); ``valid`` (N,) bool, False for samples the rc did not drive (the drone on the
    ground, an SDK primitive). Times in seconds on one clock. Raises ``ValueError`` when the log
    has no usable rc segment.
    """
    from scipy.optimize import least_squares

    prob, n_seg, levels = _problem(t_rc, rc, t_v, v, valid, min_segment_s)
    lo_tau, hi_tau = float(tau_bounds_s[0]), float(tau_bounds_s[1])
    # coarse grid over (theta, tau), then a local refinement from the best points; K and the
    # segments' initial speeds are solved exactly at every (theta, tau)
    thetas = np.arange(0.0, max_dead_time_s + 1e-9, 0.05)
    taus = np.geomspace(max(lo_tau, 0.03), min(hi_tau, 5.0), 18)
    grid = []
    for th in thetas:
        for ta in taus:
            r = prob.solve(float(th), float(ta))[2]
            grid.append((float(np.dot(r, r)), float(th), float(ta)))
    grid.sort(key=lambda g: g[0])
    lo, hi = [0.0, lo_tau], [max_dead_time_s, hi_tau]
    best = None
    for _, th0, ta0 in grid[:3]:
        x0 = np.clip([th0, ta0], np.add(lo, 1e-9), np.subtract(hi, 1e-9))
        res = least_squares(lambda x: prob.solve(x[0], x[1])[2], x0=x0, bounds=(lo, hi), x_scale=[0.05, 0.1],
                            diff_step=[1e-3, 1e-3])
        if best is None or res.cost < best.cost:
            best = res
    th, ta = (float(x) for x in best.x)
    K, _, r = prob.solve(th, ta)
    yv = prob.y[prob.use]
    sst = float(np.sum((yv - yv.mean()) ** 2))
    rmse = float(np.sqrt(np.mean(r ** 2)))
    r2 = 1.0 - float(np.sum(r ** 2)) / sst if sst > 0 else float("nan")
    return RcFit(channel, K, th, ta, int(prob.use.sum()), n_seg, rmse, r2, levels)
