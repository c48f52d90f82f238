"""Memory per Dask worker over a long run: resident set size after every task, 1,000 frames.

Renders ``--frames`` tiny frames (clean Table-1 scene, ``--scale`` 0.1 = 96x72, ``--spp`` 1) on
a local cluster of ``--workers`` processes. Each render task reports its worker's RSS (psutil)
when it ends; per worker, RSS is regressed on the frames that worker has rendered (ordinary
least squares over the tasks after the first ``--warmup`` fraction of its frames: kernel
compilation and first allocations). A flat worker has a slope whose 95 % interval contains 0,
or whose growth over 1,000 frames is under 1 % of its RSS.

    .venv/bin/python experiments/perf/scale_memory.py [--frames 1000] [--workers 2] [--scale 0.1] [--spp 1]
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np
from mirrorbench.optics import camera_model

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))


def ols(x, y):
    """Slope, its standard error (OLS)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    X = np.column_stack([np.ones_like(x), x])
    beta, res, *_ = np.linalg.lstsq(X, y, rcond=None)
    dof = max(1, len(x) - 2)
    s2 = float(((y - X @ beta) ** 2).sum()) / dof
    cov = s2 * np.linalg.inv(X.T @ X)
    return float(beta[1]), float(np.sqrt(cov[1, 1])), dof


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--scale", type=float, default=0.1)
    ap.add_argument("--spp", type=int, default=1)
    ap.add_argument("--warmup", type=float, default=0.1, help="fraction of each worker's frames left out of the fit")
    a = ap.parse_args(argv)

    from scipy import stats

    from mirrorbench.config.scene import load_scene
    from mirrorbench.dataset import distributed as dist
    from mirrorbench.dataset import writer

    scene = load_scene(ROOT / "scenes" / "table1_indoor.toml",
                       [f"camera.scale={a.scale}", f"render.spp={a.spp}", "motion.jitter_position_m=0.01",
                        "motion.jitter_angle_deg=0.5"])
    tmp = Path(tempfile.mkdtemp(prefix="mb_mem_"))
    print(f"machine: {os.cpu_count()} CPUs; load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    try:
        with dist.ClusterSession(a.workers) as s:
            plan = writer.plan_dataset(scene, tmp / "ds", a.frames)
            summ = dist.run_jobs(s, [dist.Job(plan=plan)], progress=False)
        cam = camera_model(scene)
        print(f"{a.frames} frames {cam.width}x{cam.height} {a.spp} spp on {a.workers} workers in {summ.wall_s:.1f} s, "
              f"{summ.tasks} tasks ({dist.batch_size(a.frames, a.workers)} frames each), {summ.retried} retried")
        by_pid: dict = {}
        for n, host, pid, rss in summ.rss:
            done = by_pid.setdefault(pid, [[], []])
            done[0].append((done[0][-1] if done[0] else 0) + n)
            done[1].append(rss / 2**20)
        flat_all = True
        for pid, (x, y) in sorted(by_pid.items()):
            x, y = np.asarray(x), np.asarray(y)
            keep = x > a.warmup * x[-1]
            slope, se, dof = ols(x[keep], y[keep])
            t = stats.t.ppf(0.975, dof)
            lo, hi = (slope - t * se) * 1000, (slope + t * se) * 1000
            growth = slope * 1000
            flat = (lo <= 0 <= hi) or abs(growth) < 0.01 * float(np.mean(y[keep]))
            flat_all &= flat
            print(f"worker pid {pid}: {x[-1]} frames in {len(x)} tasks; RSS first {y[0]:.1f} MiB, after warm-up "
                  f"{y[keep][0]:.1f} MiB, last {y[-1]:.1f} MiB, max {y.max():.1f} MiB; slope "
                  f"{growth:+.2f} MiB per 1000 frames (95 % CI {lo:+.2f} .. {hi:+.2f}, n = {keep.sum()} tasks)"
                  f" -> {'flat' if flat else 'GROWS'}")
        print(f"memory per worker flat over {a.frames} frames: {'yes' if flat_all else 'NO'}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
