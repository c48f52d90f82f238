"""Fit the Tello's rc response to a logged flight: rc gain, dead time and time constant.

Model: first order plus dead time (FOPDT), per rc channel, from the rc value to the ground
speed along that channel::

    tau dv/dt (t) = K u(t - theta) - v(t),     u = rc / 100 (zero-order hold between rc samples)

``K`` (m/s at |rc| = 100), ``theta`` (s, the dead time: link, flight controller, state report)
and ``tau`` (s) are found by least squares (:func:`fit_rc_fopdt`): a coarse grid over
(theta, tau) with ``K`` and the segments' initial speeds solved exactly (the model is linear in
them: variable projection), refined by ``scipy.optimize.least_squares``. The response is integrated exactly between events (rc changes
shifted by theta, velocity samples), so theta is continuous, not a multiple of the sample period.

Which samples count: only those inside *segments* where the channel's rc is non-zero. With every
channel at 0 the drone's own position hold (VPS) acts, not the rc response, so each segment
starts from its own initial speed (a linear parameter fitted with ``K``: taking the one noisy
sample at the onset instead biases tau low and the dead time high), and samples
outside segments (and samples the log marks invalid: the drone on the ground or flying an SDK
primitive) are never compared. Segments shorter than ``min_segment_s`` are dropped.

Logs (:func:`load_rc_log`; ``--format``):

- ``mirrorbench``: a ``flight.parquet`` of ``mirrorbench fly --sim`` / ``fly --tello`` (rc from
  ``rc_lr``/``rc_fb``/``rc_ud`` at ``t_sim_s``; velocity from ``state_vgx``/``state_vgy``/``state_vgz``
  at ``t_sim_s - state_age_s``, rotated into the heading frame by ``state_yaw_deg``; or, with
  ``velocity="true"``, the simulation's ``true_v{x,y,z}_mps``; rows in the phases of
  :data:`EXCLUDED_PHASES` or with ``true_mode`` other than ``flying`` are invalid), or an
  ``emulator.parquet`` of ``mirrorbench tello-sim --log`` (``rc`` events and the 10 Hz ``state``
  strings at ``t_sim_s``; rows with ``mode`` other than ``flying`` invalid).
- ``tello-csv``: the public Tello log format, one row per logged tick with the rc in force and
  the state's velocity (see :data:`CSV_TIME_COLUMNS`, :data:`CSV_RC_COLUMNS`,
  :data:`CSV_VELOCITY_COLUMNS`; other headers are mapped with ``columns={"rc_fb": "Uz", ...}``,
  ``--column rc_fb=Uz``).

Axes: ``fb`` forward, ``lr`` right, ``ud`` up (the SDK's rc signs). The SDK state's ``vgx``,
``vgy``, ``vgz`` are dm/s in the nav frame (x forward at power-on, y right, z down; see
:class:`~mirrorbench.flight.drone.TelloState`); with a yaw column they are rotated into the
heading frame (Tello yaw: clockwise positive), ``vgz`` is negated for ``ud``.

This module supersedes :func:`mirrorbench.flight.dynamics.fit_rc_response` (first order, no dead
time), which is kept unchanged because ``dynamics.py`` is part of the validated flight code.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mirrorbench.errors import InputError

CHANNELS = ("fb", "lr", "ud")
#: Flight-log phases in which the rc does not drive the drone (on the ground, SDK primitives).
EXCLUDED_PHASES = ("preflight", "displace", "land", "landed", "aborted")
#: tello-csv: the time column, first match wins: (header, seconds per unit).
CSV_TIME_COLUMNS = (("time_s", 1.0), ("t_s", 1.0), ("time_ms", 1e-3), ("timestamp", 1e-3))
#: tello-csv: the rc columns (SDK ``rc a b c d``: a = lr, b = fb, c = ud), integers in [-100, 100].
CSV_RC_COLUMNS = {"lr": "rc_lr", "fb": "rc_fb", "ud": "rc_ud"}
#: tello-csv: the velocity column of each rc channel (the SDK state's names, dm/s, nav frame).
CSV_VELOCITY_COLUMNS = {"fb": "vgx", "lr": "vgy", "ud": "vgz"}
#: tello-csv: optional yaw (SDK degrees, clockwise positive) to rotate vgx/vgy into the heading frame.
CSV_YAW_COLUMN = "yaw"
CSV_NAMES = tuple(c for c, _ in CSV_TIME_COLUMNS) + tuple(CSV_RC_COLUMNS.values()) + tuple(
    CSV_VELOCITY_COLUMNS.values()) + (CSV_YAW_COLUMN,)
FORMATS = ("mirrorbench", "tello-csv")
#: A channel whose measured speed stays below this in every rc segment has no response to fit
#: (the state's vgx/vgy/vgz resolve 0.1 m/s; rc inside the deadband moves nothing).
MIN_PEAK_MPS = 0.05
FIT_FORMAT = "mirrorbench-fitted-dynamics"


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


# =============================================================================== logs
@dataclass
class RcLog:
    """One logged flight, per channel: rc samples ``rc[ch] = (t, values)`` and velocity samples
    ``vel[ch] = (t, m/s, valid)`` along the channel's direction (fb forward, lr right, ud up)."""

    path: Path
    format: str
    velocity: str
    rc: dict
    vel: dict
    n_rows: int


