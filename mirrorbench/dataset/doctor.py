"""``mirrorbench doctor``: the rendering environment, the camera's derived lens and sensor, a
one-frame timing of the Table 1 scene and its noise budget (render noise vs the sensor's, per
region, at the scene's default spp).

It sits at the dataset stage: it renders (render), prints the sensor's derived numbers and its
noise budget (sensor), the stages it reads from."""

from __future__ import annotations

import platform
import sys
import time
from pathlib import Path

from mirrorbench.errors import InputError

DEFAULT_SCENE = Path(__file__).resolve().parents[2] / "scenes" / "table1_indoor.toml"


def register(subparsers) -> None:
    p = subparsers.add_parser("doctor", help="print the Mitsuba variant, libLLVM, versions and a 1-frame render time",
                              description=__doc__)
    p.add_argument("--scene", default=str(DEFAULT_SCENE), help="scene to time (default: Table 1)")
    p.add_argument("--spp", type=int, default=4, help="samples per pixel of the timed frame (default 4)")
    p.add_argument("--scale", type=float, default=1.0, help="resolution factor of the timed frame")
    p.add_argument("--no-render", action="store_true", help="skip the timed render and the noise budget")
    p.add_argument("--no-noise", action="store_true", help="skip the noise budget (two frames at the scene's spp)")
    p.add_argument("--noise-spp", type=int, default=None, help="spp of the noise budget (default: render.spp)")
    p.add_argument("--reference-spp", type=int, default=None,
                   help="also compare each region's mean with a reference at this spp (crop windows)")
    p.add_argument("--distance", type=float, default=3.0, help="rig.distance_m of the noise budget (default 3.0)")
    p.set_defaults(func=doctor)


def _version(mod: str) -> str:
    try:
        m = __import__(mod)
        return str(getattr(m, "__version__", "?"))
    except Exception as e:  # not installed / broken
        return f"unavailable ({type(e).__name__}: {e})"


def doctor(args) -> int:
    from mirrorbench import __version__
    from mirrorbench.render.variant import variant_info

    if args.spp < 1:
        raise InputError(f"--spp must be >= 1, got {args.spp}")
    for flag in ("noise_spp", "reference_spp"):
        v = getattr(args, flag)
        if v is not None and v < 1:
            raise InputError(f"--{flag.replace('_', '-')} must be >= 1, got {v}")
    info = variant_info()  # sets DRJIT_LIBLLVM_PATH before Mitsuba is imported
    print(f"mirrorbench  {__version__}")
    print(f"python       {platform.python_version()} ({sys.executable})")
    print(f"variant      {info['variant']}")
    print(f"libLLVM      {info['libllvm'] or 'none'} ({info['libllvm_reason']})")
    for mod in ("mitsuba", "drjit", "cv2", "numpy"):
        print(f"{'opencv' if mod == 'cv2' else mod:<12} {_version(mod)}")
    _print_camera()
    if args.no_render:
        return 0
    from mirrorbench.config.scene import load_scene
    from mirrorbench.render.renderer import Renderer

    scene = load_scene(args.scene, [f"camera.scale={args.scale}"] if args.scale != 1.0 else None)
    t0 = time.perf_counter()
    r = Renderer(scene)
    img = r.render(scene.T_world_body(), spp=args.spp)
    t1 = time.perf_counter()
    img = r.render(scene.T_world_body(), spp=args.spp, seed=1)
    t2 = time.perf_counter()
    stats = dict(r.stats)
    r.close()
    h, w = img.shape[:2]
    print(f"render       {Path(args.scene).name} {w}x{h} {args.spp} spp: first frame {t1 - t0:.2f} s "
          f"(scene build + kernels), next frame {t2 - t1:.2f} s; "
          f"{stats['kernel_compilations']} kernels compiled")
    if not args.no_noise:
        _print_noise_budget(args)
    return 0


def _print_camera() -> None:
    """The Tello preset's derived lens and sensor (config.tello, config.sensor)."""
    from mirrorbench.optics.camera import tello_lens_summary
    from mirrorbench.config.sensor import SensorConfig
    from mirrorbench.sensor.isp import effective_full_well_e, effective_read_noise_e, radiometric_e_per_s

    t = tello_lens_summary()
    c = SensorConfig()
    d = t["defocus_px"]
    print(f"camera       f = {t['focal_length_m'] * 1e3:.2f} mm (EXIF), native pitch "
          f"{t['native_pixel_pitch_m'] * 1e6:.3f} um (f / 1860 px); stream = central crop of "
          f"{t['stream_crop_native_px'][0]:.0f} x {t['stream_crop_native_px'][1]:.0f} native px, "
          f"{t['stream_binning']:.2f}x binned ({t['native_pixels_per_stream_pixel']:.2f} native px per "
          f"stream px), FOV {t['hfov_deg']:.1f} deg h / {t['dfov_deg']:.1f} deg diag")
    print(f"lens         f/{t['f_number']:g} (assumption: EXIF), aperture radius {t['aperture_radius_m'] * 1e3:.2f} mm; "
          f"focus {t['focus_distance_m']:.2f} m (assumption: hyperfocal for a 1-stream-px blur); "
          f"defocus (px): {d['0.5m']:.2f} at 0.5 m, {d['3.3m']:.2f} at 3.3 m, {d['infinity']:.2f} at infinity, "
          f"{d['mirror_edge_0.01m']:.0f} at the mirror edge")
    print(f"sensor       per stream px: full well {effective_full_well_e(c):.0f} e-, read noise "
          f"{effective_read_noise_e(c):.2f} e-, {radiometric_e_per_s(c):.3g} e-/s per unit radiance "
          f"(native: {c.full_well_e:.0f} e- full well, assumption: OV5647's per area)")


def _print_noise_budget(args) -> None:
    from mirrorbench.config.scene import load_scene
    from mirrorbench.sensor.noise_budget import noise_budget

    over = [f"rig.distance_m={args.distance}"] + ([f"camera.scale={args.scale}"] if args.scale != 1.0 else [])
    scene = load_scene(args.scene, over)
    df = noise_budget(scene, spp=args.noise_spp, reference_spp=args.reference_spp)
    a = df.attrs
    print(f"noise        {Path(args.scene).name} at {args.distance:g} m, {a['spp']} spp ({a['sampler']}), seeds "
          f"{a['seeds']}, {a['render_s']:.2f} s per frame; sensor: auto exposure {a['exposure_time_s'] * 1e3:.1f} ms "
          f"x gain {a['analog_gain']:.2f}; linear light, relative to each region's mean:")
    print(f"  {'region':<13} {'pixels':>7} {'mean':>8} {'render':>8} {'shot':>8} {'sensor':>8} {'ratio':>6}"
          + (f" {'vs ' + str(args.reference_spp) + ' spp':>12}" if args.reference_spp else ""))
    for _, r in df.iterrows():
        line = (f"  {r['region']:<13} {r['n_pixels']:>7d} {r['mean']:>8.4f} {r['render_noise_rel']:>8.2%} "
                f"{r['sensor_shot_noise_rel']:>8.2%} {r['sensor_total_noise_rel']:>8.2%} {r['noise_ratio']:>6.2f}")
        if args.reference_spp:
            line += f" {r['mean_diff_rel']:>+11.2%}"
        print(line)
    lit = df.set_index("region").loc["lit_floor"]
    verdict = "below" if lit["render_noise_rel"] < lit["sensor_shot_noise_rel"] else "ABOVE"
    print(f"  render noise on the lit floor is {verdict} the sensor's shot noise there "
          f"({lit['render_noise_rel']:.2%} vs {lit['sensor_shot_noise_rel']:.2%})")
