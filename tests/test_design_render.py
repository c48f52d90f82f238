"""`mirrorbench design` against renders: the optics level's blind spot against what rendered frames
show, and the rendered level end to end on tiny frames."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from tests.test_design import ROOT, design_dict, write_design

pytestmark = pytest.mark.render

PAPER = design_dict()["paper_rig"]
#: Six designs: the paper's rig, higher, steeper, a shorter mirror further out, a flatter one
#: higher up, and one whose views overlap (no blind spot).
DESIGNS = {
    "paper": PAPER,
    "high": dict(PAPER, height_m=2.5),
    "steep": dict(PAPER, mirror_tilt_deg=35.0, camera_pitch_deg=15.0),
    "short_mirror": dict(PAPER, mirror_edge_distance_m=0.015, mirror_length_m=0.02, height_m=1.2),
    "flat_high": dict(PAPER, mirror_tilt_deg=25.0, camera_pitch_deg=5.0, height_m=1.8),
    "overlap": dict(PAPER, mirror_tilt_deg=20.1, camera_pitch_deg=16.9),
}
STEP = 0.05
PROBE_SIDE = 0.03


def _runs(mask):
    """[(first, last)] index runs of True."""
    idx = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    return list(zip(idx[::2], idx[1::2] - 1))


def test_optics_blind_spot_agrees_with_rendered_visibility_to_one_sweep_step():
    """Six designs, the marker stepped out 5 cm at a time: the frames in which no pixel shows a
    3 cm marker are the optics level's blind spot, to one step, at both ends."""
    from mirrorbench.config.scene import load_scene
    from mirrorbench.design.fast import Context, evaluate_design
    from mirrorbench.design.limits import DetectionModel
    from mirrorbench.design.rendered import visibility_sweep
    from mirrorbench.design.space import scene_overrides

    from mirrorbench.design.space import load_design_space

    base = load_scene(ROOT / "scenes" / "table1_open.toml")
    space = load_design_space(ROOT / "experiments" / "design.toml")
    # the optics level at the probe's resolution (scale 0.25: the image edges move by < 1 px)
    ctx = Context(space=space, model=DetectionModel.from_csv(ROOT / "reports/realism_limits/limits.csv"),
                  corner_sigma_px=0.2, base_scene=base.with_overrides({"camera.scale": 0.25}))
    checked = 0
    for name, d in DESIGNS.items():
        sc = base.with_overrides({**scene_overrides(d), "camera.scale": 0.25})
        row = evaluate_design(ctx, d)
        far = (row["forward_near_m"] if np.isfinite(row["forward_near_m"]) else row["top_far_m"]) + 0.4
        dist = np.round(np.arange(0.1, far, STEP), 4)
        seen = visibility_sweep(sc, dist, side_m=PROBE_SIDE)
        runs = _runs(seen)
        if row["blind_spot_m"] == 0:
            assert len(runs) == 1, (name, "".join("#" if s else "." for s in seen))
        else:
            assert len(runs) == 2, (name, "".join("#" if s else "." for s in seen))
            (_a, last_top), (first_fwd, _b) = runs
            # the rendered ends: halfway between the last seen and the first unseen distance
            top_end = 0.5 * (dist[last_top] + dist[last_top + 1])
            fwd_start = 0.5 * (dist[first_fwd - 1] + dist[first_fwd])
            assert abs(top_end - row["blind_near_m"]) <= STEP, (name, top_end, row["blind_near_m"])
            assert abs(fwd_start - row["blind_far_m"]) <= STEP, (name, fwd_start, row["blind_far_m"])
            assert abs((fwd_start - top_end) - row["blind_spot_m"]) <= 2 * STEP
        checked += 1
    assert checked >= 5


def test_the_cli_rescores_the_paper_rig_and_a_front_design_by_rendering(tmp_path):
    """A tiny run end to end: rendered rows in both CSVs, paired distances, real detections in the
    views where the optics model puts the marker."""
    d = design_dict()
    d["search"].update(trials=4, population=4)
    d["rendered"].update(top=1, distances_m=[0.9, 1.8, 3.0], frames=1, spp=4, sheet_scale=0.25, sheet_spp=1)
    d["rendered"]["scene_overrides"] = {"camera.scale": 0.5, "sensor.enabled": False, "video.codec": "none",
                                        "motion.jitter_position_m": 0.0, "motion.jitter_angle_deg": 0.0}
    d["variables"]["dictionary"] = ["nested"]
    d["landing"]["touchdown_heights_m"] = [0.75, 1.0]
    p = write_design(tmp_path, d)
    out = tmp_path / "out"
    from mirrorbench.cli import main

    assert main(["design", str(p), "--out", str(out), "--no-progress", "--cache", str(tmp_path / "cache")]) == 0
    rows = list(csv.DictReader(open(out / "trials.csv")))
    ren = [r for r in rows if r["level"] == "rendered"]
    assert {r["is_paper_rig"] for r in ren} == {"True", "False"} and len(ren) == 2
    pareto = list(csv.DictReader(open(out / "pareto.csv")))
    assert sum(r["level"] == "rendered" for r in pareto) == 2
    curves = list(csv.DictReader(open(out / "rendered_curves.csv")))
    by = {}
    for c in curves:
        by.setdefault(c["design_id"], []).append(float(c["distance_m"]))
    assert len(by) == 2 and all(v == [0.9, 1.8, 3.0] for v in by.values())   # paired distances
    paper = {float(c["distance_m"]): c for c in curves if c["design_id"] == "paper_rig"}
    # the paper's rig: top view at 0.9 m, blind at 1.8 m, forward at 3.0 m (reports/coverage)
    assert paper[0.9]["k_top"] == "1" and paper[1.8]["k_any"] == "0" and paper[3.0]["k_forward"] == "1"
    pr = next(r for r in ren if r["is_paper_rig"] == "True")
    assert float(pr["pose_error_cm"]) > 0
    assert (out / "fast_vs_rendered.png").is_file() and (out / "sheet_paper_rig.png").is_file()
