"""`mirrorbench design`: the design file's validation, the optics level against independent
computations and committed reports, the search's determinism, the outputs' interface."""

from __future__ import annotations

import csv
import math
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from mirrorbench.cli import main

ROOT = Path(__file__).resolve().parents[1]
DESIGN = ROOT / "experiments" / "design.toml"
INTERFACE_COLUMNS = ("mirror_tilt_deg", "camera_pitch_deg", "height_m", "outer_marker_m", "inner_marker_m",
                     "blind_spot_m", "range_50_m", "range_90_m", "pose_error_cm", "level", "is_paper_rig")


def design_dict() -> dict:
    d = tomllib.loads(DESIGN.read_text())
    d["scene"] = str(ROOT / "scenes" / "table1_open.toml")
    d["fast"]["limits_csv"] = str(ROOT / "reports" / "realism_limits" / "limits.csv")
    d["fast"]["pose_detections"] = str(ROOT / "reports" / "pose_accuracy" / "detections.parquet")
    d["search"].update(trials=6, population=4)
    d["fast"]["distance_step_m"] = 0.05
    d["rendered"]["top"] = 0
    return d


def write_design(tmp_path, d, name="design.toml") -> Path:
    p = tmp_path / name
    p.write_bytes(tomli_w.dumps(d).encode())
    return p


def read_rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def fast_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("design")
    p = write_design(tmp, design_dict())
    out = tmp / "out"
    assert main(["design", str(p), "--trials", "6", "--render-top", "0", "--out", str(out), "--no-frames",
                 "--no-progress"]) == 0
    return p, out


# ----------------------------------------------------------------------------- interface
def test_outputs_have_the_interface_columns_and_the_paper_rig(fast_run):
    _p, out = fast_run
    for name in ("trials.csv", "pareto.csv", "README.md", "pareto.png", "sheet_paper_rig.png"):
        assert (out / name).is_file(), name
    for name in ("trials.csv", "pareto.csv"):
        rows = read_rows(out / name)
        assert set(INTERFACE_COLUMNS) <= set(rows[0])
        assert {r["level"] for r in rows} <= {"optics", "rendered"}
        paper = [r for r in rows if r["is_paper_rig"] == "True"]
        assert len(paper) == 1
        assert float(paper[0]["mirror_tilt_deg"]) == 30.0 and float(paper[0]["height_m"]) == 1.5
        # the nested marker's inner marker fills the outer's centre cell: 25 cm / 7
        assert math.isclose(float(paper[0]["inner_marker_m"]), 0.25 / 7, rel_tol=1e-5)
    assert len(read_rows(out / "trials.csv")) == 7   # 6 searched + the paper's rig
    assert not list(out.parent.glob(".out.tmp-*"))  # the staging folder is gone


def test_paper_rig_blind_spot_is_what_reports_coverage_reports(fast_run):
    _p, out = fast_run
    paper = next(r for r in read_rows(out / "trials.csv") if r["is_paper_rig"] == "True")
    text = (ROOT / "reports" / "coverage" / "README.md").read_text()
    m = re.search(r"^\| 1\.5 \| \[[^]]+\] \| \[[^]]+\] \| (\d+\.\d+)-(\d+\.\d+) \|$", text, re.M)
    assert m, "the 1.5 m row of reports/coverage/README.md"
    near, far = float(m.group(1)), float(m.group(2))
    assert f"{float(paper['blind_near_m']):.2f}" == f"{near:.2f}"
    assert f"{float(paper['blind_far_m']):.2f}" == f"{far:.2f}"
    assert abs(float(paper["blind_spot_m"]) - (far - near)) < 0.011


@pytest.mark.slow
def test_same_trials_and_seed_give_the_same_trials_csv(fast_run, tmp_path):
    p, out = fast_run
    again, other, par = tmp_path / "again", tmp_path / "other", tmp_path / "par"
    assert main(["design", str(p), "--trials", "6", "--render-top", "0", "--out", str(again), "--no-frames",
                 "--no-progress"]) == 0
    assert (again / "trials.csv").read_bytes() == (out / "trials.csv").read_bytes()
    assert main(["design", str(p), "--trials", "6", "--render-top", "0", "--out", str(par), "--no-frames",
                 "--no-progress", "--workers", "2"]) == 0
    assert (par / "trials.csv").read_bytes() == (out / "trials.csv").read_bytes()
    assert main(["design", str(p), "--trials", "6", "--render-top", "0", "--out", str(other), "--no-frames",
                 "--no-progress", "--seed", "1"]) == 0
    assert (other / "trials.csv").read_bytes() != (out / "trials.csv").read_bytes()


