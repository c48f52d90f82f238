"""R-PnP: the robust O(n) Perspective-n-Point solver of Li, Xu & Xie (2012), in numpy.

S. Li, C. Xu, M. Xie, "A Robust O(n) Solution to the Perspective-n-Point Problem",
IEEE TPAMI 34(7):1444-1450, 2012. Steps (Section 3 of the paper):

1. Rotation axis: the pair of points whose bearing vectors make the largest angle (the
   "longest projection"); every pair is tried for small ``n``, ``n`` seeded random pairs for
   large ``n`` (as the authors' code does).
2. The object points are moved into a frame whose x axis is that pair's line (origin at its
   midpoint). Each other point forms a P3P-like triangle with the pair, which gives a quartic
   ``f_i(t) = 0`` in one unknown ``t`` (the depth ratio of the pair's end points, shifted by
   cos of their bearing angle). The cost ``sum_i f_i(t)^2`` is of 8th degree; the real roots of
   its 7th-degree derivative with a positive second derivative are the candidate minima.
3. Each candidate fixes the axis direction in the camera; the remaining rotation about the
   axis (``c = cos``, ``s = sin``) and the translation follow from a homogeneous linear system
   (2 rows per point), solved in the total-least-squares sense (smallest eigenvector).
4. The depths are re-imposed on the exact bearing rays and the pose is re-estimated by a
   Procrustes (similarity) alignment; the candidate with the smallest reprojection error
   wins.
5. Gauss-Newton refinement of the reprojection error in normalised coordinates (an addition
   of this implementation; the paper's own code stops at step 4).

Frames and units: ``object_points`` in the object (marker) frame, metres; ``image_points``
normalised (undistorted pixels divided by the focal length, ``x = X_c / Z_c``). Returns
``R`` (3, 3), a proper rotation, and ``t`` (3,) metres, with ``x_cam = R @ X + t``.

This module is the readable reference: :func:`rpnp_reference` runs the five steps above on numpy
arrays, one function per step. :func:`rpnp` is what callers use: for n <=
:data:`SCALAR_PATH_MAX_POINTS` (the marker's 4 corners) it runs the same steps on Python floats
(:mod:`.rpnp_fast`), because numpy's per-call overhead would dominate; above, the reference.
Both build their coefficients, Jacobians and stopping decision with the functions of
:mod:`.rpnp_common`, and the tests check that they agree at the shipped tolerances.
"""

from __future__ import annotations

import numpy as np

from mirrorbench.errors import InputError
from mirrorbench.pose.inputs import check_correspondences
from mirrorbench.pose.rpnp_common import (
    EXHAUSTIVE_AXIS_MAX_POINTS,
    GN_COST_FLOOR_PER_POINT,
    GN_MAX_ITERATIONS,
    GN_STEP_TOL,
    REAL_ROOT_IMAG_TOL,
    cost_derivative_terms,
    gn_step_converged,
    reprojection_jacobian,
    rodrigues_coefficients,
    triangle_quartic,
)

#: Up to this many points :func:`rpnp` runs the scalar fast path (:mod:`.rpnp_fast`).
SCALAR_PATH_MAX_POINTS = 12


def rpnp(object_points, image_points, *, refine: bool = True, seed: int = 0,
         max_iterations: int = GN_MAX_ITERATIONS) -> tuple[np.ndarray, np.ndarray]:
    """Pose of an object from n >= 4 point correspondences (R-PnP, Li, Xu & Xie 2012).

    Parameters
    ----------
    object_points : (N, 3) array, object frame, metres (planar or not, not collinear).
    image_points : (N, 2) array, normalised image coordinates (undistorted, ``X_c / Z_c``).
    refine : run Gauss-Newton on the reprojection error after the closed-form step.
    seed : seeds the random axis-pair sampling used when N > ``EXHAUSTIVE_AXIS_MAX_POINTS``.
    max_iterations : Gauss-Newton iterations at most.

    Returns
    -------
    R : (3, 3) proper rotation (object -> camera); t : (3,) metres; ``x_cam = R @ X + t``.

    Raises
    ------
    InputError
        Wrong shapes, N < 4, non-finite values, or degenerate (collinear) object points.
    """
    X, x = check_correspondences(object_points, image_points, who="rpnp")
    if len(X) <= SCALAR_PATH_MAX_POINTS:
        from mirrorbench.pose import rpnp_fast

        return rpnp_fast.rpnp_scalar(X, x, refine=refine, max_iterations=max_iterations)
    return rpnp_reference(X, x, refine=refine, seed=seed, max_iterations=max_iterations)


