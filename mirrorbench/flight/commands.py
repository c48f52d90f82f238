"""``mirrorbench fly`` (``--sim`` / ``--tello``, ``fly replay DIR``) and ``mirrorbench landing``.

Exit codes of ``fly``: 0 landed after a nominal landing, 3 landed through a failsafe, 4 aborted
before flying, 2 input or config error, 130 interrupted (after landing).

``--tello`` is dispatched to ``mirrorbench.flight.tello_fly.fly_tello(args)`` (the SDK client);
when that module defines ``add_fly_arguments(parser)`` it is called here so it can add its own
options to ``fly``.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

TELLO_MODULE = "mirrorbench.flight.tello_fly"
DEFAULT_SCENE = "scenes/table1_indoor.toml"


def _rebuild_landing(out) -> Path:
    from mirrorbench.flight.montecarlo import rebuild_report

    return rebuild_report(out)


def register(subparsers) -> None:
    from mirrorbench.bench.report import REBUILDERS

    REBUILDERS["landing"] = _rebuild_landing  # `mirrorbench report reports/landing`
    p = subparsers.add_parser(
        "fly", help="fly a landing: in simulation (--sim), on a Tello (--tello), or replay a simulated flight",
        description="Fly one autonomous landing with the paper's strategy. --sim: a simulated Tello with the "
                    "rendered camera in the loop (lock-step simulated time). --tello: a real Tello over its SDK "
                    "(requires a validated parameter file from `mirrorbench landing`). `fly replay DIR` "
                    "re-renders a simulated flight's frames at full fidelity and compares the perception.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="exit codes: 0 nominal landing, 3 landed through a failsafe, 4 aborted before flying, "
               "2 input/config error, 130 interrupted")
    p.add_argument("action", nargs="?", choices=["replay"], help="replay DIR: re-render a --sim flight")
    p.add_argument("replay_dir", nargs="?", metavar="DIR", help="(replay) a `fly --sim` output directory")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--sim", action="store_true", help="simulated Tello, rendered camera in the loop")
    mode.add_argument("--tello", action="store_true", help="a real Tello over its SDK (see --params)")
    p.add_argument("--scene", default=None, help=f"scene TOML (default {DEFAULT_SCENE})")
    p.add_argument("--controller", default=None,
                   help="paper (our first reading of the authors' code, default), paper_authors (their code "
                        "exactly: flight/paper_rules.py), paper_text (the paper's text), cascade (ours)")
    p.add_argument("--seed", type=int, default=None, help="(sim) seed of everything random in the simulation "
                                                           "(default 0)")
    p.add_argument("--quick", action="store_true",
                   help="(sim) the acceptance flight: 480x360 at 4 spp, 10 Hz, no blur, 0.2 s latency, start 2.7 m ahead, "
                        "0.1 m to the side, 1.5 m up, no wind")
    p.add_argument("--out", default=None, help="output directory (flight.parquet, summary.json, flight_xyz.png)")
    p.add_argument("--params", default=None,
                   help="flight parameter file: a validated_params.toml (required for --tello) or, for --sim, "
                        "a TOML with [controller] [dynamics] [strategy] [fidelity] [wind] [start] tables")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="(sim) override a flight parameter, e.g. dynamics.rc_gain_xy_mps=1.0 (repeatable)")
    p.add_argument("--start-distance", type=float, default=None, metavar="M", help="(sim) start: ground distance "
                                                                                     "lens -> marker, m")
    p.add_argument("--start-lateral", type=float, default=None, metavar="M", help="(sim) marker to the left, m")
    p.add_argument("--start-height", type=float, default=None, metavar="M", help="(sim) lens height, m")
    p.add_argument("--start-yaw", type=float, default=None, metavar="DEG", help="(sim) heading, deg")
    p.add_argument("--wind", default=None, help="(sim) none, indoor, outdoor_light, outdoor_moderate")
    p.add_argument("--frames", choices=["render", "synthetic"], default=None,
                   help="(sim) render (Mitsuba, default) or synthetic (pasted marker, seconds)")
    p.add_argument("--host", default="192.168.10.1", metavar="ADDRESS", help="(tello) the drone's address")
    p.add_argument("--unvalidated", action="store_true",
                   help="(tello) fly without a validated parameter file (prints a warning; recorded)")
    p.add_argument("--dry-run", action="store_true", help="(tello) connect, stream and detect; no takeoff")
    p.add_argument("--manual", action="store_true",
                   help="(sim, tello) start in manual flight from the terminal's keyboard: arrows left/right/"
                        "forward/back, w/s up/down, a/d yaw left/right (rc 50 while held: until 0.3 s after the "
                        "last key repeat, 0.6 s after a single press), e take off, q land, l hand over to the "
                        "autonomous landing (refused, with the reason, while the marker is not in view); during "
                        "the autonomous landing any of these keys but l takes control back at once. --sim "
                        "--manual runs in real time (use --frames synthetic or --quick)")
    p.add_argument("--every", type=int, default=10, help="(replay) every N-th processed frame (default 10)")
    p.add_argument("--scale", type=float, default=1.0, help="(replay) camera scale (default 1.0 = 960x720)")
    p.add_argument("--spp", type=int, default=16, help="(replay) samples per pixel (default 16)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    try:
        tello = importlib.import_module(TELLO_MODULE)
    except ModuleNotFoundError as e:
        if e.name != TELLO_MODULE:
            raise
        tello = None
    if tello is not None and hasattr(tello, "add_fly_arguments"):
        tello.add_fly_arguments(p)
    p.set_defaults(func=_fly)

    q = subparsers.add_parser(
        "landing", help="the landing Monte Carlo: both controllers, Table 2, Figure 13, validated parameters",
        description="Fly the landings of EXPERIMENT.toml in simulation (paired starts and seeds for every "
                    "controller), then write runs.csv, table2.csv, errors, plots, README.md and, when the "
                    "criteria pass, validated_params.toml. Resumable: finished landings are kept. "
                    "`landing fit-dynamics LOG` instead fits the rc response (gain, dead time, time constant "
                    "per rc channel) to a logged flight and writes it as TOML.")
    q.add_argument("experiment", help="experiment config, e.g. experiments/landing.toml; or `fit-dynamics LOG`")
    q.add_argument("log", nargs="?", metavar="LOG",
                   help="(fit-dynamics) a logged flight: flight.parquet (fly --sim / --tello), emulator.parquet "
                        "(tello-sim --log) or a Tello CSV log")
    q.add_argument("--quick", action="store_true", help="the experiment's [quick] settings")
    q.add_argument("--out", default=None, help="output directory (default reports/<experiment name>/); "
                                               "fit-dynamics: the TOML file to write (default: stdout)")
    q.add_argument("--format", default=None, choices=["mirrorbench", "tello-csv"],
                   help="(fit-dynamics) the log's format (default: mirrorbench for .parquet, else tello-csv)")
    q.add_argument("--velocity", default="state", choices=["state", "true"],
                   help="(fit-dynamics) the state's vgx/vgy/vgz (default), or a simulated flight's true velocity")
    q.add_argument("--column", action="append", default=[], metavar="NAME=HEADER",
                   help="(fit-dynamics, tello-csv) read column NAME (time_s, time_ms, rc_fb, rc_lr, rc_ud, vgx, vgy, "
                        "vgz, yaw) from HEADER, e.g. rc_fb=Uz (repeatable)")
    q.add_argument("--channel", action="append", default=None, choices=["fb", "lr", "ud"],
                   help="(fit-dynamics) fit only this rc channel (repeatable; default every channel flown)")
    q.add_argument("--no-progress", action="store_true", help="no progress bar")
    from mirrorbench.dataset.commands import _positive_int  # the same check as render's and run's

    q.add_argument("--workers", type=_positive_int, default=1, metavar="N",
                   help="worker processes: 1 (default) flies in this process; N > 1 starts a local Dask cluster "
                        "of N spawned processes (loopback only); with --scheduler, wait for N workers")
    q.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="fly on the workers of a running Dask scheduler (e.g. tcp://127.0.0.1:8786); workers "
                        "need the project installed (results come back to this process: no shared disk needed)")
    q.add_argument("--report-only", action="store_true",
                   help="rewrite the report in --out (default reports/<name>/) from its runs.parquet and run.json; "
                        "fly nothing")
    q.set_defaults(func=_landing)


def _err(msg: str, command: str = "fly") -> int:
    print(f"mirrorbench {command}: error: {msg}", file=sys.stderr)
    return 2


def _fly(args) -> int:
    if args.action == "replay":
        if args.sim or args.tello:
            return _err("`fly replay DIR` takes no --sim/--tello")
        if not args.replay_dir:
            return _err("`fly replay` needs the directory of a `fly --sim` flight")
        return _replay(args)
    if args.replay_dir:
        return _err(f"unexpected argument {args.replay_dir!r}")
    if args.tello:
        try:
            mod = importlib.import_module(TELLO_MODULE)
        except ModuleNotFoundError as e:
            if e.name != TELLO_MODULE:
                raise
            return _err("--tello (flying a real Tello over its SDK) is not available in this build "
                        f"({TELLO_MODULE} is missing); use --sim")
        return int(mod.fly_tello(args) or 0)
    if not args.sim:
        return _err("choose --sim (simulation), --tello (a real drone) or `fly replay DIR`")
    if args.dry_run or args.unvalidated:
        return _err("--dry-run and --unvalidated are for --tello")
    if not args.out:
        return _err("--sim needs --out DIR")
    if args.seed is None:
        args.seed = 0
    return _fly_sim(args)


def resolve_scene(path: str | None):
    """The scene to fly: ``path``, or the default indoor scene (cwd, then the source checkout)."""
    from mirrorbench.config.scene import load_scene
    from mirrorbench.errors import ConfigError

    if path:
        return load_scene(path)
    for cand in (Path(DEFAULT_SCENE), Path(__file__).resolve().parents[2] / DEFAULT_SCENE):
        if cand.is_file():
            return load_scene(cand)
    raise ConfigError(DEFAULT_SCENE, "(file)", DEFAULT_SCENE, "an existing scene TOML (pass --scene)")


def sim_params(args):
    """FlightParams for ``fly --sim``: defaults < --params < --quick < --controller/--start-*/--wind/--frames < --set."""
    from mirrorbench.config.schema import read_toml
    from mirrorbench.flight.params import FlightParams, flight_params_from_dict, load_validated_params
    from mirrorbench.flight.simflight import QUICK_OVERRIDES

    params = FlightParams()
    if args.params:
        data = read_toml(args.params)
        if "format" in data:  # a validated file: its params (code hash not required in simulation)
            params = load_validated_params(args.params, check_code=False).params
        else:
            params = flight_params_from_dict(data, args.params)
    over: dict = {}
    if args.quick:
        over.update(QUICK_OVERRIDES)
    if args.controller:
        over["controller.name"] = args.controller
    for key, val in (("start.distance_m", args.start_distance), ("start.lateral_m", args.start_lateral),
                     ("start.height_m", args.start_height), ("start.yaw_deg", args.start_yaw),
                     ("wind.preset", args.wind), ("fidelity.frames", args.frames)):
        if val is not None:
            over[key] = val
    if over:
        params = params.with_overrides(over, "command line")
    if args.set:
        params = params.with_overrides(args.set, "--set")
    return params


def _fly_sim(args) -> int:
    from mirrorbench.flight.simflight import fly_simulation

    scene = resolve_scene(args.scene)
    params = sim_params(args)
    out = Path(args.out)
    print(f"mirrorbench fly: simulating a {params.controller.name} landing (seed {args.seed}, "
          f"{params.fidelity.frames} frames {round(960 * params.fidelity.scale)}x{round(720 * params.fidelity.scale)} "
          f"@ {params.fidelity.spp} spp, {params.fidelity.control_hz:g} Hz) -> {out}", file=sys.stderr)
    if getattr(args, "manual", False):  # flown from the keyboard (mirrorbench.flight.manual)
        from mirrorbench.flight.manual import fly_simulation_manual

        s = fly_simulation_manual(scene, params, args.seed, out, kill_key=getattr(args, "kill_key", None))
    else:
        s = fly_simulation(scene, params, args.seed, out)
    err = s["landing_error_m"]
    print(f"mirrorbench fly: {'landed' if s['landed'] else 'NOT landed'} ({s['end_reason']})"
          + (f", landing error {100 * err:.1f} cm" if err is not None else "")
          + (f", {s['duration_s']:.1f} s from the landing command" if s["duration_s"] is not None else "")
          + f"; {s['frames']} frames in {s['wall_s']:.0f} s wall -> {out / 'summary.json'}", file=sys.stderr)
    return int(s["exit_code"])


def _replay(args) -> int:
    from mirrorbench.flight.replay import replay_flight

    r = replay_flight(args.replay_dir, every=args.every, scale=args.scale, spp=args.spp, progress=not args.no_progress)

    def pct(x):
        return "n/a" if x is None else f"{100 * x:.0f} %"

    print(f"mirrorbench fly replay: {r['frames']} frames at scale {args.scale:g} / {args.spp} spp; the flight camera "
          f"found {pct(r['agreement']['mirror'])} of the top-view and {pct(r['agreement']['forward'])} of the "
          f"forward-view frames the full camera found -> {Path(args.replay_dir) / 'replay.json'}", file=sys.stderr)
    return 0


FIT_DYNAMICS = "fit-dynamics"


def _landing(args) -> int:
    from mirrorbench.flight.montecarlo import load_experiment, rebuild_report, run_landing_experiment

    if args.experiment == FIT_DYNAMICS:
        return _fit_dynamics(args)
    if args.log is not None:
        return _err(f"unexpected argument {args.log!r} (only `landing fit-dynamics LOG` takes a log)", "landing")
    for flag, val in (("--format", args.format), ("--column", args.column), ("--channel", args.channel),
                      ("--velocity", None if args.velocity == "state" else args.velocity)):
        if val:
            return _err(f"{flag} is for `landing fit-dynamics LOG`", "landing")
    cluster = args.workers > 1 or args.scheduler
    if cluster and args.report_only:
        return _err("--workers/--scheduler fly landings; --report-only flies none", "landing")
    if args.scheduler:
        from mirrorbench.flight.montecarlo_dask import check_scheduler_address

        check_scheduler_address(args.scheduler)  # before anything is read or written
    if args.report_only:
        out = args.out or str(Path("reports") / (load_experiment(args.experiment, quick=args.quick).name
                                                 + ("_quick" if args.quick else "")))
        readme = rebuild_report(out, args.experiment)
        print(f"mirrorbench landing: report rebuilt -> {readme}", file=sys.stderr)
        return 0
    readme = run_landing_experiment(args.experiment, out=args.out, quick=args.quick, progress=not args.no_progress,
                                    workers=args.workers, scheduler=args.scheduler)
    where = ""
    if cluster:
        import json

        c = json.loads((readme.parent / "run.json").read_text()).get("cluster")
        where = (f" ({c['workers']} worker(s), {c['tasks']} landing(s) flown there)" if c
                 else " (every landing was cached)")
    print(f"mirrorbench landing: report{where} -> {readme}", file=sys.stderr)
    return 0


def _fit_dynamics(args) -> int:
    """``mirrorbench landing fit-dynamics LOG``: fit rc gain, dead time and time constant per rc
    channel (:mod:`mirrorbench.flight.rcfit`, logs :mod:`mirrorbench.flight.rclog`) and write them
    as TOML with their source."""
    from mirrorbench.errors import InputError
    from mirrorbench.flight.rclog import fit_document, fit_log, fit_toml, load_rc_log, write_fit

    if not args.log:
        return _err("`landing fit-dynamics` needs LOG (a flight.parquet, emulator.parquet or Tello CSV log)", "landing")
    if args.quick or args.report_only:
        return _err("--quick and --report-only are for the Monte Carlo, not fit-dynamics", "landing")
    if args.workers > 1 or args.scheduler:
        return _err("--workers and --scheduler are for the Monte Carlo, not fit-dynamics", "landing")
    columns = {}
    for spec_ in args.column:
        name, sep, header = spec_.partition("=")
        if not sep or not name.strip() or not header.strip():
            raise InputError(f"--column {spec_!r}: expected NAME=HEADER, e.g. rc_fb=Uz")
        columns[name.strip()] = header.strip()
    if columns and args.format == "mirrorbench":
        return _err("--column maps the headers of a tello-csv log", "landing")
    log = load_rc_log(args.log, args.format, velocity=args.velocity, columns=columns)
    fits, skipped = fit_log(log, args.channel)
    doc = fit_document(log, fits, skipped)
    for ch, why in skipped.items():
        print(f"mirrorbench landing fit-dynamics: {ch}: not fitted: {why}", file=sys.stderr)
    for ch, f in fits.items():
        print(f"mirrorbench landing fit-dynamics: {ch}: gain {f.gain_mps:.3f} m/s at rc 100 "
              f"(rc 40 -> {f.speed_mps(40):.2f} m/s), dead time {f.dead_time_s:.3f} s, tau {f.tau_s:.3f} s; "
              f"{f.n_samples} samples in {f.n_segments} segments, rmse {f.rmse_mps:.3f} m/s", file=sys.stderr)
    if args.out:
        path = write_fit(doc, args.out)
        print(f"mirrorbench landing fit-dynamics: -> {path}", file=sys.stderr)
    else:
        sys.stdout.write(fit_toml(doc))
    return 0
