"""``mirrorbench realism stream`` and ``mirrorbench realism limits``: the simulated stream measured
as real Tello stream frames were, and the smallest marker each dictionary is found at."""

from __future__ import annotations

import shlex
import sys


def register(subparsers) -> None:
    from mirrorbench.bench.report import REBUILDERS

    # `mirrorbench report reports/stream_realism` / `reports/realism_limits` rebuild from their tables
    REBUILDERS["stream_realism"] = _rebuild_stream
    REBUILDERS["realism_limits"] = _rebuild_limits
    p = subparsers.add_parser("realism", help="measure the simulated stream against the real Tello stream",
                              description="Image-formation checks of a scene's stream against real Tello facts.")
    sub = p.add_subparsers(dest="realism_command", metavar="WHAT")
    s = sub.add_parser("stream", help="edge width, flat noise and levels of a face-on checkerboard",
                       description="Render a face-on checkerboard at each distance through the scene's "
                                   "full stream pipeline (sensor/ISP + H.264, mirror off) and measure edge "
                                   "10-90 %% width, white-square noise and the black/white levels as the real "
                                   "Tello stream was measured; writes DIR/stream_realism.csv, a figure and a "
                                   "README, and prints the table beside the real values.")
    s.add_argument("scene", help="scene TOML, e.g. scenes/table1_indoor.toml")
    s.add_argument("--distances", type=float, nargs="+", default=[0.55, 0.75], metavar="M",
                   help="board distances in metres (default 0.55 0.75)")
    s.add_argument("--out", default="reports/stream_realism", help="output directory")
    s.add_argument("--frames", type=int, default=60, help="stream frames per distance (default 60)")
    s.add_argument("--warmup", type=int, default=30, help="first frames not scored (default 30: one GOP)")
    s.add_argument("--spp", type=int, default=64, help="samples per pixel of the full frame")
    s.add_argument("--window-spp", type=int, default=1024, help="samples per pixel of the board's window")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="scene override (repeatable), e.g. --set sensor.isp.black_offset=0")
    s.add_argument("--cache", default="cache", help="render cache directory (default ./cache)")
    s.add_argument("--fit", action="store_true",
                   help="fit the stream's free parameters to the real facts and print them (writes fit.json)")
    s.add_argument("--no-progress", action="store_true")
    s.set_defaults(func=_stream)
    lim = sub.add_parser("limits", help="smallest marker side (px) each dictionary is found at, and why",
                         description="For each dictionary and view angle, the smallest marker side in pixels at "
                                     "which the default ArUco detector finds the marker in 50 %% and 90 %% of "
                                     "frames through the scene's full stream pipeline (mirror off), and the same "
                                     "for each image-formation stage added one at a time, from an ideal "
                                     "area-sampled marker to the stream; writes DIR/limits.csv, a plot and a README.")
    lim.add_argument("scene", help="scene TOML, e.g. scenes/table1_indoor.toml")
    lim.add_argument("--dictionaries", nargs="+", default=["DICT_4X4_100", "DICT_6X6_1000", "nested"],
                     help="OpenCV predefined dictionaries and/or 'nested' (default: DICT_4X4_100 DICT_6X6_1000 nested)")
    lim.add_argument("--angles", type=float, nargs="+", default=[0.0, 45.0], metavar="DEG",
                     help="view angles, degrees about the vertical axis (default 0 45)")
    lim.add_argument("--sides", type=float, nargs="+", default=None, metavar="PX",
                     help="marker sides in pixels (default 8-18 every px, 20, 22, 24)")
    lim.add_argument("--stages", nargs="+", default=None,
                     help="image-formation stages (default all: ideal_display ideal_linear render optics sensor stream)")
    lim.add_argument("--frames", type=int, default=6, help="frames per side of the noisy stages (default 6)")
    lim.add_argument("--warmup", type=int, default=2, help="first frames not scored (default 2)")
    lim.add_argument("--spp", type=int, default=64, help="samples per pixel of the room (default 64)")
    lim.add_argument("--window-spp", type=int, default=256, help="samples per pixel of the markers' window (default 256)")
    lim.add_argument("--seed", type=int, default=0)
    lim.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scene override (repeatable)")
    lim.add_argument("--out", default="reports/realism_limits", help="output directory (default reports/realism_limits)")
    lim.add_argument("--quick", action="store_true", help="sides 10 14 18 24, one angle (0), 4 frames: a smoke run")
    lim.add_argument("--no-progress", action="store_true")
    lim.set_defaults(func=_limits)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _limits(args) -> int:
    from mirrorbench.bench import marker_limits as ml
    from mirrorbench.bench import marker_limits_report as mlr
    from mirrorbench.config.scene import load_scene
    from mirrorbench.errors import InputError

    sides = tuple(args.sides) if args.sides else ml.DEFAULT_SIDES_PX
    angles, frames = tuple(args.angles), args.frames
    if args.quick:
        sides, angles, frames = (10, 14, 18, 24), (0.0,), min(frames, 4)
    if any(not 4 <= s <= 60 for s in sides):
        raise InputError(f"realism limits: --sides must be within 4-60 px (the grid's pitch is {ml.PITCH_PX} px), got {list(sides)}")
    if any(not 0 <= a <= 70 for a in angles):
        raise InputError(f"realism limits: --angles must be within 0-70 deg, got {list(angles)}")
    for flag, v in (("--spp", args.spp), ("--window-spp", args.window_spp)):
        if v < 1:
            raise InputError(f"realism limits: {flag} must be >= 1, got {v}")
    for d in args.dictionaries:
        ml.check_dictionary(d)
    stages = tuple(args.stages) if args.stages else ml.STAGES
    scene = load_scene(args.scene, args.set)
    run = ml.run_limits(scene, dictionaries=tuple(args.dictionaries), angles=angles, sides=tuple(sorted(sides)),
                        stages=stages, frames=frames, warmup=args.warmup, spp=args.spp,
                        window_spp=args.window_spp, seed=args.seed, progress=not args.no_progress)
    cmd = "mirrorbench realism limits " + " ".join(shlex.quote(a) for a in sys.argv[3:])
    meta = {"scene": args.scene, "sides": sorted(sides), "spp": args.spp, "window_spp": args.window_spp,
            "frames": frames, "warmup": args.warmup, "command": cmd.strip()}
    mlr.write_limits_report(args.out, run, meta)
    out = args.out
    records = mlr.records_frame(run)
    for r in mlr.limits_table(records, "stream" if "stream" in stages else stages[-1]):
        print(f"{r['dictionary']:>14s} {r['view_angle_deg']:4.0f} deg  side_px_50 {mlr.fmt_limit(r, 'side_px_50'):>20s}"
              f"  side_px_90 {mlr.fmt_limit(r, 'side_px_90'):>20s}  n {r['n']}")
    print(f"wrote {out}/limits.csv, limits_stages.csv, rates.csv, records.parquet, limits.png, README.md")
    return 0


