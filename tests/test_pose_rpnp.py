"""R-PnP (Li, Xu & Xie 2012) against ground truth, OpenCV's IPPE_SQUARE and LM refinement."""

import cv2
import numpy as np
import pytest

import mirrorbench.pose.rpnp_solver as rs
from mirrorbench.pose import rpnp_fast
from mirrorbench.pose.rpnp_common import GN_STEP_TOL
from mirrorbench.errors import InputError
from mirrorbench.pose import rpnp

F_PX = 917.5  # Tello-like focal length, for pixel-sized noise
SIDE = 0.25
SQUARE = np.array([[-SIDE / 2, SIDE / 2, 0], [SIDE / 2, SIDE / 2, 0], [SIDE / 2, -SIDE / 2, 0],
                   [-SIDE / 2, -SIDE / 2, 0]])


def rot_err(Ra, Rb):
    """Relative rotation angle from the chordal distance (accurate for tiny angles, unlike acos)."""
    c = np.linalg.norm(Ra - Rb) / (2 * np.sqrt(2))
    return 2 * np.arcsin(min(c, 1.0))


def random_rotation(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def planar_problem(rng):
    """A marker facing the camera within 60 deg, 0.5-3 m away, inside a ~60 deg field."""
    while True:
        R = random_rotation(rng)
        if R[2, 2] < -0.5:  # marker z (out of the face) points back toward the camera
            break
    z = rng.uniform(0.5, 3.0)
    t = np.array([rng.uniform(-0.4, 0.4) * z, rng.uniform(-0.3, 0.3) * z, z])
    return R, t


def project(R, t, X):
    P = X @ R.T + t
    return P[:, :2] / P[:, 2:]


def check_rotation(R):
    assert R.shape == (3, 3)
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-9)


def test_planar_four_points_noise_free_exact():
    rng = np.random.default_rng(11)
    worst_r = worst_t = 0.0
    for _ in range(200):
        R, t = planar_problem(rng)
        Re, te = rpnp(SQUARE, project(R, t, SQUARE))
        check_rotation(Re)
        worst_r = max(worst_r, rot_err(R, Re))
        worst_t = max(worst_t, np.linalg.norm(te - t))
    assert worst_r < 1e-6 and worst_t < 1e-6


def test_planar_general_points_noise_free():
    rng = np.random.default_rng(12)
    for n in (4, 5, 8, 15):
        for _ in range(20):
            R, t = planar_problem(rng)
            X = np.column_stack([rng.uniform(-0.3, 0.3, (n, 2)), np.zeros(n)])
            Re, te = rpnp(X, project(R, t, X))
            assert rot_err(R, Re) < 1e-6 and np.linalg.norm(te - t) < 1e-6


@pytest.mark.parametrize("n", [6, 9, 12, 13, 20])
def test_non_planar_noise_free(n):
    """n <= 12 runs the scalar path, n > 12 the numpy path: both must be exact."""
    rng = np.random.default_rng(100 + n)
    for _ in range(25):
        R = random_rotation(rng)
        t = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(2.0, 4.0)])
        X = rng.uniform(-0.5, 0.5, (n, 3))
        Re, te = rpnp(X, project(R, t, X))
        check_rotation(Re)
        assert rot_err(R, Re) < 1e-6 and np.linalg.norm(te - t) < 1e-6


def test_fast_path_matches_the_reference_closed_form():
    """Steps 1-4 on Python floats (the fast path) and on numpy (the reference) agree."""
    rng = np.random.default_rng(5)
    for n in (4, 7, 10, 12):
        for _ in range(10):
            R, t = planar_problem(rng)
            X = rng.uniform(-0.3, 0.3, (n, 3))
            x = project(R, t, X) + rng.normal(0, 1.0 / F_PX, (n, 2))
            Rs, ts, _, _ = rpnp_fast.closed_form_scalar(X, x)
            Rv, tv = rs.closed_form(X, x, 0)
            assert np.abs(np.array(Rs) - Rv).max() < 1e-11 and np.abs(np.array(ts) - tv).max() < 1e-11


def test_fast_path_matches_the_reference_at_the_shipped_tolerance():
    """rpnp() as shipped (fast path, default stopping rule) against rpnp_reference() as shipped:
    the same steps and the same Gauss-Newton stopping decision give the same pose."""
    rng = np.random.default_rng(15)
    worst = 0.0
    for n in (4, 4, 5, 8, 12):
        for _ in range(20):
            R, t = planar_problem(rng)
            X = rng.uniform(-0.3, 0.3, (n, 3)) if n > 4 else SQUARE
            x = project(R, t, X) + rng.normal(0, 1.0 / F_PX, (n, 2))
            Rf, tf = rpnp(X, x)
            Rr, tr = rs.rpnp_reference(X, x)
            worst = max(worst, np.abs(Rf - Rr).max(), np.abs(tf - tr).max())
    assert worst < 1e-11


