"""The linear frame store: a stored frame is byte for byte the render it stands for; scenes that
differ only after the render share it; anything the render depends on misses."""

from pathlib import Path

import numpy as np
import pytest

from mirrorbench.config import load_scene

ROOT = Path(__file__).resolve().parents[1]


def _scene(*over):
    return load_scene(ROOT / "scenes/table1_indoor.toml", ["camera.scale=0.1", "rig.distance_m=3.0", *over])


def test_the_store_key_ignores_post_render_settings_only():
    from mirrorbench.dataset.frame_store import _baked_scene
    from mirrorbench.dataset.sources import render_signature

    a, b = _scene(), _scene("sensor.enabled=true", 'video.codec="h264"', "sensor.isp.black_offset=0.02")
    assert _baked_scene(a) == _baked_scene(b) and render_signature(a) == render_signature(b)
    for over in ("render.sampler=\"independent\"", "render.max_depth=3", "floor.roughness=0.5", "mirror.tilt_deg=31"):
        c = _scene(over)
        assert _baked_scene(c) != _baked_scene(a), over
        assert render_signature(c) != render_signature(a), over


@pytest.mark.render
def test_a_stored_frame_is_the_render(tmp_path):
    from mirrorbench.dataset.frame_store import LinearFrameStore
    from mirrorbench.render.renderer import Renderer

    s = _scene()
    r = Renderer(s)
    direct = r.render(s.T_world_body(), spp=4, seed=3)
    store = LinearFrameStore(r, tmp_path)
    first = store.render(s.T_world_body(), spp=4, seed=3)
    again = store.render(s.T_world_body(), spp=4, seed=3)
    assert (store.misses, store.hits) == (1, 1)
    assert first.dtype == np.float32 and np.array_equal(first, direct) and np.array_equal(again, direct)
    store.render(s.T_world_body(), spp=4, seed=4)                     # another seed: a miss
    T = s.T_world_body().copy()
    T[0, 3] += 1e-3
    store.render(T, spp=4, seed=3)                                      # another pose: a miss
    store.render(s.T_world_body(), spp=4, seed=3, crop=(10, 10, 20, 20))  # a window: a miss
    assert (store.misses, store.hits) == (4, 1)
    assert len(list(tmp_path.rglob("*.npy"))) == 4 and not list(tmp_path.rglob("*.tmp-*"))
