"""The dataset on disk: render frames of a scene, write images + exact ground truth + manifest.

Layout of ``DIR`` (the writer owns it; the renderer only returns arrays)::

    manifest.json            config, seed, versions, variant, camera, mirror plane, hashes
    images/NNNNNN.png        8-bit sRGB (or the ``postprocess`` image), RGB order on disk as PNG
    images/NNNNNN.exr        linear RGB float32 (only with ``render.exr``)
    gt/NNNNNN.json           per-frame ground truth shard (the resume record)
    ground_truth.parquet     one row per frame x marker x view (columns: groundtruth.COLUMNS
                             plus ``frame``, ``image``, ``exr``; arrays flattened row-major
                             into list columns, shapes in ``manifest["columns"]``)

Every file is written to a temporary name in the same directory (``NAME.tmp-<random 128-bit
hex>``: unique across processes and machines sharing the folder) and moved into place with
``os.replace``, so a killed run never leaves a half frame, and two writers of the same frame
(a retried task and the worker it replaced) never share a temporary. A frame is complete when its shard
exists, records this config's hash and the sha256 of its image (and EXR), and the image on disk
still has that hash; a rerun skips complete frames (resume). A different config in the same DIR
is refused unless ``overwrite``. The config hash covers the scene (without ``render.frames``:
more frames extend a dataset), spp, seed, EXR, the variant and the postprocess; per-frame poses
are checked against the shard too.

Per-frame sampler seeds and pose jitter come from ``(seed, frame)``, so a frame's content does
not depend on which frames were rendered before it, nor where. The sRGB/PNG encoding, the ground
truth and the writes of frame f run in a worker thread while frame f + 1 renders.

The steps are functions so that the in-process path (:func:`render_dataset`) and the
distributed one (:mod:`mirrorbench.dataset.distributed`) share them: :func:`plan_dataset`
(validate, poses, config hash), :func:`prepare_output` + :func:`begin_dataset` (the directory
and the ``incomplete`` manifest), :func:`render_frames` / :func:`write_frame` (the per-frame
work), :func:`finish_dataset` (``ground_truth.parquet`` and the ``complete`` manifest).
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from importlib import metadata
from pathlib import Path

import numpy as np

from mirrorbench import __version__
from mirrorbench.atomic_io import TMP_MARK, atomic_write_bytes, temporary_name
from mirrorbench.colour import srgb_oetf
from mirrorbench.dataset.groundtruth import ARRAY_SHAPES, COLUMNS, frame_ground_truth
from mirrorbench.errors import ConfigError, MirrorbenchError
from mirrorbench.transforms import rot_x, rot_y, rot_z
from mirrorbench.markers import marker_model
from mirrorbench.optics import camera_mount, mirror_model

FORMAT = "mirrorbench-dataset"
FORMAT_VERSION = 1
MANIFEST, GT_TABLE, IMAGES, SHARDS = "manifest.json", "ground_truth.parquet", "images", "gt"


# --------------------------------------------------------------------------- small helpers
def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_file(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def atomic_write_json(path, obj) -> None:
    atomic_write_bytes(path, json.dumps(obj, indent=1, sort_keys=True).encode())


def srgb8_exact(rgb: np.ndarray) -> np.ndarray:
    """Linear RGB (float, 1 = white) -> 8-bit sRGB (IEC 61966-2-1 transfer curve), rounded;
    evaluated per pixel in float32 (the reference for :func:`linear_to_srgb8`)."""
    x = np.clip(np.nan_to_num(np.asarray(rgb, dtype=np.float32), nan=0.0), 0.0, 1.0)
    s = srgb_oetf(x)
    return np.clip(np.rint(s * 255.0), 0, 255).astype(np.uint8)


_LUT_BITS = 16
_SRGB_TABLES: dict = {}


def _srgb_tables():
    """Bucket LUT of :func:`srgb8_exact` over [0, 1] in 2^16 buckets, and which buckets straddle
    an output step (those pixels are evaluated exactly)."""
    if not _SRGB_TABLES:
        n = 1 << _LUT_BITS
        lo_x = (np.arange(n, dtype=np.float64) / n).astype(np.float32)
        hi_x = np.nextafter((np.arange(1, n + 1, dtype=np.float64) / n).astype(np.float32), np.float32(0))
        lo, hi = srgb8_exact(lo_x), srgb8_exact(hi_x)
        _SRGB_TABLES.update(lut=lo, ambiguous=lo != hi)
    return _SRGB_TABLES["lut"], _SRGB_TABLES["ambiguous"]


def linear_to_srgb8(rgb: np.ndarray) -> np.ndarray:
    """Linear RGB (float, 1 = white) -> 8-bit sRGB (IEC 61966-2-1), rounded.

    Identical to :func:`srgb8_exact` but ~5x faster: a 2^16-bucket lookup table, with the few
    pixels in buckets that straddle an output step evaluated exactly.
    """
    lut, amb = _srgb_tables()
    x = np.asarray(rgb, dtype=np.float32)
    with np.errstate(invalid="ignore"):
        idx = (x * np.float32(1 << _LUT_BITS)).astype(np.int32)  # NaN/inf -> garbage, fixed below
    np.clip(idx, 0, (1 << _LUT_BITS) - 1, out=idx)
    out = lut[idx]
    m = amb[idx]
    m |= ~(x < 1.0)  # >= 1, +inf and NaN: exact path
    if m.any():
        out[m] = srgb8_exact(x[m])
    return out


def encode_png(img: np.ndarray) -> bytes:
    """uint8 gray (H, W) or RGB (H, W, 3) -> PNG bytes (deterministic)."""
    import cv2

    img = np.asarray(img)
    if img.dtype != np.uint8:
        raise MirrorbenchError(f"image to write must be uint8, got {img.dtype}")
    if img.ndim == 3:
        img = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise MirrorbenchError("PNG encoding failed")
    return buf.tobytes()


def encode_exr(rgb: np.ndarray, path) -> bytes:
    """Linear float32 RGB -> OpenEXR bytes (through Mitsuba's Bitmap: OpenCV's wheel has no EXR)."""
    from mirrorbench.render.variant import write_exr

    tmp = temporary_name(path, ".exr")  # Mitsuba picks the format by the extension
    try:
        write_exr(rgb, tmp)
        return tmp.read_bytes()
    finally:
        tmp.unlink(missing_ok=True)


def versions() -> dict:
    out = {"mirrorbench": __version__}
    for name, dist in (("mitsuba", "mitsuba"), ("drjit", "drjit"), ("opencv", "opencv-contrib-python-headless"),
                       ("numpy", "numpy"), ("pandas", "pandas"), ("pyarrow", "pyarrow")):
        try:
            out[name] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def _render_seed(seed: int, frame: int) -> int:
    """Per-frame sampler seed (uint32) from (seed, frame): independent across frames, reproducible."""
    return int(np.random.SeedSequence([int(seed), int(frame)]).generate_state(1)[0])


def default_frame_poses(scene, frames: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per-frame (T_world_body, T_world_marker): the scene's rig pose with hover jitter.

    Jitter (``scene.motion``): position N(0, jitter_position_m) per world axis, attitude
    N(0, jitter_angle_deg) about body x, y, z, drawn from a generator seeded by (seed, frame) so
    the same config + seed gives identical poses, whatever the number of frames.
    """
    base, T_wm = scene.T_world_body(), scene.T_world_marker()
    sp, sa = scene.motion.jitter_position_m, np.radians(scene.motion.jitter_angle_deg)
    poses = []
    for f in range(frames):
        T = base.copy()
        if sp > 0 or sa > 0:
            rng = np.random.default_rng([int(seed), int(f)])
            dp, da = rng.normal(0.0, 1.0, 3) * sp, rng.normal(0.0, 1.0, 3) * sa
            T[:3, 3] += dp
            T[:3, :3] = base[:3, :3] @ rot_z(da[2]) @ rot_y(da[1]) @ rot_x(da[0])
        poses.append((T, T_wm.copy()))
    return poses


