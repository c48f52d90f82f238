"""Failsafe episodes of logged landings: every stretch a flight spent outside the nominal landing
sequence, counted from its state log.

The landing strategy (:mod:`mirrorbench.flight.strategy`) logs every state change as an event
``"phase A -> B"`` or ``"phase A -> B (reason)"`` in the flight's ``summary.json``. An *episode*
begins when the flight enters an off-nominal state (:data:`OFF_NOMINAL`: ``hold`` when the marker
is lost, ``search``, ``fallback_land``, ``emergency_land``, ``aborted``) from a nominal one, runs
through any further off-nominal states and ends when the flight is back in a nominal state
(*recovered*) or on the ground. A flight that recovers ends with ``end_reason`` ``nominal`` and
counts as "landed without failsafe" in the results; its episodes are counted here. The failsafe
hovers on a frozen video or a stale state (:meth:`LandingStrategy._check_failsafes` holds the rc at
zero below the landing thresholds) are no state change; they are counted from the flight log's
``frame_age_s`` / ``state_age_s`` against the flight's thresholds (``hover_ticks``).

This module reads logs only; it is not part of the validated flight code
(:data:`mirrorbench.flight.params.VALIDATED_CODE`).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

#: States outside the nominal landing sequence.
OFF_NOMINAL = ("hold", "search", "fallback_land", "emergency_land", "aborted")
#: Of those, the ones that land (or end) the flight instead of returning to the sequence.
LANDING_FAILSAFES = ("fallback_land", "emergency_land", "aborted")
_PHASE = re.compile(r"^phase (\S+) -> (\S+)(?: \((.*)\))?$")


def phase_transitions(events) -> list[tuple[float, str, str, str]]:
    """(t_s, from, to, reason) for every ``phase A -> B (reason)`` event, in log order."""
    out = []
    for e in events:
        m = _PHASE.match(str(e.get("text", "")))
        if m:
            out.append((float(e.get("t_s", float("nan"))), m.group(1), m.group(2), m.group(3) or ""))
    return out


def episodes(events) -> list[dict]:
    """The off-nominal episodes of one flight's events: per episode its start time, the trigger
    (the reason given on entering it), the states it went through (``"hold>search"``), how it ended
    (``exit``: the state and reason it left to), the whole ``path`` with every reason
    (``"descend -> hold (marker_lost) -> search -> approach_top (found)"``) and whether the flight
    ``recovered`` (returned to a nominal state rather than landing or stopping from the episode)."""
    out, cur = [], None
    for t, a, b, why in phase_transitions(events):
        step = b + (f" ({why})" if why else "")
        if b in OFF_NOMINAL:
            if cur is None:
                cur = {"t_start_s": t, "trigger": why or f"{a} -> {b}", "from_state": a, "states": [b],
                       "path": [a, step]}
            else:
                cur["states"].append(b)
                cur["path"].append(step)
            continue
        if cur is not None:
            cur["path"].append(step)
            cur.update(t_end_s=t, exit=step,
                       recovered=not any(s in LANDING_FAILSAFES for s in cur["states"]) and b != "landed")
            out.append(cur)
            cur = None
    if cur is not None:   # the log ends inside the episode
        cur.update(t_end_s=float("nan"), exit="(log ends)", recovered=False)
        out.append(cur)
    for k, e in enumerate(out):
        e["episode"] = k
        e["states"] = ">".join(e["states"])
        e["path"] = " -> ".join(e["path"])
    return out


def hover_ticks(flight, video_freeze_hold_s: float, state_stale_hold_s: float) -> int:
    """Ticks of a flight log (``flight.parquet``) on which the frozen-video or stale-state failsafe
    held the drone (frame or state at least as old as its hold threshold)."""
    held = None
    for col, thr in (("frame_age_s", video_freeze_hold_s), ("state_age_s", state_stale_hold_s)):
        if col in flight.columns:
            h = flight[col] >= thr
            held = h if held is None else (held | h)
    return int(held.sum()) if held is not None else 0


def episode_tables(runs, flights_dir: Path, thresholds: dict):
    """(per-episode table, per group x controller counts) for the landings in ``runs`` (one row per
    landing: ``landing_id``, ``group``, ``controller``, ``index``, ``end_reason``) from
    ``flights_dir/<landing_id>/summary.json`` (and ``flight.parquet`` for the hover ticks).
    ``thresholds``: {(group, variant): (video_freeze_hold_s, state_stale_hold_s)}; ``runs`` needs a
    ``variant`` column for them. A landing whose summary is missing is counted in ``n_logs_missing``."""
    import pandas as pd

    eps, per_flight = [], []
    for r in runs.itertuples(index=False):
        d = Path(flights_dir) / r.landing_id
        rec = {"group": r.group, "controller": r.controller, "landing_id": r.landing_id, "has_log": False,
               "n_episodes": 0, "hover_ticks": 0}
        if (d / "summary.json").is_file():
            s = json.loads((d / "summary.json").read_text())
            ep = episodes(s.get("events", []))
            rec.update(has_log=True, n_episodes=len(ep))
            for e in ep:
                eps.append({"group": r.group, "controller": r.controller, "landing_id": r.landing_id,
                            "index": int(r.index), "end_reason": r.end_reason, **e})
            key = (r.group, getattr(r, "variant", ""))
            if (d / "flight.parquet").is_file() and key in thresholds:
                fl = pd.read_parquet(d / "flight.parquet", columns=["frame_age_s", "state_age_s"])
                rec["hover_ticks"] = hover_ticks(fl, *thresholds[key])
        per_flight.append(rec)
    cols = ["group", "controller", "landing_id", "index", "end_reason", "episode", "t_start_s", "t_end_s",
            "from_state", "trigger", "states", "exit", "recovered", "path"]
    ep_df = pd.DataFrame(eps, columns=cols)
    pf = pd.DataFrame(per_flight)
    rows = []
    for (g, c), f in pf.groupby(["group", "controller"], sort=False):
        e = ep_df[(ep_df["group"] == g) & (ep_df["controller"] == c)]
        states = [s for x in e["states"] for s in x.split(">")]
        rows.append({"group": g, "controller": c, "landings": len(f), "n_logs_missing": int((~f["has_log"]).sum()),
                     "landings_with_episode": int((f["n_episodes"] > 0).sum()), "episodes": len(e),
                     "episodes_recovered": int(e["recovered"].sum()) if len(e) else 0,
                     "episodes_landed_by_failsafe": int((~e["recovered"].astype(bool)).sum()) if len(e) else 0,
                     **{f"entries_{s}": states.count(s) for s in OFF_NOMINAL},
                     "hover_ticks": int(f["hover_ticks"].sum())})
    return ep_df, pd.DataFrame(rows)
