"""Reports from the result tables alone (``frames.parquet``, ``poses.parquet``, ``run.json``).

``write_report(dir)`` never renders: it re-aggregates the tables, writes the CSVs, plots and a
``README.md``, dispatching on the experiment's ``report`` kind (``detection``, ``table1``,
``pose_accuracy``, ``range``, ``coverage``, ``spp_convergence``). Units: the tables keep SI
(``distance_m``), the CSVs/plots print cm and degrees and say so in the column names.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from mirrorbench.bench import plots, scoring
from mirrorbench.errors import InputError

#: The paper's Table 1 (Cheng et al. 2024, Section 4.1): average frame rate of successful
#: recognition over 30 s, FPS, at 160..420 cm (camera 150 cm up, 25 cm marker on the floor).
PAPER_DISTANCES_CM = list(range(160, 421, 20))
PAPER_TABLE1 = {
    "OpenCV + CRA": [85.65, 85.59, 83.24, 82.96, 85.80, 85.60, 86.02, 86.02, 80.78, 75.44, 55.60, 44.29,
                     17.43, 7.36],
    "OpenCV": [74.82, 74.63, 73.88, 72.03, 68.44, 69.74, 72.94, 66.62, 62.29, 60.21, 45.56, 31.12,
               11.76, 2.02],
}
METHOD_ROWS = {"opencv+cra": "OpenCV + CRA", "opencv": "OpenCV", "opencv+cra_authors": "OpenCV + CRA (authors)",
               "cra": "CRA", "gt": "GT corners"}
#: Table 1 rows, in order (a run holds any subset).
TABLE1_DETECTORS = ("opencv+cra", "opencv", "opencv+cra_authors")
#: The camera's frame rate: the paper calls recognition "real time" above it.
CAMERA_FPS = 30.0


# ----------------------------------------------------------------------------- loading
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
    return info, frames, poses, dets


def point_summary(info, frames):
    """Per point x detector summary (scoring.aggregate_points) with the sweep values as columns."""
    import pandas as pd

    pts = scoring.aggregate_points(frames, ("point",))
    pdf = pd.DataFrame([{"point": i, **p} for i, p in enumerate(info["points"])])
    return pdf.merge(pts, on="point", how="right")


def _x_col(info):
    keys = info.get("sweep_keys") or []
    for k in ("rig.distance_m",):
        if k in keys:
            return k
    return keys[0] if keys else "point"


def _fmt(v, nd=2):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return f"{v:.{nd}f}"


def _sig(v, n=3):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return f"{v:.{n}g}"


def _md_table(header, rows):
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


# ----------------------------------------------------------------------------- dispatch
def write_report(out_dir) -> Path:
    """Regenerate every report file in ``out_dir`` from its tables; returns the README path."""
    info, frames, poses, dets = load_results(out_dir)
    out = Path(out_dir)
    kind = info["experiment"].get("report", "detection")
    pts = point_summary(info, frames)
    pts.to_csv(out / "points.csv", index=False, float_format="%.6g")
    writer = {"table1": _table1, "pose_accuracy": _pose_accuracy, "range": _range,
              "coverage": _coverage, "spp_convergence": _spp, "detection": _detection, "realism": _realism}[kind]
    text = writer(info, frames, poses, dets, pts, out)
    (out / "README.md").write_text(text)
    return out / "README.md"


def _effects(info) -> list[str]:
    """The sensor/link/motion effects of the run's base scene (run.json), [] for the clean render."""
    if "effects" in info:
        return list(info["effects"])
    sc = info.get("scene", {})
    out = []
    if sc.get("sensor", {}).get("enabled"):
        out.append("sensor")
    if sc.get("video", {}).get("codec", "none") != "none":
        out.append("video")
    if sc.get("sensor", {}).get("blur", {}).get("enabled"):
        out.append("motion")
    return out


def _effects_phrase(info) -> str:
    """E.g. 'the sensor/ISP model (auto exposure, shot + read noise), H.264 at 3 Mbit/s (GOP 30) and
    vibration motion blur (0.05 deg, 200 Hz)' for the run's base scene."""
    sc = info.get("scene", {})
    eff = _effects(info)
    parts = []
    if "sensor" in eff:
        se = sc["sensor"]
        parts.append(f"the sensor/ISP model ({se['exposure']} exposure, Poisson shot + {se['read_noise_e']:.1f} e- "
                     f"read noise, {se['adc_bits']}-bit ADC, {se['tone']} tone curve)")
    if "video" in eff:
        v = sc["video"]
        parts.append(f"H.264 at {v['bitrate_bps'] / 1e6:g} Mbit/s (GOP {v['gop_frames']}, {v['preset']})"
                     if v["codec"] == "h264" else f"JPEG at quality {v['jpeg_quality']}")
    if "motion" in eff:
        b = sc["sensor"]["blur"]
        parts.append(f"motion blur ({b['vibration_deg']:g} deg / {b['vibration_m'] * 1000:g} mm vibration at "
                     f"{b['vibration_hz']:g} Hz, {b['subframes']} sub-frames"
                     + (", rolling shutter" if b.get("rolling_shutter") else "") + ")")
    if not parts:
        return "no sensor, link or motion effect"
    return ", ".join(parts[:-1]) + (" and " if len(parts) > 1 else "") + parts[-1]


def _realism(info, frames, poses, dets, pts, out):
    from mirrorbench.bench.realism import write_realism

    return write_realism(info, frames, poses, dets, pts, out)


def _setup_lines(info):
    e = info["experiment"]
    sc = info["scene"]
    cam = sc["camera"]
    lines = [
        f"- Experiment `{info.get('experiment_file', e['name'])}`{' (**--quick**)' if info.get('quick') else ''}; "
        f"scene `{os.path.normpath(info.get('scene_file') or '')}`.",
        f"- Sweep: " + (", ".join(f"`{k}` = {sorted({p[k] for p in info['points']})}" for k in info["sweep_keys"])
                        if info["sweep_keys"] else "none") + ".",
        f"- {info['frames_per_point']} frames per point, {info['spp']} samples per pixel, seed {info['seed']}; "
        f"camera preset `{cam['preset']}` at scale {cam['scale']:g}; rig height {sc['rig']['height_m']*100:g} cm, "
        f"camera pitch {sc['mount']['pitch_deg']:g} deg down, mirror tilt {sc['mirror']['tilt_deg']:g} deg; "
        f"marker {sc['marker']['side_m']*100:g} cm; hover jitter {sc['motion']['jitter_position_m']*1000:g} mm / "
        f"{sc['motion']['jitter_angle_deg']:g} deg (1 sigma).",
        f"- Detectors: {', '.join(METHOD_ROWS.get(d, d) for d in e['detectors'])}; solvers: {', '.join(e['solvers'])} "
        f"(the first is timed in the processing loop).",
        f"- Machine: {info['machine']['platform']}, {info['machine']['cpu_count']} CPUs; "
        f"render {info['timing_s']['render']:.0f} s"
        f"{' (datasets reused from the cache)' if info['timing_s']['render'] < 1 else ''}, "
        f"evaluation {info['timing_s']['evaluate']:.0f} s; "
        f"versions {', '.join(f'{k} {v}' for k, v in info['versions'].items() if v)}.",
    ]
    ap = cam.get("aperture_radius_m")
    lines.append(f"- Image pipeline: {'pinhole' if ap == 0 else 'thin lens (' + ('preset aperture' if ap is None else f'aperture radius {ap * 1000:g} mm') + ')'}; "
                 + (_effects_phrase(info) if _effects(info) else "clean sRGB encoding (no sensor noise, lossless, no motion blur)")
                 + (" (**--clean**)" if info.get("clean") else "") + ".")
    ev = e.get("evaluate", {})
    if any(v for k, v in ev.items() if k != "dist_delta") or any(ev.get("dist_delta", [])):
        lines.append(f"- **Calibration-mismatch mode**: the evaluator's model is perturbed by {ev} "
                     "(renders use the true model).")
    return lines


