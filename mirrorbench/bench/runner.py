"""Run an experiment: render (or reuse a cached dataset) per sweep point, detect, solve, score.

Writes into the output directory (the report writer reads only these):

- ``frames.parquet``: one row per sweep point x frame x detector x ground-truth marker x view
  (:data:`FRAME_COLUMNS`), the GT-centric table every rate is computed from. Times: ``*_time_s``
  are the CPU time of this process (robust to other jobs on a shared machine; the detectors and
  solvers run in this thread, OpenCV's own threads included), ``*_wall_s`` the wall-clock time;
  ``proc_*`` = detector + the first solver on every detection (the processing loop);
- ``detections.parquet``: one row per detection (correct or false), :data:`DETECTION_COLUMNS`;
- ``poses.parquet``: one row per correct detection x solver, :data:`POSE_COLUMNS` (errors in cm
  and degrees, camera and body frames);
- ``points.csv``: the per point x detector summary (:func:`scoring.aggregate_points`);
- ``run.json``: the experiment config, the sweep points, datasets used, versions, machine,
  timings.

Datasets are cached under ``cache/<scene>-<hash>/`` keyed by the hash of everything that changes
the images (scene config at the point, frames, spp, seed, mirrorbench version), so a rerun or
``mirrorbench report`` never re-renders.

With ``workers`` > 1 or a ``scheduler`` the missing datasets render on a Dask cluster
(:mod:`mirrorbench.dataset.distributed`: clean points as frame batches, sensor/video points as
one task each) while this process scores every point as its dataset completes; the datasets are
the same files and the tables the same rows (timings aside); ``run.json`` gains ``cluster``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from mirrorbench import __version__
from mirrorbench.atomic_io import atomic_write, atomic_write_bytes, atomic_write_text
from mirrorbench.bench import scoring
from mirrorbench.bench.experiment import CLEAN_OVERRIDES, Experiment, point_scene
# the rendering-code hash (and DATASET_CODE, re-exported) live in dataset/ so that the calibration
# study, before bench in the stage order, records it too
from mirrorbench.dataset.provenance import DATASET_CODE, dataset_code_hash  # noqa: F401
from mirrorbench.dataset.writer import config_hash
from mirrorbench.dataset.sources import RendererCache, effects_enabled, render_signature  # noqa: F401
from mirrorbench.errors import InputError, MirrorbenchError
from mirrorbench.markers import marker_model
from mirrorbench.optics import camera_model, camera_mount, mirror_model

FRAME_COLUMNS = (
    "point", "frame", "detector", "marker", "marker_id", "view", "in_view", "side_px", "distance_m",
    "edge_margin_px", "detected", "found", "found_corner_rmse_px", "corner_rmse_px", "max_corner_err_px", "decoded_id", "id_correct",
    "order_rotation", "method", "det_time_s", "det_wall_s", "proc_time_s", "proc_wall_s", "n_dets_frame",
    "n_false_frame", "cra_contour_vertices", "cra_contour_stage",
)
DETECTION_COLUMNS = ("point", "frame", "detector", "view", "marker", "id", "method", "score",
                     "correct", "false_positive", "mirrored_order", "gt_marker", "corner_rmse_px",
                     "corners_px")
POSE_COLUMNS = ("point", "frame", "detector", "marker", "view", "distance_m", "side_px", "solver",
                "err_t_cm", "err_rot_deg", "err_t_body_cm", "err_rot_body_deg", "flip", "ambiguous",
                "reproj_error_px", "solve_time_s", "corner_rmse_px")


# ----------------------------------------------------------------------------- models
def evaluation_models(scene, evaluate):
    """(camera, mirror geometry, T_body_cam) the EVALUATOR uses: the scene's true models, perturbed
    by ``evaluate`` (an :class:`EvaluateConfig`) in calibration-mismatch mode."""
    cam = camera_model(scene)
    mount = camera_mount(scene)
    mirror = mirror_model(scene)
    if not evaluate.is_exact:
        fy_rel = evaluate.fy_rel if evaluate.fy_rel else evaluate.fx_rel
        cam = dataclasses.replace(
            cam, fx=cam.fx * (1 + evaluate.fx_rel), fy=cam.fy * (1 + fy_rel),
            cx=cam.cx + evaluate.cx_px, cy=cam.cy + evaluate.cy_px,
            dist=tuple(np.asarray(cam.dist) + np.asarray(evaluate.dist_delta)))
        mirror = dataclasses.replace(mirror, tilt_deg=mirror.tilt_deg + evaluate.mirror_tilt_deg)
        mount = dataclasses.replace(mount, tilt_down_deg=mount.tilt_down_deg + evaluate.mount_tilt_down_deg)
    return cam, mirror.geometry(mount), mount.T_body_cam


class GroundTruthDetector:
    """A pseudo-detector returning the exact GT corners of every marker fully in view: pose errors
    with it are the solver + model (calibration) part alone, without detection error."""

    def __init__(self):
        self.gt_rows = []

    def detect(self, image):
        from mirrorbench.detect.types import Detection

        return [Detection(view=g["view"], marker=g["marker"], id=int(g["marker_id"]),
                          corners_px=np.asarray(g["corners_px"], float).reshape(4, 2), method="opencv")
                for g in self.gt_rows if g["in_view"]]


def make_detector(name: str, camera, geometry, marker=None):
    """Detector by experiment name: ``opencv`` (OpenCV ArUco in both views), ``opencv+cra`` (the
    fused coarse-to-fine detector, CRA when OpenCV misses), ``opencv+cra_authors`` (the authors'
    loop: OpenCV on the split-and-flipped frame, then their CRA on the whole frame,
    :class:`mirrorbench.detect.authors.AuthorsDetector`; it is handed the RGB frame, the others
    the gray one), ``cra`` (CRA alone), ``gt``."""
    if name == "gt":
        return GroundTruthDetector()
    from mirrorbench import detect

    if name == "opencv":
        return detect.FusedDetector(camera, mirror_geometry=geometry, use_cra=False, marker=marker)
    if name == "opencv+cra":
        return detect.FusedDetector(camera, mirror_geometry=geometry, use_cra=True, marker=marker)
    if name == "opencv+cra_authors":
        from mirrorbench.detect.authors import AuthorsDetector

        return AuthorsDetector(camera, mirror_geometry=geometry, marker=marker)
    if name == "cra":
        return detect.CRADetector(camera, mirror_geometry=geometry, marker=marker)
    raise InputError(f"unknown detector {name!r}")


def _cra_of(det):
    """The CRA a detector runs (None for OpenCV alone and the GT pseudo-detector): its
    ``contour_census`` fills ``cra_contour_vertices`` / ``cra_contour_stage`` (what that CRA makes
    of the in-view outer marker: the vertex count of the contour outlining it and the first
    test it fails), outside the timed detection."""
    from mirrorbench.detect import AuthorsDetector, CRADetector, FusedDetector

    if isinstance(det, CRADetector):
        return det
    if isinstance(det, FusedDetector):
        return det.cra if det.use_cra else None
    if isinstance(det, AuthorsDetector):
        return det.cra
    return None


# ----------------------------------------------------------------------------- datasets
def dataset_key(scene, frames: int, spp: int, seed: int) -> str:
    """Cache key of a dataset's CONFIG (scene at the point, frames, spp, seed, version)."""
    return config_hash({"scene": scene.to_dict(), "frames": frames, "spp": spp, "seed": seed,
                        "mirrorbench": __version__}, 16)


