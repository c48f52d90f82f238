"""The design space of ``mirrorbench design DESIGN.toml``: variables, bounds, constraints, the paper's rig.

A design file is data (see ``experiments/design.toml``). Every field is checked before anything is
evaluated or written: an unknown field, a bound outside what the scene schema allows, a lower
bound above the upper one, or a constraint that no design inside the bounds can meet is one
:class:`~mirrorbench.errors.ConfigError` naming the field.

Variables (units in the name; each maps onto one scene field, or the marker's dictionary):

==========================  =========================  ==============================================
variable                    scene field                meaning
==========================  =========================  ==============================================
``mirror_tilt_deg``         ``mirror.tilt_deg``        mirror plane to the body's horizontal plane
``camera_pitch_deg``        ``mount.tilt_down_deg``    optical axis below the body x axis (down > 0)
``height_m``                ``rig.height_m``           flight (approach) height of the lens
``mirror_length_m``         ``mirror.length_m``        mirror extent along its slope
``mirror_width_m``          ``mirror.width_m``         mirror extent across
``mirror_edge_distance_m``  ``mirror.edge_distance_m`` lens to the mirror's front edge, on the axis
``mirror_edge_height_m``    ``mirror.edge_height_m``   front edge raised above the axis
``outer_marker_m``          ``marker.side_m``          outer black square
``dictionary``              --                         ``nested`` (DICT_5X5_50 outer with the inner
                                                       marker in its centre cell) or a single
                                                       marker of a limits.csv dictionary
==========================  =========================  ==============================================

``inner_marker_m`` is not free: the nested marker's inner marker fills the outer's centre cell
(7 cells across), so it is ``outer_marker_m / 7`` (the paper's 52.5 cm / 7.5 cm); a single-marker
dictionary has none (0).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path

from mirrorbench.config.scene import MarkerConfig, MirrorConfig, MountConfig, RigConfig, load_scene
from mirrorbench.config.schema import build, read_toml, spec
from mirrorbench.errors import ConfigError

#: Continuous variables -> (scene section dataclass, field, dotted scene path).
CONTINUOUS = {
    "mirror_tilt_deg": (MirrorConfig, "tilt_deg", "mirror.tilt_deg"),
    "camera_pitch_deg": (MountConfig, "tilt_down_deg", "mount.tilt_down_deg"),
    "height_m": (RigConfig, "height_m", "rig.height_m"),
    "mirror_length_m": (MirrorConfig, "length_m", "mirror.length_m"),
    "mirror_width_m": (MirrorConfig, "width_m", "mirror.width_m"),
    "mirror_edge_distance_m": (MirrorConfig, "edge_distance_m", "mirror.edge_distance_m"),
    "mirror_edge_height_m": (MirrorConfig, "edge_height_m", "mirror.edge_height_m"),
    "outer_marker_m": (MarkerConfig, "side_m", "marker.side_m"),
}
#: Marker dictionaries: "nested" (the paper's DICT_5X5_50 outer + inner) and single markers.
DICTIONARIES = ("nested", "DICT_4X4_100", "DICT_6X6_1000")
#: Cells across a marker, black border included (the code's cell size is side / cells).
CELLS_ACROSS = {"nested": 7, "DICT_4X4_100": 6, "DICT_6X6_1000": 8}
#: The nested marker's inner side as a fraction of the outer's (its centre cell).
NESTED_INNER_FRACTION = 1.0 / 7.0
VARIABLES = (*CONTINUOUS, "dictionary")


@dataclass(frozen=True)
class MassConfig:
    """Mirror-and-mount mass model (grams): ``mount_mass_g`` x (mirror area / the paper's mirror
    area) + the plate (area x thickness x density)."""

    mount_mass_g: float = spec(1.12, lo=0.0, hi=1000.0, doc="the paper's printed support (seed/lens.stl: "
                               "905.6 mm^3, solid PLA 1.24 g/cm^3), for the paper's 25 x 35 mm mirror")
    mirror_thickness_m: float = spec(0.001, lo=1e-5, hi=0.02, doc="plate thickness (assumption: 1 mm)")
    mirror_density_kg_m3: float = spec(2500.0, lo=100.0, hi=20000.0, doc="plate density (glass 2500)")
    reference_area_m2: float = spec(0.025 * 0.035, lo=1e-6, hi=1.0, doc="the mirror area the mount was made for")


@dataclass(frozen=True)
class ConstraintsConfig:
    max_mass_g: float = spec(10.0, lo=0.0, hi=1e4, doc="mirror + mount (a designer's budget, not a Tello fact)")
    max_mirror_frame_share: float = spec(0.6, lo=0.0, hi=1.0, doc="share of the frame's pixels that see the mirror")
    require_top_view: bool = spec(True, doc="the mirror must show some floor (the method's premise)")


@dataclass(frozen=True)
class LandingConfig:
    """The nominal landing the objectives are scored along (optics level)."""

    start_distance_m: float = spec(4.0, lo=0.1, hi=100.0, doc="marker ahead of the lens when the approach starts")
    touchdown_heights_m: list = spec([0.5, 0.75, 1.0], lo=0.05, hi=20.0,
                                     doc="heights of the descent where the top-view pose error is scored")
    path_step_m: float = spec(0.01, lo=0.001, hi=0.5, doc="sampling step along the landing path")


@dataclass(frozen=True)
class FastConfig:
    limits_csv: str = spec("../reports/realism_limits/limits.csv", doc="the calibrated stream's detection limits")
    pose_detections: str = spec("../reports/pose_accuracy/detections.parquet",
                                doc="corner noise: median corner RMSE of correct detections there")
    corner_rmse_px: float = spec(0.0, lo=0.0, hi=20.0, doc="> 0 overrides the measured corner noise")
    max_distance_m: float = spec(30.0, lo=1.0, hi=500.0, doc="farthest distance scored along the approach")
    distance_step_m: float = spec(0.02, lo=0.001, hi=1.0, doc="sampling step along the approach")


@dataclass(frozen=True)
class SearchConfig:
    trials: int = spec(200, lo=1, hi=100000, doc="designs the optimiser evaluates (the paper's rig is extra)")
    population: int = spec(24, lo=2, hi=10000, doc="NSGA-II population (also the evaluation batch)")
    seed: int = spec(0, lo=0, hi=2**31 - 1)


@dataclass(frozen=True)
class RenderedConfig:
    top: int = spec(3, lo=0, hi=100, doc="Pareto designs re-scored by rendering (the paper's rig is extra)")
    distances_m: list = spec([0.4, 0.6, 0.8, 1.0, 1.2, 1.4, 1.6, 1.8, 2.0, 2.2, 2.4, 2.6, 2.8, 3.0, 3.5, 4.0,
                              5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0], lo=0.0, hi=100.0,
                             doc="marker distances of the approach sweep (the same for every design: paired)")
    frames: int = spec(4, lo=1, hi=10000)
    spp: int = spec(16, lo=1, hi=65536)
    seed: int = spec(0, lo=0, hi=2**31 - 1)
    detector: str = spec("opencv+cra", choices=("opencv", "opencv+cra"))
    scene_overrides: dict = spec({}, doc="scene overrides of the rendered level (e.g. the stream pipeline)")
    sheet_scale: float = spec(0.5, lo=0.1, hi=1.0, doc="camera scale of the sheets' frames")
    sheet_spp: int = spec(16, lo=1, hi=4096)


@dataclass(frozen=True)
class DesignFile:
    name: str = spec("design")
    description: str = spec("")
    scene: str = spec("../scenes/table1_open.toml", doc="base scene, relative to the design file")
    variables: dict = spec({})
    paper_rig: dict = spec({})
    mass: MassConfig = field(default_factory=MassConfig)
    constraints: ConstraintsConfig = field(default_factory=ConstraintsConfig)
    landing: LandingConfig = field(default_factory=LandingConfig)
    fast: FastConfig = field(default_factory=FastConfig)
    search: SearchConfig = field(default_factory=SearchConfig)
    rendered: RenderedConfig = field(default_factory=RenderedConfig)


@dataclass(frozen=True)
class Variable:
    """One variable: ``lo == hi`` is fixed; ``choices`` for the dictionary."""

    name: str
    lo: float = math.nan
    hi: float = math.nan
    choices: tuple = ()

    @property
    def fixed(self) -> bool:
        return len(self.choices) == 1 if self.choices else self.lo == self.hi


@dataclass(frozen=True)
class DesignSpace:
    """A validated design file: the variables, the paper's rig and every setting."""

    file: DesignFile
    variables: dict            # name -> Variable
    paper: dict                # name -> value (the paper's rig, always evaluated)
    source: str
    base_dir: Path

    def resolve(self, path: str) -> Path:
        p = Path(path)
        return p if p.is_absolute() else (self.base_dir / p)

    def scene_path(self) -> Path:
        return self.resolve(self.file.scene)

    def base_scene(self):
        return load_scene(self.scene_path())


