"""View coverage vs independent ray tracing (OpenCV undistortion + the law of reflection)."""

import math

import cv2
import numpy as np
import pytest

from mirrorbench.optics import CameraModel, CameraMount, MirrorModel
from mirrorbench.optics.coverage import (T_world_cam_hover, ground_coverage_map, marker_fully_seen,
                                         plot_coverage, view_coverage)
from mirrorbench.transforms import inv_T, make_T


@pytest.fixture(scope="module")
def rig():
    return CameraModel.tello(), CameraMount(), MirrorModel()


def traced_ground_hits(cam, mount, mirror, h, pitch=0.0):
    """Trace the chief rays of the central image column (pixel rays from cv2.undistortPoints),
    reflect those that hit the mirror rectangle (law of reflection, world frame), and return the
    ground distance hit by each row, per view."""
    T_wc = T_world_cam_hover(mount, h, pitch)
    u = cam.cx
    vs = np.linspace(-0.5, cam.height - 0.5, 4001)
    pts = np.stack([np.full_like(vs, u), vs], 1).reshape(-1, 1, 2)
    xy = cv2.undistortPoints(pts, cam.K, cam.dist_array, R=np.eye(3), P=np.eye(3),
                             criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)).reshape(-1, 2)
    g = mirror.geometry(mount)
    R, o = T_wc[:3, :3], T_wc[:3, 3]
    n_w = R @ g.normal_cam
    corners_w = g.corners_cam @ R.T + o
    e_w = corners_w[0] + 0.5 * (corners_w[1] - corners_w[0])
    up_w = R @ g.up_slope_cam
    lat_w = R @ g.lateral_cam
    out = {"forward": [], "mirror": []}
    for x, y in xy:
        d = R @ np.array([x, y, 1.0])
        d /= np.linalg.norm(d)
        t = ((e_w - o) @ n_w) / (d @ n_w) if abs(d @ n_w) > 1e-12 else -1
        q = o + t * d
        a, b = (q - e_w) @ up_w, (q - e_w) @ lat_w
        if t > 0 and 0 <= a <= g.length_m and abs(b) <= g.width_m / 2 and d @ n_w < 0:
            r = d - 2 * (d @ n_w) * n_w  # law of reflection
            if r[2] < 0:
                s = -q[2] / r[2]
                out["mirror"].append((q + s * r)[0])
        elif d[2] < 0:
            s = -o[2] / d[2]
            out["forward"].append((o + s * d)[0])
    return {k: np.array(v) for k, v in out.items()}


@pytest.mark.parametrize("h,pitch", [(1.5, 0.0), (0.8, 5.0), (2.5, -5.0)])
def test_intervals_match_traced_rays(rig, h, pitch):
    cam, mount, mirror = rig
    cov = view_coverage(cam, mount, mirror, h, pitch)
    hits = traced_ground_hits(cam, mount, mirror, h, pitch)
    for view in ("forward", "mirror"):
        (a, b), = getattr(cov, view)
        lo, hi = hits[view].min(), hits[view].max()
        # ray sampling: 0.18 px per row step -> a few mm on the ground at these ranges
        assert a == pytest.approx(lo, rel=2e-3, abs=0.01 * h), view
        assert b == pytest.approx(hi, rel=2e-3, abs=0.01 * h), view
    (ba, bb), = cov.blind
    assert ba == pytest.approx(cov.mirror[0][1]) and bb == pytest.approx(cov.forward[0][0])


def test_forward_far_end_is_the_optical_axis(rig):
    """The mirror's front edge sits on the optical axis, so the forward view ends where the axis
    (pitched down 10 deg minus the body pitch) meets the floor: h / tan(10 deg - pitch)."""
    cam, mount, mirror = rig
    for h, pitch in ((1.5, 0.0), (2.0, -3.0), (1.0, 4.0)):
        cov = view_coverage(cam, mount, mirror, h, pitch)
        assert cov.forward[0][1] == pytest.approx(h / math.tan(math.radians(10.0 - pitch)), rel=2e-4)


