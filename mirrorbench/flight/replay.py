"""``mirrorbench fly replay DIR``: re-render logged frames of a simulated flight at full fidelity
(960x720, 16 spp by default) from the logged true capture poses, run the same perception, and
compare with what the reduced flight camera found.

Writes ``DIR/replay.parquet`` (one row per replayed frame: ``frame_index``, ``t_s``,
``views_true`` (views that contain the whole outer or inner marker), ``detected_flight``,
``view_flight``, ``detected_full``, ``view_full``, ``est_err_flight_cm``, ``est_err_full_cm`` (the
marker centre in the body frame vs the truth), ``side_px_full``) and ``DIR/replay.json``
(``agreement``: of the frames the full camera detects, the fraction the flight camera detected
too, per view; ``median_abs_delta_cm`` per view (|err_flight - err_full| on frames both detect);
``capture_distance_flight_m`` / ``capture_distance_full_m``: the first forward-view detection's
horizontal distance among the replayed frames).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from mirrorbench.errors import InputError
from mirrorbench.markers import marker_model
from mirrorbench.optics import camera_mount


def _pose_from_row(row) -> np.ndarray:
    from mirrorbench.transforms import R_WORLD_BODY_LEVEL
    from mirrorbench.transforms import make_T, rot_x, rot_y, rot_z

    R = (rot_z(math.radians(row["true_yaw_deg"])) @ R_WORLD_BODY_LEVEL @ rot_y(math.radians(row["true_pitch_deg"]))
         @ rot_x(math.radians(row["true_roll_deg"])))
    return make_T(R, [row["true_wx_m"], row["true_wy_m"], row["true_wz_m"]])


def load_flight_dir(d: Path):
    """(flight DataFrame, summary dict, scene, FlightParams) of a ``fly --sim`` output directory."""
    from mirrorbench.config.scene import stored_scene
    from mirrorbench.flight.params import flight_params_from_dict
    from mirrorbench.config.schema import read_toml

    for name in ("flight.parquet", "summary.json", "scene.toml", "flight_params.toml"):
        if not (d / name).is_file():
            raise InputError(f"{d}: no {name} (expected the output directory of `mirrorbench fly --sim`)")
    df = pd.read_parquet(d / "flight.parquet")
    summary = json.loads((d / "summary.json").read_text())
    scene = stored_scene(read_toml(d / "scene.toml"), str(d / "scene.toml"))
    params = flight_params_from_dict(read_toml(d / "flight_params.toml"), str(d / "flight_params.toml"))
    return df, summary, scene, params


def replay_flight(flight_dir, every: int = 10, scale: float = 1.0, spp: int = 16, renderer=None,
                  progress: bool = True, max_frames: int | None = None) -> dict:
    """Re-render every ``every``-th processed frame of the flight at ``scale``/``spp`` (see the
    module docstring); returns the replay.json dict."""
    from mirrorbench.dataset.groundtruth import frame_ground_truth
    from mirrorbench.flight.camera import CameraLoop
    from mirrorbench.flight.drone import Frame, TelloState
    from mirrorbench.flight.log import write_json, write_parquet
    from mirrorbench.flight.perception import Perception
    from mirrorbench.transforms import inv_T

    d = Path(flight_dir)
    df, summary, scene, params = load_flight_dir(d)
    if every < 1:
        raise InputError(f"replay: --every must be >= 1, got {every}")
    fid = dataclasses.replace(params.fidelity, frames="render", scale=float(scale), spp=int(spp))
    loop = CameraLoop(scene, fid, seed=int(summary.get("seed", 0)), renderer=renderer)
    perc = Perception(loop.camera, loop.mirror_geometry, marker_model(loop.scene), camera_mount(loop.scene).T_body_cam,
                      tracking=False)
    t_sim = df["t_sim_s"].to_numpy()
    proc = df[(df["frame_index"] >= 0) & df["true_wx_m"].notna()].iloc[::every]
    if max_frames is not None:
        proc = proc.iloc[:max_frames]
    rows = []
    it = proc.iterrows()
    if progress:
        from tqdm import tqdm

        it = tqdm(list(it), desc="replay", unit="frame")
    T_wm = loop.scene.T_world_marker()
    warm = True
    for _, r in it:
        t_cap = r["t_sim_s"] - r["frame_age_s"]
        k = int(np.argmin(np.abs(t_sim - t_cap)))
        cap = df.iloc[k]
        T_wb = _pose_from_row(cap)
        v_body = T_wb[:3, :3].T @ np.array([cap["true_vx_mps"], cap["true_vy_mps"], cap["true_vz_mps"]])
        if warm:  # settle the auto exposure on the first frame
            for _ in range(6):
                loop.capture(T_wb, int(r["frame_index"]), v_body_mps=v_body)
            warm = False
        img = loop.capture(T_wb, int(r["frame_index"]), v_body_mps=v_body)
        st = TelloState(pitch=int(r["state_pitch_deg"]), roll=int(r["state_roll_deg"]), yaw=int(r["state_yaw_deg"]),
                        tof=int(r["state_tof_cm"]), h=int(r["state_h_cm"]))
        frame = Frame(image=img, index=int(r["frame_index"]), t_received_s=float(r["t_sim_s"]), camera=loop.camera,
                      t_capture_s=float(t_cap))
        perc.reset()
        est = perc.estimate(frame, st)
        p_true = (inv_T(T_wb) @ T_wm)[:3, 3]
        gt = frame_ground_truth(loop.scene, T_wb, camera=loop.camera)
        views = sorted({g["view"] for g in gt if g["in_view"]})
        err_f = (100 * float(np.linalg.norm(np.array([r["est_x_m"], r["est_y_m"], r["est_z_m"]]) - p_true))
                 if r["detected"] else math.nan)
        err_full = 100 * float(np.linalg.norm(est.p_body_m - p_true)) if est is not None else math.nan
        rows.append({"frame_index": int(r["frame_index"]), "t_s": float(r["t_s"]), "views_true": ",".join(views),
                     "detected_flight": bool(r["detected"]), "view_flight": str(r["view"]) if r["detected"] else "",
                     "detected_full": est is not None, "view_full": est.view if est is not None else "",
                     "est_err_flight_cm": err_f, "est_err_full_cm": err_full,
                     "side_px_full": est.side_px if est is not None else math.nan,
                     "horizontal_true_m": float(np.hypot(p_true[0], p_true[1]))})
    loop.close()
    rep = pd.DataFrame(rows)
    write_parquet(rep, d / "replay.parquet")
    out = replay_stats(rep)
    out.update({"every": every, "scale": scale, "spp": spp, "frames": len(rep),
                "flight_fidelity": {"scale": params.fidelity.scale, "spp": params.fidelity.spp,
                                    "frames": params.fidelity.frames}})
    write_json(out, d / "replay.json")
    return out


def replay_stats(rep: pd.DataFrame) -> dict:
    """Agreement, |delta| and capture distances from a replay table (see the module docstring)."""
    out = {"agreement": {}, "median_abs_delta_cm": {}, "n_full_detected": {}}
    for view in ("forward", "mirror"):
        full = rep[rep["view_full"] == view] if len(rep) else rep
        n = len(full)
        out["n_full_detected"][view] = int(n)
        out["agreement"][view] = (float((full["view_flight"] == view).mean()) if n else None)
        both = full[full["view_flight"] == view]
        out["median_abs_delta_cm"][view] = (float(np.median(np.abs(both["est_err_flight_cm"] - both["est_err_full_cm"])))
                                            if len(both) else None)
    for key, col in (("capture_distance_flight_m", "view_flight"), ("capture_distance_full_m", "view_full")):
        f = rep[rep[col] == "forward"] if len(rep) else rep
        out[key] = float(f["horizontal_true_m"].max()) if len(f) else None
    return out
