"""Optics the renderer must reproduce: the thin-lens defocus of the mirror edge (the split between
the views) and the second-surface glass mirror's ghost reflection."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from mirrorbench.config.scene import scene_from_dict
from mirrorbench.errors import InputError
from mirrorbench.optics.mirror import points_in_views
from mirrorbench.transforms import apply_T, make_T, reflection_T
from mirrorbench.optics import camera_model, camera_mount, mirror_model

sys.path.insert(0, str(Path(__file__).parent))
from test_render_groundtruth import pose_cam  # noqa: E402

pytestmark = pytest.mark.render


def dark_scene(camera, mirror=None):
    return scene_from_dict({
        "camera": camera, "mirror": mirror or {},
        "rig": {"height_m": 1.5, "distance_m": 3.0},
        "floor": {"texture": "none", "roughness": 1.0, "color": [0.0, 0.0, 0.0]},
        "lighting": {"kind": "indoor", "ambient": 1.0, "panels": []},
        "render": {"spp": 64, "max_depth": 3},
    })


def disk_edge_width(diameter, lo=0.1, hi=0.9, n=400_000, seed=0):
    """10-90 % width of the edge-spread function of a uniform disk (Monte Carlo, independent of
    the renderer): the fraction of the disk left of x runs from 0 to 1 over [-D/2, D/2]."""
    rng = np.random.default_rng(seed)
    r = np.sqrt(rng.uniform(size=n)) * diameter / 2
    x = r * np.cos(rng.uniform(0, 2 * np.pi, size=n))
    return float(np.quantile(x, hi) - np.quantile(x, lo))


def edge_profile(scene):
    """Rows of the centre column normalised 1 (mirror view: a white sheet) .. 0 (forward: black)."""
    from mirrorbench.render.renderer import Renderer

    T_body = scene.T_world_body()
    lens = (T_body @ camera_mount(scene).T_body_cam)[:3, 3]
    sheet = {"name": "w", "image": np.full((4, 4), 255, np.uint8), "size_m": (2.0, 2.0),
             "T_world_plane": make_T(np.eye(3), [lens[0] + 0.8, lens[1], 0.001])}
    r = Renderer(scene, textured_planes=[sheet])
    img = r.render(T_body, spp=64)
    r.close()
    cam = r.camera
    c = int(round(cam.cx))
    prof = img[:, c - 8:c + 9, 1].mean(axis=1).astype(float)
    geom = mirror_model(scene).geometry(camera_mount(scene))
    split = float(geom.split_rows(cam)[c])
    top, bottom = np.median(prof[:int(split) - 30]), np.median(prof[int(split) + 30:])
    assert top > 0.3 and bottom < 0.02  # white sheet above, black floor below
    return (prof - bottom) / (top - bottom), split, geom.edge_blur_px(cam)


def crossing(p, level):
    """Fractional row where the (decreasing) profile first drops below ``level``."""
    i = int(np.argmax(p < level))
    return i - 1 + (p[i - 1] - level) / (p[i - 1] - p[i])


def test_split_is_sharp_with_a_pinhole_and_defocused_with_the_thin_lens():
    p0, split, blur0 = edge_profile(dark_scene({"scale": 0.25, "aperture_radius_m": 0.0}))
    assert blur0 == 0.0
    assert abs(crossing(p0, 0.5) - split) < 1.0
    assert crossing(p0, 0.1) - crossing(p0, 0.9) < 2.0

    p1, split1, blur = edge_profile(dark_scene({"scale": 0.25}))  # Tello thin lens, focus 1.45 m
    assert blur > 20  # the edge is ~1 cm from the lens: strongly defocused
    width = crossing(p1, 0.1) - crossing(p1, 0.9)
    expected = disk_edge_width(blur)
    assert 0.75 * expected < width < 1.25 * expected, (width, expected, blur)
    assert abs(crossing(p1, 0.5) - split1) < 0.15 * blur


def test_glass_mirror_shows_a_ghost_from_its_front_face():
    """A small bright bar seen in the top view: aluminium gives one image at the ground truth; glass
    gives the main image (within 2 px) plus a faint ghost where the front face's reflection
    puts it (the Fresnel reflectance of glass, a few per cent)."""
    from mirrorbench.render.renderer import Renderer

    t, ior = 0.002, 1.5
    bar = np.zeros((90, 90), np.uint8)
    bar[44:46, 40:50] = 255
    rows = {}
    for surface in ("aluminium", "glass"):
        sc = dark_scene({"aperture_radius_m": 0.0}, {"surface": surface, "glass_thickness_m": t, "glass_ior": ior})
        cam, geom = camera_model(sc), mirror_model(sc).geometry(camera_mount(sc))
        T_body = sc.T_world_body()
        T_world_cam = T_body @ camera_mount(sc).T_body_cam
        T_cam_plate = pose_cam(cam, geom, (480, 120), 0.8, np.eye(3), "mirror")
        r = Renderer(sc, textured_planes=[{"name": "d", "image": bar, "size_m": (0.09, 0.09),
                                           "T_world_plane": T_world_cam @ T_cam_plate}])
        img = r.render(T_body, spp=128)[..., 1]
        r.close()
        P = T_cam_plate[:3, 3]
        gt = points_in_views(cam, geom, P[None])["mirror"]["px"][0]
        front = reflection_T(geom.normal_cam, geom.offset_m + t / ior)  # the glass front face's plane
        ghost = cam.project(apply_T(front, P)[None])[0]
        u = int(round(gt[0]))
        rows[surface] = (img[:, u - 3:u + 4].max(axis=1), gt[1], ghost[1])
    col_al, gt_v, _ = rows["aluminium"]
    col_gl, _, ghost_v = rows["glass"]
    v = np.arange(len(col_al))
    near = slice(int(gt_v) - 12, int(gt_v) + 13)
    c_al = (col_al[near] * v[near]).sum() / col_al[near].sum()
    assert abs(c_al - gt_v) < 0.3
    assert ghost_v - gt_v > 2.0  # the ghost sits below the main image in this geometry
    peak = col_al.max()
    g = int(np.ceil(ghost_v + 0.5))  # the first row past the main image's reach
    assert col_al[g:g + 3].max() < 0.01 * peak  # aluminium: nothing there
    ghost_level = col_gl[g:g + 3].max() / peak
    assert 0.02 < ghost_level < 0.2, ghost_level
    main = col_gl.copy()
    main[g:] = 0
    c_gl = (main[near] * v[near]).sum() / main[near].sum()
    assert abs(c_gl - gt_v) < 2.0


def test_too_thick_glass_is_refused():
    from mirrorbench.render.renderer import Renderer

    sc = dark_scene({"scale": 0.05}, {"surface": "glass", "glass_thickness_m": 0.008})
    with pytest.raises(InputError, match="glass_thickness_m"):
        Renderer(sc)