def _rate_plots(pts, info, out, x_col, x_label, x_scale, reference_eff=None, reference_rate=None):
    files = []
    loc = "lower left" if reference_eff or reference_rate else "best"
    files.append(plots.rate_vs(pts, x_col, x_label, out / "detection_rate.png", x_scale=x_scale,
                               reference=reference_rate, ylim=(-0.03, 1.03), legend_loc=loc,
                               title="Detection rate (frames with a correct detection / visible frames), 95 % Wilson CI"))
    files.append(plots.rate_vs(pts, x_col, x_label, out / "effective_rate.png", y="effective_rate_fps",
                               y_label="effective recognition rate (successful detections / s)",
                               x_scale=x_scale, reference=reference_eff, ci=False, legend_loc=loc,
                               title="Effective recognition rate (this machine)"))
    return files


# ----------------------------------------------------------------------------- detection (generic)
def _detection(info, frames, poses, dets, pts, out):
    x = _x_col(info)
    _rate_plots(pts, info, out, x, x, 1.0)
    rows = [[r[x] if x in r else r["point"], METHOD_ROWS.get(r["detector"], r["detector"]), r["views"],
             _fmt(r["detection_rate"]), f"[{_fmt(r['rate_ci_lo'])}, {_fmt(r['rate_ci_hi'])}]",
             _fmt(r["fp_rate"]), _fmt(r["processing_fps"], 1), _fmt(r["effective_rate_fps"], 1)]
            for r in pts.to_dict("records")]
    return "\n".join([f"# {info['experiment']['name']}", "", *(_setup_lines(info)), "",
                      _md_table([x, "detector", "views", "detection rate", "95 % CI", "FP rate",
                                 "processing fps", "effective fps"], rows), "",
                      "![detection rate](detection_rate.png)", "", "![effective rate](effective_rate.png)", ""])


# ----------------------------------------------------------------------------- table 1
def _scene_from_info(info):
    from mirrorbench.config.scene import load_scene, scene_from_dict

    sf = info.get("scene_file")
    try:
        return scene_from_dict(info["scene"], sf or "<dict>")
    except Exception:
        return load_scene(sf)


def table1_geometry_search(scene, distances_m, pitches, tilts, heights):
    """For each (camera pitch, mirror tilt, height): which of ``distances_m`` put the whole flat
    marker inside some view (optics model only, no rendering). Returns a DataFrame with
    ``pitch_deg``, ``tilt_deg``, ``height_m``, ``frac_seen``, ``all_seen``, ``top_view`` (the mirror
    shows the marker somewhere on the floor ahead: the mirrored system still works), ``views`` (per
    distance: f forward, m mirror, b both, - none) and ``unseen_cm``."""
    import pandas as pd

    from mirrorbench.transforms import inv_T
    from mirrorbench.optics.mirror import points_in_views

    try:
        from mirrorbench.optics.coverage import marker_boundary_cam
    except ImportError:  # fall back to the corners alone
        marker_boundary_cam = None
    cam = scene.camera_model()
    side = scene.marker.side_m
    rows = []
    for h in heights:
        for p in pitches:
            for t in tilts:
                sc = scene.with_overrides({"mount.pitch_deg": float(p), "mirror.tilt_deg": float(t),
                                           "rig.height_m": float(h), "rig.distance_m": 0.0})
                mount = sc.camera_mount()
                geom = sc.mirror_model().geometry(mount)
                T_world_marker = sc.T_world_marker()
                T_world_cam0 = sc.T_world_body(mount.T_body_cam) @ mount.T_body_cam
                yaw = math.radians(sc.rig.yaw_deg)
                heading = np.array([math.cos(yaw), math.sin(yaw), 0.0])
                unseen, seen_by, top_view = [], [], False
                near = [0.2 + 0.2 * i for i in range(int(h / 0.2) + 2)]  # a top view looks down near the drone
                for k, d in enumerate(list(distances_m) + near):
                    T_world_cam = T_world_cam0.copy()
                    T_world_cam[:3, 3] -= float(d) * heading   # the rig moves back along the heading
                    T_cam_marker = inv_T(T_world_cam) @ T_world_marker
                    if marker_boundary_cam is not None:
                        P = marker_boundary_cam(T_cam_marker, side, 8)
                    else:
                        from mirrorbench.transforms import apply_T
                        P = apply_T(T_cam_marker, scene.marker_model().corners("outer"))
                    with np.errstate(invalid="ignore", divide="ignore"):
                        v = points_in_views(cam, geom, P)
                    f, m = bool(v["forward"]["visible"].all()), bool(v["mirror"]["visible"].all())
                    top_view |= m
                    if k >= len(distances_m):
                        continue
                    if not (f or m):
                        unseen.append(round(d * 100))
                    seen_by.append("b" if f and m else "f" if f else "m" if m else "-")
                rows.append({"pitch_deg": p, "tilt_deg": t, "height_m": h,
                             "frac_seen": 1 - len(unseen) / len(distances_m), "all_seen": not unseen,
                             "top_view": top_view, "views": "".join(seen_by),
                             "unseen_cm": " ".join(str(u) for u in unseen)})
    return pd.DataFrame(rows)


