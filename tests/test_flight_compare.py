"""The landing experiment's [compare] group: parsing, its cost, paired starts, and its report section
(Table 2 for the presets with n and intervals, the equal-caps comparison) on synthetic landings."""

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from mirrorbench.cli import main
from mirrorbench.flight.compare import compare_tables, label
from test_flight_landing import experiment as landing_experiment

ROOT = Path(__file__).resolve().parents[1]


def test_shipped_compare_group_is_paired_capped_and_cheap():
    from mirrorbench.flight.montecarlo import _jobs, load_experiment
    from mirrorbench.flight.params import flight_params_from_dict

    exp = load_experiment(ROOT / "experiments" / "landing.toml")
    g = [g for g in exp.groups if g.name == "compare"][0]
    assert g.controllers == ["paper", "paper_authors", "paper_text", "cascade"] and g.frames == "synthetic"
    P = flight_params_from_dict(g.params, "test")
    assert P.controller.cascade.rc_max_xy == 20 and P.fidelity.frames == "synthetic"
    assert label("cascade", g.params) == "cascade (rc_max_xy = 20)" and label("paper_authors", g.params) == "paper_authors"
    jobs = _jobs(exp)
    others = [j for j in jobs if j["group"].name != "compare"]
    cmp = [j for j in jobs if j["group"].name == "compare"]
    assert len(cmp) == 4 * 4 and len(cmp) <= 0.3 * len(others)  # at most 30 % more landings
    main_start = {j["index"]: (j["start"], j["seed"]) for j in jobs if j["group"].name == "main"}
    for j in cmp:  # paired with the main group's landing of the same index
        assert (j["start"], j["seed"]) == main_start[j["index"]]
    assert {j["controller"] for j in others} == {"paper", "cascade"}  # the other groups are unchanged
    q = load_experiment(ROOT / "experiments" / "landing.toml", quick=True)
    assert [g.landings for g in q.groups if g.name == "compare"] == [1]


def experiment(tmp_path: Path, compare: str) -> Path:
    return landing_experiment(tmp_path, compare, name="compare_test", controllers=("paper",), seed=4)


@pytest.mark.parametrize("compare, field", [
    ('[compare]\ncontrollers = ["paper", "nope"]', "compare.controllers"),
    ('[compare]\nbogus = 1', "compare.bogus"),
    ('[compare]\nframes = "film"', "compare.frames"),
    ('[compare]\nparams = { controller = { cascade = { rc_max_xy = 200 } } }', "compare.params.controller.cascade.rc_max_xy"),
])
def test_compare_errors(tmp_path, capsys, compare, field):
    out = tmp_path / "never"
    assert main(["landing", str(experiment(tmp_path, compare)), "--out", str(out)]) == 2
    assert field in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_compare_group_report_end_to_end(tmp_path):
    exp = experiment(tmp_path, '''[compare]
frames = "synthetic"
landings = 1
controllers = ["paper_authors", "paper_text", "cascade"]
params = { controller = { cascade = { rc_max_xy = 20 }, paper = { settle_frames = 60 } } }
''')
    out = tmp_path / "report"
    assert main(["landing", str(exp), "--out", str(out), "--no-progress"]) == 0
    runs = pd.read_csv(out / "runs.csv")
    cmp = runs[runs["group"] == "compare"]
    assert sorted(cmp["controller"]) == ["cascade", "paper_authors", "paper_text"]
    assert cmp["landed"].all()
    assert runs["start_distance_m"].nunique() == 1 and runs["seed"].nunique() == 1  # paired with main
    t2 = pd.read_csv(out / "compare_table2.csv")
    avg = t2[t2["run"] == "Average"].set_index("controller")
    assert {"paper_authors", "paper_text", "cascade"} <= set(avg.index)
    for c in ("paper_authors", "paper_text"):
        row = cmp[cmp["controller"] == c].iloc[0]
        assert avg.loc[c, "duration_s"] == pytest.approx(row["duration_s"])
        assert avg.loc[c, "step2_s"] == pytest.approx(row["step2_s"])
    # paper_authors hovers 60 ticks (cumulative): at 10 Hz at least 6 s of Step 2
    assert cmp.loc[cmp["controller"] == "paper_authors", "step2_s"].iloc[0] >= 6.0
    err = pd.read_csv(out / "compare_errors.csv").set_index("controller")
    assert err.loc["cascade", "label"] == "cascade (rc_max_xy = 20)"
    assert err.loc["cascade", "max_rc_lr"] <= 20 and err.loc["cascade", "max_rc_fb"] == 20  # the cap, measured
    flight = pd.read_parquet(out / "flights" / cmp.loc[cmp["controller"] == "paper_text", "landing_id"].iloc[0]
                             / "flight.parquet")
    assert err.loc["paper_text", "max_rc_fb"] == flight["rc_fb"].abs().max()
    assert (err["n"] == 1).all()
    readme = (out / "README.md").read_text()
    assert "## The paper controller's presets, and the controllers at equal speed caps" in readme
    assert "| paper_authors (settle_frames = 60) | 1 |" in readme and "(n 1)" in readme
    assert "**paper_text (settle_frames = 60) vs paper_authors (settle_frames = 60)** (1 pairs)" in readme
    assert "compare_table2.csv" in readme
    assert "| compare | paper_authors |" in readme  # the failsafe counts include the group


