"""The sensor/link/motion chain plugged into ``render_dataset`` (tiny renders): all effects off
gives the clean dataset byte for byte; on, it is deterministic and different."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from mirrorbench.config import load_scene
from mirrorbench.dataset import render_realistic_dataset

pytestmark = pytest.mark.render

ROOT = Path(__file__).resolve().parents[1]
TINY = ["camera.scale=0.25", "render.spp=4", "render.frames=3", "rig.distance_m=2.0"]
REAL = ["sensor.enabled=true", "video.codec='h264'", "sensor.blur.enabled=true",
        "sensor.blur.velocity_mps=[0.5, 0.3, 0.0]", "sensor.blur.subframes=4"]


def _images(d):
    return [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in sorted((Path(d) / "images").glob("*.png"))]


@pytest.fixture(scope="module")
def renderer():
    from mirrorbench.render.renderer import Renderer

    r = Renderer(load_scene(ROOT / "scenes" / "table1_indoor.toml", TINY))
    yield r
    r.close()


def test_effects_off_is_the_clean_dataset(tmp_path, renderer):
    from mirrorbench.dataset.writer import render_dataset

    scene = load_scene(ROOT / "scenes" / "table1_indoor.toml", TINY)
    clean = render_dataset(scene, tmp_path / "clean", progress=False, renderer=renderer)
    off = render_realistic_dataset(scene, tmp_path / "off", renderer=renderer, progress=False)
    a, b = _images(clean), _images(off)
    assert len(a) == len(b) == 3 and all(np.array_equal(x, y) for x, y in zip(a, b))


def test_realistic_dataset_is_deterministic_and_differs(tmp_path, renderer):
    scene = load_scene(ROOT / "scenes" / "table1_indoor.toml", TINY + REAL)
    one = _images(render_realistic_dataset(scene, tmp_path / "one", renderer=renderer, progress=False))
    two = _images(render_realistic_dataset(scene, tmp_path / "two", renderer=renderer, progress=False))
    assert len(one) == 3 and all(np.array_equal(x, y) for x, y in zip(one, two))
    clean = _images(render_realistic_dataset(load_scene(ROOT / "scenes" / "table1_indoor.toml", TINY),
                                             tmp_path / "clean", renderer=renderer, progress=False))
    assert all(x.shape == y.shape and not np.array_equal(x, y) for x, y in zip(one, clean))


def test_render_command_goes_through_the_scenes_sensor_video_and_blur(tmp_path, capsys):
    """``mirrorbench render`` writes what the scene describes: with [sensor], [video] and
    [sensor.blur] enabled, the images of render_realistic_dataset, not the clean encoding."""
    from mirrorbench import cli

    sets = [a for kv in TINY + REAL for a in ("--set", kv)]
    out = tmp_path / "cli"
    assert cli.main(["render", str(ROOT / "scenes" / "table1_indoor.toml"), "--out", str(out), "--no-progress",
                     *sets]) == 0
    assert "through sensor + video h264 + motion blur" in capsys.readouterr().out
    scene = load_scene(ROOT / "scenes" / "table1_indoor.toml", TINY + REAL)
    ref = _images(render_realistic_dataset(scene, tmp_path / "ref", progress=False))
    got = _images(out)
    assert len(got) == 3 and all(np.array_equal(x, y) for x, y in zip(got, ref))
    clean = _images(render_realistic_dataset(load_scene(ROOT / "scenes" / "table1_indoor.toml", TINY),
                                             tmp_path / "clean", progress=False))
    assert not any(np.array_equal(x, y) for x, y in zip(got, clean))
