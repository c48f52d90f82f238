"""The landing Monte Carlo: ``mirrorbench landing experiments/landing.toml`` -> ``reports/landing/``.

Groups of simulated landings (:func:`mirrorbench.flight.simflight.fly_simulation`):

- ``main`` (indoor, the rendered camera in the loop): ``landings`` per controller from Table 2-style
  starts (the marker in the forward view, 1.5 m up), PAIRED: landing ``i`` has the same start and
  seed for every controller;
- ``sensitivity``: one parameter at a time at each of its values (the unpublished rc gain first),
  ``sensitivity.landings`` per value and controller, with the frame source of ``sensitivity.frames``
  (synthetic by default: it isolates the dynamics from the perception at a fraction of the cost);
- ``outdoor``: the outdoor scene with wind (Dryden gusts), ``outdoor.landings`` per controller;
- ``compare``: its own list of controllers on the main starts (:mod:`mirrorbench.flight.compare`:
  the paper controller's presets, the controllers at equal speed caps);
- ``replay``: the first ``replay.flights`` main flights re-rendered at full fidelity
  (:mod:`mirrorbench.flight.replay`) to check that the reduced camera finds what the full one would.

Every landing is keyed by the sha256 of what determines it (scene, parameters, controller, seed,
start, code hash) and written whole to ``flights/<id>/`` (renamed into place): a rerun skips the
landings already flown (resumable), and only re-writes the report.

Outputs: ``runs.csv`` / ``runs.parquet`` (one row per landing; the issue's columns ``controller``,
``seed``, ``landed``, ``landing_error_m``, ``duration_s``, ``step1_s`` .. ``step4_s`` and more),
``table2.csv`` (the paper's layout: per controller one row per run and an Average row),
``table2_compare.csv``, ``errors.csv``, ``paired.csv``, ``sensitivity.csv``, ``outdoor.csv``, the
plots (``fig13_landing_errors.png``, ``fig12_<controller>.png``, ``step_times.png``,
``sensitivity.png``), ``replay.csv``, ``run.json``, ``README.md`` and, for each controller whose
main group meets ``[criteria]``, ``validated_params_<controller>.toml``; ``validated_params.toml``
is the fastest of those.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import math
import os
import platform
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from mirrorbench.atomic_io import atomic_write
from mirrorbench.config.schema import apply_overrides, build, read_toml, spec
from mirrorbench.errors import ConfigError

#: Table 2 of the paper (10 indoor landings), seconds.
PAPER_TABLE2 = {
    "step1_s": [15.59, 20.71, 16.20, 16.64, 17.20, 14.85, 12.84, 17.01, 18.86, 14.33],
    "step2_s": [8.89, 13.20, 12.98, 11.53, 6.73, 12.21, 10.30, 13.30, 14.61, 11.84],
    "step3_s": [2.01, 2.31, 2.51, 2.21, 2.11, 2.11, 2.31, 2.12, 2.41, 2.41],
    "step4_s": [3.02, 3.21, 3.21, 3.32, 3.52, 2.91, 3.82, 3.22, 3.42, 3.22],
    "duration_s": [29.51, 39.43, 34.90, 33.70, 29.56, 32.08, 29.27, 35.65, 39.30, 31.80],
}
PAPER_MEAN_ERROR_CM = 6.125
PAPER_MEAN_TIME_S = 33.52
STEPS = ("step1_s", "step2_s", "step3_s", "step4_s")
STEP_NAMES = {"step1_s": "Step 1 (forward view -> top view)", "step2_s": "Step 2 (top view -> hover at landing altitude)",
              "step3_s": "Step 3 (horizontal displacement)", "step4_s": "Step 4 (vertical landing)",
              "duration_s": "Total"}
RUN_COLUMNS = ("landing_id", "group", "environment", "variant", "controller", "index", "seed", "frames_source",
               "start_distance_m", "start_lateral_m", "start_height_m", "start_yaw_deg", "landed", "success",
               "on_marker", "landing_error_m", "err_x_m", "err_y_m", *STEPS, "duration_s", "end_reason",
               "n_failsafes", "final_blind", "capture_distance_m", "blind_time_s", "frames", "frames_detected",
               "detections_forward", "detections_mirror", "wall_s", "cpu_s", "render_s")


# ----------------------------------------------------------------------------- the experiment file
@dataclass(frozen=True)
class Criteria:
    success_rate_min: float = spec(0.9, lo=0.0, hi=1.0, doc="landed with no failsafe")
    on_marker_rate_min: float = spec(0.9, lo=0.0, hi=1.0, doc="touchdown inside the outer square")
    mean_error_m_max: float = spec(0.10, lo=0.0, hi=10.0)


@dataclass(frozen=True)
class ReplayConfig:
    flights: int = spec(1, lo=0, hi=1000, doc="main flights re-rendered at full fidelity")
    every: int = spec(10, lo=1, hi=10000)
    scale: float = spec(1.0, lo=0.05, hi=2.0)
    spp: int = spec(16, lo=1, hi=4096)
    max_frames: int = spec(40, lo=1, hi=100000)


@dataclass
class Group:
    name: str
    environment: str
    scene_path: Path
    landings: int
    start: dict
    params: dict
    frames: str
    variant: str = ""
    controllers: list | None = None  # None: the experiment's


@dataclass
class LandingExperiment:
    """A parsed ``experiments/landing.toml`` (see the shipped file for every field)."""

    name: str
    description: str
    source: str
    controllers: list
    seed: int
    groups: list
    criteria: Criteria
    replay: ReplayConfig
    raw: dict = field(default_factory=dict)


_TOP = {"name", "description", "scene", "controllers", "landings", "seed", "start", "params", "criteria", "replay",
        "sensitivity", "outdoor", "compare", "quick"}


def _range(v, source, path):
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return (float(v), float(v))
    if isinstance(v, list) and len(v) == 2 and all(isinstance(x, (int, float)) for x in v) and v[0] <= v[1]:
        return (float(v[0]), float(v[1]))
    raise ConfigError(source, path, v, "a number or a range [lo, hi] with lo <= hi")


def _start(d: dict, source: str, prefix: str) -> dict:
    allowed = {"distance_m", "lateral_m", "height_m", "yaw_deg"}
    for k in d:
        if k not in allowed:
            raise ConfigError(source, prefix + k, d[k], "one of " + ", ".join(sorted(allowed)))
    out = {"distance_m": (2.6, 2.9), "lateral_m": (-0.2, 0.2), "height_m": (1.5, 1.5), "yaw_deg": (0.0, 0.0)}
    out.update({k: _range(v, source, prefix + k) for k, v in d.items()})
    return out


def _check_params(params: dict, source: str, prefix: str) -> dict:
    from mirrorbench.flight.params import flight_params_from_dict

    flat = {}
    nested = {}
    for k, v in params.items():
        if "." in k:
            flat[k] = v
        else:
            nested[k] = v
    data = apply_overrides(nested, flat, source) if flat else nested
    try:
        flight_params_from_dict(data, source)
    except ConfigError as e:
        raise ConfigError(source, prefix + e.field, e.value, e.allowed) from None
    return data


def load_experiment(path, quick: bool = False) -> LandingExperiment:
    """Parse and validate a landing experiment; clear ConfigErrors naming file and field."""
    from mirrorbench.flight.controllers import CONTROLLERS

    p = Path(path)
    src = str(p)
    data = read_toml(p)
    for k in data:
        if k not in _TOP:
            raise ConfigError(src, k, data[k], "one of " + ", ".join(sorted(_TOP)))
    if quick:
        q = data.get("quick", {})
        data = _merge(data, q)
    base = p.parent

    def scene_path(v, key):
        if not isinstance(v, str):
            raise ConfigError(src, key, v, "a scene TOML path")
        sp = (base / v) if not Path(v).is_absolute() else Path(v)
        if not sp.is_file():
            raise ConfigError(src, key, v, "an existing scene TOML (relative to the experiment file)")
        return sp

    ctrls = data.get("controllers", ["paper", "cascade"])
    if not isinstance(ctrls, list) or not ctrls or any(c not in CONTROLLERS for c in ctrls):
        raise ConfigError(src, "controllers", ctrls, "a non-empty list of " + ", ".join(CONTROLLERS))
    landings = data.get("landings", 10)
    if not isinstance(landings, int) or landings < 0:
        raise ConfigError(src, "landings", landings, "an integer >= 0")
    seed = data.get("seed", 0)
    if not isinstance(seed, int) or seed < 0:
        raise ConfigError(src, "seed", seed, "an integer >= 0")
    main_params = _check_params(data.get("params", {}), src, "params.")
    groups = [Group("main", "indoor", scene_path(data.get("scene", "../scenes/table1_indoor.toml"), "scene"), landings,
                    _start(data.get("start", {}), src, "start."), main_params,
                    str(main_params.get("fidelity", {}).get("frames", "render")))]
    sens = data.get("sensitivity", {})
    if sens:
        s_land = sens.get("landings", 5)
        frames = sens.get("frames", "synthetic")
        if frames not in ("render", "synthetic"):
            raise ConfigError(src, "sensitivity.frames", frames, "render or synthetic")
        for key, values in sens.get("sweep", {}).items():
            if not isinstance(values, list) or not values:
                raise ConfigError(src, f"sensitivity.sweep.{key}", values, "a non-empty list of values")
            for v in values:
                par = _check_params(apply_overrides(main_params, {key: v, "fidelity.frames": frames}, src), src,
                                    f"sensitivity.sweep.{key}: ")
                groups.append(Group("sensitivity", "indoor", groups[0].scene_path, s_land, groups[0].start, par, frames,
                                    variant=f"{key}={v}"))
        if sens.get("baseline", True) and sens.get("sweep"):
            par = _check_params(apply_overrides(main_params, {"fidelity.frames": frames}, src), src, "sensitivity.")
            groups.append(Group("sensitivity", "indoor", groups[0].scene_path, s_land, groups[0].start, par, frames,
                                variant="baseline"))
    out = data.get("outdoor", {})
    if out:
        frames = out.get("frames", "synthetic")
        par = _check_params(_merge(main_params, out.get("params", {})), src, "outdoor.params.")
        par = apply_overrides(par, {"fidelity.frames": frames})
        groups.append(Group("outdoor", "outdoor", scene_path(out.get("scene", "../scenes/outdoor.toml"), "outdoor.scene"),
                            out.get("landings", 5), _start(out.get("start", {}), src, "outdoor.start."), par, frames))
    from mirrorbench.flight.compare import compare_group

    cmp = compare_group(data, groups[0], main_params, src)
    if cmp is not None:
        groups.append(cmp)
    crit = build(Criteria, data.get("criteria", {}), src, "criteria.")
    rep = build(ReplayConfig, data.get("replay", {}), src, "replay.")
    return LandingExperiment(name=str(data.get("name", p.stem)), description=str(data.get("description", "")),
                             source=src, controllers=list(ctrls), seed=seed, groups=groups, criteria=crit, replay=rep,
                             raw=data)


def _merge(a: dict, b: dict) -> dict:
    """Deep merge of ``b`` into ``a``; a ``sweep`` table is replaced, not merged."""
    out = copy.deepcopy(a)
    for k, v in (b or {}).items():
        if isinstance(v, dict) and isinstance(out.get(k), dict) and k != "sweep":
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


# ----------------------------------------------------------------------------- jobs
def draw_start(ranges: dict, seed: int, index: int) -> dict:
    """Landing ``index``'s start: uniform in each range (the same for every controller)."""
    rng = np.random.default_rng([int(seed), int(index), 0x5A])
    return {k: float(lo if lo == hi else rng.uniform(lo, hi)) for k, (lo, hi) in sorted(ranges.items())}


