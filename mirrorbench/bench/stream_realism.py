"""``mirrorbench realism stream``: the simulated Tello stream measured as real stream frames were.

A face-on printed checkerboard (:mod:`mirrorbench.bench.stream_board`) is rendered at each
distance in the scene's room and light, with the mirror off, then sent ``frames`` times through
the scene's sensor/ISP and H.264 link as one static sequence (a drone on a tripod looking at a
board: the render is the same, the noise is drawn anew each frame). Each frame is measured by
:func:`mirrorbench.bench.stream_metrics.measure_board`; the first ``warmup`` frames (the encoder's
first GOP, the auto-exposure settling) are not scored, and each quantity is the median over the
scored frames. The real values are ``mirrorbench/data/real_tello_stream.csv``.

Render noise: Monte Carlo noise is not camera noise, so the board's window is rendered at
``window_spp`` (1024) and composited into the full frame rendered at ``spp``; the clean encoding
of that render gives the render's own noise floor inside the white squares (reported).
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from mirrorbench.bench import stream_board as sb
from mirrorbench.bench.stream_metrics import edge_profile, luma, measure_board
from mirrorbench.errors import InputError

REAL_STREAM_CSV = Path(__file__).resolve().parents[1] / "data" / "real_tello_stream.csv"
DEFAULT_DISTANCES = (0.55, 0.75)
#: The stream pipeline a Tello always has: the sensor/ISP on, the H.264 link (the scene's video
#: section when it is on, else the defaults), the mirror off (the captures were of the bare camera),
#: no motion blur (a tripod).
STREAM_OVERRIDES = ("mirror.enabled=false", "sensor.enabled=true", "sensor.blur.enabled=false")
COLUMNS = ("distance_m", "edge_10_90_px", "white_std_dn", "black_dn", "white_dn", "n_edges")
QUANTITIES = ("edge_10_90_px", "white_std_dn", "black_dn", "white_dn")
#: What the issue requires of the calibrated stream at every distance (docs/facts.md): the spread of
#: the four real units, widened a little.
ACCEPT = {"edge_10_90_px": (1.9, 2.5), "white_std_dn": (0.3, 0.7), "black_dn": (10.0, 22.0)}


def read_real_stream(path=REAL_STREAM_CSV) -> list[dict]:
    """The real units' measurements (one dict per unit, numbers as floats)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        for q in QUANTITIES:
            r[q] = float(r[q])
    return rows


def stream_scene(scene):
    """``scene`` with the stream pipeline on (see :data:`STREAM_OVERRIDES`)."""
    over = list(STREAM_OVERRIDES)
    if scene.video.codec == "none":
        over.append('video.codec="h264"')
    return scene.with_overrides(over)


@dataclass
class BoardRender:
    """One distance's linear render (H, W, 3), the board's exact corner grid, and the render
    noise floor (7x7 white-patch std of the clean encoding, DN)."""

    distance_m: float
    linear: np.ndarray
    geometry: sb.BoardGeometry
    render_noise_dn: float


