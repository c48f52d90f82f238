"""``mirrorbench fly --tello``: the landing strategy on a real Tello (or the emulator) over the SDK,
gated by a validated parameter file.

The gate (:func:`gate`): the parameter file must be one written by a passing landing Monte Carlo
(``mirrorbench landing``): its signature must match its content (not edited), its format must
be ours (not foreign), ``validation.passed`` true, the validated code the running code, the
rig it validated the rig flown here (camera model, ``T_body_cam`` within 1e-6, mirror, marker),
and the controller flown (``--controller``, else the file's) one the file validated
(``validation.metrics.<name>.passed``: the Monte Carlo validates ``paper`` and ``cascade``; a
``paper_text`` flight is refused unless a file validated it). Anything else is refused with one
line naming the field, unless ``--unvalidated`` (then a warning, and ``validated = false`` with
the reasons in ``summary.json``). Options of the simulation (``--set``, ``--seed``, ``--wind``,
``--quick``, ``--start-*``, ``--frames``) are refused with ``--tello``: a real drone flies the
validated parameters as they are, and nothing is silently ignored.

Kill switch (:mod:`mirrorbench.flight.failsafe`): the kill key (``--kill-key``, default space;
read from the terminal, one key at a time) sends ``emergency`` (motors off) at once; Ctrl-C,
SIGTERM or SIGHUP send ``rc 0 0 0 0`` + ``land`` at once and the flight ends landed, a second
Ctrl-C sends ``emergency``. These act from a watcher thread, whatever the control loop is
doing (no command blocks it: replies are polled once per tick).

``--manual`` (:mod:`mirrorbench.flight.manual`) starts in manual flight from the keyboard, as the
paper flew: arrows and w/s/a/d for rc, ``e`` takeoff, ``q`` land, ``l`` hands over to the
validated autonomous landing once the marker is seen, any other flying key takes control back.
The gate applies as without it (the autonomous part is the validated controller).

``--dry-run`` connects, reads the replies to the read commands, streams video, runs perception
at 2 Hz and prints its estimates, and never takes off (nothing but ``command``, ``port``, the
read commands and ``streamon``/``streamoff`` is sent).

Every run writes ``OUT/flight.parquet`` (the simulation's log columns without the ``true_*`` /
``wind_*`` ones: a real flight has no truth), ``OUT/summary.json``, ``OUT/flight_xyz.png``, and
``OUT/sdk.jsonl`` (every SDK exchange of the client, with times).

Exit codes: 0 a nominal landing (or a dry run that connected and streamed), 3 landed through a
failsafe, 4 aborted before take-off (or a dry run without link or video), 130 interrupted (Ctrl-C,
SIGTERM, the kill key), 2 refused input (the CLI's convention).
"""

from __future__ import annotations

import contextlib
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from mirrorbench.errors import ConfigError, InputError
from mirrorbench.flight import sdk
from mirrorbench.markers import marker_model
from mirrorbench.optics import camera_model, camera_mount, mirror_model

#: Read commands a dry run sends, logged with their replies (the real texts, for the record).
DRY_RUN_QUERIES = ("battery?", "sdk?", "sn?", "height?", "tof?", "temp?", "attitude?", "baro?", "wifi?")
DRY_RUN_S = 10.0
DRY_RUN_ESTIMATE_HZ = 2.0
T_BODY_CAM_TOL = 1e-6
#: ``fly`` options that only the simulation reads: (attribute, flag). Refused with --tello.
SIM_ONLY_OPTIONS = (("set", "--set"), ("seed", "--seed"), ("wind", "--wind"), ("quick", "--quick"),
                    ("start_distance", "--start-distance"), ("start_lateral", "--start-lateral"),
                    ("start_height", "--start-height"), ("start_yaw", "--start-yaw"), ("frames", "--frames"))


