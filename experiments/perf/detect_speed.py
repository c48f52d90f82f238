"""Detector speed and recall on the Table-1 renders, side by side in one process (``make bench``).

Frames: ``experiments/table1.toml`` exactly (its scene, realistic image pipeline, frames, spp and
seed), at the Table-1 distances 1.6-4.2 m plus 0.7, 0.9 and 1.1 m (the top view), rendered
through the experiment cache (``cache/``; ``make table1`` fills the same cache, so after it only
the three near points render: ~3 min here, once). Compared, interleaved round by round (the
machine is shared: each figure is the median over rounds of the mean time per frame):

- ``pair``: OpenCV defaults (``cv2.aruco.ArucoDetector(DICT_5X5_50, DetectorParameters())``)
  on the frame plus on its flipped copy: the baseline of the speed targets;
- ``plain``: one such call on the frame;
- ``authors``: :class:`AuthorsDetector` ("OpenCV + CRA (authors)");
- ``fused``: :class:`FusedDetector` (both views, nested-marker completion, CRA where OpenCV
  failed, the two views on two threads); ``fused_2win``: the previous defaults (ArUco windows 7
  and 23 in one pass, cornerSubPix, no nested-marker completion, one thread), the recall reference;
- ``tracking``: the fused detector with ``tracking=True`` over each distance's frame sequence
  (the tripod's jitter) on the distances where the fused detector finds the marker in every
  frame (where tracking applies): the first frame starts the track (a full search, untimed),
  the rest are timed against the pair on the same frames.

Wall time is what the targets use; CPU time (process time, all threads summed) is printed too:
it is the work done, the better figure on a loaded machine.

Recall: every ground-truth marker in view is scored with :func:`mirrorbench.bench.scoring.score_frame`
(strict: corners within max(2 px, 5 % of the side)); ``frames`` = frames with a correct
detection / frames with a marker in view; ``markers>=40px`` = correct / in-view markers whose
side is >= 40 px; false = detections matching no marker. The pair is scored with its decodes
mapped back to frame pixels (the flipped copy's in the top view).

Run: ``.venv/bin/python experiments/perf/detect_speed.py [--rounds 5] [--time-frames 4] [--frames N]``
(``--cra-sweep``: the CRA variants' recall on far synthetic markers instead; ``--rendered``: the
fused detector's corner errors with ``cornerSubPix`` alone and with the edge refinement on
64-spp renders, about a minute.)
Targets (issue): fused >= 3x the pair on full frames, tracking >= 10x, no recall lost.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import cv2
import numpy as np
from mirrorbench.markers import marker_model
from mirrorbench.optics import camera_model, camera_mount, mirror_model

ROOT = Path(__file__).resolve().parents[2]
NEAR_M = (0.7, 0.9, 1.1)


def table1_frames(distances=None, cache="cache", progress=True, frames=None):
    """[(distance_m, frame, gray, gt_rows)] of experiments/table1.toml at ``distances`` (default:
    its sweep plus the top-view distances), rendered through the experiment cache (``frames``
    per distance: default the experiment's, which reuses ``make table1``'s datasets)."""
    from tqdm import tqdm

    from mirrorbench.bench.experiment import load_experiment, point_scene
    from mirrorbench.bench.runner import RendererPool, ensure_dataset
    from mirrorbench.dataset.reader import load_dataset

    exp = load_experiment(ROOT / "experiments" / "table1.toml")
    base = exp.base_scene()
    if distances is None:
        distances = list(NEAR_M) + [p["rig.distance_m"] for p in exp.points()]
    pool = RendererPool()
    out = []
    try:
        for d in tqdm(distances, desc="table1 frames", unit="point", disable=not progress):
            scene = point_scene(base, {"rig.distance_m": d}, exp.source, exp.variants)
            spp = exp.n_spp() or scene.render.spp
            ds = ensure_dataset(scene, ROOT / cache, frames or exp.n_frames(), spp, exp.seed, pool)
            _, gt = load_dataset(ds)
            for fi, g in gt.groupby("frame", sort=True):
                rows = g.to_dict("records")
                for r in rows:
                    r["corners_px"] = np.asarray(r["corners_px"], float).reshape(4, 2)
                gray = cv2.imread(str(Path(ds) / rows[0]["image"]), cv2.IMREAD_GRAYSCALE)
                out.append((float(d), int(fi), gray, rows))
    finally:
        pool.close()
    return out, exp


class PlainPair:
    """OpenCV defaults on the frame and on its flipped copy; decodes as Detections (frame pixels)."""

    def __init__(self, camera, geometry, marker):
        from mirrorbench.detect import ViewLayout

        self.det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_50),
                                           cv2.aruco.DetectorParameters())
        self.layout = ViewLayout(camera, geometry)
        self.marker = marker

    def raw(self, gray):
        self.det.detectMarkers(gray)
        self.det.detectMarkers(gray[::-1].copy())

    def detect(self, gray):
        from mirrorbench.detect.opencv_aruco import classify
        from mirrorbench.detect.types import Detection

        h = gray.shape[0]
        out = []
        for img, flip in ((gray, False), (np.ascontiguousarray(gray[::-1]), True)):
            corners, ids, _ = self.det.detectMarkers(img)
            if ids is None:
                continue
            for c, i in zip(corners, ids.ravel()):
                q = np.asarray(c, float).reshape(4, 2).copy()
                if flip:
                    q[:, 1] = h - 1 - q[:, 1]
                view = str(self.layout.view_of(q.mean(0))[0])
                if (view == "mirror") != flip:
                    continue  # the mirror view decodes only in the flipped copy, the forward one only unflipped
                kind = classify(self.marker, int(i))
                if kind != "unknown":
                    out.append(Detection(view=view, marker=kind, id=int(i), corners_px=q, method="opencv"))
        return out


def recall(detector, frames, reset=None, per_frame=None):
    """(frames ok, frames with a marker, markers>=40px ok, markers>=40px, false detections);
    ``per_frame`` (a list) receives each frame's success flag."""
    from mirrorbench.bench import scoring

    fo = fv = mo = mv = fp = 0
    last_d = None
    for d, _, gray, rows in frames:
        if reset is not None and d != last_d:
            reset()
            last_d = d
        dets = detector.detect(gray)
        gs, ds = scoring.score_frame(dets, rows)
        vis = [i for i, r in enumerate(rows) if r["in_view"]]
        big = [i for i in vis if rows[i]["side_px"] >= 40]
        ok = any(gs[i]["detected"] for i in vis)
        fv += bool(vis)
        fo += ok
        mv += len(big)
        mo += sum(gs[i]["detected"] for i in big)
        fp += sum(s["false_positive"] for s in ds)
        if per_frame is not None:
            per_frame.append(ok)
    return fo, fv, mo, mv, fp


