"""A Mitsuba sensor for the OpenCV camera model: Brown-Conrady distortion + thin lens.

The ONE place where OpenCV and Mitsuba camera frames meet:

- OpenCV camera frame: x right, y down, z forward (``mirrorbench`` everywhere else).
- Mitsuba camera frame (a sensor's local frame, mapped to the world by its ``to_world``):
  x left, y up, z forward.

So ``p_mitsuba = T_MITSUBA_OPENCV @ p_opencv`` with ``T_MITSUBA_OPENCV = diag(-1, -1, 1)`` (its own inverse),
and a sensor placed with the OpenCV pose ``T_world_cam`` has ``to_world = T_world_cam @ T_MITSUBA_OPENCV``.
:func:`to_world_from_T_world_cam` and :func:`T_world_cam_from_to_world` are the only converters.

Pixels: OpenCV convention, pixel ``i`` has its centre at ``u = i``. Mitsuba hands a sensor a film
sample ``s`` in ``[0, 1)^2`` over the film's crop window (offset ``(x0, y0)``, size ``(w, h)``; the
whole film unless a crop is set: pixel ``i`` covers ``[i/W, (i+1)/W)``, row 0 at the top), so
``u = x0 + s_x w - 0.5`` and ``v = y0 + s_y h - 0.5``. The crop is read when the kernel is traced:
each crop window size compiles its own kernel.

The sensor undistorts ``(u, v)`` by fixed-point iteration (vectorised Dr.Jit code traced into the
render kernel), then samples a thin-lens aperture of radius ``aperture_radius`` (metres) focused on
the plane ``z = focus_distance`` (metres, along the optical axis). Rays start ``near_clip`` (along
z) in front of the lens: keep it well below the mirror distance (~1 cm).

Importing this module requires a Mitsuba variant to be set (call
:func:`mirrorbench.render.variant.choose_variant` first); :func:`register` registers the plugin
``"mirrorbench_camera"`` once per process.
"""

from __future__ import annotations

import math

import numpy as np

from mirrorbench.render.variant import choose_variant

#: OpenCV camera coordinates -> Mitsuba camera coordinates (x and y flip). An involution.
T_MITSUBA_OPENCV = np.diag([-1.0, -1.0, 1.0, 1.0])

PLUGIN_NAME = "mirrorbench_camera"
#: Fixed-point iterations of the undistortion (10 leave < 1e-3 px at the Tello's corners).
UNDISTORT_ITERATIONS = 10
#: Default near clip (m): the mirror sits ~1 cm from the lens, so Mitsuba's 1 cm default hides it.
DEFAULT_NEAR_CLIP_M = 1e-4

_REGISTERED: dict = {}


def to_world_from_T_world_cam(T_world_cam: np.ndarray) -> np.ndarray:
    """Mitsuba sensor ``to_world`` (4x4) for a camera whose OpenCV pose in the world is ``T_world_cam``."""
    return np.asarray(T_world_cam, dtype=float) @ T_MITSUBA_OPENCV


def T_world_cam_from_to_world(to_world: np.ndarray) -> np.ndarray:
    """OpenCV camera pose ``T_world_cam`` (4x4) from a Mitsuba sensor ``to_world``."""
    return np.asarray(to_world, dtype=float) @ T_MITSUBA_OPENCV


