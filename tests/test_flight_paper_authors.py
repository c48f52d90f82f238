"""The ``paper_authors`` preset against the authors' formulas computed by hand, the settle counters
against hand-counted tick sequences, and the cascade's horizontal cap in a simulated flight."""

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mirrorbench.flight.controllers import (CascadeController, CascadeParams, ControlContext, PaperParams,
                                            make_controller)
from mirrorbench.flight.paper_rules import SettleCounter, lateral_rc
from mirrorbench.flight.params import FlightParams
from mirrorbench.flight.perception import MarkerEstimate

ROOT = Path(__file__).resolve().parents[1]


def est(x, y=0.0, z=1.5, view="forward", t=0.0):
    p = np.array([x, y, z], float)
    return MarkerEstimate(frame_index=0, t_received_s=t, t_capture_s=None, view=view, part="outer", method="opencv",
                          p_body_m=p, p_level_m=p, reproj_error_px=0.1, ambiguous=False,
                          centre_px=np.array([240.0, 90.0]), corners_px=np.zeros((4, 2)))


def ctx(e, t=0.0, last=None):
    return ControlContext(t_s=t, dt_s=0.1, phase="approach_top", time_in_phase_s=t, est=e,
                          last_est=e if e is not None else last)


def authors_y(u):
    """pid.py by hand: 15 if u >= 350 else int(0.5 u); <= -4: -5, >= 4: +5, else 0; djitellopy clamps to 100."""
    v = 15 if u >= 350 else int(u * 0.5)
    if v <= -4:
        v -= 5
    elif v >= 4:
        v += 5
    else:
        v = 0
    return max(-100, min(100, v))


@pytest.mark.parametrize("u, want_authors, want_clamp", [
    (349.9, 100, 20),   # int(174.95) = 174, + 5 = 179 -> 100 on the wire; the clamp reading: 15 + 5
    (350.0, 20, 20),    # at the threshold: 15 + 5
    (1000.0, 20, 20),   # above it
    (100.0, 55, 20),    # int(50) + 5
    (40.0, 25, 20),     # int(20) + 5
    (-100.0, -55, -20),  # no cap for negative u: int(-50) - 5
    (-1000.0, -100, -20),  # int(-500) - 5 = -505 -> -100
    (8.0, 9, 9), (7.9, 0, 0), (-8.0, -9, -9), (-7.9, 0, 0),  # the +/-4 deadband and the 5 offset
])
def test_lateral_rule_against_the_authors_formula(u, want_authors, want_clamp):
    assert authors_y(u) == want_authors
    assert lateral_rc(u, "authors") == want_authors
    assert lateral_rc(u, "clamp") == want_clamp


def test_paper_authors_lateral_through_the_pid():
    c = make_controller("paper_authors")
    p = make_controller("paper")
    # e_y = 300 mm: tick 1 u = 0.1*300 + 0.1*(300 - 0) = 60 -> int(30) + 5 = 35 (paper: 15 + 5 = 20)
    assert c.approach(ctx(est(3.0, 0.3)))[0] == 35 and p.approach(ctx(est(3.0, 0.3)))[0] == 20
    # e_y = 600 mm: u = 60 + 0.1*(600 - 300) = 90 -> int(45) + 5 = 50, and the forward rc is zeroed
    rc = c.approach(ctx(est(3.0, 0.6)))
    assert rc[0] == 50 and rc[1] == 0
    c = make_controller("paper_authors")
    # e_y = 2 m: tick 1 u = 200 + 200 = 400 >= 350 -> 15 + 5 = 20; tick 2 u = 200 -> int(100) + 5 -> 100
    assert c.approach(ctx(est(3.0, 2.0)))[0] == 20
    assert c.approach(ctx(est(3.0, 2.0)))[0] == 100
    # to the left nothing caps it: tick 1 u = -400 -> int(-200) - 5 -> -100
    assert make_controller("paper_authors").approach(ctx(est(3.0, -2.0)))[0] == -100


def test_settle_counters_on_a_bad_frame():
    ticks = [(0, 0), (0, 0), (0, 0), (35, 0), (0, 0), (0, 0)]  # (lr, fb); the 4th tick fails
    cum, con = SettleCounter("cumulative_frames", frames=5), SettleCounter("consecutive_frames", frames=5)
    for k, (lr, fb) in enumerate(ticks):
        cum.tick(0.1 * k, lr, fb, fresh=True)
        con.tick(0.1 * k, lr, fb, fresh=True)
    assert cum.count == 5 and cum.done(0.5)  # 3 + 2: never reset
    assert con.count == 2 and not con.done(0.5)  # reset by the 4th tick
    # the authors' condition is fb == 0 and -4 < lr < 4, and frames without an estimate count too
    c = SettleCounter("cumulative_frames", frames=3)
    for lr, fb in ((3, 0), (-3, 0), (0, 7)):
        c.tick(0.0, lr, fb, fresh=False)
    assert c.count == 2
    # consecutive_s (paper): time since x = y = 0 on frames with an estimate; frames without one change nothing
    s = SettleCounter("consecutive_s", seconds=0.3)
    for t, lr, fresh in ((0.0, 0, True), (0.1, 35, False), (0.2, 0, True), (0.3, 0, True)):
        s.tick(t, lr, 0, fresh)
    assert s.zero_since == 0.0 and s.done(0.3)


