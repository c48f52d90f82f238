"""Logged flights for the rc-response fit (:mod:`.rcfit`), and the fit's TOML document.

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
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mirrorbench.errors import InputError
from mirrorbench.flight.rcfit import CHANNELS, fit_rc_fopdt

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
FIT_FORMAT = "mirrorbench-fitted-dynamics"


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