def add_fly_arguments(p) -> None:
    """The ``fly`` parser's options for ``--tello`` beyond the shared ones (host, params,
    unvalidated, dry-run, out, scene, controller): ports, the local address, the dry-run length."""
    p.add_argument("--cmd-port", type=int, default=sdk.CMD_PORT, metavar="N", help="(tello) the drone's command port")
    p.add_argument("--state-port", type=int, default=sdk.STATE_PORT, metavar="N", help="(tello) our state port")
    p.add_argument("--video-port", type=int, default=sdk.VIDEO_PORT, metavar="N", help="(tello) our video port")
    p.add_argument("--local-ip", default="0.0.0.0", metavar="ADDRESS",
                   help="(tello) the address our sockets bind to (default every interface)")
    p.add_argument("--dry-run-s", type=float, default=DRY_RUN_S, metavar="S",
                   help=f"(tello) how long a --dry-run streams (default {DRY_RUN_S:g} s)")
    p.add_argument("--kill-key", default="space", metavar="KEY",
                   help="(tello; sim --manual) the kill switch: this key (space, or one character such as k; not a "
                        "--manual key) sends emergency (motors off) at once; Ctrl-C lands, a second Ctrl-C stops "
                        "the motors (default space)")


# --------------------------------------------------------------------------- the gate
def gate(params_path, scene, unvalidated: bool = False, controller: str | None = None):
    """``(FlightParams, validated, reasons)`` for flying ``scene``'s rig with ``params_path`` and
    ``controller`` (None: the file's).

    Raises :class:`~mirrorbench.errors.ConfigError` (one line, naming the file and field) when the
    file is refused and ``unvalidated`` is False. With ``unvalidated`` the file still has to be a
    readable parameter table; its parameters are used as they are and ``reasons`` lists every
    check that failed."""
    from mirrorbench.flight.params import flight_params_from_dict, load_validated_params

    p = Path(params_path)
    if not p.is_file():
        raise ConfigError(str(p), "(file)", None, "a validated parameter file written by `mirrorbench landing`")
    reasons = []
    try:
        vp = load_validated_params(p)
        _check_rig(p, vp.rig, scene)
        _check_controller(p, vp.validation, controller or vp.params.controller.name)
        return vp.params, True, []
    except ConfigError as e:
        if not unvalidated:
            raise
        reasons.append(str(e))
    from mirrorbench.config.schema import read_toml

    data = read_toml(p)
    table = data.get("params", data)
    params = flight_params_from_dict(table if isinstance(table, dict) else {}, f"{p}: params")
    return params, False, reasons


def _check_controller(path: Path, validation: dict, name: str) -> None:
    """The controller flown must be one the file's Monte Carlo validated (``metrics.<name>.passed``)."""
    metrics = validation.get("metrics", {})
    metrics = metrics if isinstance(metrics, dict) else {}
    m = metrics.get(name)
    if isinstance(m, dict) and m.get("passed") is True:
        return
    ok = sorted(k for k, v in metrics.items() if isinstance(v, dict) and v.get("passed") is True)
    raise ConfigError(str(path), f"validation.metrics.{name}.passed", m.get("passed") if isinstance(m, dict) else None,
                      f"true: the controller flown must be one this file validated ({', '.join(ok) or 'none'}); "
                      f"validate {name} with `mirrorbench landing` or choose --controller "
                      + (ok[0] if ok else "paper"))


def refuse_sim_options(args) -> None:
    """One line naming the first simulation-only option given with --tello."""
    for attr, flag in SIM_ONLY_OPTIONS:
        v = getattr(args, attr, None)
        if v is not None and v is not False and v != [] and v != ():
            raise InputError(f"{flag} does not apply to --tello: a real drone flies the validated parameters "
                             "file as it is (it is a `fly --sim` option)")


def _check_rig(path: Path, rig: dict, scene) -> None:
    from mirrorbench.flight.params import rig_record

    here = rig_record(scene)
    src = str(path)
    for key in ("camera_sha256", "mirror_sha256"):
        if rig.get(key) != here[key]:
            raise ConfigError(src, f"rig.{key}", str(rig.get(key))[:16] + "...",
                              f"{here[key][:16]}... (the validated {key.split('_')[0]} differs from the one flown here)")
    T_file = np.asarray(rig.get("T_body_cam", np.full((4, 4), np.nan)), dtype=float)
    T_here = np.asarray(here["T_body_cam"], dtype=float)
    if T_file.shape != (4, 4) or not np.all(np.abs(T_file - T_here) <= T_BODY_CAM_TOL):
        raise ConfigError(src, "rig.T_body_cam", "a different extrinsic",
                          f"the flown T_body_cam within {T_BODY_CAM_TOL:g}")
    if rig.get("marker") != here["marker"]:
        raise ConfigError(src, "rig.marker", rig.get("marker"), f"the flown marker {here['marker']}")


