"""Calibration math on projected corners (no renderer): IMU stream, stationary intervals,
hand-eye and its refusals, mirror plane. Checked against ground truth and independent maths."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mirrorbench.calib.board import board_pose
from mirrorbench.calib.handeye import (METHODS, DegenerateCalibration, calibrate_handeye, check_motions,
                                       solve_rotation)
from mirrorbench.calib.imu import TelloImuModel, R_to_euler, euler_to_R, simulate_imu
from mirrorbench.calib.mirror_calib import (MirrorPlane, plane_from_point_pairs, refine_plane,
                                            top_view_error_m)
from mirrorbench.calib.sequence import SequenceConfig, generate_sequence, project_board
from mirrorbench.calib.stationary import detect_stationary, pair_images
from mirrorbench.optics.camera import CameraModel
from mirrorbench.optics.mirror import CameraMount, MirrorModel
from mirrorbench.transforms import apply_T, reflection_T, rotation_angle

CAM = CameraModel.tello().scaled(0.25)


def test_euler_matches_scipy_intrinsic_zyx():
    rng = np.random.default_rng(0)
    for _ in range(20):
        r, p, y = rng.uniform(-60, 60, 3)
        R = euler_to_R(r, p, y)
        R_ref = Rotation.from_euler("ZYX", [y, p, r], degrees=True).as_matrix()
        assert np.allclose(R, R_ref, atol=1e-12)
        assert np.allclose(R_to_euler(R), (r, p, y), atol=1e-9)


def test_imu_stream_is_integer_degrees_at_10hz_with_the_configured_drift():
    t = np.arange(0, 120, 0.1)
    df = simulate_imu(t, np.repeat(np.eye(3)[None], len(t), 0), TelloImuModel(noise_deg=0.3,
                      yaw_drift_deg_per_min=3.0), seed=1)
    a = df[["roll_deg", "pitch_deg", "yaw_deg"]].to_numpy()
    assert np.array_equal(a, np.round(a))
    assert np.allclose(np.diff(df["t_s"]), 0.1)
    slope = np.polyfit(t, df["yaw_deg"], 1)[0] * 60
    assert slope == pytest.approx(3.0, abs=0.1)
    assert abs(np.polyfit(t, df["roll_deg"], 1)[0] * 60) < 0.1


def test_stationary_intervals_match_the_true_holds():
    seq = generate_sequence(SequenceConfig(imu=TelloImuModel(noise_deg=0.3)), seed=3)
    ivs = detect_stationary(seq.imu)
    assert len(ivs) == len(seq.holds)
    for iv, h in zip(ivs, seq.holds):
        # inside the true hold (no motion sample taken as stationary, tolerance one sample)
        assert iv.t_start_s >= h["t_start_s"] - 0.1 and iv.t_stop_s <= h["t_stop_s"] + 0.1
        assert iv.t_stop_s - iv.t_start_s >= 1.0
    pairs = pair_images(ivs, [h["t_image_s"] for h in seq.holds])
    assert pairs == list(range(len(seq.holds)))


def _handeye_inputs(seq, px_noise=0.1, rng_seed=0):
    ivs = detect_stationary(seq.imu)
    pairs = pair_images(ivs, [h["t_image_s"] for h in seq.holds])
    rng = np.random.default_rng(rng_seed)
    T_cb = []
    for k in pairs:
        uv = project_board(seq, CAM, k) + rng.normal(0, px_noise, (seq.config.board.cols * seq.config.board.rows, 2))
        T_cb.append(board_pose(uv, seq.config.board, CAM)[0])
    return [iv.R_nav_body for iv in ivs], T_cb, [0.5 * (iv.t_start_s + iv.t_stop_s) for iv in ivs]


def test_all_methods_exact_on_noise_free_data():
    seq = generate_sequence(SequenceConfig(imu=TelloImuModel(quantum_deg=0, noise_deg=0, yaw_drift_deg_per_min=0)))
    R_nb = [np.diag([1.0, -1.0, -1.0]) @ h["T_world_body"][:3, :3] for h in seq.holds]  # nav = world flipped
    R_cb = [seq.T_cam_board(k)[:3, :3] for k in range(len(seq.holds))]
    X = seq.T_body_cam_true[:3, :3]
    for m in METHODS:
        R = solve_rotation(R_nb, R_cb, m, seq.T_body_cam_nominal[:3, :3])
        assert math.degrees(rotation_angle(R, X)) < 1e-3, m


def test_default_method_recovers_mount_within_1deg_with_paper_motions():
    seq = generate_sequence(SequenceConfig(), seed=5)
    R_nb, T_cb, times = _handeye_inputs(seq)
    res = calibrate_handeye(R_nb, T_cb, seq.T_body_cam_nominal, times_s=times)
    err = math.degrees(rotation_angle(res.T_body_cam[:3, :3], seq.T_body_cam_true[:3, :3]))
    assert err < 1.0
    # better than assuming the nominal mount (0.86 deg off)
    assert err < math.degrees(rotation_angle(seq.T_body_cam_nominal[:3, :3], seq.T_body_cam_true[:3, :3]))
    assert np.allclose(res.T_body_cam[:3, 3], seq.T_body_cam_nominal[:3, 3])  # translation: nominal
    assert res.motions["yaw_drift_deg_per_min"] == pytest.approx(2.0, abs=0.8)
    assert set(res.per_method) == set(METHODS)


def test_single_axis_motion_is_refused():
    seq = generate_sequence(SequenceConfig(order=(1, 2, 1, 3, 1)), seed=0)  # yaw only
    R_nb, T_cb, _ = _handeye_inputs(seq)
    with pytest.raises(DegenerateCalibration, match="one axis"):
        calibrate_handeye(R_nb, T_cb, seq.T_body_cam_nominal)


def test_too_few_intervals_and_no_motion_are_refused():
    seq = generate_sequence(SequenceConfig(), seed=0)
    R_nb, T_cb, _ = _handeye_inputs(seq)
    with pytest.raises(DegenerateCalibration, match="stationary interval"):
        check_motions(R_nb[:2], [T[:3, :3] for T in T_cb[:2]])
    same = [R_nb[0]] * 5
    with pytest.raises(DegenerateCalibration, match="rotate"):
        check_motions(same, [T_cb[0][:3, :3]] * 5)


def test_mispaired_images_are_refused():
    seq = generate_sequence(SequenceConfig(), seed=0)
    R_nb, T_cb, _ = _handeye_inputs(seq)
    shuffled = [T_cb[i] for i in (1, 0, 3, 2, 5, 4, 7, 6, 9, 8)]
    with pytest.raises(DegenerateCalibration):
        calibrate_handeye(R_nb, shuffled, seq.T_body_cam_nominal)


def test_plane_from_point_pairs_recovers_a_reflection():
    n = np.array([0.1, 0.9, -0.4])
    n /= np.linalg.norm(n)
    d = -0.004
    rng = np.random.default_rng(0)
    P = rng.uniform([-0.3, 0.2, 0.3], [0.3, 0.8, 1.0], (30, 3))
    V = apply_T(reflection_T(n, d), P)
    pl = plane_from_point_pairs(P, V)
    assert np.allclose(pl.normal_cam, n, atol=1e-9) and pl.offset_m == pytest.approx(d, abs=1e-12)


def test_refine_plane_recovers_a_perturbed_tilt_from_projected_corners():
    mount = CameraMount()
    g_true = MirrorModel(tilt_deg=31.5).geometry(mount)
    g_nom = MirrorModel(tilt_deg=30.0).geometry(mount)
    rng = np.random.default_rng(2)
    P_views, uv_views = [], []
    for _ in range(4):  # floor points below and ahead of the lens, seen in the mirror
        P = rng.uniform([-0.2, 0.4, 0.2], [0.2, 0.9, 0.5], (28, 3))
        P_views.append(P)
        uv_views.append(CAM.project(apply_T(g_true.reflection_T, P)) + rng.normal(0, 0.1, (28, 2)))
    pl = refine_plane(MirrorPlane(g_nom.normal_cam, g_nom.offset_m), P_views, uv_views, CAM)
    assert pl.tilt_deg(mount.T_body_cam) == pytest.approx(31.5, abs=0.05)
    assert MirrorPlane(g_nom.normal_cam, g_nom.offset_m).tilt_deg(mount.T_body_cam) == pytest.approx(30.0, abs=1e-9)


def test_top_view_error_is_twice_the_tilt_error_times_the_distance():
    # Rotating a mirror by e turns the reflected ray by 2e: a point at distance r from the
    # mirror's hinge line moves by ~2 e r (small angles).
    mount = CameraMount()
    g0 = MirrorModel(tilt_deg=30.0).geometry(mount)
    g1 = MirrorModel(tilt_deg=31.0).geometry(mount)
    hinge = g0.edge_centre_cam
    for r in (0.5, 1.0, 2.0):
        # a point on the reflected chief ray through the mirror centre, r from the mirror
        c = g0.edge_centre_cam + 0.5 * g0.length_m * g0.up_slope_cam
        d = c / np.linalg.norm(c)
        d_ref = d - 2 * (d @ g0.normal_cam) * g0.normal_cam
        P = c + r * d_ref
        e = top_view_error_m(g1.reflection_T, g0.reflection_T, P[None])[0]
        dist = np.linalg.norm(np.cross(P - hinge, g0.lateral_cam))  # distance to the hinge line
        assert e == pytest.approx(2 * math.radians(1.0) * dist, rel=0.03)


def test_experiment_config_is_validated(tmp_path):
    from mirrorbench.calib.report import load_experiment
    from mirrorbench.errors import ConfigError

    exp = load_experiment("experiments/calibration.toml")
    assert exp.mirror.tilt_true_deg == 31.5 and 1 in exp.handeye.repeats
    bad = tmp_path / "bad.toml"
    bad.write_text('[handeye]\norders = "1-2-9"\n')
    with pytest.raises(ConfigError, match="handeye.orders"):
        load_experiment(bad)
    bad.write_text('[mirror]\nscale = 7.0\n')
    with pytest.raises(ConfigError, match="mirror.scale"):
        load_experiment(bad)


def test_calibrated_geometry_carries_the_plane():
    from mirrorbench.calib.mirror_calib import calibrated_geometry

    mount = CameraMount()
    g_true = MirrorModel(tilt_deg=31.5).geometry(mount)
    g_nom = MirrorModel(tilt_deg=30.0).geometry(mount)
    g = calibrated_geometry(g_nom, MirrorPlane(g_true.normal_cam, g_true.offset_m))
    assert np.allclose(g.reflection_T, g_true.reflection_T, atol=1e-12)
    assert abs(g.up_slope_cam @ g.normal_cam) < 1e-12 and abs(g.lateral_cam @ g.normal_cam) < 1e-12
    # the calibrated rectangle is the true one (same edge line and size in this model)
    assert np.allclose(g.corners_cam, g_true.corners_cam, atol=2e-4)


def test_the_committed_study_config_drives_the_hand_eye_runs_with_integer_seeds(monkeypatch):
    """experiments/calibration.toml through handeye_studies, with the renders replaced by the
    exact board poses: TOML lists load as floats, and a float seed or repeat count broke the
    pose sequence (numpy's SeedSequence takes ints only)."""
    from pathlib import Path

    from mirrorbench.calib import report
    from mirrorbench.calib.handeye import DEFAULT_METHOD

    exp = report.load_experiment(Path(__file__).resolve().parents[1] / "experiments" / "calibration.toml")
    seen = []

    class ExactBoard(report._HandEyeBench):
        def __init__(self, st):  # no renderer: the board poses are the sequence's own
            self.st, self.frames, self._cache = st, 0, {}
            self.mount = CameraMount(tilt_down_deg=st.true_pitch_deg, roll_deg=st.true_roll_deg)
            self.renderer = type("NoRenderer", (), {"close": lambda self: None})()

        def board_poses(self, seq, key):
            seen.append(key)
            return [seq.T_cam_board(k) for k in range(len(seq.holds))]

    monkeypatch.setattr(report, "_HandEyeBench", ExactBoard)
    # every sweep of the committed study (noise, drift, orders, repeats) as loaded from the TOML,
    # on its first seed only: the other seeds take the same code path (a third of the CPU)
    st = dataclasses.replace(exp.handeye, seeds=exp.handeye.seeds[:1])
    out = report.handeye_studies(st, log=lambda *a: None)
    assert seen and all(isinstance(k[0], int) and isinstance(k[2], int) for k in seen)
    assert {k[2] for k in seen} == {int(r) for r in exp.handeye.repeats}
    noise = out["noise"]
    assert len(noise) == len(exp.handeye.noise_deg) * len(st.seeds)
    # exact board poses and noise-free IMU: the default method recovers the mount (1 deg IMU rounding)
    exact = noise[(noise.noise_deg == 0.0) & (noise.refused == "")]
    assert len(exact) and (exact[f"err_{DEFAULT_METHOD}_deg"] < 1.0).all()
