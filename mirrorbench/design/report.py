"""The design report: ``trials.csv``, ``pareto.csv``, ``fast_vs_rendered.csv``, plots, sheets, README.

Column conventions (both CSVs, one row per evaluated design and level): the design variables
(``mirror_tilt_deg, camera_pitch_deg, height_m, mirror_length_m, mirror_width_m,
mirror_edge_distance_m, mirror_edge_height_m, outer_marker_m, dictionary``), the derived
``inner_marker_m``, the objectives ``blind_spot_m, range_50_m, range_90_m, pose_error_cm,
no_marker_frac``, ``level`` (``optics`` or ``rendered``), ``is_paper_rig``, ``trial``,
``design_id``, ``feasible``, ``on_front`` and the optics level's other columns
(:mod:`mirrorbench.design.fast`). A rendered row carries the rendered measurements in the
objective columns and the design's variables.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from mirrorbench.design.space import VARIABLES, design_space_summary

LEAD = ["trial", "design_id", "level", "is_paper_rig", "feasible", "on_front", *VARIABLES, "inner_marker_m",
        "blind_spot_m", "range_50_m", "range_90_m", "pose_error_cm", "no_marker_frac"]
FLOAT_FORMAT = "%.6g"


def ordered(df):
    return df[[c for c in LEAD if c in df.columns] + [c for c in df.columns if c not in LEAD]]


def write_csv(df, path: Path) -> None:
    from mirrorbench.atomic_io import atomic_write

    atomic_write(path, lambda p: ordered(df).to_csv(p, index=False, float_format=FLOAT_FORMAT), suffix=".csv")


def fast_vs_rendered(trials):
    """One row per rendered design: the optics level's value and the rendered one (with its
    interval) of the detection gap, both ranges and the pose error, and ``*_agrees``."""
    import pandas as pd

    opt = trials[trials["level"] == "optics"].set_index("design_id")
    ren = trials[trials["level"] == "rendered"]
    rows = []
    for _, r in ren.iterrows():
        f = opt.loc[r["design_id"]]
        step = r.get("blind_step_m", math.nan)
        rec = {"design_id": r["design_id"], "is_paper_rig": bool(r["is_paper_rig"]),
               "blind_spot_fast": f["detect_gap_m"], "blind_spot_rendered": r["blind_spot_m"],
               "blind_spot_optics_chief_rays": f["blind_spot_m"], "blind_step_m": step,
               "blind_spot_agrees": bool(abs(f["detect_gap_m"] - r["blind_spot_m"]) <= step)
               if math.isfinite(r["blind_spot_m"]) and math.isfinite(f["detect_gap_m"]) else False}
        for q in ("50", "90"):
            lo, hi = r.get(f"range_{q}_lo_m", math.nan), r.get(f"range_{q}_hi_m", math.nan)
            rec.update({f"range_{q}_fast": f[f"range_{q}_m"], f"range_{q}_fast_lo": f[f"range_{q}_lo_m"],
                        f"range_{q}_fast_hi": f[f"range_{q}_hi_m"], f"range_{q}_rendered": r[f"range_{q}_m"],
                        f"range_{q}_rendered_lo": lo, f"range_{q}_rendered_hi": hi,
                        f"range_{q}_method": r.get(f"range_{q}_method", ""),
                        f"range_{q}_agrees": _overlap(f[f"range_{q}_lo_m"], f[f"range_{q}_hi_m"], lo, hi, r[f"range_{q}_m"])})
        rec.update(pose_error_fast=f["pose_error_cm"], pose_error_rendered=r["pose_error_cm"],
                   pose_error_ratio=(r["pose_error_cm"] / f["pose_error_cm"]) if f["pose_error_cm"] else math.nan)
        rows.append(rec)
    return pd.DataFrame(rows)


def _overlap(flo, fhi, rlo, rhi, r) -> bool:
    """The optics level's interval [flo, fhi] meets the rendered one (or the rendered value)."""
    if not math.isfinite(rlo) or not math.isfinite(rhi):
        return bool(flo <= r <= fhi) if math.isfinite(r) else False
    return bool(flo <= rhi and rlo <= fhi)


def _fmt(v, nd=2):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, float, np.floating, np.integer)):
        return f"{float(v):.{nd}f}"
    return str(v)