def _has(headers) -> str:
    headers = [str(h) for h in headers]
    return ", ".join(headers[:30]) + (f" and {len(headers) - 30} more" if len(headers) > 30 else "")


def _need(df, cols, path, fmt, headers=None):
    missing = [c for c in cols if c not in df.columns]
    if missing:
        raise InputError(f"{path}: no column {missing[0]!r} (the {fmt} format needs {', '.join(cols)}; "
                         f"the file has {_has(df.columns if headers is None else headers)})")


def _heading(vx_nav, vy_nav, vz_nav, yaw_deg):
    """SDK nav-frame velocity (x forward at power-on, y right, z down) -> (forward, right, up) in
    the heading frame; ``yaw_deg`` Tello yaw (clockwise positive) or None (no rotation)."""
    if yaw_deg is None:
        return vx_nav, vy_nav, -vz_nav
    p = np.radians(yaw_deg)
    c, s = np.cos(p), np.sin(p)
    return c * vx_nav + s * vy_nav, -s * vx_nav + c * vy_nav, -vz_nav


def _read_table(path: Path, fmt: str):
    import pandas as pd

    try:
        if fmt == "mirrorbench":
            return pd.read_parquet(path)
        return pd.read_csv(path, skipinitialspace=True)
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except Exception as e:  # noqa: BLE001 - one clear line naming the file
        raise InputError(f"{path}: cannot read it as {fmt} ({type(e).__name__}: {e})") from None


def _flight_log(df, path, velocity) -> tuple[dict, dict]:
    _need(df, ["t_sim_s", "phase", "rc_lr", "rc_fb", "rc_ud"], path, "mirrorbench flight.parquet")
    t = df["t_sim_s"].to_numpy(float)
    valid = ~df["phase"].astype(str).isin(EXCLUDED_PHASES).to_numpy()
    if "true_mode" in df.columns:
        mode = df["true_mode"].astype(str).to_numpy()
        valid &= (mode == "flying") | (mode == "")
    rc = {ch: (t, df[f"rc_{ch}"].to_numpy(float) * valid) for ch in CHANNELS}
    if velocity == "true":
        cols = ["true_vx_mps", "true_vy_mps", "true_vz_mps", "true_yaw_deg"]
        if not all(c in df.columns for c in cols) or df["true_vx_mps"].isna().all():
            raise InputError(f"{path}: --velocity true needs the simulation's columns {', '.join(cols)} "
                             "(a `fly --sim` log); a real flight has only the state (--velocity state)")
        p = np.radians(df["true_yaw_deg"].to_numpy(float))  # world yaw, counter-clockwise
        vx, vy, vz = (df[c].to_numpy(float) for c in cols[:3])
        fwd, left = np.cos(p) * vx + np.sin(p) * vy, -np.sin(p) * vx + np.cos(p) * vy
        v = {"fb": fwd, "lr": -left, "ud": vz}
        tv = t
    else:
        _need(df, ["state_vgx", "state_vgy", "state_vgz", "state_yaw_deg", "state_age_s"], path,
              "mirrorbench flight.parquet")
        age = df["state_age_s"].to_numpy(float)
        tv = t - np.where(np.isfinite(age), age, np.nan)
        f, r, u = _heading(df["state_vgx"].to_numpy(float) / 10.0, df["state_vgy"].to_numpy(float) / 10.0,
                           df["state_vgz"].to_numpy(float) / 10.0, df["state_yaw_deg"].to_numpy(float))
        v = {"fb": f, "lr": r, "ud": u}
    # one sample per distinct measurement (the 10 Hz state repeats over faster control ticks)
    key = np.round(np.nan_to_num(tv, nan=-1e9), 4)
    _, first = np.unique(key, return_index=True)
    keep = np.zeros(len(tv), bool)
    keep[first] = True
    vel = {ch: (tv[keep], v[ch][keep], valid[keep]) for ch in CHANNELS}
    return rc, vel


