"""The calibration study (``experiments/calibration.toml`` -> ``reports/calibration/``).

Every hand-eye and mirror figure comes from RENDERED images (Mitsuba, through
:class:`~mirrorbench.render.renderer.Renderer`), the same pipeline as ``mirrorbench calibrate``.
Images depend only on the poses, so the IMU sweeps reuse one set of renders per seed.

Writes ``handeye_noise.csv``, ``handeye_drift.csv``, ``handeye_motions.csv``,
``mirror_views.csv``, ``propagation.csv``, ``propagation_renders.csv``, one PNG per study and a
README.md with the tables.

Run: ``.venv/bin/python -m mirrorbench.calib.report experiments/calibration.toml``.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from mirrorbench.calib.board import board_pose, detect_corners
from mirrorbench.calib.handeye import METHODS, DegenerateCalibration, calibrate_handeye
from mirrorbench.calib.imu import TelloImuModel
from mirrorbench.calib.mirror_calib import calibrate_mirror, top_view_error_m
from mirrorbench.calib.sequence import SequenceConfig, generate_sequence
from mirrorbench.calib.stationary import detect_stationary, pair_images
from mirrorbench.config.schema import build, read_toml, spec
from mirrorbench.errors import ConfigError
from mirrorbench.optics.mirror import CameraMount, MirrorModel
from mirrorbench.transforms import apply_T, reflection_T, rotation_angle


@dataclass(frozen=True)
class HandEyeStudy:
    scale: float = spec(0.25, lo=0.05, hi=1.0)
    spp: int = spec(16, lo=1, hi=4096)
    seeds: list[int] = spec([0, 1, 2], lo=0, hi=2**31 - 1)
    true_pitch_deg: float = spec(10.7, lo=-45.0, hi=45.0)
    true_roll_deg: float = spec(0.5, lo=-45.0, hi=45.0)
    noise_deg: list = spec([0.0, 0.1, 0.3, 0.5, 1.0], lo=0.0, hi=10.0)
    drift_deg_per_min: list = spec([0.0, 2.0, 5.0], lo=0.0, hi=60.0)
    default_noise_deg: float = spec(0.1, lo=0.0, hi=10.0)
    default_drift_deg_per_min: float = spec(2.0, lo=0.0, hi=60.0)
    orders: str = spec("1-2-1-3-1, 1-2-1-3-1-4, 1-2-1-3-1-4-5-4, 1-2-1-3-1-4-5-4-6-4",
                       doc="comma-separated pose orders, poses 1..6 joined by '-'")
    repeats: list[int] = spec([1, 2, 3], lo=1, hi=20)


@dataclass(frozen=True)
class MirrorStudy:
    scale: float = spec(0.5, lo=0.1, hi=1.0)
    spp: int = spec(16, lo=1, hi=4096)
    seeds: list[int] = spec([0, 1, 2], lo=0, hi=2**31 - 1)
    tilt_true_deg: float = spec(31.5, lo=10.0, hi=60.0)
    tilt_nominal_deg: float = spec(30.0, lo=10.0, hi=60.0)
    views: list[int] = spec([1, 2, 3, 4, 6, 8], lo=1, hi=8)


@dataclass(frozen=True)
class PropagationStudy:
    tilt_errors_deg: list = spec([0.5, 1.0, 2.0], lo=0.01, hi=10.0)
    ranges_m: list = spec([0.25, 0.5, 1.0, 1.5, 2.0, 3.0], lo=0.01, hi=100.0)


@dataclass(frozen=True)
class CalibrationExperiment:
    name: str = spec("calibration")
    out_dir: str = spec("reports/calibration")
    handeye: HandEyeStudy = field(default_factory=HandEyeStudy)
    mirror: MirrorStudy = field(default_factory=MirrorStudy)
    propagation: PropagationStudy = field(default_factory=PropagationStudy)


def _save(fig, out: Path, name: str, files: list) -> None:
    """Lay out, write ``fig`` as ``out/name`` (PNG, 120 dpi), close it, record ``name``."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(out / name, dpi=120)
    plt.close(fig)
    files.append(name)


def load_experiment(path) -> CalibrationExperiment:
    exp = build(CalibrationExperiment, read_toml(path), str(path))
    parse_orders(exp.handeye.orders, str(path))
    return exp


