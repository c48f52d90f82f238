"""``mirrorbench tello-sim``: the SDK emulator from the command line (serves until interrupted)."""

from __future__ import annotations

import signal
import threading

from mirrorbench.errors import InputError
from mirrorbench.flight import sdk


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "tello-sim", help="simulated Tello over the real SDK protocol (UDP commands, state, H.264 video)",
        description="Serve the simulated Tello on HOST until interrupted: command replies on "
                    "cmd-port, the 10 Hz state string and the H.264 stream to the address that "
                    "sent 'command'. A stock client (djitellopy) needs HOST = 192.168.10.1, i.e. "
                    "a network namespace of its own; our client takes any address and ports.")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to serve on (default 127.0.0.1; 192.168.10.1 inside a namespace)")
    p.add_argument("--scene", default=None,
                   help="scene TOML (default scenes/table1_indoor.toml, or its built-in copy)")
    p.add_argument("--cmd-port", type=int, default=sdk.CMD_PORT)
    p.add_argument("--state-port", type=int, default=sdk.STATE_PORT, help="the client's state port")
    p.add_argument("--video-port", type=int, default=sdk.VIDEO_PORT, help="the client's video port")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault, NAME[:k=v,...] (repeatable); NAME one of: "
                        "drop_reply, delay_reply, error_reply, freeze_video, stop_video, "
                        "drop_video_packets, stop_state, battery, vps_error, occlude_marker, wind")
    p.add_argument("--faults", default=None, metavar="FILE.toml", help="[[fault]] tables (kind = ...)")
    p.add_argument("--log", default=None, metavar="DIR", help="write DIR/emulator.parquet on exit")
    p.add_argument("--frames", default="render", choices=("render", "synthetic"),
                   help="Mitsuba renders (default) or synthetic frames (no Mitsuba)")
    p.add_argument("--scale", type=float, default=1 / 3, help="render resolution / 960x720 (upscaled)")
    p.add_argument("--spp", type=int, default=8,
                   help="samples per pixel of the renders (default 8: at 2 spp the 320x240 renders are too noisy "
                        "for the detector to find the 25 cm marker at 2.7 m; 8 spp finds it)")
    p.add_argument("--fps", type=int, default=30, help="video frame rate")
    p.add_argument("--bitrate", type=float, default=3e6, help="video bitrate, bit/s")
    p.add_argument("--battery", type=float, default=87.0, help="battery at launch, percent")
    p.add_argument("--start-distance", type=float, default=None, help="m behind the marker (rig.distance_m)")
    p.add_argument("--start-lateral", type=float, default=None, help="m to the side (rig.lateral_m)")
    p.add_argument("--start-yaw", type=float, default=None, help="deg (rig.yaw_deg)")
    p.add_argument("--start-height", type=float, default=None,
                   help="start HOVERING with the lens this high, m (rig.height_m); default: landed")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true", help="no status lines on stderr")
    p.set_defaults(func=_tello_sim)


def _check_args(args) -> None:
    for name in ("cmd_port", "state_port", "video_port"):
        v = getattr(args, name)
        if not 1 <= v <= 65535:
            raise InputError(f"--{name.replace('_', '-')} {v}: allowed 1-65535")
    if not 0.05 <= args.scale <= 1.0:
        raise InputError(f"--scale {args.scale}: allowed 0.05-1")
    if not 1 <= args.fps <= 60:
        raise InputError(f"--fps {args.fps}: allowed 1-60")
    if args.spp < 1:
        raise InputError(f"--spp {args.spp}: allowed >= 1")
    if args.start_height is not None and not 0.2 <= args.start_height <= 10:
        raise InputError(f"--start-height {args.start_height}: allowed 0.2-10 m")
    if not 0 <= args.battery <= 100:
        raise InputError(f"--battery {args.battery}: allowed 0-100")


def build_emulator(args):
    """An unstarted :class:`~mirrorbench.flight.emulator.TelloEmulator` from the CLI arguments.

    Only the fault specs and the scene path are checked here; the scene, the dynamics and the
    camera are built after the command socket is up (``command`` answered within 2 s)."""
    from pathlib import Path

    from mirrorbench.flight.emulator import EmulatorConfig, FaultPlan, TelloEmulator

    _check_args(args)
    plan = FaultPlan.parse(args.fault, seed=args.seed)
    if args.faults:
        plan.faults += FaultPlan.from_toml(args.faults).faults
    if args.scene is not None and not Path(args.scene).is_file():
        raise InputError(f"--scene {args.scene}: no such file")
    overrides = {}
    for opt, key in (("start_distance", "rig.distance_m"), ("start_lateral", "rig.lateral_m"),
                     ("start_yaw", "rig.yaw_deg"), ("start_height", "rig.height_m")):
        if getattr(args, opt) is not None:
            overrides[key] = getattr(args, opt)
    cfg = EmulatorConfig(host=args.host, cmd_port=args.cmd_port, state_port=args.state_port,
                         video_port=args.video_port, frames=args.frames, scale=args.scale, spp=args.spp,
                         fps=args.fps, bitrate_bps=int(args.bitrate), battery_pct=args.battery,
                         seed=args.seed, quiet=args.quiet, start_airborne=args.start_height is not None)

    def loader():
        from mirrorbench.flight.emulator import build_vehicle, load_scene_or_default

        scene = load_scene_or_default(args.scene, overrides)
        return scene, build_vehicle(scene, cfg, plan)

    return TelloEmulator(cfg, faults=plan, log_dir=args.log, loader=loader)


def _tello_sim(args) -> int:
    emu = build_emulator(args)
    done = threading.Event()

    def _on_signal(signum, frame):
        done.set()

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        emu.start()
        while not done.wait(0.2):
            if emu.load_error is not None:
                raise InputError(f"cannot build the simulated drone: {emu.load_error}")
    finally:
        emu.stop()
        for s, h in old.items():
            signal.signal(s, h)
        if not args.quiet:
            st = emu.stats
            print(f"tello-sim: stopped; {st['commands']} commands, {st['rc']} rc, {st['state_sent']} state "
                  f"datagrams, {st['video_frames']} video frames (camera {emu.render_fps:.1f} fps)"
                  + (f"; log {args.log}/emulator.parquet" if args.log else ""), flush=True)
    return 0
