"""R-PnP's fast path: the steps of :func:`~.rpnp_solver.rpnp_reference` on Python floats.

For a handful of points (the marker's 4 corners) numpy's per-call overhead (about 1 us per call)
dominates, so scalar arithmetic plus a few LAPACK/OpenCV calls on tiny matrices is several times
faster. :func:`~.rpnp_solver.rpnp` runs this for n <= ``SCALAR_PATH_MAX_POINTS``. The quartic and
cost-derivative coefficients, the Jacobian rows, the Rodrigues coefficients and the Gauss-Newton
stopping rule come from :mod:`.rpnp_common`, as in the reference; tests compare both at the
shipped tolerances. Frames and units as in :mod:`.rpnp_solver`.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from scipy.linalg.lapack import dgeev as _dgeev

from mirrorbench.errors import InputError
from mirrorbench.pose.rpnp_common import (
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


def rpnp_scalar(X: np.ndarray, x: np.ndarray, *, refine: bool = True,
                max_iterations: int = GN_MAX_ITERATIONS) -> tuple[np.ndarray, np.ndarray]:
    """R-PnP on checked (N, 3) / (N, 2) arrays (see :func:`~.rpnp_solver.rpnp`)."""
    R, t, Xl, xl = closed_form_scalar(X, x)
    if refine:
        R, t = refine_scalar(Xl, xl, R, t, max_iterations, GN_STEP_TOL)
    return np.array(R), np.array(t)


def _frame3(ax, ay, az):
    """Rows of the right-handed frame (a, y, z) of :func:`~.rpnp_solver.axis_frame`, as floats."""
    if abs(ay) < abs(az):
        zx, zy, zz = -az, 0.0, ax
    else:
        yx, yy = -ay, ax
        k = 1.0 / math.sqrt(yx * yx + yy * yy)
        yx, yy = yx * k, yy * k
        zx, zy, zz = -az * yy, az * yx, ax * yy - ay * yx
    k = 1.0 / math.sqrt(zx * zx + zy * zy + zz * zz)
    zx, zy, zz = zx * k, zy * k, zz * k
    yx, yy, yz = zy * az - zz * ay, zz * ax - zx * az, zx * ay - zy * ax
    return (ax, ay, az), (yx, yy, yz), (zx, zy, zz)


def closed_form_scalar(X: np.ndarray, x: np.ndarray):
    """Closed-form R-PnP (steps 1-4) on Python floats.

    Returns (R list 3x3, t list 3, object points list, image points list).
    """
    Xl = X.tolist()
    xl = x.tolist()
    n = len(Xl)
    b = []
    q0x, q0y, q0z = Xl[0]
    ext = 0.0  # object extent (L1 distance from the first point), for relative tolerances
    for (u, v), (p0x, p0y, p0z) in zip(xl, Xl):
        k = 1.0 / math.sqrt(u * u + v * v + 1.0)
        b.append((u * k, v * k, k))
        e = abs(p0x - q0x) + abs(p0y - q0y) + abs(p0z - q0z)
        if e > ext:
            ext = e
    # Step 1: the widest bearing pair whose object points do not coincide.
    tiny = (1e-9 * ext) ** 2
    best_c, i1, i2 = math.inf, -1, -1
    for i in range(n):
        bi, Pi = b[i], Xl[i]
        for j in range(i + 1, n):
            bj = b[j]
            c = bi[0] * bj[0] + bi[1] * bj[1] + bi[2] * bj[2]
            if c < best_c:
                Pj = Xl[j]
                d0, d1, d2 = Pi[0] - Pj[0], Pi[1] - Pj[1], Pi[2] - Pj[2]
                if d0 * d0 + d1 * d1 + d2 * d2 > tiny:
                    best_c, i1, i2 = c, i, j
    if i1 < 0:
        raise InputError("rpnp: all object points coincide; the pose is undefined")
    P1, P2 = Xl[i1], Xl[i2]
    p0 = (0.5 * (P1[0] + P2[0]), 0.5 * (P1[1] + P2[1]), 0.5 * (P1[2] + P2[2]))
    ax, ay, az = P2[0] - p0[0], P2[1] - p0[1], P2[2] - p0[2]
    k = 1.0 / math.sqrt(ax * ax + ay * ay + az * az)
    ea, ey, ez = _frame3(ax * k, ay * k, az * k)
    # Step 2: object points in the axis frame and the P3P-like quartics.
    XX = []
    off = 0.0
    for P in Xl:
        d0, d1, d2 = P[0] - p0[0], P[1] - p0[1], P[2] - p0[2]
        q = (ea[0] * d0 + ea[1] * d1 + ea[2] * d2, ey[0] * d0 + ey[1] * d1 + ey[2] * d2,
             ez[0] * d0 + ez[1] * d1 + ez[2] * d2)
        off = max(off, abs(q[1]), abs(q[2]))
        XX.append(q)
    if off <= 1e-9 * ext:
        raise InputError("rpnp: object points are collinear; the pose is undefined")
    v1, v2 = b[i1], b[i2]
    cg1 = best_c
    sg1_2 = 1.0 - cg1 * cg1
    Q1, Q2 = XX[i1], XX[i2]
    D1_2 = (Q1[0] - Q2[0]) ** 2 + (Q1[1] - Q2[1]) ** 2 + (Q1[2] - Q2[2]) ** 2
    F = [0.0] * 8
    for i in range(n):
        if i == i1 or i == i2:
            continue
        vi, Qi = b[i], XX[i]
        cg2 = vi[0] * v1[0] + vi[1] * v1[1] + vi[2] * v1[2]
        cg3 = vi[0] * v2[0] + vi[1] * v2[1] + vi[2] * v2[2]
        D2_2 = (Qi[0] - Q1[0]) ** 2 + (Qi[1] - Q1[1]) ** 2 + (Qi[2] - Q1[2]) ** 2
        D3_2 = (Qi[0] - Q2[0]) ** 2 + (Qi[1] - Q2[1]) ** 2 + (Qi[2] - Q2[2]) ** 2
        for k, term in enumerate(cost_derivative_terms(
                *triangle_quartic(cg1, sg1_2, cg2, cg3, D1_2, D2_2, D3_2))):
            F[k] += term
    ts = _real_minima_fast(F)
    # Steps 3-4 for every candidate; keep the smallest reprojection error.
    best = None
    for t2 in ts:
        d2 = cg1 + t2
        cx_, cy_, cz_ = v2[0] * d2 - v1[0], v2[1] * d2 - v1[1], v2[2] * d2 - v1[2]
        nrm = math.sqrt(cx_ * cx_ + cy_ * cy_ + cz_ * cz_)
        if not nrm > 0.0:
            continue
        Ma, My, Mz = _frame3(cx_ / nrm, cy_ / nrm, cz_ / nrm)
        # M has columns (Ma, My, Mz). Per point the two rows of the linear system are
        # (a, b, -1, 0, u, k) and (a', b', 0, -1, v, k') in (c, s, tx, ty, tz, 1); accumulate
        # D^T D directly (its zero pattern makes that cheap).
        s00 = s01 = s04 = s05 = s11 = s14 = s15 = s44 = s45 = s55 = 0.0
        sa = sa_ = sb = sb_ = su = sv = sk = sk_ = 0.0
        ABC = []
        for (u, v), (xo, yo, zo) in zip(xl, XX):
            A0 = My[0] * yo + Mz[0] * zo
            A1_ = My[1] * yo + Mz[1] * zo
            A2_ = My[2] * yo + Mz[2] * zo
            B0 = Mz[0] * yo - My[0] * zo
            B1 = Mz[1] * yo - My[1] * zo
            B2 = Mz[2] * yo - My[2] * zo
            C0, C1, C2 = Ma[0] * xo, Ma[1] * xo, Ma[2] * xo
            ABC.append((A0, A1_, A2_, B0, B1, B2, C0, C1, C2))
            a, b_, kk = u * A2_ - A0, u * B2 - B0, u * C2 - C0
            a2, b2, k2 = v * A2_ - A1_, v * B2 - B1, v * C2 - C1
            s00 += a * a + a2 * a2
            s01 += a * b_ + a2 * b2
            s04 += a * u + a2 * v
            s05 += a * kk + a2 * k2
            s11 += b_ * b_ + b2 * b2
            s14 += b_ * u + b2 * v
            s15 += b_ * kk + b2 * k2
            s44 += u * u + v * v
            s45 += u * kk + v * k2
            s55 += kk * kk + k2 * k2
            sa += a
            sa_ += a2
            sb += b_
            sb_ += b2
            su += u
            sv += v
            sk += kk
            sk_ += k2
        DtD = np.array([[s00, s01, -sa, -sa_, s04, s05], [s01, s11, -sb, -sb_, s14, s15],
                        [-sa, -sb, n, 0.0, -su, -sk], [-sa_, -sb_, 0.0, n, -sv, -sk_],
                        [s04, s14, -su, -sv, s44, s45], [s05, s15, -sk, -sk_, s45, s55]])
        ok, _, vecs = cv2.eigen(DtD)
        w = vecs[5].tolist()  # eigenvalues descending: the last row is the smallest
        if abs(w[5]) < 1e-300:
            continue
        c, s = w[0] / w[5], w[1] / w[5]
        tx, ty, tz = w[2] / w[5], w[3] / w[5], w[4] / w[5]
        # Step 4: keep the candidate's distances, put the points on the exact bearing rays and
        # re-fit the pose (Procrustes); the candidate with the smallest reprojection error wins.
        Y = []
        for (A0, A1_, A2_, B0, B1, B2, C0, C1, C2), bj in zip(ABC, b):
            px = C0 + c * A0 + s * B0 + tx
            py = C1 + c * A1_ + s * B1 + ty
            pz = C2 + c * A2_ + s * B2 + tz
            r = math.sqrt(px * px + py * py + pz * pz)
            Y.append((bj[0] * r, bj[1] * r, bj[2] * r))
        fit = _procrustes_scalar(Xl, Y)
        if fit is None:
            continue
        if len(ts) == 1:
            return fit[0], fit[1], Xl, xl
        err = _reproj_sq_scalar(fit[0], fit[1], Xl, xl)
        if best is None or err < best[0]:
            best = (err, fit[0], fit[1])
    if best is not None:
        return best[1], best[2], Xl, xl
    raise InputError("rpnp: no valid pose for these correspondences (degenerate configuration)")


_COMPANION = {d: np.eye(d, k=-1) for d in range(1, 8)}


def _real_minima_fast(F: list) -> list:
    """Real roots of F (highest power first, floats) with F' > 0 (all real roots if none)."""
    while F and F[0] == 0.0:
        F = F[1:]
    deg = len(F) - 1
    if deg < 1:
        return []
    C = _COMPANION[deg].copy()
    k = -1.0 / F[0]
    C[0, :] = [f * k for f in F[1:]]
    wr, wi = _dgeev(C, compute_vl=0, compute_vr=0, overwrite_a=1)[:2]
    wr, wi = wr.tolist(), wi.tolist()
    scale = max(max(wr), -min(wr), 1e-300)
    dF = [a * (deg - p) for p, a in enumerate(F[:-1])]
    real, minima = [], []
    for r, i in zip(wr, wi):
        if abs(i) <= REAL_ROOT_IMAG_TOL * scale:
            real.append(r)
            slope = 0.0
            for a in dF:
                slope = slope * r + a
            if slope > 0.0:
                minima.append(r)
    return minima if minima else real