def _fake_runs():
    rows = []

    def add(group, variant, c, durs):
        for i, d in enumerate(durs):
            rows.append({"landing_id": f"{group}-{c}-{i}", "group": group, "variant": variant, "controller": c,
                         "index": i, "seed": i, "frames_source": "synthetic", "landed": True, "success": True,
                         "on_marker": True, "landing_error_m": 0.02, "err_x_m": 0.0, "err_y_m": 0.02,
                         "step1_s": d / 2, "step2_s": d / 4, "step3_s": d / 8, "step4_s": d / 8, "duration_s": d,
                         "end_reason": "nominal", "n_failsafes": 0})

    add("compare", "", "paper", [40.0, 44.0])
    add("compare", "", "cascade", [30.0, 34.0])
    add("sensitivity", "baseline", "cascade", [20.0, 24.0])
    add("sensitivity", "baseline", "paper", [40.0, 44.0])
    return pd.DataFrame(rows)


def test_equal_caps_reference_by_hand(tmp_path):
    from mirrorbench.flight.compare import _cap_share

    g = SimpleNamespace(name="compare", frames="synthetic", params={"controller": {"cascade": {"rc_max_xy": 20}}})
    T = compare_tables(tmp_path, SimpleNamespace(groups=[g]), _fake_runs())
    p = T["paired"].iloc[0]
    assert (p["base"], p["other"], p["n_pairs"]) == ("paper", "cascade", 2)
    assert p["time_ratio"] == pytest.approx(32.0 / 42.0) and p["mean_time_diff_s"] == pytest.approx(-10.0)
    u = T["uncapped"]
    assert u["n"] == 2 and u["mean_s"] == pytest.approx(22.0)
    assert u["paired"]["time_ratio"] == pytest.approx(32.0 / 22.0) and u["paired"]["n_pairs"] == 2
    # paper 42 s, uncapped cascade 22 s, capped 32 s: half of the 20 s gain is gone at equal caps
    assert _cap_share(T, u) == pytest.approx(0.5)
    # no flight logs here: the rc columns say so rather than inventing a number
    assert all(math.isnan(v) for v in T["errors"]["max_rc_fb"])
    t2 = T["table2"]
    assert t2.loc[(t2["controller"] == "cascade") & (t2["run"] == "Average"), "duration_s"].iloc[0] == 32.0
    assert np.isfinite(T["table2_compare"]["sim_ci_lo_s"]).all()
