"""One simulated landing end to end: scene + :class:`~.params.FlightParams` -> ``SimTello`` with the
camera in the loop -> ``Perception`` -> controller -> ``LandingStrategy`` -> the log files.

Writes into ``out_dir``: ``flight.parquet`` (deterministic: same scene, parameters and seed give
the same bytes), ``summary.json`` (the issue's fields plus costs) and ``flight_xyz.png``.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from mirrorbench.atomic_io import atomic_write_bytes
from mirrorbench.flight.params import FlightParams
from mirrorbench.markers import marker_model
from mirrorbench.optics import camera_mount

#: ``--quick``: the acceptance flight's settings (4 spp at 480x360, 10 Hz, no blur, 0.2 s latency).
QUICK_OVERRIDES = {"fidelity.scale": 0.5, "fidelity.spp": 4, "fidelity.control_hz": 10.0, "fidelity.blur": False,
                   "fidelity.latency_s": 0.2, "start.distance_m": 2.7, "start.lateral_m": 0.1,
                   "start.height_m": 1.5, "start.yaw_deg": 0.0, "wind.preset": "indoor"}


def start_pose(scene, start) -> np.ndarray:
    """``T_world_body`` of the start: the scene's rig fields set from ``start`` (level)."""
    s = scene.with_overrides({"rig.distance_m": start.distance_m, "rig.lateral_m": start.lateral_m,
                              "rig.height_m": start.height_m, "rig.yaw_deg": start.yaw_deg,
                              "rig.pitch_deg": 0.0, "rig.roll_deg": 0.0})
    return s.T_world_body(camera_mount(s).T_body_cam)


def build_stack(scene, params: FlightParams, seed: int, renderer=None, faults=None, perception_wrapper=None,
                strategy_cls=None, strategy_kw=None):
    """(drone, perception, controller, strategy, log) for one simulated landing. ``strategy_cls`` /
    ``strategy_kw``: another strategy class and its extra arguments (manual flight:
    :class:`~mirrorbench.flight.manual.ManualLanding`)."""
    from mirrorbench.flight.controllers import ViewFootprints, final_height_m, make_controller
    from mirrorbench.flight.dynamics import TelloDynamicsParams
    from mirrorbench.flight.log import FlightLog
    from mirrorbench.flight.perception import Perception
    from mirrorbench.flight.sim import SimTello
    from mirrorbench.flight.strategy import LandingStrategy
    from mirrorbench.flight.wind import WindModel

    P = params
    wind = WindModel(P.wind, seed=seed)
    drone = SimTello(scene, start_pose(scene, P.start), dynamics=P.dynamics, wind=wind, camera_cfg=P.fidelity,
                     seed=seed, airborne=P.start.airborne, faults=faults, renderer=renderer)
    fscene = drone.scene
    T_body_cam = camera_mount(fscene).T_body_cam
    perception = Perception(drone.camera, drone.camera_loop.mirror_geometry, marker_model(fscene), T_body_cam)
    if perception_wrapper is not None:
        perception = perception_wrapper(perception)
    name = P.controller.name
    # the controller and the strategy assume the NOMINAL rc gains (the simulated drone's may differ:
    # the rc-gain sensitivity), unless the controller's table sets its own
    nominal = TelloDynamicsParams(speed_mode=P.dynamics.speed_mode)
    gain_xy, gain_z = nominal.gain_xy_mps, nominal.rc_gain_z_mps
    table = dataclasses_asdict(P.controller.paper if name.startswith("paper") else P.controller.cascade)
    controller = make_controller(name, table, scene=scene, camera=drone.camera,
                                 mirror_geometry=drone.camera_loop.mirror_geometry, T_body_cam=T_body_cam,
                                 gain_xy_mps=gain_xy, gain_z_mps=gain_z)
    log = FlightLog()
    footprints = ViewFootprints(scene)
    blind_alt = P.strategy.final_blind_alt_m or final_height_m(scene, scene.marker.side_m / 2, footprints=footprints)
    strategy = (strategy_cls or LandingStrategy)(drone, perception, controller, P.strategy, log=log,
                                                  footprints=footprints, truth=drone.truth, gain_xy_mps=gain_xy,
                                                  gain_z_mps=gain_z, final_blind_alt_m=blind_alt,
                                                  marker_side_m=scene.marker.side_m, **(strategy_kw or {}))
    return drone, perception, controller, strategy, log


