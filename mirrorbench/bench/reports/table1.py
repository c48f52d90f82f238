"""The Table 1 report (``report = "table1"``): recognition vs distance against the paper's Table 1,
the views per distance and where the paper's geometry is possible (``table1.csv``,
``table1_detection_rate.csv``, ``table1_views.csv``, ``geometry_search.csv`` and plots)."""

from __future__ import annotations

import math

import numpy as np

from mirrorbench.bench import plots, scoring
from mirrorbench.bench.analysis import side_px, table1_geometry_search
from mirrorbench.bench.markdown import METHOD_ROWS, effects, effects_phrase, fmt, md_table, setup_lines
from mirrorbench.bench.paper import PAPER_DISTANCES_CM, PAPER_TABLE1
from mirrorbench.bench.results import scene_from_info
from mirrorbench.errors import InputError


def write(info, frames, poses, dets, pts, out):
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
        for det in [d for d in ("opencv+cra", "opencv") if d in set(pts["detector"])]:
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
    scene = scene_from_info(info)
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
    plots.detection_plots(pts, info, out, "distance_cm", "horizontal distance camera -> marker centre (cm)", 1.0,
                reference_eff=ref_eff, reference_rate=ref_rate)
    return _table1_readme(info, pts, eff, rate, views, grid, nominal, nom, cov, dist_cm, frames)


def _table1_readme(info, pts, eff, rate, views, grid, nominal, nom, cov, dist_cm, frames=None):
    L = ["# Table 1 reproduction: marker recognition vs distance", ""]
    L += ["## Setup", "",
          "The paper (Cheng et al., *Sensors* 2024, 24, 6889, Section 4.1) fixes the Tello on a tripod with "
          "its camera 150 cm above the floor, lays the 25 cm nested marker flat on the floor and steps the "
          "horizontal distance from 160 cm to 420 cm every 20 cm, reporting the *average frame rate of "
          "successful recognition* over 30 s for OpenCV ArUco alone and OpenCV fused with the contour "
          "recognition algorithm (CRA). We render that rig with Mitsuba (the Tello intrinsics and distortion, "
          "thin lens, the 30 deg mirror as real geometry) and score each frame against exact ground truth.", ""]
    L += setup_lines(info) + [""]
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
        for r_i, det in enumerate([d for d in ("opencv+cra", "opencv") if d in set(pts["detector"])]):
            g = pts[pts["detector"] == det].set_index("distance_cm")
            for d in dist_cm:
                found.loc[r_i, f"{d} cm"] = np.nan if g.loc[d, "blind"] else g.loc[d, "found_rate"]
    for df, what, nd in ((eff, "effective rate (fps)", 1), (rate, "detection rate", 2),
                         *(((found, "found rate (loose)", 2),) if found is not None else ())):
        for r in df.to_dict("records"):
            rows.append([f"{r['method']}: {what}"] + [fmt(r[c], nd) if isinstance(r[c], float) else r[c]
                                                     for c in hdr[1:]])
    for k, v in PAPER_TABLE1.items():
        pv = dict(zip(PAPER_DISTANCES_CM, v))
        rows.append([f"paper, {k} (fps)"] + [fmt(pv.get(d, math.nan), 1) for d in dist_cm])
    L += [md_table(hdr, rows), ""]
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
    for det in ("opencv+cra", "opencv"):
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
                          if not effects(info) else
                          ": no collapse, even with " + effects_phrase(info) + " modelled.")
                         if low >= 0.5 else
                         (". Ours drops there too, from geometry, defocus and the grazing angle alone (the marker is "
                          if not effects(info) else
                          ". Ours drops there too, from geometry, defocus and the grazing angle together with "
                          "the sensor, link and motion effects (the marker is ") +
                         f"{side_px(frames, far[-1]):.0f} px on a side at {far[-1]} cm, its depth foreshortened by "
                         f"{nominal['height_m'] / math.hypot(nominal['height_m'], far[-1] / 100):.2f})" + (
                             ", but less steeply than the paper's (its fps relative to its best: " + ", ".join(
                                 f"{d} cm {pb[d] / max(pb.values()):.2f}/{pa[d] / max(pa.values()):.2f}"
                                 for d in far if d in pa) + " for OpenCV/+CRA)" + (
                                 ": the real stream's H.264, sensor noise and motion, absent from these renders, "
                                 "plausibly make the rest." if not effects(info) else
                                 ", with " + effects_phrase(info) + " modelled.")
                             if all(d in pa and min(a.loc[d, 'detection_rate'], b.loc[d, 'detection_rate'])
                                    > pb[d] / max(pb.values()) for d in far) else
                             (", and more steeply than the paper's (its fps relative to its best: " + ", ".join(
                                 f"{d} cm {pb[d] / max(pb.values()):.2f}/{pa[d] / max(pa.values()):.2f}"
                                 for d in far if d in pa) + " for OpenCV/+CRA): the drop-off starts nearer than "
                              "the paper's; `reports/realism/` shows which effect pulls it in.")
                             if effects(info) and all(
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
           if not effects(info) else
           "- **Image pipeline.** These frames went through " + effects_phrase(info) + " (the realistic "
           "default; `reports/realism/` shows what each effect does on its own). The clean render is one flag "
           "away: `mirrorbench run experiments/table1.toml --clean` (writes `reports/table1_clean/`)."), ""]
    L += ["Regenerate this report from the tables alone with `mirrorbench report reports/table1` (no "
          "rendering); rerun with `make table1` (cached datasets are reused).", ""]
    return "\n".join(L)


