"""Realism harness: the runner renders through the sensor/ISP + H.264 link when a scene enables them,
the dataset cache key tells the effects apart (and all-off shares the clean dataset), ``--clean``
gives the clean pipeline, and the realism report writes its files and columns."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mirrorbench.bench.experiment import CLEAN_OVERRIDES, experiment_from_dict, load_experiment, point_scene
from mirrorbench.bench.analysis import drop_off
from mirrorbench.bench.runner import dataset_key, effects_enabled
from mirrorbench.config import load_scene
from mirrorbench.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes" / "table1_indoor.toml"


# ----------------------------------------------------------------------------- cache key / config
def test_each_effect_changes_the_dataset_key_and_all_off_shares_the_clean_one():
    clean = load_scene(SCENE)
    k0 = dataset_key(clean, 4, 8, 0)
    on = {"sensor": ["sensor.enabled=true"], "video": ['video.codec="h264"'],
          "jpeg": ['video.codec="jpeg"'], "motion": ["sensor.blur.enabled=true"],
          "bitrate": ['video.codec="h264"', "video.bitrate_bps=1e6"]}
    keys = {}
    for name, ov in on.items():
        sc = load_scene(SCENE, ov)
        keys[name] = dataset_key(sc, 4, 8, 0)
        assert keys[name] != k0, name
    assert len(set(keys.values())) == len(keys)          # every setting its own dataset
    # switching every effect off explicitly (as --clean does) is the clean dataset
    off = load_scene(SCENE, ["sensor.enabled=true", 'video.codec="h264"']).with_overrides(dict(CLEAN_OVERRIDES))
    assert dataset_key(off, 4, 8, 0) == k0
    assert effects_enabled(clean) == [] and effects_enabled(off) == []
    assert effects_enabled(load_scene(SCENE, ["sensor.enabled=true", 'video.codec="h264"',
                                              "sensor.blur.enabled=true"])) == ["sensor", "video", "motion"]


def test_realism_experiment_variants_validate_and_apply():
    exp = load_experiment(ROOT / "experiments" / "realism.toml")
    pts = exp.points()
    assert {p["variant"] for p in pts} == set(exp.variants)
    assert len(pts) == len(exp.variants) * len(exp.sweep_values()["rig.distance_m"])
    base = exp.base_scene()
    clean = point_scene(base, {"variant": "clean", "rig.distance_m": 3.0}, exp.source, exp.variants)
    assert clean.camera.aperture_radius_m == 0.0 and effects_enabled(clean) == []
    assert effects_enabled(point_scene(base, {"variant": "h264"}, exp.source, exp.variants)) == ["video"]
    # the tripod rig does not vibrate: "all" is sensor + link (vibration blur is the flight variant)
    assert effects_enabled(point_scene(base, {"variant": "all"}, exp.source, exp.variants)) == ["sensor", "video"]
    assert effects_enabled(point_scene(base, {"variant": "motion"}, exp.source, exp.variants)) == ["motion"]
    sh = point_scene(base, {"variant": "shadow"}, exp.source, exp.variants)
    assert len(sh.distractors) == len(base.distractors) + 1
    out = point_scene(base, {"variant": "outdoor_evening"}, exp.source, exp.variants)
    assert out.lighting.kind == "outdoor" and out.lighting.sun_elevation_deg == 15.0
    with pytest.raises(ConfigError):
        point_scene(base, {"variant": "nope"}, exp.source, exp.variants)
    d = {"name": "x", "scene": str(SCENE), "variants": {"bad": {"sensor.enabledd": True}}}
    with pytest.raises(ConfigError):
        experiment_from_dict(d)


def test_realism_power_statement_matches_statsmodels():
    """experiments/realism.toml states its power honestly: the powered n (80 % against 0.95 -> 0.80,
    two proportions, statsmodels) is 70 frames per variant, i.e. 14 per point over its 5 distances,
    and its 4 frames per point give 0.33; the report's sample-size sentence uses the same functions."""
    from statsmodels.stats.power import NormalIndPower
    from statsmodels.stats.proportion import proportion_effectsize

    from mirrorbench.bench.reports.realism import detectable_power, frames_for_power

    exp = load_experiment(ROOT / "experiments" / "realism.toml")
    n_dist = len(exp.sweep_values()["rig.distance_m"])
    n = NormalIndPower().solve_power(proportion_effectsize(0.95, 0.80), power=0.8, alpha=0.05)
    assert 69 < n < 70 and frames_for_power(0.95) == 70
    assert n_dist == 5 and -(-70 // n_dist) == 14
    assert detectable_power(0.95, 14 * n_dist) >= 0.8 > detectable_power(0.95, 13 * n_dist)
    assert exp.frames == 4 and detectable_power(0.95, exp.frames * n_dist) == pytest.approx(0.33, abs=0.01)
    assert detectable_power(0.95, 20) == pytest.approx(0.33, abs=0.01)
    assert detectable_power(0.1, 20) is None


def test_table1_default_is_realistic_and_clean_flag_documented():
    exp = load_experiment(ROOT / "experiments" / "table1.toml")
    assert effects_enabled(exp.base_scene()) == ["sensor", "video"]  # a tripod: no vibration blur
    assert exp.base_scene().video.codec == "h264"
    import argparse

    from mirrorbench.bench import commands

    ap = argparse.ArgumentParser()
    commands.register(ap.add_subparsers())
    args = ap.parse_args(["run", "experiments/table1.toml", "--clean"])
    assert args.clean is True
    assert "--clean" in ap._subparsers._group_actions[0].choices["run"].format_help()


def test_drop_off_by_hand():
    d = [260, 300, 340, 380, 420]
    assert drop_off(d, [1.0, 1.0, 0.9, 0.4, 0.2]) == 380
    assert drop_off(d, [1.0, 0.3, 0.9, 0.4, 0.2]) == 380     # a dip that recovers is not the drop-off
    assert np.isnan(drop_off(d, [1.0, 1.0, 1.0, 0.9, 0.8]))
    assert np.isnan(drop_off(d, [np.nan] * 5))


# ----------------------------------------------------------------------------- tiny end-to-end run
TINY = f"""
name = "tiny_realism"
scene = "{SCENE}"
report = "realism"
frames = 3
spp = 2
detectors = ["opencv+cra", "opencv"]
solvers = ["rpnp"]
[scene_overrides]
camera.scale = 0.25
[sweep]
"rig.distance_m" = [2.6, 3.0]
[variants.clean]
[variants.link]
sensor.enabled = true
video.codec = "h264"
[variants.off]
sensor.enabled = false
"""


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    from mirrorbench.cli import main

    d = tmp_path_factory.mktemp("realism")
    (d / "tiny.toml").write_text(TINY)
    rc = main(["run", str(d / "tiny.toml"), "--out", str(d / "out"), "--cache", str(d / "cache"), "--no-progress"])
    assert rc == 0
    return d


def _gray(path):
    import cv2

    return cv2.imread(str(path), cv2.IMREAD_GRAYSCALE).astype(float)


@pytest.mark.render
def test_runner_renders_through_the_sensor_and_h264_link(run_dir):
    info = json.loads((run_dir / "out" / "run.json").read_text())
    ds = {(x["variant"], x["rig.distance_m"]): x for x in info["datasets"]}
    assert ds[("link", 3.0)]["effects"] == ["sensor", "video"] and ds[("clean", 3.0)]["effects"] == []
    # all effects off -> the very same cached dataset as the clean variant
    assert ds[("off", 3.0)]["dataset"] == ds[("clean", 3.0)]["dataset"]
    link, clean = Path(ds[("link", 3.0)]["dataset"]), Path(ds[("clean", 3.0)]["dataset"])
    imgs_l = sorted((link / "images").glob("*.png"))
    imgs_c = sorted((clean / "images").glob("*.png"))
    assert len(imgs_l) == len(imgs_c) == 3                  # H.264 round trip kept every frame
    # Same poses and render seeds: the difference is the pipeline. The sensor's auto exposure
    # brightens the dim office (AE target 18 % grey vs the clean encoding's unit scale), and the
    # sensor noise + codec leave a residual that a global gain cannot explain.
    a, b = _gray(imgs_l[-1]), _gray(imgs_c[-1])
    assert a.shape == b.shape
    assert abs(a.mean() - b.mean()) > 3.0
    gain = (a * b).sum() / (b * b).sum()
    resid = a - gain * b
    assert resid.std() > 2.0
    # the H.264 variant wrote every frame and its ground truth
    from mirrorbench.dataset.reader import load_dataset

    man, gt = load_dataset(link)
    assert sorted(gt["frame"].unique()) == [0, 1, 2]


@pytest.mark.render
def test_clean_flag_gives_the_clean_pipeline(run_dir):
    from mirrorbench.cli import main

    rc = main(["run", str(run_dir / "tiny.toml"), "--out", str(run_dir / "clean"), "--cache",
               str(run_dir / "cache"), "--no-progress", "--clean"])
    assert rc == 0
    info = json.loads((run_dir / "clean" / "run.json").read_text())
    assert info["clean"] is True
    assert all(x["effects"] == [] for x in info["datasets"])
    # the 'link' variant under --clean reuses the clean variant's dataset (nothing re-rendered)
    ds = {(x["variant"], x["rig.distance_m"]): x["dataset"] for x in info["datasets"]}
    assert ds[("link", 2.6)] == ds[("clean", 2.6)]
    assert "(**--clean**)" in (run_dir / "clean" / "README.md").read_text()


@pytest.mark.render
def test_realism_report_files_and_columns(run_dir):
    out = run_dir / "out"
    for f in ("README.md", "realism.csv", "realism_points.csv", "false_positives.csv", "cra_gain.csv",
              "realism_detection_rate.png", "realism_cra_gain.png", "realism_crops.png", "points.csv"):
        assert (out / f).is_file() and (out / f).stat().st_size > 0, f
    wide = pd.read_csv(out / "realism.csv")
    assert list(wide.columns) == ["variant", "detector", "260cm", "300cm", "mean_visible", "drop_off_cm"]
    assert set(wide["variant"]) == {"clean", "link", "off"} and len(wide) == 6
    long = pd.read_csv(out / "realism_points.csv")
    for c in ("variant", "distance_cm", "detector", "detection_rate", "rate_ci_lo", "rate_ci_hi", "fp_rate",
              "fp_per_frame", "found_rate"):
        assert c in long.columns
    # recount one rate from the frame table
    frames = pd.read_parquet(out / "frames.parquet")
    g = frames[(frames["variant"] == "link") & (frames["rig.distance_m"] == 3.0) & (frames["detector"] == "opencv")]
    per = g.groupby("frame").agg(s=("detected", "any"), v=("in_view", "any"))
    want = per.loc[per["v"], "s"].mean()
    got = long[(long["variant"] == "link") & (long["distance_cm"] == 300) & (long["detector"] == "opencv")]
    assert got["detection_rate"].iloc[0] == pytest.approx(want)
    fp = pd.read_csv(out / "false_positives.csv")
    assert {"variant", "detector", "n_frames", "n_false", "fp_rate", "fp_per_frame", "n_false_opencv",
            "n_false_cra"} <= set(fp.columns)
    assert (fp["n_frames"] == 2 * 3).all()
    n_false = frames.groupby(["variant", "detector", "point", "frame"])["n_false_frame"].first()
    assert fp.set_index(["variant", "detector"])["n_false"].sum() == n_false.sum()
    readme = (out / "README.md").read_text()
    for s in ("## Setup", "## Detection rate by variant", "## False positives", "## Comparison with the paper",
              "`link`"):
        assert s in readme


@pytest.mark.render
def test_realism_crops_survive_the_cache(run_dir, tmp_path):
    """The crops are kept in realism_crops.parquet: without the cached datasets the report draws the
    same sheet and writes the same README."""
    import shutil

    from mirrorbench.cli import main

    out = run_dir / "out"
    assert (out / "realism_crops.parquet").is_file()
    crops = pd.read_parquet(out / "realism_crops.parquet")
    assert list(crops["variant"]) == ["clean", "link", "off"] and (crops["height"] > 0).all()
    for f in ("run.json", "frames.parquet", "detections.parquet", "poses.parquet", "realism_crops.parquet"):
        shutil.copy2(out / f, tmp_path / f)
    info = json.loads((tmp_path / "run.json").read_text())
    for d in info["datasets"]:
        d["dataset"] = str(tmp_path / "no-such-cache")      # the cache is gone
    (tmp_path / "run.json").write_text(json.dumps(info))
    assert main(["report", str(tmp_path)]) == 0
    assert (tmp_path / "realism_crops.png").read_bytes() == (out / "realism_crops.png").read_bytes()
    assert "![crops](realism_crops.png)" in (tmp_path / "README.md").read_text()


def test_realism_effects_are_listed_in_order_and_only_significant_ones_named():
    """The effect list keeps the experiment's order (no ranking by the point estimate) and names as
    significant only variants with an exact McNemar p below 0.05; at 4 pairs per cell it says no
    single-distance comparison can be significant."""
    from mirrorbench.bench.paired import paired_detection
    from mirrorbench.bench.reports.realism import _effect_lines

    clean = np.ones(20, bool)
    worse = clean.copy()
    worse[:7] = False                          # 7 of 20 lost, all one way: p = 2 / 2^7 < 0.05
    small = clean.copy()
    small[:2] = False                          # 2 lost: p = 0.5
    moves = [(0.0, "defocus", paired_detection(clean, clean)), (-0.35, "sensor", paired_detection(worse, clean)),
             (-0.1, "h264", paired_detection(small, clean))]
    long = pd.DataFrame({"detector": "opencv+cra", "n_visible": [4] * 5})
    text = "\n".join(_effect_lines(moves, long, "opencv+cra"))
    assert text.index("`defocus`") < text.index("`sensor`") < text.index("`h264`")
    assert "**Significant at the 0.05 level** (uncorrected for the 3 comparisons): `sensor`;" in text
    assert "no single-distance comparison can be significant (the smallest exact McNemar p with 4 pairs" in text
    assert "at least 6 discordant pairs, all one way (a difference of 0.30)" in text
    none = "\n".join(_effect_lines(moves[:1] + moves[2:], long, "opencv+cra"))
    assert "**No effect differs significantly from `clean` at the 0.05 level** (the smallest p is 0.5, `h264`" in none
