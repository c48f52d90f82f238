"""Paired reference frames: the marker windows, the composite, and a paired spp-convergence run end to
end with a stand-in renderer (no Mitsuba: it draws the marker by homography and adds noise that
falls as 1/sqrt(spp)), through the runner, the sensor pipeline, the detectors and the report."""

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mirrorbench.bench.reference import ReferenceCropRenderer, marker_windows
from mirrorbench.config.scene import load_scene
from mirrorbench.errors import InputError
from mirrorbench.transforms import apply_T, inv_T
from mirrorbench.markers import marker_model
from mirrorbench.optics import camera_model, camera_mount, mirror_model

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes" / "table1_indoor.toml"


def _T_cam_marker(scene):
    mount = camera_mount(scene)
    return inv_T(scene.T_world_body(mount.T_body_cam) @ mount.T_body_cam) @ scene.T_world_marker()


def _sheet_corners(scene):
    s = marker_model(scene).sheet_side_m / 2
    return np.array([[-s, s, 0], [s, s, 0], [s, -s, 0], [-s, -s, 0]], float)


@pytest.mark.parametrize("distance, view", [(3.4, "forward"), (4.2, "forward"), (1.0, "mirror")])
def test_marker_windows_hold_the_projected_sheet_with_the_margin(distance, view):
    sc = load_scene(SCENE, [f"rig.distance_m={distance}"])
    cam, geom = camera_model(sc), mirror_model(sc).geometry(camera_mount(sc))
    win = marker_windows(cam, geom, _T_cam_marker(sc), marker_model(sc).sheet_side_m, margin_px=16)
    assert set(win) == {view}
    x0, y0, w, h = win[view]
    # independent projection of the four sheet corners (forward: direct; mirror: the virtual point D p)
    P = apply_T(_T_cam_marker(sc), _sheet_corners(sc))
    uv = cam.project(P if view == "forward" else apply_T(geom.reflection_T, P))
    assert (uv[:, 0] >= x0 + 15).all() and (uv[:, 0] <= x0 + w - 16).all()
    assert (uv[:, 1] >= y0 + 15).all() and (uv[:, 1] <= y0 + h - 16).all()
    # and not much more than the sheet's bounding box plus the margin
    assert w <= np.ptp(uv[:, 0]) + 2 * 16 + 4 and h <= np.ptp(uv[:, 1]) + 2 * 16 + 4
    assert marker_windows(cam, geom, _T_cam_marker(sc), 0.25, margin_px=0)[view][2] < w


class _ConstRenderer:
    """Returns spp everywhere (a full frame or the crop)."""

    def __init__(self, scene):
        self.camera = camera_model(scene)
        self.calls = []

    def render(self, T_world_body, T_world_marker=None, spp=None, seed=0, crop=None):
        self.calls.append((spp, seed, crop))
        h, w = (self.camera.height, self.camera.width) if crop is None else (crop[3], crop[2])
        return np.full((h, w, 3), float(spp), np.float32)


def test_composite_replaces_exactly_the_windows_with_the_reference_render():
    sc = load_scene(SCENE, ["rig.distance_m=3.4"])
    r = ReferenceCropRenderer(_ConstRenderer(sc), sc, reference_spp=1024, margin_px=8)
    img = r.render(sc.T_world_body(), spp=16, seed=7)
    (x0, y0, w, h), = r.windows[-1].values()
    assert (img[y0:y0 + h, x0:x0 + w] == 1024).all()
    mask = np.ones(img.shape[:2], bool)
    mask[y0:y0 + h, x0:x0 + w] = False
    assert (img[mask] == 16).all()
    (s0, seed0, c0), (s1, seed1, c1) = r._r.calls
    assert (s0, c0, s1, c1) == (16, None, 1024, (x0, y0, w, h)) and seed1 != seed0
    with pytest.raises(InputError, match="blur"):
        ReferenceCropRenderer(_ConstRenderer(sc), sc.with_overrides({"sensor.blur.enabled": True}), 1024)


class _MarkerRenderer:
    """Stand-in for ``Renderer``: the printed sheet warped into the forward view on a grey floor
    (linear values), plus Gaussian noise of relative size 2 / sqrt(spp) seeded by ``seed``."""

    variant_info = {"variant": "stand-in"}

    def __init__(self, scene):
        self.scene = scene
        self.camera = camera_model(scene)
        self.T_body_cam = camera_mount(scene).T_body_cam
        self.calls = []

    def render(self, T_world_body, T_world_marker=None, spp=None, seed=0, crop=None):
        import cv2

        self.calls.append((spp, crop))
        cam = self.camera
        T_wm = self.scene.T_world_marker() if T_world_marker is None else T_world_marker
        T_cm = inv_T(np.asarray(T_world_body) @ self.T_body_cam) @ T_wm
        tex = marker_model(self.scene).texture(8).astype(np.float32) / 255.0
        n = tex.shape[0]
        uv = cam.project(apply_T(T_cm, _sheet_corners(self.scene))).astype(np.float32)
        H = cv2.getPerspectiveTransform(np.float32([[0, 0], [n, 0], [n, n], [0, n]]), uv)
        img = np.full((cam.height, cam.width), 0.25, np.float32)
        warped = cv2.warpPerspective(tex, H, (cam.width, cam.height), flags=cv2.INTER_AREA, borderValue=-1)
        img = np.where(warped >= 0, warped * 0.8 + 0.02, img)
        rng = np.random.default_rng(int(seed) % 2**32)
        img = img * (1 + 2.0 / math.sqrt(spp) * rng.standard_normal(img.shape))
        img = np.clip(np.repeat(img[..., None], 3, axis=2), 0, None).astype(np.float32)
        if crop is not None:
            x0, y0, w, h = crop
            return img[y0:y0 + h, x0:x0 + w]
        return img

    def close(self):
        pass


