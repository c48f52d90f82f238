"""``mirrorbench realism limits``: the smallest marker a dictionary is found at, and why.

For each dictionary and view angle, a grid of :data:`GRID` printed markers (random IDs, random
sub-pixel phase) is held in front of the scene's camera (mirror off) at the distance that makes
each marker's side ``s`` pixels, for every ``s`` of the sweep. *Side in pixels* is the marker's
vertical side in the image (``fx x side / z``), which a turn about the vertical axis (the view
angle) keeps. One Renderer per dictionary and angle: the room is rendered once (``spp``), the
grid's window once per side (``window_spp``) and composited into it, so the sensor, ISP and
encoder see a whole frame.

Each frame is then made by a chain of image-formation stages, each adding one thing to the one
before (:data:`STAGES`):

================  =================================================================================
``ideal_display`` the printed sheet area-sampled exactly (8 x 8 sub-samples a pixel, nearest texel),
                  each sub-sample encoded to sRGB first and then averaged (mixing in display values,
                  as a marker drawn by an image program is)
``ideal_linear``  the same, but the light averaged first and then encoded (what optics does)
``render``        the Mitsuba render (box reconstruction filter, thin-lens defocus), exposed as the
                  stream's auto exposure, sRGB, nothing else
``optics``        + the lens and pixel MTF and the veiling glare (``[sensor.mtf]``, ``[sensor.flare]``)
``sensor``        + shot and read noise, ADC, demosaic, the ISP's black offset (the whole sensor/ISP)
``stream``        + the H.264 link: what a Tello streams
================  =================================================================================

A marker counts as found when the dictionary's default ``cv2.aruco.ArucoDetector`` returns its ID
within half a side of where it is (the nested marker: its outer ID 35 in DICT_5X5_50). Frames of
the noisy stages are repeated (``frames``, fresh noise each; the first ``warmup`` not scored).

The limits: a logistic curve of the found rate against log(side px) fitted to every marker-frame
(binomial GLM); ``side_px_50`` / ``side_px_90`` where it crosses 0.5 / 0.9, with a 95 % interval
from a bootstrap that resamples markers (the frames of one marker are not independent).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mirrorbench.errors import InputError
from mirrorbench.transforms import make_T, rot_y

DICTIONARIES = ("DICT_4X4_100", "DICT_6X6_1000", "nested")
STAGES = ("ideal_display", "ideal_linear", "render", "optics", "sensor", "stream")
DEFAULT_SIDES_PX = (8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 20, 22, 24)
DEFAULT_ANGLES_DEG = (0.0, 45.0)
#: Markers per frame (columns, rows) and their pitch in pixels (the window is fixed: one kernel).
GRID = (6, 4)
PITCH_PX = 64
#: The printed marker's side (m); its distance follows from the side in pixels.
MARKER_SIDE_M = 0.04
#: Sub-samples per pixel and axis of the ideal sheet.
IDEAL_SUBSAMPLES = 8
#: Texels per cell of the printed sheets (nearest filtering).
TEXELS_PER_CELL = 16
#: Scene overrides of each stage (the render and ideal stages share the exposure-only sensor).
_EXPOSURE_ONLY = ("sensor.shot_noise=false", "sensor.read_noise_e=0", "sensor.quantize=false",
                  "sensor.mtf.enabled=false", "sensor.flare.enabled=false", 'sensor.isp.demosaic="none"',
                  "sensor.isp.black_offset=0", "sensor.isp.denoise_strength=0", "sensor.isp.temporal_weight=1",
                  'video.codec="none"')
STAGE_OVERRIDES = {
    "ideal_display": _EXPOSURE_ONLY, "ideal_linear": _EXPOSURE_ONLY, "render": _EXPOSURE_ONLY,
    "optics": tuple(o for o in _EXPOSURE_ONLY if not o.startswith(("sensor.mtf", "sensor.flare"))),
    "sensor": ('video.codec="none"',),
    "stream": (),
}
NOISY_STAGES = ("sensor", "stream")


@dataclass(frozen=True)
class Sheet:
    """A printed marker: linear reflectance (H, W), sheet side and marker (black square) side (m),
    the ID the detector must return and the dictionary it looks in."""

    reflectance: np.ndarray
    sheet_m: float
    side_m: float
    marker_id: int
    dictionary: str


def make_sheet(dictionary: str, marker_id: int, side_m: float = MARKER_SIDE_M) -> Sheet:
    """The sheet of ``marker_id`` of ``dictionary`` (one white cell of margin), or of the nested
    marker (``dictionary = 'nested'``, its quiet zone; the detector looks for the outer ID)."""
    import cv2

    from mirrorbench.markers.nested import NestedMarker, aruco_dictionary
    from mirrorbench.render.scene_builder import INK_REFLECTANCE, PAPER_REFLECTANCE

    if dictionary == "nested":
        m = NestedMarker(side_m=side_m)
        tex = m.texture(max(1, TEXELS_PER_CELL // 4))
        sheet_m, det_dict, mid = m.texture_extent_m(max(1, TEXELS_PER_CELL // 4)), m.dictionary, m.outer_id
    else:
        d = aruco_dictionary(dictionary)
        cells = d.markerSize + 2
        tex = cv2.aruco.generateImageMarker(d, int(marker_id), cells * TEXELS_PER_CELL, borderBits=1)
        tex = np.pad(tex, TEXELS_PER_CELL, constant_values=255)
        sheet_m, det_dict, mid = side_m * (cells + 2) / cells, dictionary, int(marker_id)
    refl = INK_REFLECTANCE + (PAPER_REFLECTANCE - INK_REFLECTANCE) * (tex.astype(np.float32) / 255.0)
    return Sheet(refl.astype(np.float32), float(sheet_m), float(side_m), mid, det_dict)


def check_dictionary(name: str) -> None:
    import cv2

    if name != "nested" and not (name.startswith("DICT_") and hasattr(cv2.aruco, name)):
        raise InputError(f"realism limits: unknown dictionary {name!r}; use 'nested' or an OpenCV "
                         "predefined one such as DICT_4X4_100, DICT_6X6_1000")


@dataclass
class Layout:
    """The grid at one side length: each marker's plane pose in the camera frame and its expected
    image centre; the window (x0, y0, w, h)."""

    side_px: float
    distance_m: float
    T_cam_planes: list
    centres_px: np.ndarray
    window: tuple


def window_of(camera) -> tuple[int, int, int, int]:
    """The fixed render window: the grid's pitch x (columns, rows) centred on the principal point."""
    w, h = GRID[0] * PITCH_PX, GRID[1] * PITCH_PX
    x0 = int(round(camera.cx - w / 2))
    y0 = int(round(camera.cy - h / 2))
    return (max(0, x0), max(0, y0), min(w, camera.width - x0), min(h, camera.height - y0))