def parse_orders(text: str, source: str = "<config>") -> list[tuple]:
    out = []
    for item in text.split(","):
        try:
            o = tuple(int(x) for x in item.strip().split("-"))
        except ValueError:
            raise ConfigError(source, "handeye.orders", item.strip(), "poses 1..6 joined by '-'") from None
        if not o or any(k not in range(1, 7) for k in o):
            raise ConfigError(source, "handeye.orders", item.strip(), "poses 1..6 joined by '-'")
        out.append(o)
    return out


# ------------------------------------------------------------------------------- hand-eye
class _HandEyeBench:
    """One Renderer (true mount) for all hand-eye runs; board poses cached per pose sequence."""

    def __init__(self, st: HandEyeStudy):
        from mirrorbench.calib.simulate import DEFAULT_SCENE, MARKER_AWAY
        from mirrorbench.config.scene import load_scene
        from mirrorbench.render.renderer import Renderer

        self.st = st
        self.mount = CameraMount(tilt_down_deg=st.true_pitch_deg, roll_deg=st.true_roll_deg)
        scene = load_scene(DEFAULT_SCENE, [f"camera.scale={st.scale}", "mirror.enabled=false", MARKER_AWAY,
                                           f"mount.tilt_down_deg={st.true_pitch_deg}", f"mount.roll_deg={st.true_roll_deg}"])
        base = SequenceConfig(mount_true=self.mount)
        self.board = base.board
        T0 = generate_sequence(base).T_world_board
        self.renderer = Renderer(scene, textured_planes=[{"name": "board", "image": self.board.image(24),
                                                          "size_m": self.board.size_m, "T_world_plane": T0}])
        self.camera = self.renderer.camera
        self._cache = {}
        self.frames = 0

    def board_poses(self, seq, key) -> list:
        if key not in self._cache:
            out = []
            for h in seq.holds:
                img = self.renderer.render(h["T_world_body"], spp=self.st.spp, seed=hash(key) % 100000 + h["index"])
                self.frames += 1
                c = detect_corners(img, self.board)
                out.append(None if c is None else board_pose(c, self.board, self.camera)[0])
            self._cache[key] = out
        return self._cache[key]

    def run(self, seed, imu: TelloImuModel, order=None, repeats=1, jitter=0.0, drift_fit=True) -> dict:
        cfg = SequenceConfig(mount_true=self.mount, imu=imu, order=order or SequenceConfig().order,
                             repeats=repeats, jitter_deg=jitter)
        seq = generate_sequence(cfg, seed=seed)
        T_cb_holds = self.board_poses(seq, (seed, cfg.order, repeats, jitter))
        ivs = detect_stationary(seq.imu)
        pairs = pair_images(ivs, [h["t_image_s"] for h in seq.holds])
        R_nb, T_cb, times = [], [], []
        for iv, k in zip(ivs, pairs):
            if k is None or T_cb_holds[k] is None:
                continue
            R_nb.append(iv.R_nav_body)
            T_cb.append(T_cb_holds[k])
            times.append(0.5 * (iv.t_start_s + iv.t_stop_s))
        row = {"seed": seed, "n_holds": len(seq.holds), "n_intervals": len(ivs), "n_used": len(R_nb)}
        try:
            res = calibrate_handeye(R_nb, T_cb, seq.T_body_cam_nominal, times_s=times if drift_fit else None)
        except DegenerateCalibration as e:
            row["refused"] = str(e)
            return row
        R_true = seq.T_body_cam_true[:3, :3]
        for m, v in res.per_method.items():
            R = np.asarray(v["R_body_cam"])
            row[f"err_{m}_deg"] = math.degrees(rotation_angle(R, R_true)) if np.isfinite(R).all() else float("nan")
        row["residual_deg"] = res.residual_rms_deg
        row["axis_spread"] = res.motions["axis_spread"]
        row["drift_fit_deg_per_min"] = res.motions.get("yaw_drift_deg_per_min", float("nan"))
        row["refused"] = ""
        return row


