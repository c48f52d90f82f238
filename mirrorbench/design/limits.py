"""The fast level's detection model: the calibrated stream's measured limits as a rate curve.

Source: ``reports/realism_limits/limits.csv`` (``mirrorbench realism limits``): per dictionary and
view angle (0 deg face-on, 45 deg turned about the vertical), the marker side in pixels (the
image's vertical side, i.e. the one the turn does not shorten) at which the default ArUco
detector finds the marker in 50 % and 90 % of stream frames, with 95 % intervals, from a binomial
GLM of the rate on log(side).

Model (stated, not fitted here):

- size: ``g`` = the square root of the marker's projected area in pixels, foreshortening
  ``c`` = short side / long side of its image. At 45 deg the measured vertical side ``L`` has area
  ``L^2 cos 45``, so its threshold on ``g`` is ``L sqrt(cos 45)``: the limits.csv thresholds on ``g``
  are nearly the same at both angles (nested 19.9 vs 18.5 px), which is why ``g`` is the size.
- threshold ``T_q(c)`` for q = 0.5, 0.9: linear in ``c`` between the 0 deg (c = 1) and the 45 deg
  (c = 0.707) values; held at the 45 deg value below c = 0.707 (a floor marker seen in the forward
  view has c ~ 0.15-0.4: OUTSIDE the measured angles -- the rendered level checks it).
- rate: the GLM's form through the two thresholds, ``p = expit(b log(g / T50))`` with
  ``b = logit(0.9) / log(T90 / T50)``; the interval band uses the thresholds' interval ends.
- defocus: where the thin lens's blur circle is wider than one code cell along the short side
  (side / cells across), the code is unreadable: ``p = 0``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mirrorbench.errors import ConfigError

COS45 = math.cos(math.radians(45.0))
LOGIT90 = math.log(0.9 / 0.1)


@dataclass(frozen=True)
class Thresholds:
    """Thresholds on ``g`` (px) at c = 1 and c = cos 45, for q = 0.5 and 0.9."""

    t50_0: float
    t50_45: float
    t90_0: float
    t90_45: float

    def at(self, c):
        c = np.clip(np.asarray(c, float), COS45, 1.0)
        w = (c - COS45) / (1.0 - COS45)   # 1 at face-on, 0 at 45 deg and below
        return self.t50_45 + w * (self.t50_0 - self.t50_45), self.t90_45 + w * (self.t90_0 - self.t90_45)


@dataclass(frozen=True)
class DetectionModel:
    """Per-dictionary thresholds (``nominal``, ``easy`` = lower interval ends, ``hard`` = upper)."""

    nominal: dict
    easy: dict
    hard: dict
    source: str

    @classmethod
    def from_csv(cls, path) -> "DetectionModel":
        import pandas as pd

        df = pd.read_csv(path)
        need = {"dictionary", "view_angle_deg", "side_px_50", "side_px_90", "side_px_50_lo", "side_px_50_hi",
                "side_px_90_lo", "side_px_90_hi"}
        if not need <= set(df.columns):
            raise ConfigError(str(path), "(columns)", sorted(set(df.columns)), "limits.csv columns " + ", ".join(sorted(need)))
        out = {"nominal": {}, "easy": {}, "hard": {}}
        for dic, g in df.groupby("dictionary"):
            rows = {round(float(a)): r for a, r in zip(g["view_angle_deg"], g.to_dict("records"))}
            if not {0, 45} <= set(rows):
                continue
            for kind, suf in (("nominal", ""), ("easy", "_lo"), ("hard", "_hi")):
                r0, r45 = rows[0], rows[45]
                out[kind][dic] = Thresholds(
                    t50_0=float(r0[f"side_px_50{suf}"]), t50_45=float(r45[f"side_px_50{suf}"]) * math.sqrt(COS45),
                    t90_0=float(r0[f"side_px_90{suf}"]), t90_45=float(r45[f"side_px_90{suf}"]) * math.sqrt(COS45))
        return cls(nominal=out["nominal"], easy=out["easy"], hard=out["hard"], source=str(path))

    def rate(self, dictionary: str, g_px, c, blur_px=0.0, cell_px=np.inf, kind: str = "nominal") -> np.ndarray:
        """Detection rate at size ``g_px`` (sqrt of the projected area), foreshortening ``c``,
        blur circle ``blur_px`` and short-side cell ``cell_px`` (arrays broadcast); NaN size -> 0."""
        th = getattr(self, kind)[dictionary]
        t50, t90 = th.at(c)
        g = np.asarray(g_px, float)
        b = LOGIT90 / np.log(np.maximum(t90 / t50, 1.0 + 1e-6))
        with np.errstate(divide="ignore", invalid="ignore"):
            p = 1.0 / (1.0 + np.exp(-b * np.log(g / t50)))
        p = np.where(np.isfinite(p), p, 0.0)
        return np.where(np.asarray(blur_px, float) > np.asarray(cell_px, float), 0.0, p)

    def upright_range_m(self, dictionary: str, fx_px: float, side_m: float, kind: str = "nominal") -> tuple:
        """(d50, d90): where a face-on marker of ``side_m`` shrinks to the 0 deg thresholds
        (pinhole: side_px = fx side / d) -- the range study's configuration (reports/range)."""
        th = getattr(self, kind)[dictionary]
        return fx_px * side_m / th.t50_0, fx_px * side_m / th.t90_0