def _procrustes_scalar(Xl, Y):
    """Scalar version of :func:`~.rpnp_solver.procrustes`: (R list 3x3, t list) or None."""
    n = float(len(Xl))
    mx0 = mx1 = mx2 = my0 = my1 = my2 = xx = 0.0
    S00 = S01 = S02 = S10 = S11 = S12 = S20 = S21 = S22 = 0.0
    for (a0, a1, a2), (q0, q1, q2) in zip(Xl, Y):
        mx0 += a0
        mx1 += a1
        mx2 += a2
        my0 += q0
        my1 += q1
        my2 += q2
        xx += a0 * a0 + a1 * a1 + a2 * a2
        S00 += q0 * a0
        S01 += q0 * a1
        S02 += q0 * a2
        S10 += q1 * a0
        S11 += q1 * a1
        S12 += q1 * a2
        S20 += q2 * a0
        S21 += q2 * a1
        S22 += q2 * a2
    k = 1.0 / n
    mx0, mx1, mx2, my0, my1, my2 = mx0 * k, mx1 * k, mx2 * k, my0 * k, my1 * k, my2 * k
    sx = xx - n * (mx0 * mx0 + mx1 * mx1 + mx2 * mx2)  # sum |X - mean|^2
    if not sx > 0:
        return None
    S = np.array([[S00 - n * my0 * mx0, S01 - n * my0 * mx1, S02 - n * my0 * mx2],
                  [S10 - n * my1 * mx0, S11 - n * my1 * mx1, S12 - n * my1 * mx2],
                  [S20 - n * my2 * mx0, S21 - n * my2 * mx1, S22 - n * my2 * mx2]])
    d, U, Vt = cv2.SVDecomp(S)
    d0, d1, d2 = d.ravel().tolist()
    Rl = (U @ Vt).tolist()
    if _det3(Rl) < 0:
        U[:, 2] *= -1.0
        Rl = (U @ Vt).tolist()
        d2 = -d2
    scale = (d0 + d1 + d2) / sx
    if not scale > 0:
        return None
    k = 1.0 / scale
    t = [m * k - (r[0] * mx0 + r[1] * mx1 + r[2] * mx2) for m, r in zip((my0, my1, my2), Rl)]
    return Rl, t