def layout(camera, side_px: float, angle_deg: float, rng: np.random.Generator) -> Layout:
    """Marker poses for ``side_px`` and the view angle (a turn about the marker's vertical axis)."""
    z = camera.fx * MARKER_SIDE_M / float(side_px)
    x0, y0, w, h = window_of(camera)
    R = np.diag([1.0, -1.0, -1.0]) @ rot_y(math.radians(angle_deg))
    poses, centres = [], []
    for i in range(GRID[1]):
        for j in range(GRID[0]):
            u = x0 + (j + 0.5) * PITCH_PX + rng.uniform(-0.5, 0.5)
            v = y0 + (i + 0.5) * PITCH_PX + rng.uniform(-0.5, 0.5)
            ray = camera.pixel_rays(np.array([[u, v]]))[0]
            p = ray * (z / ray[2])
            poses.append(make_T(R, p))
            centres.append((u, v))
    return Layout(float(side_px), z, poses, np.array(centres), (x0, y0, w, h))


def ideal_window(camera, lay: Layout, sheets, background: np.ndarray, display_exposure=None):
    """The window (h, w, 3) with every sheet area-sampled exactly; outside the sheets, the render
    ``background``. Each sheet's light is its reflectance x the irradiance the render gives it (the
    ratio of the two sums over the sheet). ``display_exposure`` (full-scale fraction per unit
    light): the sub-samples are encoded to sRGB before the average and the result is returned
    decoded back to light (the display-space mix); None: light is averaged."""
    from mirrorbench.sensor.isp import srgb_eotf, srgb_oetf

    x0, y0, w, h = lay.window
    n = IDEAL_SUBSAMPLES
    g = (np.arange(n) + 0.5) / n - 0.5
    out = background.astype(np.float64).copy()
    for T, sheet in zip(lay.T_cam_planes, sheets):
        # the sheet's footprint (pixels) from its projected corners
        half = sheet.sheet_m / 2
        corners = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]])
        pc = (T[:3, :3] @ corners.T).T + T[:3, 3]
        uv = camera.project(pc)
        u0, v0 = np.floor(uv.min(axis=0)).astype(int) - 1
        u1, v1 = np.ceil(uv.max(axis=0)).astype(int) + 1
        us, vs = np.arange(u0, u1 + 1), np.arange(v0, v1 + 1)
        shape = (len(vs), len(us), n, n)
        U = np.broadcast_to(us[None, :, None, None] + g[None, None, None, :], shape)
        V = np.broadcast_to(vs[:, None, None, None] + g[None, None, :, None], shape)
        rays = camera.pixel_rays(np.stack([U.ravel(), V.ravel()], axis=1))
        # ray-plane intersection in the camera frame: plane through T's origin, normal = its z
        nrm, o = T[:3, 2], T[:3, 3]
        t = (o @ nrm) / (rays @ nrm)
        P = rays * t[:, None] - o
        local = P @ T[:3, :3]  # plane coordinates (x right, y up)
        lx = (local[:, 0] + half) / sheet.sheet_m
        ly = (half - local[:, 1]) / sheet.sheet_m  # texture row 0 at the top
        inside = (lx >= 0) & (lx < 1) & (ly >= 0) & (ly < 1)
        H, W = sheet.reflectance.shape
        r = np.full(lx.shape, np.nan)
        r[inside] = sheet.reflectance[(ly[inside] * H).astype(int), (lx[inside] * W).astype(int)]
        r = r.reshape(len(vs), len(us), n * n)
        full = np.isfinite(r).all(axis=2)
        part = np.isfinite(r).any(axis=2)
        iv, iu = vs - y0, us - x0
        ok_v = (iv >= 0) & (iv < h)
        ok_u = (iu >= 0) & (iu < w)
        sub = out[np.ix_(iv[ok_v], iu[ok_u])]
        bg = sub.mean(axis=2)
        rr = r[np.ix_(ok_v, ok_u)]
        cnt = np.isfinite(rr).sum(axis=2)
        mean_r = np.where(cnt > 0, np.nansum(rr, axis=2) / np.maximum(cnt, 1), np.nan)
        m_full = full[np.ix_(ok_v, ok_u)]
        E = float(np.sum(bg[m_full]) / np.sum(mean_r[m_full]))  # irradiance (render units per reflectance)
        # per sub-sample light: sheet E r inside, background pixel value outside
        light = np.where(np.isfinite(rr), E * np.nan_to_num(rr), bg[..., None])
        if display_exposure is not None:
            k = float(display_exposure)
            mixed = srgb_eotf(np.mean(srgb_oetf(np.clip(light * k, 0, 1)), axis=2)) / k
        else:
            mixed = light.mean(axis=2)
        m_part = part[np.ix_(ok_v, ok_u)]
        for c in range(3):
            ch = sub[..., c]
            ch[m_part] = mixed[m_part]
            sub[..., c] = ch
        out[np.ix_(iv[ok_v], iu[ok_u])] = sub
    return out.astype(np.float32)