# ----------------------------------------------------------------------------- bad design files
def _bad(d):
    d["variables"]["mirror_tilt_deg"] = {"lo": 20.0, "hi": 95.0}
    return d


def _paper_mirror_in_a_small_share(d):
    for k in ("mirror_tilt_deg", "camera_pitch_deg", "mirror_length_m", "mirror_width_m", "mirror_edge_distance_m",
              "mirror_edge_height_m"):
        d["variables"][k] = d["paper_rig"][k]     # the paper's mirror: half the frame
    d["constraints"]["max_mirror_frame_share"] = 0.3
    return d


BAD = {
    "unknown top-level field": (lambda d: d.update(mirorr={"tilt": 1}) or d, "mirorr"),
    "unknown variable": (lambda d: d["variables"].update(mirror_tilt=30.0) or d, "variables.mirror_tilt"),
    "unknown field in a table": (lambda d: d["constraints"].update(max_mas_g=3.0) or d, "constraints.max_mas_g"),
    "bound out of the scene's range": (_bad, "variables.mirror_tilt_deg.hi"),
    "lo above hi": (lambda d: d["variables"].update(height_m={"lo": 2.0, "hi": 1.0}) or d, "variables.height_m.lo"),
    "no design meets the mass": (lambda d: d["constraints"].update(max_mass_g=0.5) or d, "constraints.max_mass_g"),
    "no design meets the frame share": (_paper_mirror_in_a_small_share, "constraints.max_mirror_frame_share"),
    "touchdown above the flight": (lambda d: d["landing"].update(touchdown_heights_m=[0.5, 1.2]) or d,
                                   "landing.touchdown_heights_m"),
}


@pytest.mark.parametrize("case", sorted(BAD), ids=lambda s: s.replace(" ", "_"))
def test_a_bad_design_file_gets_one_line_naming_the_field_and_writes_nothing(case, tmp_path, capsys):
    change, field = BAD[case]
    p = write_design(tmp_path, change(design_dict()))
    out = tmp_path / "out"
    assert main(["design", str(p), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert f"'{field}'" in err, err
    assert not out.exists() and not list(tmp_path.glob(".out.tmp-*"))


# ----------------------------------------------------------------------------- the optics level
@pytest.fixture(scope="module")
def ctx():
    from mirrorbench.design.fast import make_context
    from mirrorbench.design.space import load_design_space

    return make_context(load_design_space(DESIGN))


def test_marker_image_matches_the_ground_truth_of_the_scene_poses(ctx):
    """fast.marker_views (lens-centred hover frame) against dataset.groundtruth (the scene's
    T_world_body composition) for the paper's rig, the marker in each view."""
    from mirrorbench.dataset.groundtruth import frame_ground_truth
    from mirrorbench.design.fast import design_scene, marker_views
    from mirrorbench.optics import camera_model, camera_mount, mirror_model

    for dist, view in ((3.0, "forward"), (0.9, "mirror")):
        sc = design_scene(ctx, ctx.space.paper).with_overrides({"rig.distance_m": dist})
        gt = next(g for g in frame_ground_truth(sc, sc.T_world_body()) if g["marker"] == "outer" and g["view"] == view)
        cam, mount = camera_model(sc), camera_mount(sc)
        mv = marker_views(cam, mount, mirror_model(sc).geometry(mount), 1.5, dist, 0.25)[view]
        assert bool(mv["in_view"][0]) == bool(gt["in_view"]) is True
        np.testing.assert_allclose(mv["corners"][0], np.asarray(gt["corners_px"]).reshape(4, 2), atol=1e-6)


def test_pose_error_model_matches_a_monte_carlo_of_a_real_solver(ctx):
    """First-order prediction vs cv2.solvePnP (IPPE_SQUARE) on corners with Gaussian noise."""
    import cv2

    from mirrorbench.design.fast import T_cam_marker_flat, design_scene, pose_error_cm
    from mirrorbench.optics import camera_model, camera_mount, mirror_model

    sc = design_scene(ctx, ctx.space.paper)
    cam, mount = camera_model(sc), camera_mount(sc)
    geom = mirror_model(sc).geometry(mount)
    T = T_cam_marker_flat(mount, 1.5, 3.0)
    sigma = 0.5
    pred = pose_error_cm(cam, geom, T, 0.25, sigma, view="forward")
    h = 0.125
    X = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], float)
    uv = cam.project((T[:3, :3] @ X.T).T + T[:3, 3])
    rng = np.random.default_rng(0)
    errs = []
    for _ in range(1500):
        ok, rvec, tvec = cv2.solvePnP(X, uv + rng.normal(0, sigma, uv.shape), cam.K, cam.dist_array,
                                      flags=cv2.SOLVEPNP_IPPE_SQUARE)
        errs.append(np.linalg.norm(tvec.ravel() - T[:3, 3]) * 100)
    mc = float(np.sqrt(np.mean(np.square(errs))))
    assert 0.8 < pred / mc < 1.25, (pred, mc)


