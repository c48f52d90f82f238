"""Russian roulette settings of the path integrator (scene_builder.RR_DEPTH): unbiased, glass-aware."""

import numpy as np
import pytest

from mirrorbench.config.scene import load_scene, scene_from_dict
from mirrorbench.errors import InputError
from mirrorbench.optics import camera_model, camera_mount, mirror_model


def _spec(scene):
    from mirrorbench.render import scene_builder
    from mirrorbench.render.variant import choose_variant

    choose_variant()
    cam = camera_model(scene)
    geom = mirror_model(scene).geometry(camera_mount(scene))
    sd = {"type": "perspective"}
    return scene_builder.build_scene_dict(scene, cam, geom, np.eye(4), scene.T_world_marker(), sd)


def test_glass_mirror_defers_roulette_by_its_extra_specular_vertices():
    from mirrorbench.render.scene_builder import RR_DEPTH

    al = _spec(scene_from_dict({"mirror": {"surface": "aluminium"}}))
    glass = _spec(scene_from_dict({"mirror": {"surface": "glass", "glass_thickness_m": 0.001}}))
    assert al.mi_dict["integrator"]["rr_depth"] == RR_DEPTH
    # camera -> glass -> silver -> glass -> floor: two more vertices before the first diffuse one
    assert glass.mi_dict["integrator"]["rr_depth"] == RR_DEPTH + 2
    assert glass.mi_dict["integrator"]["max_depth"] >= 6


@pytest.mark.render
def test_roulette_leaves_the_expected_image_unchanged():
    """rr_depth 3 vs 5 (= no roulette at max_depth 4): same image up to noise, in both views."""
    from mirrorbench.render.renderer import Renderer

    sc = load_scene("scenes/table1_indoor.toml", ["camera.scale=0.25"])
    ours = Renderer(sc)
    ref = Renderer(sc, integrator_overrides={"rr_depth": 5})
    with pytest.raises(InputError):
        Renderer(sc, integrator_overrides={"type": "direct"})
    T = ours.T_world_body0
    a = ours.render(T, spp=128, seed=1)
    b = ref.render(T, spp=128, seed=2)
    b2 = ref.render(T, spp=128, seed=3)
    mask = ours.mirror_geometry.mirror_mask(ours.camera)
    for region in (mask, ~mask):
        m_a, m_b = a[region].mean(), b[region].mean()
        assert abs(m_a - m_b) < 0.01 * m_b, (m_a, m_b)
    # per-pixel noise no larger than the reference's own seed-to-seed difference (+3 %; rr_depth 1 gives +6 %)
    ratio = np.abs(a - b).mean() / np.abs(b2 - b).mean()
    print(f"noise ratio {ratio:.4f}")
    assert ratio < 1.03, ratio
    ours.close()
    ref.close()