def test_nominal_blind_spot_is_physics(rig):
    cam, mount, mirror = rig
    cov = view_coverage(cam, mount, mirror, 1.5)
    a, b = cov.blind_spot_m
    assert 1.2 < a < 1.4 and 2.3 < b < 2.5
    assert cov.view_at(1.0) == "mirror" and cov.view_at(2.0) == "none" and cov.view_at(3.0) == "forward"
    # the forward view's rays start at the lens: its start scales exactly with height; the top
    # view's start at the virtual lens (1 cm away): nearly so
    cov3 = view_coverage(cam, mount, mirror, 3.0)
    assert cov3.blind_spot_m[1] == pytest.approx(2 * b, rel=1e-4)
    assert cov3.blind_spot_m[0] == pytest.approx(2 * a, rel=1e-2)


def test_disabled_mirror_has_no_top_view(rig):
    cam, mount, _ = rig
    cov = view_coverage(cam, mount, MirrorModel(enabled=False), 1.5)
    assert cov.mirror == () and cov.blind == ()
    # without the mirror the whole image looks forward: it sees up to the horizon (pitch 10 deg
    # down, half FOV ~21 deg up) -> far end is infinite
    assert cov.forward[0][1] == math.inf


def test_ground_map_agrees_with_intervals(rig):
    cam, mount, mirror = rig
    cov = view_coverage(cam, mount, mirror, 1.5)
    m = ground_coverage_map(cam, mount, mirror, 1.5, x_m=(0, 6), y_m=(-4, 4), step_m=0.05)
    row = m["forward"][np.argmin(abs(m["y"]))]
    xs = m["x"][row]
    assert xs.min() == pytest.approx(cov.forward[0][0], abs=0.05)
    assert not (m["forward"] & m["mirror"]).any()
    # lateral extent of the forward view widens with distance
    width = lambda x: m["forward"][:, np.argmin(abs(m["x"] - x))].sum()
    assert width(5.0) > width(3.0) > 0


def _flat_marker_cam(mount, h, distance, lateral=0.0):
    """T_cam_marker for a marker flat on the floor `distance` ahead of the lens (printed top away)."""
    T_wc = T_world_cam_hover(mount, h)
    R_flat = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    return inv_T(T_wc) @ make_T(R_flat, [distance, lateral, 0.0])


def test_marker_fully_seen(rig):
    cam, mount, mirror = rig
    g = mirror.geometry(mount)
    cov = view_coverage(cam, mount, mirror, 1.5)
    s = 0.25
    mid = lambda iv: 0.5 * (iv[0] + iv[1])
    assert marker_fully_seen(cam, g, _flat_marker_cam(mount, 1.5, mid(cov.mirror[0])), s) == \
        {"forward": False, "mirror": True}
    assert marker_fully_seen(cam, g, _flat_marker_cam(mount, 1.5, mid(cov.blind[0])), s) == \
        {"forward": False, "mirror": False}
    assert marker_fully_seen(cam, g, _flat_marker_cam(mount, 1.5, 3.5), s) == {"forward": True, "mirror": False}
    # straddling the start of the forward view: only part of it is seen -> not fully seen
    assert not marker_fully_seen(cam, g, _flat_marker_cam(mount, 1.5, cov.forward[0][0]), s)["forward"]


def test_plot_has_labelled_axes(rig, tmp_path):
    cam, mount, mirror = rig
    fig = plot_coverage(cam, mount, mirror, heights_m=[0.5, 1.5, 3.0], path=tmp_path / "cov.png")
    ax = fig.axes[0]
    assert "(m)" in ax.get_xlabel() and "(m)" in ax.get_ylabel()
    assert (tmp_path / "cov.png").stat().st_size > 1000
    labels = {t.get_text() for t in ax.get_legend().get_texts()}
    assert {"top view (mirror)", "forward view", "blind spot"} <= labels
    assert "top view (mirror), defocused edge" in labels