def _jobs(exp: LandingExperiment) -> list[dict]:
    from mirrorbench.bench.runner import dataset_code_hash
    from mirrorbench.flight.params import code_sha256

    code = code_sha256() + dataset_code_hash()  # the flight/perception code and the rendering code
    jobs = []
    for g in exp.groups:
        for i in range(g.landings):
            start = draw_start(g.start, exp.seed, i)
            seed = exp.seed * 1000 + i
            for c in g.controllers or exp.controllers:
                params = apply_overrides(g.params, {"controller.name": c, **{f"start.{k}": v for k, v in start.items()}})
                key_src = {"scene": str(g.scene_path.read_bytes().decode()), "params": params, "seed": seed, "code": code}
                key = hashlib.sha256(json.dumps(key_src, sort_keys=True, default=str).encode()).hexdigest()[:10]
                tag = g.name if not g.variant else f"{g.name}-{_slug(g.variant)}"
                jobs.append({"id": f"{tag}-{c}-{i:02d}-{key}", "group": g, "controller": c, "index": i, "seed": seed,
                             "start": start, "params": params})
    return jobs


def _slug(s: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in s)[:40]


def fly_landing(job: dict, out_dir: Path, pool) -> dict:
    """Fly landing ``job`` into ``out_dir`` (its files); returns the summary. The serial run and a
    Dask worker (:mod:`mirrorbench.flight.montecarlo_dask`) both fly through here."""
    from mirrorbench.config.scene import load_scene
    from mirrorbench.flight.camera import flight_scene
    from mirrorbench.flight.params import flight_params_from_dict
    from mirrorbench.flight.simflight import fly_simulation

    g: Group = job["group"]
    scene = load_scene(g.scene_path)
    params = flight_params_from_dict(job["params"], job["id"])
    renderer = pool.get(flight_scene(scene, params.fidelity)) if params.fidelity.frames == "render" else None
    return fly_simulation(scene, params, job["seed"], out_dir, renderer=renderer,
                          extra_summary={"landing_id": job["id"], "group": g.name, "variant": g.variant,
                                         "environment": g.environment})


