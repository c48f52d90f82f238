"""``python -m mirrorbench.sensor``: print the video link's PSNR on a 960x720 marker sequence."""

from __future__ import annotations

from mirrorbench.config.sensor import VideoConfig
from mirrorbench.sensor.video import link_psnr, synthetic_marker_sequence


def rendered_sequence(n: int, spp: int = 16) -> list:
    """``n`` frames of the Table 1 scene at 3 m, the drone drifting forward 2 cm per frame, through
    the default (enabled) sensor pipeline: uint8 RGB 960x720."""
    from pathlib import Path

    import numpy as np

    from mirrorbench.config import load_scene
    from mirrorbench.render.renderer import Renderer
    from mirrorbench.sensor.pipeline import FramePipeline
    from mirrorbench.transforms import make_T

    root = Path(__file__).resolve().parents[2]
    scene = load_scene(root / "scenes" / "table1_indoor.toml", ["rig.distance_m=3.0", "sensor.enabled=true"])
    r = Renderer(scene)
    pipe = FramePipeline(scene.sensor, None, camera=r.camera, seed=0)
    T0 = scene.T_world_body()
    try:
        return [pipe(r.render(T0 @ make_T(np.eye(3), [0.02 * i, 0.0, 0.0]), spp=spp, seed=i), i)
                for i in range(n)]
    finally:
        r.close()


def main(argv=None) -> int:
    """Print the link's PSNR on the synthetic 960x720 marker sequence at several settings."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m mirrorbench.sensor", description=main.__doc__)
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--rendered", action="store_true",
                   help="render scenes/table1_indoor.toml (3 m, drifting 2 cm/frame, 16 spp) through the "
                        "sensor pipeline instead of the synthetic sequence (about 7 s per frame)")
    args = p.parse_args(argv)
    if args.rendered:
        frames = rendered_sequence(args.frames)
        what = "rendered table1_indoor (sensor on, auto exposure, 16 spp)"
    else:
        frames = synthetic_marker_sequence(args.frames, 720, 960, seed=0)
        what = "synthetic marker"
    default = VideoConfig(codec="h264")
    rows = [("h264", b, VideoConfig(codec="h264", bitrate_bps=b)) for b in (1e6, 2e6, default.bitrate_bps, 4e6)]
    rows += [("jpeg", q, VideoConfig(codec="jpeg", jpeg_quality=q)) for q in (50, 90)]
    print(f"{args.frames} frames 960x720 {what} sequence, GOP {default.gop_frames}, "
          f"preset {default.preset}, zerolatency")
    print(f"{'codec':6s} {'setting':>12s} {'Mbit/s':>8s} {'PSNR mean dB':>13s} {'PSNR min dB':>12s}")
    for codec, setting, cfg in rows:
        r = link_psnr(frames, cfg)
        label = f"{setting / 1e6:.1f} Mbit/s" if codec == "h264" else f"q{setting}"
        mark = "  <- default" if codec == "h264" and setting == default.bitrate_bps else ""
        print(f"{codec:6s} {label:>12s} {r['mbit_s']:8.2f} {r['mean_db']:13.2f} {r['min_db']:12.2f}{mark}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