def timed_rounds(methods: dict, counts: dict, rounds: int) -> tuple[dict, dict]:
    """Median over ``rounds`` of each method's wall and CPU (process, all threads) time per frame,
    the methods interleaved within every round. A method returning (wall, cpu) seconds reports
    its own times (it leaves an untimed set-up out)."""
    for fn in methods.values():  # warm-up
        fn()
    wall = {k: [] for k in methods}
    cpu = {k: [] for k in methods}
    for _ in range(rounds):
        for k, fn in methods.items():
            c0, t0 = time.process_time(), time.perf_counter()
            own = fn()
            dt, dc = time.perf_counter() - t0, time.process_time() - c0
            if isinstance(own, tuple):
                dt, dc = own
            wall[k].append(dt / counts[k])
            cpu[k].append(dc / counts[k])
    return ({k: statistics.median(v) for k, v in wall.items()}, {k: statistics.median(v) for k, v in cpu.items()})


def speed(args) -> int:
    import os

    from mirrorbench.detect import ArucoParams, FusedDetector
    from mirrorbench.detect.authors import AuthorsDetector

    frames, exp = table1_frames(progress=not args.quiet, frames=args.frames)
    scene = exp.base_scene()
    cam, geom, marker = camera_model(scene), mirror_model(scene).geometry(camera_mount(scene)), marker_model(scene)
    pair = PlainPair(cam, geom, marker)
    fused = FusedDetector(cam, geom, marker=marker)
    fused2 = FusedDetector(cam, geom, marker=marker, threads=1, complete_nested=False, roi_margin=0.5,
                           aruco_params=ArucoParams(adaptive_win_min=7, adaptive_win_max=23, adaptive_win_step=16,
                                                    corner_refinement="subpix", fallback_win=0))
    tracking = FusedDetector(cam, geom, marker=marker, tracking=True)
    authors = AuthorsDetector(cam, geom, marker=marker)

    # recall on every frame
    ok_fused: list[bool] = []
    rec = {"pair": recall(pair, frames), "authors": recall(authors, frames),
           "fused": recall(fused, frames, per_frame=ok_fused), "fused_2win": recall(fused2, frames),
           "tracking": recall(tracking, frames, reset=tracking.reset)}

    # full frames: the first --time-frames frames of each distance (blind and far ones included)
    per: dict[float, list] = {}
    for f, ok in zip(frames, ok_fused):
        per.setdefault(f[0], []).append((f, ok))
    timed = [f for d in per for f, _ in per[d][: args.time_frames]]
    # tracking: each distance's whole sequence where the fused detector finds the marker in every frame
    seqs = [[f for f, _ in per[d]] for d in per if all(ok for _, ok in per[d])]
    n_seq = sum(len(s) - 1 for s in seqs)   # the first frame of a sequence starts the track, untimed

    def run_tracking():
        wall = cpu = 0.0
        for seq in seqs:
            tracking.reset()
            tracking.detect(seq[0][2])
            c0, t0 = time.process_time(), time.perf_counter()
            for f in seq[1:]:
                tracking.detect(f[2])
            wall, cpu = wall + time.perf_counter() - t0, cpu + time.process_time() - c0
        return wall, cpu

    full = {"pair": lambda: [pair.raw(f[2]) for f in timed],
            "plain": lambda: [pair.det.detectMarkers(f[2]) for f in timed],
            "authors": lambda: [authors.detect(f[2]) for f in timed],
            "fused_2win": lambda: [fused2.detect(f[2]) for f in timed],
            "fused": lambda: [fused.detect(f[2]) for f in timed],
            "pair@tracked": lambda: [pair.raw(f[2]) for s in seqs for f in s[1:]],
            "fused@tracked": lambda: [fused.detect(f[2]) for s in seqs for f in s[1:]],
            "tracking": run_tracking}
    counts = {k: (n_seq if ("tracked" in k or k == "tracking") else len(timed)) for k in full}
    wall, cpu = timed_rounds(full, counts, args.rounds)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"Table-1 renders (experiments/table1.toml: {len(frames) // len(per)} frames x {len(per)} distances "
          f"{min(per):g}-{max(per):g} m, {exp.n_spp() or scene.render.spp} spp, its image pipeline), 960x720; cv2 "
          f"{cv2.__version__}, OpenCV threads {cv2.getNumThreads()}, fused view threads {fused.threads}, "
          f"{os.cpu_count()} CPUs, load average {load:.1f} at the end")
    print(f"full frames: {len(timed)} ({args.time_frames} per distance, blind and far ones included); tracked: "
          f"{n_seq} frames = the {len(seqs)} distances where the fused detector finds the marker in every frame "
          f"({', '.join(f'{s[0][0]:g}' for s in seqs)} m); {args.rounds} interleaved rounds, median of the per-round mean")
    print(f"{'method':14s} {'wall ms':>8s} {'pair/it':>8s} {'cpu ms':>8s} {'pair/it':>8s}")
    for k, base in (("pair", "pair"), ("plain", "pair"), ("authors", "pair"), ("fused_2win", "pair"), ("fused", "pair"),
                    ("pair@tracked", "pair@tracked"), ("fused@tracked", "pair@tracked"), ("tracking", "pair@tracked")):
        print(f"{k:14s} {wall[k] * 1e3:8.2f} {wall[base] / wall[k]:8.2f} {cpu[k] * 1e3:8.2f} {cpu[base] / cpu[k]:8.2f}")
    print()
    print(f"recall on all {len(frames)} frames (strict corners: max(2 px, 5 % of the side)):")
    print(f"{'detector':12s} {'frames':>12s} {'markers>=40px':>14s} {'false':>6s}")
    for k, (fo, fv, mo, mv, fp) in rec.items():
        print(f"{k:12s} {fo:5d}/{fv:<6d} {mo:7d}/{mv:<6d} {fp:6d}")
    r_full, r_trk = wall["pair"] / wall["fused"], wall["pair@tracked"] / wall["tracking"]
    ok_speed = r_full >= 3.0 and r_trk >= 10.0
    ok_recall = rec["fused"][0] >= rec["fused_2win"][0] and rec["fused"][2] >= rec["fused_2win"][2]
    print(f"ratio (wall) fused / pair {r_full:.2f}x (target >= 3), tracking / pair {r_trk:.2f}x (target >= 10): "
          f"{'met' if ok_speed else 'NOT met'}; cpu: {cpu['pair'] / cpu['fused']:.2f}x, "
          f"{cpu['pair@tracked'] / cpu['tracking']:.2f}x; recall vs the 2-window reference: "
          f"{'no loss' if ok_recall else 'LOSS'}")
    return 0