def _rebuild_stream(out):
    from mirrorbench.bench.stream_realism import rebuild

    return rebuild(out)


def _rebuild_limits(out):
    from mirrorbench.bench.marker_limits_report import rebuild

    return rebuild(out)


def _stream(args) -> int:
    import json
    from pathlib import Path

    from mirrorbench.atomic_io import atomic_write_text
    from mirrorbench.bench import stream_realism as sr
    from mirrorbench.config.scene import load_scene
    from mirrorbench.errors import InputError

    for flag, v, lo in (("--frames", args.frames, 2), ("--spp", args.spp, 1), ("--window-spp", args.window_spp, 1)):
        if v < lo:
            raise InputError(f"realism stream: {flag} must be >= {lo}, got {v}")
    if args.warmup < 0 or args.warmup >= args.frames:
        raise InputError(f"realism stream: --warmup must be in [0, --frames), got {args.warmup}")
    scene = load_scene(args.scene, args.set)
    real = sr.read_real_stream()
    rows, boards = sr.run_stream_realism(scene, args.distances, frames=args.frames, warmup=args.warmup,
                                         spp=args.spp, window_spp=args.window_spp, seed=args.seed,
                                         cache_dir=args.cache, progress=not args.no_progress)
    cmd = "mirrorbench realism stream " + " ".join(shlex.quote(a) for a in sys.argv[3:]) if len(sys.argv) > 3 \
        else f"mirrorbench realism stream {args.scene}"
    meta = {"scene": args.scene, "video": f"{sr.stream_scene(scene).video.codec} at "
                                          f"{sr.stream_scene(scene).video.bitrate_bps / 1e6:g} Mbit/s",
            "spp": args.spp, "window_spp": args.window_spp, "frames": args.frames, "warmup": args.warmup,
            "command": cmd}
    sr.write_outputs(args.out, rows, boards, meta)
    out = Path(args.out)
    print(sr.format_table(rows, real))
    bad = sr.check_acceptance(rows)
    print("all inside the accepted ranges" if not bad else "outside: " + "; ".join(bad))
    print(f"wrote {out}/stream_realism.csv, edge_profile.png, README.md")
    if args.fit:
        from mirrorbench.bench.stream_fit import fit_stream

        fitted = fit_stream(scene, boards, seed=args.seed)
        atomic_write_text(Path(out) / "fit.json", json.dumps(fitted, indent=2, sort_keys=True) + "\n")
        print("fitted:", json.dumps(fitted, indent=2, sort_keys=True))
    return 0
