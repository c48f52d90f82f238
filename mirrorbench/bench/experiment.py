"""Experiment configs (``experiments/*.toml``): a scene, a sweep, detectors, solvers, outputs.

An experiment is data. Example (see ``experiments/table1.toml``)::

    name = "table1"
    scene = "../scenes/table1_indoor.toml"    # relative to this file
    report = "table1"                          # which report writer to run
    frames = 8                                 # frames per sweep point (per-frame noise seed + jitter)
    spp = 16
    detectors = ["opencv+cra", "opencv"]
    solvers = ["rpnp", "ippe_square", "sqpnp"]

    [scene_overrides]                          # applied to the scene before the sweep
    motion.jitter_position_m = 0.003

    [sweep]                                    # dotted scene path -> values (or start/stop/step)
    "rig.distance_m" = { start = 1.6, stop = 4.2, step = 0.2 }

    [quick]                                    # what --quick changes
    frames = 2
    spp = 4
    sweep = { "rig.distance_m" = [1.6, 2.6, 3.6, 4.2] }

    [evaluate]                                 # calibration-mismatch mode (all zero = exact model)
    fx_rel = 0.0

Several sweep keys form a grid (``sweep_mode = "grid"``) or are zipped (``"zip"``). Units as in the
scene (metres, degrees). Loading validates every field before anything renders.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

from mirrorbench.config.schema import apply_overrides, build, read_toml, spec
from mirrorbench.config.scene import Scene, load_scene, scene_from_dict
from mirrorbench.errors import ConfigError

DETECTORS = ("opencv", "opencv+cra", "opencv+cra_authors", "cra", "gt")
SOLVERS = ("rpnp", "ippe_square", "sqpnp", "iterative")
#: Mirror virtual->real conversions (a solver may be written "rpnp@paper"; default householder).
CONVERSIONS = ("householder", "paper")
REPORTS = ("detection", "table1", "pose_accuracy", "range", "coverage", "spp_convergence", "realism",
           "stream_effects")
#: Scene overrides of ``mirrorbench run --clean``: every sensor/link/motion effect off (the lens and
#: the scene stay as configured), i.e. the clean sRGB encoding of the render.
CLEAN_OVERRIDES = {"sensor.enabled": False, "sensor.blur.enabled": False, "video.codec": "none"}
OUTPUTS = ("frames", "points", "poses", "plots", "readme")


@dataclass(frozen=True)
class EvaluateConfig:
    """Calibration-mismatch mode: the model the EVALUATOR uses (detector split, pose solver,
    mirror conversion, body frame), perturbed from the true one used to render."""

    RENAMED_FIELDS: ClassVar[dict] = {
        "mount_pitch_deg": ("mount_tilt_down_deg", "as the scene's mount.tilt_down_deg: positive turns the camera down")}

    fx_rel: float = spec(0.0, lo=-0.5, hi=0.5, doc="relative focal-length error (0.01 = +1 %)")
    fy_rel: float = spec(0.0, lo=-0.5, hi=0.5, doc="relative fy error; fx_rel applies to both if fy_rel is 0")
    cx_px: float = spec(0.0, lo=-200.0, hi=200.0, doc="principal point x offset, pixels")
    cy_px: float = spec(0.0, lo=-200.0, hi=200.0, doc="principal point y offset, pixels")
    dist_delta: list = spec([0.0, 0.0, 0.0, 0.0, 0.0], length=5, lo=-10.0, hi=10.0,
                            doc="added to (k1 k2 p1 p2 k3)")
    mirror_tilt_deg: float = spec(0.0, lo=-20.0, hi=20.0, doc="mirror tilt error, degrees")
    mount_tilt_down_deg: float = spec(0.0, lo=-20.0, hi=20.0, doc="camera tilt-down (extrinsic) error, degrees")

    @property
    def is_exact(self) -> bool:
        return all(v == 0 for v in (self.fx_rel, self.fy_rel, self.cx_px, self.cy_px,
                                    self.mirror_tilt_deg, self.mount_tilt_down_deg)) and not any(self.dist_delta)


@dataclass(frozen=True)
class AnalysisConfig:
    """Report-specific parameters (only the report that needs one reads it)."""

    success_threshold: float = spec(0.5, lo=0.0, hi=1.0, doc="range: a distance counts as recognised "
                                    "when the detection rate reaches this")
    coverage_heights_m: list = spec([0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0, 2.25, 2.5, 2.75, 3.0],
                                    lo=0.05, hi=100.0, doc="coverage: model heights")
    reference_spp: int = spec(256, lo=1, hi=65536, doc="spp convergence: reference spp")
    search_pitch_deg: list = spec([0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0], lo=-90.0, hi=90.0,
                                  doc="table1: camera pitches searched for a geometry without blind distances")
    search_tilt_deg: list = spec([20.0, 25.0, 30.0, 35.0, 40.0, 45.0, 50.0], lo=5.0, hi=85.0,
                                 doc="table1: mirror tilts searched")
    search_height_m: list = spec([0.6, 0.8, 1.0, 1.2, 1.5, 2.0, 2.5], lo=0.05, hi=100.0,
                                 doc="table1: heights searched")


@dataclass(frozen=True)
class ReferenceConfig:
    """Paired reference frames (spp convergence): every sweep point is rendered twice with the same
    poses and seeds, at the experiment's spp and as a reference whose marker windows are rendered
    at ``spp`` (:mod:`mirrorbench.bench.reference`); points carry ``reference`` = false / true."""

    spp: int = spec(0, lo=0, hi=65536, doc="reference samples per pixel in the marker windows; 0 = no pairs")
    margin_px: float = spec(16.0, lo=0.0, hi=1000.0, doc="window margin around the printed sheet, pixels")


@dataclass(frozen=True)
class QuickConfig:
    frames: int = spec(2, lo=1, hi=100000)
    spp: int = spec(4, lo=0, hi=65536, doc="0 = the scene's render.spp")
    reference_spp: int = spec(0, lo=0, hi=65536, doc="--quick reference spp; 0 = [reference] spp")
    sweep: dict = spec({}, doc="replacement value lists for --quick")
    scene_overrides: dict = spec({}, doc="extra scene overrides for --quick")


@dataclass(frozen=True)
class Experiment:
    name: str = spec("experiment")
    description: str = spec("")
    scene: str = spec("", doc="path to scenes/*.toml, relative to this file (or the working dir)")
    report: str = spec("detection", choices=REPORTS)
    frames: int = spec(4, lo=1, hi=100000, doc="frames per sweep point")
    spp: int = spec(16, lo=0, hi=65536, doc="samples per pixel; 0 = the scene's render.spp (its default)")
    seed: int = spec(0, lo=0, hi=2**31 - 1)
    detectors: tuple = spec(("opencv+cra", "opencv"), doc="any of " + ", ".join(DETECTORS))
    solvers: tuple = spec(("rpnp",), doc="any of " + ", ".join(SOLVERS) + "; the first is timed")
    outputs: tuple = spec(OUTPUTS)
    sweep_mode: str = spec("grid", choices=("grid", "zip"))
    sweep: dict = spec({})
    scene_overrides: dict = spec({})
    variants: dict = spec({}, doc="named scene-override sets crossed with the sweep (ablations): "
                                  "{name = {dotted path = value}}; a point's 'variant' names one")
    quick: QuickConfig = field(default_factory=QuickConfig)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    evaluate: EvaluateConfig = field(default_factory=EvaluateConfig)
    analysis: AnalysisConfig = field(default_factory=AnalysisConfig)
    source: str = field(default="<dict>", compare=False)

    # ------------------------------------------------------------------ derived
    def scene_path(self) -> Path:
        p = Path(self.scene)
        if p.is_absolute():
            return p
        if self.source not in ("<dict>",):
            cand = Path(self.source).parent / p
            if cand.is_file():
                return cand
        return p

    def base_scene(self, quick: bool = False) -> Scene:
        """The scene with ``scene_overrides`` (and quick's) applied, before any sweep value."""
        ov = dict(flatten(self.scene_overrides))
        if quick:
            ov.update(flatten(self.quick.scene_overrides))
        return load_scene(self.scene_path(), [f"{k}={_toml_literal(v)}" for k, v in ov.items()])

    def sweep_values(self, quick: bool = False) -> dict:
        """{dotted path: [values]} (quick replaces the lists it names)."""
        sw = {k: expand_values(v, self.source, f"sweep.{k}") for k, v in flatten(self.sweep)}
        if quick:
            for k, v in flatten(self.quick.sweep):
                if k not in sw:
                    raise ConfigError(self.source, f"quick.sweep.{k}", v, "a key of [sweep]: " + ", ".join(sw))
                sw[k] = expand_values(v, self.source, f"quick.sweep.{k}")
        return sw

    def points(self, quick: bool = False) -> list[dict]:
        """The sweep points: a list of {dotted path: value} (one empty point with no sweep)."""
        sw = self.sweep_values(quick)
        if self.reference.spp:
            # each point twice, default then reference, with the same poses and seeds
            inner = dataclasses.replace(self, reference=ReferenceConfig()).points(quick)
            return [{**p, "reference": r} for p in inner for r in (False, True)]
        if self.variants:
            # the variant is the outer loop: {"variant": name, ...sweep values}
            inner = dataclasses.replace(self, variants={}).points(quick)
            return [{"variant": v, **p} for v in self.variants for p in inner]
        if not sw:
            return [{}]
        keys = list(sw)
        if self.sweep_mode == "zip":
            n = {len(v) for v in sw.values()}
            if len(n) != 1:
                raise ConfigError(self.source, "sweep", {k: len(v) for k, v in sw.items()},
                                  "lists of equal length with sweep_mode = 'zip'")
            combos = zip(*sw.values())
        else:
            combos = itertools.product(*sw.values())
        return [dict(zip(keys, c)) for c in combos]

    def n_frames(self, quick: bool = False) -> int:
        return self.quick.frames if quick else self.frames

    def n_spp(self, quick: bool = False) -> int:
        """Samples per pixel of a run (0: the scene's ``render.spp``)."""
        return self.quick.spp if quick else self.spp

    def reference_spp(self, quick: bool = False) -> int:
        """Reference spp of the paired frames (0: no pairs)."""
        return (self.quick.reference_spp or self.reference.spp) if quick else self.reference.spp

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("source", None)
        for k in ("detectors", "solvers", "outputs"):
            d[k] = list(d[k])
        return d


def flatten(d: dict, prefix: str = "") -> list[tuple[str, object]]:
    """Nested tables -> dotted keys (TOML ``rig.distance_m = ...`` and ``"rig.distance_m" = ...``
    mean the same). A table with ``start``/``stop``/``step`` is a value, not a subtree."""
    out = []
    for k, v in (d or {}).items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and not ({"start", "stop"} <= set(v)):
            out.extend(flatten(v, key + "."))
        else:
            out.append((key, v))
    return out


def expand_values(v, source: str, path: str) -> list:
    """A list of values, or {start, stop, step} (stop included, up to rounding)."""
    if isinstance(v, dict):
        try:
            start, stop, step = float(v["start"]), float(v["stop"]), float(v.get("step", 1.0))
        except (KeyError, TypeError, ValueError):
            raise ConfigError(source, path, v, "{start = a, stop = b, step = c} numbers") from None
        if not step > 0 or stop < start:
            raise ConfigError(source, path, v, "step > 0 and stop >= start")
        n = int(math.floor((stop - start) / step + 1e-9)) + 1
        return [round(start + i * step, 10) for i in range(n)]
    if isinstance(v, list) and v:
        return list(v)
    raise ConfigError(source, path, v, "a non-empty list or {start, stop, step}")


def _toml_literal(v) -> str:
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_literal(x) for x in v) + "]"
    return repr(v)