def _emulator_log(df, path) -> tuple[dict, dict]:
    from mirrorbench.flight import sdk

    _need(df, ["t_sim_s", "event", "text", "mode"], path, "mirrorbench emulator.parquet")
    t_rc, rcs, t_st, fields, mode_st = [], [], [], [], []
    mode = "landed"
    for t, ev, text, m in zip(df["t_sim_s"].to_numpy(float), df["event"].astype(str), df["text"].astype(str),
                              df["mode"].astype(str)):
        mode = m or mode
        if ev == "rc":
            parts = text.split()
            try:
                vals = [int(x) for x in parts[1:5]]
            except ValueError:
                continue
            if len(vals) == 4:
                t_rc.append(t)
                rcs.append(vals)
        elif ev == "cmd":
            t_rc.append(t)
            rcs.append([0, 0, 0, 0])  # an SDK command ends the rc in force (a primitive flies instead)
        elif ev == "state":
            f = sdk.parse_state(text.encode())
            if f and all(k in f for k in ("vgx", "vgy", "vgz", "yaw")):
                t_st.append(t)
                fields.append(f)
                mode_st.append(mode)
    if not t_st:
        raise InputError(f"{path}: no 'state' rows with vgx/vgy/vgz/yaw (an emulator log of a flight is needed)")
    rc_arr = np.asarray(rcs, float).reshape(-1, 4)
    t_rc = np.asarray(t_rc, float)
    t_st = np.asarray(t_st, float)
    valid = np.asarray([m == "flying" for m in mode_st])
    f_, r_, u_ = _heading(*(np.asarray([f[k] for f in fields], float) / 10.0 for k in ("vgx", "vgy", "vgz")),
                          np.asarray([f["yaw"] for f in fields], float))
    rc = {"lr": (t_rc, rc_arr[:, 0]), "fb": (t_rc, rc_arr[:, 1]), "ud": (t_rc, rc_arr[:, 2])}
    vel = {"fb": (t_st, f_, valid), "lr": (t_st, r_, valid), "ud": (t_st, u_, valid)}
    return rc, vel


def _csv_log(df, path, columns) -> tuple[dict, dict]:
    headers = list(df.columns)
    for name, header in (columns or {}).items():
        if name not in CSV_NAMES:
            raise InputError(f"--column {name}={header}: {name!r} is not a tello-csv column; allowed "
                             f"{', '.join(CSV_NAMES)}")
        if header not in df.columns:
            raise InputError(f"{path}: no column {header!r} to read {name} from (--column {name}={header}; "
                             f"the file has {_has(headers)})")
    df = df.rename(columns={v: k for k, v in (columns or {}).items()})
    fmt = "tello-csv"
    tcol = next(((c, s) for c, s in CSV_TIME_COLUMNS if c in df.columns), None)
    if tcol is None:
        raise InputError(f"{path}: no time column (the {fmt} format needs one of "
                         f"{', '.join(c for c, _ in CSV_TIME_COLUMNS)}; map another with --column time_s=HEADER; "
                         f"the file has {_has(headers)})")
    chans = [ch for ch, c in CSV_RC_COLUMNS.items() if c in df.columns]
    if not chans:
        raise InputError(f"{path}: no column 'rc_fb' (the {fmt} format needs at least one rc column of "
                         f"{', '.join(CSV_RC_COLUMNS.values())}; map another with --column rc_fb=HEADER; "
                         f"the file has {_has(headers)})")
    _need(df, [CSV_VELOCITY_COLUMNS[ch] for ch in chans], path,
          f"{fmt} (with {', '.join('rc_' + c for c in chans)})", headers)
    t = pd_float(df[tcol[0]], path) * tcol[1]
    yaw = pd_float(df[CSV_YAW_COLUMN], path) if CSV_YAW_COLUMN in df.columns else None
    zeros = np.zeros(len(df))
    vx, vy, vz = (pd_float(df[c], path) / 10.0 if c in df.columns else zeros for c in ("vgx", "vgy", "vgz"))
    f, r, u = _heading(vx, vy, vz, yaw)
    vmap = {"fb": f, "lr": r, "ud": u}
    valid = np.ones(len(df), bool)
    rc = {ch: (t, pd_float(df[CSV_RC_COLUMNS[ch]], path)) for ch in chans}
    vel = {ch: (t, vmap[ch], valid) for ch in chans}
    return rc, vel


def pd_float(col, path) -> np.ndarray:
    import pandas as pd

    vals = pd.to_numeric(col, errors="coerce").to_numpy(float)
    if np.isnan(vals).all():
        raise InputError(f"{path}: column {col.name!r} has no numbers")
    return vals