def _table1(info, frames, poses, dets, pts, out):
    import pandas as pd

    x = "rig.distance_m"
    if x not in pts.columns:
        raise InputError("a table1 report needs a sweep over rig.distance_m")
    pts = pts.copy()
    pts["distance_cm"] = (pts[x] * 100).round().astype(int)
    dist_cm = sorted(pts["distance_cm"].unique())
    cols = [f"{d} cm" for d in dist_cm]

    def layout(value):
        rows = []
        for det in [d for d in TABLE1_DETECTORS if d in set(pts["detector"])]:
            g = pts[pts["detector"] == det].set_index("distance_cm")
            rows.append({"method": METHOD_ROWS.get(det, det),
                         **{f"{d} cm": (np.nan if g.loc[d, "blind"] else g.loc[d, value]) for d in dist_cm}})
        return pd.DataFrame(rows, columns=["method"] + cols)

    eff = layout("effective_rate_fps")
    rate = layout("detection_rate")
    if "found_corner_rmse_px" in frames.columns:
        v = frames.loc[frames["found"] & frames["detector"].isin(["opencv", "opencv+cra"]), "found_corner_rmse_px"]
        info["_frames"] = float(v.median()) if len(v) else None
    eff.to_csv(out / "table1.csv", index=False, float_format="%.2f")
    rate.to_csv(out / "table1_detection_rate.csv", index=False, float_format="%.3f")

    # Views per distance (ground truth) and the optics-model view of the marker centre.
    scene = _scene_from_info(info)
    try:
        from mirrorbench.optics.coverage import scene_coverage

        cov = scene_coverage(scene)
    except ImportError:
        cov = None
    first = pts.drop_duplicates("distance_cm").set_index("distance_cm")
    views = pd.DataFrame({
        "distance_cm": dist_cm,
        "views_gt": [first.loc[d, "views"] for d in dist_cm],
        "blind": [bool(pts[pts["distance_cm"] == d]["blind"].all()) for d in dist_cm],
        "n_visible_frames": [int(first.loc[d, "n_visible"]) for d in dist_cm],
        "n_frames": [int(first.loc[d, "n_frames"]) for d in dist_cm],
        "centre_view_model": [cov.view_at(d / 100) if cov else "" for d in dist_cm],
        **{f"seen_in_{det}": [pts[(pts.distance_cm == d) & (pts.detector == det)]["seen_in"].iloc[0]
                              for d in dist_cm] for det in pts["detector"].unique()},
    })
    views.to_csv(out / "table1_views.csv", index=False)

    # Geometry search: where is the paper's Table 1 geometrically possible?
    an = info["experiment"]["analysis"]
    paper_d = [d / 100 for d in PAPER_DISTANCES_CM]
    grid = table1_geometry_search(scene, paper_d, an["search_pitch_deg"], an["search_tilt_deg"],
                                  an["search_height_m"])
    grid.to_csv(out / "geometry_search.csv", index=False)
    nominal = {"height_m": scene.rig.height_m, "pitch_deg": scene.mount.pitch_deg,
               "tilt_deg": scene.mirror.tilt_deg}
    if not np.isclose(grid["height_m"], nominal["height_m"]).any():
        extra = table1_geometry_search(scene, paper_d, an["search_pitch_deg"], an["search_tilt_deg"],
                                       [nominal["height_m"]])
        grid = pd.concat([grid, extra])
    plots.geometry_search(grid, PAPER_DISTANCES_CM, out / "geometry_search.png", nominal)
    nom = table1_geometry_search(scene, paper_d, [nominal["pitch_deg"]], [nominal["tilt_deg"]],
                                 [nominal["height_m"]]).iloc[0]

    # Plots with the paper as a reference series.
    ref_eff = {f"paper: {k}": (PAPER_DISTANCES_CM, v) for k, v in PAPER_TABLE1.items()}
    top = max(max(v) for v in PAPER_TABLE1.values())
    ref_rate = {f"paper: {k} fps / {top:g} (its best; shape only)": (PAPER_DISTANCES_CM, [x / top for x in v])
                for k, v in PAPER_TABLE1.items()}
    _rate_plots(pts, info, out, "distance_cm", "horizontal distance camera -> marker centre (cm)", 1.0,
                reference_eff=ref_eff, reference_rate=ref_rate)
    return _table1_readme(info, pts, eff, rate, views, grid, nominal, nom, cov, dist_cm, frames)


def _side_px(frames, d_cm) -> float:
    """Median outer-marker side (px) in view at a distance (cm)."""
    f = frames[(frames["marker"] == "outer") & frames["in_view"] & ((frames["rig.distance_m"] * 100).round() == d_cm)]
    return float(f["side_px"].median()) if len(f) else math.nan


