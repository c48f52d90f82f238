"""Markdown helpers shared by the report writers: number formatting, tables, the Setup lines.

Pure functions of ``run.json`` (``info``) and plain values; nothing here reads or writes files.
"""

from __future__ import annotations

import math
import os

#: Report label of each detector name (README tables and plot legends).
METHOD_ROWS = {"opencv+cra": "OpenCV + CRA", "opencv": "OpenCV", "opencv+cra_authors": "OpenCV + CRA (authors)",
               "cra": "CRA", "gt": "GT corners"}


def fmt(v, nd=2):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return f"{v:.{nd}f}"


def sig(v, n=3):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return f"{v:.{n}g}"


def md_table(header, rows):
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def effects(info) -> list[str]:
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


def _sensor_stages(se: dict) -> list[str]:
    """The sensor/ISP stages a run's ``[sensor]`` section switches on, in signal order (sections a
    run.json of an older version lacks are left out)."""
    out = []
    m, fl, isp = se.get("mtf") or {}, se.get("flare") or {}, se.get("isp") or {}
    if m.get("enabled"):
        lens = [f"diffraction at f/{se['f_number']:g}"] if m.get("diffraction", True) else []
        if m.get("aberration_sigma_um"):
            lens.append(f"{m['aberration_sigma_um']:g} um aberration blur")
        if m.get("pixel_fill"):
            lens.append("pixel aperture")
        out.append("lens MTF (" + " + ".join(lens) + ")" if lens else "lens MTF")
    if fl.get("enabled") and fl.get("veiling_glare"):
        out.append(f"{fl['veiling_glare'] * 100:g} % veiling glare")
    out += [f"{se['exposure']} exposure", f"Poisson shot + {se['read_noise_e']:.1f} e- read noise",
            f"{se['adc_bits']}-bit ADC"]
    if isp.get("demosaic", "none") != "none":
        out.append("bilinear demosaic")
    if isp.get("denoise", "none") != "none" and isp.get("denoise_strength"):
        out.append(f"bilateral NR ({isp['denoise_strength']:g} sigma)")
    if isp.get("temporal_weight", 1.0) < 1.0:
        out.append(f"temporal NR (weight {isp['temporal_weight']:g})")
    if isp.get("black_offset"):
        out.append(f"black offset {isp['black_offset'] * 100:.2g} %")
    out.append(f"{se['tone']} tone curve")
    if isp.get("sharpen_amount"):
        out.append(f"unsharp mask {isp['sharpen_amount']:g}")
    return out


def effects_phrase(info) -> str:
    """E.g. 'the sensor/ISP model (auto exposure, shot + read noise), H.264 at 3 Mbit/s (GOP 30) and
    vibration motion blur (0.05 deg, 200 Hz)' for the run's base scene."""
    sc = info.get("scene", {})
    eff = effects(info)
    parts = []
    if "sensor" in eff:
        se = sc["sensor"]
        parts.append(f"the sensor/ISP model ({', '.join(_sensor_stages(se))})")
    if "video" in eff:
        v = sc["video"]
        parts.append(f"H.264 at {v['bitrate_bps'] / 1e6:.3g} Mbit/s (GOP {v['gop_frames']}, {v['preset']})"
                     if v["codec"] == "h264" else f"JPEG at quality {v['jpeg_quality']}")
    if "motion" in eff:
        b = sc["sensor"]["blur"]
        parts.append(f"motion blur ({b['vibration_deg']:g} deg / {b['vibration_m'] * 1000:g} mm vibration at "
                     f"{b['vibration_hz']:g} Hz, {b['subframes']} sub-frames"
                     + (", rolling shutter" if b.get("rolling_shutter") else "") + ")")
    if not parts:
        return "no sensor, link or motion effect"
    return ", ".join(parts[:-1]) + (" and " if len(parts) > 1 else "") + parts[-1]


def setup_lines(info, pts=None):
    """The Setup bullet list of a README: experiment, sweep, sampling, detectors, machine, image
    pipeline, provenance (rendering-code hash, stale reuse) and sample sizes (``pts``: the point
    summary, for the visible-frame counts)."""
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
        f"camera pitch {sc['mount']['tilt_down_deg']:g} deg down, mirror tilt {sc['mirror']['tilt_deg']:g} deg; "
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
                 + (effects_phrase(info) if effects(info) else "clean sRGB encoding (no sensor noise, lossless, no motion blur)")
                 + (" (**--clean**)" if info.get("clean") else "") + ".")
    ev = e.get("evaluate", {})
    if any(v for k, v in ev.items() if k != "dist_delta") or any(ev.get("dist_delta", [])):
        lines.append(f"- **Calibration-mismatch mode**: the evaluator's model is perturbed by {ev} "
                     "(renders use the true model).")
    lines += provenance_lines(info)
    if pts is not None:
        lines += sample_lines(info, pts)
    return lines


def dataset_hashes(info) -> list[str]:
    """The rendering-code hash (8 hex digits) of each dataset in run.json, from its cache folder
    name (``<scene>-<config key>-<code hash>``); '?' where the name carries none."""
    out = []
    for d in info.get("datasets", []):
        tail = os.path.basename(str(d.get("dataset", "")).rstrip("/")).rsplit("-", 1)
        out.append(tail[1] if len(tail) == 2 and len(tail[1]) == 8 else "?")
    return out


