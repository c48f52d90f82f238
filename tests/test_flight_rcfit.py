"""`mirrorbench landing fit-dynamics`: the rc response (gain, dead time, time constant) fitted from
logged flights -- an independent first-order-plus-dead-time simulation with noise, the project's
own dynamics, a `fly --sim` log, a log synthesised from the public Tello facts -- and the errors."""

from __future__ import annotations

import dataclasses
import math
import tomllib

import numpy as np
import pandas as pd
import pytest

from mirrorbench.cli import main
from mirrorbench.flight.dynamics import TelloDynamics, TelloDynamicsParams
from mirrorbench.flight.log import FlightLog
from mirrorbench.flight.rcfit import fit_rc_fopdt
from mirrorbench.flight.rclog import sha256_file

#: An identification session as flight-design.md 2.6 plans it: fb steps of +-20/40/60, 3 s each,
#: 3 s of rc 0 between them, twice.
STEPS = [20, 40, 60, -20, -40, -60] * 2
#: The same for a low gain: at 0.75 m/s per 100 rc, rc 20 moves 1.5 quanta of the state's dm/s,
#: which quantisation distorts more than noise does (tau off by up to 16 % over 30 seeds).
STRONG = [40, 60, 80, -40, -60, -80] * 2


def schedule(levels=STEPS, on_s=3.0, off_s=3.0, t0=1.0):
    out, t = [(0.0, 0)], t0
    for lvl in levels:
        out += [(t, lvl), (t + on_s, 0)]
        t += on_s + off_s
    return out, t


def level_at(sched, t):
    r = 0
    for t0, v in sched:
        if t >= t0:
            r = v
    return r


def fopdt_log(K, theta, tau, noise_mps, seed, quantum_mps=0.1, period_s=0.1, jitter_s=0.01, levels=STEPS):
    """An independent FOPDT simulation (exact between events): rc is sent and logged at each tick
    (jittered ~10 Hz, as a logger records what it sends), the logged speed is the response plus
    Gaussian noise, quantised like the SDK state (dm/s)."""
    rng = np.random.default_rng(seed)
    sched, t_end = schedule(levels)
    n = int(t_end / (period_s - jitter_s)) + 10
    ts = np.cumsum(rng.uniform(period_s - jitter_s, period_s + jitter_s, n))
    ts = ts[ts < t_end]
    rc = np.array([level_at(sched, t) for t in ts])
    apply_t = ts + theta
    v, tc, uc, k = 0.0, 0.0, 0.0, 0
    out = np.empty(len(ts))
    for i, t in enumerate(ts):
        while k < len(ts) and apply_t[k] <= t:
            v = K * uc + (v - K * uc) * math.exp(-(apply_t[k] - tc) / tau)
            tc, uc, k = apply_t[k], rc[k] / 100.0, k + 1
        v = K * uc + (v - K * uc) * math.exp(-(t - tc) / tau)
        tc = t
        out[i] = v
    meas = out + rng.normal(0.0, noise_mps, len(ts))
    if quantum_mps:
        meas = np.round(meas / quantum_mps) * quantum_mps
    return ts, rc, meas


def read_fit(path) -> dict:
    with open(path, "rb") as fh:
        return tomllib.load(fh)


# --------------------------------------------------------------------------- the fit itself
def test_fopdt_fit_is_exact_on_a_noise_free_log():
    ts, rc, v = fopdt_log(1.35, 0.4, 0.5, 0.0, seed=1, quantum_mps=0)
    f = fit_rc_fopdt(ts, rc, ts, v)
    assert f.gain_mps == pytest.approx(1.35, rel=1e-3)
    assert f.dead_time_s == pytest.approx(0.4, rel=1e-3)
    assert f.tau_s == pytest.approx(0.5, rel=1e-3)
    assert f.n_segments == len(STEPS) and f.rmse_mps < 1e-3


