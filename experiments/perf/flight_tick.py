"""Cost of one simulated control tick with the camera in the loop, by stage, for a few fidelities.

Per variant and round: ``--frames`` captures along an approach (2.7 m -> 0.9 m ahead at 1.5 m,
so both views and the blind spot occur), each through :class:`mirrorbench.flight.camera.CameraLoop`
(render + motion blur + sensor/ISP + H.264) and :class:`mirrorbench.flight.perception.Perception`.
Variants are interleaved round by round on the shared machine; the table gives medians of the
per-frame wall and CPU time of each stage (render includes blur; pipeline = sensor + link).

Run: ``.venv/bin/python experiments/perf/flight_tick.py [--rounds 3] [--frames 12]``
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import time
from pathlib import Path

import numpy as np
from mirrorbench.markers import marker_model
from mirrorbench.optics import camera_mount

ROOT = Path(__file__).resolve().parents[2]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--frames", type=int, default=12)
    args = ap.parse_args()
    from mirrorbench.config.scene import load_scene
    from mirrorbench.flight.camera import CameraLoop, CameraLoopConfig, flight_scene
    from mirrorbench.flight.drone import Frame, TelloState
    from mirrorbench.flight.perception import Perception
    from mirrorbench.render.renderer import Renderer

    scene = load_scene(ROOT / "scenes" / "table1_indoor.toml")
    base = CameraLoopConfig()
    variants = {
        "default (4 spp, blur 2 sub-frames)": base,
        "no blur (--quick)": dataclasses.replace(base, blur=False),
        "8 spp, blur 2": dataclasses.replace(base, spp=8),
    }
    renderer = Renderer(flight_scene(scene, base))
    loops = {k: CameraLoop(scene, v, seed=1, renderer=renderer) for k, v in variants.items()}
    poses = []
    for d in np.linspace(2.7, 0.9, args.frames):
        s = scene.with_overrides({"rig.distance_m": float(d), "rig.lateral_m": 0.1})
        poses.append(s.T_world_body(camera_mount(s).T_body_cam))
    perc = Perception(renderer.camera, renderer.mirror_geometry, marker_model(scene), renderer.T_body_cam)
    stats = {k: {"render": [], "pipeline": [], "perception": [], "render_cpu": [], "found": 0} for k in variants}
    loops[next(iter(loops))].capture(poses[0], 0)  # kernels compiled before timing
    for r in range(args.rounds):
        for name, loop in loops.items():
            perc.reset()
            for i, T in enumerate(poses):
                idx = r * 1000 + i
                t0, c0 = time.perf_counter(), time.process_time()
                if loop.cfg.blur:
                    from mirrorbench.config.sensor import BlurConfig
                    from mirrorbench.sensor.motion import render_with_motion

                    blur = BlurConfig(enabled=True, subframes=loop.cfg.blur_subframes, velocity_mps=[0.3, 0, 0],
                                      vibration_deg=loop.cfg.vibration_deg, vibration_m=loop.cfg.vibration_m)
                    rgb = render_with_motion(renderer, T, blur, loop.pipeline.exposure_time_s, spp=loop.cfg.spp,
                                             seed=idx, rng=np.random.default_rng(idx))
                else:
                    rgb = renderer.render(T, spp=loop.cfg.spp, seed=idx)
                t1, c1 = time.perf_counter(), time.process_time()
                img = loop.pipeline(rgb, idx)
                t2 = time.perf_counter()
                e = perc.estimate(Frame(img[..., ::-1].copy(), idx, 0.0, renderer.camera), TelloState(tof=150))
                t3 = time.perf_counter()
                st = stats[name]
                st["render"].append(t1 - t0)
                st["render_cpu"].append(c1 - c0)
                st["pipeline"].append(t2 - t1)
                st["perception"].append(t3 - t2)
                st["found"] += e is not None
    print(f"load average {os.getloadavg()[0]:.1f} (2 cores), {args.rounds} rounds x {args.frames} frames per variant\n")
    print("| variant | render wall s | render CPU s | sensor+H.264 s | perception s | tick s | detected |")
    print("|---|---|---|---|---|---|---|")
    for name, st in stats.items():
        m = {k: statistics.median(v) for k, v in st.items() if isinstance(v, list)}
        tick = m["render"] + m["pipeline"] + m["perception"]
        print(f"| {name} | {m['render']:.3f} | {m['render_cpu']:.3f} | {m['pipeline']:.3f} | {m['perception']:.3f} | "
              f"{tick:.3f} | {st['found']}/{args.rounds * args.frames} |")


if __name__ == "__main__":
    main()