def _flatten(rec: dict) -> dict:
    out = {}
    for k in COLUMNS:
        v = rec[k]
        if k in ARRAY_SHAPES:
            a = np.asarray(v)
            out[k] = [bool(x) for x in a.ravel()] if a.dtype == bool else [float(x) for x in a.ravel()]
        else:
            out[k] = v.item() if isinstance(v, np.generic) else v
    return out


def config_record(scene, spp: int, seed: int, exr: bool, postprocess, variant: str, poses_given: bool) -> dict:
    """What the images depend on (the frame count excluded: more frames extend a dataset)."""
    cfg = scene.to_dict()
    cfg["render"] = dict(cfg["render"], spp=int(spp), seed=int(seed), exr=bool(exr))
    cfg["render"].pop("frames", None)
    pp = _postprocess_name(postprocess)
    return {"scene": cfg, "variant": variant, "postprocess": pp, "frame_poses": "given" if poses_given else "rig",
            "format_version": FORMAT_VERSION}


def config_hash(record, digits: int = 64) -> str:
    """SHA-256 (hex, the first ``digits``) of the canonical JSON of ``record`` (sorted keys,
    ``str`` for what JSON lacks): the key of a dataset's config, and of the benchmark's cache."""
    return sha256_bytes(json.dumps(record, sort_keys=True, default=str).encode())[:digits]