def test_refinement_paths_take_the_same_steps():
    """From the same start both Gauss-Newton loops stop after the same step, for every budget."""
    rng = np.random.default_rng(10)
    R, t = planar_problem(rng)
    X = rng.uniform(-0.3, 0.3, (8, 3))
    x = project(R, t, X) + rng.normal(0, 1.0 / F_PX, (8, 2))
    R0, t0 = rs.rpnp_reference(X, x, refine=False)
    R0 = rs.rotation_from_vector(np.array([0.02, -0.01, 0.03])) @ R0  # start off the optimum
    t0 = t0 + np.array([0.01, 0.0, -0.02])
    for iterations in (1, 2, 3, 10):
        Ra, ta = rs.refine_gauss_newton(X, x, R0, t0, max_iterations=iterations)
        Rb, tb = rpnp_fast.refine_scalar(X.tolist(), x.tolist(), R0.tolist(), t0.tolist(), iterations,
                                         GN_STEP_TOL)
        assert np.abs(Ra - np.array(Rb)).max() < 1e-12 and np.abs(ta - np.array(tb)).max() < 1e-12


def test_many_points_sampling_is_seeded():
    rng = np.random.default_rng(7)
    n = 200  # above EXHAUSTIVE_AXIS_MAX_POINTS: the axis pair is sampled
    R = random_rotation(rng)
    t = np.array([0.1, -0.2, 3.0])
    X = rng.uniform(-0.5, 0.5, (n, 3))
    x = project(R, t, X) + rng.normal(0, 0.5 / F_PX, (n, 2))
    a = rpnp(X, x, seed=3, refine=False)
    b = rpnp(X, x, seed=3, refine=False)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    Re, te = rpnp(X, x, seed=3)
    assert rot_err(R, Re) < 2e-3 and np.linalg.norm(te - t) < 5e-3


def test_noise_within_twice_ippe_square():
    """1 px corner noise: median rotation/translation errors within 2x of OpenCV IPPE_SQUARE's."""
    rng = np.random.default_rng(2024)
    er, et, ir, it = [], [], [], []
    for _ in range(300):
        R, t = planar_problem(rng)
        x = project(R, t, SQUARE) + rng.normal(0, 1.0 / F_PX, (4, 2))
        Re, te = rpnp(SQUARE, x)
        check_rotation(Re)
        er.append(rot_err(R, Re))
        et.append(np.linalg.norm(te - t))
        ok, rv, tv = cv2.solvePnP(SQUARE, x.reshape(-1, 1, 2), np.eye(3), None,
                                  flags=cv2.SOLVEPNP_IPPE_SQUARE)
        assert ok
        ir.append(rot_err(R, cv2.Rodrigues(rv)[0]))
        it.append(np.linalg.norm(tv.ravel() - t))
    assert np.median(er) <= 2.0 * np.median(ir)
    assert np.median(et) <= 2.0 * np.median(it)


def test_refinement_reaches_the_least_squares_optimum():
    """Gauss-Newton ends where OpenCV's Levenberg-Marquardt (an independent optimiser) ends."""
    rng = np.random.default_rng(9)
    for _ in range(20):
        R, t = planar_problem(rng)
        x = project(R, t, SQUARE) + rng.normal(0, 1.0 / F_PX, (4, 2))
        R0, t0 = rpnp(SQUARE, x, refine=False)
        R1, t1 = rpnp(SQUARE, x)
        rv, tv = cv2.solvePnPRefineLM(SQUARE, x, np.eye(3), None, cv2.Rodrigues(R0)[0],
                                      t0.reshape(3, 1).copy(),
                                      criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 200, 1e-15))

        def cost(R_, t_):
            return ((project(R_, t_, SQUARE) - x) ** 2).sum()

        c_lm = cost(cv2.Rodrigues(rv)[0], tv.ravel())
        assert cost(R1, t1) <= cost(R0, t0) + 1e-18
        assert cost(R1, t1) <= c_lm * (1 + 1e-6) + 1e-20


@pytest.mark.parametrize("X, x", [
    (SQUARE[:3], np.zeros((3, 2))),                       # N < 4
    (SQUARE, np.zeros((3, 2))),                           # length mismatch
    (SQUARE[:, :2], np.zeros((4, 2))),                    # wrong object shape
    (SQUARE, np.zeros((4, 3))),                           # wrong image shape
    (SQUARE, np.array([[0, 0], [0.1, 0], [np.nan, 0], [0, 0.1]])),  # NaN
    (np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0.0]]), np.array([[0, 0], [.1, 0], [.2, 0], [.3, 0.0]])),
    (np.zeros((4, 3)), np.array([[0, 0], [.1, 0], [.2, 0], [.3, 0.0]])),  # coincident
    ("abc", np.zeros((4, 2))),
])
def test_bad_input_raises_input_error(X, x):
    with pytest.raises(InputError):
        rpnp(X, x)
