"""Render stage: the only code that imports Mitsuba / Dr.Jit. The Tello camera behind the mirror,
path-traced (variant choice, scene building, the distorting thin-lens camera plugin, the
contribution-sampling integrator).

Flat public API (imported on first use, so ``import mirrorbench.render`` loads no Mitsuba)::

    Renderer(scene)                      # .render(T_world_body, T_world_marker, spp, seed) -> linear RGB
    choose_variant() / variant_info() / find_libllvm()
    use_variant_in_thread(v) / set_render_threads(n) / write_exr(rgb, path)
"""

from __future__ import annotations

from mirrorbench.lazy_api import lazy_api

#: The public API: {name: module that defines it}, imported on first use.
_API = {"Renderer": "mirrorbench.render.renderer",
        "choose_variant": "mirrorbench.render.variant",
        "variant_info": "mirrorbench.render.variant",
        "find_libllvm": "mirrorbench.render.variant",
        "use_variant_in_thread": "mirrorbench.render.variant",
        "set_render_threads": "mirrorbench.render.variant",
        "write_exr": "mirrorbench.render.variant"}

__all__, __getattr__, __dir__ = lazy_api(__name__, _API)