#: Moved to :mod:`mirrorbench.dataset.sources` (the distributed path needs them below bench);
#: the names stay importable from here.
RendererPool = RendererCache
FRAME_STORE_DIR = "frames"  # cache/frames: linear renders shared by every point and run (dataset.frame_store)


def point_key(scene, frames: int, spp: int, seed: int, reference: tuple | None = None) -> str:
    """Cache key of a point's dataset: :func:`dataset_key`, plus the reference (spp, margin px) of a
    paired reference dataset (its marker windows are rendered at the reference spp)."""
    key = dataset_key(scene, frames, spp, seed)
    if reference:
        key = config_hash({"dataset": key, "reference_spp": int(reference[0]), "margin_px": float(reference[1])}, 16)
    return key


def dataset_dir(scene, cache_dir: Path, frames: int, spp: int, seed: int, reuse_stale: bool = False,
                reference: tuple | None = None):
    """``(directory, complete)``: the point's cache slot ``cache/<scene>-<config key>-<code hash>/``
    (or, with ``reuse_stale``, the newest complete one of the same config from older source)."""
    key = point_key(scene, frames, spp, seed, reference)
    code = dataset_code_hash()[:8]
    d = Path(cache_dir) / f"{scene.name}-{key}-{code}"
    if (d / ".complete").is_file():
        return d, True
    if reuse_stale:
        old = sorted((p for p in Path(cache_dir).glob(f"{scene.name}-{key}-*") if (p / ".complete").is_file()),
                     key=lambda p: (p / ".complete").stat().st_mtime)
        if old:
            return old[-1], True
    return d, False