def load_rc_log(path, fmt: str | None = None, velocity: str = "state", columns: dict | None = None) -> RcLog:
    """Read a logged flight for :func:`fit_log` (formats: the module docstring). ``fmt`` None:
    ``mirrorbench`` for ``.parquet``, else ``tello-csv``. ``velocity``: ``state`` (what a real
    drone reports) or ``true`` (a simulated flight's true velocity). ``columns``: {accepted name:
    header in the file} for tello-csv files with other headers."""
    path = Path(path)
    if fmt is None:
        fmt = "mirrorbench" if path.suffix.lower() == ".parquet" else "tello-csv"
    if fmt not in FORMATS:
        raise InputError(f"--format {fmt!r}: allowed {', '.join(FORMATS)}")
    if velocity not in ("state", "true"):
        raise InputError(f"--velocity {velocity!r}: allowed state, true")
    if not path.is_file():
        raise InputError(f"{path}: no such file (a flight.parquet, emulator.parquet or Tello CSV log)")
    df = _read_table(path, fmt)
    if fmt == "mirrorbench":
        if "event" in df.columns and "text" in df.columns and "rc_fb" not in df.columns:
            if velocity == "true":
                raise InputError(f"{path}: an emulator log has no true velocity; use --velocity state")
            rc, vel = _emulator_log(df, path)
        else:
            rc, vel = _flight_log(df, path, velocity)
    else:
        if velocity == "true":
            raise InputError(f"{path}: a tello-csv log has only the state velocity; use --velocity state")
        rc, vel = _csv_log(df, path, columns)
    return RcLog(path, fmt, velocity, rc, vel, len(df))


def fit_log(log: RcLog, channels=None, **kw) -> tuple[dict, dict]:
    """``({channel: RcFit}, {channel: why it was skipped})`` for every channel (of ``channels``,
    default all); raises :class:`InputError` when no channel has a usable rc segment."""
    out, why = {}, {}
    for ch in channels or CHANNELS:
        if ch not in log.rc:
            why[ch] = "no rc column"
            continue
        t_rc, rc = log.rc[ch]
        t_v, v, valid = log.vel[ch]
        try:
            out[ch] = fit_rc_fopdt(t_rc, rc, t_v, v, valid=valid, channel=ch, **kw)
        except ValueError as e:
            why[ch] = str(e).replace("fit_rc_fopdt: ", "")
    if not out:
        raise InputError(f"{log.path}: nothing to fit: " + "; ".join(f"{ch}: {w}" for ch, w in why.items()))
    return out, why


def sha256_file(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def fit_document(log: RcLog, fits: dict, skipped: dict | None = None) -> dict:
    """The TOML document of a fit: ``[format]``, ``[source]`` (the log's path, sha256, format,
    rows, velocity source), ``[fit.<channel>]`` (gain, dead time, tau, samples, residual) and
    ``[dynamics]``: the :class:`~mirrorbench.flight.dynamics.TelloDynamicsParams` fields the fit
    implies (``rc_gain_xy_mps`` and ``tau_v_s`` from ``fb``, else ``lr``; ``rc_link_delay_s`` the
    dead time; ``rc_gain_z_ratio`` from ``ud`` when a horizontal channel was fitted too)."""
    import datetime as _dt

    from mirrorbench import __version__

    n = sum(f.n_samples for f in fits.values())
    worst = max(f.rmse_mps for f in fits.values())
    doc = {
        "format": {"name": FIT_FORMAT, "version": 1},
        "source": {"log": str(log.path), "log_sha256": sha256_file(log.path), "format": log.format,
                   "velocity": log.velocity, "rows": int(log.n_rows), "n_samples": int(n),
                   "fit_rmse_mps": float(worst), "model": "first order plus dead time per rc channel",
                   "created_utc": _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat(),
                   "mirrorbench_version": __version__},
        "fit": {ch: f.to_dict() for ch, f in fits.items()},
    }
    if skipped:
        doc["source"]["skipped"] = {ch: str(w) for ch, w in skipped.items()}
    dyn = {}
    xy = fits.get("fb") or fits.get("lr")
    if xy is not None and xy.gain_mps > 0:
        dyn.update(rc_gain_xy_mps=round(xy.gain_mps, 4), tau_v_s=round(xy.tau_s, 4),
                   rc_link_delay_s=round(min(xy.dead_time_s, 1.0), 4))
        z = fits.get("ud")
        if z is not None and z.gain_mps > 0:
            dyn["rc_gain_z_ratio"] = round(z.gain_mps / xy.gain_mps, 4)
    if dyn:
        doc["dynamics"] = dyn
    return doc


def write_fit(doc: dict, out) -> Path:
    """Write the fit document as TOML (atomically), with a header saying what it is."""
    import tomli_w

    from mirrorbench.atomic_io import atomic_write_text

    return atomic_write_text(Path(out), _header(doc) + tomli_w.dumps(doc))


def fit_toml(doc: dict) -> str:
    import tomli_w

    return _header(doc) + tomli_w.dumps(doc)


def _header(doc: dict) -> str:
    return ("# rc response fitted by `mirrorbench landing fit-dynamics` (first order plus dead time per\n"
            f"# channel) from {doc['source']['log']}. [dynamics] holds the TelloDynamicsParams fields it\n"
            "# implies; the simulator's defaults are NOT changed by this file.\n")
