"""The dataset on disk: layout, determinism, resume, atomicity, reader errors, and the CLI."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from mirrorbench import cli
from mirrorbench.config.scene import load_scene
from mirrorbench.dataset.groundtruth import frame_ground_truth
from mirrorbench.dataset.reader import load_dataset, verify_dataset
from mirrorbench.dataset.writer import default_frame_poses, linear_to_srgb8, render_dataset
from mirrorbench.errors import InputError, MirrorbenchError
from mirrorbench.optics import camera_model, camera_mount, mirror_model

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes" / "table1_indoor.toml"
TINY = ["camera.scale=0.1", "rig.distance_m=1.0"]


class FakeRenderer:
    """Stands in for Renderer in the file-layout tests: a deterministic image from (pose, seed)."""

    variant = "fake"

    def __init__(self, scene, fail_at=None):
        self.camera = camera_model(scene)
        self.calls = []
        self.fail_at = fail_at

    def render(self, T_world_body, T_world_marker=None, spp=None, seed=0):
        if self.fail_at is not None and len(self.calls) == self.fail_at:
            raise KeyboardInterrupt("simulated kill")
        self.calls.append(seed)
        h = int(abs(np.asarray(T_world_body)).sum() * 1e6) % 2**32
        rng = np.random.default_rng([seed, h, int(spp)])
        return rng.random((self.camera.height, self.camera.width, 3), dtype=np.float32)


@pytest.fixture
def scene():
    return load_scene(SCENE, TINY + ["motion.jitter_position_m=0.01", "motion.jitter_angle_deg=0.5"])


def files(d):
    return sorted(str(p.relative_to(d)) for p in Path(d).rglob("*") if p.is_file())


def image_mtimes(d):
    return {f: (Path(d) / f).stat().st_mtime_ns for f in files(d) if f.startswith("images/")}


def test_layout_manifest_and_table(scene, tmp_path):
    out = render_dataset(scene, tmp_path / "ds", frames=3, spp=2, seed=5, progress=False,
                         renderer=FakeRenderer(scene))
    man, df = load_dataset(out, verify=True)
    assert len(df) == 3 * 2 * 2
    assert set(df.columns) >= {"frame", "image", "marker", "view", "in_view", "corners_px", "T_cam_marker",
                               "T_world_body", "T_vcam_marker", "edge_margin_px", "side_px", "distance_m"}
    assert df.corners_px.iloc[0].shape == (4, 2) and df.T_cam_marker.iloc[0].shape == (4, 4)
    assert df.corner_visible.iloc[0].dtype == bool
    cam = camera_model(scene)
    assert np.allclose(man["camera"]["K"], cam.K) and man["camera"]["width"] == cam.width
    assert len(man["camera"]["dist"]) == 5
    g = mirror_model(scene).geometry(camera_mount(scene))
    assert np.allclose(man["mirror_plane_cam"]["normal"], g.normal_cam)
    assert man["mirror_plane_cam"]["offset_m"] == pytest.approx(g.offset_m)
    assert np.allclose(man["T_body_cam"], camera_mount(scene).T_body_cam)
    assert man["markers"]["outer"] == {"name": "outer", "id": 35, "side_m": 0.25}
    assert man["markers"]["inner"]["id"] == 18
    assert man["seed"] == 5 and man["spp"] == 2 and man["status"] == "complete"
    assert set(man["versions"]) >= {"mirrorbench", "mitsuba", "drjit", "opencv", "numpy"}
    assert set(man["hashes"]["images"]) == set(df.image)
    # the table's rows are the analytic GT of the recorded poses
    for f, grp in df.groupby("frame"):
        T_wb = grp.T_world_body.iloc[0]
        ref = frame_ground_truth(scene, T_wb, grp.T_world_marker.iloc[0])
        for r in ref:
            row = grp[(grp.marker == r["marker"]) & (grp.view == r["view"])].iloc[0]
            assert np.array_equal(row.corners_px, r["corners_px"], equal_nan=True)
            assert row.in_view == r["in_view"]
    # images are the sRGB encoding of the renderer's output
    rgb = FakeRenderer(scene).render(man_pose(df, 1), None, 2, seed=seed_of(out, 1))
    img = cv2.cvtColor(cv2.imread(str(out / "images/000001.png")), cv2.COLOR_BGR2RGB)
    assert np.array_equal(img, linear_to_srgb8(rgb))


def man_pose(df, f):
    return df[df.frame == f].T_world_body.iloc[0]


def seed_of(out, f):
    from mirrorbench.dataset.writer import _render_seed

    return _render_seed(json.loads((out / "manifest.json").read_text())["seed"], f)


def test_srgb_encoding_known_values():
    # IEC 61966-2-1: linear 0.0031308 -> 0.04045; 0.5 -> 0.7354; 0.18 -> 0.4614
    x = np.array([0.0, 0.0031308, 0.18, 0.5, 1.0, 2.0, -1.0], dtype=np.float32)
    exp = np.rint(np.array([0.0, 0.04045, 0.46135, 0.73536, 1.0, 1.0, 0.0]) * 255)
    assert np.array_equal(linear_to_srgb8(x), exp.astype(np.uint8))


def test_fast_srgb_equals_the_formula():
    from mirrorbench.dataset.writer import srgb8_exact

    rng = np.random.default_rng(1)
    x = np.concatenate([rng.random(200_000, dtype=np.float32) ** 4, rng.random(200_000, dtype=np.float32) * 1.2 - 0.1,
                        np.linspace(0, 0.01, 100_001, dtype=np.float32), [np.nan, np.inf, -np.inf]]).astype(np.float32)
    assert np.array_equal(linear_to_srgb8(x), srgb8_exact(x))


def test_poses_reproducible_and_jittered(scene):
    a = default_frame_poses(scene, 4, seed=3)
    b = default_frame_poses(scene, 6, seed=3)
    c = default_frame_poses(scene, 4, seed=4)
    assert all(np.array_equal(x[0], y[0]) for x, y in zip(a, b))  # independent of the frame count
    assert not np.array_equal(a[0][0], c[0][0])
    dp = np.array([p[0][:3, 3] - scene.T_world_body()[:3, 3] for p in default_frame_poses(scene, 200, 1)])
    assert 0.007 < dp.std() < 0.013  # sigma 1 cm per axis
    R = a[1][0][:3, :3]
    assert np.allclose(R.T @ R, np.eye(3))


def test_same_config_same_files(scene, tmp_path):
    for name in ("a", "b"):
        render_dataset(scene, tmp_path / name, frames=2, spp=1, progress=False, renderer=FakeRenderer(scene))
    for f in files(tmp_path / "a"):
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f
    render_dataset(scene, tmp_path / "c", frames=2, spp=1, seed=9, progress=False, renderer=FakeRenderer(scene))
    assert (tmp_path / "a/ground_truth.parquet").read_bytes() != (tmp_path / "c/ground_truth.parquet").read_bytes()


def test_resume_skips_complete_frames(scene, tmp_path):
    d = tmp_path / "ds"
    render_dataset(scene, d, frames=4, spp=1, progress=False, renderer=FakeRenderer(scene))
    ref = {f: (d / f).read_bytes() for f in files(d)}
    r = FakeRenderer(scene)
    render_dataset(scene, d, frames=4, spp=1, progress=False, renderer=r)
    assert r.calls == []  # everything was there
    (d / "images/000001.png").unlink()  # a missing image
    with open(d / "images/000002.png", "r+b") as fh:  # a truncated image
        fh.truncate(100)
    (d / "gt/000003.json").unlink()  # a frame whose shard never got written
    r = FakeRenderer(scene)
    render_dataset(scene, d, frames=4, spp=1, progress=False, renderer=r)
    assert len(r.calls) == 3
    assert {f: (d / f).read_bytes() for f in files(d)} == ref
    # more frames later extend the same dataset
    r = FakeRenderer(scene)
    render_dataset(scene, d, frames=6, spp=1, progress=False, renderer=r)
    assert len(r.calls) == 2
    assert load_dataset(d)[1].frame.nunique() == 6


def test_interrupted_run_leaves_whole_frames_and_resumes(scene, tmp_path):
    d = tmp_path / "ds"
    with pytest.raises(KeyboardInterrupt):
        render_dataset(scene, d, frames=5, spp=1, progress=False, renderer=FakeRenderer(scene, fail_at=2))
    assert files(d / "images") == ["000000.png", "000001.png"]
    assert files(d / "gt") == ["000000.json", "000001.json"]
    assert not (d / "ground_truth.parquet").exists()
    with pytest.raises(InputError, match="incomplete"):
        load_dataset(d)
    _, part = load_dataset(d, allow_incomplete=True)
    assert sorted(part.frame.unique()) == [0, 1]
    r = FakeRenderer(scene)
    render_dataset(scene, d, frames=5, spp=1, progress=False, renderer=r)
    assert len(r.calls) == 3
    man, df = load_dataset(d, verify=True)
    render_dataset(scene, tmp_path / "ref", frames=5, spp=1, progress=False, renderer=FakeRenderer(scene))
    assert (d / "ground_truth.parquet").read_bytes() == (tmp_path / "ref/ground_truth.parquet").read_bytes()


KILL_SCRIPT = textwrap.dedent("""
    import sys, time
    import numpy as np
    sys.path.insert(0, {root!r}); sys.path.insert(0, {tests!r})
    from mirrorbench.config.scene import load_scene
    from mirrorbench.dataset.writer import render_dataset
    from test_dataset import FakeRenderer, TINY
    class Slow(FakeRenderer):
        def render(self, *a, **k):
            img = super().render(*a, **k)
            if len(self.calls) > 2:
                time.sleep(1.0)  # let the writer thread finish frame 1
                print("READY", flush=True)
                time.sleep(60)
            return img
    s = load_scene({scene!r}, TINY)
    render_dataset(s, sys.argv[1], frames=6, spp=1, progress=False, renderer=Slow(s))
