"""Load an experiment's result tables (``run.json``, ``frames.parquet``, ``poses.parquet``,
``detections.parquet``) and the per point x detector summary every report starts from."""

from __future__ import annotations

import json
from pathlib import Path

from mirrorbench.bench import scoring
from mirrorbench.errors import InputError
from mirrorbench.optics import camera_model


def load_results(out_dir):
    """(run_info, frames, poses, detections) DataFrames from a results directory."""
    import pandas as pd

    d = Path(out_dir)
    if not (d / "run.json").is_file() or not (d / "frames.parquet").is_file():
        raise InputError(f"{d} holds no experiment results (run.json and frames.parquet expected); "
                         "run `mirrorbench run EXPERIMENT.toml` first")
    try:
        info = json.loads((d / "run.json").read_text())
        frames = pd.read_parquet(d / "frames.parquet")
        poses = pd.read_parquet(d / "poses.parquet") if (d / "poses.parquet").is_file() else pd.DataFrame()
        dets = pd.read_parquet(d / "detections.parquet") if (d / "detections.parquet").is_file() else pd.DataFrame()
    except Exception as e:  # corrupt file
        raise InputError(f"{d}: cannot read the result tables ({e})") from None
    return upgrade_run_info(info), frames, poses, dets


def upgrade_run_info(info: dict) -> dict:
    """``run.json`` with the scene and experiment fields an earlier version wrote under old names
    under their new ones (``config.schema.upgrade_renamed``), so its report still rebuilds."""
    from mirrorbench.bench.experiment import Experiment
    from mirrorbench.config.scene import Scene
    from mirrorbench.config.schema import upgrade_renamed

    info = dict(info)
    for key, cls in (("scene", Scene), ("experiment", Experiment)):
        if isinstance(info.get(key), dict):
            info[key] = upgrade_renamed(cls, info[key])
    return info


def point_summary(info, frames):
    """Per point x detector summary (scoring.aggregate_points) with the sweep values as columns."""
    import pandas as pd

    pts = scoring.aggregate_points(frames, ("point",))
    pdf = pd.DataFrame([{"point": i, **p} for i, p in enumerate(info["points"])])
    return pdf.merge(pts, on="point", how="right")


def sweep_x_col(info):
    keys = info.get("sweep_keys") or []
    for k in ("rig.distance_m",):
        if k in keys:
            return k
    return keys[0] if keys else "point"


def scene_from_info(info):
    from mirrorbench.config.scene import load_scene, stored_scene

    sf = info.get("scene_file")
    try:
        return stored_scene(info["scene"], sf or "<dict>")
    except Exception:
        return load_scene(sf)




def camera_of(info):
    """(CameraModel, recorded): the base scene's camera as the run resolved it (``camera_model`` in
    run.json), else -- for runs that did not record it -- the current code's preset for the
    recorded scene (``recorded`` False: say so where a preset value is printed)."""
    from mirrorbench.optics.camera import CameraModel

    if info.get("camera_model"):
        return CameraModel.from_dict(info["camera_model"]), True
    return camera_model(scene_from_info(info)), False
