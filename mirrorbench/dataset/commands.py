"""``mirrorbench render SCENE.toml --out DIR``: render a dataset (images + ground truth + manifest).

The images are what the scene describes: with ``[sensor] enabled``, ``[video] codec`` or
``[sensor.blur] enabled`` they go through the sensor/ISP, the video link and the motion blur
(:func:`mirrorbench.dataset.realistic.render_realistic_dataset`), else they are the clean sRGB
encoding of the render.

Everything is validated (scene file, every field, the frame/spp/seed values, the output
directory's writability, a conflicting dataset) before anything is rendered; a failure at that
stage leaves nothing behind. An interrupted render keeps its complete frames; rerunning the same
command resumes it.

``--workers N`` (N > 1) renders on a local Dask cluster of N spawned worker processes,
``--scheduler ADDRESS`` on the workers of a running Dask cluster (they must see DIR); the files
are the same, byte for byte, as with one process (see :mod:`mirrorbench.dataset.distributed`).
A frame that fails there is listed at the end (the others are written; rerun to retry it).
"""

from __future__ import annotations

from mirrorbench.errors import MirrorbenchError


def register(subparsers) -> None:
    p = subparsers.add_parser("render", help="render a dataset of frames with exact ground truth",
                              description=__doc__)
    p.add_argument("scene", metavar="SCENE.toml", help="scene config (e.g. scenes/table1_indoor.toml)")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created if missing)")
    p.add_argument("--frames", type=int, default=None, help="number of frames (default: render.frames)")
    p.add_argument("--spp", type=int, default=None, help="samples per pixel (default: render.spp)")
    p.add_argument("--seed", type=int, default=None, help="seed for sampler and pose jitter (default: render.seed)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scene field by its dotted path, e.g. rig.distance_m=2.4 (repeatable)")
    p.add_argument("--exr", action="store_true", help="also write linear EXR images")
    p.add_argument("--overwrite", action="store_true", help="replace a dataset with another config in DIR")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_cluster_flags(p)
    p.set_defaults(func=run_render)


def add_cluster_flags(p) -> None:
    """``--workers N`` and ``--scheduler ADDRESS`` (shared by ``render`` and ``run``)."""
    p.add_argument("--workers", type=_positive_int, default=1, metavar="N",
                   help="worker processes: 1 (default) renders in this process; N > 1 starts a local Dask "
                        "cluster of N spawned processes (loopback only); with --scheduler, wait for N workers")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="render on the workers of a running Dask scheduler (e.g. tcp://127.0.0.1:8786); "
                        "workers need the project installed and must see the output directory")


def _positive_int(text: str) -> int:
    import argparse

    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {v}")
    return v


def run_render(args) -> int:
    from mirrorbench.config.scene import load_scene
    from mirrorbench.dataset.writer import render_dataset
    from mirrorbench.dataset.realistic import render_realistic_dataset
    from mirrorbench.markers import marker_model
    from mirrorbench.optics import camera_model, camera_mount, mirror_model
    from mirrorbench.sensor.pipeline import uses_image_pipeline

    overrides = list(args.overrides)
    # Map the flags onto the schema so they get the same validation and error messages.
    for flag, key in (("frames", "render.frames"), ("spp", "render.spp"), ("seed", "render.seed")):
        v = getattr(args, flag)
        if v is not None:
            overrides.append(f"{key}={v}")
    if args.exr:
        overrides.append("render.exr=true")
    scene = load_scene(args.scene, overrides)
    # Geometry sanity before rendering: the models build (raises clear InputErrors).
    camera_model(scene), marker_model(scene), mirror_model(scene).geometry(camera_mount(scene))
    realistic = uses_image_pipeline(scene)
    what = ""
    if realistic:
        parts = [n for n, on in (("sensor", scene.sensor.enabled), (f"video {scene.video.codec}",
                                                                   scene.video.codec != "none"),
                                 ("motion blur", scene.sensor.blur.enabled)) if on]
        what = " through " + " + ".join(parts)
    if args.workers == 1 and not args.scheduler:  # in this process; Dask is never imported
        render = render_realistic_dataset if realistic else render_dataset
        out = render(scene, args.out, progress=not args.no_progress, overwrite=args.overwrite)
        print(f"mirrorbench render: wrote {scene.render.frames} frame(s){what} to {out}")
        return 0
    from mirrorbench.dataset import sources
    from mirrorbench.dataset.distributed import render_dataset_distributed

    summaries: list = []
    out = render_dataset_distributed(scene, args.out, progress=not args.no_progress, overwrite=args.overwrite,
                                     workers=args.workers, scheduler=args.scheduler,
                                     kind=sources.source_kind(scene), summary_out=summaries)
    s = summaries[-1]
    print(f"mirrorbench render: wrote {scene.render.frames} frame(s){what} to {out} ({s.workers} worker(s), "
          f"{s.rendered} rendered, {s.resumed} resumed, {s.retried} retried, {s.tasks} tasks, "
          f"{s.wall_s:.1f} s)")
    return 0


__all__ = ["register", "run_render", "MirrorbenchError"]
