"""Render frames of a scene config with Mitsuba: build the scene once, move things per frame.

Poses are 4x4 numpy arrays: ``T_world_body`` (body FRD -> world), ``T_world_marker`` (marker ->
world), plane poses ``T_world_plane``. The camera is ``T_world_cam = T_world_body @ T_body_cam``
(the scene's mount); the mirror is fixed to the camera. Each frame rewrites ``to_world`` of the
sensor, marker, mirror and planes (and the emitters' scale) through ``mi.traverse`` and renders;
the kernels compiled for the first frame are reused (the poses are opaque Dr.Jit variables).

Images are (H, W, 3) float32 linear RGB at :attr:`Renderer.camera`'s resolution, row 0 at the
top, OpenCV pixel centres.
"""

from __future__ import annotations

import time

import numpy as np

from mirrorbench.errors import InputError
from mirrorbench.render.variant import choose_variant
from mirrorbench.optics import camera_model, camera_mount, mirror_model


class Renderer:
    """Mitsuba renderer for one :class:`~mirrorbench.config.scene.Scene`.

    ``stats``: ``frames`` (images returned), ``renders`` (``mi.render`` calls, sub-frames included),
    ``kernel_launches``, ``kernel_compilations`` (kernels not yet in this process's memory cache,
    i.e. compiled by LLVM or loaded from Dr.Jit's disk cache; ``kernel_disk_loads`` counts the
    latter), ``compilations_per_render`` (per returned frame), ``load_s``, ``last_render_s``.
    Build every Renderer of a process before rendering: creating a Mitsuba scene while another
    is alive makes the live one recompile its kernels once.

    Parameters
    ----------
    scene : Scene
        The scene config (camera, mount, mirror, marker, floor, lighting, distractors, render).
    textured_planes : list of dict, optional
        Extra textured rectangles ``{"name", "image" (uint8 HxW or HxWx3), "size_m": (w, h),
        "T_world_plane": 4x4}`` (plane frame: x right, y up = image top, z out of the face,
        centred); move them with ``render(..., plane_poses={name: T_world_plane})``.
    sensor_type : {"opencv", "perspective"}
        ``"opencv"`` (default): the distorting thin-lens sensor of :mod:`.sensor`.
        ``"perspective"``: Mitsuba's built-in sensor (no distortion; for speed baselines only).
    integrator_overrides : dict, optional
        Entries merged into Mitsuba's ``path`` integrator's dict (e.g. ``{"rr_depth": 5}``); given,
        the renderer uses that integrator instead of the scene's ``render.integrator``.

    The scene's ``render.integrator`` (default ``nee``: :mod:`.integrator`, light sampling by each
    light's expected contribution) and ``render.sampler`` (default ``multijitter``) choose how the
    image is estimated, never what it converges to. ``stats["last_spp"]`` is the sample count
    the sampler really took (some round it). Images are identical across Dr.Jit thread counts
    when :func:`thread_safe_spp` holds for the sampler and spp.
    """

    def __init__(self, scene, textured_planes=None, sensor_type: str = "opencv", integrator_overrides=None):
        self.variant = choose_variant()
        import drjit as dr
        import mitsuba as mi

        from mirrorbench.render import camera_plugin, scene_builder

        if sensor_type not in ("opencv", "perspective"):
            raise InputError(f"sensor_type must be 'opencv' or 'perspective', got {sensor_type!r}")
        self._dr, self._mi = dr, mi
        self.scene_config = scene
        self.camera = camera_model(scene)
        self.T_body_cam = camera_mount(scene).T_body_cam
        self.mirror_geometry = mirror_model(scene).geometry(camera_mount(scene))
        self.T_world_body0 = scene.T_world_body(self.T_body_cam)
        self.T_world_marker0 = scene.T_world_marker()
        T_world_cam = self.T_world_body0 @ self.T_body_cam
        if sensor_type == "opencv":
            sd = camera_plugin.sensor_dict(self.camera, T_world_cam, sampler=scene.render.sampler, spp=scene.render.spp)
        else:
            sd = camera_plugin.perspective_sensor_dict(self.camera, T_world_cam)
        self._to_world_fn = camera_plugin.to_world_from_T_world_cam
        self._compensate = scene_builder.compensate_spawn_offset
        self._ray_epsilon = float(mi.math.RayEpsilon)
        self._spec = scene_builder.build_scene_dict(scene, self.camera, self.mirror_geometry, T_world_cam,
                                                    self.T_world_marker0, sd, textured_planes)
        for k, v in (integrator_overrides or {}).items():
            if k == "type":
                raise InputError("integrator_overrides cannot change the integrator type")
            self._spec.mi_dict["integrator"][str(k)] = v
        self._plane_poses = {m.frame.split(":", 1)[1]: None for m in self._spec.movables
                             if m.frame.startswith("plane:")}
        for p in textured_planes or []:
            self._plane_poses[str(p["name"])] = np.asarray(p.get("T_world_plane", np.eye(4)), dtype=float)
        self.default_spp = int(scene.render.spp)
        if self.variant != "scalar_rgb":
            dr.set_flag(dr.JitFlag.KernelHistory, True)
            dr.kernel_history()  # drop what came before
        t0 = time.perf_counter()
        self._scene = mi.load_dict(self._spec.mi_dict)
        self._params = mi.traverse(self._scene)
        self._light_scale = float(scene.lighting.scale)
        self.integrator_name = str(scene.render.integrator)
        # The scalar fallback (no LLVM) traces one ray at a time in Python floats: Mitsuba's own
        # path tracer there (the same expected image, only slower to converge).
        if self.integrator_name == "nee" and not integrator_overrides and self.variant != "scalar_rgb":
            from mirrorbench.render.integrator import light_set, make_integrator

            self._integrator = make_integrator(light_set(scene), self._spec.max_depth, self._spec.rr_depth,
                                               self._light_scale)
        else:
            self.integrator_name = "path"
            self._integrator = None  # the scene's own (Mitsuba's path tracer)
        self._last = {}
        self._crop = (0, 0, int(self.camera.width), int(self.camera.height))
        self.stats = {"variant": self.variant, "frames": 0, "renders": 0, "kernel_launches": 0,
                      "kernel_compilations": 0, "kernel_disk_loads": 0, "compilations_per_render": [], "load_s": time.perf_counter() - t0,
                      "last_render_s": None, "last_spp": None, "sampler": str(scene.render.sampler),
                      "integrator": self.integrator_name}
        self._record_kernels(count_into_renders=False)

    # ------------------------------------------------------------------ internals
    def _record_kernels(self, count_into_renders: bool = True) -> int:
        """Kernel launches since the last call; returns how many needed a fresh compilation."""
        if self.variant == "scalar_rgb":
            return 0
        hist = self._dr.kernel_history()
        kernels = [h for h in hist if str(h.get("type", "")).lower().endswith("jit")]
        compiled = sum(1 for h in kernels if not h.get("cache_hit", False))  # not in memory yet
        self.stats["kernel_launches"] += len(kernels)
        self.stats["kernel_compilations"] += compiled
        self.stats["kernel_disk_loads"] += sum(1 for h in kernels if not h.get("cache_hit", False)
                                               and h.get("cache_disk", False))
        if count_into_renders:
            self.stats["compilations_per_render"].append(compiled)
        return compiled

    def _set(self, key: str, T: np.ndarray) -> None:
        T = np.asarray(T, dtype=float)
        prev = self._last.get(key)
        if prev is not None and np.array_equal(prev, T):
            return
        self._params[f"{key}.to_world"] = self._mi.ScalarTransform4f(T.tolist())
        self._last[key] = T.copy()

    def _update(self, T_world_body, T_world_marker, plane_poses, light_scale) -> None:
        T_world_body = _check_T(T_world_body, "T_world_body")
        T_world_marker = self.T_world_marker0 if T_world_marker is None else _check_T(T_world_marker, "T_world_marker")
        T_world_cam = T_world_body @ self.T_body_cam
        for name, T in (plane_poses or {}).items():
            if name not in self._plane_poses:
                raise InputError(f"unknown textured plane {name!r}; known: {sorted(self._plane_poses)}")
            self._plane_poses[name] = _check_T(T, f"plane_poses[{name!r}]")
        self._set("sensor", self._to_world_fn(T_world_cam))
        frames = {"marker": T_world_marker, "camera": T_world_cam}
        for m in self._spec.movables:
            if m.frame.startswith("plane:"):
                Tf = self._plane_poses[m.frame.split(":", 1)[1]]
            else:
                Tf = frames[m.frame]
            T = Tf @ m.T_frame_rect
            if m.compensate_spawn:
                T = self._compensate(T, self._ray_epsilon, T_world_cam[:3, 3])
            self._set(m.key, T)
        if light_scale is not None and float(light_scale) != self._light_scale:
            self._light_scale = float(light_scale)
            for key, base in self._spec.emitters.items():
                self._params[key] = type(self._params[key])(base * self._light_scale)
            if self._integrator is not None:
                self._integrator.set_scale(self._light_scale)
        self._params.update()

    def _set_crop(self, crop) -> None:
        """Set the film's crop window ``(x0, y0, w, h)`` (pixels), or the whole frame for None."""
        W, H = int(self.camera.width), int(self.camera.height)
        x0, y0, w, h = (0, 0, W, H) if crop is None else crop
        if (x0, y0, w, h) == self._crop:
            return
        film = self._scene.sensors()[0].film()
        fp = self._mi.traverse(film)
        fp["crop_size"] = self._mi.ScalarVector2u(int(w), int(h))
        fp["crop_offset"] = self._mi.ScalarPoint2u(int(x0), int(y0))
        fp.update()
        self._crop = (x0, y0, w, h)

    def _render(self, spp: int, seed: int, crop=None):
        mi, dr = self._mi, self._dr
        seed = int(seed) % 2**32
        seed_v = seed if self.variant == "scalar_rgb" else dr.opaque(mi.UInt32, seed)
        self._set_crop(crop)
        if self._integrator is None:
            img = mi.render(self._scene, spp=int(spp), seed=seed_v)
        else:
            img = mi.render(self._scene, integrator=self._integrator, spp=int(spp), seed=seed_v)
        arr = np.asarray(img, dtype=np.float32)  # forces evaluation
        # Some samplers round the count (ldsampler: powers of four): the samples actually taken.
        self.stats["last_spp"] = int(self._scene.sensors()[0].sampler().sample_count())
        return arr[..., :3]

    def check_crop(self, crop) -> tuple[int, int, int, int] | None:
        """Validate a crop window ``(x0, y0, w, h)`` (pixels, integers) against the frame size."""
        if crop is None:
            return None
        W, H = int(self.camera.width), int(self.camera.height)
        try:
            x0, y0, w, h = (int(v) for v in crop)
            ok = all(float(v) == int(v) for v in crop)
        except (TypeError, ValueError):
            ok = False
        if not ok or not (0 <= x0 and 0 <= y0 and w >= 1 and h >= 1 and x0 + w <= W and y0 + h <= H):
            raise InputError(f"crop must be 4 integers (x0, y0, w, h) with 0 <= x0, 0 <= y0, w, h >= 1, "
                             f"x0 + w <= {W} and y0 + h <= {H} (the frame), got {crop!r}")
        return (x0, y0, w, h)

    # ------------------------------------------------------------------ public API
    def render(self, T_world_body, T_world_marker=None, spp=None, seed: int = 0, plane_poses=None,
               light_scale=None, crop=None) -> np.ndarray:
        """Render one frame; returns (H, W, 3) float32 linear RGB.

        ``T_world_body``: body (FRD) -> world, 4x4. ``T_world_marker``: marker -> world (default:
        the scene's). ``spp``: samples per pixel (default: the scene's ``render.spp``).
        ``plane_poses``: ``{name: T_world_plane}`` for textured planes. ``light_scale``: multiplier
        on every emitter (default: the scene's ``lighting.scale``). ``crop``: ``(x0, y0, w, h)``
        pixels: render only that window (returns (h, w, 3)); its pixels have the same expected
        values as the same pixels of the full frame (not the same noise). Each window size
        compiles its kernels once.
        """
        t0 = time.perf_counter()
        crop = self.check_crop(crop)
        self._update(T_world_body, T_world_marker, plane_poses, light_scale)
        img = self._render(self.default_spp if spp is None else _check_spp(spp), seed, crop)
        self._record_kernels()
        self.stats["frames"] += 1
        self.stats["renders"] += 1
        self.stats["last_render_s"] = time.perf_counter() - t0
        return img

    def render_subframes(self, list_of_T_world_body, T_world_marker=None, spp=None, seed: int = 0,
                         plane_poses=None, light_scale=None) -> np.ndarray:
        """Average of renders at several body poses (motion blur / rolling-shutter sub-frames).

        The frame's ``spp`` is split across the sub-frames (at least 1 each); each sub-frame has its
        own seed (``seed * n + i``) and is weighted by its share of the samples.
        """
        poses = list(list_of_T_world_body)
        if not poses:
            raise InputError("render_subframes needs at least one body pose")
        total = self.default_spp if spp is None else _check_spp(spp)
        n = len(poses)
        shares = [total // n + (1 if i < total % n else 0) for i in range(n)]
        shares = [max(1, s) for s in shares]
        t0 = time.perf_counter()
        acc, wsum = None, 0
        for i, (T, s) in enumerate(zip(poses, shares)):
            self._update(T, T_world_marker, plane_poses, light_scale)
            img = self._render(s, seed * n + i)
            s = self.stats["last_spp"]  # weight by the samples the sampler really took
            acc = img * s if acc is None else acc + img * s
            wsum += s
            self.stats["renders"] += 1
        self._record_kernels()
        self.stats["frames"] += 1
        self.stats["last_render_s"] = time.perf_counter() - t0
        return (acc / wsum).astype(np.float32)

    def T_world_cam(self, T_world_body) -> np.ndarray:
        """The camera's OpenCV pose in the world for a body pose."""
        return np.asarray(T_world_body, dtype=float) @ self.T_body_cam

    def close(self) -> None:
        """Release the Mitsuba scene (and its kernels' references)."""
        self._params = None
        self._scene = None
        if self.variant != "scalar_rgb":
            import gc

            gc.collect()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _check_T(T, name: str) -> np.ndarray:
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise InputError(f"{name} must be a finite 4x4 matrix, got shape {T.shape}")
    return T


def thread_safe_spp(sampler: str, spp: int) -> bool:
    """True when ``spp`` samples of ``sampler`` give the same image whatever Dr.Jit's thread count.

    Measured (1, 2 and 4 threads, experiments/perf/render_threads.py, 240x180 and 96x72):
    independent: the same at 1-64 spp except 3, 6, 48 -> powers of two; multijitter: the same at
    1, 2, 4, 8, 16, 64, not at 3, 9, 24, 25, 32, 36, 48, 49, 100 -> powers of four (the counts
    that held in every run); ldsampler: always (it rounds every count up to a power of four).
    Other counts give other noise with another thread count, the same expected image.
    """
    n = int(spp)
    pow2 = n >= 1 and (n & (n - 1)) == 0
    if sampler == "ldsampler":
        return n >= 1
    if sampler == "independent":
        return pow2
    return pow2 and (n.bit_length() - 1) % 2 == 0


def _check_spp(spp) -> int:
    if int(spp) < 1:
        raise InputError(f"spp must be >= 1, got {spp}")
    return int(spp)
