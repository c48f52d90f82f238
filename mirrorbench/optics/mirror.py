"""Camera mount and planar mirror: geometry in the body and camera frames, reflection, views.

Frames: body FRD (x forward, y right, z down, origin at the IMU), camera OpenCV (x right,
y down, z forward). Units: metres, degrees only in config-facing fields (``*_deg``).

The mirror sits in front of the lens, tilted ``tilt_deg`` to the body's horizontal plane and
descending toward the front, its reflective face toward the lens (down and back). Rays from the
upper part of the image hit it and are folded down onto the ground (the top view); rays that
pass below its front edge keep the forward view.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mirrorbench.optics.camera import CameraModel
from mirrorbench.transforms import T_body_cam_mounted, apply_T, inv_T, reflection_T


#: Flip of the virtual camera's y axis, so the virtual camera is right-handed and its image is
#: the real mirror-view image flipped top-to-bottom about cy.
T_REFLECTED_CAM_VCAM = np.diag([1.0, -1.0, 1.0, 1.0])


@dataclass(frozen=True)
class CameraMount:
    """Where the camera sits on the body: lens centre (body frame, m) and its attitude.

    ``tilt_down_deg`` > 0 turns the optical axis down (the Tello's camera looks ~10 deg down).
    """

    lens_position_m: tuple = (0.04, 0.0, 0.0)
    tilt_down_deg: float = 10.0
    roll_deg: float = 0.0
    yaw_deg: float = 0.0

    @property
    def T_body_cam(self) -> np.ndarray:
        """4x4: camera (OpenCV) coordinates -> body (FRD) coordinates."""
        return T_body_cam_mounted(self.lens_position_m, self.tilt_down_deg, self.roll_deg, self.yaw_deg)

    @classmethod
    def from_T(cls, T_body_cam: np.ndarray) -> "ExplicitMount":
        return ExplicitMount(np.asarray(T_body_cam, dtype=float))


@dataclass(frozen=True)
class ExplicitMount:
    """A mount given directly as a 4x4 ``T_body_cam`` (e.g. from a hand-eye calibration)."""

    matrix: np.ndarray

    @property
    def T_body_cam(self) -> np.ndarray:
        return self.matrix


@dataclass(frozen=True)
class MirrorModel:
    """A planar mirror fixed to the body, placed relative to the lens.

    - ``tilt_deg``: angle between the mirror plane and the body's horizontal (x-y) plane; the
      mirror descends toward the front.
    - ``edge_distance_m``: distance along the optical axis from the lens centre to the point
      where the mirror's front (lower) edge meets the axis plane; ``edge_height_m`` raises that
      edge above the axis (body up). With 0 the split between views runs near the image centre.
    - ``length_m``: extent along the slope from the front edge up and back; ``width_m``: lateral.
    - ``surface``: ``"aluminium"`` (first-surface, default) or ``"glass"`` (second-surface:
      a silvered back behind ``glass_thickness_m`` of glass with index ``glass_ior``, plus a
      weak ghost from the front face).
    """

    tilt_deg: float = 30.0
    edge_distance_m: float = 0.010
    edge_height_m: float = 0.0
    length_m: float = 0.025
    width_m: float = 0.035
    surface: str = "aluminium"
    glass_thickness_m: float = 0.001
    glass_ior: float = 1.5
    enabled: bool = True

    def geometry(self, mount) -> "MirrorGeometry":
        """The mirror expressed in the camera frame of a camera on ``mount`` (a CameraMount)."""
        T_body_cam = mount.T_body_cam
        tau = math.radians(self.tilt_deg)
        slope_down = np.array([math.cos(tau), 0.0, math.sin(tau)])  # body: forward and down
        lateral = np.array([0.0, 1.0, 0.0])
        normal = np.cross(slope_down, lateral)  # (-sin, 0, cos): back and down, toward the lens
        lens = T_body_cam[:3, 3]
        axis = T_body_cam[:3, :3] @ np.array([0.0, 0.0, 1.0])
        edge_centre = lens + self.edge_distance_m * axis + self.edge_height_m * np.array([0.0, 0.0, -1.0])
        # Slide the edge point within the plane so the edge line is the one through edge_centre.
        T_cam_body = inv_T(T_body_cam)
        R = T_cam_body[:3, :3]
        return MirrorGeometry(
            normal_cam=R @ normal,
            edge_centre_cam=apply_T(T_cam_body, edge_centre),
            up_slope_cam=R @ (-slope_down),
            lateral_cam=R @ lateral,
            length_m=self.length_m,
            width_m=self.width_m,
            enabled=self.enabled,
        )


@dataclass(frozen=True)
class MirrorGeometry:
    """A mirror rectangle in the camera frame (metres).

    The plane is {x : normal_cam . x = offset_m}, with ``normal_cam`` pointing to the reflective
    side (toward the lens, so ``offset_m`` < 0). The rectangle spans ``[0, length_m]`` along
    ``up_slope_cam`` from ``edge_centre_cam`` and ``[-width_m/2, width_m/2]`` along ``lateral_cam``.
    """

    normal_cam: np.ndarray
    edge_centre_cam: np.ndarray
    up_slope_cam: np.ndarray
    lateral_cam: np.ndarray
    length_m: float
    width_m: float
    enabled: bool = True

    @property
    def offset_m(self) -> float:
        return float(self.normal_cam @ self.edge_centre_cam)

    @property
    def reflection_T(self) -> np.ndarray:
        """4x4 reflection in the mirror plane, camera frame (improper, an involution)."""
        return reflection_T(self.normal_cam, self.offset_m)

    @property
    def T_cam_vcam(self) -> np.ndarray:
        """The virtual camera (the camera reflected in the mirror, y flipped to stay right-handed).

        ``T_vcam_marker = inv(T_cam_vcam) @ T_cam_marker`` is the real marker seen by the virtual
        camera: a proper rigid transform.
        """
        return self.reflection_T @ T_REFLECTED_CAM_VCAM

    @property
    def corners_cam(self) -> np.ndarray:
        """(4, 3) rectangle corners: front-left, front-right, back-right, back-left."""
        e, s, w = self.edge_centre_cam, self.up_slope_cam, self.lateral_cam
        hw, L = self.width_m / 2, self.length_m
        return np.array([e - hw * w, e + hw * w, e + L * s + hw * w, e + L * s - hw * w])

    def ray_hits(self, origins: np.ndarray, directions: np.ndarray, t_max=np.inf) -> tuple:
        """Where rays ``origins + t directions`` (N, 3) hit the mirror's reflective face.

        Returns (hit (N,) bool, t (N,), point (N, 3)); a hit needs 0 < t < t_max, the point
        inside the rectangle, and the ray arriving from the reflective side.
        """
        o = np.atleast_2d(origins).astype(float)
        d = np.atleast_2d(directions).astype(float)
        n = self.normal_cam
        denom = d @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (self.offset_m - o @ n) / denom
        p = o + t[:, None] * d
        rel = p - self.edge_centre_cam
        a = rel @ self.up_slope_cam
        b = rel @ self.lateral_cam
        front = (o @ n - self.offset_m) > 0
        hit = (self.enabled & front & (denom < 0) & (t > 0) & (t < t_max)
               & (a >= 0) & (a <= self.length_m) & (np.abs(b) <= self.width_m / 2))
        return hit, t, p

    def pixel_in_mirror(self, camera: CameraModel, uv: np.ndarray) -> np.ndarray:
        """(N,) bool: the chief ray of pixel ``uv`` (N, 2) goes to the mirror (top view)."""
        rays = camera.pixel_rays(uv)
        hit, _, _ = self.ray_hits(np.zeros_like(rays), rays)
        return hit

    def mirror_mask(self, camera: CameraModel, step: int = 1) -> np.ndarray:
        """(H', W') bool image: True where the pixel sees the mirror (top view)."""
        grid = camera.pixel_grid(step)
        return self.pixel_in_mirror(camera, grid.reshape(-1, 2)).reshape(grid.shape[:2])

    def split_rows(self, camera: CameraModel, iterations: int = 40) -> np.ndarray:
        """(W,) fractional row per column where the chief-ray view changes from mirror (above) to
        forward (below); NaN for a column with no change. Found by bisection on v."""
        us = np.arange(camera.width, dtype=float)
        top = self.pixel_in_mirror(camera, np.stack([us, np.full_like(us, -0.5)], 1))
        bottom = self.pixel_in_mirror(camera, np.stack([us, np.full_like(us, camera.height - 0.5)], 1))
        lo = np.full_like(us, -0.5)
        hi = np.full_like(us, camera.height - 0.5)
        for _ in range(iterations):
            mid = 0.5 * (lo + hi)
            m = self.pixel_in_mirror(camera, np.stack([us, mid], 1))
            lo = np.where(m, mid, lo)
            hi = np.where(m, hi, mid)
        out = 0.5 * (lo + hi)
        out[~(top & ~bottom)] = np.nan
        return out

    def edge_blur_px(self, camera: CameraModel) -> float:
        """Width (pixels) of the defocused band along the split: the thin-lens circle of confusion
        of the mirror's front edge."""
        return float(camera.defocus_blur_px(self.edge_centre_cam[2]))


def points_in_views(camera: CameraModel, geom: MirrorGeometry, points_cam: np.ndarray,
                    margin_px: float = 0.0) -> dict:
    """Which view sees each camera-frame point (N, 3), and where.

    Returns a dict with, per view (``"forward"``, ``"mirror"``): ``"px"`` (N, 2) distorted pixel
    (NaN where the geometry gives none) and ``"visible"`` (N,) bool: inside the image (by
    ``margin_px``), in front of the lens, on the correct side of the mirror edge, and for the
    mirror view reflected by the mirror's rectangle itself.
    """
    P = np.atleast_2d(np.asarray(points_cam, dtype=float))
    rmax = _max_normalized_radius(camera)

    def inside(uv, pc):
        r = np.linalg.norm(pc[:, :2] / np.where(pc[:, 2:3] > 0, pc[:, 2:3], np.nan), axis=1)
        ok = (pc[:, 2] > 0) & (r <= rmax)
        ok &= (uv[:, 0] >= -0.5 + margin_px) & (uv[:, 0] <= camera.width - 0.5 - margin_px)
        ok &= (uv[:, 1] >= -0.5 + margin_px) & (uv[:, 1] <= camera.height - 0.5 - margin_px)
        return ok & np.isfinite(uv).all(axis=1)

    # Forward: direct line of sight, not intercepted by the mirror before reaching the point.
    uv_f = camera.project(P)
    dist = np.linalg.norm(P, axis=1)
    dirs = P / np.maximum(dist, 1e-12)[:, None]
    blocked, _, _ = geom.ray_hits(np.zeros_like(P), dirs, t_max=dist)
    vis_f = inside(uv_f, P) & ~blocked

    # Mirror: the camera sees the virtual point D p; its chief ray must cross the mirror rectangle
    # before reaching it, and the real point must lie on the reflective side.
    V = apply_T(geom.reflection_T, P)
    uv_m = camera.project(V)
    vdist = np.linalg.norm(V, axis=1)
    vdirs = V / np.maximum(vdist, 1e-12)[:, None]
    via, _, _ = geom.ray_hits(np.zeros_like(V), vdirs, t_max=vdist)
    real_side = (P @ geom.normal_cam - geom.offset_m) > 0
    vis_m = inside(uv_m, V) & via & real_side & geom.enabled
    return {"forward": {"px": uv_f, "visible": vis_f}, "mirror": {"px": uv_m, "visible": vis_m}}


def _max_normalized_radius(camera: CameraModel) -> float:
    """Largest normalised radius inside the image (corners), +2 %: beyond it the distortion
    polynomial is not trusted (it can fold far-off points back into the image)."""
    corners = np.array([[-0.5, -0.5], [camera.width - 0.5, -0.5], [-0.5, camera.height - 0.5],
                        [camera.width - 0.5, camera.height - 0.5]])
    return float(np.linalg.norm(camera.pixels_to_normalized(corners), axis=1).max() * 1.02)