def found_markers(img_rgb: np.ndarray, lay: Layout, sheets, detectors: dict) -> np.ndarray:
    """(n_markers,) bool: the expected ID within half a side of each marker's expected centre."""
    import cv2

    gray = cv2.cvtColor(np.ascontiguousarray(img_rgb), cv2.COLOR_RGB2GRAY)
    by_dict: dict = {}
    for name in {s.dictionary for s in sheets}:
        corners, ids, _ = detectors[name].detectMarkers(gray)
        by_dict[name] = [] if ids is None else [(int(i), c.reshape(4, 2).mean(axis=0))
                                                for i, c in zip(ids.ravel(), corners)]
    out = np.zeros(len(sheets), dtype=bool)
    for k, (s, centre) in enumerate(zip(sheets, lay.centres_px)):
        out[k] = any(i == s.marker_id and np.linalg.norm(c - centre) < 0.5 * lay.side_px for i, c in by_dict[s.dictionary])
    return out


@dataclass
class LimitsRun:
    """Per marker-frame outcomes: rows of (dictionary, view_angle_deg, stage, side_px, marker, frame, found)."""

    records: list = field(default_factory=list)


def run_limits(scene, dictionaries=DICTIONARIES, angles=DEFAULT_ANGLES_DEG, sides=DEFAULT_SIDES_PX,
               stages=STAGES, frames: int = 6, warmup: int = 2, spp: int = 64, window_spp: int = 256,
               seed: int = 0, progress: bool = True) -> LimitsRun:
    """Render and score every (dictionary, angle, side, stage); see the module docstring."""
    import cv2
    from tqdm import tqdm

    from mirrorbench.markers.nested import aruco_dictionary
    from mirrorbench.optics import camera_model
    from mirrorbench.render import Renderer
    from mirrorbench.sensor.pipeline import make_postprocess

    for d in dictionaries:
        check_dictionary(d)
    for s in stages:
        if s not in STAGES:
            raise InputError(f"realism limits: unknown stage {s!r}; stages: {', '.join(STAGES)}")
    if frames <= warmup:
        raise InputError(f"realism limits: --frames ({frames}) must exceed --warmup ({warmup})")
    base = scene.with_overrides(["mirror.enabled=false", "sensor.enabled=true", "sensor.blur.enabled=false"]
                                + (['video.codec="h264"'] if scene.video.codec == "none" else []))
    cam = camera_model(base)
    run = LimitsRun()
    detectors = {}
    total = len(dictionaries) * len(angles) * len(sides)
    bar = tqdm(total=total, desc="marker limits", unit="side", disable=not progress)
    for di, dname in enumerate(dictionaries):
        for ai, angle in enumerate(angles):
            rng = np.random.default_rng([int(seed), di, ai, 0x11])
            n = GRID[0] * GRID[1]
            if dname == "nested":
                ids = [None] * n
            else:
                ids = rng.choice(aruco_dictionary(dname).bytesList.shape[0], size=n, replace=False)
            sheets = [make_sheet(dname, 0 if i is None else int(i)) for i in ids]
            for s in sheets:
                if s.dictionary not in detectors:
                    detectors[s.dictionary] = cv2.aruco.ArucoDetector(aruco_dictionary(s.dictionary),
                                                                      cv2.aruco.DetectorParameters())
            lay0 = layout(cam, sides[0], angle, rng)
            T_world_body = base.T_world_body()
            T_world_cam = T_world_body @ base.T_body_cam()
            planes = [{"name": f"m{k}", "image": None, "reflectance": s.reflectance,
                       "size_m": (s.sheet_m, s.sheet_m), "T_world_plane": T_world_cam @ T}
                      for k, (s, T) in enumerate(zip(sheets, lay0.T_cam_planes))]
            r = Renderer(base, textured_planes=planes)
            try:
                room = r.render(T_world_body, spp=spp, seed=int(seed))
                for side in sides:
                    lay = layout(cam, side, angle, rng)
                    poses = {f"m{k}": T_world_cam @ T for k, T in enumerate(lay.T_cam_planes)}
                    x0, y0, w, h = lay.window
                    win = r.render(T_world_body, spp=window_spp, seed=int(seed) + 1 + int(side * 10),
                                   plane_poses=poses, crop=lay.window)
                    frame = room.copy()
                    frame[y0:y0 + h, x0:x0 + w] = win
                    _score_side(run, base, cam, lay, sheets, frame, win, detectors, dname, angle, stages,
                                frames, warmup, seed, make_postprocess)
                    bar.update(1)
            finally:
                if hasattr(r, "close"):
                    r.close()
    bar.close()
    return run


