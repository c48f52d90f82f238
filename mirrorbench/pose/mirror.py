"""Mirror-view poses: from corners seen in the top (mirror) view to the real marker's pose.

Frames: everything in the real OpenCV camera frame C unless named otherwise; metres.

What the camera sees in the mirror view is the virtual marker ``D X`` (``D`` = the mirror's
Householder reflection ``MirrorGeometry.reflection_T``, improper). Mirror-view corner ``i`` is the image
of the real marker's corner ``i`` (the detectors' contract), so the corners run in mirrored
order and no proper pose maps the printed corners onto them. Two equivalent conversions:

**Householder (default).** Solve the pose of the virtual marker with mirrored object points
``X' = G X``, ``G = diag(1, -1, 1)`` (the marker's y flip): a proper ``T_cam_vmarker`` exists,
because ``D T_cam_marker X_i = (D T_cam_marker G) (G X_i)`` and ``D``, ``G`` are both
improper. Hence ``T_cam_vmarker = D T_cam_marker G`` and, both being involutions,

    T_cam_marker = D @ T_cam_vmarker @ G          (det = (-1)(+1)(-1) = +1).

**The paper's virtual camera (Sensors 2024, 24, 6889, Sec. 3.2, Eqs. 1-10).** A mirror frame
MC on the front (reflective) side: origin at the front-edge centre (slid along x_MC), z along the mirror
normal toward the lens, x along the camera's x axis projected into the mirror plane (the
lateral axis for the nominal mount), y = z x x; the origin is placed so the lens lies in MC's
y-z plane. The back-side frame MV is MC rotated by 180 deg about Y_MC (Eq. 1, ``R0``). The
virtual camera U sits behind the mirror as the camera sits in front: ``T_mv_vcam = T_mc_cam``
(Eqs. 3-4), so ``T_mc_vcam = R0 T_mc_cam`` (Eq. 5) and ``T_cam_vcam = inv(T_mc_cam) R0
T_mc_cam`` (Eqs. 6-7). With the virtual marker's pose from PnP, ``T_vcam_vmarker =
inv(T_cam_vcam) T_cam_vmarker`` (Eq. 8). Eqs. 9-10 state that the real marker sits in the real
camera as the virtual marker sits in the virtual camera; made exact, with the two handedness
flips the paper leaves implicit (R0 is a rotation, so U is the reflected camera with its x_MC
axis reversed, ``H = inv(T_mc_cam) diag(-1, 1, 1, 1) T_mc_cam``; and the virtual marker's
mirrored object points, ``G``):

    T_cam_marker = H @ T_vcam_vmarker @ G.

Why it is exact: R0 = S Fx with S = diag(1, 1, -1) (the reflection in the mirror plane z_MC =
0) and Fx = diag(-1, 1, 1); so ``T_cam_vcam = D H`` where ``H`` is a reflection in a plane
through the lens (the lens has x_MC = 0), and ``T_vcam_vmarker = H D D T_cam_marker G``. For
the nominal mount H = diag(-1, 1, 1, 1): R_RC = Fx R_VU G, t_RC = Fx t_VU. The tests check
both routes against ground truth and each other.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mirrorbench.errors import InputError
from mirrorbench.pose.solvers import PoseResult, check_correspondences, reprojection_rms_px, solve_pose
from mirrorbench.transforms import apply_T, inv_T, make_T, rot_y

#: The virtual marker's frame flip: object points X' = G X (marker y reversed).
T_VMARKER_MARKER = np.diag([1.0, -1.0, 1.0, 1.0])

#: Eq. 1: MV = MC rotated 180 deg about Y_MC.
R0 = rot_y(np.pi).round(15)

CONVERSIONS = ("householder", "paper")


@dataclass(frozen=True)
class PaperMirrorFrames:
    """The paper's mirror and virtual-camera frames (Eqs. 1-7), all 4x4, camera frame C.

    ``T_mc_cam``: real camera in the front mirror frame (R_MC, t_MC of Eq. 2);
    ``T_mc_mv`` = R0 (Eq. 1); ``T_mv_vcam`` = ``T_mc_cam`` (Eqs. 3-4); ``T_mc_vcam`` (Eq. 5);
    ``T_cam_vcam`` (R_CU, t_CU of Eqs. 6-7); ``T_reflected_cam_vcam``: the flip relating U to the reflected
    camera, ``T_cam_vcam = D @ T_reflected_cam_vcam``.
    """

    T_mc_cam: np.ndarray
    T_mc_mv: np.ndarray
    T_mv_vcam: np.ndarray
    T_mc_vcam: np.ndarray
    T_cam_vcam: np.ndarray
    T_reflected_cam_vcam: np.ndarray


def paper_mirror_frames(mirror_geometry) -> PaperMirrorFrames:
    """Build MC, MV and the virtual camera U of the paper from the mirror placement.

    Uses only the mirror plane (normal toward the lens, front-edge centre) and the camera's x
    axis -- not the Householder matrix ``D``.
    """
    g = mirror_geometry
    n = np.asarray(g.normal_cam, dtype=float)
    n = n / np.linalg.norm(n)
    x = np.array([1.0, 0.0, 0.0]) - n[0] * n  # camera x projected into the mirror plane
    if np.linalg.norm(x) < 1e-6:
        x = np.asarray(g.lateral_cam, dtype=float)
    x = x / np.linalg.norm(x)
    y = np.cross(n, x)
    e = np.asarray(g.edge_centre_cam, dtype=float)
    origin = e - (e @ x) * x  # the front-edge centre slid along X_MC until the lens has x_MC = 0
    T_cam_mc = make_T(np.column_stack([x, y, n]), origin)
    T_mc_cam = inv_T(T_cam_mc)
    T_mc_mv = make_T(R0, np.zeros(3))
    T_mv_vcam = T_mc_cam.copy()                       # Eqs. 3-4
    T_mc_vcam = T_mc_mv @ T_mv_vcam                   # Eq. 5
    T_cam_vcam = inv_T(T_mc_cam) @ T_mc_vcam          # Eqs. 6-7
    T_reflected_cam_vcam = inv_T(T_mc_cam) @ np.diag([-1.0, 1.0, 1.0, 1.0]) @ T_mc_cam
    return PaperMirrorFrames(T_mc_cam, T_mc_mv, T_mv_vcam, T_mc_vcam, T_cam_vcam, T_reflected_cam_vcam)


def virtual_to_real_householder(T_cam_vmarker: np.ndarray, mirror_geometry) -> np.ndarray:
    """Real ``T_cam_marker`` from the virtual marker's pose (solved with ``G X``): D T G."""
    return mirror_geometry.reflection_T @ np.asarray(T_cam_vmarker, dtype=float) @ T_VMARKER_MARKER


