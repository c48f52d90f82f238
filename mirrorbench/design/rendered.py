"""The rendered level: re-score designs with the renderer and the real detectors.

Two runs of :func:`mirrorbench.bench.runner.run_experiment`, each design a ``variant`` (its scene
overrides) so every design sees the same distances, frames and seeds (paired frames):

- the approach: the marker flat on the floor at each of ``rendered.distances_m`` ahead, the drone
  at the design's flight height. Per distance and view, the frames in which the detector found
  a part of the marker, with Wilson 95 % intervals. ``range_50_m`` / ``range_90_m``: the range
  study's estimator (:func:`mirrorbench.bench.analysis.range_limit`: a logistic curve fitted to
  every forward frame beyond the forward view's best distance, bootstrap interval);
  ``blind_spot_m``: the gap between the farthest distance detected in the top view at rate
  >= 0.5 and the nearest detected in the forward view (at the sweep's resolution, the optics
  level's ``detect_gap_m`` is its counterpart).
- the touchdown: the drone at each touchdown height with the marker at the top view's centre;
  ``pose_error_cm``: per height the RMS translation error of the top-view pose (the outer part
  where detected, else the inner), the worst height.

``no_marker_frac`` needs the whole landing rendered: it is NaN at this level (the landing Monte
Carlo, ``mirrorbench landing``, is the tool for it).

:func:`visibility_sweep` is the image-level check of the optics model: a small dark marker on a
white floor under uniform light, pinhole camera; a distance is *seen* when any pixel of the
frame differs from the frame without the marker.
"""

from __future__ import annotations

import math
import time

import numpy as np

from mirrorbench.design.fast import mirror_centre_fn
from mirrorbench.design.space import scene_overrides
from mirrorbench.optics import camera_model, camera_mount, mirror_model


def renderable(design: dict) -> bool:
    """The renderer draws the paper's nested DICT_5X5_50 marker only."""
    return design.get("dictionary") == "nested"


def _experiment(space, name, variants, sweep, frames, spp, extra_overrides):
    from mirrorbench.bench.experiment import experiment_from_dict

    r = space.file.rendered
    data = {"name": name, "scene": str(space.scene_path()), "report": "detection", "frames": int(frames),
            "spp": int(spp), "seed": int(r.seed), "detectors": [r.detector], "solvers": ["ippe_square"],
            "outputs": ["frames", "points", "poses"],
            "scene_overrides": {**dict(r.scene_overrides), **dict(extra_overrides or {})},
            "variants": variants, "sweep": sweep}
    return experiment_from_dict(data, f"{space.source} [rendered]")


def _wilson(k, n):
    from statsmodels.stats.proportion import proportion_confint

    if n <= 0:
        return math.nan, math.nan
    lo, hi = proportion_confint(int(k), int(n), alpha=0.05, method="wilson")
    return float(lo), float(hi)


def approach_curves(frames) -> "pd.DataFrame":
    """Per design (``variant``) x distance: frames, and the frames with a detection in the
    forward view, in the top view, in any view (any part), with Wilson intervals; and the frames
    with the whole outer marker in each view (ground truth)."""
    import pandas as pd

    f = frames
    key = ["variant", "rig.distance_m", "frame"]
    per = f.assign(fwd=f["detected"] & (f["view"] == "forward"), top=f["detected"] & (f["view"] == "mirror"),
                   vis_fwd=f["in_view"] & (f["view"] == "forward") & (f["marker"] == "outer"),
                   vis_top=f["in_view"] & (f["view"] == "mirror") & (f["marker"] == "outer"))
    per = per.groupby(key, sort=True)[["fwd", "top", "detected", "vis_fwd", "vis_top"]].any().reset_index()
    rows = []
    for (v, d), g in per.groupby(["variant", "rig.distance_m"], sort=True):
        n = len(g)
        rec = {"variant": v, "distance_m": float(d), "n": n}
        for col, name in (("fwd", "forward"), ("top", "top"), ("detected", "any")):
            k = int(g[col].sum())
            lo, hi = _wilson(k, n)
            rec.update({f"k_{name}": k, f"rate_{name}": k / n, f"rate_{name}_lo": lo, f"rate_{name}_hi": hi})
        rec["n_outer_in_forward"] = int(g["vis_fwd"].sum())
        rec["n_outer_in_top"] = int(g["vis_top"].sum())
        rows.append(rec)
    return pd.DataFrame(rows)