def _fly_job(job: dict, flights_dir: Path, pool) -> dict:
    final = flights_dir / job["id"]
    if (final / "summary.json").is_file():
        return json.loads((final / "summary.json").read_text())
    tmp = flights_dir / (".tmp-" + job["id"])
    if tmp.exists():
        shutil.rmtree(tmp)
    summary = fly_landing(job, tmp, pool)
    if summary.get("end_reason") == "interrupted":  # Ctrl-C: the drone landed; stop, keep nothing half-done
        shutil.rmtree(tmp, ignore_errors=True)
        raise KeyboardInterrupt
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    return summary


def _row(job: dict, s: dict) -> dict:
    g: Group = job["group"]
    st = s.get("steps_s", {})
    success = bool(s["landed"] and s["end_reason"] == "nominal")
    return {"landing_id": job["id"], "group": g.name, "environment": g.environment, "variant": g.variant,
            "controller": job["controller"], "index": job["index"], "seed": job["seed"], "frames_source": g.frames,
            "start_distance_m": job["start"]["distance_m"], "start_lateral_m": job["start"]["lateral_m"],
            "start_height_m": job["start"]["height_m"], "start_yaw_deg": job["start"]["yaw_deg"],
            "landed": bool(s["landed"]), "success": success, "on_marker": bool(s.get("on_marker") or False),
            "landing_error_m": _f(s.get("landing_error_m")), "err_x_m": _f(s.get("landing_error_x_m")),
            "err_y_m": _f(s.get("landing_error_y_m")), **{k: _f(st.get(k)) for k in STEPS},
            "duration_s": _f(s.get("duration_s")), "end_reason": s["end_reason"], "n_failsafes": len(s.get("failsafes", [])),
            "final_blind": bool(s.get("final_blind", False)),
            "capture_distance_m": _f(s.get("capture_distance_m")), "blind_time_s": _f(s.get("blind_time_s")),
            "frames": int(s.get("frames", 0)), "frames_detected": int(s.get("frames_detected", 0)),
            "detections_forward": int(s.get("detections_by_view", {}).get("forward", 0)),
            "detections_mirror": int(s.get("detections_by_view", {}).get("mirror", 0)),
            "wall_s": _f(s.get("wall_s")), "cpu_s": _f(s.get("cpu_s")), "render_s": _f(s.get("render_s_total"))}


