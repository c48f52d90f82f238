#!/usr/bin/env python
"""Deterministic R-PnP fingerprint probe for mirrorbench.pose.

Usage: python rpnp_probe.py OUTDIR   (run with PYTHONPATH = the checkout under test)

Generates a fixed set of synthetic PnP problems (numpy.random.default_rng, fixed seeds) and
solves them with the public pose API of the checkout under test:

  A. rpnp(X, x_normalised)           -- 4..12 points  (scalar fast path), planar and not, noisy
  B. rpnp(X, x_normalised)           -- 13..40 points (numpy reference path)
  C. rpnp_reference(X, x)            -- same problems as A (reference path at small n), optional
  D. solve_pose(X, uv_px, camera)    -- the marker square (distorted Tello pixels), rpnp method
  E. solve_mirror_pose(X, uv, cam, mirror_geometry) -- marker seen through the mirror, rpnp,
                                        both conversions (householder, paper)
  F. degenerate / invalid inputs      -- the exception type and message

Outputs in OUTDIR (all byte-deterministic):
  rpnp_<set>.npy    float64 array, one row per problem (NaN where the solver raised)
  rpnp_<set>.txt    the same as text with repr() floats, plus error lines
  rpnp_inputs.npy   hash-free record of the generated inputs (to tell input drift from solver drift)
  rpnp_api.txt      which names were resolved (a rename shows up here)
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import numpy as np


# ----------------------------------------------------------------------------- name resolution
def resolve(candidates):
    """First attribute found among ``[(module, name), ...]``; returns (callable, 'module:name')."""
    for mod, name in candidates:
        try:
            m = importlib.import_module(mod)
        except Exception:
            continue
        f = getattr(m, name, None)
        if f is not None:
            return f, f"{mod}:{name}"
    return None, "MISSING"


RPNP = [("mirrorbench.pose", "rpnp"), ("mirrorbench.pose.rpnp_solver", "rpnp"),
        ("mirrorbench.pose.rpnp", "rpnp"), ("mirrorbench.pose.solver", "rpnp")]
RPNP_REF = [("mirrorbench.pose.rpnp_solver", "rpnp_reference"), ("mirrorbench.pose", "rpnp_reference"),
            ("mirrorbench.pose.rpnp", "rpnp_reference"), ("mirrorbench.pose.rpnp_reference", "rpnp_reference")]
SOLVE_POSE = [("mirrorbench.pose", "solve_pose"), ("mirrorbench.pose.solvers", "solve_pose")]
SOLVE_MIRROR = [("mirrorbench.pose", "solve_mirror_pose"), ("mirrorbench.pose.mirror", "solve_mirror_pose")]
CAMERA = [("mirrorbench.optics.camera", "CameraModel"), ("mirrorbench.optics", "CameraModel")]
MIRROR_MODEL = [("mirrorbench.optics.mirror", "MirrorModel"), ("mirrorbench.optics", "MirrorModel")]
CAMERA_MOUNT = [("mirrorbench.optics.mirror", "CameraMount"), ("mirrorbench.optics", "CameraMount")]


# ----------------------------------------------------------------------------- geometry helpers
def rot(rng, max_deg):
    """A random rotation (axis uniform, angle uniform in [0, max_deg])."""
    a = rng.normal(size=3)
    a /= np.linalg.norm(a)
    th = np.radians(rng.uniform(0.0, max_deg))
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def fr(v) -> str:
    """repr of every float (full precision), deterministic layout."""
    a = np.asarray(v, dtype=float).reshape(-1)
    return "[" + ", ".join(repr(float(x)) for x in a) + "]"


def flat_Rt(R, t):
    return np.concatenate([np.asarray(R, float).reshape(-1), np.asarray(t, float).reshape(-1)])


class Sink:
    def __init__(self, out: Path, name: str, width: int):
        self.out, self.name, self.width = out, name, width
        self.rows, self.lines = [], []

    def ok(self, i, vec, extra=""):
        vec = np.asarray(vec, dtype=float).reshape(-1)
        assert vec.size == self.width, (self.name, vec.size, self.width)
        self.rows.append(vec)
        self.lines.append(f"{i} ok {fr(vec)}{extra}")

    def err(self, i, e):
        self.rows.append(np.full(self.width, np.nan))
        msg = str(e).replace("\n", " ")
        self.lines.append(f"{i} error {type(e).__name__}: {msg}")

    def write(self):
        arr = np.array(self.rows, dtype=np.float64).reshape(-1, self.width)
        np.save(self.out / f"rpnp_{self.name}.npy", arr, allow_pickle=False)
        (self.out / f"rpnp_{self.name}.txt").write_text("\n".join(self.lines) + "\n")


def main(out: Path) -> int:
    out.mkdir(parents=True, exist_ok=True)
    rpnp, n_rpnp = resolve(RPNP)
    rpnp_ref, n_ref = resolve(RPNP_REF)
    solve_pose, n_sp = resolve(SOLVE_POSE)
    solve_mirror, n_sm = resolve(SOLVE_MIRROR)
    CameraModel, n_cam = resolve(CAMERA)
    MirrorModel, n_mm = resolve(MIRROR_MODEL)
    CameraMount, n_cmt = resolve(CAMERA_MOUNT)
    (out / "rpnp_api.txt").write_text(
        "".join(f"{k} = {v}\n" for k, v in [("rpnp", n_rpnp), ("rpnp_reference", n_ref),
                                              ("solve_pose", n_sp), ("solve_mirror_pose", n_sm),
                                              ("CameraModel", n_cam), ("MirrorModel", n_mm),
                                              ("CameraMount", n_cmt)]))
    if rpnp is None:
        print("rpnp_probe: no rpnp function found", file=sys.stderr)
        return 1

    inputs = []  # every generated input, flattened, to prove the problems themselves did not drift

    # ---------------------------------------------------------------- A/B/C: normalised-coordinate R-PnP
    def make_problem(rng, n, planar, noise):
        if planar:
            X = np.column_stack([rng.uniform(-0.3, 0.3, (n, 2)), np.zeros(n)])
        else:
            X = rng.uniform(-0.3, 0.3, (n, 3))
        R = rot(rng, 180.0)
        t = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(1.0, 4.0)])
        Xc = X @ R.T + t
        x = Xc[:, :2] / Xc[:, 2:3] + rng.normal(scale=noise, size=(n, 2))
        return X, x, R, t

    def problem_set(seed, count, n_lo, n_hi):
        """``count`` problems of n_lo..n_hi - 1 points, planar every other one, three noise levels."""
        rng = np.random.default_rng(seed)
        return [make_problem(rng, int(rng.integers(n_lo, n_hi)), bool(i % 2), [0.0, 1e-4, 1e-3][i % 3])
                for i in range(count)]

    small = problem_set(20240611, 160, 4, 13)   # the scalar fast path
    large = problem_set(777, 60, 13, 41)        # the numpy reference path

    W = 12 + 1  # R (9) + t (3) + true-pose error summary (rotation residual norm)
    for name, probs, fn, kw in (("small", small, rpnp, {}),
                                ("large", large, rpnp, {"seed": 3}),
                                ("small_norefine", small[:60], rpnp, {"refine": False}),
                                ("reference", small, rpnp_ref, {})):
        s = Sink(out, name, W)
        for i, (X, x, Rt, tt) in enumerate(probs):
            if name in ("small", "large"):
                inputs.append(np.concatenate([X.reshape(-1), x.reshape(-1), Rt.reshape(-1), tt]))
            if fn is None:
                s.err(i, LookupError("function not found"))
                continue
            try:
                R, t = fn(X, x, **kw)
                s.ok(i, np.concatenate([flat_Rt(R, t), [np.linalg.norm(np.asarray(R) - Rt)]]))
            except Exception as e:  # noqa: BLE001 -- the exception itself is fingerprinted
                s.err(i, e)
        s.write()

    # ---------------------------------------------------------------- D: solve_pose on the marker square, pixels
    cam = CameraModel.tello() if CameraModel is not None else None
    half = 0.125
    square = np.array([[-half, half, 0.0], [half, half, 0.0], [half, -half, 0.0], [-half, -half, 0.0]])
    W2 = 16 + 1 + 1 + 1 + 16  # T (16), reproj err, ambiguous, n_alternatives, first alternative (16 or NaN)

    def pose_row(res):
        alts = list(getattr(res, "alternatives", []) or [])
        alt1 = np.asarray(alts[1], float).reshape(-1) if len(alts) > 1 else np.full(16, np.nan)
        errs = [float(e) for e in (getattr(res, "alternative_errors_px", []) or [])]
        vec = np.concatenate([np.asarray(res.T_cam_marker, float).reshape(-1),
                              [float(res.reproj_error_px), float(bool(res.ambiguous)), float(len(alts))], alt1])
        return vec, f" errs={fr(errs)} method={getattr(res, 'method', None)!r} view={getattr(res, 'view', None)!r}"

    s = Sink(out, "solve_pose", W2)
    rng = np.random.default_rng(4242)
    for i in range(100):
        R = rot(rng, 60.0) @ np.diag([1.0, -1.0, -1.0])  # marker facing the camera (+-60 deg)
        t = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3), rng.uniform(0.6, 4.0)])
        X = square * (0.5 if i % 4 == 3 else 1.0)  # every 4th: the inner-size marker
        try:
            uv = cam.project(X @ R.T + t) + rng.normal(scale=[0.0, 0.3, 1.0][i % 3], size=(4, 2))
            inputs.append(np.concatenate([X.reshape(-1), uv.reshape(-1)]))
            vec, extra = pose_row(solve_pose(X, uv, cam, "rpnp"))
            s.ok(i, vec, extra)
        except Exception as e:  # noqa: BLE001
            s.err(i, e)
    s.write()

    # ---------------------------------------------------------------- E: through the mirror
    geom = None
    try:
        # the mount tilted 10 deg down, positionally (the field was renamed pitch_deg -> tilt_down_deg)
        geom = MirrorModel(tilt_deg=30.0).geometry(CameraMount((0.04, 0.0, 0.0), 10.0))
    except Exception as e:  # noqa: BLE001
        print(f"rpnp_probe: mirror geometry unavailable: {e}", file=sys.stderr)
    G = np.diag([1.0, -1.0, 1.0])
    for conv in ("householder", "paper"):
        s = Sink(out, f"mirror_{conv}", W2)
        rng = np.random.default_rng(9001)
        for i in range(60):
            # The virtual marker (G X) seen by the real camera: in front, facing it.
            Rv = rot(rng, 50.0) @ np.diag([1.0, -1.0, -1.0])
            tv = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.1), rng.uniform(0.8, 3.0)])
            X = square
            try:
                uv = cam.project((X @ G.T) @ Rv.T + tv) + rng.normal(scale=[0.0, 0.5][i % 2], size=(4, 2))
                if conv == "householder":
                    inputs.append(np.concatenate([X.reshape(-1), uv.reshape(-1)]))
                vec, extra = pose_row(solve_mirror(X, uv, cam, geom, "rpnp", conversion=conv))
                s.ok(i, vec, extra)
            except Exception as e:  # noqa: BLE001
                s.err(i, e)
        s.write()

    # ---------------------------------------------------------------- F: invalid inputs (errors fingerprinted)
    s = Sink(out, "invalid", 12)
    bad = [
        (np.zeros((3, 3)), np.zeros((3, 2))),                                      # too few points
        (np.zeros((4, 2)), np.zeros((4, 2))),                                      # wrong shape
        (np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0.0]]), np.array([[0, 0], [0.1, 0], [0.2, 0], [0.3, 0.0]])),  # collinear
        (np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, np.nan]]), np.zeros((4, 2))),  # NaN
        (np.zeros((5, 3)), np.zeros((4, 2))),                                      # count mismatch
    ]
    for i, (X, x) in enumerate(bad):
        try:
            R, t = rpnp(X, x)
            s.ok(i, flat_Rt(R, t))
        except Exception as e:  # noqa: BLE001
            s.err(i, e)
    s.write()

    flat = np.concatenate([np.asarray(v, float).reshape(-1) for v in inputs])
    np.save(out / "rpnp_inputs.npy", flat, allow_pickle=False)
    print(f"rpnp_probe: {len(small)} + {len(large)} + 60 + {len(small)} normalised, 100 pixel, 2 x 60 mirror, "
          f"{len(bad)} invalid problems -> {out}")
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    sys.exit(main(Path(sys.argv[1])))