def _table1_readme(info, pts, eff, rate, views, grid, nominal, nom, cov, dist_cm, frames=None):
    L = ["# Table 1 reproduction: marker recognition vs distance", ""]
    L += ["## Setup", "",
          "The paper (Cheng et al., *Sensors* 2024, 24, 6889, Section 4.1) fixes the Tello on a tripod with "
          "its camera 150 cm above the floor, lays the 25 cm nested marker flat on the floor and steps the "
          "horizontal distance from 160 cm to 420 cm every 20 cm, reporting the *average frame rate of "
          "successful recognition* over 30 s for OpenCV ArUco alone and OpenCV fused with the contour "
          "recognition algorithm (CRA). We render that rig with Mitsuba (the Tello intrinsics and distortion, "
          "thin lens, the 30 deg mirror as real geometry) and score each frame against exact ground truth.", ""]
    L += _setup_lines(info) + [""]
    L += ["A frame is a *success* when at least one marker (outer or inner) is detected with all four corners "
          "within max(2 px, 5 % of the marker side) of the ground truth in the right view. The *detection "
          "rate* is successes / frames in which the ground truth puts the whole marker inside some view "
          "(95 % Wilson interval); the *effective recognition rate* (`table1.csv`) is successes per second of "
          "processing (CPU time of the detector + the first solver, one frame at a time, on this machine: CPU "
          "rather than wall time because other jobs share the machine; `proc_wall_s` in `frames.parquet` has the "
          "wall time), the paper's metric. "
          "Distances where no view sees the marker are **flagged as blind** (empty cells), not scored as misses.",
          ""]
    # Results table
    L += ["## Results", ""]
    hdr = ["distance"] + [f"{d} cm" for d in dist_cm]
    rows = [["views (ground truth)"] + [("**blind**" if b else v) for v, b in zip(views["views_gt"], views["blind"])]]
    if cov is not None:
        rows.append(["view of the centre (model)"] + list(views["centre_view_model"]))
    found = None
    if "found_rate" in pts.columns:
        found = rate.copy()
        for r_i, det in enumerate([d for d in TABLE1_DETECTORS if d in set(pts["detector"])]):
            g = pts[pts["detector"] == det].set_index("distance_cm")
            for d in dist_cm:
                found.loc[r_i, f"{d} cm"] = np.nan if g.loc[d, "blind"] else g.loc[d, "found_rate"]
    for df, what, nd in ((eff, "effective rate (fps)", 1), (rate, "detection rate", 2),
                         *(((found, "found rate (loose)", 2),) if found is not None else ())):
        for r in df.to_dict("records"):
            rows.append([f"{r['method']}: {what}"] + [_fmt(r[c], nd) if isinstance(r[c], float) else r[c]
                                                     for c in hdr[1:]])
    for k, v in PAPER_TABLE1.items():
        pv = dict(zip(PAPER_DISTANCES_CM, v))
        rows.append([f"paper, {k} (fps)"] + [_fmt(pv.get(d, math.nan), 1) for d in dist_cm])
    L += [_md_table(hdr, rows), ""]
    L += ["![detection rate](detection_rate.png)", "", "![effective rate](effective_rate.png)", ""]
    L += ["Files: `table1.csv` (effective recognition rate, frames/s), `table1_detection_rate.csv` (rates in "
          "[0, 1]), `table1_views.csv` (which view saw the marker, blind flags), `points.csv` (every statistic "
          "with its CI), `frames.parquet` / `detections.parquet` / `poses.parquet` (per frame), "
          "`geometry_search.csv`.", ""]

    # Comparison
    L += ["## Comparison with the paper", ""]
    blind_cm = [d for d, b in zip(views["distance_cm"], views["blind"]) if b]
    part = [d for d, n, t, b in zip(views["distance_cm"], views["n_visible_frames"], views["n_frames"], views["blind"])
            if not b and n < t]
    if cov is not None and cov.blind_spot_m:
        a, b = cov.blind_spot_m
        L.append(f"- **Blind spot.** With the configured geometry (camera {nominal['height_m']*100:g} cm up, pitched "
                 f"{nominal['pitch_deg']:g} deg down, mirror at {nominal['tilt_deg']:g} deg) the optics model puts "
                 f"the floor from {a*100:.0f} cm to {b*100:.0f} cm in neither view (the top view ends, the "
                 "forward view has not begun).")
    if blind_cm:
        L.append(f"- The ground truth confirms it: at {', '.join(f'{d} cm' for d in blind_cm)} no view contains "
                 "the whole marker in any frame, so nothing can be recognised there, whatever the detector. The "
                 "paper reports > 70 fps at these distances, so its rig cannot have had this geometry.")
    if part:
        L.append(f"- Partly visible (some frames only, the marker straddling an image or view edge): "
                 f"{', '.join(f'{d} cm' for d in part)}.")
    if nom["all_seen"]:
        L.append("- The nominal geometry sees the marker at every paper distance.")
    else:
        L.append(f"- Over the paper's 14 distances the nominal geometry sees the whole marker at "
                 f"{nom['frac_seen']*14:.0f}; unseen: {nom['unseen_cm']} cm.")
    ok = grid[grid["all_seen"] & grid["top_view"]]
    degenerate = grid[grid["all_seen"] & ~grid["top_view"]]
    if len(ok):
        at_h = ok[np.isclose(ok["height_m"], nominal["height_m"])]
        show = (at_h if len(at_h) else ok).copy()
        show["dev"] = (show["pitch_deg"] - nominal["pitch_deg"]).abs() + (show["tilt_deg"] - nominal["tilt_deg"]).abs()
        show = show.sort_values(["dev", "pitch_deg"]).head(6)
        L.append("- **Where Table 1 is geometrically possible** (every 160-420 cm distance puts the whole marker in "
                 "some view AND the mirror still gives a top view; optics model, `geometry_search.csv`, "
                 "`geometry_search.png`; views per distance 160..420 cm: f forward, m top, b both): " +
                 "; ".join(f"pitch {r.pitch_deg:g} deg, mirror {r.tilt_deg:g} deg, height {r.height_m*100:g} cm "
                           f"(`{r.views}`)" for r in show.itertuples()) + ".")
        if not len(at_h):
            L.append(f"  No searched (pitch, tilt) works at {nominal['height_m']*100:g} cm; the ones above need "
                     "another height.")
    else:
        L.append("- No searched combination of pitch, mirror tilt and height (with a working top view) sees the "
                 "marker at all 14 distances.")
    if len(degenerate):
        L.append(f"- {len(degenerate)} searched combinations see all 14 distances only because the camera pitches at "
                 "least as steeply as the mirror is tilted, so the mirror shows no floor at all (no top view): not the paper's "
                 "system, excluded above.")
    L.append("")
    L.append("![geometry search](geometry_search.png)")
    L.append("")

    # Rates where visible
    vis = pts[~pts["blind"]]
    for det in TABLE1_DETECTORS:
        g = vis[vis.detector == det]
        if len(g):
            L.append(f"- {METHOD_ROWS[det]}: where the marker is visible, mean detection rate "
                     f"{g['detection_rate'].mean():.2f} (range {g['detection_rate'].min():.2f}-"
                     f"{g['detection_rate'].max():.2f}); processing {g['processing_fps'].median():.1f} fps median; "
                     f"effective {g['effective_rate_fps'].mean():.1f} fps mean.")
    if "found_rate" in vis.columns and len(vis):
        gap = vis["found_rate"] - vis["detection_rate"]
        if gap.max() > 0:
            fr = info.get("_frames")
            L.append(f"- **Located but imprecise.** With the loose criterion (all corners within "
                     f"{scoring.FOUND_REL_TOL:.0%} of the side, the marker merely *found*, closer to what the paper "
                     f"could count without ground truth) the rate is {vis['found_rate'].mean():.2f} on average vs "
                     f"{vis['detection_rate'].mean():.2f} strict, up to {gap.max():.2f} more at one distance: those "
                     "frames decode the marker but put a corner further than max(2 px, 5 % of the side) from the "
                     "truth." + (f" Median corner RMSE of found detections: {fr:.2f} px." if fr else ""))
    a = vis[vis.detector == "opencv+cra"].set_index("distance_cm")
    b = vis[vis.detector == "opencv"].set_index("distance_cm")
    common = sorted(set(a.index) & set(b.index))
    if common:
        gain = float(np.mean([a.loc[d, "effective_rate_fps"] - b.loc[d, "effective_rate_fps"] for d in common]))
        rgain = float(np.mean([a.loc[d, "detection_rate"] - b.loc[d, "detection_rate"] for d in common]))
        pa = dict(zip(PAPER_DISTANCES_CM, PAPER_TABLE1["OpenCV + CRA"]))
        pb = dict(zip(PAPER_DISTANCES_CM, PAPER_TABLE1["OpenCV"]))
        pgain = float(np.mean([pa[d] - pb[d] for d in common if d in pa])) if any(d in pa for d in common) else math.nan
        rec = int(sum(a.loc[d, "n_success"] - b.loc[d, "n_success"] for d in common))
        n_vis = int(sum(a.loc[d, "n_visible"] for d in common))
        L.append(f"- **CRA's gain.** Over the visible distances CRA adds {rgain:+.2f} to the detection rate "
                 f"({rec:+d} successful frames of {n_vis}) and {gain:+.1f} fps to the effective rate (paper, same "
                 f"distances: {pgain:+.1f} fps; over all its distances +12.55 fps). " + (
                     ("CRA runs only when OpenCV returns nothing, and here most of OpenCV's misses are decoded markers "
                      "whose corners fall outside the tolerance (found rate "
                      f"{b['found_rate'].mean():.2f} vs strict {b['detection_rate'].mean():.2f}), which CRA does not "
                      "revisit" if "found_rate" in b.columns and b["found_rate"].mean() - b["detection_rate"].mean()
                      >= 0.5 * (1 - b["detection_rate"].mean()) > 0 else
                      "CRA runs only when OpenCV returns nothing, and on these renders that is rare where the whole "
                      "marker is in view, so there is little for CRA to recover") if rec <= max(1, 0.05 * n_vis) else
                     "CRA recovers frames OpenCV misses, as in the paper") +
                 "; the effective-rate difference also carries CRA's extra cost per frame "
                 f"({1000 * (a['time_per_frame_s'].mean() - b['time_per_frame_s'].mean()):+.1f} ms on this machine).")
        far = [d for d in common if d >= 380]
        if far:
            low = min(min(b.loc[d, "detection_rate"], a.loc[d, "detection_rate"]) for d in far)
            L.append("- **Far end.** The paper's rate collapses at 400-420 cm (it blames blur, depth of field and the "
                     "grazing angle). Ours there: " + ", ".join(
                         f"{d} cm: OpenCV {b.loc[d, 'detection_rate']:.2f}, +CRA {a.loc[d, 'detection_rate']:.2f}"
                         for d in far) + " (detection rate)" + (
                         (": no collapse. The renders have the thin-lens defocus and the grazing angle, so what is "
                          "missing is the real stream's degradation (H.264 at a few Mbit/s, sensor noise, motion)."
                          if not _effects(info) else
                          ": no collapse, even with " + _effects_phrase(info) + " modelled.")
                         if low >= 0.5 else
                         (". Ours drops there too, from geometry, defocus and the grazing angle alone (the marker is "
                          if not _effects(info) else
                          ". Ours drops there too, from geometry, defocus and the grazing angle together with "
                          "the sensor, link and motion effects (the marker is ") +
                         f"{_side_px(frames, far[-1]):.0f} px on a side at {far[-1]} cm, its depth foreshortened by "
                         f"{nominal['height_m'] / math.hypot(nominal['height_m'], far[-1] / 100):.2f})" + (
                             ", but less steeply than the paper's (its fps relative to its best: " + ", ".join(
                                 f"{d} cm {pb[d] / max(pb.values()):.2f}/{pa[d] / max(pa.values()):.2f}"
                                 for d in far if d in pa) + " for OpenCV/+CRA)" + (
                                 ": the real stream's H.264, sensor noise and motion, absent from these renders, "
                                 "plausibly make the rest." if not _effects(info) else
                                 ", with " + _effects_phrase(info) + " modelled.")
                             if all(d in pa and min(a.loc[d, 'detection_rate'], b.loc[d, 'detection_rate'])
                                    > pb[d] / max(pb.values()) for d in far) else
                             (", and more steeply than the paper's (its fps relative to its best: " + ", ".join(
                                 f"{d} cm {pb[d] / max(pb.values()):.2f}/{pa[d] / max(pa.values()):.2f}"
                                 for d in far if d in pa) + " for OpenCV/+CRA): the drop-off starts nearer than "
                              "the paper's; `reports/realism/` shows which effect pulls it in.")
                             if _effects(info) and all(
                                 d in pa and max(a.loc[d, 'detection_rate'], b.loc[d, 'detection_rate'])
                                 < pb[d] / max(pb.values()) for d in far) else ".")))
    L += ["- **Why the frame rates differ in scale.** The paper's numbers are successful recognitions per "
          "second of *its* processing loop on *its* PC (not stated which) while streaming from the Tello; "
          "ours time the same work (detector + pose) per rendered frame on this machine "
          f"({info['machine']['cpu_count']} CPUs, shared with other jobs). Absolute fps therefore measure our "
          "machine; the comparable quantities are the detection rate (a property of the images and the "
          "detector) and the ratio between the two methods. The paper's rates above the camera's 30 fps also "
          "show that it counted processing throughput, not camera frames.",
          ("- **What the renders lack.** No H.264 artefacts or sensor noise unless the scene enables the "
           "sensor pipeline, no motion: detection on these frames is an upper bound for the real stream."
           if not _effects(info) else
           "- **Image pipeline.** These frames went through " + _effects_phrase(info) + " (the realistic "
           "default; `reports/realism/` shows what each effect does on its own). The clean render is one flag "
           "away: `mirrorbench run experiments/table1.toml --clean` (writes `reports/table1_clean/`)."), ""]
    L += ["Regenerate this report from the tables alone with `mirrorbench report reports/table1` (no "
          "rendering); rerun with `make table1` (cached datasets are reused).", ""]
    return "\n".join(L)


