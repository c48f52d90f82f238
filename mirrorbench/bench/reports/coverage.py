"""The coverage report (``report = "coverage"``): what each view sees per height, the blind spot,
and a cross-check at the rendered points (``coverage.csv``, ``coverage_check.csv``, plot)."""

from __future__ import annotations

import math

import numpy as np

from mirrorbench.bench.markdown import fmt, md_table, rerun_line, setup_lines
from mirrorbench.bench.results import scene_from_info
from mirrorbench.markers.nested import CELLS
from mirrorbench.optics import camera_model, camera_mount, mirror_model


def write(info, frames, poses, dets, pts, out):
    import pandas as pd

    from mirrorbench.optics import coverage as cov_mod

    scene = scene_from_info(info)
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
    cov_mod.plot_coverage(camera_model(scene), camera_mount(scene), mirror_model(scene), heights_m=heights,
                          pitch_deg=scene.rig.pitch_deg, max_distance_m=8.0, path=out / "coverage.png")
    # Cross-check at the rendered points: model view of the centre vs GT vs detection.
    check = []
    for r in pts.drop_duplicates("point").to_dict("records"):
        h = r.get("rig.height_m", scene.rig.height_m)
        d = r.get("rig.distance_m", scene.rig.distance_m)
        c = cov_mod.scene_coverage(scene, height_m=float(h))
        rows_p = {det: pts[(pts.point == r["point"]) & (pts.detector == det)].iloc[0]
                  for det in pts["detector"].unique()}
        size = marker_image_size(scene, float(h), float(d), r["views"])
        check.append({"height_m": h, "distance_m": d, "model_view_of_centre": c.view_at(float(d)),
                      "gt_views_whole_marker": r["views"],
                      "marker_px": "–" if size is None else f"{size[0]:.0f} x {size[1]:.0f}",
                      "cell_px": math.nan if size is None else min(size) / CELLS,
                      **{f"detected_in_{k}": v["seen_in"] for k, v in rows_p.items()},
                      **{f"frames_{k}": (f"{int(v['n_success'])}/{int(v['n_visible'])}" if v["n_visible"] else "–")
                         for k, v in rows_p.items()}})
    chk = pd.DataFrame(check)
    chk.to_csv(out / "coverage_check.csv", index=False)
    L = ["# Coverage: what each view sees, and the blind spot", "", "## Setup", ""] + setup_lines(info, pts) + [""]
    L += ["The optics model (chief rays through the calibrated camera, the mirror's reflection and its rectangle; "
          "`mirrorbench.optics.coverage`) gives, per camera height, the floor intervals along the heading seen by "
          "the top (mirror) view and the forward view; the gap between them is the blind spot. Distances are "
          "horizontal, from the point below the lens.", "",
          "![coverage](coverage.png)", "",
          md_table(["height (m)", "top view (m)", "forward view (m)", "blind spot (m)"],
                    [[f"{r.height_m:g}", r.mirror_intervals_m, r.forward_intervals_m,
                      f"{fmt(r.blind_near_m)}-{fmt(r.blind_far_m)}"] for r in cdf.itertuples()]), "",
          *_blind_spot_lines(cdf),
          "## Cross-check by rendering", "",
          "At each rendered point: the model's view of the marker centre, the views in which the ground truth "
          "has the WHOLE marker, the outer marker's image there at the rig's nominal pose (width x height, "
          "and its cells along the shorter side: 7 cells per side), where each detector found it and in how "
          "many of the frames with the whole marker in a view.", "",
          md_table(list(chk.columns), [[fmt(v, 1 if k == "cell_px" else 2) if isinstance(v, float) else v
                                        for k, v in zip(chk.columns, r)]
                                       for r in chk.itertuples(index=False)]), "",
          *_detection_lines(chk, info)]
    agree = sum(1 for r in check if (r["model_view_of_centre"] == "none") == (r["gt_views_whole_marker"] == "blind"))
    L += [f"Model and ground truth agree on blind vs seen at {agree} of {len(check)} points (the model tests the "
          "centre point, the ground truth the whole marker, so they can differ at an interval's edge).", "",
          rerun_line(info), ""]
    return "\n".join(L)


