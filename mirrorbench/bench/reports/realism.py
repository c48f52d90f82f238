"""The realism-ablation report (``report = "realism"``, ``experiments/realism.toml``).

Reads only the tables a run wrote (``run.json``, ``frames.parquet``, ``detections.parquet`` and the
per point x detector summary of :func:`mirrorbench.bench.results.point_summary`) and writes:

- ``realism.csv``: detection rate per variant x detector (rows) and distance (columns, cm), plus
  the mean over the distances where the marker is visible;
- ``realism_points.csv``: one row per variant x distance x detector: ``detection_rate`` (with its
  95 % Wilson interval ``rate_ci_lo``/``rate_ci_hi``), ``found_rate``, ``fp_rate`` (frames with a
  false detection / frames), ``fp_per_frame``, ``n_visible``, ``corner_rmse_px``,
  ``processing_fps``;
- ``false_positives.csv``: per variant x detector: frames, false detections (all, and by method
  opencv / cra), ``fp_rate`` and ``fp_per_frame``;
- ``cra_gain.csv``: per variant, mean detection rate of OpenCV + CRA minus OpenCV's;
- ``realism_detection_rate.png`` (one panel per detector, one line per variant),
  ``realism_cra_gain.png`` and ``realism_crops.png`` (the marker as each variant renders it, when
  the cached datasets are still there);
- ``README.md`` (settings, tables, comparison with the paper's Table 1 shape).

A variant's *drop-off* is the first distance (in sweep order, from near to far) after which the
detection rate stays below :data:`DROP_THRESHOLD` of that variant's best.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from mirrorbench.bench import paper, plots
from mirrorbench.bench.analysis import DROP_THRESHOLD, X_COL, drop_off, realism_tables
from mirrorbench.bench.paired import paired_detectors
from mirrorbench.bench.markdown import METHOD_ROWS, fmt, md_table, pvalue, rate_ci, rerun_line, settings_text, setup_lines
from mirrorbench.bench.paper import PAPER_DISTANCES_CM, PAPER_TABLE1
from mirrorbench.bench.results import camera_of
from mirrorbench.markers.nested import CELLS


def write(info, frames, poses, dets, pts, out: Path) -> str:
    """Write the realism tables and plots into ``out``; returns the README text."""
    if "variant" not in pts.columns or X_COL not in pts.columns:
        from mirrorbench.errors import InputError

        raise InputError(f"{out}: a realism report needs [variants] and a {X_COL} sweep in the experiment")
    variants = list(info["experiment"].get("variants") or {}) or sorted(pts["variant"].unique())
    detectors = list(info["experiment"]["detectors"])
    long, wide, fp, gain = realism_tables(info, frames, dets, pts)
    long.to_csv(out / "realism_points.csv", index=False, float_format="%.6g")
    wide.to_csv(out / "realism.csv", index=False, float_format="%.4g")
    fp.to_csv(out / "false_positives.csv", index=False, float_format="%.4g")
    gain.to_csv(out / "cra_gain.csv", index=False, float_format="%.4g")
    plots.realism_rates(long, out / "realism_detection_rate.png", variants, detectors)
    if len(gain):
        cg = paired_detectors(_outcomes(info, frames), ["variant"], "opencv+cra", "opencv")
        plots.realism_gain(cg, out / "realism_cra_gain.png", variants)
    crops = contact_sheet(info, variants, out)
    info = {**info, "_crops": crops}
    return _readme(info, pts, long, wide, fp, gain, variants, detectors, PAPER_DISTANCES_CM, PAPER_TABLE1, frames,
                   crops)


CROPS = "realism_crops.parquet"


def contact_sheet(info, variants, out: Path, distance_cm: int = 340, half=(36, 60), zoom: int = 3):
    """``realism_crops.png``: the marker in frame 0 at ``distance_cm`` (else the nearest distance),
    one gray crop per variant, ``zoom`` x nearest-neighbour, labelled. The crops come from the
    datasets named in run.json and are kept in ``realism_crops.parquet`` (variant, distance_cm and
    the uint8 pixels), so a later rebuild without the cache draws the same sheet. Returns the
    distance used, or None when neither the datasets nor the Parquet file hold every variant."""
    import cv2
    import pandas as pd

    got = _crops_from_datasets(info, variants, distance_cm, half)
    pq = out / CROPS
    if got is None and pq.is_file():
        t = pd.read_parquet(pq)
        if set(variants) <= set(t["variant"]):
            t = t.set_index("variant")
            got = (int(t["distance_cm"].iloc[0]),
                   [np.frombuffer(t.loc[v, "pixels"], np.uint8).reshape(int(t.loc[v, "height"]), int(t.loc[v, "width"]))
                    for v in variants])
    if got is None:
        return None
    dc, raw = got
    pd.DataFrame({"variant": list(variants), "distance_cm": dc, "height": [c.shape[0] for c in raw],
                  "width": [c.shape[1] for c in raw], "pixels": [c.tobytes() for c in raw]}).to_parquet(pq, index=False)
    tiles = []
    for v, crop in zip(variants, raw):
        crop = cv2.resize(crop, None, fx=zoom, fy=zoom, interpolation=cv2.INTER_NEAREST)
        crop = cv2.copyMakeBorder(crop, 22, 2, 2, 2, cv2.BORDER_CONSTANT, value=255)
        cv2.putText(crop, v, (4, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.55, 0, 1, cv2.LINE_AA)
        tiles.append(crop)
    cols = 5
    while len(tiles) % cols:
        tiles.append(np.full_like(tiles[0], 255))
    rows = [np.hstack(tiles[i:i + cols]) for i in range(0, len(tiles), cols)]
    cv2.imwrite(str(out / "realism_crops.png"), np.vstack(rows))
    return dc


def _crops_from_datasets(info, variants, distance_cm, half):
    """(distance used, [uint8 crop per variant]) from the cached datasets, or None."""
    import cv2

    from mirrorbench.dataset.reader import load_dataset

    ds = [d for d in info.get("datasets", []) if "variant" in d and X_COL in d]
    if not ds:
        return None
    dists = sorted({round(d[X_COL] * 100) for d in ds})
    dc = min(dists, key=lambda x: abs(x - distance_cm))
    out = []
    for v in variants:
        d = next((d for d in ds if d["variant"] == v and round(d[X_COL] * 100) == dc), None)
        if d is None or not Path(d["dataset"]).is_dir():
            return None
        try:
            _, gt = load_dataset(d["dataset"])
        except Exception:
            return None
        g = gt[(gt["frame"] == gt["frame"].min()) & (gt["marker"] == "outer") & gt["in_view"]]
        if not len(g):
            return None
        g = g.iloc[0]
        img = cv2.imread(str(Path(d["dataset"]) / g["image"]), cv2.IMREAD_GRAYSCALE)
        if img is None:
            return None
        c = np.asarray(g["corners_px"], float).reshape(4, 2).mean(axis=0).round().astype(int)
        pad = cv2.copyMakeBorder(img, half[0], half[0], half[1], half[1], cv2.BORDER_CONSTANT, value=0)
        out.append(np.ascontiguousarray(pad[c[1]:c[1] + 2 * half[0], c[0]:c[0] + 2 * half[1]]))
    return dc, out


def _settings_lines(info, variants) -> list[str]:
    """The effects' settings, read from the variants' scenes in run.json, each with its documented
    meaning and source (the config fields' docs: ``mirrorbench/config/sensor.py``,
    ``mirrorbench/config/scene.py``)."""
    from mirrorbench.config.scene import LightingConfig
    from mirrorbench.config.sensor import BlurConfig, SensorConfig, VideoConfig

    vs = info.get("variant_scenes") or {}
    pick = lambda pred: next((v for v in variants if v in vs and pred(vs[v])), None)  # noqa: E731
    L = ["**Settings** (SI units; each field's meaning and source as documented in "
         "`mirrorbench/config/sensor.py`, `mirrorbench/config/scene.py` and `mirrorbench/config/tello.py`):", ""]
    lens = pick(lambda s: (s["camera"].get("aperture_radius_m") or 0) > 0)
    if lens:
        base, recorded = camera_of(info)
        c = vs[lens]["camera"]
        ap = c.get("aperture_radius_m") or base.aperture_radius_m
        focus = c.get("focus_distance_m") or base.focus_distance_m
        n = vs[lens]["sensor"].get("f_number")
        L.append(f"- Thin lens (`{lens}`): aperture radius {ap * 1000:.2f} mm, focus {focus:.2f} m"
                 + ("" if recorded or c.get("focus_distance_m") else " (the current code's preset)")
                 + (f"; with the sensor's f/{n:g} that is a focal length of 2 x radius x N = "
                    f"{2 * ap * n * 1000:.2f} mm" if n else "") + "; baseline: pinhole.")
    sen = pick(lambda s: s["sensor"]["enabled"])
    if sen:
        L.append(f"- Sensor (`{sen}`): " + settings_text(vs[sen]["sensor"], SensorConfig, (
            "exposure", "ae_target", "ae_time_constant_frames", "ae_max_exposure_s", "ae_max_gain", "full_well_e",
            "read_noise_e", "pixels_per_stream_pixel", "adc_bits", "black_level_dn", "tone",
            "quantum_efficiency", "f_number", "pixel_pitch_m")) + ".")
    vid = pick(lambda s: s["video"]["codec"] != "none")
    if vid:
        v = vs[vid]["video"]
        L.append(f"- Link (`{vid}`): " + settings_text(v, VideoConfig, (
            "codec", "bitrate_bps", "fps", "gop_frames", "preset", "profile"))
                 + (f"; a GOP of {v['gop_frames'] / v['fps']:g} s" if v.get("fps") else "") + ".")
    mot = pick(lambda s: s["sensor"]["blur"]["enabled"])
    if mot:
        b = vs[mot]["sensor"]["blur"]
        L.append(f"- Motion blur (`{mot}`): " + settings_text(b, BlurConfig, (
            "vibration_deg", "vibration_m", "vibration_hz", "subframes", "rolling_shutter"))
                 + "; the exposure is the AE's exposure time with the sensor on, else `sensor.exposure_time_s` = "
                 f"{vs[mot]['sensor']['exposure_time_s'] * 1000:g} ms; the frame's samples are split over the "
                 "sub-frames.")
    for v in variants:
        sc = vs.get(v)
        if sc and sc["lighting"]["kind"] == "outdoor":
            L.append(f"- `{v}`: " + settings_text(sc["lighting"], LightingConfig, (
                "sun_elevation_deg", "sun_azimuth_deg", "sun_irradiance", "sky_radiance", "scale"))
                     + f"; floor {sc['floor']['texture']}.")
    base = vs.get("clean")
    if base:
        pan = base["lighting"]["panels"]
        L.append(f"- Indoor (all other variants): {len(pan)} ceiling LED panels "
                 + ", ".join(f"{p['size_m'][0]:g} x {p['size_m'][1]:g} m at {p['position_m'][2]:g} m, radiance "
                             f"{p['radiance']:g}" for p in pan)
                 + f", ambient {base['lighting']['ambient']:g}; floor {base['floor']['texture']}.")
    return L


def _override_text(ov: dict) -> str:
    from mirrorbench.bench.experiment import flatten

    items = flatten(ov or {})
    if not items:
        return "(baseline only)"
    parts = []
    for k, v in items:
        if k == "distractors":
            parts.append(f"`distractors`: {len(v)} boxes/slabs")
        else:
            parts.append(f"`{k}` = {v}")
    return "; ".join(parts)


def _readme(info, pts, long, wide, fp, gain, variants, detectors, paper_d, paper_fps, frames, crops):
    from mirrorbench.bench import scoring
    from mirrorbench.bench.markdown import effects, effects_phrase

    e = info["experiment"]
    sc = info["scene"]
    labels = METHOD_ROWS
    dists = sorted(long["distance_cm"].unique())
    lines = ["# Realism ablation: what each effect does to the Table 1 curve", "",
             f"The Table 1 rig (camera {sc['rig']['height_m'] * 100:g} cm up, {sc['marker']['side_m'] * 100:g} cm "
             "nested marker flat on the floor) rendered with a `clean` baseline and each realism effect switched "
             "on alone" + (", then together (`all`)" if "all" in variants else "") + ". Every variant has the same "
             "poses and seeds; only its effect differs.", "", "## Setup", ""]
    lines += setup_lines(info, pts)
    base_lens = ("pinhole" if sc["camera"].get("aperture_radius_m") == 0 else "thin lens")
    base_fx = effects_phrase(info) if effects(info) else "sensor off, lossless, no blur"
    lines += [f"- Variants (scene overrides on top of the experiment's `[scene_overrides]`, which set the `clean` "
              f"baseline: {base_lens}, {base_fx}); their sources are noted next to each variant in "
              f"`{os.path.normpath(info.get('experiment_file', ''))}`:", ""]
    lines.append(md_table(["variant", "overrides"], [[f"`{v}`", _override_text(e["variants"].get(v))]
                                                     for v in variants]))
    n_vis, n_all = int(long["n_visible"].sum()), int(long["n_frames"].sum())
    lines += [""] + _settings_lines(info, variants) + [
        "", "A frame is a *success* when a marker (outer or inner) is detected with all four corners within "
        f"max({scoring.MIN_TOL_PX:g} px, {scoring.REL_TOL * 100:g} % of its side) of the ground truth; the detection "
        "rate is successes / frames in which a view contains the whole marker ("
        + ("all frames here" if n_vis == n_all else f"{n_vis} of {n_all} frame x detector pairs here")
        + "), with its 95 % Wilson interval. A *false positive* is a detection matching no ground-truth marker in "
        "its view.", "", "## Detection rate by variant", ""]
    for det in detectors:
        lines += [f"**{labels.get(det, det)}**: rate [95 % Wilson interval] at each distance "
                  f"(n = {_n_text(long[long['detector'] == det])} frames per cell); drop-off: first distance from "
                  f"which the rate stays below {DROP_THRESHOLD:g} x the variant's best", ""]
        rows = []
        for v in variants:
            w = wide[(wide["variant"] == v) & (wide["detector"] == det)]
            if not len(w):
                continue
            w = w.iloc[0]
            g = long[(long["variant"] == v) & (long["detector"] == det)].set_index("distance_cm")
            rows.append([f"`{v}`"] + [rate_ci(g.loc[d, "detection_rate"], g.loc[d, "rate_ci_lo"], g.loc[d, "rate_ci_hi"])
                                      if d in g.index else "–" for d in dists]
                        + [fmt(w["mean_visible"]), _drop_text(w, short=True)])
        lines.append(md_table(["variant"] + [f"{d} cm" for d in dists] + ["mean", "drop-off"], rows))
        lines.append("")
    lines += ["![detection rate by variant](realism_detection_rate.png)", ""]
    if crops:
        lines += [f"What the detector sees: the marker in frame 0 at {crops} cm, one crop per variant (3x "
                  "nearest-neighbour; `realism_crops.parquet` keeps the pixels):", "", "![crops](realism_crops.png)", ""]
    oc = _outcomes(info, frames)
    if len(gain):
        cg = paired_detectors(oc, ["variant"], "opencv+cra", "opencv").set_index("variant")
        lines += ["## CRA gain", "",
                  "OpenCV + CRA minus OpenCV on the same frames (paired over all distances; exact McNemar test of "
                  "the frames only one of them gets right):", "", md_table(
                      ["variant", "OpenCV + CRA mean", "OpenCV mean", "CRA gain, paired [95 % CI]", "only +CRA / only OpenCV",
                       "McNemar", "largest gain (at)"],
                      [[f"`{r.variant}`", fmt(r.mean_rate_opencv_cra), fmt(r.mean_rate_opencv),
                        _diff_text(cg.loc[r.variant]) if r.variant in cg.index else "–",
                        f"{int(cg.loc[r.variant, 'n10'])} / {int(cg.loc[r.variant, 'n01'])}" if r.variant in cg.index else "–",
                        pvalue(cg.loc[r.variant, "p_mcnemar"]) if r.variant in cg.index else "–",
                        f"{r.cra_gain_max:+.2f} ({r.cra_gain_max_at_cm} cm)" if math.isfinite(r.cra_gain_max) else "–"]
                       for r in gain.itertuples()]), "", "![CRA gain](realism_cra_gain.png)", ""]

    lines += ["## False positives", "",
              "Frames with at least one false detection (`fp_rate`) and false detections per frame, over all "
              "distances; the last columns split the false detections by the method that produced them.", ""]
    lines.append(md_table(["variant", "detector", "frames", "fp_rate [95 % CI]", "false / frame", "by OpenCV", "by CRA",
                           "the marker's own ID", "anything else"],
                          [[f"`{r.variant}`", labels.get(r.detector, r.detector), int(r.n_frames),
                            _fp_ci(r), f"{r.fp_per_frame:.3f}", int(r.n_false_opencv),
                            int(r.n_false_cra), int(r.n_false_marker_id), int(r.n_false_other)]
                           for r in fp.itertuples()]))
    lines += ["", "*The marker's own ID*: the marker was decoded but a corner lies outside the tolerance (a "
              "mislocated true detection, scored as false); *anything else*: another ID or an ID-less CRA quad."]
    lines += ["", "## Comparison with the paper's Table 1", ""]
    lines += _comparison(long, wide, fp, gain, variants, paper_d, paper_fps, info, oc, frames)
    lines += ["", "Files: `realism.csv` (rate per variant x detector x distance), `realism_points.csv` (long form "
              "with CIs, found rate, false positives, corner RMSE), `false_positives.csv`, `cra_gain.csv`, "
              "`points.csv`, `frames.parquet` / `detections.parquet` / `poses.parquet`.", "", rerun_line(info)]
    return "\n".join(lines) + "\n"


#: A variant "defeats detection" when its mean rate is at most this fraction of the clean baseline's.
DEFEAT_FRACTION = 0.25
#: The paper's rate "holds" while it stays within this fraction of its best (a description of its
#: curve's shape, not a fitted parameter).
PLATEAU_FRACTION = 0.85


def _n_text(g) -> str:
    lo, hi = int(g["n_visible"].min()), int(g["n_visible"].max())
    return f"{lo}" if lo == hi else f"{lo}-{hi}"


def _diff_text(r) -> str:
    return f"{r['diff']:+.3f} [{r['diff_lo']:+.3f}, {r['diff_hi']:+.3f}]"


def _fp_ci(r) -> str:
    from mirrorbench.bench.scoring import wilson_ci

    k = round(r.fp_rate * r.n_frames)
    lo, hi = wilson_ci(k, r.n_frames)
    return rate_ci(r.fp_rate, lo, hi, 3)


def _outcomes(info, frames):
    from mirrorbench.bench.analysis import frame_outcomes, with_points

    oc = with_points(frame_outcomes(frames, ("point",)), info)
    return oc.drop(columns=["point"])


def _comparison(long, wide, fp, gain, variants, paper_d, paper_fps, info, oc, frames):
    from mirrorbench.bench.paired import paired_summary

    out = []
    pa = dict(zip(paper_d, paper_fps["OpenCV + CRA"]))
    pb = dict(zip(paper_d, paper_fps["OpenCV"]))
    best = max(paper_fps["OpenCV + CRA"])
    p_drop = drop_off(np.array(paper_d), np.array(paper_fps["OpenCV + CRA"]))
    dists = sorted(long["distance_cm"].unique())
    plateau = []
    for d in paper_d:
        if pa[d] < PLATEAU_FRACTION * best:
            break
        plateau.append(d)
    rest = [d for d in paper_d if d > plateau[-1]] if plateau else list(paper_d)
    ours = [d for d in dists if d in pa]
    out.append(f"- **Paper's shape** ({paper.TABLE1_SOURCE}). Its OpenCV + CRA rate stays within "
               f"{(1 - PLATEAU_FRACTION) * 100:.0f} % of its best ({best:g} fps) up to {plateau[-1]} cm "
               f"({min(pa[d] for d in plateau):.0f}-{max(pa[d] for d in plateau):.0f} fps), then falls to "
               + " / ".join(f"{pa[d]:g}" for d in rest) + f" fps at {rest[0]}-{rest[-1]} cm (below half its best from "
               f"{p_drop:.0f} cm); OpenCV alone: " + " / ".join(f"{pb[d]:g}" for d in rest) + "."
               + (f" CRA adds {np.mean([pa[d] - pb[d] for d in ours]):+.1f} fps on average over our distances "
                  f"({', '.join(str(d) for d in ours)} cm), i.e. "
                  f"{np.mean([(pa[d] - pb[d]) / pa[d] for d in ours]) * 100:.0f} % of its rate." if ours else ""))
    det = "opencv+cra"
    for v in variants:
        w = wide[(wide["variant"] == v) & (wide["detector"] == det)]
        if not len(w):
            continue
        w = w.iloc[0]
        g = long[(long["variant"] == v) & (long["detector"] == det)]
        k, n = int(round((g["detection_rate"] * g["n_visible"]).sum())), int(g["n_visible"].sum())
        far = ", ".join(f"{d} cm {_f(w.get(f'{d}cm'))}" for d in dists[-3:])
        from mirrorbench.bench.markdown import wilson_text

        out.append(f"- `{v}`: {wilson_text(k, n)} over all distances, far end {far}, drop-off {_drop_text(w)}.")
    if "clean" in variants:
        moves = []
        for v in variants:
            if v == "clean":
                continue
            t = paired_summary(oc, frames_with_points(info, frames), [], "variant", v, "clean", n_boot=200)
            t = t[t["detector"] == det]
            if len(t):
                moves.append((float(t["diff"].iloc[0]), v, t.iloc[0]))
        if moves:
            out += _effect_lines(moves, long, det)
    for v, label in (("clean", "clean baseline"), ("all", "everything together"),
                     ("all_but_shadow", "everything but the shadow")):
        w = wide[(wide["variant"] == v) & (wide["detector"] == det)]
        if len(w):
            out.append(f"- **Drop-off, {label} (`{v}`) vs the paper**: " + _drop_text(w.iloc[0])
                       + f" (paper: from {p_drop:.0f} cm, same criterion applied to its fps).")
    c = wide[(wide["variant"] == "clean") & (wide["detector"] == det)]
    for v in variants:
        w = wide[(wide["variant"] == v) & (wide["detector"] == det)]
        if v != "clean" and len(w) and len(c) and float(c["mean_visible"].iloc[0]) > 0 \
                and float(w["mean_visible"].iloc[0]) <= DEFEAT_FRACTION * float(c["mean_visible"].iloc[0]):
            both = all(float(wide[(wide["variant"] == v) & (wide["detector"] == d)]["mean_visible"].iloc[0])
                       <= DEFEAT_FRACTION * float(wide[(wide["variant"] == "clean") & (wide["detector"] == d)]["mean_visible"].iloc[0])
                       for d in set(wide["detector"]))
            out.append(f"- **`{v}` defeats detection** (mean {float(w['mean_visible'].iloc[0]):.2f} vs clean "
                       f"{float(c['mean_visible'].iloc[0]):.2f}: at most {DEFEAT_FRACTION:g} x the baseline, "
                       + ("for every detector" if both else "for OpenCV + CRA") + ")"
                       + ("; `realism_crops.png` shows the marker under it." if (info.get("_crops") and v in variants) else "."))
    fpc = fp[fp["detector"] == det]
    if len(fpc):
        n_other = int(fpc["n_false_other"].sum())
        n_fr = int(fpc["n_frames"].iloc[0])
        vs = info.get("variant_scenes") or {}
        clutter = ", ".join(f"`{v}` {len(vs[v].get('distractors', []))}" for v in variants if v in vs)
        out.append("- **False positives** (OpenCV + CRA, frames with a false detection): "
                   + ", ".join(f"`{r.variant}` {r.fp_rate:.2f}" for r in fpc.itertuples()) + ". "
                   + (f"Every one of them ({int(fpc['n_false'].sum())}) is the marker's own ID with a corner out of "
                      f"tolerance, none a spurious quad, though the scenes hold distractor boxes/slabs ({clutter}). "
                      "CRA, which runs only on frames where OpenCV finds nothing ("
                      + ", ".join(f"`{r.variant}` {int(r.n_frames_opencv_none)}" for r in fpc.itertuples()
                                  if hasattr(r, "n_frames_opencv_none") and r.n_frames_opencv_none == r.n_frames_opencv_none)
                      + f" such frames), returned {int(fpc['n_cra_detections'].sum())} quads there, every one on the "
                      f"marker. With 0 spurious quads in {n_fr} frames per variant, the 95 % upper bound of the "
                      f"spurious-quad rate is {1 - 0.05 ** (1 / max(1, n_fr)):.3f} per frame (exact, one-sided)."
                      if n_other == 0 else
                      f"{n_other} of {int(fpc['n_false'].sum())} are spurious (another ID or an ID-less CRA quad: "
                      + ", ".join(f"`{r.variant}` {int(r.n_false_other)} in {int(r.n_frames)} frames"
                                  for r in fpc.itertuples() if r.n_false_other > 0)
                      + "); the rest are the marker's own ID with a corner out of tolerance (a mislocated true "
                      "detection). CRA runs only on frames where OpenCV finds nothing ("
                      + ", ".join(f"`{r.variant}` {int(r.n_frames_opencv_none)}" for r in fpc.itertuples())
                      + f" such frames) and returned {int(fpc['n_cra_detections'].sum())} quads there."))
    n = int(long["n_visible"].max()) if len(long) else 0
    if n:
        from mirrorbench.bench.scoring import wilson_ci

        lo, hi = wilson_ci(n / 2, n)
        n_var = int(long[(long["variant"] == variants[0]) & (long["detector"] == det)]["n_visible"].sum())
        text = (f"- **Sample size.** {n} frames per point: the 95 % interval of a 0.50 rate is {lo:.2f}-{hi:.2f} "
                f"(every interval is in the tables and `realism_points.csv`); the paired comparisons above use the "
                f"{n_var} frames of a variant over all distances.")
        c = wide[(wide["variant"] == "clean") & (wide["detector"] == det)]
        if len(c) and n_var:
            p1 = float(c["mean_visible"].iloc[0])
            pw = detectable_power(p1, n_var)
            if pw is not None:
                need = frames_for_power(p1)
                n_pts = len(long[(long["variant"] == "clean") & (long["detector"] == det)])
                text += (f" To detect a drop of {DETECTABLE_DIFF:g} from the clean rate {p1:.2f} (two-sided, "
                         f"{ALPHA:g}) these {n_var} frames per variant had power {pw:.2f}; "
                         f"{POWER_TARGET * 100:.0f} % needs {need} frames per variant"
                         + (f", {math.ceil(need / n_pts)} per point over the {n_pts} distances" if n_pts else "")
                         + " (two independent proportions, arcsine effect size, statsmodels `NormalIndPower`: "
                         "conservative for these paired frames).")
        out.append(text)
    vsc = info.get("variant_scenes") or {}
    mot = next((v for v in variants if v in vsc and vsc[v]["sensor"]["blur"]["enabled"]), None)
    if mot:
        s = vsc[mot]
        b = s["sensor"]["blur"]
        fy = camera_of(info)[0].fy
        sweep = 2 * math.radians(b["vibration_deg"]) * fy
        far = dists[-3:]
        cells = []
        for d in far:
            f = frames[(frames["marker"] == "outer") & frames["in_view"] & (frames["variant"] == mot)
                       & ((frames["rig.distance_m"] * 100).round() == d)] if "variant" in frames.columns else frames[:0]
            if len(f):
                h = s["rig"]["height_m"]
                cells.append(f"{float(f['side_px'].median()) * h / math.hypot(h, d / 100) / CELLS:.1f} px at {d} cm")
        jit = s["motion"]["jitter_angle_deg"]
        out.append(f"- **Motion blur's amplitude is an assumption**: {b['vibration_deg']:g} deg at "
                   f"{b['vibration_hz']:g} Hz sweeps the image over 2 x {b['vibration_deg']:g} deg x fy = "
                   f"{sweep:.1f} px peak to peak during the exposure"
                   + (f"; one cell of the marker, foreshortened, is about {', '.join(cells)} (median side x "
                      "sin(elevation) / cells across)" if cells else "")
                   + ". The paper does not give the tripod-mounted Tello's vibration; "
                   + (f"the value equals the rig's frame-to-frame jitter (`motion.jitter_angle_deg` = {jit:g} deg), "
                      "reused as the in-frame amplitude (not measured, not fitted)." if jit == b["vibration_deg"] else
                      f"the rig's frame-to-frame jitter is {jit:g} deg (`motion.jitter_angle_deg`).")
                   + " Set `sensor.blur.vibration_deg` to a measured value to replace it.")
    return out


#: The difference in detection rate the study should detect, its power and level (the sample-size
#: statement of the README and the ``frames`` of ``experiments/realism.toml``).
DETECTABLE_DIFF = 0.15
POWER_TARGET = 0.8
ALPHA = 0.05


def detectable_power(p_clean: float, n: int, diff: float = DETECTABLE_DIFF, alpha: float = ALPHA):
    """Power of n frames per variant to detect a drop of ``diff`` from the clean rate ``p_clean``
    (two independent proportions, Cohen's arcsine h, statsmodels ``NormalIndPower``, two-sided);
    None when the drop leaves [0, 1]."""
    from statsmodels.stats.power import NormalIndPower
    from statsmodels.stats.proportion import proportion_effectsize

    if not 0 <= p_clean - diff <= 1 or n < 1:
        return None
    h = abs(float(proportion_effectsize(p_clean, p_clean - diff)))
    return float(NormalIndPower().power(effect_size=h, nobs1=n, alpha=alpha, ratio=1.0))


def frames_for_power(p_clean: float, diff: float = DETECTABLE_DIFF, power: float = POWER_TARGET,
                     alpha: float = ALPHA) -> int:
    """Frames per variant for ``power`` against a drop of ``diff`` from ``p_clean`` (the inverse of
    :func:`detectable_power`, ``NormalIndPower().solve_power``, rounded up)."""
    from statsmodels.stats.power import NormalIndPower
    from statsmodels.stats.proportion import proportion_effectsize

    h = abs(float(proportion_effectsize(p_clean, p_clean - diff)))
    return int(math.ceil(float(np.squeeze(NormalIndPower().solve_power(effect_size=h, power=power, alpha=alpha,
                                                                        ratio=1.0)))))


def _effect_lines(moves, long, det) -> list[str]:
    """Each effect against ``clean``, in the experiment's order (not ranked), and what this n can
    and cannot say: which differences are significant, where the approximate interval and the exact
    test disagree, and the smallest difference that could reach significance."""
    from mirrorbench.bench.paired import mcnemar_exact

    sig = [(v, r) for _, v, r in moves if r["p_mcnemar"] < ALPHA]
    odd = [v for _, v, r in moves if r["p_mcnemar"] >= ALPHA and (r["diff_lo"] > 0 or r["diff_hi"] < 0)]
    n_pairs = int(moves[0][2]["n"])
    cell = long[(long["detector"] == det)]["n_visible"]
    n_cell = int(cell.max()) if len(cell) else 0
    need = next((m for m in range(1, n_pairs + 1) if mcnemar_exact(m, 0) < ALPHA), None)
    best = min(moves, key=lambda m: m[2]["p_mcnemar"])
    L = ["- **What each effect does** (OpenCV + CRA success, the variant minus `clean` on the same "
         f"{n_pairs} frames over all distances, Newcombe 95 % interval and exact McNemar test; in the experiment's "
         "order, not ranked): " + ", ".join(f"`{v}` {_diff_text(r)} ({pvalue(r['p_mcnemar'])})" for _, v, r in moves)
         + "."]
    if sig:
        L.append(f"- **Significant at the {ALPHA:g} level** (uncorrected for the {len(moves)} comparisons): "
                 + ", ".join(f"`{v}`" for v, _ in sig) + f"; the other {len(moves) - len(sig)} are not, and this "
                 "study does not order them.")
    else:
        L.append(f"- **No effect differs significantly from `clean` at the {ALPHA:g} level** (the smallest p is "
                 f"{best[2]['p_mcnemar']:.2g}, `{best[1]}`; {len(moves)} comparisons, uncorrected), so this study "
                 "cannot say which effect matters most: the list above is not a ranking."
                 + (" " + ", ".join(f"`{v}`" for v in odd) + (" has" if len(odd) == 1 else " have")
                    + " a Newcombe interval that excludes 0 while the exact test is not significant: the "
                    "approximate interval and the exact test disagree at this n; the exact test decides." if odd
                    else ""))
    parts = []
    if n_cell:
        pmin = mcnemar_exact(n_cell, 0)
        parts.append(f"with {n_cell} frames per cell no single-distance comparison can be significant (the smallest "
                     f"exact McNemar p with {n_cell} pairs, all discordant one way, is {pmin:.3g})"
                     if pmin >= ALPHA else f"{n_cell} frames per cell")
    if need is not None:
        parts.append(f"over the {n_pairs} pairs of a variant a difference needs at least {need} discordant pairs, "
                     f"all one way (a difference of {need / n_pairs:.2f}), to reach p < {ALPHA:g}")
    if parts:
        L.append("- **What this n can show:** " + "; ".join(parts) + ".")
    return L


def frames_with_points(info, frames):
    from mirrorbench.bench.analysis import with_points

    return with_points(frames, info)


def _drop_text(w, short: bool = False) -> str:
    """'from 380 cm', 'none within 420 cm' or 'never detected' for a row of the wide table."""
    if w["mean_visible"] == 0:
        return "never detected"
    dd = float(w["drop_off_cm"])
    if not math.isfinite(dd):
        return "none" if short else "none within the sweep"
    return f"{dd:.0f} cm" if short else f"from {dd:.0f} cm"


def _f(v):
    return "–" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.2f}"


