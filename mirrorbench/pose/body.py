"""Body frame: the marker in the drone's body (FRD, origin at the IMU) via the camera extrinsic.

``T_body_cam`` (4x4) maps OpenCV camera coordinates to body coordinates (metres). It comes
from a file -- an OpenCV FileStorage YAML/XML (node ``T_body_cam`` 4x4, or ``R`` 3x3 + ``t``
3-vector) or a TOML file (``T_body_cam`` = 4x4 nested list, or the mount's ``lens_position_m``,
``tilt_down_deg``, ``roll_deg``, ``yaw_deg`` at top level or in a ``[mount]`` table) -- or is the
nominal :class:`~mirrorbench.optics.mirror.CameraMount` (lens 4 cm ahead of the IMU, optical
axis 10 deg below the body x axis).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mirrorbench.atomic_io import atomic_write
from mirrorbench.errors import ConfigError, InputError
from mirrorbench.optics.mirror import CameraMount

#: Tolerance on |R^T R - I| and |det R - 1| for a file's rotation (calibrations print ~1e-8).
ROTATION_TOL = 1e-5

_YAML_SUFFIXES = (".yaml", ".yml", ".xml", ".json")
_TOML_SUFFIXES = (".toml",)


def T_body_marker(T_body_cam: np.ndarray, T_cam_marker: np.ndarray) -> np.ndarray:
    """Marker -> body (FRD) 4x4: ``T_body_cam @ T_cam_marker``. The marker centre in the body
    frame is ``T_body_marker(...)[:3, 3]`` (metres)."""
    A = np.asarray(T_body_cam, dtype=float)
    B = np.asarray(T_cam_marker, dtype=float)
    if A.shape != (4, 4) or B.shape != (4, 4):
        raise InputError(f"T_body_marker: needs two 4x4 transforms, got {A.shape} and {B.shape}")
    return A @ B


def default_T_body_cam() -> np.ndarray:
    """The nominal mount's ``T_body_cam`` (``CameraMount()``: ~10 deg pitch down)."""
    return CameraMount().T_body_cam