def marker_image_size(scene, height_m: float, distance_m: float, views: str) -> tuple[float, float] | None:
    """(width, height) px of the outer marker's image at the rig's nominal pose (no jitter) at
    ``height_m`` / ``distance_m``, in the first of ``views`` ('mirror', 'forward',
    'mirror+forward') that has all of it; None when 'blind' or none does."""
    from mirrorbench.dataset.groundtruth import frame_ground_truth

    if views == "blind":
        return None
    sd = scene.with_overrides({"rig.height_m": height_m, "rig.distance_m": distance_m})
    recs = {g["view"]: g for g in frame_ground_truth(sd, sd.T_world_body(), sd.T_world_marker())
            if g["marker"] == "outer" and g["in_view"]}
    for v in views.split("+"):
        if v in recs:
            w, h = np.ptp(np.asarray(recs[v]["corners_px"], float), axis=0)
            return float(w), float(h)
    return None


def _detection_lines(chk, info) -> list[str]:
    """Detection at the points where the ground truth has the whole marker in a view, per view,
    with the marker's image size there, and what the frames' poses were (from the tables)."""
    dets = [c[len("frames_"):] for c in chk.columns if c.startswith("frames_")]
    seen = chk[chk["gt_views_whole_marker"] != "blind"]
    if seen.empty or not dets:
        return []
    L = []
    for view in ("mirror", "forward"):
        sub = seen[seen["gt_views_whole_marker"].str.contains(view)]
        if sub.empty:
            continue
        per = []
        for det in dets:
            kn = [tuple(int(x) for x in s.split("/")) for s in sub[f"frames_{det}"] if s != "–"]
            per.append(f"{det} {sum(k for k, _ in kn)} of {sum(n for _, n in kn)}")
        sizes = ", ".join(f"{r.marker_px} px at {r.height_m:g} m / {r.distance_m:g} m" for r in sub.itertuples())
        L.append(f"- {view} view ({len(sub)} points): decoded in " + "; ".join(per) + " frames; the marker "
                 f"{sizes} (cells {sub['cell_px'].min():.1f}-{sub['cell_px'].max():.1f} px along the shorter side).")
    sc = info.get("scene", {}).get("motion", {})
    jit_mm, jit_deg = 1000 * float(sc.get("jitter_position_m", 0.0)), float(sc.get("jitter_angle_deg", 0.0))
    if jit_mm > 0 or jit_deg > 0:
        L.append(f"\nEvery frame is its own pose (hover jitter {jit_mm:g} mm / {jit_deg:g} deg, 1 sigma, as in "
                 "Table 1): on a clean render, whether OpenCV decodes a floor marker this foreshortened turns on "
                 "its sub-pixel placement (decoded 2 cm nearer and farther, missed in between, at any spp; "
                 "`experiments/coverage.toml` gives the measurements), so frames of one exact pose decode or "
                 "miss together and a point's rate needs distinct poses.")
    else:
        L.append("\nAll frames of a point are ONE pose (no hover jitter): on a clean render whether OpenCV "
                 "decodes a foreshortened floor marker turns on its sub-pixel placement, so a point's frames "
                 "decode or miss together; its rate is one pose's outcome, not a detection rate.")
    return L + [""]


#: The blind spot's ends are "in proportion to the height" when their ratio to it varies by less than this.
PROPORTION_TOL = 0.10


def _blind_spot_lines(cdf) -> list[str]:
    """How the blind spot changes with height, from the table (no claim the numbers do not make)."""
    b = cdf[cdf["blind_near_m"].notna()]
    if len(b) < 2:
        return []
    h = b["height_m"].to_numpy(float)
    near, far = b["blind_near_m"].to_numpy(float), b["blind_far_m"].to_numpy(float)
    width = far - near
    grows = bool((np.diff(near) > 0).all() and (np.diff(far) > 0).all())
    rn, rf = near / h, far / h
    prop = (np.ptp(rn) / rn.mean() < PROPORTION_TOL) and (np.ptp(rf) / rf.mean() < PROPORTION_TOL)
    text = ("The blind spot " + ("grows with height" if grows else "does not grow steadily with height")
            + f": {near[0]:.2f}-{far[0]:.2f} m at {h[0]:g} m, {near[-1]:.2f}-{far[-1]:.2f} m at {h[-1]:g} m "
            f"(width {width[0]:.2f} m -> {width[-1]:.2f} m); its ends lie at {rn.min():.2f}-{rn.max():.2f} and "
            f"{rf.min():.2f}-{rf.max():.2f} times the height"
            + (f", i.e. in proportion to it within {PROPORTION_TOL * 100:g} %" if prop else "")
            + ". A drone approaching a marker loses it between the forward and the top view over that stretch "
            "(the paper's Figure 15b).")
    return [text, ""]