# --------------------------------------------------------------------------- output directory
def _owned(out: Path) -> list[Path]:
    return [out / MANIFEST, out / GT_TABLE, out / IMAGES, out / SHARDS]


def prepare_output(out_dir, cfg_hash: str, overwrite: bool = False) -> tuple[Path, list[Path]]:
    """Check ``out_dir`` is usable before rendering; returns (dir, paths this call created).

    Refuses (MirrorbenchError, nothing created) a path that is a file, an unwritable place, a
    dataset with another config (unless ``overwrite``) or a folder with dataset files but no
    manifest (unless ``overwrite``).
    """
    out = Path(out_dir)
    created: list[Path] = []
    if out.exists() and not out.is_dir():
        raise MirrorbenchError(f"--out {out}: exists and is not a directory")
    missing = []
    p = out
    while not p.exists():
        missing.append(p)
        if p.parent == p:
            break
        p = p.parent
    if not p.is_dir():
        raise MirrorbenchError(f"--out {out}: cannot create it, {p} is not a directory")
    try:
        for m in reversed(missing):
            m.mkdir()
            created.append(m)
        probe = temporary_name(out / "probe")
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        _remove(created)
        raise MirrorbenchError(f"--out {out}: not writable ({e.strerror or e})") from None
    man = out / MANIFEST
    if man.exists() and not overwrite:
        try:
            old = json.loads(man.read_text()).get("config_hash")
        except (OSError, ValueError, AttributeError):
            old = None
        if old != cfg_hash:
            raise MirrorbenchError(
                f"--out {out}: holds a dataset rendered with a different config (hash {str(old)[:12]} "
                f"vs {cfg_hash[:12]}); use --overwrite to replace it or choose another directory")
    elif not man.exists() and not overwrite and any(q.exists() for q in _owned(out)):
        raise MirrorbenchError(f"--out {out}: holds dataset files but no {MANIFEST}; use --overwrite to replace them")
    if overwrite:
        _remove([q for q in _owned(out) if q.exists()])
    for sub in (IMAGES, SHARDS):
        d = out / sub
        if not d.exists():
            d.mkdir()
            created.append(d)
    remove_stale_temporaries(out)  # of a killed run
    return out, created


def _remove(paths) -> None:
    for p in sorted(paths, key=lambda q: -len(q.parts)):
        if p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
        else:
            Path(p).unlink(missing_ok=True)


