"""A path tracer whose light sampling follows each light's expected contribution at the shading point.

Mitsuba's ``path`` integrator picks a light by fixed per-emitter weights in an order that changes
from one scene load to the next (so several emitter shapes break "same config + seed => same
image"), and samples all ceiling panels of one mesh by area alike, though at a floor point their
contributions differ by an order of magnitude. This integrator knows the scene's lights as data
(:class:`LightSet`: axis-aligned rectangular panels facing down, a constant environment, the sun)
and, at every non-specular vertex ``x`` with normal ``n``:

1. estimates each light's unoccluded contribution: panel ``i`` (radiance ``L_i``, area ``A_i``,
   centre ``c_i``) ``L_i A_i max(0, n.w) max(0, w_z) / max(d^2, A_i)`` with ``w = (c_i - x) / d``;
   the environment ``pi L_env``; the sun ``E_sun max(0, n.s)``;
2. picks light ``i`` with probability ``p_i = (1 - DEFENSIVE) e_i / sum(e) + DEFENSIVE / n_lights``
   (the uniform part keeps every light's probability above zero, so the estimator stays unbiased
   where the estimate is wrong, e.g. in shadow or near a panel's rim), by inverting the CDF with
   the first coordinate of a 2D sample whose stretched remainder then places the point on the
   light (the low-discrepancy samples of a pixel stay stratified across the lights and over
   each light's area);
3. samples a point on the panel uniformly in the solid angle it subtends (a direction:
   cosine-weighted for the environment; the sun's direction), traces a shadow ray and adds
   ``L f cos / (p_i pdf)``.

Light reaches the camera only through these light samples (next-event estimation, no MIS):
a BSDF-sampled ray that hits a panel or escapes to the environment after a non-specular vertex
adds nothing, after a specular one (the mirror, glass) or from the camera it adds the emitted
radiance. Every path is counted exactly once, so the image's expectation is the one of Mitsuba's
``path`` integrator with the same ``max_depth`` (tested against it). Russian roulette (unbiased)
starts at ``rr_depth``. The light set is plain data fixed when the kernel is traced; the emitter
scale (``light_scale``) is an opaque variable, so changing it does not recompile.

Depths count path segments as Mitsuba does: ``max_depth = 2`` is direct light only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mirrorbench.render.variant import choose_variant

#: Uniform share of the light-selection probability (keeps it unbiased where the estimate is off).
DEFENSIVE = 0.1


@dataclass(frozen=True)
class LightSet:
    """The scene's lights in the world frame (radiances before ``light_scale``).

    ``panels``: ``(centre (3,), half size (2,) along world x and y, radiance)`` of rectangles
    facing down (-z); ``env_radiance``: constant environment radiance (ambient + sky);
    ``sun_direction``: unit vector toward the sun (None: no sun) and ``sun_irradiance``.
    """

    panels: tuple = ()
    env_radiance: float = 0.0
    sun_direction: tuple | None = None
    sun_irradiance: float = 0.0
    names: tuple = field(default=(), compare=False)

    @property
    def count(self) -> int:
        return len(self.panels) + (1 if self.env_radiance > 0 else 0) + (1 if self.sun_direction is not None else 0)


def light_set(scene) -> LightSet:
    """The :class:`LightSet` of a scene config (the same lights the scene builder creates)."""
    lit = scene.lighting
    if lit.kind == "indoor":
        panels = tuple((tuple(float(v) for v in p.position_m), (p.size_m[0] / 2.0, p.size_m[1] / 2.0),
                        float(p.radiance)) for p in lit.panels if p.radiance > 0)
        return LightSet(panels=panels, env_radiance=float(lit.ambient))
    el, az = math.radians(lit.sun_elevation_deg), math.radians(lit.sun_azimuth_deg)
    to_sun = (math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el))
    return LightSet(env_radiance=float(lit.ambient) + float(lit.sky_radiance),
                    sun_direction=to_sun if lit.sun_irradiance > 0 else None,
                    sun_irradiance=float(lit.sun_irradiance))


_CLASS_CACHE: dict = {}
#: Below this solid angle (sr) a panel is sampled uniformly in area (float32 cancellation).
MIN_SOLID_ANGLE_SR = 1e-4


def _not(mask):
    """Logical not of a mask: a Dr.Jit Bool array, or a Python bool (the scalar variant)."""
    return (not mask) if isinstance(mask, bool) else ~mask


def _angle_between(a, b):
    """Angle between unit vectors (numerically robust form)."""
    import drjit as dr

    return dr.select(dr.dot(a, b) < 0, math.pi - 2.0 * dr.safe_asin(dr.norm(a + b) * 0.5),
                     2.0 * dr.safe_asin(dr.norm(a - b) * 0.5))


def _sample_panel(p, cx, cy, cz, hx, hy, u):
    """A point on the horizontal rectangle ``[cx -+ hx] x [cy -+ hy]`` at height ``cz``, uniform in
    the solid angle it subtends at ``p`` (Urena, Fajardo, King 2013, "An area-preserving
    parametrization for spherical rectangles"; pbrt-v4's formulation), and 1 / pdf in solid angle.
    Nearly edge-on (solid angle below :data:`MIN_SOLID_ANGLE_SR`) it falls back to uniform area
    sampling with its solid-angle pdf. Inputs are Dr.Jit arrays (``u``: Point2f in [0, 1)^2)."""
    import drjit as dr
    import mitsuba as mi

    x0, y0 = cx - hx - p.x, cy - hy - p.y
    x1, y1 = x0 + 2.0 * hx, y0 + 2.0 * hy
    z0 = -dr.abs(cz - p.z)  # local frame with z pointing away from the rectangle
    v00, v01 = mi.Vector3f(x0, y0, z0), mi.Vector3f(x0, y1, z0)
    v10, v11 = mi.Vector3f(x1, y0, z0), mi.Vector3f(x1, y1, z0)
    n0 = dr.normalize(dr.cross(v00, v10))
    n1 = dr.normalize(dr.cross(v10, v11))
    n2 = dr.normalize(dr.cross(v11, v01))
    n3 = dr.normalize(dr.cross(v01, v00))
    g0, g1 = _angle_between(-n0, n1), _angle_between(-n1, n2)
    g2, g3 = _angle_between(-n2, n3), _angle_between(-n3, n0)
    omega = g0 + g1 + g2 + g3 - 2.0 * math.pi
    b0, b1 = n0.z, n2.z
    au = u.x * (g0 + g1 - 2.0 * math.pi) + (u.x - 1.0) * (g2 + g3)
    fu = (dr.cos(au) * b0 - b1) / dr.sin(au)
    cu = dr.copysign(dr.rsqrt(fu * fu + b0 * b0), fu)
    cu = dr.clip(cu, -0.9999999, 0.9999999)
    xu = dr.clip(-(cu * z0) * dr.rsqrt(1.0 - cu * cu), x0, x1)
    dd = dr.sqrt(xu * xu + z0 * z0)
    h0 = y0 * dr.rsqrt(dd * dd + y0 * y0)
    h1 = y1 * dr.rsqrt(dd * dd + y1 * y1)
    hv = h0 + u.y * (h1 - h0)
    hv2 = hv * hv
    yv = dr.select(hv2 < 1.0 - 1e-6, hv * dd * dr.rsqrt(dr.maximum(1.0 - hv2, 1e-12)), y1)
    y_sa = mi.Point3f(p.x + xu, p.y + yv, cz)
    # Area-sampling fallback: 1 / pdf_solid_angle = A cos_l / d^2.
    y_a = mi.Point3f(cx + (2.0 * u.x - 1.0) * hx, cy + (2.0 * u.y - 1.0) * hy, cz)
    d = y_a - p
    d2 = dr.squared_norm(d)
    inv_a = (4.0 * hx * hy) * dr.maximum(-z0, 0.0) * dr.rsqrt(d2) / d2
    use_sa = omega > MIN_SOLID_ANGLE_SR
    return dr.select(use_sa, y_sa, y_a), dr.select(use_sa, omega, inv_a)


def make_integrator(lights: LightSet, max_depth: int, rr_depth: int, scale: float = 1.0):
    """A :class:`NEEPathIntegrator` instance (a ``mi.SamplingIntegrator``) for ``lights``."""
    import mitsuba as mi

    cls = _integrator_class()
    props = mi.Properties()
    return cls(props, lights, int(max_depth), int(rr_depth), float(scale))


def _integrator_class():
    variant = choose_variant()
    if variant in _CLASS_CACHE:
        return _CLASS_CACHE[variant]
    import drjit as dr
    import mitsuba as mi

    class NEEPathIntegrator(mi.SamplingIntegrator):
        """Path tracer with contribution-proportional light selection (see the module docstring)."""

        def __init__(self, props, lights: LightSet, max_depth: int, rr_depth: int, scale: float):
            super().__init__(props)
            self.lights = lights
            self.max_depth = int(max_depth)
            self.rr_depth = int(rr_depth)
            self.scale = mi.Float(float(scale))
            dr.make_opaque(self.scale)

        def set_scale(self, scale: float) -> None:
            self.scale = mi.Float(float(scale))
            dr.make_opaque(self.scale)

        # ------------------------------------------------------------ light selection
        def _estimates(self, p, n):
            """Unoccluded contribution estimates (list of Float), one per light."""
            est = []
            for (c, (hx, hy), rad) in self.lights.panels:
                v = mi.Vector3f(c[0], c[1], c[2]) - p
                d2 = dr.squared_norm(v)
                inv_d = dr.rsqrt(d2)
                cos_x = dr.maximum(dr.dot(n, v) * inv_d, 0.0)
                cos_l = dr.maximum(v.z * inv_d, 0.0)
                area = 4.0 * hx * hy
                est.append(rad * area * cos_x * cos_l / dr.maximum(d2, area))
            if self.lights.env_radiance > 0:
                est.append(mi.Float(math.pi * self.lights.env_radiance))
            if self.lights.sun_direction is not None:
                s = mi.Vector3f(*self.lights.sun_direction)
                est.append(self.lights.sun_irradiance * dr.maximum(dr.dot(n, s), 0.0))
            return est

        def _nee(self, scene, sampler, si, bsdf, ctx, active):
            """One light sample at ``si``: its contribution (Color3f), zero where inactive."""
            lights = self.lights
            n_l = lights.count
            u2 = sampler.next_2d(active)
            if n_l == 0:
                return mi.Color3f(0.0)
            n = si.sh_frame.n
            n = dr.select(dr.dot(n, si.to_world(si.wi)) < 0, -n, n)  # the side the path arrives on
            est = self._estimates(si.p, n)
            total = est[0]
            for e in est[1:]:
                total = total + e
            has = total > 0
            inv_total = dr.select(has, dr.rcp(total), 0.0)
            probs = [dr.select(has, (1.0 - DEFENSIVE) * e * inv_total + DEFENSIVE / n_l, 1.0 / n_l) for e in est]
            # Pick light k by inverting the CDF with u2.x, then stretch u2.x's interval of light k
            # back to [0, 1) for the position on it: the samples of a pixel keep their
            # stratification, across the lights (each light gets close to its share of them)
            # and over each light's area.
            idx = mi.UInt32(0)
            acc = mi.Float(0.0)
            lo = mi.Float(0.0)
            for i in range(n_l - 1):
                acc = acc + probs[i]
                past = u2.x >= acc
                idx = dr.select(past, mi.UInt32(i + 1), idx)
                lo = dr.select(past, acc, lo)
            p_sel = mi.Float(0.0)
            for i, pr in enumerate(probs):
                p_sel = dr.select(idx == i, pr, p_sel)
            u2 = mi.Point2f(dr.clip((u2.x - lo) / p_sel, 0.0, 0.99999994), u2.y)
            result = mi.Color3f(0.0)
            # Panels: a point on the chosen rectangle, uniform in area.
            n_p = len(lights.panels)
            if n_p:
                cx, cy, cz, hxs, hys, rads = (mi.Float(0.0) for _ in range(6))
                for i, (c, (hx, hy), rad) in enumerate(lights.panels):
                    m = idx == i
                    cx, cy, cz = dr.select(m, c[0], cx), dr.select(m, c[1], cy), dr.select(m, c[2], cz)
                    hxs, hys, rads = dr.select(m, hx, hxs), dr.select(m, hy, hys), dr.select(m, rad, rads)
                is_panel = active & (idx < n_p) & (si.p.z < cz)  # the panel emits downward only
                y, inv_pdf_sa = _sample_panel(si.p, cx, cy, cz, hxs, hys, u2)
                w = y - si.p
                dist = dr.norm(w)
                w = w / dist
                ok = is_panel & (inv_pdf_sa > 0)
                shadow = si.spawn_ray_to(y)
                ok &= _not(scene.ray_test(shadow, ok))
                f = bsdf.eval(ctx, si, si.to_local(w), ok)
                weight = rads * self.scale * inv_pdf_sa / p_sel
                result = dr.select(ok, f * weight, result)
            k = n_p
            if lights.env_radiance > 0:
                is_env = active & (idx == k)
                wl = mi.warp.square_to_cosine_hemisphere(u2)
                pdf = mi.warp.square_to_cosine_hemisphere_pdf(wl)
                frame = mi.Frame3f(n)
                wo = frame.to_world(wl)
                ok = is_env & (pdf > 0)
                ok &= _not(scene.ray_test(si.spawn_ray(wo), ok))
                f = bsdf.eval(ctx, si, si.to_local(wo), ok)
                weight = lights.env_radiance * self.scale / (pdf * p_sel)
                result = dr.select(ok, f * weight, result)
                k += 1
            if lights.sun_direction is not None:
                is_sun = active & (idx == k)
                s = mi.Vector3f(*lights.sun_direction)
                ok = is_sun & (dr.dot(n, s) > 0)
                ok &= _not(scene.ray_test(si.spawn_ray(s), ok))
                f = bsdf.eval(ctx, si, si.to_local(s), ok)
                result = dr.select(ok, f * (lights.sun_irradiance * self.scale / p_sel), result)
            return result

        # ------------------------------------------------------------ the path
        def sample(self, scene, sampler, ray, medium=None, active=True):
            ctx = mi.BSDFContext()
            L = mi.Color3f(0.0)
            beta = mi.Color3f(1.0)
            active = mi.Bool(active)
            specular = mi.Bool(True)  # the previous vertex was the camera or a delta lobe
            ray = mi.Ray3f(ray)
            valid = mi.Bool(False)
            seen_diffuse = mi.Bool(False)  # a non-specular vertex lies behind
            beta1 = mi.Color3f(1.0)       # the throughput just after the first one
            for depth in range(1, self.max_depth + 1):  # this segment is the depth-th of the path
                si = scene.ray_intersect(ray, mi.RayFlags.All, depth == 1, active)
                if depth == 1:
                    valid = si.is_valid()
                emitter = si.emitter(scene, active & specular)
                if emitter is not None:  # scalar variant: None where nothing emits
                    Le = emitter.eval(si, active & specular)
                    L = dr.select(active & specular, L + beta * Le, L)
                active &= si.is_valid()
                if depth == self.max_depth or (isinstance(active, bool) and not active):
                    break  # (the second test: the scalar variant's path has ended)
                bsdf = si.bsdf(ray)
                smooth = mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth)
                Ld = self._nee(scene, sampler, si, bsdf, ctx, active & smooth)
                L = dr.select(active & smooth, L + beta * Ld, L)
                bs, w = bsdf.sample(ctx, si, sampler.next_1d(active), sampler.next_2d(active), active)
                beta = beta * w
                active &= (bs.pdf > 0) & (dr.max(beta) > 0)
                specular = mi.has_flag(bs.sampled_type, mi.BSDFFlags.Delta)
                if depth + 1 == self.max_depth:
                    active &= specular  # the last segment only adds emission seen through a delta lobe
                ray = si.spawn_ray(si.to_world(bs.wo))
                # Roulette on the throughput since the first non-specular vertex (``beta / beta1``):
                # the first bounce off a dark floor keeps its share of the pixel, so only what
                # the later bounces add is rouletted (a plain throughput test kills most paths
                # off a 0.2-albedo floor that carry a fifth of the light).
                first = _not(specular) & _not(seen_diffuse)
                beta1 = dr.select(first, beta, beta1)
                seen_diffuse |= _not(specular)
                if depth + 1 >= self.rr_depth:
                    q = dr.minimum(dr.max(beta) / dr.maximum(dr.max(beta1), 1e-12), 0.95)
                    roulette = active & seen_diffuse & _not(first) & (q < 0.95)
                    survive = sampler.next_1d(active) < q
                    beta = dr.select(roulette, beta / dr.maximum(q, 1e-8), beta)
                    active &= _not(roulette) | survive
            return L, valid, []

        def aov_names(self):
            return []

        def to_string(self):
            return (f"NEEPathIntegrator[max_depth={self.max_depth}, rr_depth={self.rr_depth}, "
                    f"lights={self.lights.count}]")

    _CLASS_CACHE[variant] = NEEPathIntegrator
    return NEEPathIntegrator


def light_probabilities(lights: LightSet, p, n) -> np.ndarray:
    """The selection probabilities (numpy) the integrator uses at points ``p`` (N, 3) with normals
    ``n`` (N, 3): (N, lights.count). For tests and diagnostics."""
    p = np.atleast_2d(np.asarray(p, float))
    n = np.atleast_2d(np.asarray(n, float))
    est = []
    for (c, (hx, hy), rad) in lights.panels:
        v = np.asarray(c) - p
        d2 = (v * v).sum(1)
        d = np.sqrt(d2)
        area = 4 * hx * hy
        est.append(rad * area * np.maximum((n * v).sum(1) / d, 0) * np.maximum(v[:, 2] / d, 0) / np.maximum(d2, area))
    if lights.env_radiance > 0:
        est.append(np.full(len(p), math.pi * lights.env_radiance))
    if lights.sun_direction is not None:
        est.append(lights.sun_irradiance * np.maximum(n @ np.asarray(lights.sun_direction), 0))
    est = np.stack(est, 1)
    tot = est.sum(1, keepdims=True)
    k = lights.count
    return np.where(tot > 0, (1 - DEFENSIVE) * est / np.where(tot > 0, tot, 1) + DEFENSIVE / k, 1.0 / k)