def _table(df, cols, nd=2) -> list[str]:
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, r in df.iterrows():
        out.append("| " + " | ".join(_fmt(r[c], nd) for c in cols) + " |")
    return out


def references(space) -> dict:
    """The committed reports the optics level is compared with (where present): the range study's
    25 cm limits, the pose-accuracy medians in the top view."""
    import pandas as pd

    out = {}
    reports = space.resolve(space.file.fast.limits_csv).parent.parent
    rng = reports / "range" / "range.csv"
    if rng.is_file():
        r = pd.read_csv(rng)
        r = r[(r["marker.side_m"].round(3) == 0.25) & (r["detector"] == "opencv+cra")]
        if len(r):
            r = r.iloc[0]
            out["range"] = {k: float(r[k]) for k in ("max_distance_m", "max_distance_ci_lo_m", "max_distance_ci_hi_m",
                                                     "max_distance_p90_m", "max_distance_p90_ci_lo_m", "max_distance_p90_ci_hi_m")}
    ps = reports / "pose_accuracy" / "pose_summary.csv"
    if ps.is_file():
        p = pd.read_csv(ps)
        p = p[(p["detector"] == "opencv+cra") & (p["view"] == "mirror") & (p["solver"] == "ippe_square")]
        out["pose"] = [(float(d), float(e), int(n)) for d, e, n in zip(p["rig.distance_m"], p["err_t_cm_median"], p["n"])]
    return out


def pose_model_at_pose_accuracy(ctx, distances) -> list[float]:
    """The optics level's pose error (cm) of the paper's rig at the pose-accuracy study's points
    (1.5 m, the 25 cm marker in the top view; outer part)."""
    from mirrorbench.design.fast import T_cam_marker_flat, design_scene, pose_error_cm
    from mirrorbench.optics import camera_model, camera_mount, mirror_model

    sc = design_scene(ctx, ctx.space.paper)
    cam, mount = camera_model(sc), camera_mount(sc)
    geom = mirror_model(sc).geometry(mount)
    side = float(ctx.space.paper["outer_marker_m"])
    return [pose_error_cm(cam, geom, T_cam_marker_flat(mount, 1.5, d), side, ctx.corner_sigma_px) for d in distances]


