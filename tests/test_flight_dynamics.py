"""Tello dynamics and wind against analytic responses (no rendering)."""

import dataclasses
import math

import numpy as np
import pytest

from mirrorbench.flight.dynamics import (ERR_LOW_BATTERY, ERR_OUT_OF_RANGE, TelloDynamics, TelloDynamicsParams,
                                         fit_rc_response, infer_rc_gain_xy, step1_time_s)
from mirrorbench.flight.wind import WindConfig, WindModel, dryden_scales

STILL = TelloDynamicsParams(drift_sigma_mps2=0.0, move_error_frac=0.0, move_error_m=0.0, land_drift_sigma_m=0.0)


def run_until_idle(d: TelloDynamics, t_max=60.0):
    while d.busy and d.t < t_max:
        d.step_to(d.t + 0.01)
    return d.t


def test_rc_step_is_first_order():
    d = TelloDynamics(STILL, p0=(0.0, 0.0, 1.5))
    d.set_rc(0, 50, 0, 0, t_apply=0.0)
    K, tau = STILL.gain_xy_mps * 0.5, STILL.tau_v_s
    for t in (0.1, 0.25, 0.5, 1.0, 2.5):
        d.step_to(t)
        expected = K * (1.0 - math.exp(-t / tau))
        assert d.v[0] == pytest.approx(expected, abs=0.01 * K)
    d.step_to(0.5 + 2.5)
    assert abs(d.v[1]) < 1e-9 and abs(d.v[2]) < 1e-9
    # rc 0 50: 63 % of the final speed at t = tau
    d2 = TelloDynamics(STILL, p0=(0.0, 0.0, 1.5))
    d2.set_rc(0, 50, 0, 0, t_apply=0.0)
    d2.step_to(tau)
    assert d2.v[0] / K == pytest.approx(1 - math.exp(-1), rel=0.02)


def test_right_and_up_channels_signs():
    d = TelloDynamics(STILL, p0=(0.0, 0.0, 1.5))
    d.set_rc(40, 0, 30, 0, t_apply=0.0)  # right and up
    d.step_to(4.0)
    assert d.v[1] == pytest.approx(-0.4 * STILL.gain_xy_mps, rel=0.02)  # right = world -y at yaw 0
    assert d.v[2] == pytest.approx(0.3 * STILL.rc_gain_z_mps, rel=0.02)


def test_acceleration_limit_binds_in_fast_mode():
    P = dataclasses.replace(STILL, speed_mode="fast")
    d = TelloDynamics(P, p0=(0.0, 0.0, 1.5))
    d.set_rc(0, 100, 0, 0, t_apply=0.0)
    d.step_to(0.2)
    # unlimited first-order response would reach 8 (1 - e^-0.4) = 2.6 m/s; with the thrust limited to
    # 8 m/s^2 and the airframe's drag: dv/dt = a_max - v / tau_drag
    td = P.tau_drag_s
    assert d.v[0] == pytest.approx(P.a_max_xy_mps2 * td * (1 - math.exp(-0.2 / td)), rel=0.01)


def test_deadband():
    for rc, moves in ((4, False), (6, True)):
        d = TelloDynamics(STILL, p0=(0.0, 0.0, 1.5))
        d.set_rc(0, rc, 0, 0, t_apply=0.0)
        d.step_to(2.0)
        assert (abs(d.p[0]) > 0.02) == moves


def test_position_hold_rejects_constant_wind():
    class Steady:
        def velocity(self, t, p, v):
            return np.array([0.0, 1.0, 0.0])

    d = TelloDynamics(STILL, p0=(0.0, 0.0, 1.5), wind=Steady())
    peak = 0.0
    while d.t < 5 * STILL.tau_i_s + 10.0:
        d.step_to(d.t + 0.05)
        peak = max(peak, float(np.hypot(d.p[0], d.p[1])))
    assert np.hypot(d.p[0], d.p[1]) < 0.01
    assert 0.05 < peak < 1.0  # the gust pushes it first (reported by the dynamics docs)
    # tilted into the wind (blowing to +y = left): thrust to the right, right side down (roll > 0)
    assert d.roll == pytest.approx(math.atan2(1.0 / STILL.tau_drag_s, 9.80665), abs=math.radians(0.5))


def test_tilt_from_acceleration():
    d = TelloDynamics(STILL, p0=(0.0, 0.0, 1.5))
    d.set_rc(0, 60, 0, 0, t_apply=0.0)
    d.step_to(0.3)
    a = d.a_ctl[0]
    assert d.pitch < 0  # nose down to accelerate forward
    assert d.pitch == pytest.approx(-math.atan2(a, 9.80665), abs=math.radians(1.0))


def test_move_timing_and_range():
    d = TelloDynamics(STILL, p0=(0.0, 0.0, 1.0))
    assert d.command("forward 19") == (ERR_OUT_OF_RANGE, False)
    assert d.command("go 10 -15 20 30") == (ERR_OUT_OF_RANGE, False)
    assert d.command("forward 40") == (None, True)
    t = run_until_idle(d)
    # trapezoid: 0.4 m at 0.5 m/s with 1 m/s^2 takes d/v + v/a = 1.3 s, then the settle
    assert t == pytest.approx(1.3 + STILL.move_settle_s, abs=0.011)
    assert d.p[0] == pytest.approx(0.4, abs=0.005)
    assert d.pop_reply(t + 1.0) == "ok"