def _det3(R) -> float:
    (a, b, c), (d, e, f), (g, h, i) = R
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)


def _reproj_sq_scalar(R, t, Xl, xl) -> float:
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R
    t0, t1, t2 = t
    e = 0.0
    for (X0, X1, X2), (u, v) in zip(Xl, xl):
        z = r20 * X0 + r21 * X1 + r22 * X2 + t2
        if z <= 0.0:
            return math.inf
        du = (r00 * X0 + r01 * X1 + r02 * X2 + t0) / z - u
        dv = (r10 * X0 + r11 * X1 + r12 * X2 + t1) / z - v
        e += du * du + dv * dv
    return e


def _rotate_left(w, R):
    """exp([w]x) @ R for w (3,) floats and R a 3x3 list (Rodrigues)."""
    wx, wy, wz = w
    a, bb = rodrigues_coefficients(wx * wx + wy * wy + wz * wz)
    E = ((1.0 - bb * (wy * wy + wz * wz), -a * wz + bb * wx * wy, a * wy + bb * wx * wz),
         (a * wz + bb * wx * wy, 1.0 - bb * (wx * wx + wz * wz), -a * wx + bb * wy * wz),
         (-a * wy + bb * wx * wz, a * wx + bb * wy * wz, 1.0 - bb * (wx * wx + wy * wy)))
    c0, c1, c2 = zip(*R)
    return [[e[0] * c0[0] + e[1] * c0[1] + e[2] * c0[2], e[0] * c1[0] + e[1] * c1[1] + e[2] * c1[2],
             e[0] * c2[0] + e[1] * c2[1] + e[2] * c2[2]] for e in E]


