"""Illuminance on the floor of a scene, measured in the render: irradiance meters (Mitsuba's
``irradiancemeter``, a 2 x 2 cm patch 1 mm above the floor) on a grid over the Table 1 floor, and
the shadow-to-lit ratio of the realism study's shadow board at the marker.

Prints E (lx: one render unit of irradiance per channel = 729 lx, mirrorbench.config.sensor) per
grid point, the average, minimum and uniformity U0 = E_min / E_avg over the task area (the floor
from the drone's farthest position to the marker), the lumen-method estimate, and the shadow
ratio at points across the board's shadow, for the room (scenes/table1_indoor.toml) and the open
floor (scenes/table1_open.toml). Light transport: Mitsuba's path tracer, max_depth 16 (all
bounces that matter) and the renderer's default depth.

Usage: ``.venv/bin/python experiments/perf/render_room_light.py [--spp 4096] [--step 0.5]``
(about 1 min on an idle 2-core machine).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from mirrorbench.optics import camera_model, camera_mount, mirror_model

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

#: The realism study's shadow board (experiments/realism.toml, variants.shadow).
SHADOW_BOARD = {"kind": "box", "position_m": [-0.3, 0.2, 0.5], "size_m": [0.6, 0.6, 0.02], "color": [0.5, 0.5, 0.5]}


def meters_scene(scene, points, max_depth):
    """Mitsuba scene of ``scene`` with an irradiance meter at each floor point (x, y)."""
    import mitsuba as mi

    from mirrorbench.render import scene_builder
    from mirrorbench.render.camera_plugin import perspective_sensor_dict

    cam = camera_model(scene).scaled(0.05)
    geom = mirror_model(scene).geometry(camera_mount(scene))
    T_wc = scene.T_world_body() @ camera_mount(scene).T_body_cam
    spec = scene_builder.build_scene_dict(scene, cam, geom, T_wc, scene.T_world_marker(),
                                          perspective_sensor_dict(cam, T_wc))
    d = spec.mi_dict
    d.pop("sensor")
    for k in [k for k in d if k.startswith("mirror")]:  # the drone's mirror is not in the room's light
        d.pop(k)
    d["marker"]["to_world"] = mi.ScalarTransform4f().translate([0.0, 0.0, -5.0])  # out of the way
    for i, (x, y) in enumerate(points):
        d[f"meter_{i:03d}"] = {
            "type": "rectangle", "to_world": mi.ScalarTransform4f().translate([float(x), float(y), 1e-3]).scale([0.01, 0.01, 1.0]),
            "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.0}},
            "sensor": {"type": "irradiancemeter",
                       "film": {"type": "hdrfilm", "width": 1, "height": 1, "rfilter": {"type": "box"},
                                "pixel_format": "rgb"}}}
    d["integrator"] = {"type": "path", "max_depth": int(max_depth), "rr_depth": 5}
    return mi.load_dict(d, optimize=False)  # (merging the identical meter dicts would share one sensor)


def illuminance_lx(scene, points, spp, max_depth):
    """Irradiance (lx) at floor points (x, y) of ``scene``; Mitsuba orders sensors by name here."""
    import mitsuba as mi

    from mirrorbench.config.sensor import LUMINANCE_PER_UNIT_CD_M2

    s = meters_scene(scene, points, max_depth)
    # The sensors' order is Mitsuba's: find each meter's point from its shape's position.
    out = np.zeros(len(points))
    pts = np.asarray(points, float)
    for j, sensor in enumerate(s.sensors()):
        c = np.array(sensor.get_shape().bbox().center())[:2]
        i = int(np.argmin(np.linalg.norm(pts - c, axis=1)))
        img = np.array(mi.render(s, sensor=j, spp=int(spp), seed=j))
        out[i] = float(img.reshape(-1, 3)[0].mean()) * LUMINANCE_PER_UNIT_CD_M2
    return out


def lumen_method_lx(scene, utilisation=0.5):
    """The lumen method's average floor illuminance N Phi UF / A (Phi from each panel's radiance)."""
    from mirrorbench.config.sensor import LUMINANCE_PER_UNIT_CD_M2

    flux = sum(np.pi * p.radiance * LUMINANCE_PER_UNIT_CD_M2 * p.size_m[0] * p.size_m[1] for p in scene.lighting.panels)
    area = scene.room.size_m[0] * scene.room.size_m[1]
    return flux * utilisation / area, flux


def main(argv=None) -> int:
    from mirrorbench.config.scene import load_scene, scene_from_dict
    from mirrorbench.render.variant import choose_variant

    choose_variant()
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--spp", type=int, default=4096)
    ap.add_argument("--step", type=float, default=0.5, help="grid step (m) over the task area")
    a = ap.parse_args(argv)
    xs = np.arange(-4.4, 0.6 + 1e-9, a.step)
    ys = np.arange(-1.0, 1.0 + 1e-9, a.step)
    grid = [(x, y) for x in xs for y in ys]
    # across the shadow board's shadow at the marker: the marker's centre and 10 cm steps to its left
    probe = [(-0.1, y) for y in (-0.2, -0.1, 0.0, 0.1, 0.2, 0.3, 0.4)]
    for name in ("table1_indoor", "table1_open"):
        scene = load_scene(ROOT / "scenes" / f"{name}.toml")
        t0 = time.perf_counter()
        E_all = None
        for depth in (16, scene.render.max_depth):
            E = illuminance_lx(scene, grid, a.spp, depth)
            E_all = E if E_all is None else E_all
            print(f"{name} (max_depth {depth}): task area x {xs[0]:.1f}..{xs[-1]:.1f} m, y {ys[0]:.1f}..{ys[-1]:.1f} m, "
                  f"{len(grid)} meters, {a.spp} spp: E_avg {E.mean():.0f} lx, E_min {E.min():.0f} lx, "
                  f"E_max {E.max():.0f} lx, U0 = E_min/E_avg {E.min() / E.mean():.2f}; at the marker "
                  f"{E[np.argmin([np.hypot(x, y) for x, y in grid])]:.0f} lx")
        if scene.room.enabled:
            est, flux = lumen_method_lx(scene, 1.0)
            print(f"  {len(scene.lighting.panels)} panels x {flux / len(scene.lighting.panels):.0f} lm over "
                  f"{scene.room.size_m[0] * scene.room.size_m[1]:.0f} m^2 = {est:.0f} lm/m^2: the task area's "
                  f"utilisation factor (lumen method) is {E_all.mean() / est:.2f}")
        d = scene.to_dict()
        d["distractors"] = d["distractors"] + [SHADOW_BOARD]
        shaded = scene_from_dict(d, str(scene.source))
        lit = illuminance_lx(scene, probe, a.spp, 16)
        sh = illuminance_lx(shaded, probe, a.spp, 16)
        ratios = sh / lit
        print(f"  shadow board (realism variants.shadow) at x = -0.1 m, y = {[p[1] for p in probe]}: "
              f"E lit {np.round(lit).astype(int).tolist()} lx, shadowed {np.round(sh).astype(int).tolist()} lx, "
              f"ratio {np.round(ratios, 2).tolist()}; darkest {ratios.min():.2f}")
        print(f"  ({time.perf_counter() - t0:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
