"""``mirrorbench render SCENE.toml --out DIR``: render a dataset (images + ground truth + manifest).

The images are what the scene describes: with ``[sensor] enabled``, ``[video] codec`` or
``[sensor.blur] enabled`` they go through the sensor/ISP, the video link and the motion blur
(:func:`mirrorbench.sensor.pipeline.render_realistic_dataset`), else they are the clean sRGB
encoding of the render.

Everything is validated (scene file, every field, the frame/spp/seed values, the output
directory's writability, a conflicting dataset) before anything is rendered; a failure at that
stage leaves nothing behind. An interrupted render keeps its complete frames; rerunning the same
command resumes it.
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
    p.set_defaults(func=run_render)


def run_render(args) -> int:
    from mirrorbench.config.scene import load_scene
    from mirrorbench.dataset.writer import render_dataset
    from mirrorbench.sensor.pipeline import render_realistic_dataset, uses_image_pipeline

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
    scene.camera_model(), scene.marker_model(), scene.mirror_model().geometry(scene.camera_mount())
    realistic = uses_image_pipeline(scene)
    render = render_realistic_dataset if realistic else render_dataset
    out = render(scene, args.out, progress=not args.no_progress, overwrite=args.overwrite)
    what = ""
    if realistic:
        parts = [n for n, on in (("sensor", scene.sensor.enabled), (f"video {scene.video.codec}",
                                                                   scene.video.codec != "none"),
                                 ("motion blur", scene.sensor.blur.enabled)) if on]
        what = " through " + " + ".join(parts)
    print(f"mirrorbench render: wrote {scene.render.frames} frame(s){what} to {out}")
    return 0


__all__ = ["register", "run_render", "MirrorbenchError"]