def test_land_timing_matches_first_order_descent():
    z0 = 0.7
    d = TelloDynamics(STILL, p0=(0.0, 0.0, z0))
    d.command("land")
    t = run_until_idle(d)
    tau, vl, zl = STILL.tau_v_s, STILL.land_speed_mps, STILL.z_landed_m
    # z(t) = z0 - vl (t - tau (1 - e^{-t/tau})): solve for the touchdown
    from scipy.optimize import brentq

    t_touch = brentq(lambda s: z0 - vl * (s - tau * (1 - math.exp(-s / tau))) - zl, 0.01, 10.0)
    assert t == pytest.approx(t_touch + STILL.motor_stop_s, abs=0.03)
    assert d.mode == "landed" and d.p[2] == pytest.approx(zl)


def test_takeoff_refused_on_low_battery_and_when_flying():
    low = dataclasses.replace(STILL, battery_start_pct=8.0)
    d = TelloDynamics(low, airborne=False)
    assert d.command("takeoff") == (ERR_LOW_BATTERY, False)
    d = TelloDynamics(STILL, airborne=False)
    assert d.command("takeoff") == (None, True)
    run_until_idle(d)
    assert d.p[2] == pytest.approx(STILL.z_landed_m + STILL.takeoff_height_m, abs=0.02)
    assert d.command("takeoff")[0].startswith("error")


def test_auto_land_without_commands_and_battery_drain():
    P = dataclasses.replace(STILL, dt_s=0.02, battery_start_pct=100.0)
    d = TelloDynamics(P, p0=(0.0, 0.0, 1.0))
    d.step_to(P.auto_land_no_cmd_s - 0.1)
    assert d.mode == "flying"
    d.step_to(P.auto_land_no_cmd_s + 0.2)
    assert d.mode == "landing"
    assert any("auto_land" in e for _, e in d.events)
    # 13 min of motor-on time drains 100 %: after 78 s, 10 %
    P2 = dataclasses.replace(P, auto_land_no_cmd_s=600.0, battery_start_pct=100.0)
    d2 = TelloDynamics(P2, p0=(0.0, 0.0, 1.0))
    d2.step_to(78.0)
    assert d2.battery_pct == pytest.approx(90.0, abs=0.01)


def test_emergency_falls_and_crashes():
    d = TelloDynamics(STILL, p0=(0.0, 0.0, 2.0))
    d.command("emergency")
    d.step_to(1.0)
    assert d.mode == "landed" and d.crashed


def test_fit_rc_response_recovers_gain_and_tau():
    P = dataclasses.replace(STILL, rc_gain_xy_mps=0.8, tau_v_s=0.4, rc_link_delay_s=0.0)
    d = TelloDynamics(P, p0=(0.0, 0.0, 1.5))
    times, rcs, vs = [], [], []
    schedule = [(0.0, 20), (2.0, 0), (4.0, 40), (6.0, 0), (8.0, -60), (10.0, 0)]  # zeros: hold, excluded
    for t0, rc in schedule:
        d.set_rc(0, rc, 0, 0, t_apply=t0)
    t = 0.0
    while t < 12.0:
        d.step_to(t)
        times.append(t)
        vs.append(d.v[0])
        rcs.append(d.rc[1])
        t = round(t + 0.1, 10)
    K, tau = fit_rc_response(times, rcs, vs)
    assert K == pytest.approx(0.8, rel=0.05)
    assert tau == pytest.approx(0.4, rel=0.05)


def test_rc_gain_inference_is_monotone_and_in_the_plausible_range():
    assert step1_time_s(0.7, 3.0) > step1_time_s(1.5, 3.0) > step1_time_s(3.0, 3.0)
    k = infer_rc_gain_xy()
    assert 0.4 < k < 3.0


def test_dryden_sigma_and_rolloff():
    from scipy.signal import welch

    m = WindModel(WindConfig(kind="dryden", steady_mps=1.0, w20_mps=3.0), seed=3)
    t, w = m.sample(600.0, height_m=1.5)
    g = w - m.w_steady
    sc = dryden_scales(1.5, 3.0)
    assert np.std(g[:, 2]) == pytest.approx(sc["sigma_w"], rel=0.10)  # L_w/V = 1.5 s: many samples
    assert np.std(g[:, 1]) == pytest.approx(sc["sigma_v"], rel=0.3)  # L_v/V = 11.7 s: ~50 correlation times
    assert np.mean(w[:, 0]) == pytest.approx(0.0, abs=0.3) and np.mean(w[:, 1]) == pytest.approx(1.0, abs=0.4)
    f, P = welch(g[:, 2], fs=1.0 / m.cfg.dt_s, nperseg=4096)
    band = lambda lo, hi: P[(f >= lo) & (f <= hi)].mean()  # noqa: E731
    # Dryden: PSD ~ omega^-2 well above the corner (1 / (2 pi 1.5 s) = 0.1 Hz): an octave is 4x
    assert 3.0 < band(2.0, 3.0) / band(4.0, 6.0) < 5.0


def test_wind_presets_and_determinism():
    a = WindModel(WindConfig(preset="outdoor_light"), seed=1).sample(10.0)[1]
    b = WindModel(WindConfig(preset="outdoor_light"), seed=1).sample(10.0)[1]
    c = WindModel(WindConfig(preset="outdoor_light"), seed=2).sample(10.0)[1]
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert np.all(WindModel(WindConfig(preset="indoor")).sample(1.0)[1] == 0.0)
