"""Scale-out throughput: frames/s vs Dask workers, overhead per task, per-frame cost breakdown.

Everything runs in one invocation, interleaved so that a shared machine's load hits every side
alike (the machine load is printed before and after; rerun on a quiet machine for clean numbers):

1. **Steady-state frames/s vs workers** (renderers built, kernels compiled): for each block, the
   in-process writer (``--workers 1``: ``render_dataset`` with one warm Renderer, Dr.Jit on every
   core), then a warm local Dask cluster for every N in ``--workers`` (N spawned processes, each
   with cores/N Dr.Jit threads), each rendering ``--frames`` fresh frames of the clean Table-1
   scene. Speed-up = frames/s of N workers / frames/s of one process.
2. **End-to-end command**: ``mirrorbench render ... --workers N`` as a user runs it (process start,
   cluster start, Mitsuba import, kernel compilation included), N = 1 and the largest N.
3. **Overhead per task**: ``--noop`` empty tasks through the cluster back to back (scheduler
   round trip), and the wall time of each render task minus the work inside it.
4. **Per-frame cost breakdown** (ms/frame): render, sensor (ISP + H.264 link, from a sensor
   sequence task), encode (sRGB + PNG), ground truth, write (atomic file writes), detect
   (``opencv+cra`` FusedDetector on the rendered PNGs, in this process).

    .venv/bin/python experiments/perf/scale_throughput.py [--frames 12] [--blocks 2] [--workers 2]
        [--spp 16] [--scale 1] [--noop 200] [--no-e2e]

Prints a table and the ratio lines ``speed-up N workers / 1 process``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from mirrorbench.markers import marker_model
from mirrorbench.optics import camera_model

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))


def _noop(i):
    return i


def _load() -> str:
    try:
        return "load average (1/5/15 min): " + " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:  # pragma: no cover
        return "load average: unknown"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=12, help="frames per side and block")
    ap.add_argument("--blocks", type=int, default=2, help="interleaved blocks")
    ap.add_argument("--workers", default="2", help="comma-separated worker counts to compare with one process")
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--scale", type=float, default=1.0, help="camera.scale (1 = 960x720)")
    ap.add_argument("--noop", type=int, default=200, help="empty tasks for the per-task overhead")
    ap.add_argument("--no-e2e", action="store_true", help="skip the end-to-end command timing")
    ap.add_argument("--scene", default=str(ROOT / "scenes" / "table1_indoor.toml"))
    a = ap.parse_args(argv)
    ns = sorted({int(x) for x in a.workers.split(",") if x.strip()})

    import cv2
    import numpy as np

    from mirrorbench.config.scene import load_scene
    from mirrorbench.dataset import distributed as dist
    from mirrorbench.dataset import sources, writer
    from mirrorbench.render.renderer import Renderer

    over = [f"camera.scale={a.scale}", f"render.spp={a.spp}", "motion.jitter_position_m=0.001",
            "motion.jitter_angle_deg=0.05"]
    scene = load_scene(a.scene, over)
    real = scene.with_overrides({"sensor.enabled": True, "video.codec": "h264"})
    tmp = Path(tempfile.mkdtemp(prefix="mb_scale_"))
    print(f"machine: {os.cpu_count()} CPUs; {_load()}")
    cam = camera_model(scene)
    print(f"scene {scene.name} {cam.width}x{cam.height}, {a.spp} spp, {a.frames} frames per side x {a.blocks} "
          f"blocks; workers compared: 1 process vs {ns}")
    sessions, renderer = {}, None
    rates: dict = {0: [], **{n: [] for n in ns}}
    cpu: dict = {0: [], **{n: [] for n in ns}}  # process CPU seconds per frame (load-robust)
    task_over: dict = {n: [] for n in ns}
    timings: dict = {}
    try:
        renderer = Renderer(scene)
        writer.render_dataset(scene, tmp / "warm1", frames=1, progress=False, renderer=renderer)
        for n in ns:
            s = sessions[n] = dist.ClusterSession(n).__enter__()
            plan = writer.plan_dataset(scene, tmp / f"warm{n}", 2 * n, variant_info={"variant": renderer.variant})
            dist.run_jobs(s, [dist.Job(plan=plan)], progress=False)
        for blk in range(a.blocks):
            seed = 100 + blk
            t0, c0 = time.perf_counter(), time.process_time()
            writer.render_dataset(scene, tmp / f"p{blk}", frames=a.frames, seed=seed, progress=False,
                                  renderer=renderer)
            rates[0].append(a.frames / (time.perf_counter() - t0))
            cpu[0].append((time.process_time() - c0) / a.frames)
            for n in ns:
                plan = writer.plan_dataset(scene, tmp / f"d{n}-{blk}", a.frames, seed=seed,
                                           variant_info={"variant": renderer.variant})
                summ = dist.run_jobs(sessions[n], [dist.Job(plan=plan)], progress=False)
                rates[n].append(a.frames / summ.wall_s)
                cpu[n].append(summ.timings.get("cpu_s", 0) / a.frames)
                task_over[n].append((summ.wall_s * n - summ.task_s) / max(1, summ.tasks))
                for k, v in summ.timings.items():
                    timings[k] = timings.get(k, 0) + v
        # identical output, checked on the spot
        for n in ns:
            for blk in range(a.blocks):
                same = all((tmp / f"p{blk}" / f).read_bytes() == (tmp / f"d{n}-{blk}" / f).read_bytes()
                           for f in ("ground_truth.parquet", *[f"images/{i:06d}.png" for i in range(a.frames)]))
                if not same:
                    print(f"WARNING: {n} workers block {blk}: files differ from one process")
        # per-task overhead: empty tasks back to back
        s = sessions[ns[-1]]
        t0 = time.perf_counter()
        for i in range(a.noop):
            s.client.submit(_noop, i, pure=False).result()
        noop_ms = 1000 * (time.perf_counter() - t0) / max(1, a.noop)
        # the sensor stage: one sequence task of the realistic scene
        plan = writer.plan_dataset(real, tmp / "real", min(a.frames, 6), postprocess=sources.postprocess_name("sensor"),
                                   variant_info={"variant": renderer.variant})
        summ_real = dist.run_jobs(s, [dist.Job(plan=plan, kind=sources.SENSOR)], progress=False)
        # detection on the rendered frames, in this process
        from mirrorbench.bench.experiment import EvaluateConfig
        from mirrorbench.bench.runner import evaluation_models, make_detector

        camm, geom, _ = evaluation_models(scene, EvaluateConfig())
        det = make_detector("opencv+cra", camm, geom, marker_model(scene))
        imgs = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in sorted((tmp / "p0" / "images").glob("*.png"))]
        t0, c0 = time.perf_counter(), time.process_time()
        for im in imgs:
            det.detect(im)
        detect_ms = 1000 * (time.perf_counter() - t0) / max(1, len(imgs))
        detect_cpu_ms = 1000 * (time.process_time() - c0) / max(1, len(imgs))
    finally:
        for s in sessions.values():
            s.close()
        if renderer is not None:
            renderer.close()

    e2e = {}
    if not a.no_e2e:
        for n in (1, ns[-1]):
            out = tmp / f"e2e{n}"
            cmd = [sys.executable, "-m", "mirrorbench.cli", "render", a.scene, "--out", str(out), "--frames",
                   str(a.frames), "--no-progress", "--workers", str(n), *sum((["--set", o] for o in over), [])]
            t0 = time.perf_counter()
            subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True)
            e2e[n] = time.perf_counter() - t0

    rendered = max(1, timings.get("rendered", 1))
    print()
    print("steady-state frames/s (mean of blocks; per block in brackets):")
    base = float(np.mean(rates[0]))
    print(f"  1 process (in-process writer)  : {base:6.3f}  {[round(x, 3) for x in rates[0]]}")
    for n in ns:
        print(f"  {n} Dask worker(s)              : {np.mean(rates[n]):6.3f}  {[round(x, 3) for x in rates[n]]}")
    for n in ns:
        print(f"speed-up {n} workers / 1 process: {np.mean(rates[n]) / base:.2f}x  (ideal {n}x on >= {n} free cores)")
    print("CPU seconds per frame (all threads of the rendering process; what a cluster is sized by):")
    print(f"  1 process: {np.mean(cpu[0]):.2f} core-s/frame; " +
          "; ".join(f"{n} workers: {np.mean(cpu[n]):.2f} core-s/frame" for n in ns))
    if e2e:
        print(f"end-to-end `mirrorbench render --frames {a.frames}`: " +
              ", ".join(f"--workers {n}: {t:.1f} s" for n, t in e2e.items()) +
              f"; speed-up {e2e[1] / e2e[ns[-1]]:.2f}x")
    print(f"overhead per task: empty task round trip {noop_ms:.1f} ms; worker time not spent in a task, per task "
          f"{1000 * np.mean([np.mean(v) for v in task_over.values()]):.1f} ms "
          f"(batches of {dist.batch_size(a.frames, ns[-1])} frame(s))")
    real_n = max(1, summ_real.timings.get("rendered", 1))
    render_cpu = (timings.get("cpu_s", 0) - timings.get("writer_cpu_s", 0)) / rendered
    sensor_cpu = ((summ_real.timings.get("cpu_s", 0) - summ_real.timings.get("writer_cpu_s", 0)) / real_n
                  - render_cpu)
    print("per-frame cost (ms/frame wall on the workers, detect in this process; CPU rows in core-ms/frame):")
    rows = [("render", timings.get("render_s", 0) / rendered), ("sensor (ISP + H.264)",
            summ_real.timings.get("sensor_s", 0) / real_n), ("encode (sRGB + PNG)", timings.get("encode_s", 0) / rendered),
            ("ground truth", timings.get("gt_s", 0) / rendered), ("write", timings.get("write_s", 0) / rendered),
            ("  encode+GT+write CPU", timings.get("writer_cpu_s", 0) / rendered),
            ("render CPU (Dr.Jit)", render_cpu), ("sensor CPU (estimate)", sensor_cpu),
            ("detect (opencv+cra)", detect_ms / 1000), ("  detect CPU", detect_cpu_ms / 1000)]
    for name, v in rows:
        print(f"  {name:22s} {1000 * v:8.1f}")
    print(f"after: {_load()}")
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