def _score_side(run, base, cam, lay, sheets, frame, win, detectors, dname, angle, stages, frames, warmup,
                seed, make_postprocess) -> None:
    x0, y0, w, h = lay.window
    exposure = None
    for stage in stages:
        sc = base.with_overrides(list(STAGE_OVERRIDES[stage]) + [f"render.seed={int(seed)}"])
        img_lin = frame
        if stage.startswith("ideal"):
            if exposure is None:  # the exposure the stream's AE picks for this frame
                probe = make_postprocess(base.with_overrides(list(_EXPOSURE_ONLY)))
                probe(frame, 0)
                exposure = probe.sensor.last_info["e_per_unit"] / probe.sensor.fw_e
                probe.close()
            img_lin = frame.copy()
            img_lin[y0:y0 + h, x0:x0 + w] = ideal_window(
                cam, lay, sheets, win, display_exposure=exposure if stage == "ideal_display" else None)
        pp = make_postprocess(sc)
        n_frames = frames if stage in NOISY_STAGES else 1
        try:
            for f in range(n_frames):
                img = pp(img_lin, f)
                if stage in NOISY_STAGES and f < warmup:
                    continue
                hits = found_markers(img, lay, sheets, detectors)
                for k, hit in enumerate(hits):
                    run.records.append((dname, float(angle), stage, float(lay.side_px), k, f, bool(hit)))
        finally:
            pp.close()