EXP = f"""
name = "paired"
scene = "{SCENE}"
report = "spp_convergence"
frames = 6
spp = 0                 # the scene's render.spp
detectors = ["opencv"]
solvers = ["ippe_square"]
[scene_overrides]
render.spp = 16          # what spp = 0 must pick up
camera.scale = 0.5
camera.aperture_radius_m = 0.0
motion.jitter_position_m = 0.001
[sweep]
"rig.distance_m" = [2.6, 2.8]
[reference]
spp = 1024
margin_px = 8
"""


@pytest.fixture(scope="module")
def paired_run(tmp_path_factory):
    from mirrorbench.bench import runner
    from mirrorbench.cli import main

    d = tmp_path_factory.mktemp("paired")
    (d / "paired.toml").write_text(EXP)
    made = []

    def get(self, scene):
        if self.renderer is None:
            self.renderer = _MarkerRenderer(scene)
            made.append(self.renderer)
        return self.renderer

    budget_calls = []

    def noise_budget(scene, spp, seeds=(1, 2), reference_spp=None):
        """Stand-in for mirrorbench.sensor.noise_budget.noise_budget (one row per region)."""
        budget_calls.append((scene.rig.distance_m, spp, seeds, reference_spp))
        return pd.DataFrame({"region": ["lit_floor", "marker_white"], "render_noise_rel": [0.02, 0.01],
                             "sensor_shot_noise_rel": [0.013, 0.006], "mean_diff_rel": [0.001, -0.004],
                             "mean_diff_sigma": [0.5, -1.5]})

    import sys
    import types

    mp = pytest.MonkeyPatch()
    mp.setattr(runner.RendererPool, "get", get)
    mp.setitem(sys.modules, "mirrorbench.sensor.noise_budget", types.SimpleNamespace(noise_budget=noise_budget))
    try:
        rc = main(["run", str(d / "paired.toml"), "--out", str(d / "out"), "--cache", str(d / "cache"),
                   "--no-progress"])
    finally:
        mp.undo()
    assert rc == 0
    assert budget_calls == [(2.6, 16, (1, 2), 1024), (2.8, 16, (1, 2), 1024)]   # once per point, default spp
    return d / "out", made


def test_paired_run_renders_each_point_twice_with_the_reference_windows(paired_run):
    out, made = paired_run
    info = json.loads((out / "run.json").read_text())
    assert [(p["rig.distance_m"], p["reference"]) for p in info["points"]] == [
        (2.6, False), (2.6, True), (2.8, False), (2.8, True)]
    assert info["spp"] == 16          # spp = 0: the scene's render.spp
    dirs = [d["dataset"] for d in info["datasets"]]
    assert len(set(dirs)) == 4        # the reference has its own cache key
    calls = made[0].calls
    assert {s for s, c in calls if c is None} == {16} and {s for s, c in calls if c is not None} == {1024}
    assert sum(c is not None for _, c in calls) == 2 * 6   # one forward window per reference frame
    frames = pd.read_parquet(out / "frames.parquet")
    assert "reference" in frames.columns


def test_paired_report_counts_match_a_recount_of_the_frames(paired_run):
    out, _ = paired_run
    frames = pd.read_parquet(out / "frames.parquet")
    succ = frames.groupby(["rig.distance_m", "reference", "frame"])["detected"].any()
    tab = pd.read_csv(out / "spp_convergence.csv")
    per = tab[~tab["pooled"]].set_index("rig.distance_m")
    for d in (2.6, 2.8):
        a, b = succ.loc[(d, False)], succ.loc[(d, True)]
        assert per.loc[d, "n10"] == int((a & ~b).sum()) and per.loc[d, "n01"] == int((~a & b).sum())
        assert per.loc[d, "n"] == 6
    # the stand-in's noise at 16 spp (50 %) hides the marker that the 1024-spp windows show
    pooled = tab[tab["pooled"]].iloc[0]
    assert pooled["rate_b"] > pooled["rate_a"]
    text = (out / "README.md").read_text()
    assert "rendered at 1024 spp" in text and f"over {int(pooled['n'])} pairs" in text
    # the detection verdict: "equivalent" only where the TOST shows it, "different" only where McNemar does
    verdict = ("equivalent within 0.05" if pooled["tost_equivalent"] else
               "different" if pooled["p_mcnemar"] < 0.05 else "not shown equivalent within 0.05 (nor different)")
    assert f"the detection rates are **{verdict}" in text
    assert ("**equivalent within 0.05" in text) == bool(pooled["tost_equivalent"])
    assert ("**a significant difference at the 0.05 level**" in text) == bool(pooled["err_p_wilcoxon"] < 0.05)
    # the noise budget measured by `run` (stand-in) is shown per point and region
    nb = pd.read_csv(out / "noise_budget.csv")
    assert list(nb["rig.distance_m"]) == [2.6, 2.6, 2.8, 2.8] and "| 2.6000 | lit_floor | 0.0200 | 0.0130 |" in text
    assert ("At rig.distance_m = 2.6: on the lit floor the render noise is 2.00 % per pixel vs the sensor's shot "
            "noise 1.30 % (**above it**); the largest mean difference from the reference is -0.40 % (marker white, "
            "-1.5 standard errors).") in text