def rpnp_reference(object_points, image_points, *, refine: bool = True, seed: int = 0,
                   max_iterations: int = GN_MAX_ITERATIONS) -> tuple[np.ndarray, np.ndarray]:
    """:func:`rpnp` on numpy arrays for any N (the readable reference implementation)."""
    X, x = check_correspondences(object_points, image_points, who="rpnp")
    R, t = closed_form(X, x, seed)
    if refine:
        R, t = refine_gauss_newton(X, x, R, t, max_iterations=max_iterations)
    return R, t


# ----------------------------------------------------------------------------- steps 1-4
def bearings(x: np.ndarray) -> np.ndarray:
    """Unit bearing vectors (N, 3) of normalised image points (N, 2)."""
    b = np.column_stack([x, np.ones(len(x))])
    return b / np.sqrt((b * b).sum(1))[:, None]


def axis_frame(a: np.ndarray) -> np.ndarray:
    """(3, 3) right-handed frame whose first column is the unit vector ``a``.

    The completion follows the paper's code: the helper axis is world y or world z, whichever
    is farther from ``a``, so the frame is a smooth function of ``a`` near the usual cases.
    """
    ax, ay, az = a
    if abs(ay) < abs(az):  # z = a x e_y, y = z x a
        z = np.array([-az, 0.0, ax])
    else:  # y = e_z x a, z = a x y
        y = np.array([-ay, ax, 0.0])
        y /= np.sqrt(y @ y)
        z = np.array([ay * y[2] - az * y[1], az * y[0] - ax * y[2], ax * y[1] - ay * y[0]])
    z /= np.sqrt(z @ z)
    y = np.cross(z, a)
    return np.column_stack([a, y, z])


def choose_axis_pair(X: np.ndarray, b: np.ndarray, seed: int) -> tuple[int, int]:
    """Step 1: indices of the pair with the widest bearing angle (smallest cosine) whose object
    points do not coincide; all pairs up to ``EXHAUSTIVE_AXIS_MAX_POINTS``, else ``n`` seeded
    random pairs (plus the pair (0, 1))."""
    n = len(b)
    scale = np.ptp(X, axis=0).max()
    if n <= EXHAUSTIVE_AXIS_MAX_POINTS:
        G = b @ b.T
        d2 = ((X[:, None, :] - X[None, :, :]) ** 2).sum(-1)
        G[d2 <= (1e-9 * scale) ** 2] = np.inf  # the diagonal and coincident object points
        k = int(np.argmin(G))
        return k // n, k % n
    rng = np.random.default_rng(seed)
    ij = np.vstack([[0, 1], rng.integers(0, n, size=(n, 2))])
    i, j = ij[:, 0], ij[:, 1]
    c = (b[i] * b[j]).sum(1)
    c[((X[i] - X[j]) ** 2).sum(1) <= (1e-9 * scale) ** 2] = np.inf
    k = int(np.argmin(c))
    return int(i[k]), int(j[k])