def _frame_done(out: Path, f: int, cfg_hash: str, T_wb: np.ndarray, T_wm: np.ndarray, exr: bool) -> dict | None:
    """The frame's shard if the frame is complete and matches (config, poses, image hashes)."""
    shard = out / SHARDS / f"{f:06d}.json"
    try:
        rec = json.loads(shard.read_text())
        if rec.get("config_hash") != cfg_hash:
            return None
        if not (np.array_equal(np.asarray(rec["T_world_body"]), T_wb)
                and np.array_equal(np.asarray(rec["T_world_marker"]), T_wm)):
            return None
        if sha256_file(out / rec["image"]) != rec["image_sha256"]:
            return None
        if exr and (not rec.get("exr") or sha256_file(out / rec["exr"]) != rec.get("exr_sha256")):
            return None
        return rec
    except (OSError, ValueError, KeyError, TypeError):
        return None


def write_table(out: Path, shards: list[dict]) -> str:
    """Assemble ``ground_truth.parquet`` from the frame shards (atomically); returns its sha256."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    rows = []
    for s in shards:
        for r in s["records"]:
            rows.append({"frame": int(s["frame"]), "image": s["image"], "exr": s.get("exr"), **r})
    cols = ["frame", "image", "exr", *COLUMNS]
    types = {"frame": pa.int64(), "image": pa.string(), "exr": pa.string(), "marker": pa.string(),
             "marker_id": pa.int64(), "view": pa.string(), "in_view": pa.bool_(),
             "corner_visible": pa.list_(pa.bool_())}
    fields = []
    for c in cols:
        if c in types:
            fields.append(pa.field(c, types[c]))
        elif c in ARRAY_SHAPES:
            fields.append(pa.field(c, pa.list_(pa.float64())))
        else:
            fields.append(pa.field(c, pa.float64()))
    schema = pa.schema(fields, metadata={"mirrorbench.array_shapes": json.dumps(ARRAY_SHAPES)})
    table = pa.Table.from_pylist(rows, schema=schema)
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    data = sink.getvalue().to_pybytes()
    atomic_write_bytes(out / GT_TABLE, data)
    return sha256_bytes(data)


def _manifest(scene, camera, cfg: dict, cfg_hash: str, frames: int, spp: int, seed: int, exr: bool,
              variant_info: dict, status: str, hashes: dict | None) -> dict:
    mount, mirror = camera_mount(scene), mirror_model(scene)
    geom = mirror.geometry(mount)
    return {
        "format": FORMAT, "format_version": FORMAT_VERSION, "status": status, "config_hash": cfg_hash,
        "scene": scene.to_dict(), "scene_source": scene.source, "config": cfg,
        "frames": int(frames), "spp": int(spp), "seed": int(seed), "exr": bool(exr),
        "versions": versions(), "variant": variant_info.get("variant"), "libllvm": variant_info.get("libllvm"),
        "camera": {"K": camera.K.tolist(), "dist": list(camera.dist), "width": int(camera.width),
                   "height": int(camera.height), "aperture_radius_m": camera.aperture_radius_m,
                   "focus_distance_m": camera.focus_distance_m},
        "mirror_plane_cam": {"normal": [float(x) for x in geom.normal_cam], "offset_m": geom.offset_m,
                             "enabled": bool(geom.enabled)},
        "T_body_cam": mount.T_body_cam.tolist(),
        "markers": {name: {"name": name, "id": int(i), "side_m": float(s)}
                    for name, i, s in marker_model(scene).parts()},
        "columns": {"array_shapes": {k: list(v) for k, v in ARRAY_SHAPES.items()},
                    "order": ["frame", "image", "exr", *COLUMNS],
                    "note": "array columns are flattened row-major; mirrorbench.dataset.load_dataset "
                            "returns numpy arrays of these shapes"},
        "hashes": hashes or {},
    }


# --------------------------------------------------------------------------- the plan
@dataclass
class DatasetPlan:
    """What a dataset's frames depend on, decided and validated before anything renders.

    ``poses``: ``{frame: (T_world_body, T_world_marker)}`` (4x4, body FRD -> world, marker ->
    world) for every frame, or for one batch's frames (:meth:`batch`, what a worker receives).
    ``cfg`` (the config record, ``None`` in a batch) and ``cfg_hash`` are those of
    :func:`config_record`; ``variant_info`` goes into the manifest.
    """

    scene: object
    out: Path
    frames: int
    spp: int
    seed: int
    exr: bool
    poses: dict
    cfg: dict | None
    cfg_hash: str
    variant_info: dict = field(default_factory=dict)

    def pose(self, f: int):
        return self.poses[f]

    def batch(self, frames) -> "DatasetPlan":
        """A copy holding only ``frames``' poses and no config record (small to send)."""
        return replace(self, poses={int(f): self.poses[int(f)] for f in frames}, cfg=None)