def refine_scalar(Xl, xl, R, t, max_iterations: int, tol: float):
    """Gauss-Newton of :func:`~.rpnp_solver.refine_gauss_newton` on Python floats (R, t lists).

    Each pass over the points both evaluates the cost of the current pose and accumulates the
    normal equations for the next step; a step that raises the cost is rejected (the previous
    pose is returned). Stops when the step is below ``tol`` (radians / metres, squared norm).
    """
    cost_prev = math.inf
    R_prev, t_prev = R, t
    n = len(Xl)
    for _ in range(max_iterations + 1):
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R
        t0, t1, t2 = t
        h00 = h01 = h02 = h03 = h04 = h05 = h11 = h12 = h13 = h14 = h15 = 0.0
        h22 = h23 = h24 = h25 = h33 = h35 = h44 = h45 = h55 = 0.0
        g0 = g1 = g2 = g3 = g4 = g5 = cost = 0.0
        for (X0, X1, X2), (u, v) in zip(Xl, xl):
            Wx = r00 * X0 + r01 * X1 + r02 * X2
            Wy = r10 * X0 + r11 * X1 + r12 * X2
            Wz = r20 * X0 + r21 * X1 + r22 * X2
            z = Wz + t2
            if z <= 0.0:
                cost = math.inf
                break
            iz = 1.0 / z
            px = (Wx + t0) * iz
            py = (Wy + t1) * iz
            eu, ev = px - u, py - v
            cost += eu * eu + ev * ev
            (a0, a1, a2, _, _, a5), (b0, b1, b2, _, _, b5) = reprojection_jacobian(px, py, Wx, Wy, Wz, iz)
            h00 += a0 * a0 + b0 * b0
            h01 += a0 * a1 + b0 * b1
            h02 += a0 * a2 + b0 * b2
            h03 += a0 * iz
            h04 += b0 * iz
            h05 += a0 * a5 + b0 * b5
            h11 += a1 * a1 + b1 * b1
            h12 += a1 * a2 + b1 * b2
            h13 += a1 * iz
            h14 += b1 * iz
            h15 += a1 * a5 + b1 * b5
            h22 += a2 * a2 + b2 * b2
            h23 += a2 * iz
            h24 += b2 * iz
            h25 += a2 * a5 + b2 * b5
            h33 += iz * iz
            h35 += iz * a5
            h45 += iz * b5
            h55 += a5 * a5 + b5 * b5
            g0 += a0 * eu + b0 * ev
            g1 += a1 * eu + b1 * ev
            g2 += a2 * eu + b2 * ev
            g3 += iz * eu
            g4 += iz * ev
            g5 += a5 * eu + b5 * ev
        if not (cost < math.inf and cost <= cost_prev):
            return R_prev, t_prev  # the last step did not help: keep the pose before it
        if cost <= GN_COST_FLOOR_PER_POINT * n:  # at the floating-point floor: nothing left to refine
            return R, t
        R_prev, t_prev, cost_prev = R, t, cost
        H = np.array([[h00, h01, h02, h03, h04, h05], [h01, h11, h12, h13, h14, h15],
                      [h02, h12, h22, h23, h24, h25], [h03, h13, h23, h33, 0.0, h35],
                      [h04, h14, h24, 0.0, h33, h45], [h05, h15, h25, h35, h45, h55]])
        ok, delta = cv2.solve(H, np.array([[g0], [g1], [g2], [g3], [g4], [g5]]),
                              flags=cv2.DECOMP_CHOLESKY)
        if not ok:
            return R, t
        d0, d1, d2, d3, d4, d5 = delta.ravel().tolist()
        R = _rotate_left((-d0, -d1, -d2), R)
        t = [t0 - d3, t1 - d4, t2 - d5]
        if gn_step_converged(d0 * d0 + d1 * d1 + d2 * d2 + d3 * d3 + d4 * d4 + d5 * d5, tol):
            return R, t  # converged: this last (tiny) step cannot raise the cost measurably
    return R_prev, t_prev