# ----------------------------------------------------------------------------- pose accuracy
def pose_summary(info, poses):
    """Per point x detector x view x solver: n and median / p25 / p75 / p90 of each pose error."""
    import pandas as pd

    if poses.empty:
        return pd.DataFrame()
    pdf = pd.DataFrame([{"point": i, **p} for i, p in enumerate(info["points"])])
    keys = [c for c in pdf.columns if c != "point"]
    poses = poses.drop(columns=[c for c in keys if c in poses.columns]).merge(pdf, on="point")
    metrics = ["err_t_cm", "err_rot_deg", "err_t_body_cm", "err_rot_body_deg"]
    rows = []
    for kv, g in poses.groupby(["point", "detector", "view", "solver"], sort=False):
        rec = dict(zip(["point", "detector", "view", "solver"], kv))
        rec.update({k: g[k].iloc[0] for k in keys})
        rec["n"] = int(g["err_t_cm"].notna().sum())
        rec["distance_m_mean"] = float(g["distance_m"].mean())
        for m in metrics:
            v = g[m].dropna()
            for q, name in ((50, "median"), (25, "p25"), (75, "p75"), (90, "p90")):
                rec[f"{m}_{name}"] = float(np.percentile(v, q)) if len(v) else math.nan
        rec["flip_rate"] = float(g["flip"].mean()) if len(g) else math.nan
        rec["ambiguous_rate"] = float(g["ambiguous"].mean()) if len(g) else math.nan
        rec["solve_time_ms_median"] = float(g["solve_time_s"].median() * 1000)
        rows.append(rec)
    return pd.DataFrame(rows)