def test_top_view_centre_is_affine_in_height(ctx):
    from mirrorbench.design.fast import design_scene, mirror_centre_fn
    from mirrorbench.optics import camera_model, camera_mount, mirror_model
    from mirrorbench.optics.coverage import view_coverage

    sc = design_scene(ctx, ctx.space.paper)
    cam, mount = camera_model(sc), camera_mount(sc)
    geom = mirror_model(sc).geometry(mount)
    xc = mirror_centre_fn(cam, mount, geom, 0.5, 2.5)
    for h in (0.8, 1.7):
        (a, b), = view_coverage(cam, mount, geom, h, max_distance_m=10, resolution_m=1e-4).mirror
        assert abs(float(xc(h)) - 0.5 * (a + b)) < 2e-4


def test_upright_range_is_where_the_face_on_side_reaches_the_measured_limit(ctx):
    rows = {(r["dictionary"], float(r["view_angle_deg"])): r for r in read_rows(ROOT / "reports/realism_limits/limits.csv")}
    s50 = float(rows[("nested", 0.0)]["side_px_50"])
    d50, _ = ctx.model.upright_range_m("nested", 917.81827939, 0.25)
    # the face-on marker's side at d50, by projecting its corners with the camera model
    from mirrorbench.optics.camera import CameraModel

    cam = CameraModel.tello()
    X = np.array([[-0.125, -0.125, d50], [0.125, -0.125, d50], [0.125, 0.125, d50], [-0.125, 0.125, d50]])
    uv = cam.project(X - [0, 0, 0])
    side = np.mean(np.linalg.norm(np.roll(uv, -1, 0) - uv, axis=1))
    assert abs(side - s50) / s50 < 0.02
    assert math.isclose(float(ctx.model.rate("nested", s50, 1.0)), 0.5, abs_tol=1e-9)


def test_pareto_mask_keeps_exactly_the_non_dominated_feasible_rows():
    from mirrorbench.design.search import pareto_mask

    def row(b, r, p, n, feasible=True):
        return {"blind_spot_m": b, "range_50_m": r, "pose_error_cm": p, "no_marker_frac": n, "feasible": feasible}

    rows = [row(1, 5, 1, 0.3), row(0.5, 5, 1, 0.3),          # the second dominates the first
            row(2, 9, 1, 0.3),                                # longer range: on the front
            row(0, 20, 0.1, 0.0, feasible=False),             # dominates all, but infeasible
            row(0.5, 5, math.nan, 0.2)]                       # no pose: the penalty, not dominated (n 0.2)
    assert pareto_mask(rows).tolist() == [False, True, True, False, True]


# ----------------------------------------------------------------------------- rebuild from the tables
def test_report_rebuilds_the_folder_from_run_json_and_the_parquet_tables(fast_run, tmp_path, monkeypatch):
    """`mirrorbench report DIR` on run.json + *.parquet alone (no renderer, no design file) writes
    the same README, CSVs and PNGs as `mirrorbench design`."""
    import json
    import shutil

    _p, out = fast_run
    info = json.loads((out / "run.json").read_text())
    assert info["kind"] == "design" and info["reuse_stale"] is False and len(info["dataset_code_hash"]) == 8
    for p in [out / "run.json", *out.glob("*.parquet")]:
        shutil.copy2(p, tmp_path / p.name)
    import mirrorbench.render.renderer as renderer

    monkeypatch.setattr(renderer.Renderer, "__init__", lambda *a, **k: (_ for _ in ()).throw(AssertionError("rendered")))
    assert main(["report", str(tmp_path)]) == 0
    made = [p for p in out.iterdir() if p.suffix in (".md", ".csv", ".png")]
    assert {"README.md", "trials.csv", "pareto.csv", "pareto.png", "sheet_paper_rig.png"} <= {p.name for p in made}
    for p in made:
        assert (tmp_path / p.name).read_bytes() == p.read_bytes(), p.name