def _f(x) -> float:
    return math.nan if x is None else float(x)


# ----------------------------------------------------------------------------- run
def progress_note(job: dict, row: dict) -> str:
    """The progress bar's text for a finished landing."""
    err = row["landing_error_m"]
    return (f"{job['group'].name} {job['controller']} #{job['index']}: " + ("landed" if row["landed"] else "NOT landed")
            + (f" {100 * err:.0f} cm" if math.isfinite(err) else ""))


def _fly_serial(jobs: list, order: list, flights: Path, desc: str, progress: bool):
    """Fly ``jobs`` in ``order`` in this process; ``(rows, walls, fresh)``."""
    from mirrorbench.bench.runner import RendererPool

    flights.mkdir(parents=True, exist_ok=True)
    pool = RendererPool()
    rows, walls = [], []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), desc=desc, unit="landing")
    fresh = 0
    try:
        for k in order:
            job = jobs[k]
            cached = (flights / job["id"] / "summary.json").is_file()
            s = _fly_job(job, flights, pool)
            fresh += not cached
            rows.append((k, _row(job, s)))
            walls.append(0.0 if cached else float(s.get("wall_s", 0.0)))
            if bar is not None:
                bar.set_postfix_str(progress_note(job, rows[-1][1]))
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
        pool.close()
    return rows, walls, fresh