# ----------------------------------------------------------------------------- statistics
RECORD_COLUMNS = ("dictionary", "view_angle_deg", "stage", "side_px", "marker", "frame", "found")


def records_frame(run: LimitsRun):
    import pandas as pd

    return pd.DataFrame(run.records, columns=list(RECORD_COLUMNS))


def logistic_limits(side, found, cluster) -> dict:
    """Binomial GLM ``logit P(found) = a + b log(side)`` (statsmodels) with a cluster-robust
    covariance (``cluster``: one id per marker, whose frames are not independent); the sides where
    it crosses 0.5 and 0.9 with 95 % delta-method intervals (on log side). NaN where the data do not
    bracket a crossing (all found, none found, perfect separation) or the slope is not positive."""
    import warnings

    import statsmodels.api as sm

    nan = {k: float("nan") for k in ("side_px_50", "side_px_50_lo", "side_px_50_hi", "side_px_90",
                                     "side_px_90_lo", "side_px_90_hi")}
    side, found = np.asarray(side, float), np.asarray(found, float)
    if found.min() == found.max():
        return nan
    X = sm.add_constant(np.log(side))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            res = sm.GLM(found, X, family=sm.families.Binomial()).fit(
                cov_type="cluster", cov_kwds={"groups": np.asarray(cluster)})
        except Exception:  # noqa: BLE001 - perfect separation and friends
            return nan
    a, b = (float(v) for v in res.params)
    cov = np.asarray(res.cov_params())
    if not (np.isfinite(a) and np.isfinite(b)) or b <= 0 or b > 200 or not np.all(np.isfinite(cov)):
        return nan
    out = {}
    for rate, key in ((0.5, "side_px_50"), (0.9, "side_px_90")):
        logit = math.log(rate / (1 - rate))
        t = (logit - a) / b                       # log side at the crossing
        grad = np.array([-1.0 / b, -(logit - a) / b**2])
        se = float(math.sqrt(max(grad @ cov @ grad, 0.0)))
        out[key], out[key + "_lo"], out[key + "_hi"] = math.exp(t), math.exp(t - 1.96 * se), math.exp(t + 1.96 * se)
    return out