""")


def test_sigkill_leaves_no_half_frame(tmp_path):
    d = tmp_path / "ds"
    script = tmp_path / "kill.py"
    script.write_text(KILL_SCRIPT.format(root=str(ROOT), tests=str(ROOT / "tests"), scene=str(SCENE)))
    p = subprocess.Popen([sys.executable, str(script), str(d)], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "READY"
        p.send_signal(signal.SIGKILL)
        p.wait(10)
    finally:
        if p.poll() is None:
            p.kill()
    # a temporary file from the killed writer would be harmless; real names are only whole frames
    assert files(d / "images") == ["000000.png", "000001.png"]
    for f in files(d / "images"):
        assert cv2.imread(str(d / "images" / f)) is not None
    s = load_scene(SCENE, TINY)
    r = FakeRenderer(s)
    (d / "images" / "000002.png.tmp-999").write_bytes(b"half")  # a stale temporary
    render_dataset(s, d, frames=6, spp=1, progress=False, renderer=r)
    assert len(r.calls) == 4
    assert not [f for f in files(d) if ".tmp-" in f]
    assert verify_dataset(d) == []


def test_other_config_is_refused_unless_overwrite(scene, tmp_path):
    d = tmp_path / "ds"
    render_dataset(scene, d, frames=1, spp=1, progress=False, renderer=FakeRenderer(scene))
    other = scene.with_overrides({"rig.distance_m": 1.1})
    before = {f: (d / f).read_bytes() for f in files(d)}
    with pytest.raises(MirrorbenchError, match="different config.*--overwrite"):
        render_dataset(other, d, frames=1, spp=1, progress=False, renderer=FakeRenderer(other))
    with pytest.raises(MirrorbenchError, match="different config"):
        render_dataset(scene, d, frames=1, spp=3, progress=False, renderer=FakeRenderer(scene))
    assert {f: (d / f).read_bytes() for f in files(d)} == before
    render_dataset(other, d, frames=1, spp=1, progress=False, renderer=FakeRenderer(other), overwrite=True)
    _, df = load_dataset(d)
    assert np.allclose(df.T_world_body.iloc[0], other.T_world_body(), atol=0.05)  # jittered
    assert not np.allclose(df.T_world_body.iloc[0], scene.T_world_body(), atol=0.05)


def test_explicit_frame_poses_and_postprocess(scene, tmp_path):
    poses = [(scene.with_overrides({"rig.distance_m": x}).T_world_body(), scene.T_world_marker()) for x in (1.0, 3.0)]
    gray = lambda rgb, i: np.full(rgb.shape[:2], 10 * (i + 1), np.uint8)
    d = render_dataset(scene, tmp_path / "ds", frame_poses=poses, progress=False, postprocess=gray,
                       renderer=FakeRenderer(scene))
    man, df = load_dataset(d)
    assert man["frames"] == 2
    assert np.array_equal(df[df.frame == 1].T_world_body.iloc[0], poses[1][0])
    assert df[(df.frame == 0) & (df.marker == "outer") & (df.view == "mirror")].in_view.item()
    assert df[(df.frame == 1) & (df.marker == "outer") & (df.view == "forward")].in_view.item()
    img = cv2.imread(str(d / "images/000001.png"), cv2.IMREAD_UNCHANGED)
    assert img.ndim == 2 and (img == 20).all()


def test_reader_errors(scene, tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_dataset(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="manifest.json missing"):
        load_dataset(tmp_path / "empty")
    d = render_dataset(scene, tmp_path / "ds", frames=1, spp=1, progress=False, renderer=FakeRenderer(scene))
    table = d / "ground_truth.parquet"
    good = table.read_bytes()
    table.write_bytes(good[: len(good) // 2])
    with pytest.raises(InputError, match="corrupt ground-truth table"):
        load_dataset(d)
    table.write_bytes(good)
    (d / "images/000000.png").write_bytes(b"x")
    assert verify_dataset(d) == ["images/000000.png"]
    with pytest.raises(InputError, match="do not match"):
        load_dataset(d, verify=True)
    (d / "manifest.json").write_text("{broken")
    with pytest.raises(InputError, match="corrupt manifest"):
        load_dataset(d)


def test_bad_arguments_write_nothing(scene, tmp_path):
    for kw in ({"frames": 0}, {"spp": -1}, {"seed": "x"}):
        with pytest.raises(MirrorbenchError):
            render_dataset(scene, tmp_path / "ds", progress=False, renderer=FakeRenderer(scene), **kw)
    assert not (tmp_path / "ds").exists()
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(MirrorbenchError, match="not a directory"):
        render_dataset(scene, blocker / "sub", frames=1, progress=False, renderer=FakeRenderer(scene))


# ------------------------------------------------------------------------------------ CLI
def run_cli(argv, capsys):
    rc = cli.main(argv)
    err = capsys.readouterr().err.strip()
    return rc, err


@pytest.mark.parametrize("argv,msg", [
    (["render", "scenes/missing.toml"], "missing.toml"),
    (["render", str(SCENE), "--set", "rig.height_m=-1"], "rig.height_m"),
    (["render", str(SCENE), "--set", "rig.nope=1"], "rig.nope"),
    (["render", str(SCENE), "--frames", "0"], "render.frames"),
    (["render", str(SCENE), "--set", "camera.calibration=nothere.yaml"], "camera.calibration"),
])
def test_cli_bad_input_one_line_no_output(argv, msg, tmp_path, capsys):
    out = tmp_path / "out"
    rc, err = run_cli(argv + ["--out", str(out), "--no-progress"], capsys)
    assert rc != 0
    assert len(err.splitlines()) == 1 and msg in err and err.startswith("mirrorbench render: error:")
    assert not out.exists()


def test_cli_unwritable_output(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    rc, err = run_cli(["render", str(SCENE), "--out", str(blocker / "a" / "b"), "--set", "camera.scale=0.1"], capsys)
    assert rc != 0 and len(err.splitlines()) == 1 and "not a directory" in err
    assert files(tmp_path) == ["file"]
    ro = Path("/proc/mirrorbench-test-out")  # a place nobody (not even root) can create
    rc, err = run_cli(["render", str(SCENE), "--out", str(ro), "--set", "camera.scale=0.1"], capsys)
    assert rc != 0 and len(err.splitlines()) == 1 and "not writable" in err


@pytest.fixture(scope="module")
def tiny_renderer():
    from mirrorbench.render.renderer import Renderer

    s = load_scene(SCENE, TINY + ["render.spp=2", "render.frames=2"])
    r = Renderer(s)
    yield s, r
    r.close()


@pytest.mark.render
def test_real_render_is_deterministic_and_resumes(tiny_renderer, tmp_path):
    """Real (tiny) Mitsuba renders written twice with the same config + seed: identical images
    and ground truth; a rerun resumes (renders nothing, rewrites nothing)."""
    s, r = tiny_renderer
    a, b = tmp_path / "a", tmp_path / "b"
    render_dataset(s, a, progress=False, renderer=r)
    render_dataset(s, b, progress=False, renderer=r)
    ma, da = load_dataset(a, verify=True)
    mb, db = load_dataset(b, verify=True)
    assert ma["hashes"] == mb["hashes"]
    img = cv2.imread(str(a / "images/000000.png"))
    assert img.shape == (72, 96, 3) and img.std() > 1
    assert ma["variant"] == r.variant
    mtime = image_mtimes(a)
    frames_before = r.stats["frames"]
    render_dataset(s, a, progress=False, renderer=r)
    assert r.stats["frames"] == frames_before
    assert image_mtimes(a) == mtime and len(mtime) == 2
    # a different seed gives different images but the same ground truth (poses have no jitter)
    render_dataset(s, tmp_path / "c", seed=1, progress=False, renderer=r)
    mc, dc = load_dataset(tmp_path / "c")
    assert mc["hashes"]["images"] != ma["hashes"]["images"]
    assert all(np.array_equal(x, y, equal_nan=True) for x, y in zip(dc.corners_px, da.corners_px))


@pytest.mark.render
def test_cli_renders_a_dataset(tmp_path, capsys):
    out = tmp_path / "a"
    args = ["--frames", "2", "--spp", "2", "--set", "camera.scale=0.1", "--set", "rig.distance_m=1.0",
            "--no-progress", "--exr"]
    assert cli.main(["render", str(SCENE), "--out", str(out), *args]) == 0
    assert "wrote 2 frame(s)" in capsys.readouterr().out
    man, df = load_dataset(out, verify=True)
    assert man["exr"] and sorted(df.exr.unique()) == ["images/000000.exr", "images/000001.exr"]
    png = cv2.imread(str(out / "images/000000.png"))
    assert png.shape == (72, 96, 3)
    # the same command again resumes: nothing rendered, nothing rewritten
    mtime = image_mtimes(out)
    assert len(mtime) == 4
    assert cli.main(["render", str(SCENE), "--out", str(out), *args]) == 0
    assert image_mtimes(out) == mtime
    # a different config in the same DIR is refused with one line, and nothing changes
    rc, err = run_cli(["render", str(SCENE), "--out", str(out), *args, "--set", "rig.height_m=1.4"], capsys)
    assert rc != 0 and "different config" in err and len(err.splitlines()) == 1
    assert image_mtimes(out) == mtime
