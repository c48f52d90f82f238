"""Failsafe episodes from the landings' state logs: hand-built event lists, and the committed
landing report's counts against an independent recount of its flight logs."""

import json
from pathlib import Path

import pandas as pd

from mirrorbench.flight.episodes import OFF_NOMINAL, episodes, hover_ticks, phase_transitions

ROOT = Path(__file__).resolve().parents[1]
LANDING = ROOT / "reports" / "landing"


def _ev(*texts):
    return [{"t_s": float(i), "text": t} for i, t in enumerate(texts)]


def test_episodes_of_hand_built_logs():
    ev = _ev("connect -> ok", "phase acquire -> approach_forward", "phase approach_forward -> hold (marker_lost)",
             "phase hold -> approach_forward (reacquired)", "phase approach_forward -> approach_top",
             "phase approach_top -> hold (marker_lost)", "phase hold -> search", "phase search -> hold (search_timeout)",
             "phase hold -> search", "phase search -> fallback_land (marker_lost)", "phase fallback_land -> landed")
    assert phase_transitions(ev)[0] == (1.0, "acquire", "approach_forward", "")
    e = episodes(ev)
    assert [x["states"] for x in e] == ["hold", "hold>search>hold>search>fallback_land"]
    assert [x["recovered"] for x in e] == [True, False]
    assert e[0]["path"] == "approach_forward -> hold (marker_lost) -> approach_forward (reacquired)"
    assert e[1]["trigger"] == "marker_lost" and e[1]["exit"] == "landed" and e[1]["from_state"] == "approach_top"
    assert (e[0]["t_start_s"], e[0]["t_end_s"]) == (2.0, 3.0)
    # a failsafe landing straight from a nominal state is an episode; a nominal log has none
    em = episodes(_ev("phase descend -> emergency_land (timeout)", "phase emergency_land -> landed"))
    assert len(em) == 1 and em[0]["trigger"] == "timeout" and not em[0]["recovered"]
    assert episodes(_ev("phase acquire -> approach_forward", "phase land -> landed")) == []
    # a log that stops inside an episode
    assert episodes(_ev("phase descend -> hold (marker_lost)"))[0]["exit"] == "(log ends)"


def test_hover_ticks_count_frozen_video_or_stale_state():
    f = pd.DataFrame({"frame_age_s": [0.1, 0.6, 0.2, 0.1], "state_age_s": [0.0, 0.0, 1.5, 0.2]})
    assert hover_ticks(f, 0.5, 1.0) == 2 and hover_ticks(f, 0.7, 2.0) == 0


def _off_runs(phases):
    """Episodes recounted from the logged phase of every tick (flight.parquet): maximal runs of
    off-nominal ticks -- independent of the events the report parses."""
    off = [p in OFF_NOMINAL for p in phases]
    return sum(1 for i, o in enumerate(off) if o and (i == 0 or not off[i - 1]))


def test_committed_landing_counts_match_a_recount_of_the_flight_logs():
    runs = pd.read_parquet(LANDING / "runs.parquet")
    counts = pd.read_csv(LANDING / "failsafes.csv").set_index(["group", "controller"])
    eps = pd.read_csv(LANDING / "failsafe_episodes.csv")
    for (g, c), sub in runs.groupby(["group", "controller"]):
        n_ep, n_with, n_hold = 0, 0, 0
        for lid in sub["landing_id"]:
            d = LANDING / "flights" / lid
            k = _off_runs(pd.read_parquet(d / "flight.parquet", columns=["phase"])["phase"].tolist())
            s = json.loads((d / "summary.json").read_text())
            n_hold += sum(e["text"].startswith("phase ") and " -> hold" in e["text"] for e in s["events"])
            n_ep += k
            n_with += k > 0
        r = counts.loc[(g, c)]
        assert (r["episodes"], r["landings_with_episode"], r["entries_hold"]) == (n_ep, n_with, n_hold), (g, c)
        assert r["landings"] == len(sub) and r["n_logs_missing"] == 0
        assert len(eps[(eps["group"] == g) & (eps["controller"] == c)]) == n_ep
    # what the issue asked to see: the README states the main paper landings' episodes as recounted
    # here (counts and each episode's path), not hidden behind "landed"
    p_runs = runs[(runs["group"] == "main") & (runs["controller"] == "paper")]
    n_with = sum(_off_runs(pd.read_parquet(LANDING / "flights" / lid / "flight.parquet", columns=["phase"])
                           ["phase"].tolist()) > 0 for lid in p_runs["landing_id"])
    p = counts.loc[("main", "paper")]
    n = len(p_runs)
    text = (LANDING / "README.md").read_text()
    assert f"| paper | {n} | " in text and f"| {n_with}/{n} ({int(p['episodes'])} episode" in text
    if n_with:
        assert f"**main / paper**: {n_with} of {n} landings left the nominal sequence" in text
        for path in eps[(eps["group"] == "main") & (eps["controller"] == "paper")]["path"]:
            assert path in text
    else:
        assert f"**main / paper**: none of {n} landings left the nominal sequence" in text
