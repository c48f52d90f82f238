"""Same config + seed => the same image, also across processes (Mitsuba orders shapes differently
from one scene load to the next; the renderer must not let that change the noise)."""

import subprocess
import sys

import pytest

SCRIPT = r"""
from mirrorbench.render.variant import choose_variant
choose_variant(quiet=True)
import hashlib
from mirrorbench.config import load_scene
from mirrorbench.render.renderer import Renderer
s = load_scene('scenes/table1_indoor.toml', ['camera.scale=0.1', 'rig.distance_m=1.0'])
img = Renderer(s).render(s.T_world_body(), spp=2, seed=7)
print(hashlib.sha256(img.tobytes()).hexdigest())
"""


@pytest.mark.render
def test_same_seed_same_image_across_processes():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    hashes = set()
    for _ in range(3):
        out = subprocess.run([sys.executable, "-c", SCRIPT], cwd=root, capture_output=True, text=True, check=True)
        hashes.add(out.stdout.strip().splitlines()[-1])
    assert len(hashes) == 1


THREADS = r"""
import hashlib, sys
from mirrorbench.render.variant import choose_variant
choose_variant(quiet=True)
import drjit as dr
dr.set_thread_count(int(sys.argv[1]))
from mirrorbench.config import load_scene
from mirrorbench.render.renderer import Renderer
s = load_scene('scenes/table1_indoor.toml', ['camera.scale=0.1', 'rig.distance_m=3.0'])
r = Renderer(s)
print(r.stats['sampler'], hashlib.sha256(r.render(s.T_world_body(), spp=16, seed=7).tobytes()).hexdigest())
"""


@pytest.mark.render
def test_default_sampler_at_a_safe_spp_is_independent_of_the_thread_count():
    from pathlib import Path

    from mirrorbench.render.renderer import thread_safe_spp

    root = Path(__file__).resolve().parents[1]
    outs = {subprocess.run([sys.executable, "-c", THREADS, str(t)], cwd=root, capture_output=True, text=True,
                           check=True).stdout.strip().splitlines()[-1] for t in (1, 2)}
    assert len(outs) == 1
    sampler = outs.pop().split()[0]
    assert sampler == "multijitter" and thread_safe_spp(sampler, 16) and thread_safe_spp(sampler, 64)
    assert not thread_safe_spp(sampler, 32) and thread_safe_spp("independent", 32)