def render_board(scene, distance_m: float, spp: int = 64, window_spp: int = 1024, seed: int = 0,
                 cache_dir=None) -> BoardRender:
    """Render the board ``distance_m`` in front of ``scene``'s camera (full frame at ``spp``, the
    board's window at ``window_spp``); cached under ``cache_dir`` when given."""
    from mirrorbench.optics import camera_model
    from mirrorbench.sensor.isp import encode_srgb8

    if not 0.2 <= distance_m <= 5.0:
        raise InputError(f"realism stream: distance {distance_m} m is outside 0.2-5 m (the board "
                         "must fill part of the frame and stay in it)")
    scene = stream_scene(scene)
    cam = camera_model(scene)
    geom = sb.board_geometry(cam, sb.T_cam_board(distance_m))
    c = geom.corners.reshape(-1, 2)
    pad = 2.5 * np.linalg.norm(geom.corners[0, 1] - geom.corners[0, 0])  # the margin + a square
    x0, y0 = (int(max(0, math.floor(v - pad))) for v in c.min(axis=0))
    x1 = int(min(cam.width, math.ceil(c[:, 0].max() + pad)))
    y1 = int(min(cam.height, math.ceil(c[:, 1].max() + pad)))
    if c.min() < 0 or c[:, 0].max() >= cam.width or c[:, 1].max() >= cam.height:
        raise InputError(f"realism stream: at {distance_m} m the board leaves the frame")
    from mirrorbench.dataset.frame_store import LinearFrameStore
    from mirrorbench.render import Renderer

    T_world_body = scene.T_world_body()
    T_world_cam = T_world_body @ scene.T_body_cam()
    plane = sb.board_plane(scene, distance_m, T_world_cam)
    r = Renderer(scene, textured_planes=[plane])
    if cache_dir is not None:  # the board is built into the renderer: its texture, size and pose key the frames
        import hashlib

        board = hashlib.sha256(plane["reflectance"].tobytes() + np.asarray(plane["size_m"], float).tobytes()
                               + np.asarray(plane["T_world_plane"], float).tobytes()).hexdigest()
        r = LinearFrameStore(r, Path(cache_dir) / "frames", extra_key=f"board {board}")
    try:
        linear = np.array(r.render(T_world_body, spp=spp, seed=seed))
        if window_spp > spp:
            linear[y0:y1, x0:x1] = r.render(T_world_body, spp=window_spp, seed=seed + 1,
                                            crop=(x0, y0, x1 - x0, y1 - y0))
    finally:
        if hasattr(r, "close"):
            r.close()
    return BoardRender(distance_m, linear, geom, _render_noise(encode_srgb8(linear), geom))


def _render_noise(clean_u8, geom) -> float:
    from mirrorbench.bench.stream_metrics import square_patches

    _, _, ws = square_patches(luma(clean_u8), geom)
    return float(np.median(ws))


def stream_frames(scene, board: BoardRender, frames: int, seed: int = 0):
    """The ``frames`` frames (uint8 RGB) the scene's stream pipeline makes of one static render."""
    from mirrorbench.sensor.pipeline import make_postprocess

    pp = make_postprocess(stream_scene(scene).with_overrides([f"render.seed={int(seed)}"]))
    try:
        for i in range(frames):
            yield pp(board.linear, i)
    finally:
        pp.close()


def measure_stream(scene, board: BoardRender, frames: int = 60, warmup: int = 30, seed: int = 0) -> dict:
    """The four quantities of one distance: medians over the frames after ``warmup`` (dict of the
    CSV's columns, plus ``per_frame`` measurements and the last frame)."""
    if frames <= warmup:
        raise InputError(f"realism stream: --frames ({frames}) must exceed --warmup ({warmup})")
    per_frame, last = [], None
    for i, img in enumerate(stream_frames(scene, board, frames, seed)):
        if i >= warmup:
            per_frame.append(measure_board(img, board.geometry))
        last = img
    med = {q: float(np.median([getattr(m, q) for m in per_frame])) for q in QUANTITIES}
    return {"distance_m": board.distance_m, **med, "n_edges": int(np.median([m.n_edges for m in per_frame])),
            "n_frames": len(per_frame), "render_noise_dn": board.render_noise_dn,
            "per_frame": per_frame, "last_frame": last}


def check_acceptance(rows: list[dict]) -> list[str]:
    """The quantities outside :data:`ACCEPT`, one line each (empty: all inside)."""
    bad = []
    for r in rows:
        for q, (lo, hi) in ACCEPT.items():
            if not lo <= r[q] <= hi:
                bad.append(f"{q} = {r[q]:.3g} at {r['distance_m']} m is outside [{lo}, {hi}]")
    return bad


def format_table(rows: list[dict], real: list[dict]) -> str:
    """A Markdown table: each simulated distance beside the real units' range and median."""
    lines = ["| quantity | " + " | ".join(f"sim {r['distance_m']:.2f} m" for r in rows)
             + " | real, 4 units (min-max) | real median | accepted |",
             "|---" * (len(rows) + 4) + "|"]
    names = {"edge_10_90_px": "edge 10-90 % width (px)", "white_std_dn": "7x7 std in white squares (DN)",
             "black_dn": "black-square level (DN)", "white_dn": "white-square level (DN)"}
    for q in QUANTITIES:
        vals = [u[q] for u in real]
        acc = "%g-%g" % ACCEPT[q] if q in ACCEPT else "-"
        lines.append(f"| {names[q]} | " + " | ".join(f"{r[q]:.2f}" for r in rows)
                     + f" | {min(vals):g}-{max(vals):g} | {float(np.median(vals)):g} | {acc} |")
    return "\n".join(lines)