def sensor_dict(camera, T_world_cam: np.ndarray, near_clip_m: float = DEFAULT_NEAR_CLIP_M,
                far_clip_m: float = 1e4, iterations: int = UNDISTORT_ITERATIONS, sampler: str = "independent",
                spp: int = 16) -> dict:
    """A ``mi.load_dict`` entry for the distorting thin-lens sensor of ``camera`` (a CameraModel).

    The film is an RGB ``hdrfilm`` at the camera's resolution with a box filter (each sample
    lands in the pixel it was drawn in: a pixel integrates its own footprint).
    """
    import mitsuba as mi

    register()
    k1, k2, p1, p2, k3 = camera.dist
    return {
        "type": PLUGIN_NAME,
        "to_world": mi.ScalarTransform4f(to_world_from_T_world_cam(T_world_cam).tolist()),
        "fx": float(camera.fx), "fy": float(camera.fy), "cx": float(camera.cx), "cy": float(camera.cy),
        "k1": float(k1), "k2": float(k2), "p1": float(p1), "p2": float(p2), "k3": float(k3),
        "aperture_radius": float(camera.aperture_radius_m),
        "focus_distance": float(camera.focus_distance_m),
        "near_clip": float(near_clip_m), "far_clip": float(far_clip_m), "iterations": int(iterations),
        "film": film_dict(camera),
        "sampler": {"type": str(sampler), "sample_count": int(spp)},
    }


def perspective_sensor_dict(camera, T_world_cam: np.ndarray, near_clip_m: float = DEFAULT_NEAR_CLIP_M) -> dict:
    """Mitsuba's built-in ``thinlens``/``perspective`` sensor for ``camera`` (no distortion, one focal
    length fx, principal point at the image centre): the baseline for speed comparisons only."""
    import mitsuba as mi

    fov = math.degrees(2.0 * math.atan(camera.width / (2.0 * camera.fx)))
    d = {"type": "perspective", "fov": fov, "fov_axis": "x", "near_clip": float(near_clip_m),
         "to_world": mi.ScalarTransform4f(to_world_from_T_world_cam(T_world_cam).tolist()),
         "film": film_dict(camera)}
    if camera.aperture_radius_m > 0:
        d.update(type="thinlens", aperture_radius=float(camera.aperture_radius_m),
                 focus_distance=float(camera.focus_distance_m))
    return d


def film_dict(camera) -> dict:
    return {"type": "hdrfilm", "width": int(camera.width), "height": int(camera.height),
            "pixel_format": "rgb", "rfilter": {"type": "box"}, "sample_border": False}


def register() -> None:
    """Register the ``mirrorbench_camera`` sensor plugin for the current variant (idempotent)."""
    variant = choose_variant()
    if _REGISTERED.get(variant):
        return
    import mitsuba as mi

    mi.register_sensor(PLUGIN_NAME, lambda props: _make_sensor_class()(props))
    _REGISTERED[variant] = True


_CLASS_CACHE: dict = {}