def test_paper_authors_settle_counts_cumulatively_in_the_controller():
    """Top view, x = 0.9 m (< 1100 mm: forward rc 0). Lateral errors 0, 0, 0, 0.3, 0, 0, 0 m give lr
    0, 0, 0, 35 (u = 30 + 30 = 60), -20 (u = 0 + 0.1*(0 - 300) = -30 -> int(-15) - 5), 0, 0."""
    ys = [0.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0]
    table = {"settle_frames": 5}
    runs = {}
    for mode in ("cumulative_frames", "consecutive_frames"):
        c = make_controller("paper_authors", {**table, "settle_counter": mode})
        lrs, arrived = [], []
        for k, y in enumerate(ys):
            cx = ctx(est(0.9, y, view="mirror"), t=0.1 * k)
            lrs.append(c.approach(cx)[0])
            arrived.append(c.arrived(cx))
        runs[mode] = (lrs, arrived)
    assert runs["cumulative_frames"][0] == [0, 0, 0, 35, -20, 0, 0]
    assert runs["cumulative_frames"][1] == [False] * 6 + [True]  # 3 + 2 zero ticks = 5
    assert runs["consecutive_frames"][1] == [False] * 7  # only 2 since the bad ticks
    # a tick without an estimate holds the last rc (0) and counts as one of the authors' iterations
    c = make_controller("paper_authors", {"settle_frames": 2})
    last = est(0.9, 0.0, view="mirror")
    c.approach(ctx(last))
    c.approach(ctx(None, 0.1, last=last))
    assert c.arrived(ctx(None, 0.1, last=last))


def test_paper_authors_final_move_uses_the_trigger_estimate_truncated():
    c, p = make_controller("paper_authors"), make_controller("paper")
    trigger = est(0.4599, 0.0, 0.65, view="mirror")
    for k in (c, p):
        assert k.at_final_height(ctx(trigger))
        k.settle(ctx(est(0.30, 0.0, 0.65, view="mirror")))  # the pause's estimate
    assert c.final_displacement(ctx(None, last=trigger)).commands == ("forward 45",)  # abs(int(459.9 / 10))
    assert p.final_displacement(ctx(None, last=trigger)).commands == ("forward 30",)  # the pause's mean


def test_preset_survives_the_full_parameter_table():
    """The flight parameters hand make_controller the whole [controller.paper] table, defaults
    included: the preset's values must still apply, and a value someone set must win."""
    full = dataclasses.asdict(FlightParams().controller.paper)
    assert full == dataclasses.asdict(PaperParams())
    a = make_controller("paper_authors", full)
    assert (a.P.y_cap_rule, a.P.settle_counter, a.P.final_estimate) == ("authors", "cumulative_frames", "trigger")
    # everything else is paper's (the authors' flown constants)
    rest = {k: v for k, v in dataclasses.asdict(a.P).items() if k not in ("y_cap_rule", "settle_counter", "final_estimate")}
    assert rest == {k: v for k, v in full.items() if k not in ("y_cap_rule", "settle_counter", "final_estimate")}
    a = make_controller("paper_authors", {**full, "settle_counter": "consecutive_frames", "settle_frames": 40})
    assert a.P.settle_counter == "consecutive_frames" and a.P.settle_frames == 40 and a.P.y_cap_rule == "authors"


def test_cascade_horizontal_cap():
    c = CascadeController(CascadeParams(rc_max_xy=20), gain_xy_mps=0.75, gain_z_mps=0.375)
    # 0.3 m/s forward -> 40 -> 20; -0.3 m/s right -> -40 -> -20; 0.3 m/s down -> rc -80 -> rc_max 60
    assert c._rc(np.array([0.3, -0.3, 0.3])) == (-20, 20, -60, 0)
    assert CascadeController(gain_xy_mps=0.75)._rc(np.array([0.3, 0.0, 0.0]))[1] == 40  # 0: rc_max (60)


def test_equal_cap_cascade_never_exceeds_its_cap_in_flight(tmp_path):
    from mirrorbench.config.scene import load_scene
    from mirrorbench.flight.simflight import QUICK_OVERRIDES, fly_simulation

    sc = load_scene(ROOT / "scenes" / "table1_indoor.toml")
    maxes = {}
    for cap in (0, 20):
        P = FlightParams().with_overrides({**QUICK_OVERRIDES, "fidelity.frames": "synthetic", "controller.name": "cascade",
                                           "controller.cascade.rc_max_xy": cap})
        s = fly_simulation(sc, P, 3, tmp_path / str(cap), plot=False)
        assert s["landed"] and s["end_reason"] == "nominal"
        df = pd.read_parquet(tmp_path / str(cap) / "flight.parquet")
        maxes[cap] = int(max(df["rc_lr"].abs().max(), df["rc_fb"].abs().max()))
    assert maxes[20] == 20  # the cap is reached and never exceeded
    assert maxes[0] > 20  # uncapped, the same flight commands more: the cap is what limits it
