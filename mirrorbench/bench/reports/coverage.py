"""The coverage report (``report = "coverage"``): what each view sees per height, the blind spot,
and a cross-check at the rendered points (``coverage.csv``, ``coverage_check.csv``, plot)."""

from __future__ import annotations

import math

import numpy as np

from mirrorbench.bench.markdown import fmt, md_table, rerun_line, setup_lines
from mirrorbench.bench.results import scene_from_info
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
        seen = {det: pts[(pts.point == r["point"]) & (pts.detector == det)]["seen_in"].iloc[0]
                for det in pts["detector"].unique()}
        check.append({"height_m": h, "distance_m": d, "model_view_of_centre": c.view_at(float(d)),
                      "gt_views_whole_marker": r["views"], **{f"detected_in_{k}": v for k, v in seen.items()}})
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
          "has the WHOLE marker, and where each detector found it.", "",
          md_table(list(chk.columns), [[fmt(v, 2) if isinstance(v, float) else v for v in r]
                                        for r in chk.itertuples(index=False)]), ""]
    agree = sum(1 for r in check if (r["model_view_of_centre"] == "none") == (r["gt_views_whole_marker"] == "blind"))
    L += [f"Model and ground truth agree on blind vs seen at {agree} of {len(check)} points (the model tests the "
          "centre point, the ground truth the whole marker, so they can differ at an interval's edge).", "",
          rerun_line(info), ""]
    return "\n".join(L)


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