def _pose_accuracy(info, frames, poses, dets, pts, out):
    x = _x_col(info)
    summ = pose_summary(info, poses)
    L = [f"# Pose accuracy: {info['experiment']['name']}", "", "## Setup", ""] + _setup_lines(info) + [""]
    L += ["Each correct detection is solved by every solver; errors are against the exact ground truth of the "
          "REAL marker in the REAL camera (mirror-view detections go through the mirror virtual->real "
          "conversion). `err_t_cm`: translation error (cm); `err_rot_deg`: rotation error (deg); `*_body_*`: "
          "the same in the body frame (with the evaluator's camera->body extrinsic); a *flip* is a rotation "
          f"error above {scoring.FLIP_ROT_DEG:g} deg (planar ambiguity). The `gt` detector feeds the exact "
          "corner pixels: its error is the solver + model (mirror conversion, calibration) part alone; the "
          "difference to a real detector is the detection part.", ""]
    if summ.empty:
        L += ["No correct detection: no pose to score.", ""]
        return "\n".join(L)
    summ.to_csv(out / "pose_summary.csv", index=False, float_format="%.6g")
    xs = 100.0 if x == "rig.distance_m" else 1.0
    xl = "horizontal distance (cm)" if x == "rig.distance_m" else x
    for det in summ["detector"].unique():
        s = summ[summ.detector == det]
        for metric, yl in (("err_t_cm", "translation error (cm)"), ("err_rot_deg", "rotation error (deg)")):
            f = f"pose_{metric}_{det.replace('+', '_')}.png"
            plots.pose_error_vs(s, x if x in s.columns else "point", xl, out / f, metric, yl, xs,
                                title=f"{METHOD_ROWS.get(det, det)} corners: median, 25-75 % band")
            L += [f"![{metric} {det}]({f})", ""]
    L += ["## Median errors by view and solver", ""]
    for det in summ["detector"].unique():
        s = summ[summ.detector == det]
        agg = s.groupby(["view", "solver"]).agg(n=("n", "sum"), t=("err_t_cm_median", "median"),
                                                 r=("err_rot_deg_median", "median"),
                                                 tb=("err_t_body_cm_median", "median"),
                                                 flips=("flip_rate", "mean"),
                                                 ms=("solve_time_ms_median", "median")).reset_index()
        L += [f"### {METHOD_ROWS.get(det, det)}", "",
              _md_table(["view", "solver", "n", "median err_t (cm)", "median err_rot (deg)",
                         "median body err_t (cm)", "flip rate", "solve (ms)"],
                        [[r.view, r.solver, r.n, _sig(r.t), _sig(r.r), _sig(r.tb), _fmt(r.flips, 2),
                          _sig(r.ms)] for r in agg.itertuples()]), ""]
    gt = summ[(summ.detector == "gt") & (summ.view == "mirror")]
    if len(gt):
        per = gt.groupby("solver").agg(t=("err_t_cm_p90", "max"), r=("err_rot_deg_p90", "max")).reset_index()
        L += ["## The mirror conversion", "",
              "With exact corners, the top-view pose (the virtual marker solved, then reflected to the real one; "
              "`householder`: D T G with the mirror's reflection, `@paper`: the paper's virtual camera, Eqs. 1-10) "
              "carries only the conversion's own error plus the solver's numerical error (and, in mismatch mode, "
              "the calibration error). Worst 90th percentile over distances: " +
              "; ".join(f"{r.solver}{'' if '@' in r.solver else ' (householder)'}: {r.t:.3g} cm, {r.r:.3g} deg"
                        for r in per.itertuples()) + ".", ""]
    dets_real = [d for d in summ["detector"].unique() if d != "gt"]
    if "gt" in set(summ["detector"]) and dets_real:
        prim = info["experiment"]["solvers"][0]
        rows = []
        for det in dets_real:
            for view in ("forward", "mirror"):
                g0 = summ[(summ.detector == "gt") & (summ.view == view) & (summ.solver == prim)]
                g1 = summ[(summ.detector == det) & (summ.view == view) & (summ.solver == prim)]
                if len(g0) and len(g1):
                    t0, t1 = g0["err_t_cm_median"].median(), g1["err_t_cm_median"].median()
                    r0, r1 = g0["err_rot_deg_median"].median(), g1["err_rot_deg_median"].median()
                    rows.append([METHOD_ROWS.get(det, det), view, _sig(t0), _sig(t1), _sig(r0), _sig(r1)])
        if rows:
            L += ["## Calibration vs detection", "",
                  f"Median over distances of the per-distance median error ({prim}): with exact corners (`gt`: "
                  "solver + model/calibration only) and with the detector's corners (everything). "
                  + ("The evaluator's model is exact here, so the `gt` column is numerical noise."
                     if not _mismatch(info) else "The evaluator's model is perturbed (see Setup): the `gt` column "
                     "is the calibration part of the error."), "",
                  _md_table(["detector", "view", "err_t gt (cm)", "err_t detector (cm)", "err_rot gt (deg)",
                             "err_rot detector (deg)"], rows), ""]
    L += ["Files: `pose_summary.csv`, `poses.parquet` (one row per detection x solver), `points.csv`.", ""]
    return "\n".join(L)


def _mismatch(info) -> bool:
    ev = info["experiment"].get("evaluate", {})
    return any(v for k, v in ev.items() if k != "dist_delta") or any(ev.get("dist_delta", []))


# ----------------------------------------------------------------------------- range
def max_range(pts, x_col="rig.distance_m", group_cols=("marker.side_m", "detector"), threshold=0.5,
              rate_col="detection_rate"):
    """Largest recognised distance per group: the transition between the last distance whose
    detection rate reaches ``threshold`` (before the first failure beyond it) and the next one.
    Returns rows with ``max_distance_m`` (midpoint), ``uncertainty_m`` (half the gap), the last
    good and the first failed distance."""
    import pandas as pd

    rows = []
    group_cols = [c for c in group_cols if c in pts.columns]
    for kv, g in pts.groupby(group_cols, sort=False):
        kv = kv if isinstance(kv, tuple) else (kv,)
        g = g.sort_values(x_col)
        d = g[x_col].to_numpy(float)
        rate = g[rate_col].to_numpy(float)
        ok = rate >= threshold
        any_det = d[rate > 0]
        last_good, first_fail = math.nan, math.nan
        for i in range(len(d)):
            if ok[i]:
                last_good = d[i]
            elif math.isfinite(last_good):
                first_fail = d[i]
                break
        if math.isfinite(last_good) and math.isfinite(first_fail):
            est, unc = (last_good + first_fail) / 2, (first_fail - last_good) / 2
        else:
            est, unc = last_good, math.nan
        rows.append({**dict(zip(group_cols, kv)), "last_recognised_m": last_good, "first_failed_m": first_fail,
                     "max_distance_m": est, "uncertainty_m": unc,
                     "farthest_any_detection_m": float(any_det.max()) if len(any_det) else math.nan})
    return pd.DataFrame(rows)