# --------------------------------------------------------------------------- building
def _client(args, camera):
    from mirrorbench.flight.tello_client import TelloClient

    return TelloClient(host=args.host, cmd_port=getattr(args, "cmd_port", None) or sdk.CMD_PORT,
                       state_port=getattr(args, "state_port", None) or sdk.STATE_PORT,
                       video_port=getattr(args, "video_port", None) or sdk.VIDEO_PORT,
                       local_ip=getattr(args, "local_ip", None) or "0.0.0.0", camera=camera)


def _stack(scene, params, controller_name: str | None):
    """(camera, perception, controller, footprints, gains) for the 960x720 stream."""
    import dataclasses

    from mirrorbench.flight.controllers import ViewFootprints, make_controller
    from mirrorbench.flight.dynamics import TelloDynamicsParams
    from mirrorbench.flight.perception import Perception

    camera = camera_model(scene)
    if (camera.width, camera.height) != (sdk.STREAM_WIDTH, sdk.STREAM_HEIGHT):
        raise InputError(f"the scene's camera is {camera.width}x{camera.height}; the Tello streams "
                         f"{sdk.STREAM_WIDTH}x{sdk.STREAM_HEIGHT} (set camera.scale = 1)")
    mount = camera_mount(scene)
    geom = mirror_model(scene).geometry(mount)
    perception = Perception(camera, geom, marker_model(scene), mount.T_body_cam)
    name = controller_name or params.controller.name
    nominal = TelloDynamicsParams(speed_mode=params.dynamics.speed_mode)
    table = dataclasses.asdict(params.controller.paper if name.startswith("paper") else params.controller.cascade)
    controller = make_controller(name, table, scene=scene, camera=camera, mirror_geometry=geom,
                                 T_body_cam=mount.T_body_cam, gain_xy_mps=nominal.gain_xy_mps,
                                 gain_z_mps=nominal.rc_gain_z_mps)
    return camera, perception, controller, ViewFootprints(scene), (nominal.gain_xy_mps, nominal.rc_gain_z_mps)


def _load_scene(path):
    from mirrorbench.flight.params import load_scene_or_default

    return load_scene_or_default(path)


# --------------------------------------------------------------------------- outputs
def _write_outputs(out: Path, df, summary: dict, client, title: str) -> None:
    from mirrorbench.flight.log import SIM_COLUMNS, plot_flight, write_json, write_parquet

    real = df.drop(columns=[c for c in SIM_COLUMNS if c in df.columns])
    write_parquet(real, out / "flight.parquet")
    write_json(summary, out / "summary.json")
    with open(out / "sdk.jsonl", "w") as fh:
        for row in list(client.link.log):
            fh.write(json.dumps(row, default=str) + "\n")
    try:
        plot_flight(df, out / "flight_xyz.png", title=title)
    except Exception as e:  # noqa: BLE001 - a plot must never hide the log
        print(f"fly --tello: plot not written: {type(e).__name__}: {e}", file=sys.stderr)


def _client_summary(client) -> dict:
    import dataclasses

    return dataclasses.asdict(client.stats)