def _postprocess_name(postprocess):
    if postprocess is None or isinstance(postprocess, str):
        return postprocess
    return getattr(postprocess, "__qualname__", type(postprocess).__qualname__)


def plan_dataset(scene, out_dir, frames=None, spp=None, seed=None, frame_poses=None, postprocess=None, *,
                 exr=None, variant_info=None) -> DatasetPlan:
    """Validate the arguments of :func:`render_dataset` and fix the per-frame poses and the config
    hash (nothing is written). ``postprocess`` may be given by name (its ``__qualname__``), as the
    distributed path does; ``variant_info`` defaults to this process's Mitsuba variant."""
    src = scene.source
    spp = scene.render.spp if spp is None else spp
    seed = scene.render.seed if seed is None else seed
    exr = scene.render.exr if exr is None else bool(exr)
    if frame_poses is not None:
        frame_poses = [(np.asarray(a, float), np.asarray(b, float)) for a, b in frame_poses]
        if any(a.shape != (4, 4) or b.shape != (4, 4) for a, b in frame_poses):
            raise MirrorbenchError("frame_poses: each item must be (T_world_body 4x4, T_world_marker 4x4)")
        frames = len(frame_poses) if frames is None else frames
    frames = scene.render.frames if frames is None else frames
    for name, v, lo in (("render.frames", frames, 1), ("render.spp", spp, 1), ("render.seed", seed, 0)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo or v > 2**31 - 1:
            raise ConfigError(src, name, v, f"an integer in [{lo}, {2**31 - 1}]")
    if frame_poses is not None and frames > len(frame_poses):
        raise ConfigError(src, "render.frames", frames, f"at most len(frame_poses) = {len(frame_poses)}")
    poses = frame_poses[:frames] if frame_poses is not None else default_frame_poses(scene, frames, seed)
    if variant_info is None:
        from mirrorbench.render.variant import variant_info as _variant_info

        variant_info = _variant_info()
    vinfo = dict(variant_info)
    cfg = config_record(scene, spp, seed, exr, _postprocess_name(postprocess), vinfo.get("variant"),
                        frame_poses is not None)
    return DatasetPlan(scene=scene, out=Path(out_dir), frames=int(frames), spp=int(spp), seed=int(seed),
                       exr=bool(exr), poses=dict(enumerate(poses)), cfg=cfg, cfg_hash=config_hash(cfg),
                       variant_info=vinfo)


def begin_dataset(plan: DatasetPlan, camera) -> None:
    """Write the ``incomplete`` manifest (after :func:`prepare_output`)."""
    atomic_write_json(plan.out / MANIFEST, _plan_manifest(plan, camera, "incomplete"))


def _plan_manifest(plan: DatasetPlan, camera, status: str, hashes=None, failed=None) -> dict:
    man = _manifest(plan.scene, camera, plan.cfg, plan.cfg_hash, plan.frames, plan.spp, plan.seed, plan.exr,
                    plan.variant_info, status, hashes)
    if failed:
        man["failed_frames"] = [{"frame": int(f), "error": str(failed[f])} for f in sorted(failed)]
    return man


def frame_done(plan: DatasetPlan, f: int) -> dict | None:
    """Frame ``f``'s shard if it is complete on disk (config, poses and image hashes match)."""
    T_wb, T_wm = plan.pose(f)
    return _frame_done(plan.out, f, plan.cfg_hash, T_wb, T_wm, plan.exr)


def error_text(e: BaseException, limit: int = 500) -> str:
    """One line naming an exception (what a failed frame records)."""
    msg = " ".join(str(e).split())
    text = f"{type(e).__name__}: {msg}" if msg else type(e).__name__
    return text if len(text) <= limit else text[:limit - 3] + "..."


#: Per-frame cost buckets :func:`render_frames` accumulates: wall seconds per stage, the frame
#: counts, and ``writer_cpu_s`` (CPU seconds of the thread that encodes, computes the ground truth
#: and writes; robust to other load on the machine).
TIMING_KEYS = ("render_s", "sensor_s", "encode_s", "gt_s", "write_s", "rendered", "resumed", "writer_cpu_s")


def render_frames(plan: DatasetPlan, renderer, frames, *, postprocess=None, skip_done: bool = True,
                  on_error: str = "raise", on_frame=None, timings: dict | None = None):
    """Render, encode and write ``frames`` of ``plan`` in order: the per-frame work of every path.

    Both the in-process writer and a distributed worker call this. A frame complete on disk is
    skipped when ``skip_done`` (resume; a stateful ``postprocess`` needs the whole sequence, so
    sequences pass False). Encoding, ground truth and writes of frame f run in one worker thread
    while frame f + 1 renders (numpy, OpenCV and Dr.Jit release the GIL); at most one frame is
    pending. ``postprocess(linear_rgb, f)`` runs in this thread, in frame order, before the next
    render (it may carry state, e.g. auto exposure).

    ``on_error``: ``"raise"`` (the first failing frame aborts) or ``"record"`` (an ``Exception``
    in a frame is recorded as its error text and the other frames go on; KeyboardInterrupt and
    other BaseExceptions always propagate). ``on_frame(f, ok, resumed)`` is called once per frame.
    ``timings``: a dict to accumulate :data:`TIMING_KEYS` into.

    Returns ``(shards, errors)``: ``{frame: shard}`` and ``{frame: error text}``.
    """
    if on_error not in ("raise", "record"):
        raise ValueError(f"on_error must be 'raise' or 'record', got {on_error!r}")
    camera = renderer.camera
    tm = timings if timings is not None else {}
    for k in TIMING_KEYS:
        tm.setdefault(k, 0)
    shards, errors = {}, {}

    def failed(f, e):
        if on_error == "raise":
            raise e
        errors[f] = error_text(e)
        if on_frame is not None:
            on_frame(f, False, False)

    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="mirrorbench-writer") as pool:
        pending = None

        def collect():
            nonlocal pending
            (pf, fut), pending = pending, None
            try:
                shards[pf] = fut.result()
            except Exception as e:
                failed(pf, e)
                return
            if on_frame is not None:
                on_frame(pf, True, False)

        try:
            for f in frames:
                f = int(f)
                if skip_done:
                    done = frame_done(plan, f)
                    if done is not None:
                        shards[f] = done
                        tm["resumed"] += 1
                        if on_frame is not None:
                            on_frame(f, True, True)
                        continue
                T_wb, T_wm = plan.pose(f)
                try:
                    t0 = time.perf_counter()
                    rgb = renderer.render(T_wb, T_wm, spp=plan.spp, seed=_render_seed(plan.seed, f))
                    t1 = time.perf_counter()
                    img = None if postprocess is None else postprocess(rgb, f)
                    tm["render_s"] += t1 - t0
                    tm["sensor_s"] += time.perf_counter() - t1
                except Exception as e:
                    failed(f, e)
                    continue
                if pending is not None:
                    collect()
                pending = (f, pool.submit(write_frame, plan, f, rgb, img, camera, tm))
        finally:  # finish the frame being written (even when interrupted): it is whole
            if pending is not None:
                collect()
    return shards, errors


