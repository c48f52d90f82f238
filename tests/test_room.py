"""The office room: closed walls and ceiling facing in, everything of the scene inside it, and the
open-floor variant kept as ``scenes/table1_open.toml``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mirrorbench.config.scene import load_scene
from mirrorbench.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
ROOM = ROOT / "scenes" / "table1_indoor.toml"


def test_table1_scene_is_the_room_and_the_open_scene_is_kept():
    room, open_ = load_scene(ROOM), load_scene(ROOT / "scenes" / "table1_open.toml")
    assert room.room.enabled and not open_.room.enabled
    assert 0.7 <= room.room.ceiling_reflectance <= 0.9 and 0.5 <= room.room.wall_reflectance <= 0.8
    assert room.lighting.ambient == 0 and len(room.lighting.panels) >= 8
    assert room.floor.roughness == 1.0  # carpet: Lambertian (its albedo is its colour)
    # the rig, the marker and the distractors are the Table 1 ones in both
    for part in ("rig", "marker", "mount", "mirror", "distractors"):
        assert getattr(room, part) == getattr(open_, part), part


@pytest.mark.parametrize("override, field", [
    ("rig.distance_m=6.0", "rig.distance_m"),
    ("lighting.panels.0.position_m=[0.0, 0.0, 2.9]", "lighting.panels[0].position_m"),
])
def test_things_outside_the_room_are_refused(override, field):
    with pytest.raises(ConfigError) as e:
        load_scene(ROOM, [override])
    assert field in str(e.value) and "inside the room" in str(e.value)


@pytest.mark.render
def test_walls_and_ceiling_close_the_room_and_face_in():
    """Rays from the room's centre hit a wall or the ceiling in every upward or horizontal
    direction, at the documented distance, with the surface normal facing the ray's origin."""
    from mirrorbench.render.renderer import Renderer
    from mirrorbench.sensor.noise_budget import room_bounds

    scene = load_scene(ROOM, ["camera.scale=0.05"])
    with Renderer(scene) as r:
        mi, dr = r._mi, r._dr
        (x0, x1), (y0, y1) = room_bounds(scene.room)
        o = np.array([(x0 + x1) / 2, (y0 + y1) / 2 - 0.3, 1.2])
        rng = np.random.default_rng(0)
        d = rng.normal(size=(2000, 3))
        d[:, 2] = np.abs(d[:, 2])
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        ray = mi.Ray3f(mi.Point3f(*[mi.Float(np.full(len(d), v, np.float32)) for v in o]),
                       mi.Vector3f(*[mi.Float(d[:, i].astype(np.float32)) for i in range(3)]))
        si = r._scene.ray_intersect(ray)
        valid = np.array(si.is_valid())
        t = np.array(si.t)
        n = np.array(si.n).reshape(3, -1).T
    assert valid.all()
    # the box's distance along each ray, to the walls and the ceiling
    with np.errstate(divide="ignore"):
        tx = np.where(d[:, 0] > 0, (x1 - o[0]) / d[:, 0], (x0 - o[0]) / d[:, 0])
        ty = np.where(d[:, 1] > 0, (y1 - o[1]) / d[:, 1], (y0 - o[1]) / d[:, 1])
        tz = np.where(d[:, 2] > 0, (scene.room.height_m - o[2]) / d[:, 2], np.inf)
    t_box = np.minimum(np.minimum(tx, ty), tz)
    free = t >= t_box - 1e-3  # rays not stopped earlier by a panel or the desk
    assert free.mean() > 0.9
    assert np.allclose(t[free], t_box[free], rtol=1e-4, atol=1e-4)
    assert ((n * d).sum(axis=1)[free] < 0).all()  # normals face the inside