@pytest.mark.parametrize("K,theta,tau,levels", [(1.35, 0.4, 0.5, STEPS), (0.75, 0.25, 0.35, STRONG),
                                                (2.0, 0.6, 0.8, STEPS)])
@pytest.mark.parametrize("seed", [3, 4])
def test_cli_recovers_gain_dead_time_and_tau_within_10pct_from_a_noisy_log(tmp_path, capsys, K, theta, tau, levels,
                                                                            seed):
    """The contract: a noisy simulated log (0.03 m/s noise, dm/s quantisation, 10 Hz with jitter)
    through `landing fit-dynamics LOG --format tello-csv --out FILE` gives all three within 10 %
    (over seeds 0-29 of these sessions the largest error is 9.4 %, the standard deviation 4 %)."""
    ts, rc, v = fopdt_log(K, theta, tau, 0.03, seed, levels=levels)
    log = tmp_path / "steps.csv"
    pd.DataFrame({"time_s": ts, "rc_fb": rc, "rc_lr": 0, "vgx": np.round(v * 10).astype(int), "vgy": 0,
                  "yaw": 0}).to_csv(log, index=False)
    out = tmp_path / "fit.toml"
    assert main(["landing", "fit-dynamics", str(log), "--format", "tello-csv", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "lr: not fitted" in err  # rc_lr is 0 throughout: nothing to fit, said so
    doc = read_fit(out)
    fb = doc["fit"]["fb"]
    assert fb["rc_gain_mps"] == pytest.approx(K, rel=0.10)
    assert fb["dead_time_s"] == pytest.approx(theta, rel=0.10)
    assert fb["tau_s"] == pytest.approx(tau, rel=0.10)
    src = doc["source"]
    assert src["log"] == str(log) and src["log_sha256"] == sha256_file(log) and src["format"] == "tello-csv"
    assert src["n_samples"] == fb["n_samples"] > 0.4 * len(ts)
    assert 0 < src["fit_rmse_mps"] < 0.06 and fb["r2"] > 0.95
    assert "lr" in src["skipped"] and "lr" not in doc["fit"]
    assert doc["dynamics"] == {"rc_gain_xy_mps": pytest.approx(fb["rc_gain_mps"], abs=1e-4),
                               "tau_v_s": pytest.approx(fb["tau_s"], abs=1e-4),
                               "rc_link_delay_s": pytest.approx(fb["dead_time_s"], abs=1e-4)}
    # the [dynamics] table is a valid TelloDynamicsParams override
    from mirrorbench.config.schema import build

    build(TelloDynamicsParams, doc["dynamics"], str(out))


def test_public_tello_log_facts_sanity(tmp_path):
    """Public Tello logs (tello-vision-telemetry-lab `data/*fwd.txt`, DESIGN.md): rc 40 forward gives
    0.52-0.56 m/s after about 0.4 s of dead time, with a time constant near 0.5 s. A log synthesised
    from those facts in that project's own columns (timestamp in ms, their `Uz` the forward rc, `vx`
    dm/s), read through --column, fits back to the same facts."""
    rng = np.random.default_rng(7)
    ts, rc, v = fopdt_log(0.54 / 0.40, 0.4, 0.5, 0.03, seed=7, levels=[40] * 6)
    rows = pd.DataFrame({"timestamp": np.round(4722 + 1000 * ts).astype(int), "trackMode": 6,
                         "Uyaw": 0, "Uz": rc, "Ux": 0, "Uy": 0, "pitch": rng.integers(-4, 1, len(ts)),
                         "vx": np.round(10 * v).astype(int), "vy": 0, "vz": 0, "tof": 140})
    log = tmp_path / "tv_telemetry_fwd.txt"
    rows.to_csv(log, index=False)
    out = tmp_path / "fit.toml"
    assert main(["landing", "fit-dynamics", str(log), "--column", "time_ms=timestamp", "--column", "rc_fb=Uz",
                 "--column", "vgx=vx", "--out", str(out)]) == 0
    fb = read_fit(out)["fit"]["fb"]
    assert 0.52 <= fb["rc_gain_mps"] * 0.40 <= 0.56  # rc 40 -> 0.52-0.56 m/s
    assert fb["dead_time_s"] == pytest.approx(0.4, rel=0.10)
    assert fb["tau_s"] == pytest.approx(0.5, rel=0.10)
    assert fb["rc_range"] == [40, 40]


# --------------------------------------------------------------------------- the project's dynamics
#: rc steps of the project-dynamics session: 12 forward ones (the channel the landing flies most),
#: 4 lateral and 4 vertical ones (each 3 s, then 3 s of rc 0).
DYN_LEVELS = ([(0, r, 0) for r in (20, 40, 60, -20, -40, -60) * 2] + [(r, 0, 0) for r in (40, -40, 70, -70)]
              + [(0, 0, r) for r in (60, -60, 90, -90)])


def _dynamics_flight_log(P: TelloDynamicsParams, seed: int = 0, noise_mps: float = 0.03,
                         levels=DYN_LEVELS) -> pd.DataFrame:
    """The project's Tello dynamics flown with rc steps on every channel at 15 Hz ticks, logged as
    the landing strategy logs a flight (FlightLog columns): the 10 Hz state sampled from the
    dynamics with ``noise_mps`` of velocity noise (the simulator's state has none; a real VPS
    has some) and quantised to dm/s (vgx/vgy/vgz, nav frame: y right, z down; received
    reply_latency_s after sampling), the true velocity and mode at each tick."""
    d = TelloDynamics(P, p0=(0.0, 0.0, 1.5), seed=seed)
    rng = np.random.default_rng(seed)
    sched = [(0.0, (0, 0, 0))]
    for i, lvl in enumerate(levels):
        sched += [(1.0 + 6.0 * i, lvl), (4.0 + 6.0 * i, (0, 0, 0))]
    t_end = 1.0 + 6.0 * len(levels)
    log = FlightLog()
    tick, state_period = 1.0 / 15.0, 0.1
    t, t_state, state = 0.0, 0.0, None
    while t < t_end:
        while t_state <= t + 1e-12:
            d.step_to(t_state)
            vx, vy, vz = d.v + rng.normal(0.0, noise_mps, 3)
            state = (t_state + P.reply_latency_s, round(10 * vx), round(-10 * vy), round(-10 * vz))
            t_state = round(t_state + state_period, 10)
        d.step_to(t)
        rc = level_at(sched, t)
        d.set_rc(rc[0], rc[1], rc[2], 0)
        age = max(0.0, t - state[0])
        log.add({"t_sim_s": t, "phase": "approach_top", "rc_lr": rc[0], "rc_fb": rc[1], "rc_ud": rc[2],
                 "rc_yaw": 0, "state_vgx": state[1], "state_vgy": state[2], "state_vgz": state[3],
                 "state_yaw_deg": 0, "state_age_s": age, "true_vx_mps": d.v[0], "true_vy_mps": d.v[1],
                 "true_vz_mps": d.v[2], "true_yaw_deg": math.degrees(d.yaw), "true_mode": d.mode})
        t = round(t + tick, 10)
    return log.frame(None)


def test_fit_recovers_the_projects_own_dynamics_from_a_flight_log(tmp_path):
    """The simulator's dynamics with a non-default gain, time constant and rc delay (the defaults
    are not changed here), logged as flight.parquet: the noisy state's velocity gives the forward
    gain, tau and the dead time the ground station sees (rc delay + state latency) within 10 %;
    the true velocity gives all three within 5 % on every channel, and the vertical gain ratio."""
    P = dataclasses.replace(TelloDynamicsParams(), rc_gain_xy_mps=1.1, tau_v_s=0.4, rc_link_delay_s=0.3)
    df = _dynamics_flight_log(P)
    path = tmp_path / "flight.parquet"
    df.to_parquet(path, index=False)
    out = tmp_path / "state.toml"
    assert main(["landing", "fit-dynamics", str(path), "--out", str(out)]) == 0
    fit = read_fit(out)["fit"]
    fb = fit["fb"]  # 12 steps (over seeds 0-11 the largest error is 7.4 %)
    assert fb["rc_gain_mps"] == pytest.approx(1.1, rel=0.10)
    assert fb["tau_s"] == pytest.approx(0.4, rel=0.10)
    assert fb["dead_time_s"] == pytest.approx(0.3 + P.reply_latency_s, rel=0.10)
    for ch, K in (("lr", 1.1), ("ud", 0.55)):  # 4 steps each: the gain is still well determined
        assert fit[ch]["rc_gain_mps"] == pytest.approx(K, rel=0.10), ch
    out = tmp_path / "true.toml"
    assert main(["landing", "fit-dynamics", str(path), "--velocity", "true", "--out", str(out)]) == 0
    doc = read_fit(out)
    for ch, K in (("fb", 1.1), ("lr", 1.1), ("ud", 0.55)):
        f = doc["fit"][ch]
        assert f["rc_gain_mps"] == pytest.approx(K, rel=0.03), ch
        assert f["tau_s"] == pytest.approx(0.4, rel=0.05), ch
        assert f["dead_time_s"] == pytest.approx(0.3, rel=0.05), ch
    assert doc["source"]["velocity"] == "true"
    assert doc["dynamics"]["rc_gain_z_ratio"] == pytest.approx(0.5, rel=0.05)


def test_fit_of_a_fly_sim_log(tmp_path):
    """A `fly --sim` flight (synthetic frames, seconds): the landing's own rc, logged by the
    strategy, identifies the forward response; the blocking SDK primitives and the ground are
    left out (phases, true_mode). The sim applies rc processing_s + rc_link_delay_s after the tick."""
    from mirrorbench.flight.camera import CameraLoopConfig

    flight = tmp_path / "f"
    assert main(["fly", "--sim", "--frames", "synthetic", "--quick", "--seed", "11", "--controller", "cascade",
                 "--out", str(flight), "--no-progress", "--set", "dynamics.rc_link_delay_s=0.3"]) == 0
    out = tmp_path / "fit.toml"
    assert main(["landing", "fit-dynamics", str(flight / "flight.parquet"), "--velocity", "true",
                 "--channel", "fb", "--out", str(out)]) == 0
    fb = read_fit(out)["fit"]["fb"]
    P = TelloDynamicsParams()
    assert fb["rc_gain_mps"] == pytest.approx(P.rc_gain_xy_mps, rel=0.05)
    assert fb["tau_s"] == pytest.approx(P.tau_v_s, rel=0.10)
    assert fb["dead_time_s"] == pytest.approx(0.3 + CameraLoopConfig().processing_s, rel=0.10)


# --------------------------------------------------------------------------- errors
def test_errors_name_the_file_and_the_missing_column(tmp_path, capsys):
    log = tmp_path / "log.csv"
    pd.DataFrame({"time_s": [0.0, 0.1], "rc_fb": [0, 40]}).to_csv(log, index=False)
    assert main(["landing", "fit-dynamics", str(log)]) == 2
    err = capsys.readouterr().err
    assert str(log) in err and "no column 'vgx'" in err
    pd.DataFrame({"t": [0.0, 0.1], "rc_fb": [0, 40], "vgx": [0, 1]}).to_csv(log, index=False)
    assert main(["landing", "fit-dynamics", str(log)]) == 2
    err = capsys.readouterr().err
    assert str(log) in err and "no time column" in err and "time_s" in err
    pd.DataFrame({"time_s": [0.0, 0.1], "vgx": [0, 1]}).to_csv(log, index=False)
    assert main(["landing", "fit-dynamics", str(log)]) == 2
    assert "no column 'rc_fb'" in capsys.readouterr().err
    assert main(["landing", "fit-dynamics", str(log), "--column", "rc_fb=Ux"]) == 2
    assert "no column 'Ux' to read rc_fb from" in capsys.readouterr().err
    assert main(["landing", "fit-dynamics", str(log), "--column", "speed=vgx"]) == 2
    assert "'speed' is not a tello-csv column" in capsys.readouterr().err
    # rc never non-zero for long enough
    pd.DataFrame({"time_s": np.arange(20) * 0.1, "rc_fb": [0] * 10 + [40] * 2 + [0] * 8,
                  "vgx": 0}).to_csv(log, index=False)
    assert main(["landing", "fit-dynamics", str(log)]) == 2
    assert "nothing to fit" in capsys.readouterr().err
    # a flight log without the state columns; --velocity true on a real-format log
    pq = tmp_path / "flight.parquet"
    pd.DataFrame({"t_sim_s": [0.0], "phase": ["acquire"], "rc_lr": [0], "rc_fb": [0], "rc_ud": [0]}).to_parquet(pq)
    assert main(["landing", "fit-dynamics", str(pq)]) == 2
    err = capsys.readouterr().err
    assert str(pq) in err and "no column 'state_vgx'" in err
    assert main(["landing", "fit-dynamics", str(pq), "--velocity", "true"]) == 2
    assert "--velocity true needs" in capsys.readouterr().err
    assert main(["landing", "fit-dynamics", str(log), "--format", "mirrorbench"]) == 2
    assert "cannot read it as mirrorbench" in capsys.readouterr().err
    assert main(["landing", "fit-dynamics", str(tmp_path / "missing.csv")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["landing", "fit-dynamics"]) == 2
    assert "needs LOG" in capsys.readouterr().err
    # the Monte Carlo's own arguments stay as they were
    assert main(["landing", "experiments/landing.toml", str(log)]) == 2
    assert "only `landing fit-dynamics LOG` takes a log" in capsys.readouterr().err
    assert main(["landing", "experiments/landing.toml", "--format", "tello-csv"]) == 2
    assert "--format is for `landing fit-dynamics LOG`" in capsys.readouterr().err


@pytest.mark.realtime
def test_fit_of_an_emulator_log(tmp_path):
    """`tello-sim --log`'s emulator.parquet (a bare SDK peer sends rc steps in wall-clock time over
    loopback): the rc events and the 10 Hz state strings give the emulator's dynamics back (its
    defaults: 0.75 m/s at rc 100, tau 0.5 s; the dead time is the rc link delay plus the
    emulator's physics and state periods, a few tens of ms)."""
    import time

    from tello_helpers import FAST, RawSdk, emulator

    with emulator(tmp_path, dynamics=FAST) as emu:
        peer = RawSdk(emu)
        try:
            assert peer.ask("command") == "ok"
            assert peer.ask("takeoff", timeout=10.0) == "ok"
            for lvl in (80, 0, -80, 0, 60, 0):
                t_end = time.monotonic() + (2.5 if lvl else 2.0)
                while time.monotonic() < t_end:
                    peer.send(f"rc 0 {lvl} 0 0")
                    time.sleep(0.05)
            assert peer.ask("land", timeout=10.0) == "ok"
        finally:
            peer.close()
    path = tmp_path / "emu" / "emulator.parquet"
    out = tmp_path / "fit.toml"
    assert main(["landing", "fit-dynamics", str(path), "--out", str(out)]) == 0
    doc = read_fit(out)
    assert set(doc["fit"]) == {"fb"} and doc["source"]["format"] == "mirrorbench"
    fb = doc["fit"]["fb"]
    P = TelloDynamicsParams()
    assert fb["rc_gain_mps"] == pytest.approx(P.rc_gain_xy_mps, rel=0.10)
    assert fb["tau_s"] == pytest.approx(P.tau_v_s, rel=0.15)
    assert 0.0 <= fb["dead_time_s"] < 0.25 and fb["n_segments"] == 3