def write_frame(plan: DatasetPlan, f: int, rgb: np.ndarray, img, camera, timings: dict | None = None) -> dict:
    """Encode and write one rendered frame (image, EXR, then its shard last); returns the shard.

    ``img``: the postprocessed uint8 image, or None for the sRGB encoding of ``rgb``."""
    tm = timings if timings is not None else {}
    out, T_wb, T_wm = plan.out, *plan.pose(f)
    c0 = time.thread_time()
    t0 = time.perf_counter()
    img = linear_to_srgb8(rgb) if img is None else img
    name = f"{IMAGES}/{f:06d}.png"
    png = encode_png(img)
    t1 = time.perf_counter()
    atomic_write_bytes(out / name, png)
    t2 = time.perf_counter()
    enc, wr = t1 - t0, t2 - t1
    shard = {"frame": f, "image": name, "image_sha256": sha256_bytes(png), "exr": None, "exr_sha256": None,
             "config_hash": plan.cfg_hash, "T_world_body": T_wb.tolist(), "T_world_marker": T_wm.tolist()}
    if plan.exr:
        ename = f"{IMAGES}/{f:06d}.exr"
        t0 = time.perf_counter()
        data = encode_exr(rgb, out / ename)
        t1 = time.perf_counter()
        atomic_write_bytes(out / ename, data)
        enc, wr = enc + t1 - t0, wr + time.perf_counter() - t1
        shard.update(exr=ename, exr_sha256=sha256_bytes(data))
    t0 = time.perf_counter()
    shard["records"] = [_flatten(r) for r in frame_ground_truth(plan.scene, T_wb, T_wm, camera)]
    t1 = time.perf_counter()
    atomic_write_json(out / SHARDS / f"{f:06d}.json", shard)
    wr += time.perf_counter() - t1
    for k, v in (("encode_s", enc), ("gt_s", t1 - t0), ("write_s", wr), ("rendered", 1),
                 ("writer_cpu_s", time.thread_time() - c0)):
        tm[k] = tm.get(k, 0) + v
    return shard


