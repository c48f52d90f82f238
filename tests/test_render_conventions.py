"""Renderer conventions: OpenCV <-> Mitsuba camera frames, pixel centres, image orientation,
kernel reuse across a sweep, and the scalar_rgb fallback."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from mirrorbench.config.scene import scene_from_dict
from mirrorbench.render.camera_plugin import T_MITSUBA_OPENCV, T_world_cam_from_to_world, to_world_from_T_world_cam
from mirrorbench.transforms import apply_T, make_T, rot_x, rot_y, rot_z
from mirrorbench.optics import camera_mount

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def base_scene(**over):
    d = {
        "camera": {"scale": 0.5, "aperture_radius_m": 0.0},
        "mirror": {"enabled": False},
        "rig": {"height_m": 1.5, "distance_m": 3.0},
        "floor": {"texture": "none", "roughness": 1.0},
        "lighting": {"kind": "indoor", "ambient": 1.0, "panels": []},
        "render": {"spp": 16, "max_depth": 2},
    }
    for k, v in over.items():
        d.setdefault(k, {}).update(v) if isinstance(v, dict) else d.__setitem__(k, v)
    return scene_from_dict(d)


def dot_plane(name, T_world_plane, side=0.12, n=60, dot=12):
    """Black square plate with a white centred square of ``dot``/``n`` of its side."""
    img = np.zeros((n, n), np.uint8)
    a = (n - dot) // 2
    img[a:a + dot, a:a + dot] = 255
    return {"name": name, "image": img, "size_m": (side, side), "T_world_plane": T_world_plane}


def facing_camera(T_world_cam, p_cam):
    """Plane pose (world) centred at camera point ``p_cam``, its face (+z) toward the camera,
    its x along camera x, its y along camera -y (image up)."""
    R_cam_plane = np.diag([1.0, -1.0, -1.0])
    return T_world_cam @ make_T(R_cam_plane, p_cam)


def centroid(img, centre, half=10):
    g = img[..., 1].astype(float)
    u0, v0 = int(round(centre[0])), int(round(centre[1]))
    win = g[v0 - half:v0 + half + 1, u0 - half:u0 + half + 1]
    win = np.clip(win - np.percentile(win, 20), 0, None)
    vs, us = np.mgrid[v0 - half:v0 + half + 1, u0 - half:u0 + half + 1]
    return np.array([(win * us).sum() / win.sum(), (win * vs).sum() / win.sum()])


def test_frame_conversion_is_one_flip():
    """to_world = T_world_cam @ diag(-1,-1,1): Mitsuba local (+x left, +y up, +z fwd) is
    OpenCV (-x, -y, z); round trip exact."""
    rng = np.random.default_rng(1)
    for _ in range(5):
        T = make_T(rot_z(rng.uniform(-3, 3)) @ rot_y(rng.uniform(-1, 1)) @ rot_x(rng.uniform(-3, 3)),
                   rng.normal(size=3))
        tw = to_world_from_T_world_cam(T)
        np.testing.assert_allclose(T_world_cam_from_to_world(tw), T, atol=1e-12)
        # Mitsuba's local +z (view direction) is OpenCV's +z; Mitsuba's +x maps to OpenCV's -x (left).
        np.testing.assert_allclose(tw[:3, 2], T[:3, 2])
        np.testing.assert_allclose(tw[:3, 0], -T[:3, 0])
        np.testing.assert_allclose(tw[:3, 1], -T[:3, 1])
        assert np.linalg.det(tw[:3, :3]) > 0
    assert np.allclose(T_MITSUBA_OPENCV @ T_MITSUBA_OPENCV, np.eye(4))


@pytest.mark.render
def test_principal_point_and_orientation():
    """A small bright square on the optical axis lands on (cx, cy) (not off by 0.5 px); one to the
    camera's right lands at u > cx, one below at v > cy, both where CameraModel.project says."""
    from mirrorbench.render.renderer import Renderer

    sc = base_scene()
    T_body = sc.T_world_body()
    T_world_cam = T_body @ camera_mount(sc).T_body_cam
    targets = {"axis": [0.0, 0.0, 1.0], "right": [0.25, 0.0, 1.0], "below": [0.0, 0.2, 1.0]}
    planes = [dot_plane(k, facing_camera(T_world_cam, p)) for k, p in targets.items()]
    r = Renderer(sc, textured_planes=planes)
    cam = r.camera
    img = r.render(T_body, spp=256, seed=3)
    r.close()
    assert img.shape == (cam.height, cam.width, 3) and img.dtype == np.float32
    got = {k: centroid(img, cam.project(np.array([p]))[0]) for k, p in targets.items()}
    # On the axis: exactly the principal point (distortion vanishes there).
    np.testing.assert_allclose(got["axis"], [cam.cx, cam.cy], atol=0.04)
    assert got["right"][0] > cam.cx + 50 and abs(got["right"][1] - cam.cy) < 3
    assert got["below"][1] > cam.cy + 40 and abs(got["below"][0] - cam.cx) < 3
    for k, p in targets.items():  # through the distortion: where OpenCV projects the centre
        import cv2

        uv_cv, _ = cv2.projectPoints(np.array([p], float), np.zeros(3), np.zeros(3), cam.K, cam.dist_array)
        np.testing.assert_allclose(got[k], uv_cv.reshape(2), atol=0.06, err_msg=k)


