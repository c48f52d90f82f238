"""Light sampling of the NEE path tracer and the renderer's crop windows.

Independent references: Mitsuba's own ``path`` integrator (same scene, same depth), a numerical
quadrature of a rectangle's solid angle, and the full frame's pixels for a crop window.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mirrorbench.config.scene import load_scene
from mirrorbench.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
ROOM = ROOT / "scenes" / "table1_indoor.toml"
TINY = ["camera.scale=0.1", "rig.distance_m=3.0"]


# --------------------------------------------------------------------------- light selection
def test_light_probabilities_sum_to_one_and_favour_the_near_panel():
    from mirrorbench.render.integrator import DEFENSIVE, light_probabilities, light_set

    scene = load_scene(ROOM)
    lights = light_set(scene)
    assert lights.count == 10  # ten panels, no ambient in the room
    under = np.array(scene.lighting.panels[4].position_m) * [1, 1, 0]  # floor point below panel 4
    pts = np.array([under, [0.0, 0.0, 0.0], [-4.0, 2.0, 1.0]])
    normals = np.array([[0, 0, 1.0], [0, 0, 1.0], [0, -1.0, 0]])
    p = light_probabilities(lights, pts, normals)
    assert np.allclose(p.sum(axis=1), 1.0)
    assert (p >= DEFENSIVE / lights.count - 1e-12).all()
    assert p[0].argmax() == 4
    # Above the panels (the ceiling) no panel contributes: uniform selection.
    top = light_probabilities(lights, [[0.0, 0.0, 2.8]], [[0, 0, -1.0]])
    assert np.allclose(top, 1.0 / lights.count)


def test_panel_samples_are_uniform_in_solid_angle():
    """The sampled points lie on the panel, the returned solid angle equals a quadrature, and
    E[omega r^2 / cos] over the samples is the panel's area (density = cos / (r^2 omega))."""
    from mirrorbench.render.variant import choose_variant

    choose_variant()
    import mitsuba as mi

    from mirrorbench.render.integrator import _sample_panel

    rng = np.random.default_rng(0)
    n = 200_000
    c, h = np.array([0.6, 1.25, 2.79]), 0.3
    for p in ([0.0, 0.0, 0.0], [-4.9, 2.4, 2.5], [0.5, 1.2, 2.6]):
        u = mi.Point2f(rng.random(n).astype(np.float32), rng.random(n).astype(np.float32))
        y, omega = _sample_panel(mi.Point3f(*map(float, p)), mi.Float(c[0]), mi.Float(c[1]), mi.Float(c[2]),
                                 mi.Float(h), mi.Float(h), u)
        y, omega = np.array(y).reshape(3, -1).T, np.array(omega)
        g = (np.arange(600) + 0.5) / 600
        X, Y = np.meshgrid(c[0] + (2 * g - 1) * h, c[1] + (2 * g - 1) * h)
        dz = c[2] - p[2]
        r = np.sqrt((X - p[0]) ** 2 + (Y - p[1]) ** 2 + dz**2)
        omega_q = (dz / r**3).sum() * (2 * h / 600) ** 2
        # float32: the angles' sum cancels to the solid angle (4e-4 relative at 6e-4 sr, grazing)
        assert omega[0] == pytest.approx(omega_q, rel=1e-3)
        assert (np.abs(y[:, :2] - c[:2]) <= h + 1e-5).all() and np.allclose(y[:, 2], c[2])
        w = y - p
        r2 = (w**2).sum(axis=1)
        area = np.mean(omega * r2 / (dz / np.sqrt(r2)))
        assert area == pytest.approx(4 * h * h, rel=0.01)


# --------------------------------------------------------------------------- unbiased vs Mitsuba
@pytest.mark.render
def test_nee_integrator_matches_mitsuba_path():
    """Same scene, same depth: the NEE path tracer's image mean equals Mitsuba's path tracer's
    within their noise, region by region (a 4 x 4 grid of blocks), in the room and the open scene."""
    from mirrorbench.render.renderer import Renderer

    for path in (ROOM, ROOT / "scenes" / "table1_open.toml"):
        means = {}
        for integ in ("nee", "path"):
            s = load_scene(path, TINY + [f"render.integrator={integ}"])
            with Renderer(s) as r:
                assert r.integrator_name == integ
                imgs = np.stack([r.render(s.T_world_body(), spp=256, seed=k) for k in (1, 2)]).astype(float)
            h, w = imgs.shape[1:3]
            blocks = imgs[:, : h // 4 * 4, : w // 4 * 4].reshape(2, 4, h // 4, 4, w // 4, 3).mean(axis=(2, 4, 5))
            means[integ] = (blocks.mean(axis=0), np.abs(blocks[0] - blocks[1]) / 2)
        (a, ea), (b, eb) = means["nee"], means["path"]
        lit = a > 0.2 * a.max()
        assert np.all(np.abs(a - b)[lit] <= 4 * np.hypot(ea, eb)[lit] + 0.01 * b[lit]), path.name
        assert a.mean() == pytest.approx(b.mean(), rel=0.01)


@pytest.mark.render
def test_nee_has_less_noise_than_path_at_equal_spp():
    from mirrorbench.render.renderer import Renderer

    noise = {}
    for integ in ("nee", "path"):
        s = load_scene(ROOM, TINY + [f"render.integrator={integ}", "render.sampler=independent"])
        with Renderer(s) as r:
            a, b = (r.render(s.T_world_body(), spp=16, seed=k).astype(float) for k in (1, 2))
        noise[integ] = np.sqrt(np.mean((a - b) ** 2)) / np.mean(a + b)
    assert noise["nee"] < 0.5 * noise["path"]


# --------------------------------------------------------------------------- crop windows
@pytest.mark.render
def test_crop_has_the_full_frames_expected_pixels():
    """A crop window's pixels are the full frame's (same expectation, not the same noise): the
    crop differs from a full render over the window by no more than two full renders differ."""
    from mirrorbench.render.renderer import Renderer

    s = load_scene(ROOM, ["camera.scale=0.25", "rig.distance_m=3.0"])
    with Renderer(s) as r:
        T = s.T_world_body()
        full1 = r.render(T, spp=64, seed=1).astype(float)
        full2 = r.render(T, spp=64, seed=2).astype(float)
        x0, y0, w, h = 90, 130, 50, 30  # around the marker (edges: a 1-px shift would show)
        crop = r.render(T, spp=64, seed=3, crop=(x0, y0, w, h)).astype(float)
        assert crop.shape == (h, w, 3)
        win1, win2 = full1[y0:y0 + h, x0:x0 + w], full2[y0:y0 + h, x0:x0 + w]
        rms_seeds = np.sqrt(np.mean((win1 - win2) ** 2))
        rms_crop = np.sqrt(np.mean((crop - win1) ** 2))
        assert rms_crop < 1.3 * rms_seeds
        shifted = np.sqrt(np.mean((crop[:, 1:] - win1[:, :-1]) ** 2))
        assert shifted > 2 * rms_seeds  # the test can see a one-pixel shift
        assert abs(crop.mean() - win1.mean()) < 4 * rms_seeds / np.sqrt(crop.size) + 1e-6
        # the full frame after a crop is the full frame again, bit for bit
        assert np.array_equal(r.render(T, spp=64, seed=1).astype(float), full1)
        for bad in [(-1, 0, 4, 4), (0, 0, 0, 4), (230, 0, 20, 4), (0, 0, 4.5, 4), (1, 2, 3)]:
            with pytest.raises(InputError, match="crop"):
                r.render(T, spp=1, crop=bad)
