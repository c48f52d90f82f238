"""``mirrorbench detect IMAGE_OR_DIR``: the fused detector + pose on any frames (rendered or real).

Camera and mirror: ``--camera-from DIR/manifest.json`` (or the dataset DIR; the default when
IMAGE_OR_DIR is itself a dataset) takes the camera, mount, mirror and marker of the dataset;
``--camera cam.yaml`` (OpenCV FileStorage, or ``tello`` for the built-in Tello calibration) uses
the default mirror model on the default mount and the default nested marker (25 cm, IDs 35/18).

Output (``--out results.parquet``), one row per detection: ``image`` (path relative to the
input folder; for a dataset relative to the dataset, as in its ground truth), ``view``, ``marker`` (outer/inner/unknown), ``id`` (nullable), ``method``
(opencv/cra), ``score``, ``corners_px`` (4x2, TL TR BR BL of the printed marker, original
pixels), ``T_cam_marker`` (4x4: the real marker in the real camera, after the mirror conversion
for the mirror view; null when no pose), ``reproj_error_px``, ``pose_method``, ``ambiguous``.
Array columns are stored flattened row-major (as the dataset's ground truth);
:func:`load_detections` returns them reshaped. The file is written atomically at the end:
a bad image stops the run with a clear error and leaves no partial output.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from mirrorbench.atomic_io import atomic_write
from mirrorbench.errors import InputError, MirrorbenchError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
ARRAY_SHAPES = {"corners_px": (4, 2), "T_cam_marker": (4, 4)}
COLUMNS = ("image", "view", "marker", "id", "method", "score", "corners_px", "T_cam_marker",
           "reproj_error_px", "pose_method", "ambiguous")


def register(subparsers) -> None:
    p = subparsers.add_parser("detect", help="detect the nested marker (and its pose) in images",
                              description=__doc__, formatter_class=_raw())
    p.add_argument("input", metavar="IMAGE_OR_DIR", help="an image file, a folder of images, or a dataset folder")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--camera", metavar="CAM.yaml", help="OpenCV camera YAML, or 'tello'")
    src.add_argument("--camera-from", metavar="MANIFEST", help="a dataset's manifest.json (or its folder)")
    p.add_argument("--out", metavar="RESULTS.parquet", help="write one row per detection")
    p.add_argument("--annotate", metavar="OUTDIR", help="write annotated images (corners, IDs, view, axes)")
    p.add_argument("--no-cra", action="store_true", help="OpenCV alone (no contour recognition)")
    p.add_argument("--tracking", action="store_true", help="search around the last detection first")
    p.add_argument("--pose-method", default="rpnp", help="pose solver (rpnp, ippe_square, sqpnp, iterative)")
    p.set_defaults(func=run_detect)


def _raw():
    import argparse

    return argparse.RawDescriptionHelpFormatter


# ----------------------------------------------------------------------------- setup
def list_images(path: Path) -> tuple[Path, list[Path]]:
    """(root, images): ``path`` itself, or the images of a folder. For a dataset folder the
    images are its ``images/`` and ``root`` is the dataset, so the ``image`` column matches the
    ground truth's (``images/000000.png``)."""
    if path.is_file():
        return path.parent, [path]
    if not path.is_dir():
        raise InputError(f"{path}: no such image or folder")
    folder = path / "images" if (path / "manifest.json").is_file() and (path / "images").is_dir() else path
    imgs = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
    if not imgs:
        raise InputError(f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)})")
    return path, imgs