# --------------------------------------------------------------------------- fly
def fly_tello(args) -> int:
    """``mirrorbench fly --tello``: see the module docstring. ``args``: host, params,
    unvalidated, dry_run, out, scene, controller, seed (and optionally cmd_port, state_port,
    video_port, local_ip, dry_run_s)."""
    if not getattr(args, "params", None):
        raise InputError("fly --tello needs --params FILE (the validated_params.toml of a passing "
                         "`mirrorbench landing` run; --unvalidated to fly anything else)")
    if not getattr(args, "out", None):
        raise InputError("fly --tello needs --out DIR")
    for name in ("cmd_port", "state_port", "video_port"):
        v = getattr(args, name, None)
        if v is not None and not 1 <= int(v) <= 65535:
            raise InputError(f"--{name.replace('_', '-')} {v}: allowed 1-65535")
    if getattr(args, "dry_run_s", None) is not None and not 0.5 <= float(args.dry_run_s) <= 3600:
        raise InputError(f"--dry-run-s {args.dry_run_s}: allowed 0.5-3600")
    refuse_sim_options(args)
    from mirrorbench.flight.failsafe import key_input, kill_key_bytes

    kill_keys = kill_key_bytes(getattr(args, "kill_key", None))
    manual = bool(getattr(args, "manual", False))
    if manual:  # the keyboard flies: the kill key must not be a flying key, stdin must be a terminal
        from mirrorbench.flight.keys import check_kill_key, require_terminal

        if getattr(args, "dry_run", False):
            raise InputError("--manual and --dry-run: a dry run never takes off (drop one)")
        check_kill_key(kill_keys)
        if getattr(args, "key_fd", None) is None and getattr(args, "key_source", None) is None:
            require_terminal()
    scene = _load_scene(getattr(args, "scene", None))
    params, validated, reasons = gate(args.params, scene, bool(getattr(args, "unvalidated", False)),
                                      controller=getattr(args, "controller", None))
    if not validated:
        print("WARNING: flying UNVALIDATED parameters (--unvalidated): " + "; ".join(reasons), file=sys.stderr)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    camera, perception, controller, footprints, (gxy, gz) = _stack(scene, params, getattr(args, "controller", None))
    client = _client(args, camera)
    common = {"validated": validated, "validation_reasons": reasons, "params_path": str(args.params),
              "params_sha256": _sha256(args.params), "host": args.host, "controller": controller.name,
              "manual": manual}
    if getattr(args, "dry_run", False):
        return _dry_run(client, perception, out, common, float(getattr(args, "dry_run_s", None) or DRY_RUN_S))

    from mirrorbench.flight.log import FlightLog, landing_summary
    from mirrorbench.flight.strategy import LandingStrategy

    log = FlightLog()
    key_name = "SPACE" if kill_keys == b" " else kill_keys[:1].decode()
    print(f"fly --tello: kill switch: {key_name} stops the motors at once; Ctrl-C lands (a second Ctrl-C stops "
          "the motors)", file=sys.stderr, flush=True)
    t_wall = time.perf_counter()
    given_fd = getattr(args, "key_fd", None)  # tests: a pipe to type into
    try:
        with (contextlib.nullcontext(given_fd) if given_fd is not None else key_input()) as key_fd:
            cls, extra = LandingStrategy, {}
            if manual:  # flown from the keyboard, handed over to the validated landing with l
                from mirrorbench.flight.manual import ManualLanding

                cls, extra = ManualLanding, {"keys": getattr(args, "key_source", None)}
            strategy = cls(client, perception, controller, params.strategy, log=log, footprints=footprints,
                           truth=None, gain_xy_mps=gxy, gain_z_mps=gz, kill_keys=kill_keys, key_fd=key_fd, **extra)
            result = strategy.run()
    finally:
        client.close()
    df = log.frame(result.t0_sim_s)
    summary = landing_summary(result, df, marker_side_m=scene.marker.side_m)
    summary.update(common)
    summary.update({"wall_s": time.perf_counter() - t_wall, "client": _client_summary(client),
                    "true_state": False})
    if result.traceback:
        (out / "traceback.txt").write_text(result.traceback)
    title = (f"Tello {args.host}: " + ("landed" if summary["landed"] else "NOT landed")
             + f" ({summary['end_reason'] or '?'})" + ("" if validated else " [UNVALIDATED]"))
    _write_outputs(out, df, summary, client, title)
    print(f"fly --tello: {'landed' if summary['landed'] else 'NOT landed'}, end reason "
          f"{summary['end_reason']!r}; log {out / 'flight.parquet'}", file=sys.stderr)
    return int(result.exit_code)