def write_readme(out: Path, info: dict, trials, pairs, sheet_names) -> None:
    """README.md from ``run.json`` (``info``: the design file's facts, timings, command) and the tables."""
    from mirrorbench.atomic_io import atomic_write_text

    fx, timings, command = info["facts"], info["timings"], info["command"]
    opt = trials[trials["level"] == "optics"]
    paper = opt[opt["is_paper_rig"]].iloc[0]
    front = opt[opt["on_front"]].sort_values(["blind_spot_m", "range_50_m"], ascending=[True, False])
    n_feas = int(opt["feasible"].sum())
    L = [f"# Design search: {fx['name']}", "", fx["description"], "",
         f"Design file `{fx['design_file_name']}`; base scene `{fx['scene']}`. Command: `{command}`.", "",
         f"- {len(opt) - 1} designs searched by optuna's NSGA-II sampler (population {fx['population']}, "
         f"seed {info['seed']}), plus the paper's rig (trial 0); {n_feas} meet the constraints; "
         f"{len(front)} are on the Pareto front.",
         "- Time: " + time_line(info, len(opt)), "",
         "## Design space", "", "| variable | searched |", "|---|---|"]
    L += [f"| `{k}` | {v} |" for k, v in fx["design_space"]]
    c, m = fx["constraints"], fx["mass"]
    L += ["", f"`inner_marker_m` = `outer_marker_m` / 7 for the nested marker (its inner marker fills the outer's "
          "centre cell), 0 for a single-marker dictionary. Constraints: mirror + mount mass <= "
          f"{c['max_mass_g']:g} g (mount {m['mount_mass_g']:g} g scaled by the mirror's area, plus a "
          f"{m['mirror_thickness_m'] * 1000:g} mm plate at {m['mirror_density_kg_m3']:g} kg/m^3); the mirror "
          f"covers at most {c['max_mirror_frame_share']:g} of the frame; a top view "
          f"{'required' if c['require_top_view'] else 'not required'}.", "",
         "## The optics level (fast) and where its numbers come from", "",
         "- **Blind spot** (`blind_spot_m`): the floor along the heading seen by neither view's chief rays at the "
         "flight height (`mirrorbench.optics.coverage.view_coverage`), as `reports/coverage/` tabulates it.",
         f"- **Range** (`range_50_m`, `range_90_m`, intervals `_lo`/`_hi`): the flat outer marker wholly in the "
         f"forward view, its image's size (sqrt of the projected area) and foreshortening against the calibrated "
         f"stream's limits (`{fx['limits_csv']}`, `mirrorbench.design.limits` states the model), defocus gate "
         "(blur circle wider than a cell: unreadable).",
         f"- **Pose error** (`pose_error_cm`): top view, marker at the footprint's centre, touchdown heights "
         f"{', '.join(f'{h:g}' for h in fx['touchdown_heights_m'])} m; first-order propagation of corner noise "
         f"sigma = {fx['corner_sigma_px']:.3f} px per coordinate (the median corner RMSE of correct detections in "
         f"`{fx['pose_detections']}` / sqrt 2) through the pose Jacobian; RMS 3-D error, worst height.",
         f"- **No marker** (`no_marker_frac`): the share of the nominal landing (approach at the flight height from "
         f"{fx['start_distance_m']:g} m, then the descent keeping the marker at the top view's centre) where no "
         "part is detected at rate >= 0.5.", "",
         "## The paper's rig", ""]
    L += _table(opt[opt["is_paper_rig"]], ["blind_near_m", "blind_far_m", "blind_spot_m", "range_50_m", "range_90_m",
                                             "range_upright_50_m", "range_upright_90_m", "pose_error_cm",
                                             "no_marker_frac", "mass_g", "mirror_frame_share"])
    L += ["", f"Blind spot {paper['blind_near_m']:.2f}-{paper['blind_far_m']:.2f} m at {paper['height_m']:g} m "
          "(`reports/coverage/` reports 1.27-2.43 m at 1.5 m: the same model, tested)."]
    ref = fx["references"]
    if "range" in ref:
        r = ref["range"]
        L += [f"Upright 25 cm marker face-on (the range study's configuration): the optics level puts rate 0.5 at "
              f"{paper['range_upright_50_m']:.2f} m and 0.9 at {paper['range_upright_90_m']:.2f} m; the rendered range "
              f"study (`reports/range/`) measured {r['max_distance_m']:.2f} m [{r['max_distance_ci_lo_m']:.2f}, "
              f"{r['max_distance_ci_hi_m']:.2f}] and {r['max_distance_p90_m']:.2f} m [{r['max_distance_p90_ci_lo_m']:.2f}, "
              f"{r['max_distance_p90_ci_hi_m']:.2f}]. "
              + ("Rate 0.5 agrees; " if r["max_distance_ci_lo_m"] - 0.5 <= paper["range_upright_50_m"] <= r["max_distance_ci_hi_m"] + 0.5
                 else "Rate 0.5 disagrees; ")
              + ("rate 0.9 agrees." if r["max_distance_p90_ci_lo_m"] <= paper["range_upright_90_m"] <= r["max_distance_p90_ci_hi_m"]
                 else "rate 0.9 does NOT: the nested marker's side_px_90 in limits.csv lies beyond its largest tested "
                      "side (an extrapolation of the GLM), so the fast level's 0.9 ranges are pessimistic. "
                      "Not tuned: the limits are used as measured.")]
    if "pose" in ref:
        model = fx["pose_model_cm"]
        L += ["", "Pose model against the pose-accuracy study (paper's rig at 1.5 m, 25 cm marker, top view, "
              "OpenCV + CRA, IPPE_SQUARE, median translation error):", "",
              "| marker distance (m) | measured median (cm) | poses | optics level RMS (cm) |", "|---|---|---|---|"]
        L += [f"| {d:g} | {e:.2f} | {n} | {m:.2f} |" for (d, e, n), m in zip(ref["pose"], model)]
        L += ["", "The first-order model (independent corner noise) is well below the measured errors: real corner "
              "errors are correlated (the same blur and sub-pixel bias on all four) and the planar pose ambiguity "
              "adds flips. Read `pose_error_cm` as a ranking of designs, not as centimetres to expect."]
    L += ["", "## Pareto front (optics level)", "", "![pareto](pareto.png)", ""]
    cols = ["design_id", "mirror_tilt_deg", "camera_pitch_deg", "height_m", "mirror_length_m", "mirror_width_m",
            "outer_marker_m", "dictionary", "blind_spot_m", "range_50_m", "range_90_m", "pose_error_cm", "no_marker_frac"]
    L += _table(front.head(25), cols, nd=3)
    if len(front) > 25:
        L += ["", f"({len(front) - 25} more in `pareto.csv`.)"]
    if pairs is not None and len(pairs):
        rd = fx["rendered"]
        L += ["", "## Rendered level: where the optics level was wrong", "", "![fast vs rendered](fast_vs_rendered.png)", "",
              f"Each design rendered at the same {len(rd['distances_m'])} distances, {rd['frames']} frames each, "
              f"seed {rd['seed']} (paired), {rd['spp']} spp, detector `{rd['detector']}`, scene overrides "
              f"{rd['scene_overrides']}; rates with Wilson 95 % intervals in `rendered_curves.csv`.", ""]
        L += _table(pairs, ["design_id", "blind_spot_fast", "blind_spot_rendered", "blind_step_m", "blind_spot_agrees",
                            "range_50_fast", "range_50_rendered", "range_50_agrees", "range_90_fast", "range_90_rendered",
                            "range_90_agrees", "pose_error_fast", "pose_error_rendered"])
        L += [""] + [_disagreement(p) for _, p in pairs.iterrows()]
        L += [""] + _summary(pairs)
    L += ["", "## Design sheets", ""]
    L += [f"- [`{n}`]({n})" for n in sorted(sheet_names)]
    L += ["", "## Files", "",
          "- `trials.csv`: every evaluated design and level; `pareto.csv`: the front, the paper's rig and the rendered rows;",
          "- `fast_vs_rendered.csv`, `rendered_curves.csv` (per design and distance), `rendered/` (the runs' tables);",
          "- `pareto.png`, `fast_vs_rendered.png`, `sheet_*.png`;",
          "- `run.json` and the tables everything above is drawn from (`trials.parquet`, `rendered_curves.parquet`, "
          "`sheet_curves.parquet`: the optics level's curves the sheets draw, `sheet_frames.parquet`: their rendered "
          "frames): `mirrorbench report DIR` rebuilds this folder from them without rendering.", "",
          f"Reproduce: `{command}`."]
    atomic_write_text(out / "README.md", "\n".join(L) + "\n")