def limits_table(records, stage: str = "stream") -> list[dict]:
    """One row per (dictionary, view angle) for ``stage``: :func:`logistic_limits`, the smallest
    tested side from which every tested side reaches 0.5 / 0.9, n marker-frames and n markers."""
    df = records[records.stage == stage]
    rows = []
    for (dname, angle), g in df.groupby(["dictionary", "view_angle_deg"], sort=False):
        cluster = g["side_px"].astype(str) + "/" + g["marker"].astype(str)
        lim = logistic_limits(g["side_px"], g["found"], cluster.factorize()[0])
        rate = g.groupby("side_px")["found"].mean()
        def smallest(level):
            ok = [s for s in rate.index if (rate[rate.index >= s] >= level).all()]
            return float(min(ok)) if ok else float("nan")
        rows.append({"dictionary": dname, "view_angle_deg": float(angle), "stage": stage, **lim,
                     "smallest_tested_50": smallest(0.5), "smallest_tested_90": smallest(0.9),
                     "n": int(len(g)), "n_markers": int(cluster.nunique())})
    return rows


# ----------------------------------------------------------------------------- report
LIMITS_COLUMNS = ("dictionary", "view_angle_deg", "side_px_50", "side_px_50_lo", "side_px_50_hi", "side_px_90",
                  "side_px_90_lo", "side_px_90_hi", "smallest_tested_50", "smallest_tested_90", "n", "n_markers")


def _csv(rows, columns) -> str:
    def fmt(v):
        if isinstance(v, float):
            return "" if not np.isfinite(v) else f"{v:.3f}"
        return str(v)

    return "\n".join([",".join(columns)] + [",".join(fmt(r[c]) for c in columns) for r in rows]) + "\n"


def rates_table(records):
    """Found rate per (dictionary, angle, stage, side) with its 95 % Wilson interval."""
    from statsmodels.stats.proportion import proportion_confint

    g = records.groupby(["dictionary", "view_angle_deg", "stage", "side_px"], sort=False).found
    out = g.agg(["sum", "count"]).reset_index().rename(columns={"sum": "found", "count": "n"})
    lo, hi = proportion_confint(out.found, out.n, alpha=0.05, method="wilson")
    out["rate"] = out.found / out.n
    out["rate_ci_lo"], out["rate_ci_hi"] = lo, hi
    return out


def write_limits_report(out_dir, run: LimitsRun, meta: dict):
    """``records.parquet`` (every marker-frame) and ``run.json``, then the report from them
    (:func:`rebuild`)."""
    import json
    from pathlib import Path

    from mirrorbench.atomic_io import atomic_write_text
    from mirrorbench.bench.runner import _atomic_parquet
    from mirrorbench.dataset.provenance import dataset_code_hash

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _atomic_parquet(records_frame(run), out / "records.parquet")
    info = {"kind": "realism_limits", **meta, "dataset_code_hash": dataset_code_hash()[:8], "reuse_stale": False}
    atomic_write_text(out / "run.json", json.dumps(info, indent=2) + "\n")
    return rebuild(out)