def _validate_T(T, source: str, field: str) -> np.ndarray:
    try:
        M = np.asarray(T, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(source, field, T, "a 4x4 matrix of numbers") from None
    if M.shape != (4, 4):
        raise ConfigError(source, field, f"shape {M.shape}", "a 4x4 matrix")
    if not np.isfinite(M).all():
        raise ConfigError(source, field, "non-finite entries", "finite numbers")
    if not np.allclose(M[3], [0.0, 0.0, 0.0, 1.0], atol=1e-12):
        raise ConfigError(source, field, M[3].tolist(), "last row [0, 0, 0, 1]")
    R = M[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > ROTATION_TOL or abs(np.linalg.det(R) - 1.0) > ROTATION_TOL:
        raise ConfigError(source, field, R.round(6).tolist(),
                          f"a proper rotation (orthonormal, det +1, within {ROTATION_TOL})")
    return M


def _from_R_t(R, t, source: str) -> np.ndarray:
    try:
        R = np.asarray(R, dtype=float)
        t = np.asarray(t, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ConfigError(source, "R/t", (R, t), "a 3x3 matrix R and a 3-vector t") from None
    if R.shape != (3, 3):
        raise ConfigError(source, "R", f"shape {R.shape}", "a 3x3 matrix")
    if t.shape != (3,):
        raise ConfigError(source, "t", f"{t.size} values", "3 values (metres)")
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return _validate_T(T, source, "R")


def _load_yaml(path: Path) -> np.ndarray:
    import cv2

    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error as e:
        raise ConfigError(str(path), "(file)", "unreadable", f"an OpenCV FileStorage file ({str(e).strip()[-80:]})") from None
    try:
        if not fs.isOpened():
            raise ConfigError(str(path), "(file)", "unreadable", "an OpenCV FileStorage YAML/XML file")
        node = fs.getNode("T_body_cam")
        if not node.empty():
            M = node.mat()
            if M is None:
                raise ConfigError(str(path), "T_body_cam", "not a matrix", "a 4x4 !!opencv-matrix")
            return _validate_T(M, str(path), "T_body_cam")
        nR, nt = fs.getNode("R"), fs.getNode("t")
        if nR.empty() or nt.empty():
            raise ConfigError(str(path), "T_body_cam", "missing",
                              "a node 'T_body_cam' (4x4) or nodes 'R' (3x3) and 't' (3x1)")
        R, t = nR.mat(), nt.mat()
        if R is None or t is None:
            raise ConfigError(str(path), "R/t", "not matrices", "!!opencv-matrix nodes R (3x3) and t (3x1)")
        return _from_R_t(R, t, str(path))
    finally:
        fs.release()


def _load_toml(path: Path) -> np.ndarray:
    from mirrorbench.config.scene import MountConfig
    from mirrorbench.optics.scene_models import mount_from_config
    from mirrorbench.config.schema import build, read_toml

    data = read_toml(path)
    if "T_body_cam" in data:
        extra = sorted(set(data) - {"T_body_cam"})
        if extra:
            raise ConfigError(str(path), extra[0], data[extra[0]], "only 'T_body_cam' next to a 4x4 T_body_cam")
        return _validate_T(data["T_body_cam"], str(path), "T_body_cam")
    prefix = ""
    if "mount" in data:
        extra = sorted(set(data) - {"mount"})
        if extra:
            raise ConfigError(str(path), extra[0], data[extra[0]], "only a [mount] table")
        data, prefix = data["mount"], "mount."
        if not isinstance(data, dict):
            raise ConfigError(str(path), "mount", data, "a table")
    if not data:
        raise ConfigError(str(path), "T_body_cam", "missing",
                          "T_body_cam (4x4 list) or mount fields lens_position_m, tilt_down_deg, roll_deg, yaw_deg")
    return mount_from_config(build(MountConfig, data, str(path), prefix)).T_body_cam


def load_extrinsic(path=None) -> np.ndarray:
    """``T_body_cam`` (4x4, camera -> body FRD, metres) from a file, or the nominal mount.

    Parameters
    ----------
    path : None (nominal ``CameraMount()``), or a ``.yaml``/``.yml``/``.xml``/``.json`` OpenCV
        FileStorage file, or a ``.toml`` file (see the module docstring for the fields).

    Raises
    ------
    ConfigError naming the file and field (missing file, unknown format, bad shape, not a
    proper rotation, out-of-range mount angles).
    """
    if path is None:
        return default_T_body_cam()
    p = Path(path)
    if not p.is_file():
        raise ConfigError(str(p), "(file)", str(p), "an existing extrinsic file (.yaml, .yml, .xml, .toml)")
    suffix = p.suffix.lower()
    if suffix in _TOML_SUFFIXES:
        return _load_toml(p)
    if suffix in _YAML_SUFFIXES:
        return _load_yaml(p)
    raise ConfigError(str(p), "(suffix)", p.suffix, "one of .yaml .yml .xml .json (OpenCV) or .toml")


def save_extrinsic(path, T_body_cam: np.ndarray) -> Path:
    """Write ``T_body_cam`` to ``path`` (OpenCV YAML/XML by suffix, or TOML), atomically.

    The file is written next to its destination and renamed into place, so a failure never
    leaves a half-written file. Returns the path.
    """
    p = Path(path)
    T = _validate_T(T_body_cam, str(p), "T_body_cam")
    suffix = p.suffix.lower()
    if suffix not in _TOML_SUFFIXES + _YAML_SUFFIXES:
        raise ConfigError(str(p), "(suffix)", p.suffix, "one of .yaml .yml .xml .json (OpenCV) or .toml")
    p.parent.mkdir(parents=True, exist_ok=True)

    def write(tmp):
        if suffix in _TOML_SUFFIXES:
            import tomli_w

            with open(tmp, "wb") as fh:
                fh.write(b"# T_body_cam: OpenCV camera -> body (FRD) coordinates, metres\n")
                tomli_w.dump({"T_body_cam": T.tolist()}, fh)
        else:
            import cv2

            fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
            fs.write("T_body_cam", T)
            fs.release()

    return atomic_write(p, write, suffix=p.suffix)  # OpenCV picks the format by the extension