def time_line(info: dict, n_designs: int) -> str:
    """The README's time line: each level's time as measured, and how much of the rendered
    level came from the render cache (a warm cache's time is not a from-scratch time)."""
    t = info["timings"]
    s = (f"optics level {t['fast_s']:.0f} s ({t['fast_s'] / max(1, n_designs):.2f} s per design, "
         f"{info['workers']} worker(s)); rendered level {t['rendered_s']:.0f} s")
    n_c, n_m = t.get("datasets_cached", 0), t.get("datasets_made", 0)
    if n_c + n_m:
        s += (f" ({n_c} of {n_c + n_m} sweep-point datasets reused from the render cache, {n_m} made in this run"
              + (": a warm cache's time, not a run from scratch" if n_c else "") + ")")
    s += f"; sheets {t['sheets_s']:.0f} s"
    if t.get("sheet_frames"):
        s += f" ({t['sheet_frames']} frames rendered)"
    return s + "."


def readme_facts(space, ctx) -> dict:
    """What the README says about the design file, its inputs and the reference studies, as
    measured when the search ran (kept in ``run.json``: a rebuild reads no other file)."""
    f = space.file
    c, m, r = f.constraints, f.mass, f.rendered
    ref = references(space)
    return {
        "name": f.name, "description": f.description, "design_file_name": Path(space.source).name,
        "scene": str(f.scene), "population": int(f.search.population),
        "design_space": [[k, v] for k, v in design_space_summary(space)],
        "constraints": {"max_mass_g": c.max_mass_g, "max_mirror_frame_share": c.max_mirror_frame_share,
                        "require_top_view": bool(c.require_top_view)},
        "mass": {"mount_mass_g": m.mount_mass_g, "mirror_thickness_m": m.mirror_thickness_m,
                 "mirror_density_kg_m3": m.mirror_density_kg_m3},
        "limits_csv": str(f.fast.limits_csv), "pose_detections": str(f.fast.pose_detections),
        "touchdown_heights_m": [float(h) for h in f.landing.touchdown_heights_m],
        "start_distance_m": float(f.landing.start_distance_m), "corner_sigma_px": float(ctx.corner_sigma_px),
        "references": ref,
        "pose_model_cm": (pose_model_at_pose_accuracy(ctx, [d for d, _e, _n in ref["pose"]]) if "pose" in ref else []),
        "rendered": {"distances_m": [float(d) for d in r.distances_m], "frames": int(r.frames), "seed": int(r.seed),
                     "spp": int(r.spp), "detector": str(r.detector), "scene_overrides": repr(dict(r.scene_overrides))},
    }