def cra_sweep() -> int:
    """Recall of OpenCV / CRA variants on far markers; false positives on distractor frames."""
    from mirrorbench.detect import CRADetector, CRAParams, FusedDetector, OpenCVArucoDetector
    from mirrorbench.detect.synthetic import background, paste_marker, square_corners_px
    from mirrorbench.optics import CameraModel, CameraMount, MirrorModel

    cam = CameraModel.tello()
    geom = MirrorModel().geometry(CameraMount())
    floor = background(level=200, noise=3, gradient=5)
    variants = {"paper": CRAParams(), "authors rule": CRAParams(diagonal_test="authors"),
                "authors (preset)": CRAParams.authors(),
                "paper+eps_fallback": CRAParams(approx_eps_fallback=(0.02, 0.03))}
    ocv = OpenCVArucoDetector(cam, geom)
    cras = {k: CRADetector(cam, geom, params=v) for k, v in variants.items()}
    fused = FusedDetector(cam, geom)
    n = 0
    hits = {"opencv": 0, "fused (opencv+cra)": 0, **{k: 0 for k in cras}}
    errs = {k: [] for k in hits}
    rng = np.random.default_rng(0)
    for side in (50, 60, 70, 90, 120):
        for fs in (0.15, 0.2, 0.3, 0.5):
            for blur in (0.5, 0.8, 1.2):
                for mirrored, cy in ((False, 540), (True, 180)):
                    c = square_corners_px((480 + rng.uniform(-200, 200), cy), side, fs, mirrored=mirrored,
                                          rotation_deg=rng.uniform(-10, 10))
                    img = cv2.GaussianBlur(paste_marker(floor, c, supersample=2), (0, 0), blur)
                    n += 1
                    for k, det in [("opencv", ocv), ("fused (opencv+cra)", fused), *cras.items()]:
                        ds = [d for d in det.detect(img) if d.marker == "outer"]
                        if ds:
                            e = float(np.abs(ds[0].corners_px - c).max())
                            if e < 3.0:
                                hits[k] += 1
                                errs[k].append(e)
    fp = {k: 0 for k in cras}
    for s in range(10):  # marker-free frames with dark boxes of marker-like size
        img = background(level=200, noise=3, gradient=5, seed=s + 1)
        for _ in range(6):
            x, y = rng.uniform(100, 860), rng.uniform(60, 660)
            w, h = rng.uniform(40, 160), rng.uniform(10, 80)
            cv2.rectangle(img, (int(x), int(y)), (int(x + w), int(y + h)), int(rng.uniform(10, 90)), -1)
        for k, det in cras.items():
            fp[k] += len(det.detect(img))
    print(f"far-marker sweep: {n} frames (sides 50-120 px, foreshortening 0.15-0.5, blur 0.5-1.2 px)")
    print("CRA rows: CRA alone on every frame (not only where OpenCV failed)")
    print(f"{'detector':20s} {'found':>6s} {'recall':>7s} {'median corner err px':>21s}")
    for k in hits:
        med = np.median(errs[k]) if errs[k] else float("nan")
        print(f"{k:20s} {hits[k]:6d} {hits[k] / n:7.2f} {med:21.2f}")
    print("false quads on 10 marker-free frames with 60 dark boxes: "
          + ", ".join(f"{k} {v}" for k, v in fp.items()))
    return 0


