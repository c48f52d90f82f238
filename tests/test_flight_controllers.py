"""The paper's PID against hand-computed steps, its output rules, and our cascade's laws."""

import math

import numpy as np
import pytest

from mirrorbench.flight.controllers import (CascadeController, CascadeParams, ControlContext, PaperController,
                                            PaperParams, ViewFootprints, _alignment_signs, final_height_m,
                                            make_controller)
from mirrorbench.flight.perception import MarkerEstimate
from mirrorbench.optics import camera_model, camera_mount, mirror_model


def est(x, y=0.0, z=1.5, view="forward", t=0.0, centre=(240.0, 90.0)):
    p = np.array([x, y, z], float)
    return MarkerEstimate(frame_index=0, t_received_s=t, t_capture_s=None, view=view, part="outer", method="opencv",
                          p_body_m=p, p_level_m=p, reproj_error_px=0.1, ambiguous=False,
                          centre_px=np.array(centre, float), corners_px=np.zeros((4, 2)))


def ctx(e, t=0.0, phase="approach_forward", tip=0.0):
    return ControlContext(t_s=t, dt_s=0.1, phase=phase, time_in_phase_s=tip, est=e, last_est=e)


def test_paper_pid_x_hand_steps():
    c = PaperController()
    rcs = [c.approach(ctx(est(x_mm / 1000.0))) for x_mm in (3000, 2990, 2980)]
    # u1 = 0.1*3000 + 0.001*3000 + 0.1*(3000 - 0) = 603        -> 30 (u >= 350)
    # u2 = 0.1*2990 + 0.001*5990 + 0.1*(2990 - 3000) = 303.99  -> int(0.07 * 303.99) = 21
    # u3 = 0.1*2980 + 0.001*8970 + 0.1*(-10) = 305.97          -> int(21.42) = 21
    assert [r[1] for r in rcs] == [30, 21, 21]
    assert c.pid_x.sum == pytest.approx(8970.0)


def test_paper_pid_derivative_skip_variant():
    c = PaperController(PaperParams(derivative_first_step="skip"))
    # no kick: u1 = 300 + 3 = 303 -> int(21.21) = 21
    assert c.approach(ctx(est(3.0)))[1] == 21


def _feed(c, errors_mm):
    us = []
    for e in errors_mm:
        us.append(c.pid_x.update(e))
    return us


def test_integral_reset_authors_rule():
    c = PaperController()
    e = [3000 - 20 * k for k in range(17)]  # ticks 1..17
    us = _feed(c, e)
    # delta = e on ticks 1..9 (i == 1 or i // 10 == 0), frozen at e_9 = 2840; reset once e < 2740
    assert c.pid_x.delta == 2840
    s14 = sum(e[:14])  # 40180
    assert us[13] == pytest.approx(0.1 * 2740 + 0.001 * s14 + 0.1 * (-20))  # 312.18, before any reset
    assert us[14] == pytest.approx(0.1 * 2720 + 0.001 * (s14 + 2720) - 2)  # tick 15: sum used, then reset
    assert us[15] == pytest.approx(0.1 * 2700 + 0.001 * 2700 - 2)  # tick 16: sum restarted at e_16 = 270.7
    assert us[16] == pytest.approx(0.1 * 2680 + 0.001 * 2680 - 2)  # reset again every tick
    assert c.pid_x.resets == 3


def test_integral_reset_paper_rule():
    c = PaperController(PaperParams(reset_rule="paper"))
    e = [3000 - 20 * k for k in range(21)]
    _feed(c, e)
    # delta = 3000 on tick 1, 2800 on tick 11, 2600 on tick 21; reset when e < delta - 100:
    # ticks 7-10 (e 2880..2820), ticks 17-20 (e 2680..2620); tick 21: e 2600 vs delta 2600: no
    assert c.pid_x.resets == 8
    assert c.pid_x.delta == 2600
    assert c.pid_x.sum == pytest.approx(2600.0)  # the sum restarted after tick 20's reset


