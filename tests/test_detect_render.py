"""The fused detector on Mitsuba-rendered frames against the dataset's analytic ground truth.

Tiny frames (camera.scale 0.5, 64 spp). Near, well-lit markers flat on the floor: the Table 1
rig at 0.7 m (seen in the mirror view) and the rig pitched 40 deg nose-down at 0.8 m (forward
view), each well clear of the defocused band along the split.
"""

import cv2
import numpy as np
import pytest

from mirrorbench.config.scene import load_scene
from mirrorbench.markers import marker_model

pytestmark = pytest.mark.render

CASES = {  # both keep the marker >= 60 px (half-res) from the defocused band along the split
    "mirror": ["rig.distance_m=0.7"],
    "forward": ["rig.distance_m=0.8", "rig.pitch_deg=-40"],   # nose down 40 deg
}


@pytest.mark.parametrize("view", ["mirror", "forward"])
def test_rendered_near_marker_subpixel_corners(view):
    from mirrorbench.dataset.groundtruth import frame_ground_truth
    from mirrorbench.dataset.writer import linear_to_srgb8
    from mirrorbench.detect import FusedDetector
    from mirrorbench.render.renderer import Renderer

    scene = load_scene("scenes/table1_indoor.toml",
                       ["camera.scale=0.5", "render.max_depth=3", *CASES[view]])
    with Renderer(scene) as r:
        T_world_body = scene.T_world_body()
        rgb = r.render(T_world_body, spp=64, seed=1)
        camera, geom = r.camera, r.mirror_geometry
    gray = cv2.cvtColor(linear_to_srgb8(rgb), cv2.COLOR_RGB2GRAY)
    gt = [g for g in frame_ground_truth(scene, T_world_body, camera=camera)
          if g["marker"] == "outer" and g["in_view"]]
    assert [g["view"] for g in gt] == [view]
    gt_px = np.asarray(gt[0]["corners_px"], float).reshape(4, 2)
    dets = FusedDetector(camera, geom, marker=marker_model(scene)).detect(gray)
    d = [x for x in dets if x.marker == "outer"]
    # Either stage may find it: at 64 spp OpenCV misses this mirror-view marker (18 px from the top
    # border) on some noise seeds and the fused detector's CRA stage then decodes it.
    assert len(d) == 1 and d[0].view == view and d[0].id == 35 and d[0].method in ("opencv", "cra")
    err = np.linalg.norm(d[0].corners_px - gt_px, axis=1)
    assert err.max() < 1.0, err   # sub-pixel, corner i = ground truth corner i


def test_detect_cli_on_a_rendered_dataset_matches_its_ground_truth(tmp_path):
    from mirrorbench.cli import main
    from mirrorbench.dataset.reader import load_dataset
    from mirrorbench.dataset.writer import render_dataset
    from mirrorbench.pose.commands import load_detections
    from mirrorbench.transforms import rotation_angle

    scene = load_scene("scenes/table1_indoor.toml",
                       ["camera.scale=0.5", "render.max_depth=3", "rig.distance_m=0.8"])
    ds = render_dataset(scene, tmp_path / "ds", frames=1, spp=32, progress=False)
    out = tmp_path / "det.parquet"
    assert main(["detect", str(ds), "--out", str(out)]) == 0   # camera from the dataset itself
    det = load_detections(out)
    _, gt = load_dataset(ds)
    r = det[det.marker == "outer"].iloc[0]
    g = gt[(gt.image == r.image) & (gt.view == r.view) & (gt.marker == "outer")].iloc[0]
    assert r.view == "mirror" and g.in_view
    assert np.linalg.norm(r.corners_px - g.corners_px, axis=1).max() < 1.0
    assert np.linalg.norm(r.T_cam_marker[:3, 3] - g.T_cam_marker[:3, 3]) < 0.02           # 2 cm
    assert np.degrees(rotation_angle(r.T_cam_marker[:3, :3], g.T_cam_marker[:3, :3])) < 2.0


# ----------------------------------------------------------------------------- full-resolution Table 1 frames
TABLE1_DISTANCES_M = (0.7, 0.9, 1.1, 3.0, 3.6)   # top view at 0.7-1.1 m, forward view at 3.0-3.6 m


@pytest.fixture(scope="module")
def table1_frames():
    """{distance: (rgb uint8, ground-truth rows)} at 960x720, 16 spp, clean render."""
    from mirrorbench.dataset.groundtruth import frame_ground_truth
    from mirrorbench.dataset.writer import linear_to_srgb8
    from mirrorbench.render.renderer import Renderer

    base = load_scene("scenes/table1_indoor.toml", ["render.max_depth=3"])
    out = {}
    with Renderer(base) as r:
        for k, dist in enumerate(TABLE1_DISTANCES_M):
            scene = load_scene("scenes/table1_indoor.toml", ["render.max_depth=3", f"rig.distance_m={dist}"])
            T = scene.T_world_body()
            out[dist] = (linear_to_srgb8(r.render(T, spp=16, seed=k + 1)),
                         frame_ground_truth(scene, T, camera=r.camera))
        out["rig"] = (r.camera, r.mirror_geometry, marker_model(base))
    return out


def test_every_marker_of_40px_or_more_is_found_to_1px_in_both_views(table1_frames):
    from mirrorbench.detect import FusedDetector

    camera, geom, marker = table1_frames["rig"]
    det = FusedDetector(camera, geom, marker=marker)
    checked = {"forward": 0, "mirror": 0}
    for dist in TABLE1_DISTANCES_M:
        rgb, gt = table1_frames[dist]
        dets = det.detect(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))
        for g in gt:
            if not g["in_view"] or g["side_px"] < 40:
                continue
            gt_px = np.asarray(g["corners_px"], float).reshape(4, 2)
            mine = [d for d in dets if d.view == g["view"] and d.marker == g["marker"]]
            assert len(mine) == 1, (dist, g["marker"], g["view"], dets)
            err = np.linalg.norm(mine[0].corners_px - gt_px, axis=1)
            assert err.max() <= 1.0, (dist, g["marker"], g["view"], err)
            checked[g["view"]] += 1
    assert checked["mirror"] >= 3 and checked["forward"] >= 2, checked


def test_authors_preset_matches_the_design_transcription_on_renders(table1_frames):
    from mirrorbench.detect import CRADetector, CRAParams
    from test_detect_authors import _same_quad, authors_cra_from_design

    camera, geom, marker = table1_frames["rig"]
    det = CRADetector(camera, geom, marker=marker, params=CRAParams.authors())
    found = 0
    for dist in TABLE1_DISTANCES_M:
        rgb, gt = table1_frames[dist]      # RGB, as djitellopy delivers frames
        quad, view = authors_cra_from_design(rgb)
        dets = det.detect(rgb)
        if quad is None:
            assert dets == [], dist
            continue
        assert len(dets) == 1 and dets[0].view == view and _same_quad(quad, dets[0].corners_px), dist
        found += 1
    assert found >= 3   # the top-view marker at 0.7-1.1 m passes their filter