def scene_overrides(design: dict) -> dict:
    """Dotted scene overrides of a design (the rig at the design's flight height)."""
    return {path: float(design[name]) for name, (_c, _f, path) in CONTINUOUS.items() if name in design}


def inner_marker_m(design: dict) -> float:
    return float(design["outer_marker_m"]) * NESTED_INNER_FRACTION if design["dictionary"] == "nested" else 0.0


def _field_meta(cls, name):
    return next(f for f in dataclasses.fields(cls) if f.name == name).metadata


def _variable(name, raw, source) -> Variable:
    path = f"variables.{name}"
    if name == "dictionary":
        vals = [raw] if isinstance(raw, str) else raw
        if not isinstance(vals, list) or not vals or any(v not in DICTIONARIES for v in vals):
            raise ConfigError(source, path, raw, "a non-empty list of " + ", ".join(DICTIONARIES))
        return Variable(name, choices=tuple(dict.fromkeys(vals)))
    cls, fld, scene_path = CONTINUOUS[name]
    meta = _field_meta(cls, fld)
    if isinstance(raw, (int, float)) and not isinstance(raw, bool):
        lo = hi = float(raw)
        where = path
    elif isinstance(raw, dict):
        extra = sorted(set(raw) - {"lo", "hi"})
        if extra or not {"lo", "hi"} <= set(raw):
            bad = extra[0] if extra else ("lo" if "lo" not in raw else "hi")
            raise ConfigError(source, f"{path}.{bad}" if extra else path, raw.get(bad, raw),
                              "a number, or a table {lo = a, hi = b} (no other keys)")
        lo, hi = raw["lo"], raw["hi"]
        for k, v in (("lo", lo), ("hi", hi)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(source, f"{path}.{k}", v, "a finite number")
        lo, hi = float(lo), float(hi)
        if lo > hi:
            raise ConfigError(source, f"{path}.lo", lo, f"at most {path}.hi = {hi:g}")
        where = None
    else:
        raise ConfigError(source, path, raw, "a number (fixed) or a table {lo = a, hi = b}")
    slo, shi = meta.get("lo"), meta.get("hi")
    for k, v in (("lo", lo), ("hi", hi)):
        if (slo is not None and v < slo) or (shi is not None and v > shi):
            raise ConfigError(source, where or f"{path}.{k}", v,
                              f"within [{slo:g}, {shi:g}] (the scene field {scene_path})")
    if name in ("height_m", "outer_marker_m", "mirror_length_m", "mirror_width_m") and lo <= 0:
        raise ConfigError(source, where or f"{path}.lo", lo, "> 0")
    return Variable(name, lo=lo, hi=hi)


def load_design_space(path) -> DesignSpace:
    """Read and validate a design file (see the module doc); raises ConfigError naming the field."""
    source = str(path)
    data = read_toml(path)
    f = build(DesignFile, data, source)
    base_dir = Path(path).resolve().parent
    raw_vars = dict(f.variables)
    for k in raw_vars:
        if k not in VARIABLES:
            raise ConfigError(source, f"variables.{k}", raw_vars[k], "a known variable: " + ", ".join(VARIABLES))
    missing = [k for k in VARIABLES if k not in raw_vars]
    if missing:
        raise ConfigError(source, f"variables.{missing[0]}", None,
                          "every variable given, as a number (fixed) or {lo, hi}: " + ", ".join(VARIABLES))
    variables = {k: _variable(k, raw_vars[k], source) for k in VARIABLES}
    paper = dict(f.paper_rig)
    for k in paper:
        if k not in VARIABLES:
            raise ConfigError(source, f"paper_rig.{k}", paper[k], "a known variable: " + ", ".join(VARIABLES))
    for k in VARIABLES:
        if k not in paper:
            raise ConfigError(source, f"paper_rig.{k}", None, "the paper rig's value of every variable")
        v = paper[k]
        ok = v in DICTIONARIES if k == "dictionary" else (isinstance(v, (int, float)) and not isinstance(v, bool))
        if not ok:
            raise ConfigError(source, f"paper_rig.{k}", v,
                              "one of " + ", ".join(DICTIONARIES) if k == "dictionary" else "a number")
        if k != "dictionary":
            cls, fld, sp = CONTINUOUS[k]
            meta = _field_meta(cls, fld)
            if not meta["lo"] <= v <= meta["hi"]:
                raise ConfigError(source, f"paper_rig.{k}", v, f"within [{meta['lo']:g}, {meta['hi']:g}] ({sp})")
            paper[k] = float(v)
    space = DesignSpace(file=f, variables=variables, paper=paper, source=source, base_dir=base_dir)
    _check_files(space)
    _check_landing(space)
    _check_feasible(space)
    return space


def _check_files(space: DesignSpace) -> None:
    f, src = space.file, space.source
    if not space.scene_path().is_file():
        raise ConfigError(src, "scene", f.scene, "an existing scene TOML (relative to the design file)")
    space.base_scene()  # the scene itself validates
    if not space.resolve(f.fast.limits_csv).is_file():
        raise ConfigError(src, "fast.limits_csv", f.fast.limits_csv, "an existing limits.csv (mirrorbench realism limits)")
    if f.fast.corner_rmse_px == 0 and not space.resolve(f.fast.pose_detections).is_file():
        raise ConfigError(src, "fast.pose_detections", f.fast.pose_detections,
                          "an existing detections.parquet, or fast.corner_rmse_px > 0")
    if not f.rendered.distances_m:
        raise ConfigError(src, "rendered.distances_m", f.rendered.distances_m, "a non-empty list of distances")
    if f.search.trials < 1:
        raise ConfigError(src, "search.trials", f.search.trials, ">= 1")


def _check_landing(space: DesignSpace) -> None:
    L, src = space.file.landing, space.source
    h_lo = space.variables["height_m"].lo
    if not L.touchdown_heights_m:
        raise ConfigError(src, "landing.touchdown_heights_m", L.touchdown_heights_m, "a non-empty list of heights")
    if max(L.touchdown_heights_m) > h_lo:
        raise ConfigError(src, "landing.touchdown_heights_m", L.touchdown_heights_m,
                          f"heights at most the lowest flight height (variables.height_m lo = {h_lo:g} m)")


def mass_g(design: dict, mass: MassConfig) -> float:
    """Mirror + mount mass (g) of a design (:class:`MassConfig`'s model)."""
    area = float(design["mirror_length_m"]) * float(design["mirror_width_m"])
    plate = area * mass.mirror_thickness_m * mass.mirror_density_kg_m3 * 1000.0
    return mass.mount_mass_g * area / mass.reference_area_m2 + plate


def mirror_frame_share(scene, step: int = 8) -> float:
    """Share of the frame's pixels whose chief ray meets the mirror (the top view's share)."""
    from mirrorbench.optics import camera_model, camera_mount, mirror_model

    cam = camera_model(scene)
    return float(mirror_model(scene).geometry(camera_mount(scene)).mirror_mask(cam, step).mean())


def _check_feasible(space: DesignSpace) -> None:
    """Refuse a constraint that no design inside the bounds meets. Mass and the mirror's frame
    share both grow with the mirror's length and width, so the smallest mirror decides: its mass
    exactly, its frame share over a 3-level grid of the other mirror/camera variables."""
    v, c, src = space.variables, space.file.constraints, space.source
    small = {"mirror_length_m": v["mirror_length_m"].lo, "mirror_width_m": v["mirror_width_m"].lo}
    m = mass_g(small, space.file.mass)
    if m > c.max_mass_g:
        raise ConfigError(src, "constraints.max_mass_g", c.max_mass_g,
                          f">= {m:.2f} g: the smallest mirror the variables allow "
                          f"({small['mirror_length_m'] * 1000:g} x {small['mirror_width_m'] * 1000:g} mm) weighs that")
    names = ("mirror_tilt_deg", "camera_pitch_deg", "mirror_edge_distance_m", "mirror_edge_height_m")
    levels = [sorted({v[n].lo, 0.5 * (v[n].lo + v[n].hi), v[n].hi}) for n in names]
    base = space.base_scene()
    best = math.inf
    for combo in itertools.product(*levels):
        d = dict(zip(names, combo), **small)
        share = mirror_frame_share(base.with_overrides(scene_overrides(d)), step=16)
        best = min(best, share)
        if best <= c.max_mirror_frame_share:
            return
    raise ConfigError(src, "constraints.max_mirror_frame_share", c.max_mirror_frame_share,
                      f">= {best:.3f}: the smallest mirror covers at least that share of the frame "
                      "over the variables' bounds")


def design_space_summary(space: DesignSpace) -> list[tuple[str, str]]:
    """(variable, 'lo-hi' or the fixed value / the choices) for the README."""
    out = []
    for k, var in space.variables.items():
        if var.choices:
            out.append((k, ", ".join(var.choices)))
        elif var.fixed:
            out.append((k, f"{var.lo:g} (fixed)"))
        else:
            out.append((k, f"{var.lo:g} - {var.hi:g}"))
    return out