def finish_dataset(plan: DatasetPlan, camera, shards: dict, errors: dict | None = None) -> bool:
    """Close a dataset: with every frame's shard, write ``ground_truth.parquet`` and the
    ``complete`` manifest (True); otherwise the ``incomplete`` manifest listing the failed frames
    (``failed_frames``; a rerun retries them) and no table (False)."""
    missing = {f: "no result (not rendered)" for f in range(plan.frames) if f not in shards}
    failed = {**missing, **(errors or {})}
    if failed:
        atomic_write_json(plan.out / MANIFEST, _plan_manifest(plan, camera, "incomplete", failed=failed))
        return False
    ordered = [shards[f] for f in range(plan.frames)]
    gt_sha = write_table(plan.out, ordered)
    hashes = {"images": {s["image"]: s["image_sha256"] for s in ordered}, "ground_truth": gt_sha}
    if plan.exr:
        hashes["exr"] = {s["exr"]: s["exr_sha256"] for s in ordered}
    atomic_write_json(plan.out / MANIFEST, _plan_manifest(plan, camera, "complete", hashes))
    return True


def remove_stale_temporaries(out) -> None:
    """Delete temporaries a killed writer left in a dataset's image and shard folders."""
    for sub in (IMAGES, SHARDS):
        for stale in (Path(out) / sub).glob(f"*{TMP_MARK}*"):
            stale.unlink(missing_ok=True)


