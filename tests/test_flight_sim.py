"""Closed-loop landings in simulation: synthetic frames (seconds) and the rendered acceptance flight."""

import hashlib
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mirrorbench.cli import main
from mirrorbench.config.scene import load_scene
from mirrorbench.flight.params import FlightParams
from mirrorbench.flight.sim import FaultPlan
from mirrorbench.flight.simflight import QUICK_OVERRIDES, fly_simulation

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes" / "table1_indoor.toml"


def sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def quick(controller="paper", **over):
    return FlightParams().with_overrides({**QUICK_OVERRIDES, "fidelity.frames": "synthetic",
                                          "controller.name": controller, **over})


def check_landing(out: Path, summary: dict, tol_m: float = 0.15):
    df = pd.read_parquet(out / "flight.parquet")
    last = df.iloc[-1]
    assert summary["landed"] and summary["end_reason"] == "nominal"
    assert np.hypot(last["true_x_m"], last["true_y_m"]) < tol_m
    assert abs(last["true_z_m"]) < 0.1
    assert summary["landing_error_m"] == pytest.approx(float(np.hypot(last["true_x_m"], last["true_y_m"])))
    # started with the marker in the forward view and passed through the blind spot: every forward-view
    # detection precedes every top-view one, with a gap of more than a second without any detection
    first = df[df["detected"]].iloc[0]
    assert first["view"] == "forward"
    assert "blind_transit" in set(df["phase"])
    t_fwd = df.loc[df["detected"] & (df["view"] == "forward"), "t_s"]
    t_top = df.loc[df["detected"] & (df["view"] == "mirror"), "t_s"]
    assert t_fwd.max() < t_top.min() - 1.0
    return df


@pytest.mark.parametrize("controller", ["paper", "cascade"])
def test_synthetic_closed_loop_lands(tmp_path, controller):
    sc = load_scene(SCENE)
    s = fly_simulation(sc, quick(controller), 11, tmp_path, plot=False)
    df = check_landing(tmp_path, s)
    assert set(s["steps_s"]) == {"step1_s", "step2_s", "step3_s", "step4_s"}
    assert sum(s["steps_s"].values()) == pytest.approx(s["duration_s"])
    assert df["t_s"].iloc[-1] == pytest.approx(s["duration_s"], abs=0.01)


def test_same_seed_same_log_bytes(tmp_path):
    sc = load_scene(SCENE)
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    for d, seed in ((a, 5), (b, 5), (c, 6)):
        fly_simulation(sc, quick("cascade", **{"wind.preset": "outdoor_light", "strategy.max_flight_s": 5.0}), seed, d,
                       plot=False)
    assert sha(a / "flight.parquet") == sha(b / "flight.parquet")
    assert sha(a / "flight.parquet") != sha(c / "flight.parquet")


def test_sim_fault_frozen_video_lands(tmp_path):
    sc = load_scene(SCENE)
    s = fly_simulation(sc, quick("cascade"), 3, tmp_path, plot=False, faults=FaultPlan(freeze_video=(2.0, 30.0)))
    assert s["landed"] and s["end_reason"] == "video_frozen" and s["exit_code"] == 3


def test_cli_fly_sim_contract(tmp_path, capsys):
    out = tmp_path / "fly"
    rc = main(["fly", "--sim", "--frames", "synthetic", "--quick", "--seed", "11", "--controller", "cascade",
               "--out", str(out)])
    assert rc == 0
    df = pd.read_parquet(out / "flight.parquet")
    for col in ("t_s", "phase", "true_x_m", "true_y_m", "true_z_m"):
        assert col in df.columns
    assert df["phase"].dtype == object or str(df["phase"].dtype).startswith("string")
    s = json.loads((out / "summary.json").read_text())
    assert isinstance(s["landed"], bool) and s["landed"]
    for key in ("landing_error_m", "duration_s", "phase_times_s"):
        assert key in s
    assert (out / "flight_xyz.png").stat().st_size > 10_000
    err = capsys.readouterr().err
    assert "landed" in err and "landing error" in err


def test_cli_fly_errors(tmp_path, capsys, monkeypatch):
    assert main(["fly", "--out", str(tmp_path)]) == 2
    assert "choose --sim" in capsys.readouterr().err
    assert main(["fly", "--sim"]) == 2
    assert "--out" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["fly", "--sim", "--tello", "--out", str(tmp_path)])
    from mirrorbench.flight import commands

    monkeypatch.setattr(commands, "TELLO_MODULE", "mirrorbench.flight._no_such_sdk_module")
    assert main(["fly", "--tello"]) == 2
    assert "not available in this build" in capsys.readouterr().err
    assert main(["fly", "--sim", "--frames", "synthetic", "--out", str(tmp_path / "x"),
                 "--set", "dynamics.rc_gain_xy_mps=-1"]) == 2
    assert "dynamics.rc_gain_xy_mps" in capsys.readouterr().err
    assert main(["fly", "--sim", "--controller", "nope", "--out", str(tmp_path / "y")]) == 2
    assert "controller.name" in capsys.readouterr().err
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()  # nothing half-written
    assert main(["fly", "replay", str(tmp_path / "missing")]) == 2
    assert "fly --sim" in capsys.readouterr().err


@pytest.mark.render
def test_render_flight_is_deterministic(tmp_path):
    """A short rendered flight (240x180, sensor + H.264 + blur on) twice: the same bytes."""
    sc = load_scene(SCENE)
    P = FlightParams().with_overrides({**QUICK_OVERRIDES, "fidelity.scale": 0.25, "fidelity.blur": True,
                                       "fidelity.control_hz": 5.0,
                                       "strategy.max_flight_s": 5.0})
    from mirrorbench.flight.camera import flight_scene
    from mirrorbench.render.renderer import Renderer

    renderer = Renderer(flight_scene(sc, P.fidelity))  # one Renderer for both flights, as the Monte Carlo does
    for d in ("a", "b"):
        fly_simulation(sc, P, 4, tmp_path / d, plot=False, renderer=renderer)
    renderer.close()
    assert sha(tmp_path / "a" / "flight.parquet") == sha(tmp_path / "b" / "flight.parquet")
    # fly replay re-renders logged frames from the logged capture poses (here tiny, for speed)
    assert main(["fly", "replay", str(tmp_path / "a"), "--every", "4", "--scale", "0.25", "--spp", "2",
                 "--no-progress"]) == 0
    rep = pd.read_parquet(tmp_path / "a" / "replay.parquet")
    flight = pd.read_parquet(tmp_path / "a" / "flight.parquet")
    assert len(rep) == len(flight[flight["frame_index"] >= 0].iloc[::4])
    assert set(rep["views_true"].str.split(",").explode()) <= {"forward", "mirror", ""}
    assert "forward" in set(rep["views_true"])  # the start sees the marker in the forward view
    r = json.loads((tmp_path / "a" / "replay.json").read_text())
    assert set(r["agreement"]) == {"forward", "mirror"}


@pytest.mark.render
def test_acceptance_fly_sim_quick_seed_11(tmp_path):
    """`mirrorbench fly --sim --quick --seed 11 --out DIR`: lands within 15 cm of the marker centre from a
    start with the marker in the forward view, through the blind spot (rendered camera in the loop)."""
    out = tmp_path / "fly"
    assert main(["fly", "--sim", "--quick", "--seed", "11", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    check_landing(out, s)
