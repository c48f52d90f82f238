"""Calibrate the stream's free parameters on the real-stream facts (``mirrorbench realism stream --fit``).

Three parameters are not given by a spec or by physics, and each is fitted to the one real-stream
fact it moves most (the others move it little; the fit runs them in this order, then checks all):

===============================  ============================  ==================================
parameter                        fact (median of 4 units)       why this one
===============================  ============================  ==================================
``sensor.mtf.aberration_sigma_um``  edge 10-90 % width, 2.21 px    diffraction, pixel aperture and
                                                               demosaic are physics; the lens's
                                                               residual blur is not published
``video.bitrate_bps``            7x7 std in white squares,     the encoder quantises flat noise
                                 0.49 DN                       away below a bit budget; the Tello
                                                               picks 1-5 Mbit/s (``setbitrate``)
``sensor.isp.black_offset``      black-square level, 15.5 DN   toner on paper is ~5 % of paper
                                                               (+ glare): the ISP's toe crushes it
===============================  ============================  ==================================

All are measured in the encoder's steady state (after its first GOP). Each is found by bisection on its bracket (the quantity is monotone in it), measuring the same
renders through the full pipeline as :mod:`mirrorbench.bench.stream_realism` does. Noise
reduction stays at its default: with the encoder's rate free, the facts cannot tell the two apart.
"""

from __future__ import annotations

import numpy as np

from mirrorbench.bench.stream_realism import measure_stream, read_real_stream

#: (parameter, fact, bracket, quantity rises with the parameter?, (frames, warmup) per measurement).
#: Every quantity is measured in the encoder's steady state, after its first GOP: its P-frames keep
#: less flat noise and blur edges more than the first frames (edge 2.38 px in the steady state
#: where the first frames read 2.21 at the same lens blur).
FIT_PLAN = (
    ("video.bitrate_bps", "white_std_dn", (3.0e6, 5.0e6), True, (45, 30)),
    ("sensor.mtf.aberration_sigma_um", "edge_10_90_px", (0.0, 1.5), True, (45, 30)),
    ("sensor.isp.black_offset", "black_dn", (0.0, 0.03), False, (45, 30)),
)


def real_targets(real=None) -> dict:
    """The median over the real units of each quantity."""
    real = real or read_real_stream()
    return {plan[1]: float(np.median([u[plan[1]] for u in real])) for plan in FIT_PLAN}


def _measure(scene, boards, overrides, frames, warmup, seed) -> dict:
    s = scene.with_overrides([f"{k}={v!r}" if isinstance(v, str) else f"{k}={v}" for k, v in overrides.items()])
    rows = [measure_stream(s, b, frames=frames, warmup=warmup, seed=seed) for b in boards]
    return {q: float(np.mean([r[q] for r in rows])) for q in ("edge_10_90_px", "white_std_dn", "black_dn", "white_dn")}


def fit_stream(scene, boards, frames: int = 60, warmup: int = 30, seed: int = 0, steps: int = 6,
               log=print) -> dict:
    """Fit the parameters of :data:`FIT_PLAN` in order; returns ``{parameter: value}`` and, under
    ``"_measured"``, the quantities the fitted stream gives (mean over the distances)."""
    targets = real_targets()
    fitted: dict = {}
    for param, fact, (lo, hi), rising, (nf, nw) in FIT_PLAN:
        target = targets[fact]
        m_lo = _measure(scene, boards, {**fitted, param: lo}, nf, nw, seed)[fact]
        m_hi = _measure(scene, boards, {**fitted, param: hi}, nf, nw, seed)[fact]
        log(f"fit {param}: {fact} {m_lo:.3f} at {lo:g}, {m_hi:.3f} at {hi:g}; target {target:g}", flush=True)
        below = (lambda m: m < target) if rising else (lambda m: m > target)
        if below(m_hi) or not below(m_lo):  # the target lies outside the bracket: take the nearer end
            val = hi if below(m_hi) else lo
            log(f"fit {param}: target outside the bracket; {val:g} (the bracket's end)", flush=True)
        else:
            for _ in range(steps):
                mid = 0.5 * (lo + hi)
                m = _measure(scene, boards, {**fitted, param: mid}, nf, nw, seed)[fact]
                log(f"fit {param}: {fact} {m:.3f} at {mid:.4g}", flush=True)
                lo, hi = (mid, hi) if below(m) else (lo, mid)
            val = 0.5 * (lo + hi)
        fitted[param] = float(val)
    fitted["_measured"] = _measure(scene, boards, dict(fitted), frames, warmup, seed)
    fitted["_targets"] = targets
    return fitted
