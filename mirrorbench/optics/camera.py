"""Camera model: pinhole + OpenCV Brown-Conrady distortion (k1 k2 p1 p2 k3) + thin lens.

Frames and units: points in the OpenCV camera frame (x right, y down, z forward), metres.
Pixels follow OpenCV: pixel (i, j) has its centre at (u, v) = (i, j), so a point on the optical
axis projects to (cx, cy) exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from mirrorbench.config.tello import (  # noqa: F401 (the preset's facts, re-exported)
    TELLO_WIDTH, TELLO_HEIGHT, TELLO_FX, TELLO_FY, TELLO_CX, TELLO_CY, TELLO_DIST,
    TELLO_FOCAL_LENGTH_M, TELLO_FULL_RES_FX_PX, TELLO_NATIVE_PIXEL_PITCH_M, TELLO_STREAM_BINNING,
    TELLO_NATIVE_PIXELS_PER_STREAM_PIXEL, TELLO_PIXEL_PITCH_M, TELLO_F_NUMBER,
    TELLO_APERTURE_RADIUS_M, TELLO_FOCUS_DISTANCE_M)
from mirrorbench.errors import ConfigError, InputError


def tello_lens_summary() -> dict:
    """The derived lens and sensor numbers of the Tello preset (SI units; pixels of the stream),
    with the defocus blur (circle-of-confusion diameter, stream pixels) at typical depths."""
    cam = CameraModel.tello()
    depths = {"mirror_edge_0.01m": 0.01, "0.5m": 0.5, "1.5m": 1.5, "3.3m": 3.3, "6m": 6.0, "infinity": 1e9}
    return {"focal_length_m": TELLO_FOCAL_LENGTH_M, "native_pixel_pitch_m": TELLO_NATIVE_PIXEL_PITCH_M,
            "stream_binning": TELLO_STREAM_BINNING,
            "native_pixels_per_stream_pixel": TELLO_NATIVE_PIXELS_PER_STREAM_PIXEL,
            "stream_crop_native_px": (TELLO_WIDTH * TELLO_STREAM_BINNING, TELLO_HEIGHT * TELLO_STREAM_BINNING),
            "f_number": TELLO_F_NUMBER, "aperture_radius_m": TELLO_APERTURE_RADIUS_M,
            "focus_distance_m": TELLO_FOCUS_DISTANCE_M,
            "hfov_deg": math.degrees(2 * math.atan(TELLO_WIDTH / 2 / TELLO_FX)),
            "dfov_deg": math.degrees(2 * math.atan(math.hypot(TELLO_WIDTH, TELLO_HEIGHT) / 2 / TELLO_FX)),
            "defocus_px": {k: float(cam.defocus_blur_px(z)) for k, z in depths.items()}}

@dataclass(frozen=True)
class CameraModel:
    """Intrinsics (pixels), distortion (OpenCV order k1 k2 p1 p2 k3) and thin-lens aperture.

    ``aperture_radius_m`` = 0 is a pinhole; ``focus_distance_m`` is the distance (metres, along
    the optical axis) of the plane in focus.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple = (0.0, 0.0, 0.0, 0.0, 0.0)
    aperture_radius_m: float = 0.0
    focus_distance_m: float = 1.0
    name: str = field(default="camera", compare=False)

    def __post_init__(self):
        d = tuple(float(x) for x in np.asarray(self.dist, dtype=float).reshape(-1))
        if len(d) != 5:
            raise InputError(f"camera '{self.name}': distortion needs 5 values (k1 k2 p1 p2 k3), got {len(d)}")
        object.__setattr__(self, "dist", d)
        if self.width <= 0 or self.height <= 0:
            raise InputError(f"camera '{self.name}': image size must be positive, got {self.width}x{self.height}")
        if self.fx <= 0 or self.fy <= 0:
            raise InputError(f"camera '{self.name}': focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        if self.aperture_radius_m < 0 or self.focus_distance_m <= 0:
            raise InputError(f"camera '{self.name}': aperture_radius_m must be >= 0 and focus_distance_m > 0")

    # ------------------------------------------------------------------ presets and I/O
    @classmethod
    def tello(cls, **overrides) -> "CameraModel":
        """The DJI Tello stream camera (960x720) with the authors' calibration."""
        base = cls(
            width=TELLO_WIDTH, height=TELLO_HEIGHT, fx=TELLO_FX, fy=TELLO_FY, cx=TELLO_CX, cy=TELLO_CY,
            dist=TELLO_DIST, aperture_radius_m=TELLO_APERTURE_RADIUS_M,
            focus_distance_m=TELLO_FOCUS_DISTANCE_M, name="tello",
        )
        return replace(base, **overrides) if overrides else base

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix (pixels)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist_array(self) -> np.ndarray:
        return np.asarray(self.dist, dtype=float)

    def scaled(self, factor: float) -> "CameraModel":
        """The same camera at ``factor`` times the resolution (for tiny test renders).

        Pixel-centre convention is kept: u' = (u + 0.5) * factor - 0.5.
        """
        w, h = max(1, round(self.width * factor)), max(1, round(self.height * factor))
        sx, sy = w / self.width, h / self.height
        return replace(self, width=w, height=h, fx=self.fx * sx, fy=self.fy * sy,
                       cx=(self.cx + 0.5) * sx - 0.5, cy=(self.cy + 0.5) * sy - 0.5)

    @classmethod
    def from_yaml(cls, path, **overrides) -> "CameraModel":
        """Load an OpenCV FileStorage YAML/XML (``camera_matrix``, ``distortion_coefficients``,
        ``image_width``, ``image_height``), as written by OpenCV's calibration sample."""
        import cv2

        path = Path(path)
        if not path.is_file():
            raise InputError(f"{path}: camera file not found")
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        try:
            if not fs.isOpened():
                raise InputError(f"{path}: not a readable OpenCV FileStorage file")
            K = fs.getNode("camera_matrix").mat()
            D = fs.getNode("distortion_coefficients").mat()
            w = fs.getNode("image_width").real()
            h = fs.getNode("image_height").real()
        finally:
            fs.release()
        if K is None or K.shape != (3, 3):
            raise ConfigError(str(path), "camera_matrix", None if K is None else K.shape, "a 3x3 matrix")
        if D is None or D.size < 4:
            raise ConfigError(str(path), "distortion_coefficients", None if D is None else D.size,
                              "4, 5 or more values (k1 k2 p1 p2 [k3])")
        if not (w > 0 and h > 0):
            raise ConfigError(str(path), "image_width/image_height", (w, h), "positive integers")
        d = list(D.reshape(-1)[:5]) + [0.0] * (5 - min(5, D.size))
        kw = dict(width=int(w), height=int(h), fx=float(K[0, 0]), fy=float(K[1, 1]), cx=float(K[0, 2]),
                  cy=float(K[1, 2]), dist=tuple(d), name=path.stem)
        kw.update(overrides)
        return cls(**kw)

    def to_yaml(self, path) -> None:
        """Write an OpenCV FileStorage YAML readable by :meth:`from_yaml` and by OpenCV tools."""
        import cv2

        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
        fs.write("image_width", int(self.width))
        fs.write("image_height", int(self.height))
        fs.write("camera_matrix", self.K)
        fs.write("distortion_coefficients", self.dist_array.reshape(1, 5))
        fs.write("aperture_radius_m", float(self.aperture_radius_m))
        fs.write("focus_distance_m", float(self.focus_distance_m))
        fs.release()

    def to_dict(self) -> dict:
        return {"K": self.K.tolist(), "dist": list(self.dist), "width": self.width, "height": self.height,
                "aperture_radius_m": self.aperture_radius_m, "focus_distance_m": self.focus_distance_m}

    @classmethod
    def from_dict(cls, d: dict) -> "CameraModel":
        K = np.asarray(d["K"], dtype=float)
        return cls(width=int(d["width"]), height=int(d["height"]), fx=K[0, 0], fy=K[1, 1], cx=K[0, 2],
                   cy=K[1, 2], dist=tuple(d["dist"]), aperture_radius_m=float(d.get("aperture_radius_m", 0.0)),
                   focus_distance_m=float(d.get("focus_distance_m", 1.0)))

    # ------------------------------------------------------------------ projection
    def distort_normalized(self, xy: np.ndarray) -> np.ndarray:
        """Apply Brown-Conrady distortion to ideal normalised coordinates (N, 2)."""
        k1, k2, p1, p2, k3 = self.dist
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def normalized_to_pixels(self, xy: np.ndarray) -> np.ndarray:
        """Ideal normalised coordinates (N, 2) -> distorted pixels (N, 2)."""
        d = self.distort_normalized(np.asarray(xy, dtype=float))
        return np.stack([self.fx * d[..., 0] + self.cx, self.fy * d[..., 1] + self.cy], axis=-1)

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Project camera-frame points (N, 3), metres, to distorted pixels (N, 2).

        Points with z <= 0 (behind the lens) give NaN. Matches ``cv2.projectPoints`` with
        rvec = tvec = 0.
        """
        p = np.atleast_2d(np.asarray(points_cam, dtype=float))
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = p[:, :2] / z[:, None]
        uv = self.normalized_to_pixels(xy)
        uv[z <= 0] = np.nan
        return uv

    def pixels_to_normalized(self, uv: np.ndarray, newton_steps: int = 2) -> np.ndarray:
        """Distorted pixels (N, 2) -> ideal normalised coordinates (N, 2) (undistortion).

        OpenCV's iterative ``undistortPoints`` (tight criteria) as the start, polished by Newton
        steps on the forward model with its analytic Jacobian, so that
        ``normalized_to_pixels(pixels_to_normalized(uv))`` returns ``uv`` to ~1e-9 px.
        """
        import cv2

        uv = np.atleast_2d(np.asarray(uv, dtype=float))
        if uv.size == 0:
            return np.zeros((0, 2))
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-14)
        xy = cv2.undistortPoints(uv.reshape(-1, 1, 2), self.K, self.dist_array, criteria=crit).reshape(-1, 2)
        xd = np.stack([(uv[:, 0] - self.cx) / self.fx, (uv[:, 1] - self.cy) / self.fy], axis=-1)
        k1, k2, p1, p2, k3 = self.dist
        for _ in range(newton_steps):
            x, y = xy[:, 0], xy[:, 1]
            r2 = x * x + y * y
            rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            drad = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d rad / d r2
            fx = x * rad + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xd[:, 0]
            fy = y * rad + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - xd[:, 1]
            a = rad + 2.0 * x * x * drad + 2.0 * p1 * y + 6.0 * p2 * x  # d xd / dx
            b = 2.0 * x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y        # d xd / dy (= d yd / dx)
            d = rad + 2.0 * y * y * drad + 6.0 * p1 * y + 2.0 * p2 * x  # d yd / dy
            det = a * d - b * b
            xy = np.stack([x - (d * fx - b * fy) / det, y - (a * fy - b * fx) / det], axis=-1)
        return xy

    def pixel_rays(self, uv: np.ndarray) -> np.ndarray:
        """Unit ray directions (N, 3) in the camera frame through distorted pixels ``uv`` (N, 2)."""
        xy = self.pixels_to_normalized(uv)
        d = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def pixel_grid(self, step: int = 1) -> np.ndarray:
        """Pixel centres (H', W', 2) of the image, every ``step`` pixels."""
        us = np.arange(0, self.width, step, dtype=float)
        vs = np.arange(0, self.height, step, dtype=float)
        U, V = np.meshgrid(us, vs)
        return np.stack([U, V], axis=-1)

    def defocus_blur_px(self, depth_m) -> np.ndarray:
        """Diameter (pixels) of the thin-lens circle of confusion for points at ``depth_m`` (z)."""
        z = np.asarray(depth_m, dtype=float)
        return self.fx * 2.0 * self.aperture_radius_m * np.abs(1.0 / z - 1.0 / self.focus_distance_m)

    @property
    def hfov_rad(self) -> float:
        return 2.0 * math.atan(max(self.cx, self.width - self.cx) / self.fx)