def _range(info, frames, poses, dets, pts, out):
    import pandas as pd

    thr = info["experiment"]["analysis"]["success_threshold"]
    x = "rig.distance_m"
    rng = max_range(pts, x, ("marker.side_m", "detector"), thr)
    if "found_rate" in pts.columns:
        loose = max_range(pts, x, ("marker.side_m", "detector"), thr, rate_col="found_rate")
        keys = [c for c in ("marker.side_m", "detector") if c in rng.columns]
        rng = rng.merge(loose[keys + ["max_distance_m", "uncertainty_m"]].rename(
            columns={"max_distance_m": "max_distance_found_m", "uncertainty_m": "uncertainty_found_m"}), on=keys)
    rng.to_csv(out / "range.csv", index=False, float_format="%.4g")
    L = ["# Range study: maximum recognition distance", "", "## Setup", ""] + _setup_lines(info) + [""]
    L += ["The marker stands upright (perpendicular to the optical axis, facing the drone) and the distance is "
          f"stepped out; a distance counts as recognised when the detection rate is at least {thr:g}. The "
          "maximum distance is the midpoint between the last recognised distance and the first failure beyond "
          "it, +/- half that gap (the sweep step). Paper (25 cm marker): 9 +/- 1 m OpenCV, 11 +/- 1 m with CRA.", ""]
    def val(r, m="max_distance_m", u="uncertainty_m"):
        if math.isfinite(r.get(u, math.nan)):
            return f"{r[m]:.1f} +/- {r[u]:.1f} m"
        return f"> {r['last_recognised_m']:.1f} m (never failed)" if math.isfinite(r[m]) else "never recognised"

    rows = []
    for r in rng.to_dict("records"):
        side = r.get("marker.side_m", math.nan)
        rows.append([f"{side*100:g} cm" if math.isfinite(side) else "-", METHOD_ROWS.get(r["detector"], r["detector"]),
                     val(r), val(r, "max_distance_found_m", "uncertainty_found_m") if "max_distance_found_m" in r else "–",
                     _fmt(r["farthest_any_detection_m"], 0)])
    L += [_md_table(["marker", "detector", "max. distance (strict corners)", "max. distance (found, loose)",
                     "farthest single detection (m)"], rows), ""]
    g25 = rng[np.isclose(rng.get("marker.side_m", pd.Series(dtype=float)), 0.25)] if "marker.side_m" in rng else rng
    if len(g25) == 2:
        a = g25.set_index("detector")
        if {"opencv", "opencv+cra"} <= set(a.index):
            same = np.isclose(a.loc["opencv", "max_distance_m"], a.loc["opencv+cra", "max_distance_m"], equal_nan=True)
            L += [f"For the 25 cm marker: OpenCV {val(a.loc['opencv'].to_dict())} (paper 9 +/- 1 m), OpenCV + CRA "
                  f"{val(a.loc['opencv+cra'].to_dict())} (paper 11 +/- 1 m). " + (
                      "CRA does not extend the range here, which is consistent with the paper's own CRA filter: its "
                      "perimeter floor of 100 px (at 960 px width) is a 25 px square, and a 25 cm marker shrinks to "
                      f"that at 917 px x 0.25 m / 25 px = {917 * 0.25 / 25:.1f} m (a contour that includes the white "
                      "quiet zone is 14 % larger: about 10.5 m) -- so CRA cannot take over where OpenCV stops." if same else ""),
                  ""]
    for side, g in (pts.groupby("marker.side_m") if "marker.side_m" in pts.columns else [(None, pts)]):
        f = f"range_rate_{int(round(side*1000)) if side else 0}mm.png"
        plots.rate_vs(g, x, "distance camera -> marker (m)", out / f, ylim=(-0.03, 1.03),
                      title=f"Detection rate vs distance, {side*100:g} cm marker" if side else "")
        L += [f"![range {side}]({f})", ""]
    L += ["Files: `range.csv`, `points.csv`, `frames.parquet`.", ""]
    return "\n".join(L)


# ----------------------------------------------------------------------------- coverage
def _coverage(info, frames, poses, dets, pts, out):
    import pandas as pd

    from mirrorbench.optics import coverage as cov_mod

    scene = _scene_from_info(info)
    heights = info["experiment"]["analysis"]["coverage_heights_m"]
    rows = []
    for h in heights:
        c = cov_mod.scene_coverage(scene, height_m=float(h))
        bs = c.blind_spot_m
        rows.append({"height_m": h,
                     "mirror_intervals_m": " ".join(f"[{a:.3f},{b:.3f}]" for a, b in c.mirror),
                     "forward_intervals_m": " ".join(f"[{a:.3f},{b:.3g}]" for a, b in c.forward),
                     "blind_near_m": bs[0] if bs else math.nan, "blind_far_m": bs[1] if bs else math.nan})
    cdf = pd.DataFrame(rows)
    cdf.to_csv(out / "coverage.csv", index=False, float_format="%.4f")
    cov_mod.plot_coverage(scene.camera_model(), scene.camera_mount(), scene.mirror_model(), heights_m=heights,
                          pitch_deg=scene.rig.pitch_deg, max_distance_m=8.0, path=out / "coverage.png")
    # Cross-check at the rendered points: model view of the centre vs GT vs detection.
    check = []
    for r in pts.drop_duplicates("point").to_dict("records"):
        h = r.get("rig.height_m", scene.rig.height_m)
        d = r.get("rig.distance_m", scene.rig.distance_m)
        c = cov_mod.scene_coverage(scene, height_m=float(h))
        seen = {det: pts[(pts.point == r["point"]) & (pts.detector == det)]["seen_in"].iloc[0]
                for det in pts["detector"].unique()}
        check.append({"height_m": h, "distance_m": d, "model_view_of_centre": c.view_at(float(d)),
                      "gt_views_whole_marker": r["views"], **{f"detected_in_{k}": v for k, v in seen.items()}})
    chk = pd.DataFrame(check)
    chk.to_csv(out / "coverage_check.csv", index=False)
    L = ["# Coverage: what each view sees, and the blind spot", "", "## Setup", ""] + _setup_lines(info) + [""]
    L += ["The optics model (chief rays through the calibrated camera, the mirror's reflection and its rectangle; "
          "`mirrorbench.optics.coverage`) gives, per camera height, the floor intervals along the heading seen by "
          "the top (mirror) view and the forward view; the gap between them is the blind spot. Distances are "
          "horizontal, from the point below the lens.", "",
          "![coverage](coverage.png)", "",
          _md_table(["height (m)", "top view (m)", "forward view (m)", "blind spot (m)"],
                    [[f"{r.height_m:g}", r.mirror_intervals_m, r.forward_intervals_m,
                      f"{_fmt(r.blind_near_m)}-{_fmt(r.blind_far_m)}"] for r in cdf.itertuples()]), "",
          *([f"The blind spot grows with height, both its ends roughly in proportion: "
             f"{_fmt(cdf.blind_near_m.iloc[0])}-{_fmt(cdf.blind_far_m.iloc[0])} m at {cdf.height_m.iloc[0]:g} m, "
             f"{_fmt(cdf.blind_near_m.iloc[-1])}-{_fmt(cdf.blind_far_m.iloc[-1])} m at {cdf.height_m.iloc[-1]:g} m "
             f"(width {cdf.blind_far_m.iloc[0] - cdf.blind_near_m.iloc[0]:.2f} m -> "
             f"{cdf.blind_far_m.iloc[-1] - cdf.blind_near_m.iloc[-1]:.2f} m): a drone approaching a marker loses it "
             "between the forward and the top view over that stretch (the paper's Figure 15b).", ""]
            if cdf.blind_near_m.notna().iloc[[0, -1]].all() else []),
          "## Cross-check by rendering", "",
          "At each rendered point: the model's view of the marker centre, the views in which the ground truth "
          "has the WHOLE marker, and where each detector found it.", "",
          _md_table(list(chk.columns), [[_fmt(v, 2) if isinstance(v, float) else v for v in r]
                                        for r in chk.itertuples(index=False)]), ""]
    agree = sum(1 for r in check if (r["model_view_of_centre"] == "none") == (r["gt_views_whole_marker"] == "blind"))
    L += [f"Model and ground truth agree on blind vs seen at {agree} of {len(check)} points (the model tests the "
          "centre point, the ground truth the whole marker, so they can differ at an interval's edge).", ""]
    return "\n".join(L)