def rebuild(out_dir):
    """``limits.csv`` (the stream), ``limits_stages.csv`` (every stage), ``rates.csv``, ``limits.png``
    and ``README.md`` of ``out_dir`` from ``records.parquet`` and ``run.json`` alone."""
    import json
    from pathlib import Path

    import pandas as pd

    from mirrorbench.atomic_io import atomic_write_text

    out = Path(out_dir)
    meta = json.loads((out / "run.json").read_text())
    records = pd.read_parquet(out / "records.parquet")
    stages = [s for s in STAGES if s in set(records.stage)]
    by_stage = {s: limits_table(records, s) for s in stages}
    final = "stream" if "stream" in by_stage else stages[-1]
    atomic_write_text(out / "limits.csv", _csv(by_stage[final], LIMITS_COLUMNS))
    all_rows = [r for s in by_stage.values() for r in s]
    atomic_write_text(out / "limits_stages.csv", _csv(all_rows, ("stage",) + LIMITS_COLUMNS))
    rates = rates_table(records)
    atomic_write_text(out / "rates.csv", rates.to_csv(index=False, float_format="%.4f"))
    _plot_limits(out / "limits.png", rates, by_stage)
    atomic_write_text(out / "README.md", _readme(by_stage, rates, meta, final))
    return out / "README.md"


def _fmt_lim(r, key):
    v, lo, hi = r[key], r[key + "_lo"], r[key + "_hi"]
    if not np.isfinite(v):
        return "n/a"
    return f"{v:.1f} [{lo:.1f}, {hi:.1f}]" if np.isfinite(lo) else f"{v:.1f} [n/a]"


def _fmt_side(v) -> str:
    return f"{v:g} px" if np.isfinite(v) else "none tested"


def _readme(by_stage, rates, meta, final="stream") -> str:
    stages = list(by_stage)
    keys = [(r["dictionary"], r["view_angle_deg"]) for r in by_stage[stages[-1]]]
    lines = ["| dictionary | view angle | " + " | ".join(stages) + " |", "|---|---|" + "---|" * len(stages)]
    for key in keys:
        cells = []
        for s in stages:
            r = next((x for x in by_stage[s] if (x["dictionary"], x["view_angle_deg"]) == key), None)
            cells.append("n/a" if r is None else _fmt_lim(r, "side_px_50"))
        lines.append(f"| {key[0]} | {key[1]:g} deg | " + " | ".join(cells) + " |")
    table50 = "\n".join(lines)
    lines = ["| dictionary | view angle | side_px_50 | side_px_90 | smallest tested side with rate >= 0.5 / 0.9 | n (marker-frames) | markers |",
             "|---|---|---|---|---|---|---|"]
    for r in by_stage.get(final, []):
        lines.append(f"| {r['dictionary']} | {r['view_angle_deg']:g} deg | {_fmt_lim(r, 'side_px_50')} | "
                     f"{_fmt_lim(r, 'side_px_90')} | {_fmt_side(r['smallest_tested_50'])} / "
                     f"{_fmt_side(r['smallest_tested_90'])} | "
                     f"{r['n']} | {r['n_markers']} |")
    stream_table = "\n".join(lines)
    steps = _stage_steps(by_stage)
    return f"""# Smallest marker found: each dictionary through the simulated Tello stream

Scene `{meta['scene']}` (mirror off), markers {MARKER_SIDE_M * 100:g} cm printed (toner on paper, one
white cell of margin; the nested marker with its quiet zone), a grid of {GRID[0]} x {GRID[1]} per frame
with random IDs and sub-pixel phase, face-on and turned about the vertical axis; sides
{', '.join(f'{s:g}' for s in meta['sides'])} px. Room {meta['spp']} spp, the grid's window
{meta['window_spp']} spp; noisy stages {meta['frames']} frames per side (first {meta['warmup']} not
scored). Detector: `cv2.aruco.ArucoDetector` with default parameters (the nested marker: its outer ID in
DICT_5X5_50). Side in pixels: the marker's vertical side in the image. Limits from a binomial GLM of the
found rate on log(side) (statsmodels), 95 % delta-method intervals from its cluster-robust covariance
(clusters: the markers, whose frames are not independent). Rendering code `{meta['dataset_code_hash']}`.

## The {final} stage's limits

{stream_table}

## Where the limit comes from: one stage added at a time (side_px_50, px)

Stages (each adds one thing to the one before): `ideal_display` the sheet area-sampled exactly, mixed in
display (sRGB) values; `ideal_linear` the same mixed as light; `render` the Mitsuba render at the
stream's exposure; `optics` + lens/pixel MTF and glare; `sensor` + noise, ADC, demosaic, black offset;
`stream` + H.264.

{table50}

{steps}

![limits](limits.png)

Files: `limits.csv` (the {final} stage), `limits_stages.csv` (every stage), `rates.csv` (rate per side
with Wilson intervals), `records.parquet` (every marker-frame).

Reproduce: `{meta['command']}`
"""


