"""Linear renders kept on disk, so scenes that differ only after the render share its frames.

The sensor/ISP, the video link and the detectors act on the linear render; a study that varies only
them (stage ablations, the calibrated stream against the old one, a Table 1 point that another study
also renders) needs each frame rendered once. :class:`LinearFrameStore` wraps a
:class:`~mirrorbench.render.renderer.Renderer`: a full-frame or window render is looked up by the
SHA-256 of everything it depends on -- the scene the renderer was BUILT from (less what is a
per-frame input), the poses, spp, seed, light scale, plane poses, crop, and the rendering source
(:func:`~mirrorbench.dataset.provenance.dataset_code_hash`) -- and stored as float32 ``.npy`` under
``root/<2 hex>/<key>.npy`` (written to a temporary name and moved into place). The renderer is
deterministic for the same arguments, so a hit is byte for byte the frame a render returns.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from mirrorbench.atomic_io import atomic_write


def _baked_scene(scene) -> dict:
    """The part of ``scene`` a render depends on beyond its per-frame arguments."""
    d = scene.to_dict()
    for k in ("rig", "motion", "name", "description", "sensor", "video"):
        d.pop(k, None)
    d["render"] = {k: v for k, v in d.get("render", {}).items() if k not in ("spp", "seed", "frames", "exr")}
    return d


class LinearFrameStore:
    """A renderer-like: ``render(...)`` as :meth:`Renderer.render`, served from ``root`` when stored.

    ``hits`` / ``misses`` count the renders served from disk and rendered."""

    def __init__(self, renderer, root, extra_key: str = ""):
        from mirrorbench.dataset.provenance import dataset_code_hash

        self._r = renderer
        self.root = Path(root)
        # extra_key: what else the renderer was built with (textured planes are not in the scene)
        self._base = json.dumps([_baked_scene(renderer.scene_config), dataset_code_hash(), extra_key],
                                sort_keys=True, default=str)
        self.hits = self.misses = 0

    def __getattr__(self, name):
        return getattr(self._r, name)

    def key(self, T_world_body, T_world_marker, spp, seed, plane_poses, light_scale, crop) -> str:
        h = hashlib.sha256(self._base.encode())
        for a in (T_world_body, T_world_marker):
            h.update(b"-" if a is None else np.ascontiguousarray(np.asarray(a, dtype=float)).tobytes())
        h.update(json.dumps([None if spp is None else int(spp), int(seed),
                             None if light_scale is None else float(light_scale),
                             None if crop is None else [int(c) for c in crop]]).encode())
        for name in sorted(plane_poses or {}):
            h.update(name.encode() + np.ascontiguousarray(np.asarray(plane_poses[name], dtype=float)).tobytes())
        return h.hexdigest()

    def render(self, T_world_body, T_world_marker=None, spp=None, seed: int = 0, plane_poses=None,
               light_scale=None, crop=None) -> np.ndarray:
        spp_eff = self._r.default_spp if spp is None else spp
        k = self.key(T_world_body, T_world_marker, spp_eff, seed, plane_poses, light_scale, crop)
        path = self.root / k[:2] / f"{k}.npy"
        if path.is_file():
            try:
                img = np.load(path)
                self.hits += 1
                return img
            except (OSError, ValueError):  # a damaged file: render it again
                pass
        extra = {n: v for n, v in (("plane_poses", plane_poses), ("light_scale", light_scale), ("crop", crop))
                 if v is not None}
        img = np.asarray(self._r.render(T_world_body, T_world_marker, spp=spp, seed=seed, **extra), dtype=np.float32)
        self.misses += 1
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, lambda tmp: np.save(tmp, img), ".npy")
        return img

    def close(self) -> None:
        if hasattr(self._r, "close"):
            self._r.close()