# ----------------------------------------------------------------------------- spp convergence
def _mean_ci(v):
    v = np.asarray(v, float)
    v = v[np.isfinite(v)]
    if len(v) < 2:
        return (float(v.mean()) if len(v) else math.nan, math.nan, math.nan)
    from scipy import stats

    m = float(v.mean())
    h = float(stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / math.sqrt(len(v)))
    return m, m - h, m + h


def spp_convergence(frames, pts, ref_spp, x_col="render.spp"):
    """Per spp: does every (other point, detector) match the reference spp within the CIs (detection
    rate Wilson CIs overlap; corner-RMSE t-intervals overlap)? Returns (table, lowest converged spp)."""
    import pandas as pd

    others = [c for c in pts.columns if c.count(".") and c != x_col]
    rows = []
    f = frames[frames["detected"]]
    for spp, g in pts.groupby(x_col):
        ok_all = True
        for r in g.to_dict("records"):
            sel = (pts[x_col] == ref_spp) & (pts["detector"] == r["detector"])
            for c in others:
                sel &= pts[c] == r[c]
            ref = pts[sel]
            if ref.empty:
                continue
            ref = ref.iloc[0]
            if not (ref["detection_rate"] > 0):
                continue  # a reference that detects nothing cannot tell spp values apart
            rate_ok = (not (r["rate_ci_hi"] < ref["rate_ci_lo"] or r["rate_ci_lo"] > ref["rate_ci_hi"])
                       if math.isfinite(r["detection_rate"]) and math.isfinite(ref["detection_rate"]) else True)
            m, lo, hi = _mean_ci(f[(f.point == r["point"]) & (f.detector == r["detector"])]["corner_rmse_px"])
            mr, lor, hir = _mean_ci(f[(f.point == ref["point"]) & (f.detector == r["detector"])]["corner_rmse_px"])
            if all(math.isfinite(x) for x in (lo, hi, lor, hir)):
                rmse_ok = not (hi < lor or lo > hir)
            else:
                rmse_ok = True
            ok_all &= bool(rate_ok and rmse_ok)
            rows.append({"spp": spp, "detector": r["detector"], **{c: r[c] for c in others},
                         "detection_rate": r["detection_rate"], "rate_ci": f"[{r['rate_ci_lo']:.2f}, {r['rate_ci_hi']:.2f}]",
                         "ref_rate_ci": f"[{ref['rate_ci_lo']:.2f}, {ref['rate_ci_hi']:.2f}]",
                         "corner_rmse_px": m, "rmse_ci_lo": lo, "rmse_ci_hi": hi,
                         "ref_rmse_px": mr, "rate_ok": rate_ok, "rmse_ok": rmse_ok})
    tab = pd.DataFrame(rows)
    if tab.empty:
        return tab, None
    ok = tab.groupby("spp").apply(lambda g: bool((g.rate_ok & g.rmse_ok).all()), include_groups=False)
    spps = sorted(ok.index)
    converged = None
    for i, s in enumerate(spps):  # lowest spp from which every higher spp also matches
        if all(ok[t] for t in spps[i:]):
            converged = s
            break
    return tab, converged


def _spp(info, frames, poses, dets, pts, out):
    ref = info["experiment"]["analysis"]["reference_spp"]
    x = "render.spp"
    if x not in pts.columns:
        raise InputError("an spp_convergence report needs a sweep over render.spp")
    present = sorted(set(pts[x]))
    ref_note = ""
    if ref not in present:
        ref_note = (f"(The configured {ref}-spp reference was not rendered in this run -- `--quick`? -- so the "
                    f"highest rendered spp, {present[-1]:g}, is the reference.)")
        ref = present[-1]
    tab, conv = spp_convergence(frames, pts, ref, x)
    tab.to_csv(out / "spp_convergence.csv", index=False, float_format="%.4g")
    others = [c for c in pts.columns if c.count(".") and c != x]
    L = ["# Samples-per-pixel convergence", "", "## Setup", ""] + _setup_lines(info) + [""]
    L += [f"Each spp is compared with the {ref}-spp reference at the same point and detector: the detection "
          "rates' 95 % Wilson intervals must overlap, and so must the 95 % t-intervals of the mean corner RMSE "
          "of correct detections. The converged spp is the lowest from which every higher spp also matches.", ""]
    if tab.empty:
        L += ["**No result: the reference detects nothing at any point, so the comparison is uninformative.**", ""]
    else:
        L += [f"**Result: the lowest converged spp is {conv}** (points where the reference detects nothing are "
              "left out)." if conv is not None else "**No spp below the reference matches it everywhere.**", ""]
    if ref_note:
        L += [ref_note, ""]
    if not tab.empty:
        L += [_md_table(list(tab.columns), [[_fmt(v, 3) if isinstance(v, float) else v for v in r]
                                            for r in tab.itertuples(index=False)]), ""]
    groups = pts.groupby(others, sort=True) if others else [((), pts)]
    for kv, g in groups:
        kv = kv if isinstance(kv, tuple) else (kv,)
        tag = "_".join(f"{c.split('.')[-1]}{v:g}" for c, v in zip(others, kv))
        label = ", ".join(f"{c} = {v:g}" for c, v in zip(others, kv))
        f = f"spp_rate{'_' + tag if tag else ''}.png"
        plots.rate_vs(g, x, "samples per pixel", out / f, ylim=(-0.03, 1.03), xlog=True,
                      title=f"Detection rate vs spp{' (' + label + ')' if label else ''}")
        L += [f"![rate vs spp {label}]({f})", ""]
    return "\n".join(L)
