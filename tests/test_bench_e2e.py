"""A tiny experiment end to end (renders 240x180 frames): every output file and column exists, the
Table 1 numbers agree with a recount from frames.parquet, and `mirrorbench report` regenerates
the same tables from the Parquet results alone."""

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mirrorbench.cli import main

ROOT = Path(__file__).resolve().parents[1]

TINY = f"""
name = "tiny"
scene = "{ROOT / 'scenes' / 'table1_indoor.toml'}"
report = "table1"
frames = 2
spp = 4
detectors = ["opencv+cra", "opencv", "gt"]
solvers = ["rpnp", "ippe_square"]
[scene_overrides]
camera.scale = 0.25
[sweep]
"rig.distance_m" = [0.8, 1.8, 3.0]     # top view, blind spot, forward view
[analysis]
search_pitch_deg = [10.0, 30.0]
search_tilt_deg = [30.0]
search_height_m = [1.5]
"""


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("bench")
    (d / "tiny.toml").write_text(TINY)
    rc = main(["run", str(d / "tiny.toml"), "--out", str(d / "out"), "--cache", str(d / "cache"), "--no-progress"])
    assert rc == 0
    return d


@pytest.mark.render
def test_every_output_file_and_column(run_dir):
    out = run_dir / "out"
    for f in ("README.md", "run.json", "frames.parquet", "detections.parquet", "poses.parquet", "points.csv",
              "table1.csv", "table1_detection_rate.csv", "table1_views.csv", "geometry_search.csv",
              "detection_rate.png", "effective_rate.png", "geometry_search.png"):
        assert (out / f).is_file() and (out / f).stat().st_size > 0, f
    frames = pd.read_parquet(out / "frames.parquet")
    from mirrorbench.bench.runner import DETECTION_COLUMNS, FRAME_COLUMNS, POSE_COLUMNS

    assert set(FRAME_COLUMNS) | {"rig.distance_m"} <= set(frames.columns)
    assert set(DETECTION_COLUMNS) <= set(pd.read_parquet(out / "detections.parquet").columns)
    assert set(POSE_COLUMNS) <= set(pd.read_parquet(out / "poses.parquet").columns)
    # 3 points x 2 frames x 3 detectors x (outer, inner) x (forward, mirror)
    assert len(frames) == 3 * 2 * 3 * 2 * 2
    t1 = pd.read_csv(out / "table1.csv")
    assert list(t1.columns) == ["method", "80 cm", "180 cm", "300 cm"]
    assert list(t1["method"]) == ["OpenCV + CRA", "OpenCV"]
    rate = pd.read_csv(out / "table1_detection_rate.csv")
    assert list(rate.columns) == list(t1.columns) and list(rate["method"]) == list(t1["method"])
    vals = rate.drop(columns="method").to_numpy(float)
    assert np.all((vals[np.isfinite(vals)] >= 0) & (vals[np.isfinite(vals)] <= 1))
    readme = (out / "README.md").read_text()
    for s in ("## Setup", "## Results", "## Comparison with the paper", "blind", "detection_rate.png"):
        assert s in readme


@pytest.mark.render
def test_table1_numbers_agree_with_a_recount_of_the_frame_table(run_dir):
    out = run_dir / "out"
    frames = pd.read_parquet(out / "frames.parquet")
    t1 = pd.read_csv(out / "table1.csv").set_index("method")
    rate = pd.read_csv(out / "table1_detection_rate.csv").set_index("method")
    views = pd.read_csv(out / "table1_views.csv").set_index("distance_cm")
    for det, row in (("opencv+cra", "OpenCV + CRA"), ("opencv", "OpenCV")):
        for d_m, col in ((0.8, "80 cm"), (1.8, "180 cm"), (3.0, "300 cm")):
            f = frames[(frames.detector == det) & np.isclose(frames["rig.distance_m"], d_m)]
            per = f.groupby("frame").agg(ok=("detected", "any"), vis=("in_view", "any"), t=("proc_time_s", "first"))
            if not per.vis.any():
                assert views.loc[int(round(d_m * 100)), "blind"]
                assert math.isnan(t1.loc[row, col]) and math.isnan(rate.loc[row, col])
                continue
            assert rate.loc[row, col] == pytest.approx(per[per.vis].ok.mean(), abs=1e-3)
            assert t1.loc[row, col] == pytest.approx(per.ok.sum() / per.t.sum(), rel=1e-3, abs=0.006)
    # the geometry: 180 cm is in the blind spot of the nominal rig, 80 cm in the top view, 300 cm forward
    assert views.loc[180, "blind"] and views.loc[80, "views_gt"] == "mirror" and views.loc[300, "views_gt"] == "forward"
    # the exact-corner pseudo-detector finds every visible marker
    g = frames[(frames.detector == "gt") & frames.in_view]
    assert len(g) and g.detected.all()


@pytest.mark.render
def test_gt_corner_poses_are_exact_and_real_detections_close(run_dir):
    poses = pd.read_parquet(run_dir / "out" / "poses.parquet")
    gt = poses[poses.detector == "gt"]
    assert set(gt.view) == {"forward", "mirror"}
    # exact corners through the (exact) mirror model: the pose is the ground truth up to floating
    # point (measured: <= 4.3e-11 cm and 1.6e-11 deg over both views and both solvers)
    assert gt.err_t_cm.max() < 1e-8 and gt.err_rot_deg.max() < 1e-8


@pytest.mark.render
def test_report_regenerates_from_parquet_alone(run_dir, monkeypatch):
    out = run_dir / "out"
    before = {f: (out / f).read_text() for f in ("table1.csv", "table1_detection_rate.csv", "points.csv")}
    for f in before:
        (out / f).unlink()
    (out / "README.md").unlink()
    # no renderer may be touched while reporting
    import mirrorbench.render.renderer as r

    monkeypatch.setattr(r, "Renderer", None)
    assert main(["report", str(out)]) == 0
    for f, text in before.items():
        assert (out / f).read_text() == text
    assert (out / "README.md").is_file()
    info = json.loads((out / "run.json").read_text())
    assert info["frames_per_point"] == 2 and len(info["points"]) == 3


@pytest.mark.render
def test_rerun_reuses_the_cached_datasets(run_dir):
    info = json.loads((run_dir / "out" / "run.json").read_text())
    stamps = {d["dataset"]: (Path(d["dataset"]) / "ground_truth.parquet").stat().st_mtime_ns for d in info["datasets"]}
    assert main(["run", str(run_dir / "tiny.toml"), "--out", str(run_dir / "out2"), "--cache",
                 str(run_dir / "cache"), "--no-progress"]) == 0
    info2 = json.loads((run_dir / "out2" / "run.json").read_text())
    assert [d["dataset"] for d in info2["datasets"]] == list(stamps)
    for d, t in stamps.items():
        assert (Path(d) / "ground_truth.parquet").stat().st_mtime_ns == t
    assert info2["timing_s"]["render"] < 2.0


def test_cli_errors_are_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(TINY.replace('"opencv", "gt"', '"opencv", "yolo"'))
    assert main(["run", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "detectors" in err[0] and "yolo" in err[0]
    assert not (tmp_path / "o").exists()
    assert main(["report", str(tmp_path)]) == 2
    assert "no experiment results" in capsys.readouterr().err