def _summ(df: pd.DataFrame, by: list) -> pd.DataFrame:
    cols = [f"err_{m}_deg" for m in METHODS]
    ok = df[df["refused"] == ""] if "refused" in df else df
    g = ok.groupby(by)[cols]
    out = g.mean().add_suffix("_mean").join(g.max().add_suffix("_max"))
    n_all = df.groupby(by).size().rename("n_runs")
    out = out.join(g.size().rename("n_ok")).join(n_all, how="right")
    return out.reset_index()


def handeye_studies(st: HandEyeStudy, log=print) -> dict:
    b = _HandEyeBench(st)
    try:
        rows = []
        for nz in st.noise_deg:
            for s in st.seeds:
                imu = TelloImuModel(noise_deg=nz, yaw_drift_deg_per_min=st.default_drift_deg_per_min)
                rows.append({"noise_deg": nz, **b.run(s, imu)})
        noise = pd.DataFrame(rows)
        log(f"  hand-eye vs noise: {len(rows)} runs")
        rows = []
        for dr in st.drift_deg_per_min:
            for fit in (True, False):
                for s in st.seeds:
                    imu = TelloImuModel(noise_deg=st.default_noise_deg, yaw_drift_deg_per_min=dr)
                    rows.append({"drift_deg_per_min": dr, "drift_fit": fit, **b.run(s, imu, drift_fit=fit)})
        drift = pd.DataFrame(rows)
        log(f"  hand-eye vs drift: {len(rows)} runs")
        rows = []
        imu = TelloImuModel(noise_deg=st.default_noise_deg, yaw_drift_deg_per_min=st.default_drift_deg_per_min)
        for o in parse_orders(st.orders):
            for s in st.seeds:
                rows.append({"motion_set": "-".join(map(str, o)), "n_motions": len(o) - 1, **b.run(s, imu, order=o)})
        for rep in st.repeats:
            if rep == 1:
                continue
            for s in st.seeds:
                o = SequenceConfig().order
                rows.append({"motion_set": f"paper x{rep}", "n_motions": len(o) * rep - 1,
                             **b.run(s, imu, order=o, repeats=rep, jitter=2.0)})
        motions = pd.DataFrame(rows)
        log(f"  hand-eye vs motions: {len(rows)} runs; {b.frames} frames rendered")
        return {"noise": noise, "drift": drift, "motions": motions, "frames": b.frames}
    finally:
        b.renderer.close()


# ------------------------------------------------------------------------------- mirror
def mirror_studies(st: MirrorStudy, log=print) -> dict:
    from mirrorbench.calib.pipeline import load_mirror_observations
    from mirrorbench.calib.simulate import MirrorSessionConfig, write_mirror_session

    cfg = dataclasses.replace(MirrorSessionConfig(), tilt_true_deg=st.tilt_true_deg,
                              tilt_nominal_deg=st.tilt_nominal_deg)
    rows, prop = [], []
    for s in st.seeds:
        with tempfile.TemporaryDirectory() as td:
            sim = write_mirror_session(td, cfg, seed=s, scale=st.scale, spp=st.spp)
            obs = load_mirror_observations(td)
        cam, board, T_bc = obs["camera"], obs["board"], obs["T_body_cam"]
        truth = sim["truth"]
        n_t = np.asarray(truth["normal_cam"])
        rng = np.random.default_rng(s)
        nv = len(obs["P_views"])
        for k in st.views:
            if k > nv:
                continue
            idx = sorted(rng.choice(nv, size=k, replace=False))
            pl = calibrate_mirror([obs["P_views"][i] for i in idx], [obs["uv_views"][i] for i in idx], cam, board)
            rows.append({"seed": s, "n_views": k, "tilt_deg": pl.tilt_deg(T_bc),
                         "tilt_err_deg": pl.tilt_deg(T_bc) - st.tilt_true_deg,
                         "normal_err_deg": math.degrees(math.acos(float(np.clip(n_t @ pl.normal_cam, -1, 1)))),
                         "offset_err_mm": 1000 * (pl.offset_m - truth["offset_m"]), "rms_px": pl.rms_px})
        # propagation on renders: pose of the board from the top view with the nominal mirror
        mount = CameraMount.from_T(T_bc)
        g_nom = obs["mirror_nominal"].geometry(mount)
        g_true = dataclasses.replace(obs["mirror_nominal"], tilt_deg=st.tilt_true_deg).geometry(mount)
        full = calibrate_mirror(obs["P_views"], obs["uv_views"], cam, board)
        for P, uv, f in zip(obs["P_views"], obs["uv_views"], obs["files"]):
            T_v, _ = board_pose(uv, board, cam, mirrored=True)
            c_true = P.mean(axis=0)
            prop.append({"seed": s, "view": f, "range_m": float(np.linalg.norm(c_true)),
                         "err_nominal_measured_cm": 100 * float(np.linalg.norm(apply_T(g_nom.reflection_T, T_v[:3, 3]) - c_true)),
                         "err_nominal_predicted_cm": 100 * float(top_view_error_m(g_true.reflection_T, g_nom.reflection_T, c_true[None])[0]),
                         "err_calibrated_cm": 100 * float(np.linalg.norm(apply_T(full.reflection_T, T_v[:3, 3]) - c_true)),
                         "err_true_mirror_cm": 100 * float(np.linalg.norm(apply_T(g_true.reflection_T, T_v[:3, 3]) - c_true))})
        log(f"  mirror: seed {s} done")
    return {"views": pd.DataFrame(rows), "renders": pd.DataFrame(prop)}