def provenance_lines(info) -> list[str]:
    """Which rendering code made the data and whether stale datasets were reused (run.json)."""
    code = info.get("dataset_code_hash")
    if not code:
        return ["- Provenance: **not recorded** (run.json has no `dataset_code_hash`): the rendering code "
                "behind these images is unknown."]
    hs = dataset_hashes(info)
    same = sum(h == code[:8] for h in hs)
    other = sorted({h for h in hs if h != code[:8]})
    text = (f"- Provenance: rendering code `{code}` (`dataset_code_hash`: the rendering and ground-truth "
            f"source); {same} of {len(hs)} datasets rendered by it")
    if other:
        text += (f", **{len(hs) - same} by other code** ({', '.join(f'`{h}`' for h in other)}: the source "
                 "changed while the run rendered, or stale datasets were reused; those images may differ from "
                 "what the recorded code makes)")
    if info.get("reuse_stale"):
        text += ("; **`--reuse-stale`**: cached datasets of other code were accepted" + (
            "." if other else ", but every dataset used carries the recorded code hash."))
    else:
        text += "; no stale dataset reused (`reuse_stale` false)."
    return [text]


def sample_lines(info, pts) -> list[str]:
    """Sample sizes: frames per point, visible frames per point x detector, and the interval rule."""
    n_pts = len(info.get("points", [])) or 1
    fpp = info["frames_per_point"]
    vis = "?"
    if "n_visible" in pts.columns and len(pts):
        seen = pts[pts["n_visible"] > 0]
        n_blind = int(pts.loc[pts["n_visible"] == 0, "point"].nunique()) if "point" in pts.columns else 0
        if len(seen):
            lo, hi = int(seen["n_visible"].min()), int(seen["n_visible"].max())
            vis = f"{lo}" if lo == hi else f"{lo}-{hi}"
        else:
            vis = "0"
        if n_blind:
            vis += f" (0 at the {n_blind} blind point{'s' if n_blind > 1 else ''})"
    return [f"- Sample: {fpp} frames per point x {n_pts} points; {vis} frames per point and detector with the "
            "whole marker in a view (`n_visible`), the denominator of every rate; every rate is given with its "
            "95 % Wilson interval (`rate_ci_lo`, `rate_ci_hi` in `points.csv`)."]


def rate_ci(rate, lo, hi, nd: int = 2) -> str:
    """'0.94 [0.72, 0.99]' (a rate and its interval); '–' for a missing rate."""
    if rate is None or not math.isfinite(float(rate)):
        return "–"
    return f"{rate:.{nd}f} [{lo:.{nd}f}, {hi:.{nd}f}]"


def wilson_text(k, n, nd: int = 2) -> str:
    """'k/n = 0.94 [0.72, 0.99]' with the 95 % Wilson interval."""
    from mirrorbench.bench.scoring import wilson_ci

    if not n:
        return f"{int(k)}/0"
    lo, hi = wilson_ci(k, n)
    return f"{int(k)}/{int(n)} = {rate_ci(k / n, lo, hi, nd)}"


def pvalue(p) -> str:
    """A p-value to two significant digits ('p = 0.031', 'p < 0.0001', 'p = 1')."""
    if p is None or not math.isfinite(float(p)):
        return "p = –"
    if p < 1e-4:
        return "p < 0.0001"
    return f"p = {p:.2g}"


def mismatch(info) -> bool:
    ev = info["experiment"].get("evaluate", {})
    return any(v for k, v in ev.items() if k != "dist_delta") or any(ev.get("dist_delta", []))




def report_dir(info) -> str:
    """The default results folder of the run (``reports/<name>``, ``_clean`` with --clean)."""
    return f"reports/{info['experiment']['name']}{'_clean' if info.get('clean') else ''}"


def rerun_line(info) -> str:
    """How to rebuild this README (no rendering) and how to rerun the experiment."""
    flags = (" --clean" if info.get("clean") else "") + (" --quick" if info.get("quick") else "")
    exp = os.path.normpath(info.get("experiment_file") or f"experiments/{info['experiment']['name']}.toml")
    return (f"Regenerate this report from the tables alone with `mirrorbench report {report_dir(info)}` (no "
            f"rendering); rerun with `mirrorbench run {exp}{flags}` (cached datasets of the same rendering code "
            "are reused).")


def field_doc(cls, name: str) -> str:
    """The ``doc`` of a config dataclass field (``spec(..., doc=...)``), '' if none."""
    import dataclasses

    for f in dataclasses.fields(cls):
        if f.name == name:
            return f.metadata.get("doc", "") or ""
    return ""


def settings_text(section: dict, cls, names) -> str:
    """'`a` = 1 (doc a); `b` = x (doc b)' for the fields ``names`` of a config section (a dict from
    run.json) that the section has, each with its documented meaning from ``cls``."""
    parts = []
    for n in names:
        if n not in section:
            continue
        v = section[n]
        v = f"{v:g}" if isinstance(v, float) else v
        d = field_doc(cls, n)
        parts.append(f"`{n}` = {v}" + (f" ({d})" if d else ""))
    return "; ".join(parts)
