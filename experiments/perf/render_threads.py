"""Which spp give the same image whatever Dr.Jit's thread count, per sampler.

Renders the Table 1 frame (3.0 m, ``--scale`` of 960x720) with the scene's integrator in one
process per thread count (``drjit.set_thread_count``) and prints, per sampler and spp, whether
the image hashes agree; compares with ``mirrorbench.render.renderer.thread_safe_spp``.

Usage: ``.venv/bin/python experiments/perf/render_threads.py [--scale 0.25] [--threads 1,2,4]
[--samplers multijitter,independent,ldsampler] [--spp 1,2,3,4,8,16,32,48,64]``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

CHILD = r"""
import hashlib, sys
threads, sampler, spps, scale = int(sys.argv[1]), sys.argv[2], [int(x) for x in sys.argv[3].split(",")], float(sys.argv[4])
from mirrorbench.render.variant import choose_variant
choose_variant(quiet=True)
import drjit as dr
dr.set_thread_count(threads)
from mirrorbench.config.scene import load_scene
from mirrorbench.render.renderer import Renderer
s = load_scene("scenes/table1_indoor.toml", [f"camera.scale={scale}", "rig.distance_m=3.0", f"render.sampler={sampler}"])
r = Renderer(s)
print(" ".join(hashlib.sha256(r.render(s.T_world_body(), spp=n, seed=7).tobytes()).hexdigest()[:16] for n in spps))
"""


def main(argv=None) -> int:
    sys.path.insert(0, str(ROOT))
    from mirrorbench.render.renderer import thread_safe_spp

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scale", type=float, default=0.25)
    ap.add_argument("--threads", default="1,2,4")
    ap.add_argument("--samplers", default="multijitter,independent,ldsampler")
    ap.add_argument("--spp", default="1,2,3,4,8,16,32,48,64")
    a = ap.parse_args(argv)
    spps = [int(x) for x in a.spp.split(",")]
    threads = [int(t) for t in a.threads.split(",")]
    for sampler in a.samplers.split(","):
        hashes = []
        for t in threads:
            out = subprocess.run([sys.executable, "-c", CHILD, str(t), sampler, a.spp, str(a.scale)], cwd=ROOT,
                                 capture_output=True, text=True, check=True)
            hashes.append(out.stdout.strip().splitlines()[-1].split())
        same = [len({h[i] for h in hashes}) == 1 for i in range(len(spps))]
        cells = []
        for n, ok in zip(spps, same):
            mark = "" if ok == thread_safe_spp(sampler, n) else " (!= thread_safe_spp)"
            cells.append(f"{n}:{'same' if ok else 'DIFFERS'}{mark}")
        print(f"{sampler:12s} threads {a.threads}: " + "  ".join(cells), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
