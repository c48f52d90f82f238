"""Paired high-spp reference frames for the spp-convergence study.

A full 960x720 frame at 1024 samples per pixel costs minutes on a 2-core CPU, so the reference of a
frame renders only the marker's windows (one per view that sees the printed sheet, plus a margin)
at the reference spp and composites them into the frame rendered at the default spp with the
same pose and seed. The composite then goes through the same sensor/ISP/H.264 pipeline and the
same detectors as the default frame, so a default/reference pair differs only in the render noise
on and around the marker.

Why compositing is enough: every pixel a detector's decision on the marker depends on locally
lies in the window -- the printed sheet (marker + quiet zone) and a margin (``margin_px``, default
16 px) that covers OpenCV ArUco's largest adaptive-threshold window (23 px, half-width 11 px) and
the corner refinement windows. What lies outside is the same default-spp render in both frames.
Global statistics (CRA's Otsu threshold over the whole frame, the auto-exposure meter) still see
the default-spp noise outside the window in both frames; that noise is zero-mean, so their
expected values are those of the reference.

Frames: camera OpenCV, pixels of the rendered image (``Renderer.camera``); windows are
``(x0, y0, w, h)`` with integer pixel bounds clipped to the image.
"""

from __future__ import annotations

import numpy as np

from mirrorbench.dataset.sources import RendererCache
from mirrorbench.errors import InputError
from mirrorbench.markers import marker_model
from mirrorbench.optics import camera_mount, mirror_model

#: Window margin around the printed sheet, pixels (see the module docstring).
DEFAULT_MARGIN_PX = 16
#: Offset of the reference windows' render seeds from the frame's seed (independent samples).
REFERENCE_SEED_OFFSET = 0x5EED


def marker_windows(camera, geometry, T_cam_marker, sheet_side_m: float, margin_px: float = DEFAULT_MARGIN_PX,
                   samples_per_edge: int = 16) -> dict:
    """Pixel windows ``{view: (x0, y0, w, h)}`` covering the printed sheet (side ``sheet_side_m``,
    quiet zone included) in each view that sees part of it, grown by ``margin_px`` and clipped
    to the image. ``T_cam_marker``: marker -> camera (OpenCV), 4x4; ``geometry``: the mirror's
    :class:`~mirrorbench.optics.mirror.MirrorGeometry`. A view that sees none of it is absent."""
    from mirrorbench.optics.coverage import marker_boundary_cam
    from mirrorbench.optics.mirror import points_in_views

    P = marker_boundary_cam(np.asarray(T_cam_marker, float), float(sheet_side_m), samples_per_edge)
    with np.errstate(invalid="ignore", divide="ignore"):
        views = points_in_views(camera, geometry, P)
    out = {}
    for view, v in views.items():
        ok = v["visible"]
        if not ok.any():
            continue
        # the whole projected outline, not only its visible points: a partly visible sheet's
        # window still reaches the image edge
        uv = v["px"][np.isfinite(v["px"]).all(axis=1)]
        x0 = max(0, int(np.floor(uv[:, 0].min() - margin_px)))
        y0 = max(0, int(np.floor(uv[:, 1].min() - margin_px)))
        x1 = min(camera.width, int(np.ceil(uv[:, 0].max() + margin_px)) + 1)
        y1 = min(camera.height, int(np.ceil(uv[:, 1].max() + margin_px)) + 1)
        if x1 > x0 and y1 > y0:
            out[view] = (x0, y0, x1 - x0, y1 - y0)
    return out