def _make_sensor_class():
    """The sensor class, defined lazily (``mi.Sensor`` exists only once a variant is set)."""
    variant = choose_variant()
    if variant in _CLASS_CACHE:
        return _CLASS_CACHE[variant]
    import drjit as dr
    import mitsuba as mi

    class OpenCVThinLensSensor(mi.Sensor):
        """OpenCV pinhole + Brown-Conrady distortion + thin lens (see the module docstring)."""

        def __init__(self, props):
            super().__init__(props)
            g = props.get
            self.fx, self.fy = float(g("fx")), float(g("fy"))
            self.cx, self.cy = float(g("cx")), float(g("cy"))
            self.k = tuple(float(g(n, 0.0)) for n in ("k1", "k2", "p1", "p2", "k3"))
            self.aperture_radius = float(g("aperture_radius", 0.0))
            self.focus_distance = float(g("focus_distance", 1.0))
            self.near_clip = float(g("near_clip", DEFAULT_NEAR_CLIP_M))
            self.far_clip = float(g("far_clip", 1e4))
            self.iterations = int(g("iterations", UNDISTORT_ITERATIONS))
            tw = g("to_world", mi.ScalarTransform4f())
            self.to_world = mi.AffineTransform4f(np.array(tw.matrix, dtype=float))
            dr.make_opaque(self.to_world)
            self.m_needs_sample_3 = self.aperture_radius > 0
            size = self.film().size()
            self.width, self.height = int(size[0]), int(size[1])

        # ---------------------------------------------------------------- parameters
        def traverse(self, callback):
            callback.put("to_world", self.to_world, mi.ParamFlags.NonDifferentiable)

        def parameters_changed(self, keys=[]):
            dr.make_opaque(self.to_world)

        def set_to_world(self, to_world: np.ndarray) -> None:
            """Move the sensor: ``to_world`` is Mitsuba's 4x4 (use :func:`to_world_from_T_world_cam`)."""
            self.to_world = mi.AffineTransform4f(np.asarray(to_world, dtype=float))
            dr.make_opaque(self.to_world)

        # ---------------------------------------------------------------- rays
        def _local_ray(self, position_sample, aperture_sample):
            """Ray origin and unit direction in the OpenCV camera frame, and the direction's z."""
            k1, k2, p1, p2, k3 = self.k
            film = self.film()
            (x0, y0), (w, h) = film.crop_offset(), film.crop_size()
            # Full frame: the same expression as without a crop (bit-identical kernels and images).
            u = position_sample.x * int(w) - 0.5 if x0 == 0 else position_sample.x * int(w) + (int(x0) - 0.5)
            v = position_sample.y * int(h) - 0.5 if y0 == 0 else position_sample.y * int(h) + (int(y0) - 0.5)
            xd = (u - self.cx) / self.fx
            yd = (v - self.cy) / self.fy
            x, y = mi.Float(xd), mi.Float(yd)
            for _ in range(self.iterations):  # x = (xd - tangential(x)) / radial(x)
                r2 = x * x + y * y
                radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
                dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
                dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
                inv = dr.rcp(radial)
                x = (xd - dx) * inv
                y = (yd - dy) * inv
            if self.aperture_radius > 0:
                a = mi.warp.square_to_uniform_disk_concentric(aperture_sample) * self.aperture_radius
                o = mi.Vector3f(a.x, a.y, 0.0)
                d = dr.normalize(mi.Vector3f(x * self.focus_distance, y * self.focus_distance,
                                             self.focus_distance) - o)
            else:
                o = mi.Vector3f(0.0, 0.0, 0.0)
                d = dr.normalize(mi.Vector3f(x, y, 1.0))
            return o, d

        def sample_ray(self, time, wavelength_sample, position_sample, aperture_sample, active=True):
            wavelengths, wav_weight = self.sample_wavelengths(
                dr.zeros(mi.SurfaceInteraction3f), wavelength_sample, active)
            o_cv, d_cv = self._local_ray(position_sample, aperture_sample)
            inv_z = dr.rcp(d_cv.z)
            o_cv = o_cv + d_cv * (self.near_clip * inv_z)
            # OpenCV -> Mitsuba camera frame (T_MITSUBA_OPENCV), then Mitsuba's to_world.
            o_mi = mi.Point3f(-o_cv.x, -o_cv.y, o_cv.z)
            d_mi = mi.Vector3f(-d_cv.x, -d_cv.y, d_cv.z)
            ray = mi.Ray3f(self.to_world @ o_mi, dr.normalize(self.to_world @ d_mi),
                           (self.far_clip - self.near_clip) * inv_z, time, wavelengths)
            return ray, wav_weight

        def sample_ray_differential(self, time, wavelength_sample, position_sample, aperture_sample,
                                    active=True):
            ray, weight = self.sample_ray(time, wavelength_sample, position_sample, aperture_sample, active)
            return mi.RayDifferential3f(ray), weight

        def to_string(self):
            return (f"OpenCVThinLensSensor[fx={self.fx}, fy={self.fy}, cx={self.cx}, cy={self.cy}, "
                    f"dist={self.k}, aperture_radius={self.aperture_radius}, "
                    f"focus_distance={self.focus_distance}, size={self.width}x{self.height}]")

    _CLASS_CACHE[variant] = OpenCVThinLensSensor
    return OpenCVThinLensSensor