def run_landing_experiment(path, out=None, quick: bool = False, progress: bool = True, workers: int = 1,
                           scheduler: str | None = None) -> Path:
    """Fly every landing of the experiment (skipping finished ones), write the report; returns README.md.

    ``workers`` > 1 or ``scheduler``: the landings not flown yet fly on a Dask cluster
    (:mod:`mirrorbench.flight.montecarlo_dask`; the same files), and run.json gains ``cluster``."""
    from mirrorbench.dataset.provenance import dataset_code_hash

    exp = load_experiment(path, quick=quick)
    out = Path(out) if out else Path("reports") / (exp.name + ("_quick" if quick else ""))
    flights = out / "flights"
    jobs = _jobs(exp)
    from mirrorbench.flight.params import code_sha256

    code_hash = code_sha256()  # the code these landings are flown with (the validated file records it)
    t0 = time.perf_counter()
    load0 = os.getloadavg()
    order = sorted(range(len(jobs)), key=lambda k: jobs[k]["group"].frames != "render")  # renders first
    cluster_info = None
    if workers > 1 or scheduler:
        from mirrorbench.flight.montecarlo_dask import fly_distributed

        rows, walls, fresh, cluster_info = fly_distributed(jobs, order, flights, f"landing {exp.name}", progress,
                                                           workers=workers, scheduler=scheduler)
    else:
        rows, walls, fresh = _fly_serial(jobs, order, flights, f"landing {exp.name}", progress)
    runs = pd.DataFrame([r for _, r in sorted(rows)], columns=list(RUN_COLUMNS))
    _atomic_df(runs, out / "runs.parquet", "parquet")
    _atomic_df(runs, out / "runs.csv", "csv")
    t_fly = time.perf_counter() - t0
    replay_rows = _replays(exp, runs, flights, progress)
    t_total = time.perf_counter() - t0
    run_info = {"kind": "landing", "experiment": exp.source, "name": exp.name, "quick": quick,
                "controllers": exp.controllers, "seed": exp.seed, "groups": [
                    {"name": g.name, "variant": g.variant, "environment": g.environment, "scene": str(g.scene_path),
                     "controllers": g.controllers or exp.controllers,
                     "landings": g.landings, "frames": g.frames, "start": g.start, "params": g.params}
                    for g in exp.groups],
                "criteria": dataclasses.asdict(exp.criteria), "replay": dataclasses.asdict(exp.replay),
                "landings_total": len(jobs), "landings_flown_now": fresh, "wall_fly_s": t_fly, "wall_total_s": t_total,
                "wall_per_fresh_landing_s": (sum(walls) / fresh) if fresh else None,
                "load_average_start": load0, "load_average_end": os.getloadavg(),
                "code_sha256": code_hash,
                # the rendering code of the camera in the loop; a finished landing is reused only when
                # its id (which hashes this and code_sha256) matches, so nothing stale is reused
                "dataset_code_hash": dataset_code_hash()[:8], "reuse_stale": False,
                "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "python": sys.version.split()[0]},
                "versions": _versions(), **({"cluster": cluster_info} if cluster_info is not None else {})}
    from mirrorbench.flight.log import write_json

    write_json(run_info, out / "run.json")
    from mirrorbench.flight.report import write_landing_report

    return write_landing_report(out, exp, runs, replay_rows, run_info)


