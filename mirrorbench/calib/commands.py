"""``mirrorbench calibrate handeye|mirror`` -- on a folder, or on a rendered simulation."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from mirrorbench.errors import InputError


def register(subparsers) -> None:
    p = subparsers.add_parser("calibrate", help="camera-IMU hand-eye and mirror-mount calibration")
    sub = p.add_subparsers(dest="calib_command", metavar="WHAT")

    h = sub.add_parser("handeye", help="camera-body rotation from checkerboard images + IMU attitudes")
    h.add_argument("dir", nargs="?", help="folder with calib.json, imu.csv, images.csv and the images")
    h.add_argument("--simulate", action="store_true", help="render a session with a known mount into --out first")
    h.add_argument("--out", help="output folder (default: DIR)")
    h.add_argument("--seed", type=int, default=0)
    h.add_argument("--method", default="park", choices=("tsai", "park", "horaud", "andreff", "daniilidis"))
    h.add_argument("--skip-missing", action="store_true", help="drop intervals without a usable image")
    h.add_argument("--no-drift", action="store_true", help="do not fit the IMU yaw drift")
    h.add_argument("--scale", type=float, default=0.25, help="--simulate: render resolution factor")
    h.add_argument("--spp", type=int, default=16, help="--simulate: samples per pixel")
    h.add_argument("--pitch-deg", type=float, default=10.7, help="--simulate: true camera tilt down (the mount's tilt_down_deg)")
    h.add_argument("--roll-deg", type=float, default=0.5, help="--simulate: true camera roll")
    h.set_defaults(func=_handeye)

    m = sub.add_parser("mirror", help="mirror plane (tilt) from views of a known floor board in the top view")
    m.add_argument("dir", nargs="?", help="folder with calib.json and the view images")
    m.add_argument("--simulate", action="store_true", help="render a session with a known mirror into --out first")
    m.add_argument("--out", help="output folder (default: DIR)")
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--tilt-deg", type=float, default=31.5, help="--simulate: true mirror tilt")
    m.add_argument("--views", type=int, default=None, help="--simulate: number of views (default all 8)")
    m.add_argument("--scale", type=float, default=0.5, help="--simulate: render resolution factor")
    m.add_argument("--spp", type=int, default=16, help="--simulate: samples per pixel")
    m.set_defaults(func=_mirror)

    r = sub.add_parser("report", help="the calibration study (renders) -> reports/calibration/")
    r.add_argument("config", nargs="?", default="experiments/calibration.toml")
    r.set_defaults(func=_report)
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])


def _folder(args) -> Path:
    if args.simulate:
        if not args.out:
            raise InputError("--simulate needs --out DIR")
        return Path(args.out)
    if not args.dir:
        raise InputError("give a calibration folder DIR (or --simulate --out DIR)")
    d = Path(args.dir)
    if not d.is_dir():
        raise InputError(f"{d}: not a folder")
    return d


def _handeye(args) -> int:
    from mirrorbench.calib.pipeline import run_handeye_folder

    d = _folder(args)
    if args.simulate:
        from mirrorbench.calib.sequence import SequenceConfig
        from mirrorbench.calib.simulate import write_handeye_session
        from mirrorbench.optics.mirror import CameraMount

        cfg = SequenceConfig(mount_true=CameraMount(tilt_down_deg=args.pitch_deg, roll_deg=args.roll_deg))
        write_handeye_session(d, cfg, seed=args.seed, scale=args.scale, spp=args.spp)
    out = run_handeye_folder(d, method=args.method, out_dir=args.out, skip_missing=args.skip_missing,
                             drift=not args.no_drift)
    o = Path(args.out) if args.out else d
    print(f"T_body_cam ({out['method']}) written to {o / 'handeye.json'} and {o / 'T_body_cam.yaml'}")
    print(f"residual RMS {out['residual_rms_deg']:.3f} deg over {out['motions']['n_intervals']} holds; "
          f"yaw drift {out['motions'].get('yaw_drift_deg_per_min', float('nan')):.2f} deg/min")
    if out["rotation_error_deg"] is not None:
        per = ", ".join(f"{k} {v['rotation_error_deg']:.3f}" if v["rotation_error_deg"] is not None else f"{k} failed"
                        for k, v in out["per_method"].items())
        print(f"rotation error vs truth: {out['rotation_error_deg']:.3f} deg (per method, deg: {per}); "
              f"nominal mount was {out['nominal_rotation_error_deg']:.3f} deg off")
    return 0


def _mirror(args) -> int:
    from mirrorbench.calib.pipeline import run_mirror_folder

    d = _folder(args)
    if args.simulate:
        from mirrorbench.calib.simulate import MirrorSessionConfig, write_mirror_session

        cfg = dataclasses.replace(MirrorSessionConfig(), tilt_true_deg=args.tilt_deg)
        write_mirror_session(d, cfg, seed=args.seed, scale=args.scale, spp=args.spp, n_views=args.views)
    out = run_mirror_folder(d, out_dir=args.out)
    o = Path(args.out) if args.out else d
    msg = (f"mirror tilt {out['tilt_deg']:.3f} deg (nominal {out['tilt_deg_nominal']}), roll {out['roll_deg']:.3f} deg, "
           f"offset {out['offset_m'] * 1000:.2f} mm, reprojection RMS {out['rms_px']:.3f} px over {out['n_views']} views")
    if out["tilt_deg_true"] is not None:
        msg += f"; true tilt {out['tilt_deg_true']} deg (error {out['tilt_error_deg']:+.3f} deg)"
    print(msg)
    print(f"written to {o / 'mirror.json'}")
    return 0


def _report(args) -> int:
    from mirrorbench.calib.report import load_experiment, write_report

    write_report(load_experiment(args.config), args.config)
    return 0
