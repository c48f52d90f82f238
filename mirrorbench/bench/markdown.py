"""Markdown helpers shared by the report writers: number formatting, tables, the Setup lines.

Pure functions of ``run.json`` (``info``) and plain values; nothing here reads or writes files.
"""

from __future__ import annotations

import math
import os

#: Report label of each detector name.
METHOD_ROWS = {"opencv+cra": "OpenCV + CRA", "opencv": "OpenCV", "cra": "CRA", "gt": "GT corners"}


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


def effects_phrase(info) -> str:
    """E.g. 'the sensor/ISP model (auto exposure, shot + read noise), H.264 at 3 Mbit/s (GOP 30) and
    vibration motion blur (0.05 deg, 200 Hz)' for the run's base scene."""
    sc = info.get("scene", {})
    eff = effects(info)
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


def setup_lines(info):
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
                 + (effects_phrase(info) if effects(info) else "clean sRGB encoding (no sensor noise, lossless, no motion blur)")
                 + (" (**--clean**)" if info.get("clean") else "") + ".")
    ev = e.get("evaluate", {})
    if any(v for k, v in ev.items() if k != "dist_delta") or any(ev.get("dist_delta", [])):
        lines.append(f"- **Calibration-mismatch mode**: the evaluator's model is perturbed by {ev} "
                     "(renders use the true model).")
    return lines


def mismatch(info) -> bool:
    ev = info["experiment"].get("evaluate", {})
    return any(v for k, v in ev.items() if k != "dist_delta") or any(ev.get("dist_delta", []))