def rebuild_report(out, experiment=None) -> Path:
    """Rewrite the report of a finished run from ``runs.parquet``, ``run.json`` and the flights'
    replay files alone (no flying); ``experiment`` defaults to the one recorded in run.json."""
    from mirrorbench.errors import InputError
    from mirrorbench.flight.report import write_landing_report

    out = Path(out)
    for name in ("runs.parquet", "run.json"):
        if not (out / name).is_file():
            raise InputError(f"{out}: no {name} (expected the output directory of `mirrorbench landing`)")
    info = json.loads((out / "run.json").read_text())
    exp = load_experiment(experiment or info["experiment"], quick=bool(info.get("quick")))
    runs = pd.read_parquet(out / "runs.parquet")
    _atomic_df(runs, out / "runs.csv", "csv")
    return write_landing_report(out, exp, runs, _replay_table(exp, runs, out / "flights"), info)


def _replay_table(exp, runs: pd.DataFrame, flights: Path) -> pd.DataFrame:
    rows = []
    main = runs[(runs["group"] == "main") & (runs["frames_source"] == "render")]
    for _, r in main.head(exp.replay.flights).iterrows():
        f = flights / r["landing_id"] / "replay.json"
        if f.is_file():
            rows.append(_replay_row(r, json.loads(f.read_text())))
    return pd.DataFrame(rows)


def _replay_row(r, rj: dict) -> dict:
    return {"landing_id": r["landing_id"], "controller": r["controller"], "frames": rj["frames"],
            "agreement_forward": rj["agreement"]["forward"], "agreement_mirror": rj["agreement"]["mirror"],
            "n_full_forward": rj["n_full_detected"]["forward"], "n_full_mirror": rj["n_full_detected"]["mirror"],
            "median_abs_delta_forward_cm": rj["median_abs_delta_cm"]["forward"],
            "median_abs_delta_mirror_cm": rj["median_abs_delta_cm"]["mirror"],
            "capture_distance_flight_m": rj["capture_distance_flight_m"],
            "capture_distance_full_m": rj["capture_distance_full_m"]}


def _replays(exp, runs: pd.DataFrame, flights: Path, progress: bool) -> pd.DataFrame:
    from mirrorbench.flight.replay import replay_flight

    rows = []
    main = runs[(runs["group"] == "main") & (runs["frames_source"] == "render")]
    for _, r in main.head(exp.replay.flights).iterrows():
        d = flights / r["landing_id"]
        if not (d / "replay.json").is_file():
            replay_flight(d, every=exp.replay.every, scale=exp.replay.scale, spp=exp.replay.spp, progress=progress,
                          max_frames=exp.replay.max_frames)
        rows.append(_replay_row(r, json.loads((d / "replay.json").read_text())))
    return pd.DataFrame(rows)


def _atomic_df(df: pd.DataFrame, path: Path, kind: str) -> None:
    """``df`` as CSV (6 significant digits) or Parquet, written atomically."""
    if kind == "csv":
        atomic_write(path, lambda p: df.to_csv(p, index=False, float_format="%.6g"))
    else:
        atomic_write(path, lambda p: df.to_parquet(p, index=False))


def _versions() -> dict:
    from importlib import metadata

    out = {}
    for mod in ("mirrorbench", "numpy", "cv2", "pandas"):
        try:
            m = __import__(mod)
            out[mod] = getattr(m, "__version__", "?")
        except Exception:  # noqa: BLE001 - version report only
            out[mod] = None
    # Mitsuba and Dr.Jit from their metadata: importing them here (not through render.variant's
    # choose_variant, which points Dr.Jit at a libLLVM >= 17 first) bound Dr.Jit to the system's
    # libLLVM-15, whose code generator aborts ("Cannot select: fmaximum") on the next rendered
    # landing in this process
    for mod in ("mitsuba", "drjit"):
        try:
            out[mod] = metadata.version(mod)
        except metadata.PackageNotFoundError:
            out[mod] = None
    return out
