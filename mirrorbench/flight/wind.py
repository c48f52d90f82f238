"""Wind: none, steady, or steady plus Dryden (MIL-F-8785C) or Gauss-Markov gusts. World frame
(x forward, y left, z up), m/s.

Dryden, low altitude (MIL-F-8785C; the MathWorks Dryden block documents the same forms), with
the height h in feet (floored at ``min_height_m``):

- scale lengths ``L_w = h``, ``L_u = L_v = h / (0.177 + 0.000823 h)^1.2`` (ft);
- intensities ``sigma_w = 0.1 W20`` (W20: wind speed at 20 ft), ``sigma_u = sigma_v = sigma_w /
  (0.177 + 0.000823 h)^0.4``;
- forming filters driven by unit white noise, with ``T = L / V``:
  ``H_u(s) = sigma_u sqrt(2 L_u / (pi V)) / (1 + T_u s)`` and
  ``H_v(s) = sigma_v sqrt(L_v / (pi V)) (1 + sqrt(3) T_v s) / (1 + T_v s)^2`` (and w as v).
  Here each filter is scaled so that its stationary standard deviation is exactly ``sigma``
  (the normalisation of the PSD differs between texts; the shape and sigma are what matter).
- The frozen-turbulence mapping needs an airspeed; at hover it degenerates, so
  ``V = max(|v - w_steady|, v_min_mps)`` with ``v_min_mps = 1`` m/s, as small-UAV implementations
  do (goromal/wind-dynamics).

Each filter is discretised exactly (matrix exponential, Van Loan for the noise covariance) at the
update step ``dt_s`` (default 20 ms), and the wind is held between updates. ``u`` blows along the
steady wind's direction (world x without one), ``v`` across it, ``w`` up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mirrorbench.config.schema import spec
from mirrorbench.errors import ConfigError

FT = 0.3048
KINDS = ("none", "steady", "dryden", "gauss_markov")


@dataclass(frozen=True)
class WindConfig:
    """``[wind]``: a preset, or the kind and its parameters (world frame)."""

    preset: str = spec("", doc="indoor | outdoor_light | outdoor_moderate (sets the fields below); '' = as given")
    kind: str = spec("none", choices=KINDS)
    steady_mps: float = spec(0.0, lo=0.0, hi=30.0, doc="mean wind speed")
    direction_deg: float = spec(90.0, lo=-360.0, hi=360.0,
                                doc="direction the wind blows TOWARD, from world +x toward +y (90: a crosswind "
                                    "blowing to the drone's left)")
    w20_mps: float = spec(0.0, lo=0.0, hi=30.0, doc="Dryden intensity: wind speed at 20 ft")
    min_height_m: float = spec(0.3, lo=0.05, hi=10.0, doc="floor on h in the Dryden formulas")
    v_min_mps: float = spec(1.0, lo=0.1, hi=10.0, doc="minimum airspeed of the frozen-field mapping")
    dt_s: float = spec(0.02, lo=0.001, hi=1.0, doc="gust update step")


#: Presets: deliberately mild, since W20 of 15 kt ("light" in MIL-F-8785C) would blow an 80 g
#: drone away (assumption: the paper's outdoor day is not characterised).
PRESETS = {
    "none": {"kind": "none"},
    "indoor": {"kind": "none"},
    "outdoor_light": {"kind": "dryden", "steady_mps": 1.0, "w20_mps": 3.0},
    "outdoor_moderate": {"kind": "dryden", "steady_mps": 2.0, "w20_mps": 5.0},
}


def resolve(cfg: WindConfig, source: str = "[wind]") -> WindConfig:
    """Apply ``cfg.preset`` (if any) to the fields."""
    if not cfg.preset:
        return cfg
    if cfg.preset not in PRESETS:
        raise ConfigError(source, "wind.preset", cfg.preset, "one of " + ", ".join(PRESETS))
    import dataclasses

    return dataclasses.replace(cfg, **PRESETS[cfg.preset], preset="")


def dryden_scales(height_m: float, w20_mps: float, min_height_m: float = 0.3) -> dict:
    """Low-altitude Dryden scale lengths (m) and intensities (m/s) at ``height_m``."""
    h = max(float(height_m), min_height_m) / FT
    k = 0.177 + 0.000823 * h
    L_u = h / k ** 1.2 * FT
    L_w = h * FT
    s_w = 0.1 * w20_mps
    s_u = s_w / k ** 0.4
    return {"L_u": L_u, "L_v": L_u, "L_w": L_w, "sigma_u": s_u, "sigma_v": s_u, "sigma_w": s_w}


def _filter_ss(kind: str, T: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) of the unscaled forming filter (unit white-noise input, output y = C x)."""
    if kind == "first":  # 1 / (1 + T s)
        return np.array([[-1.0 / T]]), np.array([[1.0 / T]]), np.array([[1.0]])
    # (1 + sqrt(3) T s) / (1 + T s)^2 = (1 + a s) / (T^2 s^2 + 2 T s + 1): controllable form
    a = math.sqrt(3.0) * T
    A = np.array([[0.0, 1.0], [-1.0 / T**2, -2.0 / T]])
    B = np.array([[0.0], [1.0 / T**2]])
    C = np.array([[1.0, a]])
    return A, B, C


