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

from mirrorbench.bench import plots
from mirrorbench.bench.analysis import DROP_THRESHOLD, X_COL, drop_off, realism_tables
from mirrorbench.bench.markdown import METHOD_ROWS, fmt, md_table, setup_lines
from mirrorbench.bench.paper import PAPER_DISTANCES_CM, PAPER_TABLE1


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
        plots.realism_gain(gain, out / "realism_cra_gain.png")
    crops = contact_sheet(info, variants, out / "realism_crops.png")
    text = _readme(info, long, wide, fp, gain, variants, detectors, PAPER_DISTANCES_CM, PAPER_TABLE1)
    if crops:
        text = text.replace("![detection rate by variant](realism_detection_rate.png)\n",
                            "![detection rate by variant](realism_detection_rate.png)\n\n"
                            f"What the detector sees: the marker in frame 0 at {crops} cm, one crop per variant "
                            "(from the cached datasets, 3x nearest-neighbour):\n\n![crops](realism_crops.png)\n")
    return text


def contact_sheet(info, variants, path: Path, distance_cm: int = 340, half=(36, 60), zoom: int = 3):
    """Crops (uint8 gray, ``zoom`` x) around the marker, frame 0 at ``distance_cm`` (else the nearest
    distance), one per variant, labelled; from the datasets named in run.json. Returns the distance
    used, or None when a dataset is missing (the report then has no crops)."""
    import cv2

    from mirrorbench.dataset.reader import load_dataset

    ds = [d for d in info.get("datasets", []) if "variant" in d and X_COL in d]
    if not ds:
        return None
    dists = sorted({round(d[X_COL] * 100) for d in ds})
    dc = min(dists, key=lambda x: abs(x - distance_cm))
    tiles = []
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
        crop = pad[c[1]:c[1] + 2 * half[0], c[0]:c[0] + 2 * half[1]]
        crop = cv2.resize(crop, None, fx=zoom, fy=zoom, interpolation=cv2.INTER_NEAREST)
        crop = cv2.copyMakeBorder(crop, 22, 2, 2, 2, cv2.BORDER_CONSTANT, value=255)
        cv2.putText(crop, v, (4, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.55, 0, 1, cv2.LINE_AA)
        tiles.append(crop)
    cols = 5
    while len(tiles) % cols:
        tiles.append(np.full_like(tiles[0], 255))
    rows = [np.hstack(tiles[i:i + cols]) for i in range(0, len(tiles), cols)]
    cv2.imwrite(str(path), np.vstack(rows))
    return dc


def _settings_lines(info, variants) -> list[str]:
    """The effects' settings with units and sources, read from the variants' scenes in run.json."""
    vs = info.get("variant_scenes") or {}
    pick = lambda pred: next((vs[v] for v in variants if v in vs and pred(vs[v])), None)  # noqa: E731
    L = ["**Settings and where they come from** (SI units; sources in `mirrorbench/sensor/config.py`, "
         "`mirrorbench/optics/camera.py` and the experiment file):", ""]
    lens = pick(lambda s: (s["camera"].get("aperture_radius_m") or 0) > 0)
    if lens:
        c = lens["camera"]
        L.append(f"- Thin lens: aperture radius {c['aperture_radius_m'] * 1000:.2f} mm (f = 3.47 mm at f/2.2, "
                 f"the Tello's lens), focus {c.get('focus_distance_m') or 1.45:g} m (preset); baseline: pinhole.")
    sen = pick(lambda s: s["sensor"]["enabled"])
    if sen:
        x = sen["sensor"]
        L.append(f"- Sensor (OV5647-class, the Tello's 5 MP 1/4\" sensor): {x['exposure']} exposure toward "
                 f"{x['ae_target']:g} of full scale (middle grey), lag {x['ae_time_constant_frames']:g} frames, "
                 f"at most {x['ae_max_exposure_s'] * 1000:.1f} ms and gain {x['ae_max_gain']:g}; full well "
                 f"{x['full_well_e']:.0f} e- and read noise {x['read_noise_e']:.2f} e- per native pixel "
                 f"(datasheet: 4.3 ke-, 68 dB dynamic range), {x['pixels_per_stream_pixel']:.2f} native pixels per "
                 f"stream pixel (2592 -> 960 columns), {x['adc_bits']}-bit ADC, black level "
                 f"{x['black_level_dn']:g} DN, {x['tone']} tone curve, QE {x['quantum_efficiency']:g}, "
                 f"f/{x['f_number']:g}.")
    vid = pick(lambda s: s["video"]["codec"] != "none")
    if vid:
        v = vid["video"]
        L.append(f"- Link: {v['codec']} at {v['bitrate_bps'] / 1e6:g} Mbit/s for 960x720 (the SDK's setbitrate "
                 f"offers 1-5 Mbit/s), {v['fps']} fps, GOP {v['gop_frames']} frames (1 s), libx264 "
                 f"{v['preset']} zerolatency, {v['profile']} profile.")
    mot = pick(lambda s: s["sensor"]["blur"]["enabled"])
    if mot:
        b = mot["sensor"]["blur"]
        L.append(f"- Motion blur: vibration {b['vibration_deg']:g} deg and {b['vibration_m'] * 1000:g} mm amplitude "
                 f"per axis at {b['vibration_hz']:g} Hz (a micro drone's rotor rate; the amplitude is the rig's "
                 f"frame-to-frame jitter), {b['subframes']} sub-frame poses over the exposure (the AE's exposure "
                 f"time with the sensor on, else {mot['sensor']['exposure_time_s'] * 1000:g} ms); the frame's "
                 "samples are split over the sub-frames, so it costs no extra render time.")
    for v in variants:
        sc = vs.get(v)
        if sc and sc["lighting"]["kind"] == "outdoor":
            li = sc["lighting"]
            L.append(f"- `{v}`: sun {li['sun_elevation_deg']:g} deg up at azimuth {li['sun_azimuth_deg']:g} deg, "
                     f"{li['sun_irradiance']:g} W m^-2 direct normal (Meinel clear-sky model 1353 x 0.7^(AM^0.678)), "
                     f"sky radiance {li['sky_radiance']:g} (diffuse horizontal ~ pi x that in W m^-2), "
                     f"floor {sc['floor']['texture']}, emitters x {li['scale']:g} to stand in for the exposure "
                     "(white paper at ~0.5 linear, as under the office panels).")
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


def _readme(info, long, wide, fp, gain, variants, detectors, paper_d, paper):
    e = info["experiment"]
    labels = METHOD_ROWS
    dists = sorted(long["distance_cm"].unique())
    lines = ["# Realism ablation: which effect moves the Table 1 curve", "",
             "The Table 1 rig (camera 150 cm up, 25 cm nested marker flat on the floor) rendered with a clean "
             "baseline and each realism effect switched on ALONE, then ALL TOGETHER. Every variant has the same "
             "poses and seeds; only its effect differs.", "", "## Setup", ""]
    lines += setup_lines(info)
    lines += [f"- Variants (scene overrides on top of the experiment's `[scene_overrides]`, which set the clean "
              f"baseline: pinhole, sensor off, lossless, no blur); the settings' sources are in "
              f"`{os.path.normpath(info.get('experiment_file', ''))}` next to each variant and in "
              "`mirrorbench/sensor/config.py`:", ""]
    lines.append(md_table(["variant", "overrides"], [[f"`{v}`", _override_text(e["variants"].get(v))]
                                                     for v in variants]))
    lines += [""] + _settings_lines(info, variants) + ["", "A frame is a *success* when a marker (outer or inner) is detected with all four corners within "
              "max(2 px, 5 % of its side) of the ground truth; the detection rate is successes / frames in which "
              "a view contains the whole marker (all frames here). A *false positive* is a detection matching no "
              "ground-truth marker in its view.", "", "## Detection rate by variant", ""]
    for det in detectors:
        lines += [f"**{labels.get(det, det)}** (drop-off: first distance from which the rate stays below "
                  f"{DROP_THRESHOLD:g} x the variant's best)", ""]
        rows = []
        for v in variants:
            w = wide[(wide["variant"] == v) & (wide["detector"] == det)]
            if not len(w):
                continue
            w = w.iloc[0]
            rows.append([f"`{v}`"] + [fmt(w.get(f"{d}cm")) for d in dists] + [fmt(w["mean_visible"]),
                        _drop_text(w, short=True)])
        lines.append(md_table(["variant"] + [f"{d} cm" for d in dists] + ["mean", "drop-off"], rows))
        lines.append("")
    lines += ["![detection rate by variant](realism_detection_rate.png)", ""]

    if len(gain):
        lines += ["## CRA gain", "", md_table(
            ["variant", "OpenCV + CRA mean", "OpenCV mean", "CRA gain", "largest gain (at)"],
            [[f"`{r.variant}`", fmt(r.mean_rate_opencv_cra), fmt(r.mean_rate_opencv), f"{r.cra_gain:+.3f}",
              f"{r.cra_gain_max:+.2f} ({r.cra_gain_max_at_cm} cm)" if math.isfinite(r.cra_gain_max) else "–"]
             for r in gain.itertuples()]), "", "![CRA gain](realism_cra_gain.png)", ""]

    lines += ["## False positives", "",
              "Frames with at least one false detection (`fp_rate`) and false detections per frame, over all "
              "distances; the last columns split the false detections by the method that produced them.", ""]
    lines.append(md_table(["variant", "detector", "frames", "fp_rate", "false / frame", "by OpenCV", "by CRA",
                            "the marker's own ID", "anything else"],
                           [[f"`{r.variant}`", labels.get(r.detector, r.detector), int(r.n_frames),
                             f"{r.fp_rate:.3f}", f"{r.fp_per_frame:.3f}", int(r.n_false_opencv), int(r.n_false_cra),
                             int(r.n_false_marker_id), int(r.n_false_other)]
                            for r in fp.itertuples()]))
    lines += ["", "*The marker's own ID*: the marker was decoded but a corner lies outside the tolerance (a "
              "mislocated true detection, scored as false); *anything else*: another ID or an ID-less CRA quad "
              "(clutter, shadow edges)."]
    lines += ["", "## Comparison with the paper's Table 1", ""]
    lines += _comparison(long, wide, fp, gain, variants, paper_d, paper, info)
    lines += ["", "Files: `realism.csv` (rate per variant x detector x distance), `realism_points.csv` (long form "
              "with CIs, found rate, false positives, corner RMSE), `false_positives.csv`, `cra_gain.csv`, "
              "`points.csv`, `frames.parquet` / `detections.parquet` / `poses.parquet`.", "",
              "Regenerate this report from the tables with `mirrorbench report reports/realism`; rerun with "
              "`mirrorbench run experiments/realism.toml` (cached datasets are reused; `--quick` for a smoke run)."]
    return "\n".join(lines) + "\n"


def _comparison(long, wide, fp, gain, variants, paper_d, paper, info=None):
    out = []
    pa = dict(zip(paper_d, paper["OpenCV + CRA"]))
    pb = dict(zip(paper_d, paper["OpenCV"]))
    best = max(paper["OpenCV + CRA"])
    p_drop = drop_off(np.array(paper_d), np.array(paper["OpenCV + CRA"]))
    dists = sorted(long["distance_cm"].unique())
    out.append(f"- **Paper's shape.** Its OpenCV + CRA rate holds at 75-86 fps up to 340 cm, falls to "
               f"{pa[360]:g} / {pa[380]:g} / {pa[400]:g} / {pa[420]:g} fps at 360-420 cm "
               f"(below half its best, {best:g} fps, from {p_drop:.0f} cm); OpenCV alone: "
               f"{pb[360]:g} / {pb[380]:g} / {pb[400]:g} / {pb[420]:g}. CRA adds "
               f"{np.mean([pa[d] - pb[d] for d in dists if d in pa]):+.1f} fps on average over our distances "
               f"({', '.join(str(d) for d in dists)} cm), i.e. "
               f"{np.mean([(pa[d] - pb[d]) / pa[d] for d in dists if d in pa]) * 100:.0f} % of its rate.")
    det = "opencv+cra"
    for v in variants:
        w = wide[(wide["variant"] == v) & (wide["detector"] == det)]
        if not len(w):
            continue
        w = w.iloc[0]
        far = ", ".join(f"{d} cm {_f(w.get(f'{d}cm'))}" for d in dists[-3:])
        out.append(f"- `{v}`: mean {_f(w['mean_visible'])}, far end {far}, drop-off {_drop_text(w)}.")
    clean = wide[(wide["variant"] == "clean") & (wide["detector"] == det)]
    if len(clean):
        c = float(clean["mean_visible"].iloc[0])
        moves = []
        for v in variants:
            if v == "clean":
                continue
            w = wide[(wide["variant"] == v) & (wide["detector"] == det)]
            if len(w):
                moves.append((float(w["mean_visible"].iloc[0]) - c, v))
        moves.sort()
        if moves:
            out.append("- **Which effect moves the curve** (mean OpenCV + CRA rate minus the clean baseline's "
                       f"{c:.2f}): " + ", ".join(f"`{v}` {d:+.2f}" for d, v in moves) + ".")
    for v, label in (("clean", "clean baseline"), ("all", "everything together"),
                     ("all_but_shadow", "everything but the shadow")):
        w = wide[(wide["variant"] == v) & (wide["detector"] == det)]
        if len(w):
            out.append(f"- **Drop-off, {label} (`{v}`) vs the paper**: " + _drop_text(w.iloc[0])
                       + f" (paper: from {p_drop:.0f} cm, same criterion applied to its fps).")
    for v in variants:
        w = wide[(wide["variant"] == v) & (wide["detector"] == det)]
        c = wide[(wide["variant"] == "clean") & (wide["detector"] == det)]
        if v != "clean" and len(w) and len(c) and float(c["mean_visible"].iloc[0]) > 0 \
                and float(w["mean_visible"].iloc[0]) <= 0.25 * float(c["mean_visible"].iloc[0]):
            out.append(f"- **`{v}` defeats detection** (mean {float(w['mean_visible'].iloc[0]):.2f} vs clean "
                       f"{float(c['mean_visible'].iloc[0]):.2f}, both detectors" + (
                           "; `realism_crops.png` shows the marker under it" if v in ("shadow", "all") else "")
                       + ")." + (" The shadow's edge runs across the marker's white frame and black border; a "
                                 "likely cause (not examined further here) is that in the shadowed corner the white "
                                 "frame is about as dark as the lit floor, so the outline no longer thresholds to "
                                 "one closed quad. The same board in `all` gives the same result."
                                 if v == "shadow" else ""))
    if len(gain):
        g = {r.variant: r.cra_gain for r in gain.itertuples()}
        out.append("- **CRA gain** in detection rate, ours: " + ", ".join(f"`{v}` {g[v]:+.3f}" for v in variants if v in g)
                   + ". The paper's gain is in fps and includes frames where OpenCV finds nothing at all; ours "
                   "counts extra correctly cornered frames only.")
    fpc = fp[fp["detector"] == det]
    if len(fpc):
        n_other = int(fpc["n_false_other"].sum())
        out.append("- **False positives** (OpenCV + CRA, frames with a false detection): "
                   + ", ".join(f"`{r.variant}` {r.fp_rate:.2f}" for r in fpc.itertuples()) + ". "
                   + (f"Every one of them ({int(fpc['n_false'].sum())}) is the marker's own ID with a corner out of "
                      "tolerance, none a spurious quad: the square-edged clutter (dark floor mats of the marker's "
                      "size, a box, a desk top) and the shadow produced no false detection. OpenCV decodes no clutter, "
                      "and CRA, which runs only on frames where OpenCV finds nothing ("
                      + ", ".join(f"`{r.variant}` {int(r.n_frames_opencv_none)}" for r in fpc.itertuples()
                                  if hasattr(r, "n_frames_opencv_none") and r.n_frames_opencv_none == r.n_frames_opencv_none)
                      + " such frames), returned "
                      + f"{int(fpc['n_cra_detections'].sum())} quads there, every one on the marker: on these "
                      "frames the clutter never passed CRA's candidate tests (a small sample: "
                      f"{int(fpc['n_frames'].iloc[0])} frames per variant, so a false-quad rate below about "
                      f"{3 / max(1, int(fpc['n_frames'].iloc[0])):.2f} per frame is all this run can exclude)."
                      if n_other == 0 else
                      f"{n_other} of {int(fpc['n_false'].sum())} are spurious (another ID or an ID-less CRA quad: "
                      + ", ".join(f"`{r.variant}` {int(r.n_false_other)} in {int(r.n_frames)} frames" for r in fpc.itertuples() if r.n_false_other > 0)
                      + "); the rest are the marker's own ID with a corner out of tolerance (a mislocated true "
                      "detection). CRA runs only on frames where OpenCV finds nothing ("
                      + ", ".join(f"`{r.variant}` {int(r.n_frames_opencv_none)}" for r in fpc.itertuples())
                      + f" such frames) and returned {int(fpc['n_cra_detections'].sum())} quads there."))
    n = int(long["n_visible"].max()) if len(long) else 0
    if n:
        from mirrorbench.bench.scoring import wilson_ci

        lo, hi = wilson_ci(n / 2, n)
        out.append(f"- **Sample size.** {n} frames per point: the 95 % interval of a 0.50 rate is {lo:.2f}-{hi:.2f} "
                   "(`realism_points.csv` has every interval), so single-point differences below about 0.3 are "
                   "within noise; the means over the distances and the consistent far-end trends are what to read.")
    vs = (info or {}).get("variant_scenes") or {}
    mot = next((vs[v] for v in variants if v in vs and vs[v]["sensor"]["blur"]["enabled"]), None)
    if mot:
        from mirrorbench.optics.camera import CameraModel

        b = mot["sensor"]["blur"]
        fy = CameraModel.tello().fy * mot["camera"].get("scale", 1.0)
        single = wide[(wide["detector"] == det) & ~wide["variant"].isin(["clean", "all"])]
        worst = single.sort_values("mean_visible")["variant"].iloc[0] if len(single) else ""
        mv = next((v for v in variants if v in vs and vs[v] is mot), "")
        out.append("- **Motion blur's amplitude is an assumption**"
                   + (" (and blur is the single effect that moves the curve most here)" if worst == mv else "") + ": "
                   f"{b['vibration_deg']:g} deg at {b['vibration_hz']:g} Hz sweeps the image over "
                   f"2 x {b['vibration_deg']:g} deg x fy = {2 * math.radians(b['vibration_deg']) * fy:.1f} px peak to "
                   "peak during the exposure, comparable to one cell of the marker's foreshortened height at 340-420 "
                   "cm. The paper does not give the tripod-mounted Tello's vibration; the value is the rig's assumed "
                   "frame-to-frame jitter reused as the in-frame amplitude (not measured, not fitted). Set "
                   "`sensor.blur.vibration_deg` to a measured value to replace it.")
    return out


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