def propagation_table(st: PropagationStudy, tilt_nominal_deg: float = 30.0) -> pd.DataFrame:
    """Top-view position error (cm) of a point at ``range`` along the mirror view's central ray
    (from the mirror) when the mirror is ``e`` degrees steeper than assumed (optics model)."""
    mount = CameraMount()
    g0 = MirrorModel(tilt_deg=tilt_nominal_deg).geometry(mount)
    c = g0.edge_centre_cam + 0.5 * g0.length_m * g0.up_slope_cam
    d = c / np.linalg.norm(c)
    d_ref = d - 2 * (d @ g0.normal_cam) * g0.normal_cam
    rows = []
    for e in st.tilt_errors_deg:
        g1 = MirrorModel(tilt_deg=tilt_nominal_deg + e).geometry(mount)
        for r in st.ranges_m:
            P = c + r * d_ref
            err = top_view_error_m(g1.reflection_T, g0.reflection_T, P[None])[0]
            rows.append({"tilt_err_deg": e, "range_m": r, "err_cm": 100 * err,
                         "err_per_deg_cm": 100 * err / e, "two_e_r_cm": 100 * 2 * math.radians(e) * r})
    return pd.DataFrame(rows)


# ------------------------------------------------------------------------------- report
def _plots(out: Path, he: dict, mi: dict, pr: pd.DataFrame, exp: CalibrationExperiment) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    fig, ax = plt.subplots(figsize=(6, 4))
    s = _summ(he["noise"], ["noise_deg"])
    for m in METHODS:
        ax.plot(s["noise_deg"], s[f"err_{m}_deg_mean"], "o-", label=m)
    ax.set_xlabel("IMU attitude noise before integer rounding, 1 sigma (deg)")
    ax.set_ylabel("hand-eye rotation error, mean over seeds (deg)")
    ax.set_title("Hand-eye error vs IMU noise (paper motion set, drift fitted)")
    ax.axhline(1.0, color="k", lw=0.5, ls="--")
    ax.legend()
    _save(fig, out, "handeye_noise.png", files)

    fig, ax = plt.subplots(figsize=(6, 4))
    d = he["drift"]
    for fit, ls in ((True, "-"), (False, "--")):
        s = _summ(d[d["drift_fit"] == fit], ["drift_deg_per_min"])
        ax.plot(s["drift_deg_per_min"], s["err_park_deg_mean"], "o" + ls, label=f"park, drift fit {'on' if fit else 'off'}")
        ax.plot(s["drift_deg_per_min"], s["err_tsai_deg_mean"], "s" + ls, label=f"tsai, drift fit {'on' if fit else 'off'}")
    ax.set_xlabel("IMU yaw drift (deg/min)")
    ax.set_ylabel("hand-eye rotation error, mean (deg)")
    ax.set_title("Hand-eye error vs yaw drift")
    ax.legend()
    _save(fig, out, "handeye_drift.png", files)

    fig, ax = plt.subplots(figsize=(6, 4))
    mo = he["motions"]
    ok = mo[mo["refused"] == ""]
    if len(ok):
        s = ok.groupby("n_motions")[[f"err_{m}_deg" for m in METHODS]].mean().reset_index()
        for m in METHODS:
            ax.plot(s["n_motions"], s[f"err_{m}_deg"], "o-", label=m)
    ax.set_xlabel("number of motions (consecutive holds - 1)")
    ax.set_ylabel("hand-eye rotation error, mean (deg)")
    ax.set_title("Hand-eye error vs number of motions (refused sets not shown)")
    ax.legend()
    _save(fig, out, "handeye_motions.png", files)

    fig, ax = plt.subplots(figsize=(6, 4))
    v = mi["views"]
    g = v.assign(abs_tilt=v["tilt_err_deg"].abs()).groupby("n_views")
    ax.plot(g["abs_tilt"].mean().index, g["abs_tilt"].mean(), "o-", label="|tilt error| mean")
    ax.plot(g["abs_tilt"].max().index, g["abs_tilt"].max(), "s--", label="|tilt error| max")
    ax.plot(g["normal_err_deg"].mean().index, g["normal_err_deg"].mean(), "^-", label="normal angle error mean")
    ax.axhline(0.2, color="k", lw=0.5, ls="--")
    ax.set_xlabel("number of views")
    ax.set_ylabel("error (deg)")
    ax.set_title(f"Mirror-plane error vs number of views ({exp.mirror.tilt_true_deg:g} deg mirror)")
    ax.legend()
    _save(fig, out, "mirror_views.png", files)

    fig, ax = plt.subplots(figsize=(6, 4))
    for e, grp in pr.groupby("tilt_err_deg"):
        ax.plot(grp["range_m"], grp["err_cm"], "o-", label=f"model, tilt error {e} deg")
    rr = mi["renders"]
    e_true = abs(exp.mirror.tilt_true_deg - exp.mirror.tilt_nominal_deg)
    ax.scatter(rr["range_m"], rr["err_nominal_measured_cm"], marker="x", color="k",
               label=f"renders, nominal mirror ({e_true} deg off), range from lens")
    ax.set_xlabel("range along the top-view ray (m)")
    ax.set_ylabel("top-view position error (cm)")
    ax.set_title("Mirror tilt error -> top-view position error")
    ax.legend(fontsize=8)
    _save(fig, out, "propagation.png", files)
    return files