def experiment_from_dict(data: dict, source: str = "<dict>") -> Experiment:
    """Validate an experiment table; raises ConfigError naming the field and what is allowed."""
    data = dict(data)
    data.pop("source", None)
    exp = build(Experiment, data, source)
    exp = dataclasses.replace(exp, source=source)
    for fld, choices in (("detectors", DETECTORS), ("solvers", SOLVERS), ("outputs", OUTPUTS)):
        val = getattr(exp, fld)
        if isinstance(val, str) or not isinstance(val, (list, tuple)) or not val:
            raise ConfigError(source, fld, val, "a non-empty list of " + ", ".join(choices))
        for x in val:
            if fld == "solvers" and isinstance(x, str) and "@" in x:
                m, _, c = x.partition("@")
                if m in SOLVERS and c in CONVERSIONS:
                    continue
                raise ConfigError(source, fld, x, "SOLVER@CONVERSION with SOLVER one of " + ", ".join(SOLVERS)
                                  + " and CONVERSION one of " + ", ".join(CONVERSIONS))
            if x not in choices:
                raise ConfigError(source, fld, x, "one of " + ", ".join(choices)
                                  + ("; or SOLVER@CONVERSION (" + ", ".join(CONVERSIONS) + ")" if fld == "solvers" else ""))
        exp = dataclasses.replace(exp, **{fld: tuple(val)})
    if not exp.scene:
        raise ConfigError(source, "scene", exp.scene, "a path to a scene TOML (scenes/*.toml)")
    if not exp.scene_path().is_file():
        raise ConfigError(source, "scene", exp.scene, "an existing scene TOML file")
    # Check every sweep/override path against the scene now, before anything renders.
    base = exp.base_scene(quick=False)
    base_q = exp.base_scene(quick=True)
    if not isinstance(exp.variants, dict) or not all(isinstance(v, dict) for v in exp.variants.values()):
        raise ConfigError(source, "variants", exp.variants, "tables {name = {dotted scene path = value}}")
    for quick, sc in ((False, base), (True, base_q)):
        pts = exp.points(quick)
        if exp.variants:  # every variant once
            pts = [p for p in pts if p == next(q for q in pts if q["variant"] == p["variant"])] + pts[-1:]
        else:
            pts = pts[:1] + pts[-1:]
        for pt in pts:
            point_scene(sc, pt, source, exp.variants)
    return exp