def test_paper_outputs_y_deadband_offset_cap_and_priority():
    c = PaperController()
    # e_y = 50 mm: first tick has the derivative kick (u = 5 + 5 = 10 -> 5 -> +5 = 10)
    assert c.approach(ctx(est(3.0, 0.05)))[0] == 10
    # second tick, same error: u = 5 -> int(2.5) = 2 -> |2| < 4 -> 0
    assert c.approach(ctx(est(3.0, 0.05)))[0] == 0
    c = PaperController()
    c.approach(ctx(est(3.0, 0.10)))
    rc = c.approach(ctx(est(3.0, 0.10)))  # u = 10 -> 5 -> 5 + 5 = 10, and the forward rc is zeroed
    assert rc[0] == 10 and rc[1] == 0
    c = PaperController()
    c.approach(ctx(est(3.0, -0.40)))
    assert c.approach(ctx(est(3.0, -0.40)))[0] == -20  # int(0.5 * -40) = -20 -> cap -15 -> -15 - 5
    c = PaperController(PaperParams(lateral_priority=False))
    c.approach(ctx(est(3.0, 0.10)))
    assert c.approach(ctx(est(3.0, 0.10)))[1] > 0


def test_paper_x_stop_and_text_output_map():
    c = PaperController()
    assert c.map_x(1000.0, 1099.0) == 0 and c.map_x(200.0, 2000.0) == 14
    t = make_controller("paper_text")
    assert t.P.output_map == "paper" and t.P.ki_y == 0.001 and t.P.reset_rule == "paper"
    assert t.map_x(400.0, 3000.0) == 35 and t.map_x(200.0, 2000.0) == 20  # Eq. 17: 0.1 u


def test_paper_z_law_and_blind_keeps_last_rc():
    c = PaperController()
    c.approach(ctx(est(2.0, 0.0)))
    last = c.approach(ctx(est(2.0, 0.0)))
    assert c.approach(ctx(None)) == last  # blind spot: same command (Section 4.2)
    d = PaperController()
    d.descend(ctx(est(0.9, 0.0, 1.5, view="mirror"), phase="descend"))
    rc = d.descend(ctx(est(0.9, 0.0, 1.5, view="mirror"), phase="descend"))
    assert rc[2] == -int(0.35 * 150.0)  # u = 0.1 * 1500 (no change) -> -52


def test_pixel_alignment_signs_and_hysteresis():
    from mirrorbench.config.scene import load_scene
    from pathlib import Path

    sc = load_scene(Path(__file__).resolve().parents[1] / "scenes" / "table1_indoor.toml")
    cam, mount = camera_model(sc), camera_mount(sc)
    geom = mirror_model(sc).geometry(mount)
    # farther floor points appear lower in the mirror view (larger v); a point to the left has smaller u
    assert _alignment_signs(cam, geom, mount.T_body_cam) == (1, 1)
    c = PaperController(camera=cam, mirror_geometry=geom, T_body_cam=mount.T_body_cam)
    tx, ty = c.P.align_target_px
    mirror = lambda du, dv: ctx(est(0.9, 0, 1.2, "mirror", centre=(tx + du, ty + dv)), phase="descend")  # noqa: E731
    assert c.descend(mirror(120, 0))[0] == 13  # marker right of the target: fly right
    assert c.descend(mirror(90, 0))[0] == 13  # between 80 and 110 px: unchanged
    assert c.descend(mirror(70, 0))[0] == 0  # inside 80 px: stop
    rc = c.descend(mirror(0, 80))
    assert rc[1] == 10 and rc[2] == 0  # marker farther than the target: forward, no descent meanwhile
    assert c.descend(mirror(0, 60))[1] == 10 and c.descend(mirror(0, 40))[1] == 0


def test_paper_final_move_minimum_and_text_variant():
    c = PaperController()
    c.settle(ctx(est(0.12, 0.05, 0.65, "mirror")))
    assert c.final_displacement(ctx(None)).commands == ("forward 20",)  # SDK minimum
    c = PaperController(PaperParams(exact_final=True))
    c.settle(ctx(est(0.12, 0.05, 0.65, "mirror")))
    assert c.final_displacement(ctx(None)).commands == ("forward 12",)
    t = make_controller("paper_text")
    t.settle(ctx(est(0.45, -0.25, 0.65, "mirror")))
    d = t.final_displacement(ctx(None))
    assert d.commands == ("forward 45", "left 25") and d.dy_m == pytest.approx(0.25)