def closed_form(X: np.ndarray, x: np.ndarray, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Steps 1-4 (the published R-PnP, no refinement) on numpy arrays."""
    Xc = X - X.mean(0)
    sv = np.linalg.svd(Xc, compute_uv=False)
    if sv[1] <= 1e-9 * max(sv[0], 1e-300):
        raise InputError("rpnp: object points are collinear (or coincide); the pose is undefined")
    b = bearings(x)
    i1, i2 = choose_axis_pair(X, b, seed)

    # Object points in the axis frame: origin at the pair's midpoint, x along P_i1 -> P_i2.
    p0 = 0.5 * (X[i1] + X[i2])
    axis = X[i2] - p0
    XX = (X - p0) @ axis_frame(axis / np.sqrt(axis @ axis))

    # Step 2: the P3P-like quartics of the triangles (P_i1, P_i2, P_i), i != i1, i2.
    v1, v2 = b[i1], b[i2]
    cg1 = float(v1 @ v2)
    others = np.ones(len(X), dtype=bool)
    others[[i1, i2]] = False
    vi = b[others]
    Q = triangle_quartic(cg1, 1.0 - cg1 * cg1, vi @ v1, vi @ v2,
                         float(((XX[i1] - XX[i2]) ** 2).sum()),
                         ((XX[others] - XX[i1]) ** 2).sum(1), ((XX[others] - XX[i2]) ** 2).sum(1))
    F = np.array([term.sum() for term in cost_derivative_terms(*Q)])

    # Steps 3-4 for each candidate t; the smallest reprojection error wins.
    best = None
    for t2 in real_minima(F):
        axis_cam = v2 * (cg1 + t2) - v1
        nrm = np.sqrt(axis_cam @ axis_cam)
        if not nrm > 0:
            continue
        R, t = solve_about_axis(axis_frame(axis_cam / nrm), XX, x, X, b)
        if R is None:
            continue
        err = reprojection_sq(R, t, X, x)
        if best is None or err < best[0]:
            best = (err, R, t)
    if best is None:
        raise InputError("rpnp: no valid pose for these correspondences (degenerate configuration)")
    return best[1], best[2]


def real_minima(F: np.ndarray) -> np.ndarray:
    """Real roots of the polynomial F (highest power first) where F' > 0 (cost minima); all
    real roots if none has a positive slope."""
    F = np.trim_zeros(F, "f")
    if len(F) < 2:
        return np.zeros(0)
    deg = len(F) - 1
    companion = np.zeros((deg, deg))
    companion[0, :] = -F[1:] / F[0]
    companion[np.arange(1, deg), np.arange(deg - 1)] = 1.0
    r = np.linalg.eigvals(companion)
    scale = max(np.abs(r.real).max(), 1e-300)
    r = r.real[np.abs(r.imag) <= REAL_ROOT_IMAG_TOL * scale]
    slope = np.polyval(F[:-1] * np.arange(deg, 0, -1), r)
    minima = r[slope > 0]
    return minima if len(minima) else r


def solve_about_axis(M, XX, x, X, b):
    """Step 3 and 4: rotation about the known axis and translation, then a Procrustes re-fit.

    ``M``: the axis frame in the camera (columns). Camera point of object point ``p`` (axis
    frame): ``M @ rot_x(theta) @ p + t``; the projection equations are linear in
    (c, s, tx, ty, tz, 1). Returns (R, t) or (None, None).
    """
    n = len(XX)
    xo, yo, zo = XX[:, 0], XX[:, 1], XX[:, 2]
    A = M[:, 1:2] * yo + M[:, 2:3] * zo      # (3, n): coefficient of c
    B = M[:, 2:3] * yo - M[:, 1:2] * zo      # (3, n): coefficient of s
    C = M[:, 0:1] * xo                       # (3, n): constant part
    u, v = x[:, 0], x[:, 1]
    Dm = np.zeros((2 * n, 6))
    Dm[0::2, 0] = u * A[2] - A[0]
    Dm[0::2, 1] = u * B[2] - B[0]
    Dm[0::2, 2] = -1.0
    Dm[0::2, 4] = u
    Dm[0::2, 5] = u * C[2] - C[0]
    Dm[1::2, 0] = v * A[2] - A[1]
    Dm[1::2, 1] = v * B[2] - B[1]
    Dm[1::2, 3] = -1.0
    Dm[1::2, 4] = v
    Dm[1::2, 5] = v * C[2] - C[1]
    _, V = np.linalg.eigh(Dm.T @ Dm)
    w = V[:, 0]
    if abs(w[5]) < 1e-300:
        return None, None
    w = w / w[5]
    c, s, tvec = w[0], w[1], w[2:5]
    # Camera-frame points with this (not exactly unit) (c, s); keep their distances only and put
    # them on the exact bearing rays, then fit a similarity to the object points.
    Pc = (C + c * A + s * B).T + tvec
    Yc = b * np.sqrt((Pc * Pc).sum(1))[:, None]
    return procrustes(X, Yc)


def procrustes(X: np.ndarray, Y: np.ndarray):
    """Rigid pose (R, t) with the reprojections of ``s R X + t'`` (s: best similarity scale):
    ``t = t' / s`` so that ``R X + t`` projects exactly as the similarity fit does."""
    mx, my = X.mean(0), Y.mean(0)
    Xc, Yc = X - mx, Y - my
    U, d, Vt = np.linalg.svd(Yc.T @ Xc)
    sgn = 1.0 if np.linalg.det(U) * np.linalg.det(Vt) > 0 else -1.0
    U[:, 2] *= sgn
    R = U @ Vt
    d[2] *= sgn
    sx = (Xc * Xc).sum()
    scale = d.sum() / sx if sx > 0 else 1.0
    if not scale > 0:
        return None, None
    return R, (my - scale * (R @ mx)) / scale


def reprojection_sq(R, t, X, x) -> float:
    """Sum of squared reprojection errors (normalised units); inf if a point is behind."""
    P = X @ R.T + t
    z = P[:, 2]
    if (z <= 0).any():
        return np.inf
    r = P[:, :2] / z[:, None] - x
    return float((r * r).sum())


# ----------------------------------------------------------------------------- step 5
def rotation_from_vector(w: np.ndarray) -> np.ndarray:
    """exp([w]x): the rotation by |w| radians about w (Rodrigues)."""
    a, bb = rodrigues_coefficients(float(w @ w))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    return np.eye(3) + a * K + bb * (K @ K)


def refine_gauss_newton(object_points, image_points, R, t, *, max_iterations: int = GN_MAX_ITERATIONS,
                        step_tol: float = GN_STEP_TOL):
    """Gauss-Newton on the normalised reprojection error, pose (R, t) object -> camera.

    Left-multiplicative rotation update ``R <- exp([w]x) R``, additive ``t``. Each pass evaluates
    the cost of the current pose and builds the normal equations for the next step; a step that
    raised the cost is rejected (the pose before it is returned); the loop stops after a step
    that :func:`~.rpnp_common.gn_step_converged` calls tiny, or at the floating-point floor.
    """
    X = np.asarray(object_points, dtype=float)
    x = np.asarray(image_points, dtype=float)
    n = len(X)
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    R_prev, t_prev, cost_prev = R, t, np.inf
    for _ in range(max_iterations + 1):
        W = X @ R.T
        z = W[:, 2] + t[2]
        if (z <= 0).any():
            return R_prev, t_prev
        iz = 1.0 / z
        px, py = (W[:, 0] + t[0]) * iz, (W[:, 1] + t[1]) * iz
        r = np.column_stack([px - x[:, 0], py - x[:, 1]])
        cost = float((r * r).sum())
        if not cost <= cost_prev:
            return R_prev, t_prev  # the last step did not help: keep the pose before it
        if cost <= GN_COST_FLOOR_PER_POINT * n:
            return R, t
        R_prev, t_prev, cost_prev = R, t, cost
        ju, jv = reprojection_jacobian(px, py, W[:, 0], W[:, 1], W[:, 2], iz)
        J = np.stack([np.column_stack(ju), np.column_stack(jv)], axis=1).reshape(2 * n, 6)
        try:
            delta = np.linalg.solve(J.T @ J, J.T @ r.reshape(-1))
        except np.linalg.LinAlgError:
            return R, t
        R = rotation_from_vector(-delta[:3]) @ R
        t = t - delta[3:]
        if gn_step_converged(float(delta @ delta), step_tol):
            return R, t  # converged: this last (tiny) step cannot raise the cost measurably
    return R_prev, t_prev
