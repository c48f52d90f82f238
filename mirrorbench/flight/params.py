"""Flight parameters (one validated dataclass tree), and the validated-parameters file that
flying a real drone requires.

:class:`FlightParams` holds every named parameter of a flight: ``controller`` (name and the
``paper`` / ``cascade`` tables), ``dynamics`` (:class:`~.dynamics.TelloDynamicsParams`, used by the
simulator), ``strategy`` (:class:`~.strategy.StrategyParams`), ``fidelity``
(:class:`~.camera.CameraLoopConfig`), ``wind`` (:class:`~.wind.WindConfig`) and ``start`` (the
simulated start pose). TOML tables of the same names override the defaults with the house
schema's checks (unknown keys, types, ranges: one clear :class:`ConfigError`).

The validated file (``validated_params.toml``, written by the landing Monte Carlo when its
criteria pass) records the experiment, the code and the rig it was validated with and the
metrics, and carries a signature::

    [validation]  passed, experiment, experiment_sha256, created_utc, mirrorbench_version,
                  code_sha256, criteria, metrics (per controller)
    [rig]         camera_sha256, T_body_cam, mirror_sha256, mirror_tilt_deg, marker
    [params]      the FlightParams flown (controller name + tables)
    [signature]   sha256 = HMAC-SHA256(SIGNING_KEY, canonical JSON of every other table)

What the signature protects against: a file edited by hand after the validation (a gain or a
timeout changed without re-running the Monte Carlo), a truncated or merged file, and a file
written by another tool or another project that merely looks alike. It is NOT a security
boundary against someone who wants to forge a file: the key is in this open source. The code
hash additionally refuses a file validated with different flight, perception or rig-model code
(the validation says nothing about code it did not run). :func:`verify_validated_params` is the
gate; it raises :class:`ConfigError` naming the field that failed.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import hashlib
import hmac
import json
from dataclasses import dataclass, field
from pathlib import Path

from mirrorbench.atomic_io import atomic_write_text
from mirrorbench.config.schema import build, spec, to_dict
from mirrorbench.errors import ConfigError, InputError
from mirrorbench.flight.camera import CameraLoopConfig
from mirrorbench.flight.controllers import CONTROLLERS, CascadeParams, PaperParams
from mirrorbench.flight.dynamics import TelloDynamicsParams
from mirrorbench.flight.strategy import StrategyParams
from mirrorbench.flight.wind import WindConfig
from mirrorbench.optics import camera_model, camera_mount, mirror_model
from mirrorbench.source_hash import hash_sources

FORMAT = "mirrorbench-validated-flight-params"
FORMAT_VERSION = 1
#: The HMAC key of the signature. Public by design (see the module docstring).
SIGNING_KEY = b"mirrorbench/flight/validated_params/v1"
#: Source that determines how a landing flies: the flight code, perception and the rig models
#: (a real flight's code path -- fly --tello, --manual, the djitellopy adapter -- and the simulation
#: that validated it).
VALIDATED_CODE = ("flight/drone.py", "flight/perception.py", "flight/controllers.py", "flight/strategy.py",
                  "flight/params.py", "flight/dynamics.py", "flight/wind.py", "flight/camera.py", "flight/sim.py",
                  "detect", "pose", "optics", "markers", "calib/imu.py", "config", "transforms.py",
                  "flight/sdk.py", "flight/tello_client.py", "flight/tello_fly.py", "flight/failsafe.py",
                  "flight/paper_rules.py", "flight/manual.py", "flight/keys.py", "flight/djitellopy_drone.py",
                  "flight/simflight.py")
#: flight/ modules that do not decide how a landing flies (each with why); every flight/ module is in
#: one of the two lists (tests/test_flight_params.py), so a new module must be classified.
NOT_VALIDATED_FLIGHT_CODE = {
    "flight/__init__.py": "lazy re-exports only",
    "flight/commands.py": "argument parsing; fly --tello's options are checked by the gate in tello_fly.py",
    "flight/log.py": "writes logs and plots of a flight, decides nothing",
    "flight/episodes.py": "counts failsafe episodes in finished logs (report)",
    "flight/montecarlo.py": "schedules the validating landings; each flies through simflight.py",
    "flight/montecarlo_dask.py": "the same on Dask workers (bit-identical to the serial run, tested)",
    "flight/compare.py": "a Monte Carlo group and its report section",
    "flight/report.py": "the Monte Carlo's report",
    "flight/replay.py": "re-renders finished flights at full fidelity (report)",
    "flight/rcfit.py": "fits dynamics to logs; its output is a TOML a person may put into the params",
    "flight/rclog.py": "reads logs for the fit",
    "flight/emulator.py": "the SDK emulator (tests, tello-sim), not on a real flight's path",
    "flight/sdk_commands.py": "the tello-sim command line",
}


@dataclass(frozen=True)
class ControllerSection:
    """``[controller]``: which controller, and each controller's table."""

    name: str = spec("paper", choices=CONTROLLERS)
    paper: PaperParams = field(default_factory=PaperParams)
    cascade: CascadeParams = field(default_factory=CascadeParams)