def dataclasses_asdict(obj) -> dict:
    import dataclasses

    return dataclasses.asdict(obj)


def fly_simulation(scene, params: FlightParams, seed: int, out_dir, renderer=None, faults=None, plot: bool = True,
                   extra_summary: dict | None = None, perception_wrapper=None, strategy_cls=None,
                   strategy_kw=None) -> dict:
    """Fly one simulated landing and write its files; returns the summary dict (``strategy_cls``,
    ``strategy_kw``: see :func:`build_stack`)."""
    from mirrorbench.flight.log import flight_title, landing_summary, plot_flight, write_json, write_parquet

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t_wall = time.perf_counter()
    cpu0 = time.process_time()
    drone, perception, controller, strategy, log = build_stack(scene, params, seed, renderer=renderer, faults=faults,
                                                               perception_wrapper=perception_wrapper,
                                                               strategy_cls=strategy_cls, strategy_kw=strategy_kw)
    try:
        result = strategy.run()
    finally:
        drone.close()
    df = log.frame(result.t0_sim_s)
    summary = landing_summary(result, df, marker_side_m=scene.marker.side_m)
    wall = time.perf_counter() - t_wall
    first_fwd = df[(df["detected"]) & (df["view"] == "forward")]
    capture = (float(np.hypot(first_fwd["est_level_x_m"].iloc[0], first_fwd["est_level_y_m"].iloc[0]))
               if len(first_fwd) else math.nan)
    summary.update({
        "controller": params.controller.name, "seed": int(seed),
        "start": {"distance_m": params.start.distance_m, "lateral_m": params.start.lateral_m,
                  "height_m": params.start.height_m, "yaw_deg": params.start.yaw_deg},
        "frames": int(drone.frames_captured), "frames_detected": int(df["detected"].sum()),
        "detections_by_view": {v: int(((df["view"] == v) & df["detected"]).sum()) for v in ("forward", "mirror")},
        "capture_distance_m": None if not math.isfinite(capture) else capture,
        "blind_time_s": float(summary["phase_times_s"].get("blind_transit", 0.0)),
        "wall_s": wall, "cpu_s": time.process_time() - cpu0, "render_s_total": drone.render_s,
        "wall_per_sim": wall / max(result.t_end_sim_s or 1e-9, 1e-9),
        "fidelity": {"frames": params.fidelity.frames, "scale": params.fidelity.scale, "spp": params.fidelity.spp,
                     "control_hz": params.fidelity.control_hz, "blur": params.fidelity.blur,
                     "sensor": params.fidelity.sensor, "video": params.fidelity.video,
                     "latency_s": params.fidelity.latency_s},
        "h_final_m": getattr(controller, "h_final", None),
        "final_blind": any("final_blind" in e["text"] for e in summary["events"]),
    })
    if extra_summary:
        summary.update(extra_summary)
    write_parquet(df, out / "flight.parquet")
    write_toml(scene_record(scene), out / "scene.toml")
    write_toml(params.to_dict(), out / "flight_params.toml")
    if result.traceback:
        (out / "traceback.txt").write_text(result.traceback)
    write_json(summary, out / "summary.json")
    if plot:
        plot_flight(df, out / "flight_xyz.png", title=flight_title(params.controller.name, seed, summary))
    return summary


def _none_to_str(obj):
    if isinstance(obj, dict):
        return {k: _none_to_str(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_none_to_str(v) for v in obj]
    return "none" if obj is None else obj


def scene_record(scene) -> dict:
    """The scene as a TOML-writable dict (None as the schema's "none"; file paths made absolute)."""
    d = scene.to_dict()
    for sec, key in (("floor", "texture"), ("camera", "calibration")):
        v = d.get(sec, {}).get(key)
        if isinstance(v, str) and v and v not in ("none", "carpet", "concrete", "grass"):
            d[sec][key] = str(scene.resolve_path(v).resolve())
    return _none_to_str(d)


def write_toml(data: dict, path) -> None:
    import tomli_w

    atomic_write_bytes(path, tomli_w.dumps(_none_to_str(data)).encode())