def _discretise(A, B, C, sigma: float, dt: float):
    """Exact discretisation (Van Loan) scaled so the stationary output std is ``sigma``.
    Returns (Ad, L) with x_{k+1} = Ad x_k + L n_k, n_k ~ N(0, I), and the output row C_scaled."""
    from scipy.linalg import expm, solve_continuous_lyapunov

    n = A.shape[0]
    Q = B @ B.T
    P = solve_continuous_lyapunov(A, -Q)  # stationary covariance for unit-intensity noise
    var = float((C @ P @ C.T)[0, 0])
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n], M[:n, n:], M[n:, n:] = -A, Q, A.T
    E = expm(M * dt)
    Ad = E[n:, n:].T
    Qd = Ad @ E[:n, n:]
    Qd = 0.5 * (Qd + Qd.T)
    w, V = np.linalg.eigh(Qd)
    L = V @ np.diag(np.sqrt(np.clip(w, 0.0, None)))
    return Ad, L, C * (sigma / math.sqrt(var)), P


class WindModel:
    """Wind velocity along a flight (world frame). Call :meth:`velocity` with non-decreasing ``t``.

    ``velocity(t, p, v)``: ``p`` the drone's position (for its height), ``v`` its ground velocity
    (for the Dryden airspeed).
    """

    def __init__(self, cfg: WindConfig | None = None, seed: int = 0):
        self.cfg = resolve(cfg or WindConfig())
        c = self.cfg
        th = math.radians(c.direction_deg)
        self.R = np.array([[math.cos(th), -math.sin(th), 0.0], [math.sin(th), math.cos(th), 0.0], [0, 0, 1.0]])
        self.w_steady = (self.R @ np.array([c.steady_mps, 0.0, 0.0])) if c.kind != "none" else np.zeros(3)
        self._rng = np.random.default_rng([int(seed), 0x57])
        self._t_next = -math.inf
        self._gust = np.zeros(3)
        self._states: np.ndarray | None = None
        self._buf, self._buf_i = None, 0
        self._cache_key = None
        self._models = None

    def _models_for(self, height_m: float, V: float):
        """Block-diagonal (Ad, L, C, P0) of the three forming filters at this height and airspeed."""
        from scipy.linalg import block_diag

        key = (round(max(height_m, self.cfg.min_height_m), 1), round(V, 1))
        if key != self._cache_key:
            sc = dryden_scales(key[0], self.cfg.w20_mps, self.cfg.min_height_m)
            Vk = max(key[1], self.cfg.v_min_mps)
            parts = []
            for axis in ("u", "v", "w"):
                T = sc["L_" + axis] / Vk
                kind = "first" if (axis == "u" or self.cfg.kind == "gauss_markov") else "second"
                parts.append(_discretise(*_filter_ss(kind, T), sc["sigma_" + axis], self.cfg.dt_s))
            Ad = block_diag(*[q[0] for q in parts])
            L = block_diag(*[q[1] for q in parts])
            C = block_diag(*[q[2] for q in parts])
            P0 = block_diag(*[q[3] for q in parts])
            if self._states is not None and self._states.shape[0] != Ad.shape[0]:
                self._states = None
            self._models, self._cache_key = (Ad, L, C, P0), key
        return self._models

    def _noise(self, n: int) -> np.ndarray:
        if self._buf is None or self._buf_i >= len(self._buf):
            self._buf, self._buf_i = self._rng.normal(0.0, 1.0, (1024, n)), 0
        self._buf_i += 1
        return self._buf[self._buf_i - 1]

    def velocity(self, t: float, p=None, v=None) -> np.ndarray:
        c = self.cfg
        if c.kind in ("none", "steady"):
            return self.w_steady.copy()
        if t >= self._t_next:
            h = float(p[2]) if p is not None else 1.5
            vv = np.zeros(3) if v is None else np.asarray(v, float)
            V = max(float(np.linalg.norm(vv - self.w_steady)), c.v_min_mps)
            Ad, L, C, P0 = self._models_for(h, V)
            n = Ad.shape[0]
            if self._states is None:  # start in the stationary distribution
                self._states = np.linalg.cholesky(P0 + 1e-15 * np.eye(n)) @ self._noise(n)
            self._gust = self.R @ (C @ self._states)
            self._states = Ad @ self._states + L @ self._noise(n)
            self._t_next = (t if self._t_next == -math.inf else self._t_next) + c.dt_s
            while self._t_next <= t:
                self._t_next += c.dt_s
        return self.w_steady + self._gust

    def sample(self, duration_s: float, height_m: float = 1.5) -> tuple[np.ndarray, np.ndarray]:
        """(t, w) sampled every ``dt_s`` for ``duration_s`` at a fixed height, drone at rest."""
        n = int(round(duration_s / self.cfg.dt_s))
        t = np.arange(n) * self.cfg.dt_s
        p = np.array([0.0, 0.0, height_m])
        return t, np.array([self.velocity(ti, p, np.zeros(3)) for ti in t])
