"""Scene configs: validation errors name file, field, value and range; poses are consistent."""

from pathlib import Path

import numpy as np
import pytest

from mirrorbench.config import load_scene, scene_from_dict
from mirrorbench.errors import ConfigError
from mirrorbench.transforms import apply_T, inv_T
from mirrorbench.optics import camera_mount

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name", ["table1_indoor", "outdoor"])
def test_shipped_scenes_load(name):
    s = load_scene(ROOT / "scenes" / f"{name}.toml")
    assert s.name == name


def test_table1_rig_geometry():
    s = load_scene(ROOT / "scenes" / "table1_indoor.toml", ["rig.distance_m=3.0"])
    T_world_cam = s.T_world_body() @ camera_mount(s).T_body_cam
    lens = T_world_cam[:3, 3]
    marker = s.T_world_marker()[:3, 3]
    assert lens[2] == pytest.approx(1.5)
    assert np.hypot(*(lens - marker)[:2]) == pytest.approx(3.0)
    # The optical axis points forward and 10 deg down.
    axis = T_world_cam[:3, 2]
    assert np.degrees(np.arcsin(-axis[2])) == pytest.approx(10.0)
    # Flat marker: its normal is world up; its printed top points away from the drone.
    Twm = s.T_world_marker()
    assert np.allclose(Twm[:3, 2], [0, 0, 1]) and np.allclose(Twm[:3, 1], [1, 0, 0])


@pytest.mark.parametrize("override,field", [
    ("rig.height_m=-1", "rig.height_m"),
    ("mirror.surface='silver'", "mirror.surface"),
    ("marker.outer_id=99", "marker.outer_id"),
    ("rig.heigth_m=1", "rig.heigth_m"),
    ("render.spp=0", "render.spp"),
])
def test_bad_fields_are_named(override, field):
    with pytest.raises(ConfigError) as e:
        load_scene(ROOT / "scenes" / "table1_indoor.toml", [override])
    assert field in str(e.value) and "table1_indoor.toml" in str(e.value)