@pytest.mark.render
def test_pose_updates_do_not_recompile():
    """A sweep over body, marker and plane poses and light scale compiles kernels only for the
    first frame; the image changes with the pose."""
    from mirrorbench.render.renderer import Renderer

    sc = base_scene(camera={"scale": 0.125}, mirror={"enabled": True})
    T_body = sc.T_world_body()
    plane = dot_plane("p", make_T(np.eye(3), [0.0, 0.0, 0.5]))
    r = Renderer(sc, textured_planes=[plane])
    frames = []
    for i in range(4):
        Tb = T_body.copy()
        Tb[0, 3] += 0.1 * i
        Tm = sc.T_world_marker().copy()
        Tm[1, 3] = 0.05 * i
        frames.append(r.render(Tb, Tm, spp=4, seed=i, plane_poses={"p": make_T(rot_z(0.3 * i), [0, 0.1 * i, 0.5])},
                               light_scale=1.0 + 0.1 * i))
    sub = r.render_subframes([T_body, T_body @ make_T(np.eye(3), [0.01, 0, 0])], spp=4)
    sub2 = r.render_subframes([T_body, T_body @ make_T(np.eye(3), [0.02, 0, 0])], spp=4, seed=1)
    one = r.render(T_body, spp=4, seed=7, light_scale=1.0)
    two = r.render(T_body, spp=4, seed=7, light_scale=2.0)
    stats = dict(r.stats)
    r.close()
    per = stats["compilations_per_render"]
    assert len(per) == 8
    assert per[1:4] == [0, 0, 0], per
    assert per[5:] == [0, 0, 0], per
    assert stats["frames"] == 8
    assert not np.allclose(frames[0], frames[3])
    assert sub.shape == frames[0].shape and np.isfinite(sub).all() and np.isfinite(sub2).all()
    # Every emitter scales: same pose and seed at twice the light gives twice the image.
    np.testing.assert_allclose(two, 2.0 * one, rtol=1e-4, atol=1e-6)


@pytest.mark.render
def test_scalar_variant_fallback_renders():
    """The custom sensor and scene also run on Mitsuba's scalar_rgb variant (tiny frame)."""
    code = textwrap.dedent("""
        import numpy as np
        from mirrorbench.config.scene import load_scene
        from mirrorbench.render.renderer import Renderer
        sc = load_scene('scenes/table1_indoor.toml', ['camera.scale=0.04', 'render.spp=1'])
        r = Renderer(sc)
        img = r.render(sc.T_world_body())
        assert r.variant == 'scalar_rgb', r.variant
        assert img.shape == (r.camera.height, r.camera.width, 3) and np.isfinite(img).all() and img.mean() > 0
        print('OK', img.shape)
    """)
    env = dict(os.environ, MIRRORBENCH_VARIANT="scalar_rgb")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "OK" in out.stdout


@pytest.mark.render
def test_bad_inputs_are_refused_clearly():
    from mirrorbench.errors import InputError
    from mirrorbench.render.renderer import Renderer

    sc = base_scene(camera={"scale": 0.05})
    with pytest.raises(InputError, match="sensor_type"):
        Renderer(sc, sensor_type="fisheye")
    with pytest.raises(InputError, match="name"):
        Renderer(sc, textured_planes=[dot_plane("bad name!", np.eye(4))])
    r = Renderer(sc, textured_planes=[dot_plane("p", np.eye(4))])
    with pytest.raises(InputError, match="T_world_body"):
        r.render(np.eye(3))
    with pytest.raises(InputError, match="unknown textured plane"):
        r.render(sc.T_world_body(), plane_poses={"q": np.eye(4)})
    with pytest.raises(InputError, match="spp"):
        r.render(sc.T_world_body(), spp=0)
    with pytest.raises(InputError, match="at least one"):
        r.render_subframes([])
    r.close()