def rendered_corner_errors(distances=(0.7, 1.0, 2.8, 3.2, 3.6, 4.2), spp: int = 64) -> int:
    """Corner errors (px) of the fused detector on rendered Table-1 frames."""
    from mirrorbench.config.scene import load_scene
    from mirrorbench.dataset.groundtruth import frame_ground_truth
    from mirrorbench.dataset.writer import linear_to_srgb8
    from mirrorbench.detect import ArucoParams
    from mirrorbench.render.renderer import Renderer

    print(f"rendered Table-1 frames, 960x720, {spp} spp; max / mean corner error (px) of the outer marker")
    print(f"{'distance_m':>10s} {'view':>8s} {'side_px':>8s} {'subpix max':>12s} {'mean':>6s} "
          f"{'+edges max':>16s} {'mean':>6s}")
    for dist in distances:
        scene = load_scene("scenes/table1_indoor.toml", [f"rig.distance_m={dist}", "render.max_depth=3"])
        with Renderer(scene) as r:
            T_wb = scene.T_world_body()
            gray = cv2.cvtColor(linear_to_srgb8(r.render(T_wb, spp=spp, seed=3)), cv2.COLOR_RGB2GRAY)
            cam, geom = r.camera, r.mirror_geometry
        gt = [g for g in frame_ground_truth(scene, T_wb, camera=cam) if g["marker"] == "outer" and g["in_view"]]
        row = []
        for ap in (ArucoParams(edge_refine=False), ArucoParams()):
            dets = [d for d in FusedDetector(cam, geom, aruco_params=ap, marker=marker_model(scene)).detect(gray)
                    if d.marker == "outer"]
            if not gt or not dets:
                row.append((float("nan"), float("nan")))
                continue
            e = np.linalg.norm(dets[0].corners_px - np.asarray(gt[0]["corners_px"], float).reshape(4, 2), axis=1)
            row.append((e.max(), e.mean()))
        view = gt[0]["view"] if gt else "-"
        side = np.linalg.norm(np.diff(np.asarray(gt[0]["corners_px"], float).reshape(4, 2)[:2], axis=0)) if gt else 0
        print(f"{dist:10.1f} {view:>8s} {side:8.0f} {row[0][0]:12.2f} {row[0][1]:6.2f} {row[1][0]:16.2f} {row[1][1]:6.2f}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--time-frames", type=int, default=4, help="frames per distance in the timing")
    ap.add_argument("--frames", type=int, default=None,
                    help="frames per distance (default: the experiment's 16, the datasets `make table1` caches)")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("--cra-sweep", action="store_true", help="CRA variants' recall instead of speed")
    ap.add_argument("--rendered", action="store_true", help="corner errors on rendered frames instead of speed")
    args = ap.parse_args(argv)
    if args.cra_sweep:
        return cra_sweep()
    if args.rendered:
        return rendered_corner_errors()
    return speed(args)


if __name__ == "__main__":
    raise SystemExit(main())