def test_bad_file_and_syntax(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load_scene(tmp_path / "nope.toml")
    p = tmp_path / "broken.toml"
    p.write_text("[rig\nheight_m = 1")
    with pytest.raises(ConfigError, match="syntax"):
        load_scene(p)


def test_overrides_roundtrip():
    s = scene_from_dict({})
    s2 = s.with_overrides(["rig.height_m=2.5", "lighting.panels.0.radiance=10"])
    assert s2.rig.height_m == 2.5 and s2.lighting.panels[0].radiance == 10.0


@pytest.mark.parametrize("override", ["mount.lens_position_m=[1.0, 0.0]", "marker.position_m=[0, 0, 500]",
                                      "floor.color=['a', 0, 0]"])
def test_list_fields_are_validated(override):
    with pytest.raises(ConfigError):
        load_scene(ROOT / "scenes" / "table1_indoor.toml", [override])


def test_upright_marker_faces_the_drone_with_its_top_up():
    s = load_scene(ROOT / "scenes" / "table1_indoor.toml", ["marker.tilt_deg=90", "rig.distance_m=3"])
    R = s.T_world_marker()[:3, :3]
    assert np.allclose(R[:, 2], [-1, 0, 0])  # face normal toward the drone (at -x)
    assert np.allclose(R[:, 1], [0, 0, 1])   # printed top up
    assert np.isclose(np.linalg.det(R), 1.0)
    # Independent check: the drone's lens sees the marker's front face.
    lens = (s.T_world_body() @ camera_mount(s).T_body_cam)[:3, 3]
    assert (lens - s.T_world_marker()[:3, 3]) @ R[:, 2] > 0


def test_schema_list_of_int_fields_hold_ints_and_name_the_bad_item():
    from dataclasses import dataclass

    from mirrorbench.config.schema import build, spec

    @dataclass(frozen=True)
    class Study:
        seeds: list[int] = spec([0], lo=0, hi=10)
        weights: list = spec([0.5], lo=0.0, hi=1.0)

    # TOML writes 3.0 for 3 in some files: an integral float is the integer, kept as int
    s = build(Study, {"seeds": [1, 3.0], "weights": [1]}, "study.toml")
    assert s.seeds == [1, 3] and all(type(v) is int for v in s.seeds)
    assert s.weights == [1.0] and type(s.weights[0]) is float
    with pytest.raises(ConfigError, match=r"study\.toml.*seeds\[1\]"):
        build(Study, {"seeds": [1, 2.5]}, "study.toml")
    with pytest.raises(ConfigError, match=r"seeds\[0\]"):
        build(Study, {"seeds": [True]}, "study.toml")
    with pytest.raises(ConfigError, match=r"seeds\[0\]"):
        build(Study, {"seeds": [11]}, "study.toml")


def test_old_mount_pitch_name_is_refused_with_the_new_one(tmp_path):
    p = tmp_path / "old.toml"
    p.write_text((ROOT / "scenes" / "table1_indoor.toml").read_text().replace("tilt_down_deg = 10.0", "pitch_deg = 10.0"))
    with pytest.raises(ConfigError) as e:
        load_scene(p)
    msg = str(e.value)
    assert str(p) in msg and "mount.pitch_deg" in msg and "mount.tilt_down_deg" in msg


def test_old_evaluate_name_is_refused_with_the_new_one(tmp_path):
    from mirrorbench.bench.experiment import load_experiment

    src = (ROOT / "experiments" / "calibration_mismatch.toml").read_text()
    assert "mount_tilt_down_deg = 0.5" in src
    p = tmp_path / "old.toml"
    p.write_text(src.replace("mount_tilt_down_deg = 0.5", "mount_pitch_deg = 0.5").replace(
        'scene = "../scenes/', f'scene = "{ROOT}/scenes/'))
    with pytest.raises(ConfigError, match=r"evaluate\.mount_pitch_deg.*evaluate\.mount_tilt_down_deg"):
        load_experiment(p)


def test_run_info_written_before_the_rename_is_upgraded():
    from mirrorbench.bench.results import upgrade_run_info
    from mirrorbench.config.schema import to_dict

    scene = load_scene(ROOT / "scenes" / "table1_indoor.toml", ["mount.tilt_down_deg=12.5"])
    old = to_dict(scene)
    old["mount"]["pitch_deg"] = old["mount"].pop("tilt_down_deg")  # what an earlier version wrote
    old.pop("source", None)
    info = upgrade_run_info({"scene": old, "experiment": {"name": "x", "evaluate": {"mount_pitch_deg": 0.5}}})
    assert info["scene"]["mount"]["tilt_down_deg"] == 12.5 and "pitch_deg" not in info["scene"]["mount"]
    assert info["experiment"]["evaluate"] == {"mount_tilt_down_deg": 0.5}
    assert old["mount"]["pitch_deg"] == 12.5  # the caller's dict is left as it was
    assert np.allclose(scene_from_dict(info["scene"]).T_body_cam(), scene.T_body_cam())
    # the body pitch of the rig keeps its name: it is a different angle (nose up)
    assert info["scene"]["rig"]["pitch_deg"] == scene.rig.pitch_deg


def _drop_none(d):
    return {k: _drop_none(v) if isinstance(v, dict) else v for k, v in d.items() if v is not None}


def test_files_mirrorbench_wrote_before_the_rename_still_read(tmp_path):
    # a dataset manifest and a flight folder's scene.toml written with mount.pitch_deg
    import json

    import tomli_w

    from mirrorbench.config.schema import read_toml, to_dict
    from mirrorbench.config.scene import stored_scene
    from mirrorbench.optics import CameraModel, mirror_model
    from mirrorbench.pose.commands import rig_from_manifest

    scene = load_scene(ROOT / "scenes" / "table1_indoor.toml", ["mount.tilt_down_deg=13.0"])
    old = to_dict(scene)
    old.pop("source", None)
    old["mount"]["pitch_deg"] = old["mount"].pop("tilt_down_deg")
    (tmp_path / "scene.toml").write_bytes(tomli_w.dumps(_drop_none(old)).encode())  # TOML has no null
    back = stored_scene(read_toml(tmp_path / "scene.toml"), str(tmp_path / "scene.toml"))
    assert back.mount.tilt_down_deg == 13.0 and np.allclose(back.T_body_cam(), scene.T_body_cam())
    with pytest.raises(ConfigError, match="mount.tilt_down_deg"):  # as a user's scene file: refused
        load_scene(tmp_path / "scene.toml")

    (tmp_path / "manifest.json").write_text(json.dumps({"camera": CameraModel.tello().to_dict(), "scene": old}))
    rig = rig_from_manifest(tmp_path)
    want = mirror_model(scene).geometry(camera_mount(scene))
    assert np.allclose(rig["geometry"].normal_cam, want.normal_cam, atol=0)