def virtual_to_real_paper(T_cam_vmarker: np.ndarray, mirror_geometry,
                          frames: PaperMirrorFrames | None = None) -> np.ndarray:
    """Real ``T_cam_marker`` the paper's way (Eqs. 8-10, flips made explicit): H T_U_V G."""
    f = frames or paper_mirror_frames(mirror_geometry)
    T_vcam_vmarker = inv_T(f.T_cam_vcam) @ np.asarray(T_cam_vmarker, dtype=float)  # Eq. 8
    return f.T_reflected_cam_vcam @ T_vcam_vmarker @ T_VMARKER_MARKER                                      # Eqs. 9-10


def _orthonormalise(T: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(T[:3, :3])
    return make_T(U @ Vt, T[:3, 3])


def solve_mirror_pose(object_points, image_points_px, camera, mirror_geometry, method: str = "rpnp",
                      *, conversion: str = "householder", **solver_kw) -> PoseResult:
    """Real marker pose ``T_cam_marker`` from its corners seen in the mirror (top) view.

    Parameters
    ----------
    object_points : (N, 3) real marker corners, marker frame, metres (printed order).
    image_points_px : (N, 2) mirror-view pixels of those corners, same order (corner i = image
        of the real corner i), distorted pixels of ``camera``.
    camera : CameraModel. mirror_geometry : MirrorGeometry (camera frame).
    method : solver for the virtual marker (see :func:`solve_pose`).
    conversion : 'householder' (D T G) or 'paper' (virtual camera, Eqs. 1-10).

    Returns
    -------
    PoseResult with ``T_cam_marker`` the REAL marker in the REAL camera (det R = +1) and
    ``view = 'mirror'``; the alternatives are converted the same way; the reprojection error
    is measured through the mirror (``camera.project(D T X)`` against the input pixels).
    """
    if mirror_geometry is None:
        raise InputError("pose: a mirror-view detection needs the mirror geometry (got None)")
    if conversion not in CONVERSIONS:
        raise InputError(f"pose: unknown mirror conversion {conversion!r}; allowed: {', '.join(CONVERSIONS)}")
    X, uv = check_correspondences(object_points, image_points_px)
    Xv = X * np.array([1.0, -1.0, 1.0])  # G X
    res_v = solve_pose(Xv, uv, camera, method, **solver_kw)
    if conversion == "householder":
        convert = lambda T: virtual_to_real_householder(T, mirror_geometry)  # noqa: E731
    else:
        frames = paper_mirror_frames(mirror_geometry)
        convert = lambda T: virtual_to_real_paper(T, mirror_geometry, frames)  # noqa: E731
    alts = [_orthonormalise(convert(T)) for T in res_v.alternatives]
    D = mirror_geometry.reflection_T
    errs = [reprojection_rms_px(D @ T, X, uv, camera) for T in alts]
    return replace(res_v, T_cam_marker=alts[0], reproj_error_px=errs[0], alternatives=alts,
                   alternative_errors_px=errs, view="mirror")


def solve_detection_pose(detection, camera, mirror_geometry, marker, method: str = "rpnp",
                         *, conversion: str = "householder", **solver_kw) -> PoseResult:
    """Pose of the REAL marker in the REAL camera from one detection (duck-typed).

    ``detection`` needs ``.view`` ('forward' | 'mirror'), ``.marker`` ('outer' | 'inner' |
    'unknown'; unknown is treated as outer) and ``.corners_px`` (4, 2) in original image
    pixels, printed-marker order TL TR BR BL (also in the mirror view). ``marker`` is a
    :class:`~mirrorbench.markers.nested.NestedMarker` giving the corners' 3D model.
    """
    for attr in ("view", "marker", "corners_px"):
        if not hasattr(detection, attr):
            raise InputError(f"pose: detection has no '{attr}' attribute")
    which = "inner" if detection.marker == "inner" else "outer"
    X = marker.corners(which)
    uv = np.asarray(detection.corners_px, dtype=float)
    if uv.shape != (4, 2):
        raise InputError(f"pose: detection corners_px must have shape (4, 2), got {uv.shape}")
    if detection.view == "forward":
        res = solve_pose(X, uv, camera, method, **solver_kw)
        return replace(res, view="forward")
    if detection.view == "mirror":
        return solve_mirror_pose(X, uv, camera, mirror_geometry, method, conversion=conversion,
                                 **solver_kw)
    raise InputError(f"pose: detection view must be 'forward' or 'mirror', got {detection.view!r}")


def mirror_view_pixels(camera, mirror_geometry, T_cam_marker, object_points) -> np.ndarray:
    """Where the real points (marker frame) appear in the mirror view: project(D T X), pixels."""
    return camera.project(apply_T(mirror_geometry.reflection_T @ T_cam_marker, np.asarray(object_points, float)))