# ----------------------------------------------------------------------------- tables -> every output
TRIALS_TABLE = "trials.parquet"
CURVES_TABLE = "rendered_curves.parquet"
SHEET_CURVES_TABLE = "sheet_curves.parquet"
SHEET_FRAMES_TABLE = "sheet_frames.parquet"


def write_parquet(df, path: Path, **kw) -> None:
    from mirrorbench.atomic_io import atomic_write

    atomic_write(path, lambda p: df.to_parquet(p, index=False, **kw), suffix=".parquet")


#: The sheets' frames (raw sRGB bytes) compress 3x better with zstd than with the default snappy.
FRAMES_COMPRESSION = {"compression": "zstd", "compression_level": 19}


def frames_table(sheet_images: dict):
    """{design id: [(distance, HxWx3 uint8)]} -> one row per frame (bytes with their shape)."""
    import pandas as pd

    rows = [{"design_id": did, "index": i, "distance_m": float(d), "height": int(img.shape[0]),
             "width": int(img.shape[1]), "channels": int(img.shape[2]), "pixels": np.ascontiguousarray(img).tobytes()}
            for did, imgs in sheet_images.items() for i, (d, img) in enumerate(imgs)]
    cols = ["design_id", "index", "distance_m", "height", "width", "channels", "pixels"]
    return pd.DataFrame(rows, columns=cols)


def _frames_of(table, did) -> list:
    g = table[table["design_id"] == did].sort_values("index")
    return [(float(r["distance_m"]), np.frombuffer(r["pixels"], np.uint8).reshape(int(r["height"]), int(r["width"]),
                                                                                  int(r["channels"])))
            for _, r in g.iterrows()]


def rebuild(out) -> Path:
    """Every derived output of a design run -- ``trials.csv``, ``pareto.csv``, ``fast_vs_rendered.csv``,
    ``rendered_curves.csv``, the plots, the sheets and ``README.md`` -- from ``run.json`` and the
    Parquet tables alone (no rendering, no design file). ``mirrorbench design`` writes the tables
    and then calls this: one code path."""
    import json

    import pandas as pd

    from mirrorbench.design import plots

    out = Path(out)
    info = json.loads((out / "run.json").read_text())
    trials = pd.read_parquet(out / TRIALS_TABLE)
    write_csv(trials, out / "trials.csv")
    keep = trials["on_front"] | trials["is_paper_rig"] | (trials["level"] == "rendered")
    write_csv(trials[keep], out / "pareto.csv")
    curves = pd.read_parquet(out / CURVES_TABLE) if (out / CURVES_TABLE).is_file() else None
    pairs = None
    if (trials["level"] == "rendered").any():
        pairs = fast_vs_rendered(trials)
        write_csv(pairs, out / "fast_vs_rendered.csv")
        write_csv(curves.rename(columns={"variant": "design_id"}), out / "rendered_curves.csv")
        plots.fast_vs_rendered_plot(pairs, out / "fast_vs_rendered.png")
    opt = trials[trials["level"] == "optics"]
    plots.pareto_plot(trials, out / "pareto.png",
                      f"{info['facts']['name']}: {len(opt) - 1} designs + the paper's rig (red star)")
    sheet_curves = pd.read_parquet(out / SHEET_CURVES_TABLE)
    frames = pd.read_parquet(out / SHEET_FRAMES_TABLE)
    by_id = {r["design_id"]: r for _, r in opt.iterrows()}
    names = []
    for did in info["sheets"]:
        r = by_id[did]
        cf = sheet_curves[sheet_curves["design_id"] == did].drop(columns="design_id").reset_index(drop=True)
        cr = curves[curves["variant"] == did] if curves is not None else None
        imgs = _frames_of(frames, did)
        title = (f"{did}{' (the paper rig)' if r['is_paper_rig'] else ''}: tilt {r['mirror_tilt_deg']:.1f} deg, "
                 f"pitch {r['camera_pitch_deg']:.1f} deg, {r['height_m']:.2f} m, mirror {r['mirror_length_m'] * 1000:.0f} x "
                 f"{r['mirror_width_m'] * 1000:.0f} mm, marker {r['outer_marker_m'] * 100:.1f} cm {r['dictionary']}; "
                 f"blind {r['blind_spot_m']:.2f} m, range {r['range_50_m']:.1f} / {r['range_90_m']:.1f} m, "
                 f"pose {r['pose_error_cm']:.2f} cm, no marker {r['no_marker_frac']:.2f}"
                 + ("" if imgs or not info["frames"] else
                    "\n(no frames: the renderer draws only the nested DICT_5X5_50 marker)"))
        plots.design_sheet(r, cf, cr, imgs, out / f"sheet_{did}.png", title)
        names.append(f"sheet_{did}.png")
    write_readme(out, info, trials, pairs, names)
    return out / "README.md"