def load_experiment(path) -> Experiment:
    """Load and validate ``experiments/NAME.toml``."""
    return experiment_from_dict(read_toml(path), str(path))


def point_scene(base: Scene, point: dict, source: str = "<sweep>", variants: dict | None = None) -> Scene:
    """The scene at one sweep point (``point``: {dotted path: value}); unknown paths are errors.

    A ``variant`` key names a set of scene overrides in ``variants`` (the experiment's
    ``[variants]``), applied before the point's own values."""
    if not point:
        return base
    point = dict(point)
    point.pop("reference", None)   # a paired-reference flag, not a scene path
    if not point:
        return base
    if "variant" in point:
        name = point.pop("variant")
        if not variants or name not in variants:
            raise ConfigError(source, "variants", name, "one of " + ", ".join(variants or {}))
        vo = dict(flatten(variants[name]))
        if vo:
            base = point_scene(base, vo, f"{source} [variants.{name}]")
        if not point:
            return base
    d = base.to_dict()
    for k in point:
        node = d
        for part in k.split(".")[:-1]:
            if isinstance(node, list) and part.isdigit() and int(part) < len(node):
                node = node[int(part)]
            elif isinstance(node, dict) and part in node:
                node = node[part]
            else:
                raise ConfigError(source, f"sweep.{k}", point[k], "a dotted path into the scene config")
        last = k.split(".")[-1]
        if isinstance(node, dict) and last not in node:
            raise ConfigError(source, f"sweep.{k}", point[k], "a dotted path into the scene config")
    return scene_from_dict(apply_overrides(d, point), base.source)

