"""What both R-PnP implementations share: the polynomial coefficients, the Jacobian of the
reprojection, the Gauss-Newton stopping rule and its constants.

Every function here works element-wise on Python floats and on numpy arrays alike, so the
readable reference (:mod:`.rpnp_solver`) and the scalar fast path (:mod:`.rpnp_fast`) build the
same numbers with the same code.

Notation of Li, Xu & Xie (2012), Section 3: bearing vectors ``v1``, ``v2`` of the axis pair and
``vi`` of a third point; ``cg1 = v1.v2``, ``cg2 = vi.v1``, ``cg3 = vi.v2`` (cosines of the angles
between the rays); squared object distances ``D1_2 = |P1 P2|^2``, ``D2_2 = |P1 Pi|^2``,
``D3_2 = |P2 Pi|^2`` (metres^2).
"""

from __future__ import annotations

import math

#: Gauss-Newton stops after a step with |delta|^2 below this (delta: radians and metres). Near the
#: optimum each step shrinks by about (corner noise / marker size in the image), ~1e-2 for 1 px
#: on a 100 px marker, so after a 1e-4 step the pose is ~1e-6 from the least-squares optimum:
#: three orders below the pose error the noise itself causes (~1e-2 rad, ~1e-2 m).
GN_STEP_TOL = 1e-8

#: Gauss-Newton iterations at most (the default of :func:`~.rpnp_solver.rpnp`).
GN_MAX_ITERATIONS = 10

#: A cost (sum of squared normalised residuals) below this per point is at the floating-point
#: floor: nothing is left to refine.
GN_COST_FLOOR_PER_POINT = 1e-30

#: Up to this many points every pair is tried for the rotation axis; above, ``n`` random pairs.
EXHAUSTIVE_AXIS_MAX_POINTS = 64

#: Relative imaginary part below which a root of the cost derivative counts as real.
REAL_ROOT_IMAG_TOL = 1e-3


def triangle_quartic(cg1, sg1_2, cg2, cg3, D1_2, D2_2, D3_2):
    """Coefficients (q0..q4, highest power first) of the P3P-like quartic ``f_i(t) = 0``.

    The triangle is (P1, P2, Pi); ``sg1_2 = 1 - cg1^2``; ``t`` is the depth ratio of the axis
    pair's end points shifted by ``cg1`` (the paper's Eq. 4-6, expanded).
    """
    A1 = D2_2 / D1_2
    A2 = A1 * sg1_2 - (1.0 - cg2 * cg2)
    A3 = cg2 * cg3 - cg1
    A4 = cg1 * cg3 - cg2
    A6 = (D3_2 - D1_2 - D2_2) / (2.0 * D1_2)
    A7 = 1.0 - cg1 * cg1 - cg2 * cg2 + cg1 * cg2 * cg3 + A6 * sg1_2
    return (A6 * A6 - A1 * cg3 * cg3,
            2.0 * (A3 * A6 - A1 * A4 * cg3),
            A3 * A3 + 2.0 * A6 * A7 - A1 * A4 * A4 - A2 * cg3 * cg3,
            2.0 * (A3 * A7 - A2 * A4 * cg3),
            A7 * A7 - A2 * A4 * A4)


def cost_derivative_terms(q0, q1, q2, q3, q4):
    """One triangle's share (8 coefficients, highest power first) of ``sum_i f_i f_i'``.

    ``(1/2) d/dt sum_i f_i(t)^2`` is a 7th-degree polynomial: the sum of these terms over the
    triangles. Its real roots with a positive slope are the cost minima (candidate ``t``).
    """
    return (4.0 * q0 * q0,
            7.0 * q0 * q1,
            6.0 * q0 * q2 + 3.0 * q1 * q1,
            5.0 * q0 * q3 + 5.0 * q1 * q2,
            4.0 * q0 * q4 + 4.0 * q1 * q3 + 2.0 * q2 * q2,
            3.0 * q1 * q4 + 3.0 * q2 * q3,
            2.0 * q2 * q4 + q3 * q3,
            q3 * q4)


def reprojection_jacobian(px, py, Wx, Wy, Wz, iz):
    """Rows of d(projection)/d(w, t) for the left update ``R <- exp([w]x) R``, ``t <- t + dt``.

    ``W = R X`` (camera-frame direction of an object point before translation), ``iz = 1 / z``
    of the point ``R X + t``, ``(px, py)`` its projection. Returns ``(ju, jv)``, each the 6
    entries (w0, w1, w2, t0, t1, t2) of the u and v rows.
    """
    return ((-px * Wy * iz, (Wz + px * Wx) * iz, -Wy * iz, iz, 0.0 * iz, -px * iz),
            (-(Wz + py * Wy) * iz, py * Wx * iz, Wx * iz, 0.0 * iz, iz, -py * iz))


def gn_step_converged(step_sq: float, step_tol: float = GN_STEP_TOL) -> bool:
    """The one stopping rule of both Gauss-Newton loops: the step just taken was tiny.

    ``step_sq`` is |delta|^2 (radians^2 + metres^2). A step that raised the cost is rejected
    before this test (the loops keep the pose before it).
    """
    return step_sq < step_tol


def rodrigues_coefficients(theta_sq: float) -> tuple[float, float]:
    """(sin th / th, (1 - cos th) / th^2) for th^2 = ``theta_sq``, with their series near 0:
    ``exp([w]x) = I + a [w]x + b [w]x^2``."""
    if theta_sq < 1e-16:
        return 1.0 - theta_sq / 6.0, 0.5 - theta_sq / 24.0
    th = math.sqrt(theta_sq)
    return math.sin(th) / th, (1.0 - math.cos(th)) / theta_sq