def test_reference_points_reuse_their_default_points_full_frames(paired_run):
    """Each default frame renders once: the reference point's full frames (same pose, seed, spp)
    come from the memo, only its windows are rendered."""
    _, made = paired_run
    calls = made[0].calls
    assert sum(c is None for _, c in calls) == 2 * 6      # 2 points x 6 frames, not twice that


def test_frame_memo_returns_what_the_renderer_would():
    from mirrorbench.bench.reference import FrameMemo

    class Counting:
        def __init__(self):
            self.n = 0

        def render(self, T_world_body, T_world_marker=None, spp=None, seed=0, crop=None):
            self.n += 1
            rng = np.random.default_rng([int(seed), int(spp or 0), int(T_world_body[0, 3] * 1000)])
            img = rng.random((4, 6, 3)).astype(np.float32)
            return img if crop is None else img[crop[1]:crop[1] + crop[3], crop[0]:crop[0] + crop[2]]

    r = Counting()
    m = FrameMemo(r, capacity=2)
    T = np.eye(4)
    a = m.render(T, spp=4, seed=1)
    a[...] = -1                                            # a caller's edit must not reach the memo
    b = m.render(T, spp=4, seed=1)
    assert r.n == 1 and m.hits == 1 and np.array_equal(b, Counting().render(T, spp=4, seed=1))
    m.render(T, spp=4, seed=2)                             # another seed: a render
    m.render(T, spp=8, seed=1)                             # another spp: a render, evicts seed 1 / spp 4
    assert r.n == 3
    m.render(T, spp=4, seed=1)
    assert r.n == 4
    m.render(T, spp=4, seed=2, crop=(0, 0, 2, 2))          # windows always render
    assert r.n == 5


SWEEP_EXP = f"""
name = "sweep"
scene = "{SCENE}"
report = "spp_convergence"
frames = 6
detectors = ["opencv"]
solvers = ["ippe_square"]
[scene_overrides]
camera.scale = 0.5
camera.aperture_radius_m = 0.0
motion.jitter_position_m = 0.001
[sweep]
"render.spp" = [16, 1024]
"rig.distance_m" = [2.6]
[analysis]
reference_spp = 1024
"""


def test_spp_sweep_report_calls_equivalence_only_where_the_tost_shows_it(tmp_path):
    """The render.spp sweep design: each spp against the reference spp, with the TOST columns and
    a headline that names an spp only when every comparison from it on is shown equivalent."""
    from mirrorbench.bench import runner
    from mirrorbench.cli import main

    (tmp_path / "sweep.toml").write_text(SWEEP_EXP)
    mp = pytest.MonkeyPatch()
    made = {}

    def get(self, scene):
        if self.renderer is None:
            self.renderer = made.setdefault("r", _MarkerRenderer(scene))
        return self.renderer

    import sys
    import types

    mp.setattr(runner.RendererPool, "get", get)
    mp.setitem(sys.modules, "mirrorbench.sensor.noise_budget", types.SimpleNamespace(  # no Mitsuba noise budget
        noise_budget=lambda *a, **k: pd.DataFrame({"region": ["lit_floor"], "render_noise_rel": [0.02],
                                                   "sensor_shot_noise_rel": [0.013]})))
    try:
        rc = main(["run", str(tmp_path / "sweep.toml"), "--out", str(tmp_path / "out"), "--cache",
                   str(tmp_path / "cache"), "--no-progress"])
    finally:
        mp.undo()
    assert rc == 0
    out = tmp_path / "out"
    tab = pd.read_csv(out / "spp_convergence.csv")
    assert list(tab["spp"]) == [16] and {"tost_p", "tost_equivalent", "tost_power", "tost_n_for_power"} <= set(tab)
    text = (out / "README.md").read_text()
    if tab["tost_equivalent"].all():
        assert "**The lowest spp from which every detection comparison is equivalent" in text
    else:
        assert "**No spp below 1024 is shown equivalent to it within 0.05 in every detection comparison**" in text
    assert f"{int(tab['tost_equivalent'].sum())} shown equivalent" in text