def mark_complete(d: Path, scene, frames: int, spp: int, seed: int, reference: tuple | None = None) -> None:
    """The cache's completion mark (written by the client only, atomically)."""
    atomic_write_bytes(Path(d) / ".complete",
                       f"{point_key(scene, frames, spp, seed, reference)} {dataset_code_hash()[:8]}\n".encode())


def ensure_dataset(scene, cache_dir: Path, frames: int, spp: int, seed: int, pool: RendererPool | None = None,
                   reuse_stale: bool = False, reference: tuple | None = None) -> Path:
    """Render the point's dataset into the cache unless a complete one exists for the same config
    and the same rendering/ground-truth source (``cache/<scene>-<config key>-<code hash>/``).
    ``reuse_stale`` also accepts one rendered by older source (same config).

    A scene that enables the sensor/ISP, the video link or motion blur (:func:`effects_enabled`)
    renders through :func:`mirrorbench.dataset.realistic.render_realistic_dataset` (frames of one
    point form a sequence: auto-exposure lag, H.264 GOP); the key holds the whole scene, its
    ``sensor``/``video`` sections included, so every effect setting has its own dataset and a
    scene with all of them off shares the clean one (the pipeline then gives the same bytes).
    ``reference``: (reference spp, margin px): the marker windows of every frame are rendered at the
    reference spp (:class:`mirrorbench.bench.reference.ReferenceCropRenderer`)."""
    from mirrorbench.dataset import writer

    d, complete = dataset_dir(scene, cache_dir, frames, spp, seed, reuse_stale, reference)
    if complete:
        return d
    d.parent.mkdir(parents=True, exist_ok=True)
    renderer = pool.get(scene) if pool is not None else None
    if reference:
        from mirrorbench.bench.reference import ReferenceCropRenderer
        from mirrorbench.render.renderer import Renderer

        renderer = ReferenceCropRenderer(renderer or Renderer(scene), scene, *reference)
    if effects_enabled(scene):
        from mirrorbench.dataset.realistic import render_realistic_dataset

        def render(**kw):
            # stateful along the sequence (AE, GOP): always render the whole sequence afresh
            return render_realistic_dataset(scene, d, renderer=renderer, frames=frames, spp=spp, seed=seed,
                                            progress=False, overwrite=True, **kw)
    else:
        def render(**kw):
            return writer.render_dataset(scene, d, frames=frames, spp=spp, seed=seed, progress=False,
                                         renderer=renderer, **kw)
    try:
        render()
    except MirrorbenchError:
        if not d.exists() or effects_enabled(scene):
            raise
        # a stale partial dataset of another config in our own cache slot: replace it
        render(overwrite=True)
    mark_complete(d, scene, frames, spp, seed, reference)
    return d


def _array(v, shape):
    return np.asarray(v, dtype=float).reshape(shape)


