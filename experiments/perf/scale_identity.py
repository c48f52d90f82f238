"""The same dataset from 1 process, a local Dask cluster and an external one: the issue's command.

Runs, at full resolution unless ``--set`` says otherwise::

    mirrorbench render scenes/table1_indoor.toml --frames 6 --spp 4 --seed 9 --workers 1
    mirrorbench render scenes/table1_indoor.toml --frames 6 --spp 4 --seed 9 --workers 2
    mirrorbench render scenes/table1_indoor.toml --frames 6 --spp 4 --seed 9 --scheduler tcp://127.0.0.1:PORT

the last against a scheduler and two workers started here on loopback (``dask scheduler`` /
``dask worker``, stopped at the end), and compares the ground-truth tables (bytes and rows) and
the sha256 of every image. Prints each command's wall time and ``identical: yes/no``.

    .venv/bin/python experiments/perf/scale_identity.py [--frames 6] [--spp 4] [--seed 9] [--set camera.scale=0.5]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def digest(d: Path) -> dict:
    return {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(d.rglob("*")) if p.is_file()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--seed", type=int, default=9)
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    a = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="mb_identity_"))
    dask = str(Path(sys.executable).with_name("dask"))
    procs = []
    print(f"machine: {os.cpu_count()} CPUs; load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    try:
        sched = tmp / "scheduler.json"
        procs.append(subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                       "--scheduler-file", str(sched)], start_new_session=True,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        while not (sched.is_file() and sched.stat().st_size):
            time.sleep(0.1)
        address = json.loads(sched.read_text())["address"]
        for i in range(2):
            procs.append(subprocess.Popen([dask, "worker", address, "--nthreads", "1", "--host", "127.0.0.1",
                                           "--no-dashboard", "--memory-limit", "0"], start_new_session=True,
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        base = [sys.executable, "-m", "mirrorbench.cli", "render", str(ROOT / "scenes" / "table1_indoor.toml"),
                "--frames", str(a.frames), "--spp", str(a.spp), "--seed", str(a.seed), "--no-progress",
                *sum((["--set", s] for s in a.sets), [])]
        runs = {"--workers 1": ["--workers", "1"], "--workers 2": ["--workers", "2"],
                "--scheduler (external, 2 workers)": ["--scheduler", address, "--workers", "2"]}
        digests = {}
        for i, (name, extra) in enumerate(runs.items()):
            out = tmp / f"run{i}"
            t0 = time.perf_counter()
            cp = subprocess.run([*base, "--out", str(out), *extra], cwd=ROOT, capture_output=True, text=True)
            dt = time.perf_counter() - t0
            if cp.returncode:
                print(cp.stderr)
                return 1
            digests[name] = digest(out)
            print(f"{name:36s} {dt:6.1f} s   {cp.stdout.strip()}")
        ref_name = next(iter(runs))
        ref = digests[ref_name]
        for name, d in digests.items():
            same = d == ref
            n_img = sum(1 for k in d if k.startswith("images/"))
            print(f"{name:36s} vs {ref_name}: {len(d)} files, {n_img} images, ground_truth.parquet "
                  f"{d.get('ground_truth.parquet', '?')[:12]}, identical: {'yes' if same else 'NO'}")
            if not same:
                print("   differing:", sorted(k for k in set(d) | set(ref) if d.get(k) != ref.get(k)))
    finally:
        for p in reversed(procs):
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait(10)
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