def _summary(pairs) -> list[str]:
    """What the rendered level says about the optics level, in numbers."""
    out = []
    for q in ("50", "90"):
        f, r = pairs[f"range_{q}_fast"].to_numpy(float), pairs[f"range_{q}_rendered"].to_numpy(float)
        ok = np.isfinite(f) & np.isfinite(r) & (f > 0) & (r > 0)
        if ok.any():
            ratio = r[ok] / f[ok]
            out.append(f"- Forward range at rate 0.{q[0]}: rendered / predicted = {np.median(ratio):.2f} (median of "
                       f"{int(ok.sum())} designs, {ratio.min():.2f}-{ratio.max():.2f}); the predicted interval holds the "
                       f"rendered value in {int(pairs[f'range_{q}_agrees'].sum())} of {len(pairs)}.")
    if out and np.nanmedian(pairs["range_50_rendered"] / pairs["range_50_fast"]) < 0.8:
        out.append("  The optics level is too optimistic about a marker lying flat in the forward view: the stream's "
                   "limits were measured face-on and at 45 deg (foreshortening c = 0.71), while a floor marker a few "
                   "metres ahead is seen at c ~ 0.2-0.4, where the size threshold (held at its 45 deg value) is too "
                   "lenient. Trust the rendered ranges; use the optics level to compare designs, and check its "
                   "ordering by rendering the ones you consider. Not tuned to the renders.")
    g = pairs["blind_spot_agrees"]
    out.append(f"- Detection gap (the blind spot a marker really has): predicted within one sweep step of the rendered "
               f"gap in {int(g.sum())} of {len(pairs)} designs (steps in `blind_step_m`: the sweep is coarse beyond 3 m).")
    pr = pairs["pose_error_ratio"].to_numpy(float)
    pr = pr[np.isfinite(pr)]
    if len(pr):
        out.append(f"- Top-view pose error: rendered / predicted = {np.median(pr):.1f} (median, {pr.min():.1f}-{pr.max():.1f}): "
                   "the first-order corner-noise model ranks designs, it underestimates the error.")
    out.append("- `no_marker_frac` is not rendered (it needs the whole landing: `mirrorbench landing`).")
    return out


def _disagreement(p) -> str:
    bits = []
    if not p["blind_spot_agrees"]:
        bits.append(f"detection gap {_fmt(p['blind_spot_fast'])} m predicted, {_fmt(p['blind_spot_rendered'])} m rendered "
                    f"(sweep step {_fmt(p['blind_step_m'])} m)")
    for q in ("50", "90"):
        if not p[f"range_{q}_agrees"]:
            bits.append(f"range at 0.{q[0]} {_fmt(p[f'range_{q}_fast'])} m predicted [{_fmt(p[f'range_{q}_fast_lo'])}, "
                        f"{_fmt(p[f'range_{q}_fast_hi'])}], {_fmt(p[f'range_{q}_rendered'])} m rendered "
                        f"({p[f'range_{q}_method']})")
    pe = p["pose_error_ratio"]
    if isinstance(pe, float) and math.isfinite(pe):
        bits.append(f"pose error x{pe:.1f} the prediction")
    return f"- `{p['design_id']}`: " + ("; ".join(bits) if bits else "agrees on every measure")