def _sha256(path) -> str:
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _dry_run(client, perception, out: Path, common: dict, seconds: float) -> int:
    """Connect, query, stream, estimate at 2 Hz for ``seconds``; never take off."""
    from mirrorbench.flight.log import FlightLog

    log = FlightLog()
    t0 = client.now()
    rows_meta = {"queries": {}, "estimates": 0, "frames": 0}

    def row(phase, event="", frame=None, est=None, sdk_cmd="", sdk_reply="", lat=math.nan):
        st = client.state()
        r = {"t_s": client.now() - t0, "t_sim_s": client.now() - t0, "phase": phase, "event": event,
             "frame_index": -1 if frame is None else int(frame.index),
             "frame_age_s": math.nan if frame is None else client.now() - frame.t_received_s,
             "detected": est is not None, "sdk_cmd": sdk_cmd, "sdk_reply": sdk_reply, "sdk_latency_s": lat,
             "rc_lr": 0, "rc_fb": 0, "rc_ud": 0, "rc_yaw": 0}
        if est is not None:
            r.update({"view": est.view, "part": est.part, "method": est.method,
                      "reproj_error_px": est.reproj_error_px, "ambiguous": est.ambiguous,
                      "centre_u_px": float(est.centre_px[0]), "centre_v_px": float(est.centre_px[1]),
                      "est_x_m": est.p_body_m[0], "est_y_m": est.p_body_m[1], "est_z_m": est.p_body_m[2],
                      "est_level_x_m": est.p_level_m[0], "est_level_y_m": est.p_level_m[1],
                      "est_level_z_m": est.p_level_m[2]})
        if st is not None:
            r.update({"state_pitch_deg": st.pitch, "state_roll_deg": st.roll, "state_yaw_deg": st.yaw,
                      "state_h_cm": st.h, "state_tof_cm": st.tof, "state_bat": st.bat, "state_vgx": st.vgx,
                      "state_vgy": st.vgy, "state_vgz": st.vgz, "state_age_s": st.age_s})
        log.add(r)

    end_reason, code = "dry_run", 0
    try:
        rep = client.connect()
        client.link.keepalive_enabled = False  # on the ground: no rc at all
        row("preflight", f"connect -> {'TIMEOUT' if rep.timed_out else rep.text}", sdk_cmd="command",
            sdk_reply=rep.text, lat=rep.latency_s)
        if not rep.ok:
            end_reason, code = "aborted: no_link", 4
        else:
            for q in DRY_RUN_QUERIES:
                r = client.command(q)
                rows_meta["queries"][q] = "TIMEOUT" if r.timed_out else r.text
                row("preflight", f"sdk {q} -> {rows_meta['queries'][q]}", sdk_cmd=q, sdk_reply=r.text, lat=r.latency_s)
            r = client.command("streamon")
            row("preflight", f"sdk streamon -> {'TIMEOUT' if r.timed_out else r.text}", sdk_cmd="streamon",
                sdk_reply=r.text, lat=r.latency_s)
            t_stream = client.now()
            next_est = t_stream
            first_frame = None
            while client.now() - t_stream < seconds:
                f = client.next_frame(0.2)
                if f is None:
                    continue
                rows_meta["frames"] += 1
                first_frame = first_frame if first_frame is not None else client.now() - t_stream
                if client.now() >= next_est:
                    next_est += 1.0 / DRY_RUN_ESTIMATE_HZ
                    est = perception.estimate(f, client.state())
                    rows_meta["estimates"] += est is not None
                    row("dry_run", frame=f, est=est)
                    st = client.state()
                    print(f"dry-run t={client.now() - t_stream:5.1f} s frame {f.index:5d} "
                          + (f"marker {est.view:7s} x {est.p_level_m[0]:+.2f} y {est.p_level_m[1]:+.2f} "
                             f"z {est.p_level_m[2]:+.2f} m" if est is not None
                             else f"no marker ({perception.last_rejection})")
                          + (f"  h {st.h} cm bat {st.bat} %" if st is not None else "  no state"), flush=True)
            rows_meta["first_frame_s"] = first_frame
            if first_frame is None:
                end_reason, code = "aborted: no_video", 4
            r = client.command("streamoff")
            row("preflight", f"sdk streamoff -> {'TIMEOUT' if r.timed_out else r.text}", sdk_cmd="streamoff",
                sdk_reply=r.text, lat=r.latency_s)
    except KeyboardInterrupt:
        end_reason, code = "interrupted", 130
    finally:
        client.close()
    df = log.frame(None)
    stats = _client_summary(client)
    span = max(1e-9, float(df["t_s"].max() - df["t_s"].min())) if len(df) else 1e-9
    summary = {"landed": False, "flew": False, "dry_run": True, "end_reason": end_reason, "exit_code": code,
               "landing_error_m": None, "duration_s": None, "phase_times_s": {}, "true_state": False,
               "queries": rows_meta["queries"], "frames": rows_meta["frames"], "estimates": rows_meta["estimates"],
               "first_frame_s": rows_meta.get("first_frame_s"), "state_rate_hz": stats["state_datagrams"] / span,
               "client": stats, **common}
    out.mkdir(parents=True, exist_ok=True)
    _write_outputs(out, df, summary, client, f"dry run {common['host']} ({end_reason})")
    print(f"fly --tello --dry-run: {rows_meta['frames']} frames, {rows_meta['estimates']} marker estimates; "
          f"replies {rows_meta['queries']}; never took off", file=sys.stderr)
    return code