def _stage_steps(by_stage) -> str:
    """One sentence per (dictionary, angle): how much each stage moves side_px_50, from the data."""
    stages = list(by_stage)
    out = []
    for r_last in by_stage[stages[-1]]:
        key = (r_last["dictionary"], r_last["view_angle_deg"])
        vals = []
        for s in stages:
            r = next((x for x in by_stage[s] if (x["dictionary"], x["view_angle_deg"]) == key), None)
            vals.append((s, r))
        parts = []
        for (s0, r0), (s1, r1) in zip(vals, vals[1:]):
            if r0 is None or r1 is None or not (np.isfinite(r0["side_px_50"]) and np.isfinite(r1["side_px_50"])):
                continue
            d = r1["side_px_50"] - r0["side_px_50"]
            sig = ""
            if np.isfinite(r0["side_px_50_lo"]) and np.isfinite(r1["side_px_50_lo"]):
                overlap = r1["side_px_50_lo"] <= r0["side_px_50_hi"] and r0["side_px_50_lo"] <= r1["side_px_50_hi"]
                sig = " (intervals overlap)" if overlap else " (intervals apart)"
            parts.append(f"{s0} -> {s1} {d:+.1f} px{sig}")
        if parts:
            out.append(f"- {key[0]}, {key[1]:g} deg: " + "; ".join(parts) + ".")
    return "\n".join(out)


def _plot_limits(path, rates, by_stage) -> None:
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mirrorbench.atomic_io import atomic_write_bytes
    from mirrorbench.bench.plots import ci_err

    keys = list(dict.fromkeys(zip(rates.dictionary, rates.view_angle_deg)))
    ncol = min(3, len(keys))
    nrow = int(math.ceil(len(keys) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.6 * ncol, 3.6 * nrow), squeeze=False, sharey=True)
    colours = dict(zip(STAGES, plt.cm.viridis(np.linspace(0, 0.9, len(STAGES)))))
    for ax, key in zip(axes.ravel(), keys):
        sub = rates[(rates.dictionary == key[0]) & (rates.view_angle_deg == key[1])]
        for s, g in sub.groupby("stage", sort=False):
            ax.errorbar(g.side_px, g.rate, yerr=ci_err(g.rate, g.rate_ci_lo, g.rate_ci_hi), marker="o", ms=3,
                        capsize=2, lw=1.2 if s == "stream" else 0.8, color=colours.get(s), label=s,
                        alpha=1.0 if s == "stream" else 0.75)
        ax.axhline(0.5, color="grey", lw=0.6, ls=":")
        ax.axhline(0.9, color="grey", lw=0.6, ls=":")
        ax.set_title(f"{key[0]}, {key[1]:g} deg", fontsize=10)
        ax.set_xlabel("marker side (px)")
        ax.grid(alpha=0.3)
    for ax in axes[:, 0]:
        ax.set_ylabel("found rate (95 % Wilson)")
    for ax in axes.ravel()[len(keys):]:
        ax.axis("off")
    handles, labels = axes.ravel()[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, metadata={"Software": None})
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