def test_defocused_edge_extends_the_top_view(rig):
    """Past its chief-ray end the top view still reaches the ground through the lower part of
    the aperture, up to the image row half an edge blur below the split (v = cy + blur / 2 at
    the centre column): trace that row's ray off the mirror plane independently."""
    cam, mount, mirror = rig
    h = 1.5
    cov = view_coverage(cam, mount, mirror, h)
    g = mirror.geometry(mount)
    blur = cam.fx * 2 * cam.aperture_radius_m * abs(1 / 0.010 - 1 / cam.focus_distance_m)
    assert cov.edge_blur_px == pytest.approx(blur, rel=1e-3)
    xy = cv2.undistortPoints(np.array([[[cam.cx, cam.cy + blur / 2]]]), cam.K, cam.dist_array,
                             R=np.eye(3), P=np.eye(3)).reshape(2)
    T_wc = T_world_cam_hover(mount, h)
    R, o = T_wc[:3, :3], T_wc[:3, 3]
    d = R @ np.array([xy[0], xy[1], 1.0])
    n_w, p_w = R @ g.normal_cam, R @ g.edge_centre_cam + o
    q = o + ((p_w - o) @ n_w) / (d @ n_w) * d  # on the (extended) mirror plane
    r = d - 2 * (d @ n_w) * n_w
    far = (q + (-q[2] / r[2]) * r)[0]
    (a, b), = cov.mirror_partial
    assert a == pytest.approx(cov.mirror[0][1], abs=1e-3)
    assert b == pytest.approx(far, abs=5e-3)
    (sa, sb), = cov.blind_strict
    assert sa == pytest.approx(b) and sb == pytest.approx(cov.forward[0][0])
    # the forward view's defocused band looks farther out, not into the blind spot
    assert cov.forward_partial[0][0] == pytest.approx(cov.forward[0][1], abs=1e-3)
    # a pinhole has no band
    pin = view_coverage(cam.__class__.tello(aperture_radius_m=0.0), mount, mirror, h)
    assert pin.mirror_partial == () and pin.blind_strict == pin.blind


@pytest.fixture(scope="module")
def coverage_renderer():
    from mirrorbench.config.scene import load_scene
    from mirrorbench.render.renderer import Renderer

    # The open-floor Table 1 scene: its brighter lighting is what the 0.1 change threshold below
    # was chosen for (this is a test of the views' geometry, not of the lighting).
    s = load_scene("scenes/table1_open.toml", ["camera.scale=0.25", "render.max_depth=3"])
    r = Renderer(s)
    yield s, r
    r.close()


def marker_pixels(s, r, distance, spp=8):
    """(changed (H, W) bool, scene at that distance): render with and without the marker (moved
    under the floor) with the same seed; pixels the marker changes by more than 0.1 (a marker in
    view changes its pixels by up to ~1; its light bounced onto the floor changes a few pixels by
    < 0.1 at these spp)."""
    sd = s.with_overrides({"rig.distance_m": distance})
    T_wb, T_wm = sd.T_world_body(), sd.T_world_marker()
    a = r.render(T_wb, T_wm, spp=spp, seed=3)
    b = r.render(T_wb, make_T(np.eye(3), [0.0, 0.0, -5.0]), spp=spp, seed=3)
    return np.abs(a - b).max(axis=-1) > 0.1, sd


