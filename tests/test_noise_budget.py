"""The noise budget: its regions against the analytic ground truth, its sensor noise against the
sensor pipeline's own noise draws, and its render noise against the spp it was rendered at."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from mirrorbench.config.scene import load_scene
from mirrorbench.errors import InputError
from mirrorbench.sensor.noise_budget import COLUMNS, REGIONS, bounding_box, noise_budget, region_masks
from mirrorbench.markers import marker_model
from mirrorbench.optics import camera_model, camera_mount, mirror_model

ROOT = Path(__file__).resolve().parents[1]
ROOM = ROOT / "scenes" / "table1_indoor.toml"
SMALL = ["camera.scale=0.25", "rig.distance_m=3.0"]


def _marker_polygons(scene, camera):
    """(outer black square, whole printed sheet) corner pixels from the ground truth (forward view)."""
    from mirrorbench.dataset.groundtruth import frame_ground_truth
    from mirrorbench.transforms import apply_T

    rec = next(r for r in frame_ground_truth(scene, scene.T_world_body(), camera=camera)
               if r["marker"] == "outer" and r["view"] == "forward")
    assert rec["in_view"], "the marker must be in the forward view at 3 m"
    half = marker_model(scene).texture_extent_m(scene.marker.px_per_inner_cell) / 2
    sheet = np.array([[-half, half, 0], [half, half, 0], [half, -half, 0], [-half, -half, 0]])
    return rec["corners_px"], camera.project(apply_T(rec["T_cam_marker"], sheet))


def _signed_px(polygon, mask):
    """Signed distance (px, positive inside) of the mask's pixel centres from a polygon."""
    poly = np.asarray(polygon, np.float32).reshape(-1, 1, 2)
    ys, xs = np.nonzero(mask)
    return np.array([cv2.pointPolygonTest(poly, (float(x), float(y)), True) for x, y in zip(xs, ys)])


def test_regions_agree_with_the_ground_truth():
    # half resolution (480 x 360): the same masks code at a quarter of the rays; every check is in
    # the frame's own pixels
    scene = load_scene(ROOM, ["rig.distance_m=3.0", "camera.scale=0.5"])
    cam = camera_model(scene)
    masks = region_masks(scene, cam)
    assert set(masks) == set(REGIONS)
    quad, sheet = _marker_polygons(scene, cam)
    # The marker's black pixels lie inside its outer black square, white ones on the printed sheet
    # (its cells or its quiet zone), each pixel's whole footprint (half a pixel around its centre).
    assert masks["marker_black"].sum() > 150 and (_signed_px(quad, masks["marker_black"]) >= 0.5).all()
    assert masks["marker_white"].sum() > 60 and (_signed_px(sheet, masks["marker_white"]) >= 0.5).all()
    # Lit floor: off the sheet by at least half a pixel; the mirror-view window: in the mirror's pixels.
    assert masks["lit_floor"].sum() > 10_000
    far = masks["lit_floor"].copy()
    x0, y0 = np.floor(sheet.min(axis=0)).astype(int) - 3
    x1, y1 = np.ceil(sheet.max(axis=0)).astype(int) + 3
    near = np.zeros_like(far)
    near[y0:y1, x0:x1] = far[y0:y1, x0:x1]  # only the pixels close to the sheet need the test
    assert (_signed_px(sheet, near) <= -0.5).all()
    geom = mirror_model(scene).geometry(camera_mount(scene))
    mirror = geom.mirror_mask(cam)
    assert masks["mirror_view"].sum() > 3_000 and mirror[masks["mirror_view"]].all()
    assert not mirror[masks["lit_floor"]].any()  # at 3 m the marker's floor is in the forward view
    # no pixel in two regions
    stack = np.stack([masks[k] for k in REGIONS])
    assert stack.sum(axis=0).max() == 1


def test_shadowed_floor_is_not_lit():
    """A board over the marker's surroundings removes the floor it shadows from the lit floor."""
    base = load_scene(ROOM, SMALL)
    board = {"kind": "box", "position_m": [0.0, 0.5, 0.6], "size_m": [0.8, 0.6, 0.02], "color": [0.5, 0.5, 0.5]}
    d = base.to_dict()
    d["distractors"] = d["distractors"] + [board]
    from mirrorbench.config.scene import scene_from_dict

    shaded = scene_from_dict(d, str(ROOM))
    a, b = region_masks(base)["lit_floor"], region_masks(shaded)["lit_floor"]
    assert b.sum() < 0.9 * a.sum() and not (b & ~a).any()


def test_bounding_box():
    m = np.zeros((10, 20), bool)
    m[3:5, 7:12] = True
    assert bounding_box(m, pad=0) == (7, 3, 5, 2)
    assert bounding_box(m, pad=1) == (6, 2, 7, 4)
    assert bounding_box(np.zeros((4, 4), bool)) is None


def test_bad_arguments():
    scene = load_scene(ROOM, SMALL)
    with pytest.raises(InputError, match="seeds"):
        noise_budget(scene, seeds=(1,))
    with pytest.raises(InputError, match="seeds"):
        noise_budget(scene, seeds=(3, 3))
    with pytest.raises(InputError, match="reference_spp"):
        noise_budget(scene, reference_spp=0)


@pytest.mark.render
def test_noise_budget_table_and_its_numbers():
    from mirrorbench.render.renderer import Renderer
    from mirrorbench.sensor.isp import SensorPipeline

    scene = load_scene(ROOM, SMALL)
    with Renderer(scene) as r:
        df4 = noise_budget(scene, spp=4, seeds=(1, 2, 3), renderer=r)
        df = noise_budget(scene, spp=64, seeds=(1, 2, 3), reference_spp=256, renderer=r)
        masks = region_masks(scene, r.camera)
        mean_img = np.mean([r.render(scene.T_world_body(), spp=64, seed=s) for s in (1, 2, 3)], axis=0)
    assert list(df.columns) == list(COLUMNS) and list(df["region"]) == list(REGIONS)
    assert (df["n_pixels"] > 0).all()
    assert df.attrs["spp"] == 64 and df.attrs["reference_spp"] == 256
    # Render noise falls with spp: 16x the samples at least 3x less noise (1/sqrt(16) = 1/4).
    ratio = df.set_index("region")["render_noise_rel"] / df4.set_index("region")["render_noise_rel"]
    assert (ratio < 1 / 3).all(), ratio
    # The mean agrees with the 256-spp reference.
    assert (df["mean_diff_rel"].abs() < 0.01).all() and (df["mean_diff_sigma"].abs() < 5).all()
    # Sensor noise: the pipeline's own noise draws (auto exposure converged on the frame, then
    # fixed) at the region's pixels, as an independent computation.
    pipe = SensorPipeline(scene.sensor, camera=r.camera, seed=0)
    pipe.expose(mean_img.astype(np.float32), 0)  # converge the AE on this frame
    k_e = pipe.last_info["e_per_unit"]
    draws = np.stack([pipe.expose(mean_img.astype(np.float32), i + 1) - scene.sensor.black_level_dn
                      for i in range(24)])
    for name in ("lit_floor", "marker_white"):
        m = masks[name]
        sd = draws[:, m].std(axis=0, ddof=1)
        mu = draws[:, m].mean(axis=0)
        measured = np.sqrt(np.mean(sd**2)) / np.mean(mu)
        row = df.set_index("region").loc[name]
        assert measured == pytest.approx(row["sensor_total_noise_rel"], rel=0.1), name
        assert row["sensor_shot_noise_rel"] == pytest.approx(1 / np.sqrt(k_e * mean_img[m].mean()), rel=0.1)