def write_outputs(out_dir, rows: list[dict], boards: list[BoardRender], meta: dict) -> Path:
    """The measurements as tables (``frames.parquet``: every scored frame; ``profiles.parquet``: the
    mean edge profile per distance; ``crop.parquet``: the crop the figure shows; ``run.json``), then
    the report from them (:func:`rebuild`)."""
    import pandas as pd

    from mirrorbench.atomic_io import atomic_write_text
    from mirrorbench.bench.runner import _atomic_parquet
    from mirrorbench.dataset.provenance import dataset_code_hash

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    per = [{"distance_m": r["distance_m"], "frame": meta["warmup"] + i, **asdict(m), "render_noise_dn": r["render_noise_dn"]}
           for r in rows for i, m in enumerate(r["per_frame"])]
    _atomic_parquet(pd.DataFrame(per), out / "frames.parquet")
    prof = []
    for r, b in zip(rows, boards):
        x, p = edge_profile(luma(r["last_frame"]), b.geometry)
        prof += [{"distance_m": r["distance_m"], "offset_px": float(a), "level": float(v)} for a, v in zip(x, p)]
    _atomic_parquet(pd.DataFrame(prof), out / "profiles.parquet")
    img, g = rows[0]["last_frame"], boards[0].geometry.corners
    u, v = (int(round(x)) for x in g[g.shape[0] // 2, g.shape[1] // 2])
    h = int(round(1.5 * np.linalg.norm(g[0, 1] - g[0, 0])))
    crop = img[max(0, v - h):v + h, max(0, u - h):u + h]
    _atomic_parquet(pd.DataFrame({"row": np.repeat(np.arange(crop.shape[0]), crop.shape[1]),
                                  "col": np.tile(np.arange(crop.shape[1]), crop.shape[0]),
                                  "r": crop[..., 0].ravel(), "g": crop[..., 1].ravel(), "b": crop[..., 2].ravel()}),
                    out / "crop.parquet")
    info = {"kind": "stream_realism", **meta, "distances_m": [r["distance_m"] for r in rows],
            "dataset_code_hash": dataset_code_hash()[:8], "reuse_stale": False}
    atomic_write_text(out / "run.json", json.dumps(info, indent=2) + "\n")
    return rebuild(out)


def rebuild(out_dir) -> Path:
    """``stream_realism.csv``, ``edge_profile.png`` and ``README.md`` of ``out_dir`` from its tables
    alone (``mirrorbench report DIR``); returns the README path."""
    import pandas as pd

    from mirrorbench.atomic_io import atomic_write_text

    out = Path(out_dir)
    meta = json.loads((out / "run.json").read_text())
    per = pd.read_parquet(out / "frames.parquet")
    prof = pd.read_parquet(out / "profiles.parquet")
    cr = pd.read_parquet(out / "crop.parquet")
    crop = np.zeros((int(cr["row"].max()) + 1, int(cr["col"].max()) + 1, 3), np.uint8)
    crop[cr["row"], cr["col"]] = cr[["r", "g", "b"]].to_numpy(np.uint8)
    real = read_real_stream()
    rows = []
    for d, g in per.groupby("distance_m", sort=True):
        rows.append({"distance_m": float(d), **{q: float(np.median(g[q])) for q in QUANTITIES},
                     "n_edges": int(np.median(g["n_edges"])), "n_frames": int(len(g)),
                     "render_noise_dn": float(g["render_noise_dn"].iloc[0])})
    lines = [",".join(COLUMNS)]
    for r in rows:
        lines.append(",".join(f"{r[c]:.4f}" if isinstance(r[c], float) else str(r[c]) for c in COLUMNS))
    atomic_write_text(out / "stream_realism.csv", "\n".join(lines) + "\n")
    _plot(out / "edge_profile.png", rows, real, prof, crop)
    bad = check_acceptance(rows)
    verdict = ("Every quantity is inside its accepted range at every distance." if not bad else
               "Outside the accepted range: " + "; ".join(bad) + ".")
    text = f"""# The simulated stream beside the real Tello stream

Scene `{meta['scene']}`, distances {', '.join(f'{r["distance_m"]:.2f}' for r in rows)} m; a face-on
printed 9x7 inner-corner board (25 mm squares, toner on paper) in the scene's light, the mirror off,
through the scene's sensor/ISP and video link ({meta['video']}). Each distance: one render (full
frame {meta['spp']} spp, the board's window {meta['window_spp']} spp), {meta['frames']} stream frames
with fresh noise, the first {meta['warmup']} not scored (the encoder's first GOP); each value is the
median over the {rows[0]['n_frames']} scored frames of the per-frame medians over {rows[0]['n_edges']}
edges and the squares' 7x7 centre patches. Real values: `mirrorbench/data/real_tello_stream.csv` (four
Tello units, measured the same way). Rendering code `{meta['dataset_code_hash']}`.

{format_table(rows, real)}

{verdict}

Render noise floor (the clean encoding's 7x7 std in the white squares, Monte Carlo noise only):
{', '.join(f"{r['render_noise_dn']:.2f} DN at {r['distance_m']:.2f} m" for r in rows)}.

![edge profile](edge_profile.png)

Left: a crop of the simulated stream frame at {rows[0]['distance_m']:.2f} m. Right: the simulated
mean edge profile (every near-vertical board edge, aligned on its exact position) beside Gaussian
edges with the real units' 10-90 % widths (the real profiles themselves are not in the data, only
their widths).

Reproduce: `{meta['command']}`
"""
    atomic_write_text(out / "README.md", text)
    return out / "README.md"


def _plot(path, rows, real, prof, crop) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy.special import erf

    from mirrorbench.atomic_io import atomic_write_bytes

    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(10, 4.2), gridspec_kw={"width_ratios": [1, 1.4]})
    ax0.imshow(crop, interpolation="nearest")
    ax0.set_title(f"simulated stream, {rows[0]['distance_m']:.2f} m (crop)")
    ax0.set_xticks([]), ax0.set_yticks([])
    for r in rows:
        p = prof[prof["distance_m"] == r["distance_m"]]
        ax1.plot(p["offset_px"], p["level"], lw=2,
                 label=f"simulated {r['distance_m']:.2f} m: 10-90 % {r['edge_10_90_px']:.2f} px")
    xs = np.linspace(-6, 6, 400)
    for k, unit in enumerate(real):
        sigma = unit["edge_10_90_px"] / 2.5631  # Gaussian ESF: 10-90 % = 2.563 sigma
        ax1.plot(xs, 0.5 * (1 + erf(xs / (sigma * math.sqrt(2)))), "--", color="grey", lw=1,
                 label="real units: Gaussian edges of the measured widths" if k == 0 else None)
    ax1.set_xlim(-5, 5)
    ax1.set_xlabel("offset across the edge (px)")
    ax1.set_ylabel("normalised level (dark 0 -> bright 1)")
    ax1.grid(alpha=0.3)
    ax1.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, metadata={"Software": None})
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def run_stream_realism(scene, distances=DEFAULT_DISTANCES, frames: int = 60, warmup: int = 30, spp: int = 64,
                       window_spp: int = 1024, seed: int = 0, cache_dir="cache", progress: bool = True):
    """Render and measure every distance; returns (rows, boards)."""
    from tqdm import tqdm

    rows, boards = [], []
    for d in tqdm(list(distances), desc="stream realism", unit="distance", disable=not progress):
        b = render_board(scene, float(d), spp=spp, window_spp=window_spp, seed=seed, cache_dir=cache_dir)
        boards.append(b)
        rows.append(measure_stream(scene, b, frames=frames, warmup=warmup, seed=seed))
    return rows, boards