@pytest.mark.render
def test_rendered_frames_confirm_the_blind_spot(coverage_renderer):
    """A 25 cm marker placed by the coverage intervals: in the top view it changes pixels only
    above the split, in the forward view only below, in the strict blind spot nowhere; near the
    blind spot's start it shows only in the defocused band below the split, as predicted."""
    from mirrorbench.dataset.groundtruth import frame_ground_truth
    from mirrorbench.optics.coverage import scene_coverage

    s, r = coverage_renderer
    cov = scene_coverage(s)
    cam = r.camera
    split = r.mirror_geometry.split_rows(cam)
    above = np.arange(cam.height)[:, None] < split[None, :]
    half = 0.125
    mid = lambda iv: 0.5 * (iv[0] + iv[1])
    # top view
    ch, sd = marker_pixels(s, r, mid(cov.mirror[0]))
    assert ch[above].sum() > 200 and ch[~above].sum() == 0
    gt = [g for g in frame_ground_truth(sd, sd.T_world_body(), sd.T_world_marker(), cam)
          if g["marker"] == "outer" and g["view"] == "mirror"][0]
    ys, xs = np.nonzero(ch)
    lo, hi = gt["corners_px"].min(0), gt["corners_px"].max(0)
    assert lo[0] - 3 <= xs.min() and xs.max() <= hi[0] + 3 and lo[1] - 3 <= ys.min() and ys.max() <= hi[1] + 3
    # forward view
    ch, _ = marker_pixels(s, r, cov.forward[0][0] + 1.0)
    assert ch[~above].sum() > 50 and ch[above].sum() == 0
    # strict blind spot, across its width (the marker's near and far edges inside it)
    a, b = cov.blind_strict[0]
    assert b - a > 2 * half + 0.2
    for d in (a + half + 0.02, mid((a, b)), b - half - 0.02):
        ch, _ = marker_pixels(s, r, d)
        assert ch.sum() <= 3, d  # isolated indirect-light samples at most, no marker image
    # chief-ray blind but inside the top view's defocused band: seen only within blur/2 below
    ch, _ = marker_pixels(s, r, cov.mirror[0][1] + half + 0.02, spp=16)
    ys, _ = np.nonzero(ch)
    assert len(ys) > 20 and ch[above].sum() == 0
    assert ys.max() <= np.nanmax(split) + cov.edge_blur_px / 2 + 1  # blur is at render resolution


def test_coverage_experiment_frames_sample_the_marker_placement():
    """reports/coverage/ (issue 21): at the forward check points the marker is foreshortened to
    cells 2-4 px tall, and on a clean render whether OpenCV decodes it turns on its sub-pixel
    placement (``test_forward_decoding_turns_on_subpixel_placement``). With no pose jitter every
    frame of a point was the same pose, so a point's frames all failed together (0 of 2 at all
    three forward points). The frames must be distinct poses -- Table 1's tripod jitter -- at
    Table 1's samples per pixel."""
    from pathlib import Path

    from mirrorbench.bench.experiment import load_experiment, point_scene
    from mirrorbench.dataset.groundtruth import frame_ground_truth
    from mirrorbench.dataset.writer import default_frame_poses

    root = Path(__file__).resolve().parents[1] / "experiments"
    exp, t1 = load_experiment(root / "coverage.toml"), load_experiment(root / "table1.toml")
    base, t1_scene = exp.base_scene(), t1.base_scene()
    assert exp.n_spp() >= t1.n_spp()
    assert exp.n_frames() >= 4
    assert base.motion.jitter_angle_deg == t1_scene.motion.jitter_angle_deg > 0
    assert base.motion.jitter_position_m == t1_scene.motion.jitter_position_m > 0
    n_forward = 0
    for p in exp.points():
        sc = point_scene(base, p, exp.source, exp.variants)
        poses = default_frame_poses(sc, exp.n_frames(), exp.seed)
        views = {g["view"] for g in frame_ground_truth(sc, *poses[0])
                 if g["marker"] == "outer" and g["in_view"]}
        n_forward += views == {"forward"}
        # the marker's image moves by a fraction of a pixel or more from frame to frame
        px = [next(g["corners_px"] for g in frame_ground_truth(sc, *T) if g["marker"] == "outer"
                   and g["view"] == "forward") for T in poses]
        shifts = [np.abs(a - px[0]).max() for a in px[1:]]
        assert min(shifts) > 0.05, (p, shifts)
    assert n_forward == 3