class ReferenceCropRenderer:
    """Wraps a ``Renderer``: ``render()`` returns the frame at the requested (default) spp with the
    marker's windows replaced by renders of the same windows at ``reference_spp`` (same pose,
    independent seed). Everything else passes through, so ``render_dataset`` /
    ``render_realistic_dataset`` take it in place of the renderer. The wrapped renderer must accept
    ``render(..., crop=(x0, y0, w, h))`` returning that window (same expected values as the full
    frame). ``windows`` records, per call, the windows used (for the dataset's report)."""

    def __init__(self, renderer, scene, reference_spp: int, margin_px: float = DEFAULT_MARGIN_PX):
        sensor = getattr(scene, "sensor", None)
        if sensor is not None and sensor.blur.enabled:
            raise InputError(f"{scene.source}: a paired reference frame needs sensor.blur.enabled = false "
                             "(the sub-frames of a blurred exposure have no reference windows)")
        if int(reference_spp) < 1:
            raise InputError(f"reference spp must be >= 1, got {reference_spp}")
        self._r = renderer
        self.reference_spp = int(reference_spp)
        self.margin_px = float(margin_px)
        self.geometry = mirror_model(scene).geometry(camera_mount(scene))
        self.T_body_cam = camera_mount(scene).T_body_cam
        self.sheet_side_m = marker_model(scene).sheet_side_m
        self.T_world_marker_default = scene.T_world_marker()
        self.windows = []

    def __getattr__(self, name):
        return getattr(self._r, name)

    def render(self, T_world_body, T_world_marker=None, spp=None, seed: int = 0, **kwargs):
        from mirrorbench.transforms import inv_T

        img = np.array(self._r.render(T_world_body, T_world_marker, spp=spp, seed=seed, **kwargs), copy=True)
        T_wm = self.T_world_marker_default if T_world_marker is None else np.asarray(T_world_marker, float)
        T_cam_marker = inv_T(np.asarray(T_world_body, float) @ self.T_body_cam) @ T_wm
        win = marker_windows(self.camera, self.geometry, T_cam_marker, self.sheet_side_m, self.margin_px)
        for k, (view, (x0, y0, w, h)) in enumerate(sorted(win.items())):
            try:
                crop = self._r.render(T_world_body, T_world_marker, spp=self.reference_spp,
                                      seed=int(seed) + REFERENCE_SEED_OFFSET + k, crop=(x0, y0, w, h), **kwargs)
            except TypeError as e:
                if "crop" not in str(e):
                    raise
                raise InputError("this renderer cannot render a window (Renderer.render(..., crop=(x0, y0, w, h))); "
                                 "the paired reference frames need it") from None
            crop = np.asarray(crop)
            if crop.shape[:2] != (h, w):
                raise InputError(f"renderer returned a {crop.shape[1]}x{crop.shape[0]} crop for a {w}x{h} window")
            img[y0:y0 + h, x0:x0 + w] = crop
        self.windows.append(win)
        return img

    def close(self) -> None:
        if hasattr(self._r, "close"):
            self._r.close()


class FrameMemo:
    """Wraps a renderer and remembers its last ``capacity`` full-frame renders by their arguments.

    A paired reference dataset has the same poses, seeds and spp as its default dataset and is
    rendered right after it, so its full frames (before the windows go in) are the default
    dataset's frames: with the memo they are taken from memory instead of rendered a second time
    (a third of the study's render time). The renderer is deterministic for the same arguments in
    one process, so a hit is the frame a render would return; each call gets its own copy. Window
    renders (``crop``) always render. ``hits`` counts the frames served from memory."""

    def __init__(self, renderer, capacity: int):
        from collections import OrderedDict

        self._r = renderer
        self.capacity = max(0, int(capacity))
        self._memo = OrderedDict()
        self.hits = 0

    def __getattr__(self, name):
        return getattr(self._r, name)

    def render(self, T_world_body, T_world_marker=None, spp=None, seed: int = 0, plane_poses=None,
               light_scale=None, crop=None):
        extra = {k: v for k, v in (("plane_poses", plane_poses), ("light_scale", light_scale), ("crop", crop))
                 if v is not None}   # only what was given: renderer-likes need not take them all
        if crop is not None or self.capacity == 0:
            return self._r.render(T_world_body, T_world_marker, spp=spp, seed=seed, **extra)
        key = (np.asarray(T_world_body, float).tobytes(),
               None if T_world_marker is None else np.asarray(T_world_marker, float).tobytes(),
               spp, int(seed), light_scale,
               None if plane_poses is None else tuple(sorted((k, np.asarray(v, float).tobytes())
                                                              for k, v in plane_poses.items())))
        img = self._memo.get(key)
        if img is None:
            img = np.asarray(self._r.render(T_world_body, T_world_marker, spp=spp, seed=seed, **extra))
            self._memo[key] = img
            while len(self._memo) > self.capacity:
                self._memo.popitem(last=False)
        else:
            self.hits += 1
            self._memo.move_to_end(key)
        return img.copy()

    def close(self) -> None:
        """Forget the frames (the wrapped renderer belongs to whoever made it)."""
        self._memo.clear()


class FrameMemoPool(RendererCache):
    """:class:`~mirrorbench.dataset.sources.RendererCache` whose renderer remembers its last
    ``capacity`` full frames (:class:`FrameMemo`): for experiments with paired reference points."""

    def __init__(self, capacity: int, frame_store=None):
        super().__init__(frame_store)
        self.capacity = int(capacity)
        self._memo = None

    def get(self, scene):
        renderer = super().get(scene)
        if self._memo is None or self._memo._r is not renderer:
            self._memo = FrameMemo(renderer, self.capacity)
        return self._memo

    def close(self):
        if self._memo is not None:
            self._memo.close()
        self._memo = None
        super().close()
