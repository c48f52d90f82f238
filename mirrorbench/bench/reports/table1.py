"""The Table 1 report (``report = "table1"``): recognition vs distance against the paper's Table 1,
the views per distance and where the paper's geometry is possible (``table1.csv``,
``table1_detection_rate.csv``, ``table1_views.csv``, ``geometry_search.csv`` and plots)."""

from __future__ import annotations

import math

import numpy as np

from mirrorbench.bench import plots, scoring
from mirrorbench.bench.analysis import drop_off, side_px, table1_geometry_search
from mirrorbench.bench.markdown import (METHOD_ROWS, effects, effects_phrase, fmt, md_table, rate_ci, rerun_line,
                                       setup_lines, wilson_text)
from mirrorbench.bench import paper
from mirrorbench.bench.paper import PAPER_DISTANCES_CM, PAPER_TABLE1
from mirrorbench.bench.results import camera_of, scene_from_info
from mirrorbench.errors import InputError


#: Table 1 rows in order (a run holds any subset): the fused detector, OpenCV alone, the authors' loop.
TABLE1_DETECTORS = ("opencv+cra", "opencv", "opencv+cra_authors")
#: Bootstrap resamples of the effective recognition rate's interval (fixed seed: byte-identical rebuilds).
EFF_BOOT = 2000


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
        for det in [d for d in TABLE1_DETECTORS if d in set(pts["detector"])]:
            g = pts[pts["detector"] == det].set_index("distance_cm")
            rows.append({"method": METHOD_ROWS.get(det, det),
                         **{f"{d} cm": (np.nan if g.loc[d, "blind"] else g.loc[d, value]) for d in dist_cm}})
        return pd.DataFrame(rows, columns=["method"] + cols)

    eff = layout("effective_rate_fps")
    rate = layout("detection_rate")
    eff.to_csv(out / "table1.csv", index=False, float_format="%.2f")
    rate.to_csv(out / "table1_detection_rate.csv", index=False, float_format="%.3f")

    # Views per distance (ground truth) and the optics-model view of the marker centre.
    scene = scene_from_info(info)
    from mirrorbench.optics.coverage import scene_coverage

    cov = scene_coverage(scene)
    first = pts.drop_duplicates("distance_cm").set_index("distance_cm")
    views = pd.DataFrame({
        "distance_cm": dist_cm,
        "views_gt": [first.loc[d, "views"] for d in dist_cm],
        "blind": [bool(pts[pts["distance_cm"] == d]["blind"].all()) for d in dist_cm],
        "n_visible_frames": [int(first.loc[d, "n_visible"]) for d in dist_cm],
        "n_frames": [int(first.loc[d, "n_frames"]) for d in dist_cm],
        "centre_view_model": [cov.view_at(d / 100) for d in dist_cm],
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
    nominal = {"height_m": scene.rig.height_m, "pitch_deg": scene.mount.tilt_down_deg,
               "tilt_deg": scene.mirror.tilt_deg}
    if not np.isclose(grid["height_m"], nominal["height_m"]).any():
        extra = table1_geometry_search(scene, paper_d, an["search_pitch_deg"], an["search_tilt_deg"],
                                       [nominal["height_m"]])
        grid = pd.concat([grid, extra])
    plots.geometry_search(grid, PAPER_DISTANCES_CM, out / "geometry_search.png", nominal)
    nom = table1_geometry_search(scene, paper_d, [nominal["pitch_deg"]], [nominal["tilt_deg"]],
                                 [nominal["height_m"]]).iloc[0]

    # The effective rate's interval: a bootstrap over each point's frames (success and processing time).
    from mirrorbench.bench.analysis import effective_rate_ci

    eci = effective_rate_ci(frames, ("point",), n_boot=EFF_BOOT, seed=0)
    pts = pts.merge(eci.drop(columns=["effective_rate_fps"]), on=["point", "detector"], how="left")
    (pts[["distance_cm", "detector", "effective_rate_fps", "effective_rate_fps_ci_lo", "effective_rate_fps_ci_hi"]]
     .sort_values(["detector", "distance_cm"], kind="stable")
     .to_csv(out / "table1_effective_ci.csv", index=False, float_format="%.2f"))

    # Plots with the paper as a reference series (its Table 1 gives no interval and no n).
    ref_eff = {f"paper: {k} (fps; no interval given)": (PAPER_DISTANCES_CM, v) for k, v in PAPER_TABLE1.items()}
    top = max(max(v) for v in PAPER_TABLE1.values())
    ref_rate = {f"paper: {k} fps / {top:g}\n(its best; shape only, no interval given)": (PAPER_DISTANCES_CM,
                                                                                          [x / top for x in v])
                for k, v in PAPER_TABLE1.items()}
    plots.detection_plots(pts, info, out, "distance_cm", "horizontal distance camera -> marker centre (cm)", 1.0,
                reference_eff=ref_eff, reference_rate=ref_rate)
    return _readme(info, pts, eff, rate, views, grid, nominal, nom, cov, dist_cm, frames, scene, dets)


EFFECT_NAMES = {"sensor": "sensor noise and exposure", "video": "H.264 compression", "motion": "motion blur"}


def _lens_phrase(info) -> str:
    cam, recorded = camera_of(info)
    note = "" if recorded else " (the current code's preset: this run recorded no camera model)"
    if cam.aperture_radius_m > 0:
        return (f"thin lens with aperture radius {cam.aperture_radius_m * 1000:.2f} mm focused at "
                f"{cam.focus_distance_m:.2f} m{note}")
    return "pinhole (no defocus)"


def _list(items) -> str:
    items = list(items)
    return ", ".join(items[:-1]) + (" and " if len(items) > 1 else "") + (items[-1] if items else "")


def _readme(info, pts, eff, rate, views, grid, nominal, nom, cov, dist_cm, frames, scene, det_table=None):
    dets = [d for d in TABLE1_DETECTORS if d in set(pts["detector"])]
    eff_on = effects(info)
    missing = [EFFECT_NAMES[e] for e in ("sensor", "video", "motion") if e not in eff_on]
    n_paper = len(PAPER_DISTANCES_CM)
    L = ["# Table 1 reproduction: marker recognition vs distance", ""]
    L += ["## Setup", "",
          f"The paper ({paper.CITATION}, {paper.TABLE1_SOURCE}) fixes the Tello on a tripod with its camera "
          f"{paper.TABLE1_CAMERA_HEIGHT_CM:g} cm above the floor, lays the {paper.TABLE1_MARKER_SIDE_CM:g} cm nested "
          f"marker flat on the floor and steps the horizontal distance from {PAPER_DISTANCES_CM[0]} cm to "
          f"{PAPER_DISTANCES_CM[-1]} cm every {paper.TABLE1_STEP_CM:g} cm, reporting the *average frame rate of "
          f"successful recognition* over {paper.TABLE1_WINDOW_S:g} s for OpenCV ArUco alone and OpenCV fused with "
          "the contour recognition algorithm (CRA). We render that rig with Mitsuba (the Tello intrinsics and "
          f"distortion, {_lens_phrase(info)}, the {scene.mirror.tilt_deg:g} deg mirror as real geometry) and "
          "score each frame against exact ground truth.", ""]
    L += setup_lines(info, pts) + [""]
    L += ["A frame is a *success* when at least one marker (outer or inner) is detected with all four corners "
          f"within max({scoring.MIN_TOL_PX:g} px, {scoring.REL_TOL * 100:g} % of the marker side) of the ground truth in "
          "the right view. The *detection rate* is successes / frames in which the ground truth puts the whole "
          "marker inside some view, with its 95 % Wilson interval; the *effective recognition rate* (`table1.csv`) "
          "is successes per second of processing (CPU time of the detector + the first solver, one frame at a "
          "time, on this machine: CPU rather than wall time because other jobs share the machine; `proc_wall_s` "
          "in `frames.parquet` has the wall time), the paper's metric. Distances where no view sees the marker "
          "are **flagged as blind** (empty cells), not scored as misses.", ""]
    # Results table
    L += ["## Results", ""]
    hdr = ["distance"] + [f"{d} cm" for d in dist_cm]
    rows = [["views (ground truth)"] + [("**blind**" if b else v) for v, b in zip(views["views_gt"], views["blind"])]]
    rows.append(["view of the centre (model)"] + list(views["centre_view_model"]))
    rows.append(["frames with the marker in view (n)"] + [str(int(v)) for v in views["n_visible_frames"]])
    by = {det: pts[pts["detector"] == det].set_index("distance_cm") for det in dets}
    for det in dets:
        g = by[det]
        rows.append([f"{METHOD_ROWS[det]}: effective rate (fps)"]
                    + [("–" if g.loc[d, "blind"] else fmt(g.loc[d, "effective_rate_fps"], 1)) for d in dist_cm])
    for det in dets:
        g = by[det]
        rows.append([f"{METHOD_ROWS[det]}: detection rate [95 % CI]"]
                    + [("–" if g.loc[d, "blind"] else rate_ci(g.loc[d, "detection_rate"], g.loc[d, "rate_ci_lo"],
                                                              g.loc[d, "rate_ci_hi"])) for d in dist_cm])
    if "found_rate" in pts.columns:
        for det in dets:
            g = by[det]
            rows.append([f"{METHOD_ROWS[det]}: found rate (loose) [95 % CI]"] + [
                ("–" if g.loc[d, "blind"] else wilson_text(round(g.loc[d, "found_rate"] * g.loc[d, "n_visible"]),
                                                           g.loc[d, "n_visible"]).split(" = ")[1]) for d in dist_cm])
    for k, v in PAPER_TABLE1.items():
        pv = dict(zip(PAPER_DISTANCES_CM, v))
        rows.append([f"paper, {k} (fps)"] + [fmt(pv.get(d, math.nan), 1) for d in dist_cm])
    L += [md_table(hdr, rows), ""]
    L += ["![detection rate](detection_rate.png)", "", "![effective rate](effective_rate.png)", ""]
    L += ["Every point of ours carries its 95 % interval: the Wilson interval of the detection rate, and for the "
          f"effective rate a percentile bootstrap over the point's frames ({EFF_BOOT} resamples of (success, "
          "processing time) pairs, `table1_effective_ci.csv`). The paper's Table 1 values are drawn at its "
          f"{n_paper} distances, blind ones included, as it gives them: in fps, and on the detection-rate plot "
          "divided by its best fps (a shape, not a rate: the paper counts recognitions per second of processing); "
          "it gives no interval or sample size for them.", ""]
    L += ["Files: `table1.csv` (effective recognition rate, frames/s), `table1_effective_ci.csv` (the same with its "
          "bootstrap interval), `table1_detection_rate.csv` (rates in "
          "[0, 1]), `table1_views.csv` (which view saw the marker, blind flags), `points.csv` (every statistic "
          "with its CI), `frames.parquet` / `detections.parquet` / `poses.parquet` (per frame), "
          "`geometry_search.csv`.", ""]

    # Comparison
    L += ["## Comparison with the paper", ""]
    pa = dict(zip(PAPER_DISTANCES_CM, PAPER_TABLE1["OpenCV + CRA"]))
    pb = dict(zip(PAPER_DISTANCES_CM, PAPER_TABLE1["OpenCV"]))
    blind_cm = [d for d, b in zip(views["distance_cm"], views["blind"]) if b]
    part = [d for d, n, t, b in zip(views["distance_cm"], views["n_visible_frames"], views["n_frames"], views["blind"])
            if not b and n < t]
    if cov.blind_spot_m:
        a, b = cov.blind_spot_m
        L.append(f"- **Blind spot.** With the configured geometry (camera {nominal['height_m']*100:g} cm up, pitched "
                 f"{nominal['pitch_deg']:g} deg down, mirror at {nominal['tilt_deg']:g} deg) the optics model puts "
                 f"the floor from {a*100:.0f} cm to {b*100:.0f} cm in neither view (the top view ends, the "
                 "forward view has not begun).")
    if blind_cm:
        pvals = [v for d in blind_cm if d in pa for v in (pa[d], pb[d])]
        L.append(f"- The ground truth confirms it: at {', '.join(f'{d} cm' for d in blind_cm)} no view contains "
                 "the whole marker in any frame, so nothing can be recognised there, whatever the detector."
                 + (f" The paper reports {min(pvals):.1f}-{max(pvals):.1f} fps at "
                    f"{'these distances' if all(d in pa for d in blind_cm) else 'those of them in its Table 1'} "
                    "(both methods), so its rig cannot have had this geometry." if pvals else ""))
    if part:
        L.append(f"- Partly visible (some frames only, the marker straddling an image or view edge): "
                 f"{', '.join(f'{d} cm' for d in part)}.")
    if nom["all_seen"]:
        L.append(f"- The nominal geometry sees the marker at every one of the paper's {n_paper} distances.")
    else:
        L.append(f"- Over the paper's {n_paper} distances the nominal geometry sees the whole marker at "
                 f"{round(nom['frac_seen'] * n_paper)}; unseen: {nom['unseen_cm']} cm.")
    ok = grid[grid["all_seen"] & grid["top_view"]]
    degenerate = grid[grid["all_seen"] & ~grid["top_view"]]
    span = f"{PAPER_DISTANCES_CM[0]}-{PAPER_DISTANCES_CM[-1]} cm"
    if len(ok):
        at_h = ok[np.isclose(ok["height_m"], nominal["height_m"])]
        show = (at_h if len(at_h) else ok).copy()
        show["dev"] = (show["pitch_deg"] - nominal["pitch_deg"]).abs() + (show["tilt_deg"] - nominal["tilt_deg"]).abs()
        show = show.sort_values(["dev", "pitch_deg"]).head(6)
        L.append(f"- **Where Table 1 is geometrically possible** (every {span} distance puts the whole marker in "
                 "some view AND the mirror still gives a top view; optics model, `geometry_search.csv`, "
                 f"`geometry_search.png`; views per distance {PAPER_DISTANCES_CM[0]}..{PAPER_DISTANCES_CM[-1]} cm: "
                 f"f forward, m top, b both; {len(ok)} of {len(grid)} searched combinations, the {len(show)} nearest "
                 "the nominal shown): " +
                 "; ".join(f"pitch {r.pitch_deg:g} deg, mirror {r.tilt_deg:g} deg, height {r.height_m*100:g} cm "
                           f"(`{r.views}`)" for r in show.itertuples()) + ".")
        if not len(at_h):
            L.append(f"  No searched (pitch, tilt) works at {nominal['height_m']*100:g} cm; the ones above need "
                     "another height.")
    else:
        L.append("- No searched combination of pitch, mirror tilt and height (with a working top view) sees the "
                 f"marker at all {n_paper} distances.")
    if len(degenerate):
        steep = bool((degenerate["pitch_deg"] >= degenerate["tilt_deg"]).all())
        L.append(f"- {len(degenerate)} searched combinations see all {n_paper} distances only with the forward view: "
                 "the mirror shows no floor at all there (no top view)"
                 + (" -- in every one of them the camera pitches at least as steeply as the mirror is tilted"
                    if steep else "") + ": not the paper's system, excluded above.")
    L.append("")
    L.append("![geometry search](geometry_search.png)")
    L.append("")

    # Rates where visible
    vis = pts[~pts["blind"]]
    for det in dets:
        g = vis[vis.detector == det]
        if len(g):
            k, n = int(g["n_success"].sum()), int(g["n_visible"].sum())
            L.append(f"- {METHOD_ROWS[det]}: over the {len(g)} distances where the marker is visible, "
                     f"{wilson_text(k, n)} of the visible frames succeed (per distance "
                     f"{g['detection_rate'].min():.2f}-{g['detection_rate'].max():.2f}); processing "
                     f"{g['processing_fps'].median():.1f} fps median; effective {g['effective_rate_fps'].mean():.1f} "
                     "fps mean.")
    if "found_rate" in vis.columns and len(vis):
        gap = vis["found_rate"] - vis["detection_rate"]
        if gap.max() > 0:
            fr = None
            if "found_corner_rmse_px" in frames.columns:
                v = frames.loc[frames["found"] & frames["detector"].isin(dets), "found_corner_rmse_px"]
                fr = (float(v.median()), len(v)) if len(v) else None
            k_f = int(round((vis["found_rate"] * vis["n_visible"]).sum()))
            k_s = int(vis["n_success"].sum())
            n_v = int(vis["n_visible"].sum())
            L.append(f"- **Located but imprecise.** With the loose criterion (all corners within "
                     f"{scoring.FOUND_REL_TOL * 100:g} % of the side, the marker merely *found*, closer to what the paper "
                     f"could count without ground truth) {wilson_text(k_f, n_v)} of the visible frame x detector "
                     f"pairs count, vs {wilson_text(k_s, n_v)} strict, up to {gap.max():.2f} more at one distance: "
                     f"those frames decode the marker but put a corner further than max({scoring.MIN_TOL_PX:g} px, "
                     f"{scoring.REL_TOL * 100:g} % of the side) from the truth."
                     + (f" Median corner RMSE of found detections: {fr[0]:.2f} px (n = {fr[1]})." if fr else ""))
    a = vis[vis.detector == "opencv+cra"].set_index("distance_cm")
    b = vis[vis.detector == "opencv"].set_index("distance_cm")
    common = sorted(set(a.index) & set(b.index))
    if common:
        from mirrorbench.bench.analysis import frame_outcomes
        from mirrorbench.bench.paired import paired_detection

        gain = float(np.mean([a.loc[d, "effective_rate_fps"] - b.loc[d, "effective_rate_fps"] for d in common]))
        oc = frame_outcomes(frames, ("point",))
        oc = oc[oc["visible"]]
        pa_pts = set(a.loc[common, "point"])
        fa = oc[(oc.detector == "opencv+cra") & oc.point.isin(pa_pts)].set_index(["point", "frame"])["success"]
        fb = oc[(oc.detector == "opencv") & oc.point.isin(pa_pts)].set_index(["point", "frame"])["success"]
        both = fa.index.intersection(fb.index)
        pr = paired_detection(fa.loc[both].to_numpy(), fb.loc[both].to_numpy())
        in_paper = [d for d in common if d in pa]
        pgain = float(np.mean([pa[d] - pb[d] for d in in_paper])) if in_paper else math.nan
        pgain_all = float(np.mean([pa[d] - pb[d] for d in PAPER_DISTANCES_CM]))
        rec = pr["n10"] - pr["n01"]
        L.append(f"- **CRA's gain.** Over the visible distances CRA changes the detection rate by {pr['diff']:+.2f} "
                 f"(95 % CI {pr['diff_lo']:+.2f} to {pr['diff_hi']:+.2f}, paired over the same {pr['n']} frames: "
                 f"{pr['n10']} frames only the fused detector gets, {pr['n01']} only OpenCV; exact McNemar "
                 f"{_p(pr['p_mcnemar'])}) and the effective rate by {gain:+.1f} fps (paper, same distances: "
                 + (f"{pgain:+.1f} fps" if in_paper else "none in its table")
                 + f"; over all its distances {pgain_all:+.2f} fps, stated as +{paper.PAPER_CRA_GAIN_FPS:g} fps). " + (
                     ("CRA runs only when OpenCV returns nothing, and here most of OpenCV's misses are decoded markers "
                      "whose corners fall outside the tolerance (found rate "
                      f"{b['found_rate'].mean():.2f} vs strict {b['detection_rate'].mean():.2f}), which CRA does not "
                      "revisit" if "found_rate" in b.columns and b["found_rate"].mean() - b["detection_rate"].mean()
                      >= 0.5 * (1 - b["detection_rate"].mean()) > 0 else
                      "CRA runs only when OpenCV returns nothing, and on these renders that is rare where the whole "
                      "marker is in view, so there is little for CRA to recover") if pr["p_mcnemar"] >= 0.05 or rec <= 0
                     else "CRA recovers frames OpenCV misses, as in the paper") +
                 "; the effective-rate difference also carries CRA's extra cost per frame "
                 f"({1000 * (a['time_per_frame_s'].mean() - b['time_per_frame_s'].mean()):+.1f} ms on this machine).")
        # the far end: our distances from where the paper's rate falls below half its best
        p_drop = {k: drop_off(np.array(PAPER_DISTANCES_CM), np.array(v)) for k, v in PAPER_TABLE1.items()}
        start = min(p_drop.values())
        far = [d for d in common if d >= start]
        if far:
            low = min(min(b.loc[d, "detection_rate"], a.loc[d, "detection_rate"]) for d in far)
            rel = ", ".join(f"{d} cm {pb[d] / max(pb.values()):.2f}/{pa[d] / max(pa.values()):.2f}" for d in far if d in pa)
            ours = ", ".join(f"{d} cm: OpenCV {rate_ci(b.loc[d, 'detection_rate'], b.loc[d, 'rate_ci_lo'], b.loc[d, 'rate_ci_hi'])}, "
                             f"+CRA {rate_ci(a.loc[d, 'detection_rate'], a.loc[d, 'rate_ci_lo'], a.loc[d, 'rate_ci_hi'])}"
                             for d in far)
            lens = camera_of(info)[0].aperture_radius_m > 0
            seen = ["the grazing angle"] + (["thin-lens defocus"] if lens else [])
            text = (f"- **Far end.** The paper's rate falls below half its best from "
                    + ", ".join(f"{p_drop[k]:.0f} cm ({k})" for k in PAPER_TABLE1)
                    + f"; it blames {paper.PAPER_FAR_END_CAUSES}. Ours from {start:.0f} cm: {ours} (detection rate, "
                    "95 % CI)")
            if low >= 0.5:
                text += (": no collapse. The renders have " + _list(seen)
                         + (", and " + effects_phrase(info) if eff_on else "")
                         + (f"; what they lack is {_list(missing)}." if missing else "; all three image effects are on."))
            else:
                text += (". Ours drops there too, from " + _list(["geometry"] + seen)
                         + (" together with " + effects_phrase(info) if eff_on else " alone")
                         + f" (the marker is {side_px(frames, far[-1]):.0f} px on a side at {far[-1]} cm, its depth "
                         f"foreshortened by {nominal['height_m'] / math.hypot(nominal['height_m'], far[-1] / 100):.2f})")
                if rel and all(d in pa and min(a.loc[d, 'detection_rate'], b.loc[d, 'detection_rate'])
                               > pb[d] / max(pb.values()) for d in far):
                    text += (f", but less steeply than the paper's (its fps relative to its best: {rel} for "
                             "OpenCV/+CRA)" + (f": {_list(missing)}, absent from these renders, may make the rest."
                                               if missing else ", with every image effect modelled."))
                elif rel and all(d in pa and max(a.loc[d, 'detection_rate'], b.loc[d, 'detection_rate'])
                                 < pb[d] / max(pb.values()) for d in far):
                    text += (f", and more steeply than the paper's (its fps relative to its best: {rel} for "
                             "OpenCV/+CRA): the drop-off starts nearer than the paper's"
                             + ("; `reports/realism/` shows what each effect does alone." if eff_on else "."))
                else:
                    text += "."
            L.append(text)
    mx = max(max(v) for v in PAPER_TABLE1.values())
    L += ["- **Why the frame rates differ in scale.** The paper's numbers are successful recognitions per "
          "second of *its* processing loop on *its* PC (not stated which) while streaming from the Tello; "
          "ours time the same work (detector + pose) per rendered frame on this machine "
          f"({info['machine']['cpu_count']} CPUs, shared with other jobs). Absolute fps therefore measure our "
          "machine; the comparable quantities are the detection rate (a property of the images and the "
          "detector) and the ratio between the two methods."
          + (f" The paper's rates, up to {mx:g} fps, exceed the camera's {paper.CAMERA_FPS:g} fps, so it counted "
             "processing throughput, not camera frames." if mx > paper.CAMERA_FPS else ""),
          (f"- **What the renders lack:** {_list(missing)} (the scene leaves them off): detection on these frames "
           "is an upper bound for the real stream in those respects." if missing and not eff_on else
           "- **Image pipeline.** These frames went through " + effects_phrase(info)
           + (f"; not modelled: {_list(missing)}" if missing else "")
           + ". `reports/realism/` shows what each scene and image effect does on its own, "
             "`reports/stream_effects/` each stage of the calibrated stream switched off at the far end "
             "(paired), `reports/stream_realism/` the stream against real Tello frames." if eff_on else ""), ""]
    if det_table is not None and "opencv+cra_authors" in dets:
        L += _three_detectors(pts, frames, det_table)
    L += [rerun_line(info), ""]
    return "\n".join(L)


def _three_detectors(pts, frames, det_table) -> list[str]:
    """The section comparing OpenCV + CRA, OpenCV and the authors' loop (claims, false positives,
    where each CRA's successes come from, the floor marker's contour); every number from the tables."""
    from mirrorbench.bench import detection_analysis as da
    from mirrorbench.bench.analysis import frame_outcomes
    from mirrorbench.bench.paired import paired_detection

    dets = [d for d in TABLE1_DETECTORS if d in set(pts["detector"])]
    claims = da.detector_claims(frames, det_table, dets).set_index("detector")
    cm = {d: pts[pts["detector"] == d].drop_duplicates("point").set_index("point")["distance_cm"] for d in dets}
    L = ["## The three detectors: claims, false positives and where the CRA gain comes from", "",
         "*OpenCV + CRA (authors)* is the authors' loop as their public code runs it "
         "(`mirrorbench/detect/authors.py`): OpenCV's default ArUco detector on the frame with its top half "
         "flipped at H / 2, then -- only where nothing decoded -- their CRA (`CRAParams.authors()`) on the whole "
         "unflipped frame: one Otsu threshold, the last 4-vertex contour passing their tests, no verification. "
         "A *claim* is a frame with any detection: what a count without ground truth, like the paper's, calls a "
         "recognition. A *false* detection matches no marker in its view.", ""]
    rows = []
    for d in dets:
        c = claims.loc[d]
        rows.append([METHOD_ROWS[d], wilson_text(c["n_success"], c["n_visible"]), f"{c['n_claimed']}/{c['n_frames']}",
                     f"{c['n_claimed_blind']}/{c['n_frames'] - c['n_visible']}", f"{c['n_false']} ({c['n_false_cra']})",
                     str(c["n_correct_cra"])])
    L += [md_table(["detector", "visible frames correct [95 % CI]", "frames claimed / all",
                    "claims on frames with no marker in view", "false detections (of them CRA)", "correct CRA quads"],
                   rows), ""]
    oc = frame_outcomes(frames, ("point",))
    oc = oc[oc["visible"]].set_index(["point", "frame", "detector"])["success"].unstack("detector")
    for other in [d for d in ("opencv+cra", "opencv") if d in dets]:
        pr = paired_detection(oc["opencv+cra_authors"].to_numpy(bool), oc[other].to_numpy(bool))
        L.append(f"- **Authors' loop vs {METHOD_ROWS[other]}** on the same {pr['n']} visible frames: "
                 f"{pr['diff']:+.2f} (95 % CI {pr['diff_lo']:+.2f} to {pr['diff_hi']:+.2f}; {pr['n10']} frames only "
                 f"the authors' loop gets, {pr['n01']} only {METHOD_ROWS[other]}; exact McNemar {_p(pr['p_mcnemar'])}).")
    a = da.claims_by_point(frames, det_table, "opencv+cra_authors")
    a["distance_cm"] = [cm["opencv+cra_authors"][p] for p in a["point"]]
    ran, ok_q, false_q = int(a["n_cra_frames"].sum()), int(a["n_cra_correct"].sum()), int(a["n_cra_false"].sum())
    located = int(a["n_cra_false_located"].sum())
    L.append(f"- **The authors' CRA.** It returned a quad on {ran} of the {int(a['n_frames'].sum())} frames (it runs "
             f"only where their OpenCV decoded nothing): {ok_q} correct, {false_q} false -- {located} of these on "
             f"frames where the marker was *found* (within {scoring.FOUND_REL_TOL * 100:g} % of its side) but no "
             "corner set was within the strict tolerance (the marker, with the closed binary's unrefined contour "
             f"vertices as corners), {false_q - located} elsewhere. Frames only its quad got right (its real gain "
             f"over their OpenCV alone): {int(a['n_success_cra_only'].sum())} of {int(a['n_visible'].sum())} visible "
             "frames. Its false quads per distance: " + (", ".join(
                 f"{r.distance_cm} cm: {r.n_cra_false}" for r in a.itertuples() if r.n_cra_false) or "none") + ".")
    f = None
    if "opencv+cra" in dets:
        f = da.claims_by_point(frames, det_table, "opencv+cra")
        f["distance_cm"] = [cm["opencv+cra"][p] for p in f["point"]]
        L.append(f"- **Ours (OpenCV + CRA).** Our CRA's quads: {int(f['n_cra_correct'].sum())} correct, "
                 f"{int(f['n_cra_false'].sum())} false ({int(f['n_cra_false_located'].sum())} of them the marker "
                 "located imprecisely); frames only a CRA quad got right: "
                 f"{int(f['n_success_cra_only'].sum())}"
                 + (" (" + ", ".join(f"{r.distance_cm} cm: {r.n_success_cra_only}"
                                     for r in f.itertuples() if r.n_success_cra_only) + ")"
                    if f["n_success_cra_only"].sum() else "") + ".")
    # the floor marker's contour in each CRA's binarization
    census = {}
    for d, what in (("opencv+cra_authors", "their whole-frame binarization"), ("opencv+cra", "our per-view binarization")):
        if d not in dets:
            continue
        cen = da.cra_census(frames.assign(distance_cm=(frames["rig.distance_m"] * 100).round().astype(int)), d,
                            "distance_cm")
        if cen.empty or not cen["n"].sum():
            continue
        census[d] = cen
        n, n4, npass = int(cen["n"].sum()), int(cen["n_four"].sum()), int(cen["n_pass"].sum())
        L.append(f"- **The floor marker's contour in {what}** ({METHOD_ROWS[d]}; approxPolyDP at eps = 1 % of the "
                 f"contour's perimeter, the outer marker wholly in view, {n} frames): " + "; ".join(
                     f"{r.distance_cm} cm: {r.vertices_median:g} vertices (range {r.vertices_min}-{r.vertices_max}), "
                     f"{r.n_four}/{r.n} with 4, {r.n_pass} pass" if r.n_outlined else
                     f"{r.distance_cm} cm: no contour outlines it ({r.n})" for r in cen.itertuples())
                 + f". In all: 4 vertices in {wilson_text(n4, n)}, every filter passed in {npass}.")
    # where the gain comes from, from the numbers above
    cen = census.get("opencv+cra_authors")
    ocv_claims = int(a["n_claimed"].sum()) - ran
    claims = int(a["n_claimed"].sum())
    pa, pb = PAPER_TABLE1["OpenCV + CRA"], PAPER_TABLE1["OpenCV"]
    paper_rel = sum(pa) / sum(pb) - 1.0
    parts = []
    if f is not None and f["n_success_cra_only"].sum():
        top = f.sort_values("n_success_cra_only", ascending=False).iloc[0]
        parts.append(f"ours comes from {int(f['n_success_cra_only'].sum())} frames only our CRA gets right, "
                     f"{int(top.n_success_cra_only)} of them at {int(top.distance_cm)} cm, the nearest forward-view "
                     "distance, where OpenCV decodes the marker in "
                     + wilson_text(int(by_success(frames, 'opencv', int(top.point))[0]),
                                   int(by_success(frames, 'opencv', int(top.point))[1]))
                     + " of the frames")
    if ran:
        parts.append(f"the authors' CRA adds {int(a['n_success_cra_only'].sum())} correct frames, but counted the way "
                     f"a frame rate of \"successful recognition\" counts (any returned quad), it raises their "
                     f"recognised frames from {ocv_claims} to {claims} ({(claims / ocv_claims - 1) * 100:+.0f} %"
                     if ocv_claims else f"the authors' CRA adds {int(a['n_success_cra_only'].sum())} correct frames "
                     f"but {ran} claimed ones (")
        parts[-1] += (f"; the paper's OpenCV + CRA row is {paper_rel * 100:+.0f} % over its OpenCV row), with "
                      f"{located} of the added quads the marker at imprecise corners and {false_q - located} other "
                      "shapes")
    if cen is not None and len(cen):
        near = cen[cen["vertices_median"] == 4]
        far = cen[cen["vertices_median"] > 4]
        if len(far):
            parts.append(f"the floor marker's contour passes every CRA filter in {int(near['n_pass'].sum())} of "
                         f"{int(near['n'].sum())} frames at {int(near['distance_cm'].min()) if len(near) else 0}-"
                         f"{int(near['distance_cm'].max()) if len(near) else 0} cm but in {int(far['n_pass'].sum())} of "
                         f"{int(far['n'].sum())} from {int(far['distance_cm'].min())} cm on (median "
                         f"{far['vertices_median'].min():g}-{far['vertices_median'].max():g} vertices at eps = 1 %), "
                         "so from there on a CRA rarely sees the floor marker at all, where the paper's CRA row "
                         "stays "
                         + ", ".join(f"{pa[PAPER_DISTANCES_CM.index(d)] - pb[PAPER_DISTANCES_CM.index(d)]:+.1f} fps"
                                     for d in far["distance_cm"] if d in PAPER_DISTANCES_CM)
                         + " ahead of its OpenCV row")
    if parts:
        L.append("- **Where the CRA gain comes from.** " + "; ".join(p[0].upper() + p[1:] if i == 0 else p
                                                                   for i, p in enumerate(parts)) + ".")
    L.append("")
    return L


def by_success(frames, detector, point) -> tuple[int, int]:
    """(visible frames with a correct detection, visible frames) of one detector at one point."""
    g = frames[(frames["detector"] == detector) & (frames["point"] == point)]
    per = g.groupby("frame").agg(v=("in_view", "any"), s=("detected", "any"))
    per = per[per["v"]]
    return int(per["s"].sum()), len(per)


def _p(p) -> str:
    from mirrorbench.bench.markdown import pvalue

    return pvalue(p)