def scores_from_curves(c) -> dict:
    """Rendered-level columns of one design from its approach curves (sorted by distance)."""
    from mirrorbench.bench.analysis import range_limit

    c = c.sort_values("distance_m")
    d = c["distance_m"].to_numpy(float)
    n = c["n"].to_numpy(float)
    out = {}
    kf = c["k_forward"].to_numpy(float)
    if kf.max() > 0:
        i0 = int(np.argmax(kf / n))
        for q, tag in ((0.5, "50"), (0.9, "90")):
            r = range_limit(d[i0:], kf[i0:], n[i0:], level=q, n_boot=400, seed=0)
            if r["method"] == "never fails":
                val, lo, hi, how = float(d[-1]), float(d[-1]), math.nan, "at least (never fails in the sweep)"
            elif r["method"] == "never recognised":
                val, lo, hi, how = 0.0, math.nan, math.nan, "never recognised"
            else:
                val, lo, hi, how = r["d_limit_m"], r["ci_lo_m"], r["ci_hi_m"], r["method"]
            out.update({f"range_{tag}_m": val, f"range_{tag}_lo_m": lo, f"range_{tag}_hi_m": hi,
                        f"range_{tag}_method": how})
    else:
        out.update(range_50_m=0.0, range_90_m=0.0, range_50_method="never recognised", range_90_method="never recognised")
    top_ok = c["rate_top"].to_numpy() >= 0.5
    fwd_ok = c["rate_forward"].to_numpy() >= 0.5
    fwd_near = float(d[fwd_ok].min()) if fwd_ok.any() else math.nan
    cand = d[top_ok & (d < fwd_near)] if math.isfinite(fwd_near) else d[top_ok]
    top_far = float(cand.max()) if len(cand) else 0.0
    out["top_detect_far_m"], out["forward_detect_near_m"] = top_far, fwd_near
    out["blind_spot_m"] = max(0.0, fwd_near - top_far) if math.isfinite(fwd_near) else math.nan
    # the sweep's resolution at the two ends of the gap (what "agrees to one step" means)
    def step_at(x):
        j = int(np.searchsorted(d, x))
        nb = [abs(d[k] - x) for k in (j - 1, j + 1) if 0 <= k < len(d) and d[k] != x]
        return max(nb) if nb else math.nan
    out["blind_step_m"] = max(step_at(top_far) if top_far > 0 else 0.0, step_at(fwd_near) if math.isfinite(fwd_near) else 0.0)
    return out


def touchdown_variants(space, designs: dict) -> tuple[dict, dict]:
    """({variant: scene overrides}, {variant: (design id, height)}) for the touchdown run."""
    variants, meta = {}, {}
    td = sorted(space.file.landing.touchdown_heights_m)
    base = space.base_scene()
    for did, d in designs.items():
        sc = base.with_overrides(scene_overrides(d))
        cam, mount = camera_model(sc), camera_mount(sc)
        xc = mirror_centre_fn(cam, mount, mirror_model(sc).geometry(mount), td[0], float(d["height_m"]))
        if xc is None:
            continue
        for h in td:
            name = f"{did}@h{round(h * 100):03d}"
            variants[name] = {**scene_overrides(d), "rig.height_m": float(h), "rig.distance_m": float(xc(h))}
            meta[name] = (did, float(h))
    return variants, meta


def touchdown_scores(poses, frames, meta: dict) -> dict:
    """{design id: {"pose_error_cm": worst height's RMS error, "pose_error_hXXX_cm": ...}}."""
    out = {}
    by = {}
    if len(poses):
        p = poses[poses["view"] == "mirror"]
        for name, g in p.groupby("variant"):
            errs = []
            for _fi, gf in g.groupby("frame"):
                pick = gf[gf["marker"] == "outer"] if (gf["marker"] == "outer").any() else gf[gf["marker"] == "inner"]
                if len(pick):
                    errs.append(float(pick["err_t_cm"].iloc[0]))
            by[name] = errs
    for name, (did, h) in meta.items():
        e = np.asarray(by.get(name, []), float)
        e = e[np.isfinite(e)]
        rec = out.setdefault(did, {})
        rec[f"pose_error_h{round(h * 100):03d}_cm"] = float(np.sqrt(np.mean(e ** 2))) if len(e) else math.nan
        rec[f"pose_frames_h{round(h * 100):03d}"] = int(len(e))
    for did, rec in out.items():
        vals = [v for k, v in rec.items() if k.startswith("pose_error_h")]
        rec["pose_error_cm"] = float(max(vals)) if vals and all(math.isfinite(v) for v in vals) else math.nan
    return out


def rendered_level(space, designs: dict, out_dir, cache_dir="cache", workers: int = 1, progress: bool = False,
                   frames=None, spp=None, distances=None, extra_overrides=None) -> dict:
    """Render and score ``designs`` ({design id: design dict}); returns ``{"rows": {id: columns},
    "curves": DataFrame, "approach_dir", "touchdown_dir"}``. The run tables go to ``out_dir``."""
    import pandas as pd

    from mirrorbench.bench.runner import run_experiment

    r = space.file.rendered
    frames = r.frames if frames is None else frames
    spp = r.spp if spp is None else spp
    distances = list(r.distances_m if distances is None else distances)
    variants = {did: scene_overrides(d) for did, d in designs.items()}
    exp_a = _experiment(space, "design_approach", variants, {"rig.distance_m": distances}, frames, spp, extra_overrides)
    t0 = time.time()
    a_dir = run_experiment(exp_a, f"{out_dir}/approach", cache_dir=cache_dir, progress=progress, workers=workers)
    reuse = [_cache_reuse(a_dir, t0)]
    fr = pd.read_parquet(a_dir / "frames.parquet")
    curves = approach_curves(fr)
    rows = {did: scores_from_curves(curves[curves["variant"] == did]) for did in designs}
    tv, meta = touchdown_variants(space, designs)
    t_dir = None
    if tv:
        exp_t = _experiment(space, "design_touchdown", tv, {}, frames, spp, extra_overrides)
        t0 = time.time()
        t_dir = run_experiment(exp_t, f"{out_dir}/touchdown", cache_dir=cache_dir, progress=progress, workers=workers)
        reuse.append(_cache_reuse(t_dir, t0))
        ts = touchdown_scores(pd.read_parquet(t_dir / "poses.parquet"), pd.read_parquet(t_dir / "frames.parquet"), meta)
        for did, rec in ts.items():
            rows[did].update(rec)
    for did in rows:
        rows[did].setdefault("pose_error_cm", math.nan)
        rows[did]["no_marker_frac"] = math.nan
    return {"rows": rows, "curves": curves, "approach_dir": a_dir, "touchdown_dir": t_dir,
            "datasets_cached": sum(c for c, _m in reuse), "datasets_made": sum(m for _c, m in reuse)}