@dataclass(frozen=True)
class StartConfig:
    """``[start]``: the simulated start (the scene's rig fields: ground distance lens -> marker
    centre along the heading, marker offset to the drone's left, lens height, heading)."""

    distance_m: float = spec(2.7, lo=0.0, hi=100.0)
    lateral_m: float = spec(0.1, lo=-50.0, hi=50.0)
    height_m: float = spec(1.5, lo=0.05, hi=100.0)
    yaw_deg: float = spec(0.0, lo=-180.0, hi=180.0)
    airborne: bool = spec(True, doc="start hovering (the paper flies there by hand); false: on the floor below")


@dataclass(frozen=True)
class FlightParams:
    controller: ControllerSection = field(default_factory=ControllerSection)
    dynamics: TelloDynamicsParams = field(default_factory=TelloDynamicsParams)
    strategy: StrategyParams = field(default_factory=StrategyParams)
    fidelity: CameraLoopConfig = field(default_factory=CameraLoopConfig)
    wind: WindConfig = field(default_factory=WindConfig)
    start: StartConfig = field(default_factory=StartConfig)

    def to_dict(self) -> dict:
        return to_dict(self)

    def with_overrides(self, overrides, source: str = "--set") -> "FlightParams":
        from mirrorbench.config.schema import apply_overrides

        return flight_params_from_dict(apply_overrides(self.to_dict(), overrides, source), source)


def flight_params_from_dict(data: dict | None, source: str = "<dict>") -> FlightParams:
    """Validate a (partial) FlightParams table tree."""
    return build(FlightParams, data or {}, source)


# ----------------------------------------------------------------------------- scene
DEFAULT_SCENE = "scenes/table1_indoor.toml"


def load_scene_or_default(path=None, overrides=None):
    """The scene TOML at ``path``; without one, ``scenes/table1_indoor.toml`` in the working
    directory, else the copy in this checkout. ``overrides``: ``{dotted.key: value}``."""
    from mirrorbench.config.scene import load_scene

    if path is None:
        for cand in (Path.cwd() / DEFAULT_SCENE, Path(__file__).resolve().parents[2] / DEFAULT_SCENE):
            if cand.is_file():
                path = cand
                break
        else:
            raise InputError(f"no --scene given and no {DEFAULT_SCENE} here or in the checkout")
    sc = load_scene(path)
    return sc.with_overrides(dict(overrides)) if overrides else sc


# ----------------------------------------------------------------------------- hashes
def code_sha256() -> str:
    """sha256 over the sources in :data:`VALIDATED_CODE` (relative path + bytes, sorted)."""
    return hash_sources(VALIDATED_CODE)


def file_sha256(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _canonical(obj) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False).encode()


def sign(content: dict) -> str:
    """HMAC-SHA256 (hex) of the canonical JSON of ``content`` with :data:`SIGNING_KEY`."""
    return hmac.new(SIGNING_KEY, _canonical(content), hashlib.sha256).hexdigest()


def rig_record(scene) -> dict:
    """What the validation assumed about the rig (camera, extrinsic, mirror, marker)."""
    cam = camera_model(scene)
    mount = camera_mount(scene)
    mirror = mirror_model(scene)
    cam_d = {k: (list(v) if isinstance(v, tuple) else v) for k, v in cam.to_dict().items()}
    mirror_d = {f.name: getattr(mirror, f.name) for f in dataclasses.fields(mirror)}
    return {
        "camera_sha256": hashlib.sha256(_canonical(cam_d)).hexdigest(),
        "T_body_cam": [[float(x) for x in row] for row in mount.T_body_cam],
        "mirror_sha256": hashlib.sha256(_canonical(mirror_d)).hexdigest(),
        "mirror_tilt_deg": float(mirror.tilt_deg),
        "marker": {"side_m": float(scene.marker.side_m), "outer_id": int(scene.marker.outer_id),
                   "inner_id": -1 if scene.marker.inner_id is None else int(scene.marker.inner_id)},
    }