# --------------------------------------------------------------------------- the writer
def render_dataset(scene, out_dir, frames=None, spp=None, seed=None, frame_poses=None, progress=True,
                   postprocess=None, *, exr=None, overwrite=False, renderer=None, workers=1,
                   scheduler=None) -> Path:
    """Render ``frames`` frames of ``scene`` into ``out_dir`` with ground truth; resumes a rerun.

    Parameters
    ----------
    scene : Scene
    out_dir : path
        Created if missing (see the module docstring for the layout).
    frames, spp, seed : int, optional
        Default to ``scene.render``; with ``frame_poses`` the frame count defaults to its length.
    frame_poses : list of (T_world_body, T_world_marker), optional
        4x4 poses per frame (body FRD -> world, marker -> world); default: the rig + jitter.
    progress : bool
        Show a tqdm progress bar.
    postprocess : callable(linear_rgb (H, W, 3) float32, frame_index) -> uint8 image, optional
        Replaces the sRGB encoding (the sensor/ISP pipeline). Called in frame order, in the
        calling thread, before the next frame renders (it may carry state, e.g. auto exposure).
    exr : bool, optional
        Also write linear EXR (default ``scene.render.exr``).
    overwrite : bool
        Replace a dataset rendered with another config.
    renderer : object with the ``Renderer`` interface, optional
        Reuse an existing renderer (it must render ``scene``); default ``Renderer(scene)``.
    workers : int
        1 (default): render here, in this process. N > 1: on a local Dask cluster of N spawned
        worker processes (:mod:`mirrorbench.dataset.distributed`; same files, byte for byte). A
        script that does this must guard its entry point with ``if __name__ == "__main__":``
        (spawned processes import the main module). Failed frames raise
        :class:`~mirrorbench.dataset.distributed.FramesFailed` after the others are written.
    scheduler : str, optional
        Address of a running Dask scheduler to render on its workers instead.

    Returns
    -------
    Path to the dataset directory.
    """
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise MirrorbenchError(f"--workers must be an integer >= 1, got {workers!r}")
    if workers > 1 or scheduler:
        if renderer is not None:
            raise MirrorbenchError("render_dataset: a renderer object cannot be sent to worker processes; "
                                   "leave renderer=None with workers > 1 or a scheduler")
        from mirrorbench.dataset.distributed import render_dataset_distributed

        return render_dataset_distributed(scene, out_dir, frames=frames, spp=spp, seed=seed,
                                          frame_poses=frame_poses, postprocess=postprocess, exr=exr,
                                          overwrite=overwrite, progress=progress, workers=int(workers),
                                          scheduler=scheduler)
    from tqdm.auto import tqdm

    vinfo = None
    if renderer is not None:
        vinfo = dict(getattr(renderer, "variant_info", None) or {"variant": getattr(renderer, "variant", "unknown")})
    plan = plan_dataset(scene, out_dir, frames, spp, seed, frame_poses, postprocess, exr=exr, variant_info=vinfo)
    out, created = prepare_output(plan.out, plan.cfg_hash, overwrite)
    own_renderer = renderer is None
    started = False
    try:
        if own_renderer:
            from mirrorbench.render.renderer import Renderer

            renderer = Renderer(scene)
        camera = renderer.camera
        begin_dataset(plan, camera)
        started = True
        bar = tqdm(total=plan.frames, desc=f"render {scene.name}", unit="frame", disable=not progress)
        resumed = [0]

        def on_frame(f, ok, was_resumed):
            if was_resumed:
                resumed[0] += 1
                bar.set_postfix(resumed=resumed[0])
            bar.update(1)

        try:
            shards, _ = render_frames(plan, renderer, range(plan.frames), postprocess=postprocess,
                                      on_frame=on_frame)
        finally:
            bar.close()
        finish_dataset(plan, camera, shards)
    except BaseException:
        if not started:  # nothing rendered yet: leave nothing behind
            _remove(created)
        raise
    finally:
        if own_renderer and renderer is not None and hasattr(renderer, "close"):
            renderer.close()
    return out