@pytest.mark.render
def test_forward_decoding_turns_on_subpixel_placement():
    """Why the coverage frames need pose jitter (issue 21): 0.75 m up, 2.5 m ahead, the marker in
    the forward view is 93 x 26 px (cells 3.7 px tall), black 52 / white 212 / floor 82 in 8-bit
    sRGB -- legible -- yet OpenCV's candidate quad there puts a corner 4 px off and the code does
    not decode, at any render noise (two seeds, as at 1024 spp), while 2 cm nearer or farther it
    decodes. A characterization of OpenCV on this render (if it changes, so do the numbers in
    experiments/coverage.toml's comment)."""
    import cv2

    from mirrorbench.bench.runner import make_detector
    from mirrorbench.config.scene import load_scene
    from mirrorbench.dataset.groundtruth import frame_ground_truth
    from mirrorbench.dataset.writer import linear_to_srgb8
    from mirrorbench.markers import marker_model
    from mirrorbench.optics import camera_model, camera_mount, mirror_model
    from mirrorbench.render.renderer import Renderer

    s = load_scene("scenes/table1_open.toml", ["rig.height_m=0.75", "rig.distance_m=2.5"])
    cam = camera_model(s)
    det = make_detector("opencv", cam, mirror_model(s).geometry(camera_mount(s)), marker_model(s))
    T_body_cam = camera_mount(s).T_body_cam
    w, h = 160, 80
    r = Renderer(s)
    try:
        def decoded(distance, seed):
            sd = s.with_overrides({"rig.distance_m": distance})
            T_wb, T_wm = sd.T_world_body(T_body_cam), sd.T_world_marker()
            g = next(g for g in frame_ground_truth(sd, T_wb, T_wm, cam) if g["marker"] == "outer"
                     and g["view"] == "forward")
            assert g["in_view"]
            extent = np.ptp(g["corners_px"], axis=0)
            assert extent[0] > 88 and extent[1] / 7 > 3.3  # 89-97 x 24-28 px: not a small marker
            cx, cy = np.rint(g["corners_px"].mean(axis=0)).astype(int)
            x0, y0 = cx - w // 2, cy - h // 2
            rgb = r.render(T_wb, T_wm, spp=64, seed=seed, crop=(x0, y0, w, h))
            patch = cv2.cvtColor(linear_to_srgb8(rgb), cv2.COLOR_RGB2GRAY)
            frame = np.full((cam.height, cam.width), int(np.median(patch[:4])), np.uint8)
            frame[y0:y0 + h, x0:x0 + w] = patch
            return any(d.view == "forward" and d.id == s.marker.outer_id for d in det.detect(frame))

        assert not decoded(2.50, 1) and not decoded(2.50, 2)
        assert decoded(2.48, 1) and decoded(2.52, 1)
    finally:
        r.close()


def test_coverage_report_gives_the_marker_image_size_and_the_frames_poses():
    """The cross-check says how big the marker is where a view has it and how many frames decoded
    it, and whether those frames were distinct poses."""
    import pandas as pd

    from mirrorbench.bench.reports.coverage import _detection_lines, marker_image_size
    from mirrorbench.config.scene import load_scene

    s = load_scene("scenes/table1_open.toml")
    w, h = marker_image_size(s, 0.75, 2.5, "forward")
    assert w == pytest.approx(93, abs=1) and h == pytest.approx(26, abs=1)
    assert marker_image_size(s, 0.75, 0.9, "blind") is None
    assert marker_image_size(s, 0.75, 2.5, "mirror") is None  # not in that view
    chk = pd.DataFrame([{"height_m": 0.75, "distance_m": 2.5, "gt_views_whole_marker": "forward",
                         "marker_px": "93 x 26", "cell_px": 26 / 7, "frames_opencv": "3/4"},
                        {"height_m": 1.5, "distance_m": 1.8, "gt_views_whole_marker": "blind",
                         "marker_px": "–", "cell_px": math.nan, "frames_opencv": "–"}])
    still = _detection_lines(chk, {"scene": {"motion": {"jitter_position_m": 0.0, "jitter_angle_deg": 0.0}}})
    assert "opencv 3 of 4 frames" in still[0] and "93 x 26 px at 0.75 m / 2.5 m" in still[0]
    assert "cells 3.7-3.7 px" in still[0] and "ONE pose" in still[1]
    jit = _detection_lines(chk, {"scene": {"motion": {"jitter_position_m": 0.001, "jitter_angle_deg": 0.05}}})
    assert "its own pose (hover jitter 1 mm / 0.05 deg" in jit[1]