def _cache_reuse(run_dir, started: float) -> tuple[int, int]:
    """(datasets the run found complete in the render cache, datasets it made): a dataset whose
    completion mark predates the run's start was reused."""
    import json
    from pathlib import Path

    info = json.loads((Path(run_dir) / "run.json").read_text())
    cached = made = 0
    for ds in sorted({d["dataset"] for d in info["datasets"]}):   # a dataset two points share counts once
        mark = Path(ds) / ".complete"
        if mark.is_file() and mark.stat().st_mtime < started:
            cached += 1
        else:
            made += 1
    return cached, made


# ----------------------------------------------------------------------------- image-level visibility
#: Scene overrides of :func:`visibility_sweep`: a pinhole (the chief rays the optics model uses),
#: a white open floor under a uniform environment, nothing else in the scene.
PROBE_OVERRIDES = {"camera.aperture_radius_m": 0.0, "room.enabled": False, "distractors": [],
                   "lighting.kind": "indoor", "lighting.panels": [], "lighting.ambient": 1.0,
                   "floor.texture": "none", "floor.color": [0.8, 0.8, 0.8], "floor.roughness": 1.0,
                   "rig.distance_m": 0.0, "sensor.enabled": False, "video.codec": "none",
                   "motion.jitter_position_m": 0.0, "motion.jitter_angle_deg": 0.0}


def visibility_sweep(scene, distances_m, side_m: float = 0.03, scale: float = 0.25, spp: int = 4,
                     threshold: float = 0.05) -> np.ndarray:
    """(N,) bool: whether any pixel of a rendered frame shows a ``side_m`` marker lying flat with
    its centre ``distances_m[i]`` ahead of the lens (horizontal, along the heading), at the scene's
    rig height -- rendered ground truth of what the views see, independent of the optics model.
    A pixel shows it when it differs by more than ``threshold`` (linear) from the same frame
    without the marker (same seed: the same samples elsewhere)."""
    from mirrorbench.render.renderer import Renderer

    sc = scene.with_overrides({**PROBE_OVERRIDES, "camera.scale": float(scale), "marker.side_m": float(side_m),
                               "render.spp": int(spp)})
    with Renderer(sc) as r:
        T_wb = sc.T_world_body(r.T_body_cam)
        lens_x = float((T_wb @ r.T_body_cam)[0, 3])
        T0 = sc.T_world_marker()

        def at(d):
            T = T0.copy()
            T[0, 3] = lens_x + d
            return T

        ref = r.render(T_wb, at(-50.0), seed=0)
        out = []
        for d in distances_m:
            img = r.render(T_wb, at(float(d)), seed=0)
            out.append(bool((np.abs(img - ref).max(axis=2) > threshold).any()))
    return np.array(out)


def sheet_frames(space, design: dict, distances_m, scale: float | None = None, spp: int | None = None) -> list:
    """[(distance, sRGB uint8 image)]: clean renders (no sensor, no jitter) of the design's scene
    with the marker flat ``distance`` ahead of the lens, for the design sheets."""
    from mirrorbench.colour import srgb_oetf
    from mirrorbench.render.renderer import Renderer

    r = space.file.rendered
    sc = space.base_scene().with_overrides({**scene_overrides(design), "rig.distance_m": 0.0,
                                            "camera.scale": float(scale or r.sheet_scale),
                                            "render.spp": int(spp or r.sheet_spp),
                                            "sensor.enabled": False, "video.codec": "none"})
    out = []
    with Renderer(sc) as ren:
        T_wb = sc.T_world_body(ren.T_body_cam)
        lens_x = float((T_wb @ ren.T_body_cam)[0, 3])
        for d in distances_m:
            T = sc.T_world_marker().copy()
            T[0, 3] = lens_x + float(d)
            img = ren.render(T_wb, T, seed=0)
            img = img * (0.9 / max(1e-6, float(np.percentile(img, 99))))   # a display exposure
            out.append((float(d), (np.clip(srgb_oetf(np.clip(img, 0, 1)), 0, 1) * 255).astype(np.uint8)))
    return out
