"""Equal-quality render throughput: the renderer's defaults against the settings before them.

"Quality" is the render noise on the lit floor of the Table 1 frame at 3.0 m (960x720, linear
light, the noise budget's ``lit_floor`` region: seed-to-seed noise relative to the mean). Two
settings, measured INTERLEAVED in one run (A, B, A, B, ...) so that the machine's load hits both:

- ``before``: the independent sampler and Mitsuba's path tracer at 16 spp (the renderer's
  defaults before this benchmark); its noise falls as 1 / sqrt(spp) (independent samples), so
  the spp it needs for the target noise is ``16 (noise / target)^2`` and its time per frame
  scales with spp (measured per spp here).
- ``now``: the scene's defaults (``render.sampler``, ``render.integrator``, ``render.spp``), and
  the same at a quarter of the spp: the spp that reaches the target noise exactly is
  interpolated on the log-log noise curve between the two (``now@target``).

Printed: noise and seconds per frame of each (wall and process CPU), frames per second at the
target noise, their ratio, and the whole ``mirrorbench render`` command (startup, rendering,
ground truth, PNGs) timed on ``--frames`` frames at the defaults, interleaved with the same
command at the "before" settings (16 spp; its equal-quality frame rate is extrapolated from it).
The machine's load average is printed before and after.

Usage: ``.venv/bin/python experiments/perf/render_equal_quality.py [--reps 2] [--frames 4]
[--target 0.03] [--scale 1.0]``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
SCENE = ROOT / "scenes" / "table1_indoor.toml"
BEFORE = ["render.sampler=independent", "render.integrator=path", "render.spp=16"]


def load() -> str:
    a, b, c = os.getloadavg()
    return f"load average {a:.2f} {b:.2f} {c:.2f} on {os.cpu_count()} CPUs"


def command(overrides, frames, out) -> float:
    """Wall seconds of one ``mirrorbench render`` run (fresh process, fresh output dir)."""
    exe = Path(sys.executable).parent / "mirrorbench"
    args = [str(exe), "render", str(SCENE), "--out", str(out), "--frames", str(frames), "--no-progress"]
    for o in overrides:
        args += ["--set", o]
    t0 = time.perf_counter()
    subprocess.run(args, check=True, capture_output=True, cwd=ROOT)
    return time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reps", type=int, default=2, help="interleaved repetitions (each: 2 seeds per setting)")
    ap.add_argument("--frames", type=int, default=4, help="frames per timed `mirrorbench render` command")
    ap.add_argument("--target", type=float, default=0.03, help="lit-floor render noise to reach")
    ap.add_argument("--scale", type=float, default=1.0, help="resolution factor (1.0 = 960x720)")
    ap.add_argument("--no-command", action="store_true", help="skip the whole-command timing")
    a = ap.parse_args(argv)

    from mirrorbench.config.scene import load_scene
    from mirrorbench.render.renderer import Renderer
    from mirrorbench.sensor.noise_budget import region_masks

    print(f"start: {load()}", flush=True)
    base = ["rig.distance_m=3.0"] + ([f"camera.scale={a.scale}"] if a.scale != 1.0 else [])
    now = load_scene(SCENE, base)
    low = max(1, int(now.render.spp) // 4)  # "now" at a quarter of its spp: the noise-vs-spp slope
    scenes = {"before": load_scene(SCENE, base + BEFORE), "now": now,
              "now_low": load_scene(SCENE, base + [f"render.spp={low}"])}
    renderers = {k: Renderer(s) for k, s in scenes.items()}  # build all before rendering
    mask = region_masks(scenes["now"], renderers["now"].camera)["lit_floor"]
    T = scenes["now"].T_world_body()
    for r in renderers.values():  # compile outside the timed loop
        r.render(T, spp=1, seed=99)
    imgs = {k: [] for k in scenes}
    wall = {k: [] for k in scenes}
    cpu = {k: [] for k in scenes}
    seed = 1
    for rep in range(a.reps):
        for k, r in renderers.items():
            for _ in range(2):
                t0, c0 = time.perf_counter(), time.process_time()
                imgs[k].append(r.render(T, seed=seed).astype(np.float64))
                wall[k].append(time.perf_counter() - t0)
                cpu[k].append(time.process_time() - c0)
                seed += 1
        print(f"  rep {rep + 1}/{a.reps} done ({load()})", flush=True)
    for r in renderers.values():
        r.close()
    res = {}
    for k, s in scenes.items():
        st = np.stack(imgs[k])
        noise = float(np.sqrt(st.var(axis=0, ddof=1)[mask].mean()) / st.mean(axis=0)[mask].mean())
        spp = int(s.render.spp)
        t_wall, t_cpu = float(np.median(wall[k])), float(np.median(cpu[k]))
        need = spp * (noise / a.target) ** 2 if k == "before" else spp  # "now": its own spp, below
        res[k] = dict(noise=noise, spp=spp, wall=t_wall, cpu=t_cpu, need=need, sampler=s.render.sampler,
                      integrator=s.render.integrator)
    # "now" at exactly the target: the spp interpolated on the measured log-log noise curve
    # between its quarter and full spp (low-discrepancy noise falls faster than 1 / sqrt(spp)).
    lo, hi = res["now_low"], res["now"]
    slope = np.log(lo["noise"] / hi["noise"]) / np.log(hi["spp"] / lo["spp"])
    res["now_at_target"] = dict(hi, need=hi["spp"] * (hi["noise"] / a.target) ** (1.0 / slope))
    for k, r in res.items():
        r["fps"] = 1.0 / (r["wall"] * r["need"] / r["spp"])
        r["fps_cpu"] = 1.0 / (r["cpu"] * r["need"] / r["spp"])
        label = "now@target" if k == "now_at_target" else k
        print(f"{label:10s} {r['sampler']:11s} {r['integrator']:4s} {r['spp']:4d} spp: lit-floor noise {r['noise']:.2%}, "
              f"{r['wall']:.2f} s wall / {r['cpu']:.2f} s CPU per frame; {r['need']:.0f} spp "
              f"{'for' if k != 'now' and k != 'now_low' else 'as is,'} {a.target:.0%}: {r['fps']:.4f} frames/s wall "
              f"({r['fps_cpu'] * 2:.4f} frames/s on 2 idle cores from CPU time)")
    print(f"noise ~ spp^-{slope:.2f} for 'now' between {lo['spp']} and {hi['spp']} spp")
    for k in ("now", "now_at_target"):
        print(f"equal quality ({a.target:.0%} lit-floor noise): {k} / before = "
              f"{res[k]['fps'] / res['before']['fps']:.1f}x (wall), {res[k]['fps_cpu'] / res['before']['fps_cpu']:.1f}x (CPU)"
              + (" [the default spp, noise below the target]" if k == "now" else " [spp interpolated to the target]"))
    if not a.no_command:
        tw = {"now": [], "before": []}
        with tempfile.TemporaryDirectory(prefix="mirrorbench-perf-") as tmp:
            for rep in range(a.reps):
                for k, ov in (("now", base), ("before", base + BEFORE)):
                    tw[k].append(command(ov, a.frames, Path(tmp) / f"{k}{rep}"))
        now_s, bef_s = float(np.median(tw["now"])), float(np.median(tw["before"]))
        # before at equal quality: its per-frame render time scaled to the spp it needs
        extra = a.frames * res["before"]["wall"] * (res["before"]["need"] / res["before"]["spp"] - 1.0)
        print(f"`mirrorbench render --frames {a.frames}` (whole command, median of {a.reps}): defaults {now_s:.1f} s "
              f"= {a.frames / now_s:.3f} frames/s at {res['now']['noise']:.2%} noise; before-settings "
              f"{bef_s:.1f} s at 16 spp ({res['before']['noise']:.1%} noise), at {a.target:.0%}: "
              f"~{a.frames / (bef_s + extra):.4f} frames/s (extrapolated)")
    print(f"end: {load()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