# ----------------------------------------------------------------------------- the file
def write_validated_params(path, params: FlightParams, *, experiment_path, scene, criteria: dict,
                           metrics: dict, passed: bool, report_dir=None, code_hash: str | None = None) -> Path:
    """Write the signed validated-parameters file atomically (see the module docstring).
    ``code_hash``: the :func:`code_sha256` the validating landings were flown with (default: now)."""
    import tomli_w

    from mirrorbench import __version__

    content = {
        "format": {"name": FORMAT, "version": FORMAT_VERSION},
        "validation": {
            "passed": bool(passed),
            "experiment": str(experiment_path),
            "experiment_sha256": file_sha256(experiment_path),
            "report": str(report_dir or Path(path).parent),
            "created_utc": _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat(),
            "mirrorbench_version": __version__,
            "code_sha256": code_hash or code_sha256(),
            "criteria": criteria,
            "metrics": metrics,
        },
        "rig": rig_record(scene),
        "params": _toml_safe(params.to_dict()),
    }
    content = _toml_safe(content)
    doc = dict(content)
    doc["signature"] = {"sha256": sign(content)}
    path = Path(path)
    header = ("# Validated flight parameters written by `mirrorbench landing`. Do not edit: the signature\n"
              "# covers every table, and `fly --tello --params` refuses an edited file.\n")
    return atomic_write_text(path, header + tomli_w.dumps(doc))


def _toml_safe(obj):
    """TOML has no null and no NaN: None -> '' is not acceptable silently, so drop None keys and
    turn non-finite floats into strings."""
    import math

    if isinstance(obj, dict):
        return {str(k): _toml_safe(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, (list, tuple)):
        return [_toml_safe(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    if hasattr(obj, "item") and not isinstance(obj, (str, bytes)):
        return _toml_safe(obj.item())
    return obj


@dataclass(frozen=True)
class ValidatedParams:
    """A verified file: the flight parameters and what was validated."""

    params: FlightParams
    validation: dict
    rig: dict
    path: Path


def verify_validated_params(path, *, check_code: bool = True) -> FlightParams:
    """The gate: return the :class:`FlightParams` of a validated file, or raise ConfigError.

    Refuses (one clear line naming the field): a missing / unreadable / non-TOML file, a foreign
    file (wrong ``format``), a missing or wrong ``signature.sha256`` (edited, truncated or not
    ours), ``validation.passed = false``, and (``check_code``) a ``validation.code_sha256`` that
    differs from the running code's. Use :func:`load_validated_params` for the rig and metrics.
    """
    return load_validated_params(path, check_code=check_code).params


def load_validated_params(path, *, check_code: bool = True) -> ValidatedParams:
    """As :func:`verify_validated_params`, returning the params, validation and rig tables."""
    from mirrorbench.config.schema import read_toml

    p = Path(path)
    src = str(p)
    data = read_toml(p)
    fmt = data.get("format", {})
    if not isinstance(fmt, dict) or fmt.get("name") != FORMAT:
        raise ConfigError(src, "format.name", fmt.get("name") if isinstance(fmt, dict) else fmt,
                          f"'{FORMAT}' (a file written by `mirrorbench landing`)")
    if fmt.get("version") != FORMAT_VERSION:
        raise ConfigError(src, "format.version", fmt.get("version"), str(FORMAT_VERSION))
    sig = data.get("signature", {})
    got = sig.get("sha256") if isinstance(sig, dict) else None
    content = {k: v for k, v in data.items() if k != "signature"}
    if not isinstance(got, str):
        raise ConfigError(src, "signature.sha256", got, "the signature written with the file")
    try:
        want = sign(content)
    except ValueError as e:
        raise ConfigError(src, "(content)", str(e), "finite values") from None
    if not hmac.compare_digest(got, want):
        raise ConfigError(src, "signature.sha256", got[:16] + "...",
                          "the signature of the content (the file was edited after validation, or is not ours)")
    val = data.get("validation", {})
    if val.get("passed") is not True:
        raise ConfigError(src, "validation.passed", val.get("passed"), "true (the Monte Carlo's criteria did not pass)")
    if check_code:
        cur = code_sha256()
        if val.get("code_sha256") != cur:
            raise ConfigError(src, "validation.code_sha256", str(val.get("code_sha256"))[:16] + "...",
                              f"the running code's {cur[:16]}... (validated with other flight/perception code: "
                              "re-run `mirrorbench landing`)")
    params = flight_params_from_dict(data.get("params", {}), src + ": params")
    return ValidatedParams(params=params, validation=val, rig=data.get("rig", {}), path=p)
