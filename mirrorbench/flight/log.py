"""Flight logs: ``flight.parquet`` (one row per control tick, plus the final row after
touchdown), ``summary.json``, and the Figure-12-style plot ``flight_xyz.png``.

``flight.parquet`` columns (``LOG_COLUMNS``; units in the names; the issue's contract columns are
``t_s``, ``phase``, ``true_x_m``, ``true_y_m``, ``true_z_m``):

- ``t_s``: seconds since the autonomy start t0 (negative before it); ``t_sim_s``: drone clock;
  ``phase`` (state machine state); ``event`` (transitions, SDK exchanges, failsafes; '' if none);
- frame and detection: ``frame_index`` (-1: no new frame), ``frame_age_s``, ``detected``,
  ``view``, ``part``, ``method``, ``reproj_error_px``, ``ambiguous``, ``centre_u_px``, ``centre_v_px``;
- estimate: ``est_{x,y,z}_m`` marker in the body frame (FRD), ``est_level_{x,y,z}_m`` levelled,
  ``filt_{x,y}_m`` (cascade filter, level heading frame);
- commands: ``rc_lr``, ``rc_fb``, ``rc_ud``, ``rc_yaw``, ``sdk_cmd``, ``sdk_reply``, ``sdk_latency_s``;
- state (SDK units): ``state_pitch_deg``, ``state_roll_deg``, ``state_yaw_deg``, ``state_h_cm``,
  ``state_tof_cm``, ``state_bat``, ``state_vgx``, ``state_vgy``, ``state_vgz`` (dm/s), ``state_age_s``;
- simulation only: ``true_{x,y,z}_m`` the body (IMU) in the MARKER frame (x right, y to the printed
  top, z up from the floor), ``true_w{x,y,z}_m`` in the world, ``true_v{x,y,z}_mps``,
  ``true_{roll,pitch,yaw}_deg``, ``wind_{x,y,z}_mps``, ``true_mode``, ``true_battery_pct``.

No wall-clock value is in the Parquet file, so the same seed gives a byte-identical file; costs
(render seconds, wall time) go to ``summary.json``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from mirrorbench.atomic_io import atomic_write

LOG_COLUMNS = {
    "t_s": float, "t_sim_s": float, "phase": str, "event": str, "frame_index": int, "frame_age_s": float,
    "detected": bool, "view": str, "part": str, "method": str, "reproj_error_px": float, "ambiguous": bool,
    "centre_u_px": float, "centre_v_px": float, "est_x_m": float, "est_y_m": float, "est_z_m": float,
    "est_level_x_m": float, "est_level_y_m": float, "est_level_z_m": float, "filt_x_m": float, "filt_y_m": float,
    "rc_lr": int, "rc_fb": int, "rc_ud": int, "rc_yaw": int, "sdk_cmd": str, "sdk_reply": str,
    "sdk_latency_s": float, "state_pitch_deg": float, "state_roll_deg": float, "state_yaw_deg": float,
    "state_h_cm": float, "state_tof_cm": float, "state_bat": float, "state_vgx": float, "state_vgy": float,
    "state_vgz": float, "state_age_s": float, "true_x_m": float, "true_y_m": float, "true_z_m": float,
    "true_wx_m": float, "true_wy_m": float, "true_wz_m": float, "true_vx_mps": float, "true_vy_mps": float,
    "true_vz_mps": float, "true_roll_deg": float, "true_pitch_deg": float, "true_yaw_deg": float,
    "wind_x_mps": float, "wind_y_mps": float, "wind_z_mps": float, "true_mode": str, "true_battery_pct": float,
}
SIM_COLUMNS = tuple(c for c in LOG_COLUMNS if c.startswith(("true_", "wind_")))


class FlightLog:
    """Collects one row per tick (dicts with keys of :data:`LOG_COLUMNS`)."""

    def __init__(self):
        self.rows: list[dict] = []

    def add(self, row: dict, final: bool = False) -> None:
        self.rows.append(dict(row))

    def frame(self, t0_sim_s: float | None) -> pd.DataFrame:
        """The log as a DataFrame with every column of :data:`LOG_COLUMNS` (typed; missing -> NaN / '')."""
        t_first = self.rows[0]["t_sim_s"] if self.rows else 0.0
        t0 = t_first if t0_sim_s is None else t0_sim_s
        data = {}
        for col, typ in LOG_COLUMNS.items():
            if col == "t_s":
                data[col] = np.array([r["t_sim_s"] - t0 for r in self.rows], dtype=float)
                continue
            vals = [r.get(col) for r in self.rows]
            if typ is str:
                data[col] = pd.array(["" if v is None else str(v) for v in vals], dtype="string")
            elif typ is bool:
                data[col] = np.array([bool(v) if v is not None else False for v in vals], dtype=bool)
            elif typ is int:
                data[col] = np.array([int(v) if v is not None else 0 for v in vals], dtype=np.int64)
            else:
                data[col] = np.array([float(v) if v is not None else np.nan for v in vals], dtype=float)
        return pd.DataFrame(data)


def write_parquet(df: pd.DataFrame, path: Path) -> None:
    atomic_write(path, lambda p: df.to_parquet(p, index=False, compression="zstd"))


def write_json(obj, path: Path) -> None:
    def w(p):
        with open(p, "w") as fh:
            json.dump(obj, fh, indent=2, sort_keys=True, default=_json_default)
            fh.write("\n")

    atomic_write(path, w)


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _nan_none(x):
    return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else x


def landing_summary(result, df: pd.DataFrame, marker_side_m: float | None = None) -> dict:
    """The summary fields computed from a :class:`~mirrorbench.flight.strategy.FlightResult` and
    its log. ``landing_error_m`` is the horizontal distance body -> marker centre at the end (the
    paper's measure), from the truth in simulation (NaN on a real flight)."""
    last = df.iloc[-1] if len(df) else None
    ex = float(last["true_x_m"]) if last is not None else math.nan
    ey = float(last["true_y_m"]) if last is not None else math.nan
    err = math.hypot(ex, ey) if math.isfinite(ex) and math.isfinite(ey) else math.nan
    landed = bool(result.landed)
    if last is not None and last["true_mode"]:
        landed = landed and str(last["true_mode"]) == "landed"
    on_marker = (bool(abs(ex) <= marker_side_m / 2 and abs(ey) <= marker_side_m / 2)
                 if marker_side_m and math.isfinite(err) else None)
    t0 = result.t0_sim_s
    steps = result.steps_s
    return {
        "landed": landed,
        "landing_error_m": _nan_none(err),
        "landing_error_x_m": _nan_none(ex),
        "landing_error_y_m": _nan_none(ey),
        "on_marker": on_marker,
        "duration_s": _nan_none(result.duration_s),
        "phase_times_s": {k: round(v, 6) for k, v in result.phase_times_s.items()},
        "steps_s": {k: _nan_none(v) for k, v in steps.items()},
        "end_reason": result.end_reason,
        "aborted": result.aborted,
        "failsafes": [{"t_s": round(t, 6), "reason": r} for t, r in result.failsafes],
        "t0_sim_s": t0,
        "sim_time_s": result.t_end_sim_s,
        "exit_code": result.exit_code,
        "events": [{"t_s": round(t - (t0 or 0.0), 6), "text": e} for t, e in result.events],
    }


# ----------------------------------------------------------------------------- plots
PHASE_COLOURS = {"acquire": "#dddddd", "approach_forward": "#cfe2f3", "blind_transit": "#f4cccc",
                 "approach_top": "#d9ead3", "descend": "#fff2cc", "settle": "#ead1dc", "displace": "#d0e0e3",
                 "pause": "#d0e0e3", "land": "#b4a7d6", "hold": "#f9cb9c", "search": "#f6b26b",
                 "emergency_land": "#e06666", "fallback_land": "#e06666"}


def _phase_spans(df: pd.DataFrame) -> list[tuple[str, float, float]]:
    spans, cur, start = [], None, None
    for t, ph in zip(df["t_s"], df["phase"]):
        if ph != cur:
            if cur is not None:
                spans.append((cur, start, t))
            cur, start = ph, t
    if cur is not None and len(df):
        spans.append((cur, start, float(df["t_s"].iloc[-1])))
    return spans


def flight_title(controller: str, seed: int, summary: dict) -> str:
    """The title of a flight's plot: controller, seed, outcome, error (cm), duration (s), end reason."""
    err = summary["landing_error_m"]
    return (f"{controller}, seed {seed}: " + ("landed" if summary["landed"] else "NOT landed")
            + (f", error {100 * err:.1f} cm" if err is not None else "")
            + (f", {summary['duration_s']:.1f} s" if summary["duration_s"] is not None else "")
            + f" ({summary['end_reason']})")


def plot_flight(df: pd.DataFrame, path: Path, title: str = "") -> Path:
    """Figure 12 style: the marker relative to the drone (lateral, forward, height) vs time, the
    estimate as dots and (simulation) the truth as a line, phases shaded; (d) top-down track."""
    from mirrorbench.bench.plots import _plt, _save

    plt = _plt()
    fig = plt.figure(figsize=(11, 8))
    axes = [fig.add_subplot(2, 2, k + 1) for k in range(4)]
    t = df["t_s"].to_numpy()
    sim = df["true_x_m"].notna().any()
    # truth: the marker relative to the body, in a level heading frame = -(body in marker frame),
    # marker x right = drone's right for a drone facing the printed top (marker y)
    series = [("lateral offset of the marker (right +, cm)", 100 * df["est_level_y_m"], -100 * df["true_x_m"]),
              ("forward distance to the marker (m)", df["est_level_x_m"], -df["true_y_m"]),
              ("height above the marker (m)", df["est_level_z_m"], df["true_z_m"])]
    spans = _phase_spans(df)
    for ax, (label, est, truth) in zip(axes[:3], series):
        for ph, a, b in spans:
            if ph in PHASE_COLOURS:
                ax.axvspan(a, b, color=PHASE_COLOURS[ph], alpha=0.6, lw=0)
        if sim:
            ax.plot(t, truth, color="k", lw=1.2, label="truth (sim)")
        m = df["detected"].to_numpy()
        for view, colour in (("forward", "tab:blue"), ("mirror", "tab:green")):
            sel = m & (df["view"] == view).to_numpy()
            ax.plot(t[sel], est[sel], ".", ms=3, color=colour,
                    label="estimate, " + ("forward view" if view == "forward" else "top view"))
        ax.set_xlabel("time since the autonomous landing command (s)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].axhline(15, color="grey", ls=":", lw=0.8)
    axes[0].axhline(-15, color="grey", ls=":", lw=0.8)
    ax = axes[3]
    if sim:
        ax.plot(-100 * df["true_x_m"], -100 * df["true_y_m"], color="k", lw=1.0)
        ax.plot([-100 * df["true_x_m"].iloc[0]], [-100 * df["true_y_m"].iloc[0]], "o", color="tab:blue", label="start")
        ax.plot([-100 * df["true_x_m"].iloc[-1]], [-100 * df["true_y_m"].iloc[-1]], "x", color="tab:red", ms=9,
                label="touchdown")
    ax.add_patch(plt.Rectangle((-12.5, -12.5), 25, 25, fill=False, color="tab:gray"))
    ax.set_xlabel("marker right of the drone (cm)")
    ax.set_ylabel("marker ahead of the drone (cm)")
    ax.set_title("(d) track relative to the marker (sim truth)", fontsize="small")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    for k, name in enumerate(("(a) lateral", "(b) forward", "(c) height")):
        axes[k].set_title(name, fontsize="small")
    handles = [plt.Rectangle((0, 0), 1, 1, color=c, alpha=0.6) for p, c in PHASE_COLOURS.items()
               if any(s[0] == p for s in spans)]
    names = [p for p in PHASE_COLOURS if any(s[0] == p for s in spans)]
    h0, l0 = axes[1].get_legend_handles_labels()
    fig.legend(h0 + handles, l0 + names, loc="lower center", ncol=6, fontsize="small", frameon=False)
    fig.suptitle(title or "Flight", fontsize="medium")
    fig.tight_layout(rect=(0, 0.08, 1, 0.97))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    del _save
    return Path(path)