def _evaluate_point(exp, pi: int, sc, ds: Path, gt, frame_rows: list, det_rows: list, pose_rows: list,
                    on_frame=lambda: None) -> None:
    """Run every detector and solver of ``exp`` on point ``pi``'s dataset ``ds`` (ground truth
    ``gt``) and append its rows to the three tables; ``on_frame()`` after each frame."""
    primary = exp.solvers[0]
    cam, geom, T_body_cam = evaluation_models(sc, exp.evaluate)
    marker = marker_model(sc)
    detectors = {name: make_detector(name, cam, geom, marker) for name in exp.detectors}
    # the authors' loop takes the RGB frame as djitellopy delivers it (its colour conversions are
    # theirs); every other detector the gray frame
    rgb_input = {name for name, det in detectors.items() if getattr(det, "frame_input", "gray") == "rgb"}
    for fi, g_frame in gt.groupby("frame", sort=True):
        gt_rows = g_frame.to_dict("records")
        for g in gt_rows:
            g["corners_px"] = _array(g["corners_px"], (4, 2))
        gray = _read_gray(ds / gt_rows[0]["image"])
        rgb = _read_rgb(ds / gt_rows[0]["image"]) if rgb_input else None
        for name, det in detectors.items():
            if isinstance(det, GroundTruthDetector):
                det.gt_rows = gt_rows
            img = rgb if name in rgb_input else gray
            t1, c1 = time.perf_counter(), time.process_time()
            dets = det.detect(img)
            det_wall, det_time = time.perf_counter() - t1, time.process_time() - c1
            gts, dss = scoring.score_frame(dets, gt_rows)
            loose = scoring.score_frame(dets, gt_rows, rel_tol=scoring.FOUND_REL_TOL)[0]
            # Pose for every detection with every solver; the primary solver's time is part
            # of the processing loop (a real loop solves whatever it detected).
            poses = {}
            pose_time = pose_wall = 0.0
            for j, d in enumerate(dets):
                for s in exp.solvers:
                    t2, c2 = time.perf_counter(), time.process_time()
                    try:
                        res = _solve(d, cam, geom, marker, s)
                    except Exception as e:  # a solver failing on a bad quad is a result
                        res = e
                    dt, dc = time.perf_counter() - t2, time.process_time() - c2
                    if s == primary:
                        pose_time += dc
                        pose_wall += dt
                    poses[(j, s)] = (res, dt)
            n_false = sum(1 for s in dss if s["false_positive"])
            cra = _cra_of(det)
            for g, sc_g, fnd in zip(gt_rows, gts, loose):
                census = (cra.contour_census(img, g["corners_px"], g["view"])
                          if cra is not None and g["marker"] == "outer" and g["in_view"]
                          else {"vertices": -1, "stage": ""})
                frame_rows.append({
                    "point": pi, "frame": int(fi), "detector": name, "marker": g["marker"],
                    "marker_id": int(g["marker_id"]), "view": g["view"], "in_view": bool(g["in_view"]),
                    "side_px": float(g["side_px"]), "distance_m": float(g["distance_m"]),
                    "edge_margin_px": float(g.get("edge_margin_px", np.nan)),
                    "detected": sc_g["detected"], "found": bool(fnd["detected"]),
                    "found_corner_rmse_px": fnd["corner_rmse_px"], "corner_rmse_px": sc_g["corner_rmse_px"],
                    "max_corner_err_px": sc_g["max_corner_err_px"], "decoded_id": sc_g["decoded_id"],
                    "id_correct": sc_g["id_correct"], "order_rotation": sc_g["order_rotation"],
                    "method": sc_g["method"], "det_time_s": det_time, "det_wall_s": det_wall,
                    "proc_time_s": det_time + pose_time, "proc_wall_s": det_wall + pose_wall,
                    "n_dets_frame": len(dets),
                    "n_false_frame": n_false, "cra_contour_vertices": int(census["vertices"]),
                    "cra_contour_stage": census["stage"]})
            for j, (d, ds_) in enumerate(zip(dets, dss)):
                gi = ds_["gt_index"]
                det_rows.append({
                    "point": pi, "frame": int(fi), "detector": name, "view": d.view, "marker": d.marker,
                    "id": -1 if d.id is None else int(d.id), "method": d.method, "score": float(d.score),
                    "correct": ds_["correct"], "false_positive": ds_["false_positive"],
                    "mirrored_order": ds_["mirrored_order"],
                    "gt_marker": gt_rows[gi]["marker"] if gi >= 0 else "",
                    "corner_rmse_px": ds_["corner_rmse_px"],
                    "corners_px": np.asarray(d.corners_px, float).ravel().tolist()})
                if gi < 0:
                    continue
                g = gt_rows[gi]
                for s in exp.solvers:
                    res, dt = poses[(j, s)]
                    rec = {"point": pi, "frame": int(fi), "detector": name, "marker": g["marker"],
                           "view": g["view"], "distance_m": float(g["distance_m"]),
                           "side_px": float(g["side_px"]), "solver": s, "solve_time_s": dt,
                           "corner_rmse_px": ds_["corner_rmse_px"]}
                    if isinstance(res, Exception) or res is None:
                        rec.update(err_t_cm=np.nan, err_rot_deg=np.nan, err_t_body_cm=np.nan,
                                   err_rot_body_deg=np.nan, flip=False, ambiguous=False,
                                   reproj_error_px=np.nan)
                    else:
                        ps = scoring.pose_scores(res.T_cam_marker, _array(g["T_cam_marker"], (4, 4)),
                                                 T_body_cam, _array(g["T_body_marker"], (4, 4)))
                        rec.update(ps, ambiguous=bool(getattr(res, "ambiguous", False)),
                                   reproj_error_px=float(getattr(res, "reproj_error_px", np.nan)))
                    pose_rows.append(rec)
        on_frame()