def test_cascade_horizontal_law_is_continuous_and_limited():
    c = CascadeController()
    P = c.P
    prev = 0.0
    for n in np.linspace(0.0, 3.0, 301):
        v = float(np.linalg.norm(c._horizontal(np.array([n, 0.0]))))
        assert v <= P.v_max_mps + 1e-12
        assert abs(v - prev) < 0.08  # no jumps (0.01 m steps)
        prev = v
    assert np.linalg.norm(c._horizontal(np.array([2.0, 0.0]))) == pytest.approx(P.v_max_mps)
    n = 0.2  # between the proportional and the square-root branch
    want = min(P.v_max_mps, P.k_p_per_s * n, math.sqrt(2 * P.a_dec_mps2 * (n - P.e_db_m)))
    assert np.linalg.norm(c._horizontal(np.array([0.0, n]))) == pytest.approx(want)


def test_cascade_rc_quantisation_and_deadband_compensation():
    c = CascadeController(gain_xy_mps=0.75, gain_z_mps=0.375)
    assert c._rc(np.array([0.3, -0.015, 0.1])) == (-5, 40, -27, 0)  # -0.015 m/s -> -2 -> deadband -5
    assert c._rc(np.array([5.0, 0.0, 0.0]))[1] == c.P.rc_max
    assert c._rc(np.zeros(3)) == (0, 0, 0, 0)


def test_cascade_final_height_and_go_component():
    from mirrorbench.config.scene import load_scene
    from pathlib import Path

    sc = load_scene(Path(__file__).resolve().parents[1] / "scenes" / "table1_indoor.toml")
    fp = ViewFootprints(sc)
    from mirrorbench.optics.coverage import scene_coverage

    cov = scene_coverage(sc, height_m=1.5)  # the affine footprint equals a direct computation
    assert fp.mirror(1.5)[0] == pytest.approx(cov.mirror[0][0] + 0.04, abs=1e-3)
    assert fp.mirror(1.5)[1] == pytest.approx(cov.mirror[0][1] + 0.04, abs=1e-3)
    h = final_height_m(sc, 0.06, footprints=fp)
    near, far = fp.mirror(h)
    assert far - near >= sc.marker.side_m + 2 * 0.06 - 0.01  # the marker plus margins fits
    assert 0.5 < h < 1.0
    c = CascadeController(scene=sc)
    for hf in (0.25, 0.4, 0.75, 1.2):
        c.h = hf
        c.filter.m = np.array([0.4, 0.02])
        d = c.final_displacement(ctx(None))
        x, y, z, s = (int(v) for v in d.commands[0].split()[1:])
        assert abs(z) > 20 and x == 40 and y == -2 and s == c.P.go_speed_cms


def test_cascade_filter_crosses_a_blind_spot():
    """Approach at 0.5 m/s: forward-view estimates, 2.5 s without any, then the prediction must be
    within 5 cm of the truth (odometry from the rc, corrected by the state's dm/s)."""
    from mirrorbench.flight.drone import TelloState

    P = CascadeParams(latency_est_s=0.0)
    c = CascadeController(P, gain_xy_mps=0.75)
    f = c.filter
    x_true, v = 3.0, 0.0
    rc = (0, 53, 0, 0)  # 0.4 m/s at 0.75 m/s per 100
    for k in range(60):
        t = 0.1 * k
        if k > 0:  # the interval (t - 0.1, t] flown with rc
            v += (0.75 * 53 / 100.0 - v) * (1 - math.exp(-0.1 / 0.5))
            x_true -= v * 0.1
        st = TelloState(vgx=int(round(10 * v)), received_at_s=t)
        f.predict(t, st, rc)
        if k < 20:  # seen for 2 s, then blind
            f.update(est(x_true + np.random.default_rng(k).normal(0, 0.03), 0.0, 1.5, t=t))
    rel = f.relative(TelloState())
    assert rel[0] == pytest.approx(x_true, abs=0.05)


def test_text_variant_survives_the_full_parameter_table():
    """simflight / tello_fly pass the whole built [controller.paper] table (defaults included): the
    variant must not be overwritten by the defaults, and a value someone changed must win."""
    import dataclasses

    from mirrorbench.flight.params import FlightParams

    full = dataclasses.asdict(FlightParams().controller.paper)
    t = make_controller("paper_text", full)
    assert (t.P.output_map, t.P.reset_rule, t.P.ki_y, t.P.ki_z, t.P.final_move) == ("paper", "paper", 0.001, 0.001, "xy")
    assert make_controller("paper", full).P == PaperParams()
    t = make_controller("paper_text", {**full, "ki_y": 0.002})
    assert t.P.ki_y == 0.002 and t.P.output_map == "paper"