def _md(df: pd.DataFrame, floatfmt: str = "%.3f") -> str:
    cols = list(df.columns)
    lines = ["| " + " | ".join(str(c) for c in cols) + " |", "|" + "---|" * len(cols)]
    for r in df.itertuples(index=False):   # keeps each column's type (ints stay ints)
        cells = []
        for x in r:
            cells.append(floatfmt % x if isinstance(x, (float, np.floating)) and np.isfinite(x) else str(x))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_report(exp: CalibrationExperiment, config_path: str = "experiments/calibration.toml",
                 root: Path | None = None, log=print) -> Path:
    """Run the studies (renders), write their CSVs and ``run.json`` into ``exp.out_dir`` and the
    README from them (:func:`write_readme`); returns the output folder."""
    import json
    import os
    import platform

    from mirrorbench.dataset.provenance import dataset_code_hash

    root = Path(root) if root else Path.cwd()
    out = root / exp.out_dir
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    code = dataset_code_hash()[:8]
    log("hand-eye studies (rendered) ...")
    he = handeye_studies(exp.handeye, log)
    log("mirror studies (rendered) ...")
    mi = mirror_studies(exp.mirror, log)
    pr = propagation_table(exp.propagation, exp.mirror.tilt_nominal_deg)
    for name, df in (("handeye_noise", he["noise"]), ("handeye_drift", he["drift"]), ("handeye_motions", he["motions"]),
                     ("mirror_views", mi["views"]), ("propagation", pr), ("propagation_renders", mi["renders"])):
        df.to_csv(out / f"{name}.csv", index=False)
    end = dataset_code_hash()[:8]
    info = {"study": "calibration", "config": dataclasses.asdict(exp), "config_file": str(config_path),
            "elapsed_s": time.perf_counter() - t0, "handeye_frames": he["frames"],
            "dataset_code_hash": code if code == end else None, "reuse_stale": False,
            "machine": {"platform": platform.platform(), "cpu_count": os.cpu_count()},
            "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    (out / "run.json").write_text(json.dumps(info, indent=2))
    write_readme(out)
    log(f"wrote {out / 'README.md'} ({info['elapsed_s']:.0f} s)")
    return out


def _read_tables(out: Path) -> dict:
    t = {n: pd.read_csv(out / f"{n}.csv") for n in ("handeye_noise", "handeye_drift", "handeye_motions", "mirror_views",
                                                   "propagation", "propagation_renders")}
    for n in ("handeye_noise", "handeye_drift", "handeye_motions"):
        t[n]["refused"] = t[n]["refused"].astype("string").fillna("").astype(str)
    return t


def _refusal_text(df: pd.DataFrame, col: str, unit: str = "") -> str:
    """Which settings had refused runs, how many, and the distinct messages' heads."""
    bad = df[df["refused"] != ""]
    if not len(bad):
        return "no run was refused"
    parts = []
    for v, g in bad.groupby(col, sort=True):
        n = int((df[col] == v).sum())
        msgs = sorted({m.split(";")[0].split(":")[-1].strip() for m in g["refused"]})
        parts.append(f"at {v:g}{unit}: {len(g)} of {n} refused ({'; '.join(msgs)})")
    return "; ".join(parts)


def write_readme(out) -> Path:
    """README.md (and the plots) of a calibration study from its CSVs and ``run.json`` alone (no
    rendering): ``mirrorbench report reports/calibration`` calls this."""
    import inspect
    import json

    from mirrorbench.calib.handeye import MotionCheck
    from mirrorbench.calib.sequence import PAPER_ORDER, SequenceConfig
    from mirrorbench.calib.simulate import MirrorSessionConfig

    from mirrorbench.errors import InputError

    out = Path(out)
    try:
        info = json.loads((out / "run.json").read_text())
    except (OSError, ValueError) as e:
        raise InputError(f"{out / 'run.json'}: cannot read the study's run.json ({e})") from None
    missing = [k for k in ("config", "elapsed_s", "handeye_frames") if k not in info]
    if missing:
        raise InputError(f"{out / 'run.json'}: a calibration study's run.json needs {', '.join(missing)}")
    exp = build(CalibrationExperiment, info["config"], str(out / "run.json"))
    try:
        t = _read_tables(out)
    except (OSError, ValueError, KeyError) as e:
        raise InputError(f"{out}: cannot read the study's CSV tables ({e}); rerun the study") from None
    he = {"noise": t["handeye_noise"], "drift": t["handeye_drift"], "motions": t["handeye_motions"]}
    mi = {"views": t["mirror_views"], "renders": t["propagation_renders"]}
    pr = t["propagation"]
    plots = _plots(out, he, mi, pr, exp)

    noise = _summ(he["noise"], ["noise_deg"])
    drift = _summ(he["drift"], ["drift_deg_per_min", "drift_fit"])
    mo = he["motions"]
    mo_ok = _summ(mo, ["motion_set", "n_motions"]) if (mo["refused"] == "").any() else pd.DataFrame()
    refused = mo[mo["refused"] != ""][["motion_set", "seed", "refused"]].drop_duplicates("motion_set")
    mv = mi["views"].assign(abs_tilt_err_deg=mi["views"]["tilt_err_deg"].abs()).groupby("n_views").agg(
        n=("seed", "size"), tilt_err_mean_deg=("tilt_err_deg", "mean"), abs_tilt_err_max_deg=("abs_tilt_err_deg", "max"),
        normal_err_mean_deg=("normal_err_deg", "mean"), offset_err_mean_mm=("offset_err_mm", "mean"),
        rms_px_mean=("rms_px", "mean")).reset_index()
    rr = mi["renders"]
    rsum = pd.DataFrame([{"views x seeds": len(rr),
                          "nominal: measured mean (cm)": rr["err_nominal_measured_cm"].mean(),
                          "nominal: model mean (cm)": rr["err_nominal_predicted_cm"].mean(),
                          "measured/model ratio mean": (rr["err_nominal_measured_cm"] / rr["err_nominal_predicted_cm"]).mean(),
                          "calibrated plane mean (cm)": rr["err_calibrated_cm"].mean(),
                          "true plane mean (cm)": rr["err_true_mirror_cm"].mean()}])
    per1m = pr[np.isclose(pr["tilt_err_deg"], 1.0) & np.isclose(pr["range_m"], 1.0)]
    st = exp.handeye
    seq = SequenceConfig()
    nominal = seq.mount_nominal
    true_mount = CameraMount(tilt_down_deg=st.true_pitch_deg, roll_deg=st.true_roll_deg)
    off_deg = math.degrees(rotation_angle(true_mount.T_body_cam[:3, :3], nominal.T_body_cam[:3, :3]))
    imu = seq.imu
    stat = {k: v.default for k, v in inspect.signature(detect_stationary).parameters.items()
            if v.default is not inspect.Parameter.empty}
    per_hold = seq.hold_s * imu.rate_hz - 2 * stat["trim"]
    chk = MotionCheck()
    yaw, roll, pitch = seq.amplitudes_deg
    first = "-".join(map(str, PAPER_ORDER[:5]))
    second = "-".join(map(str, PAPER_ORDER[5:]))
    board = seq.board
    ms = MirrorSessionConfig()
    hv = [v[0] for v in ms.views]
    hd = [v[1] for v in ms.views]
    hp = [v[2] for v in ms.views]
    park = noise.set_index("noise_deg")["err_park_deg_mean"]
    zero_worse = 0.0 in park.index and len(park) > 1 and park.loc[0.0] > park.drop(0.0).min()
    code = info.get("dataset_code_hash")
    prov = (f"rendering code `{code}` (`dataset_code_hash`), no dataset cached or reused"
            if code else "**rendering code not recorded**"
            + (f" ({info['note']})" if info.get("note") else ""))
    e_true = abs(exp.mirror.tilt_true_deg - exp.mirror.tilt_nominal_deg)
    text = f"""# Calibration study

Generated by `.venv/bin/python -m mirrorbench.calib.report {info.get('config_file', 'experiments/calibration.toml')}` in {info['elapsed_s']:.0f} s
({info['handeye_frames']} hand-eye frames at camera.scale {st.scale}, {st.spp} spp; mirror frames at camera.scale
{exp.mirror.scale}, {exp.mirror.spp} spp; all images RENDERED with Mitsuba, corners by
`cv2.findChessboardCornersSB`, board poses by `cv2.solvePnP` IPPE + LM). Seeds: {[int(v) for v in st.seeds]} (hand-eye),
{[int(v) for v in exp.mirror.seeds]} (mirror). Provenance: {prov}. Sample sizes: every table row gives `n_ok` of `n_runs` runs
(one per seed) or `n` (seeds).

## Set-up

- True mount: camera pitch {st.true_pitch_deg} deg, roll {st.true_roll_deg} deg (nominal {nominal.tilt_down_deg:g} /
  {nominal.roll_deg:g}): the nominal mount is {off_deg:.2f} deg off. Only the ROTATION is calibrated: the Tello IMU
  reports attitude, never position, so the translation is unobservable and `T_body_cam`'s translation is the
  nominal mount's.
- Motions: the paper's {first} (pan +/-{yaw:g} deg) then {second} (4 = roll {roll:g} deg, 5/6 = pitch
  +/-{pitch:g} deg from 4), the tripod moved so the optical axis stays on a {board.cols}x{board.rows}-corner,
  {board.square_m * 100:g} cm checkerboard {seq.distance_m:g} m away; {seq.hold_s:g} s holds, {seq.motion_s:g} s
  cosine-eased moves. IMU: {imu.rate_hz:g} Hz, quantised to {imu.quantum_deg:g} deg (Tello SDK), white noise
  (1 sigma, before rounding), yaw drift (default {st.default_drift_deg_per_min} deg/min), Z-Y-X Euler in a level
  nav frame.
- Stationary intervals: windowed least-squares rate <= {stat['max_rate_deg_s']:g} deg/s for >=
  {stat['min_samples']} samples ({stat['min_samples'] / imu.rate_hz:g} s), {stat['trim']} samples trimmed at each
  end; images paired by timestamp. The IMU yaw drift is fitted jointly with the rotation (scipy least squares)
  and removed before the five `cv2.calibrateHandEye` methods run (see `mirrorbench/calib/handeye.py` for how
  each method gets a translation-consistent pure-rotation problem).
- Refusals: < {chk.min_intervals} intervals, motions < {chk.min_motion_deg:g} deg, axis spread s2/s1 <
  {chk.min_axis_spread:g} (one rotation axis), IMU/camera motion-angle mismatch > {chk.max_angle_mismatch_deg:g}
  deg (mis-pairing), residual RMS > {chk.max_residual_deg:g} deg.

## Hand-eye rotation error vs IMU noise (deg; paper motion set, drift {st.default_drift_deg_per_min} deg/min fitted)

{_md(noise)}

""" + ((f"""Zero noise is not the best case here (park: {park.loc[0.0]:.3f} deg at 0 vs {park.drop(0.0).min():.3f} deg
at {park.drop(0.0).idxmin():g} deg of noise): without noise the rounding to {imu.quantum_deg:g} deg is a fixed bias
per hold (up to {imu.quantum_deg / 2:g} deg per angle) that the hold's mean cannot remove; a little noise dithers
the rounding and the mean over the {per_hold:.0f} samples of a hold ({seq.hold_s:g} s x {imu.rate_hz:g} Hz, minus
the trimmed ends) recovers sub-degree attitude. """) if zero_worse else "") + f"""Refused runs (message in
`handeye_noise.csv`), by noise level: {_refusal_text(he['noise'], 'noise_deg', ' deg')}.

![](handeye_noise.png)

## Hand-eye error vs yaw drift, with and without the drift fit (deg; noise {st.default_noise_deg} deg)

{_md(drift)}

![](handeye_drift.png)

## Hand-eye error vs number of motions (deg)

{_md(mo_ok) if len(mo_ok) else "(none accepted)"}

Refused motion sets (the message the user gets):

{_md(refused) if len(refused) else "(none)"}

![](handeye_motions.png)

## Mirror-plane error vs number of views (true tilt {exp.mirror.tilt_true_deg} deg, nominal {exp.mirror.tilt_nominal_deg} deg)

A {ms.board.cols}x{ms.board.rows}-corner, {ms.board.square_m * 100:g} cm checkerboard flat on the floor at a known
place, seen in the top view from tripod poses at known heights {min(hv):g}-{max(hv):g} m, headings
{min(hd):g}..{max(hd):g} deg and body pitch {min(hp):g}..{max(hp):g} deg. The plane (normal, offset; camera frame)
is the closed-form bisector of the real corners and the mirror view's PnP (virtual) corners, refined by least
squares on the top-view reprojection. Views drawn at random per seed; `n`: seeds.

{_md(mv)}

![](mirror_views.png)

## How mirror-mount error propagates into the top-view pose

Optics model (`top_view_error_m`: the camera measures the virtual point exactly; mapping it back with a
mirror that is off by e misplaces it): turning a mirror by e turns the reflected ray by 2e, so the
position error is about 2 e r at range r from the mirror (plus a small term from the hinge offset).
""" + (f"""**1 deg of mirror tilt -> {per1m['err_cm'].iloc[0]:.2f} cm at 1 m** (2 e r = {per1m['two_e_r_cm'].iloc[0]:.2f} cm).
""" if len(per1m) else "") + f"""
{_md(pr)}

Confirmed on renders (the floor board's centre from the top view of each mirror-study frame, with the
mirror {e_true:g} deg off; board centre {rr['range_m'].min():.2f}-{rr['range_m'].max():.2f} m from the lens):

{_md(rsum)}

![](propagation.png)

## Files

`handeye_noise.csv`, `handeye_drift.csv`, `handeye_motions.csv` (one row per run, per-method errors
`err_<method>_deg`; n_ok of n_runs were accepted, the others refused with the message in `refused`),
`mirror_views.csv`, `propagation.csv`, `propagation_renders.csv`, `run.json` (settings, timing, code hash),
and the plots {", ".join(plots)}. Rebuild this README from them with `mirrorbench report {exp.out_dir}` (no
rendering).
"""
    (out / "README.md").write_text(text)
    return out / "README.md"


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    path = argv[0] if argv else "experiments/calibration.toml"
    write_report(load_experiment(path), path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