# ----------------------------------------------------------------------------- running
def run_experiment(exp: Experiment, out_dir, quick: bool = False, cache_dir=None,
                   progress: bool = True, reuse_stale: bool = False, clean: bool = False, workers: int = 1,
                   scheduler: str | None = None) -> Path:
    """Render/score every sweep point of ``exp`` and write the tables (see module doc) into
    ``out_dir``; returns it. Call :func:`mirrorbench.bench.report.write_report` to make the report.
    ``clean``: apply :data:`CLEAN_OVERRIDES` (no sensor noise, lossless, no motion blur).

    ``workers`` > 1 or ``scheduler``: the datasets not in the cache render on a Dask cluster
    (:func:`_render_distributed`; same datasets byte for byte), while this process detects and
    scores each point as its dataset completes; the tables are the same as with one process
    (rows in point order), apart from the timing columns."""
    import pandas as pd
    from tqdm import tqdm

    from mirrorbench.dataset.reader import load_dataset

    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise MirrorbenchError(f"cannot create output directory {out}: {e.strerror}") from None
    if not os.access(out, os.W_OK):
        raise MirrorbenchError(f"output directory {out} is not writable")
    cache = Path(cache_dir) if cache_dir else Path("cache")
    base = exp.base_scene(quick)
    if clean:
        base = base.with_overrides(dict(CLEAN_OVERRIDES))
    points = exp.points(quick)
    frames_n, spp, seed = exp.n_frames(quick), exp.n_spp(quick) or base.render.spp, exp.seed
    # Validate every point's scene before the first render.
    scenes = [point_scene(base, p, exp.source, exp.variants) for p in points]
    if clean:  # after the variants, which may switch effects on
        scenes = [s.with_overrides(dict(CLEAN_OVERRIDES)) for s in scenes]

    frame_rows, det_rows, pose_rows, datasets = [], [], [], []
    t_render = t_eval = 0.0
    cluster_info = None
    if workers > 1 or scheduler:
        refs = [(exp.reference_spp(quick), exp.reference.margin_px) if pt.get("reference") else None
                for pt in points]
        res = _render_distributed(exp, points, scenes, refs, cache, frames_n, spp, seed, reuse_stale, progress,
                                  workers, scheduler)
        if res is not None:
            per_point, t_render, t_eval, cluster_info = res
            for pi in range(len(points)):
                fr, dr_, pr, entry = per_point[pi]
                frame_rows += fr
                det_rows += dr_
                pose_rows += pr
                datasets.append(entry)
    if any(pt.get("reference") for pt in points):
        # the reference points reuse their default point's full frames (same poses and seeds)
        from mirrorbench.bench.reference import FrameMemoPool

        pool = FrameMemoPool(frames_n, frame_store=cache / FRAME_STORE_DIR)
    else:
        pool = RendererPool(frame_store=cache / FRAME_STORE_DIR)
    bar = tqdm(total=len(points) * frames_n, unit="frame", desc=exp.name, disable=not progress,
               dynamic_ncols=True, file=sys.stderr, smoothing=0.0)
    for pi, (pt, sc) in enumerate(zip(points, scenes)):
        if cluster_info is not None:  # rendered and scored on the cluster
            break
        bar.set_postfix_str(", ".join(f"{k}={v}" for k, v in pt.items()) + " (render)")
        t0 = time.perf_counter()
        # A sweep over render.spp sets the spp per point (spp convergence).
        spp_pt = int(pt.get("render.spp", spp))
        ref = (exp.reference_spp(quick), exp.reference.margin_px) if pt.get("reference") else None
        ds = ensure_dataset(sc, cache, frames_n, spp_pt, seed, pool, reuse_stale, reference=ref)
        t_render += time.perf_counter() - t0
        manifest, gt = load_dataset(ds)
        datasets.append({"point": pi, "dataset": str(ds), "effects": effects_enabled(sc),
                         **{k: v for k, v in pt.items()}})
        bar.set_postfix_str(", ".join(f"{k}={v}" for k, v in pt.items()) + " (detect)")
        t0 = time.perf_counter()
        _evaluate_point(exp, pi, sc, ds, gt, frame_rows, det_rows, pose_rows, on_frame=lambda: bar.update(1))
        t_eval += time.perf_counter() - t0
    bar.close()
    pool.close()

    point_df = pd.DataFrame([{"point": i, **p} for i, p in enumerate(points)])
    frames = _with_point_cols(pd.DataFrame(frame_rows, columns=list(FRAME_COLUMNS)), point_df)
    dets = _with_point_cols(pd.DataFrame(det_rows, columns=list(DETECTION_COLUMNS)), point_df)
    poses = _with_point_cols(pd.DataFrame(pose_rows, columns=list(POSE_COLUMNS)), point_df)
    _atomic_parquet(frames, out / "frames.parquet")
    _atomic_parquet(dets, out / "detections.parquet")
    _atomic_parquet(poses, out / "poses.parquet")
    info = {
        "experiment": exp.to_dict(), "experiment_file": exp.source, "quick": quick,
        "points": points, "sweep_keys": list(points[0]) if points and points[0] else [],
        "frames_per_point": frames_n, "spp": spp, "seed": seed, "datasets": datasets, "clean": clean,
        "effects": effects_enabled(base),
        "variant_scenes": {p["variant"]: s.to_dict() for p, s in zip(points, scenes) if "variant" in p},
        "dataset_code_hash": dataset_code_hash()[:8], "reuse_stale": reuse_stale,
        "scene": base.to_dict(), "scene_file": str(exp.scene_path()),
        # the camera the base scene resolved to (preset values included): reports read this, not
        # the preset of whatever code rebuilds them
        "camera_model": camera_model(base).to_dict(),
        "timing_s": {"render": t_render, "evaluate": t_eval},
        "machine": {"platform": platform.platform(), "processor": platform.processor(),
                    "cpu_count": os.cpu_count(), "python": platform.python_version()},
        "versions": _versions(),
        **({"cluster": cluster_info} if cluster_info is not None else {}),
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    atomic_write_text(out / "run.json", json.dumps(info, indent=2, default=_json_default))
    return out


def _needs_overwrite(d: Path, cfg_hash: str) -> bool:
    """A stale dataset of another config (or files without a manifest) in our own cache slot."""
    from mirrorbench.dataset import writer

    man = d / writer.MANIFEST
    if man.is_file():
        try:
            return json.loads(man.read_text()).get("config_hash") != cfg_hash
        except (OSError, ValueError, AttributeError):
            return True
    return any((d / q).exists() for q in (writer.GT_TABLE, writer.IMAGES, writer.SHARDS))


def _render_distributed(exp, points, scenes, refs, cache: Path, frames_n: int, spp: int, seed: int,
                        reuse_stale: bool, progress: bool, workers: int, scheduler):
    """Render the points' missing datasets on a Dask cluster and score each as it completes.

    ``refs``: per point, None or the reference (spp, margin px) of a paired reference dataset; those
    render in this process after the cluster's (their crop renderer belongs to bench, which the
    workers' dataset stage does not import).

    Returns ``({point: (frame rows, detection rows, pose rows, dataset entry)}, render s, evaluate s,
    cluster info)``, or None when every dataset is already in the cache (nothing to distribute).
    A failed frame does not stop the other points; the run then ends with an error listing every
    failed frame (no tables: they would miss frames), and a rerun retries exactly those."""
    from mirrorbench.dataset import distributed as dist
    from mirrorbench.dataset import sources, writer
    from mirrorbench.dataset.reader import load_dataset
    from mirrorbench.render.variant import variant_info

    todo, cached, local = [], [], []
    for pi, (pt, sc) in enumerate(zip(points, scenes)):
        spp_pt = int(pt.get("render.spp", spp))
        d, complete = dataset_dir(sc, cache, frames_n, spp_pt, seed, reuse_stale, refs[pi])
        if complete:
            cached.append((pi, d, spp_pt))
        else:
            (local if refs[pi] else todo).append((pi, d, spp_pt))
    if not todo:
        return None
    per_point: dict = {}
    t_eval = [0.0]

    def evaluate(pi, d):
        t0 = time.perf_counter()
        _, gt = load_dataset(d)
        rows = ([], [], [])
        _evaluate_point(exp, pi, scenes[pi], d, gt, *rows)
        per_point[pi] = (*rows, {"point": pi, "dataset": str(d), "effects": effects_enabled(scenes[pi]),
                                 **{k: v for k, v in points[pi].items()}})
        t_eval[0] += time.perf_counter() - t0

    # The manifest records the variant as the in-process path does (from its renderer).
    vinfo = {"variant": variant_info()["variant"]}
    jobs, job_point = [], []
    for pi, d, spp_pt in todo:
        sc = scenes[pi]
        kind = sources.source_kind(sc)
        plan = writer.plan_dataset(sc, d, frames_n, spp_pt, seed, None, sources.postprocess_name(kind),
                                   variant_info=vinfo)
        # a sequence always renders afresh (its state starts at frame 0), as in one process
        overwrite = kind != sources.CLEAN or _needs_overwrite(d, plan.cfg_hash)
        d.parent.mkdir(parents=True, exist_ok=True)
        jobs.append(dist.Job(plan=plan, kind=kind, overwrite=overwrite, label=f"point {pi}"))
        job_point.append((pi, d, spp_pt))
    for pi, d, _ in cached:
        evaluate(pi, d)

    def on_done(ji, job):
        pi, d, spp_pt = job_point[ji]
        if job.ok:
            mark_complete(d, scenes[pi], frames_n, spp_pt, seed)
            evaluate(pi, d)

    t0 = time.perf_counter()
    with dist.ClusterSession(workers, scheduler) as session:
        summary = dist.run_jobs(session, jobs, progress=progress, desc=exp.name, on_done=on_done)
    dist.sweep_stale_temporaries(jobs)
    if not summary.failed:
        pool = RendererPool(frame_store=cache / FRAME_STORE_DIR)
        try:
            for pi, _, spp_pt in local:
                evaluate(pi, ensure_dataset(scenes[pi], cache, frames_n, spp_pt, seed, pool, reuse_stale,
                                            reference=refs[pi]))
        finally:
            pool.close()
    t_render = time.perf_counter() - t0 - (t_eval[0])
    if summary.failed:
        raise dist.FramesFailed(f"{summary.n_failed()} frame(s) failed (the other frames and points are cached; "
                                "rerun the same command to retry them):\n" + summary.failure_text(),
                                summary.failed)
    info = {"workers": summary.workers, "scheduler": scheduler, "tasks": summary.tasks, "retried": summary.retried,
            "rendered": summary.rendered, "resumed": summary.resumed, "cached_points": len(cached),
            "render_wall_s": summary.wall_s, "per_frame_s": {k: v for k, v in summary.timings.items()
                                                             if k.endswith("_s")}}
    return per_point, t_render, t_eval[0], info


def _solve(det, camera, geometry, marker, solver):
    """``solver``: a method name, or ``method@conversion`` (mirror conversion 'householder'|'paper')."""
    from mirrorbench.pose import solve_detection_pose

    method, _, conversion = solver.partition("@")
    return solve_detection_pose(det, camera, geometry, marker, method=method,
                                conversion=conversion or "householder")


def _read_gray(path: Path) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise InputError(f"cannot read image {path}")
    return img


def _read_rgb(path: Path) -> np.ndarray:
    """The frame as an RGB uint8 array (H, W, 3): what djitellopy delivers (a gray PNG gives three
    equal channels)."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(f"cannot read image {path}")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _with_point_cols(df, point_df):
    """Add the sweep values as columns (``rig.distance_m`` ...) next to ``point``."""
    if point_df.shape[1] <= 1:
        return df
    return df.merge(point_df, on="point", how="left")[list(point_df.columns) + [c for c in df.columns if c != "point"]]


def _atomic_parquet(df, path: Path):
    atomic_write(path, lambda p: df.to_parquet(p, index=False))


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    return str(o)


def _versions() -> dict:
    out = {"mirrorbench": __version__, "numpy": np.__version__}
    for mod in ("cv2", "pandas", "mitsuba", "drjit"):
        m = sys.modules.get(mod)  # never import mitsuba here: render/variant.py picks its variant
        out[mod] = getattr(m, "__version__", "?") if m is not None else None
    m = sys.modules.get("mitsuba")
    if m is not None:
        try:
            out["mitsuba_variant"] = m.variant()
        except Exception:  # pragma: no cover
            pass
    return out