def rig_from_manifest(path) -> dict:
    """Camera, mirror geometry, marker and ``T_body_cam`` from a dataset manifest (file or folder)."""
    from mirrorbench.config.scene import stored_scene
    from mirrorbench.markers import marker_model
    from mirrorbench.markers.nested import NestedMarker
    from mirrorbench.optics import camera_mount, mirror_model
    from mirrorbench.optics.camera import CameraModel

    p = Path(path)
    if p.is_dir():
        p = p / "manifest.json"
    if not p.is_file():
        raise InputError(f"{p}: manifest not found")
    try:
        man = json.loads(p.read_text())
        camera = CameraModel.from_dict(man["camera"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise InputError(f"{p}: not a readable dataset manifest ({type(e).__name__}: {e})") from None
    geom, marker = None, None
    if isinstance(man.get("scene"), dict):
        scene = stored_scene(man["scene"], str(p))
        geom = mirror_model(scene).geometry(camera_mount(scene))
        marker = marker_model(scene)
        plane = man.get("mirror_plane_cam")
        if plane and not np.allclose(plane["normal"], geom.normal_cam, atol=1e-9):
            raise InputError(f"{p}: mirror_plane_cam disagrees with the scene's mirror model")
        if plane and not plane.get("enabled", True):
            geom = None
    else:
        raise InputError(f"{p}: manifest has no 'scene' section (needed for the mirror rectangle)")
    markers = man.get("markers")
    if markers:  # the manifest's own marker list wins (dict by name, or a list of dicts)
        items = markers.values() if isinstance(markers, dict) else markers
        by = {m["name"]: m for m in items}
        if "outer" in by:
            inner = by.get("inner")
            marker = NestedMarker(side_m=float(by["outer"]["side_m"]), outer_id=int(by["outer"]["id"]),
                                  inner_id=None if inner is None else int(inner["id"]))
    T_body_cam = np.asarray(man.get("T_body_cam", np.eye(4)), dtype=float)
    return {"camera": camera, "geometry": geom, "marker": marker, "T_body_cam": T_body_cam, "source": str(p)}


def rig_from_camera_file(path) -> dict:
    """Camera from an OpenCV YAML (or 'tello'); default mirror on the default mount; default marker."""
    from mirrorbench.markers.nested import NestedMarker
    from mirrorbench.optics.camera import CameraModel
    from mirrorbench.optics.mirror import CameraMount, MirrorModel

    camera = CameraModel.tello() if str(path).lower() == "tello" else CameraModel.from_yaml(path)
    mount = CameraMount()
    return {"camera": camera, "geometry": MirrorModel().geometry(mount), "marker": NestedMarker(),
            "T_body_cam": mount.T_body_cam, "source": str(path)}


# ----------------------------------------------------------------------------- the run
def _pose_solver():
    try:
        from mirrorbench.pose import solve_detection_pose
    except ImportError:
        return None
    return solve_detection_pose


def detect_images(images, root: Path, rig: dict, use_cra: bool = True, tracking: bool = False,
                  pose_method: str = "rpnp", annotate_dir: Path | None = None) -> list[dict]:
    """Run the fused detector (+ pose) on ``images``; returns the result rows (see module doc)."""
    from mirrorbench.detect.annotate import draw_detections
    from mirrorbench.detect.fused import FusedDetector
    from mirrorbench.detect.types import read_image

    import cv2

    cam, geom, marker = rig["camera"], rig["geometry"], rig["marker"]
    det = FusedDetector(cam, geom, use_cra=use_cra, tracking=tracking, marker=marker)
    solve = _pose_solver()
    rows = []
    sides = {"outer": marker.side_m, "inner": marker.inner_side_m if marker.inner_id is not None else None}
    for path in images:
        img = read_image(path)
        try:
            dets = det.detect(img)
        except InputError as e:
            raise InputError(f"{path}: {e}") from None
        rel = str(Path(path).relative_to(root)) if Path(path).is_relative_to(root) else str(path)
        poses = []
        for d in dets:
            T, err, amb = None, float("nan"), None
            if solve is not None and d.marker in ("outer", "inner"):
                try:
                    res = solve(d, cam, geom, marker, method=pose_method)
                    T, err, amb = np.asarray(res.T_cam_marker, float), float(res.reproj_error_px), bool(res.ambiguous)
                except MirrorbenchError:
                    pass
            poses.append(T)
            rows.append({"image": rel, "view": d.view, "marker": d.marker, "id": d.id, "method": d.method,
                         "score": float(d.score), "corners_px": d.corners_px.ravel().tolist(),
                         "T_cam_marker": None if T is None else T.ravel().tolist(),
                         "reproj_error_px": err, "pose_method": pose_method if T is not None else None,
                         "ambiguous": amb})
        if annotate_dir is not None:
            out = draw_detections(img, dets, cam, geom, poses,
                                  axis_length_m=[0.5 * (sides.get(d.marker) or marker.side_m) for d in dets],
                                  split_rows=det.layout.split)
            target = annotate_dir / (Path(rel).with_suffix(".png"))
            target.parent.mkdir(parents=True, exist_ok=True)
            if not cv2.imwrite(str(target), out):
                raise InputError(f"{target}: could not write the annotated image")
    rig["stats"] = det.stats
    rig["pose_available"] = solve is not None
    return rows


def write_results(rows: list[dict], path) -> Path:
    """Write the rows as Parquet, atomically (temp file + rename)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    schema = pa.schema([
        ("image", pa.string()), ("view", pa.string()), ("marker", pa.string()), ("id", pa.int64()),
        ("method", pa.string()), ("score", pa.float64()), ("corners_px", pa.list_(pa.float64())),
        ("T_cam_marker", pa.list_(pa.float64())), ("reproj_error_px", pa.float64()),
        ("pose_method", pa.string()), ("ambiguous", pa.bool_()),
    ], metadata={"array_shapes": json.dumps({k: list(v) for k, v in ARRAY_SHAPES.items()}),
                 "note": "array columns are flattened row-major; mirrorbench.pose.commands.load_detections "
                         "reshapes them"})
    table = pa.Table.from_pylist([{c: r.get(c) for c in COLUMNS} for r in rows], schema=schema)
    return atomic_write(path, lambda tmp: pq.write_table(table, tmp))


def load_detections(path):
    """Read a results file: a pandas DataFrame with ``corners_px`` (4, 2) and ``T_cam_marker``
    (4, 4) numpy arrays (None where no pose)."""
    import pandas as pd

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: results file not found")
    df = pd.read_parquet(path)
    for c, shape in ARRAY_SHAPES.items():
        df[c] = [None if v is None else np.asarray(v, float).reshape(shape) for v in df[c]]
    return df


def run_detect(args) -> int:
    t0 = time.perf_counter()
    root, images = list_images(Path(args.input))
    if args.camera:
        rig = rig_from_camera_file(args.camera)
    elif args.camera_from:
        rig = rig_from_manifest(args.camera_from)
    elif (Path(args.input) / "manifest.json").is_file():
        rig = rig_from_manifest(Path(args.input))
    else:
        raise InputError("no camera: give --camera CAM.yaml (or --camera tello) or --camera-from DIR/manifest.json")
    annotate = Path(args.annotate) if args.annotate else None
    rows = detect_images(images, root, rig, use_cra=not args.no_cra, tracking=args.tracking,
                         pose_method=args.pose_method, annotate_dir=annotate)
    if args.out:
        write_results(rows, args.out)
    n_img = len(images)
    found = len({r["image"] for r in rows if r["marker"] in ("outer", "inner")})
    by = {}
    for r in rows:
        by[f"{r['view']}/{r['marker']}/{r['method']}"] = by.get(f"{r['view']}/{r['marker']}/{r['method']}", 0) + 1
    dt = time.perf_counter() - t0
    st = rig["stats"]
    print(f"mirrorbench detect: {n_img} image(s), marker found in {found}, {len(rows)} detection(s) "
          f"{dict(sorted(by.items()))}; detector {st['time_s'] / max(1, st['frames']) * 1e3:.2f} ms/frame, "
          f"total {dt:.2f} s" + ("" if rig["pose_available"] else " (pose stage not available: no T_cam_marker)")
          + (f"; wrote {args.out}" if args.out else ""))
    if not args.out and not annotate:
        for r in rows:
            print(f"  {r['image']} {r['view']} {r['marker']} id={r['id']} {r['method']} "
                  f"corners={np.round(np.asarray(r['corners_px']).reshape(4, 2), 2).tolist()}")
    return 0
