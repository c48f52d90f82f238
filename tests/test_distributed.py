"""Datasets rendered on Dask: byte-identical to one process for any worker count, on a local
cluster (``--workers 2``) or one started outside the command (``--scheduler``); a killed worker
or a killed client loses and duplicates nothing; a failing frame is listed while the rest goes
on; mismatched workers are refused. Tiny frames; every process a test starts is ended by it."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mirrorbench.config.scene import load_scene
from mirrorbench.dataset.reader import load_dataset, verify_dataset
from mirrorbench.atomic_io import temporary_name
from mirrorbench.dataset.writer import default_frame_poses, render_dataset

pytestmark = pytest.mark.render

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes" / "table1_indoor.toml"
PY = sys.executable
DASK = str(Path(sys.executable).with_name("dask"))
# The command (frames 6, spp 4, seed 9) at a tiny resolution.
RENDER = ["render", str(SCENE), "--frames", "6", "--spp", "4", "--seed", "9", "--set", "camera.scale=0.1",
          "--no-progress"]


def cli(*args, check=True, cwd=ROOT, **kw):
    env = dict(os.environ, PYTHONPATH=str(ROOT))  # `-m mirrorbench.cli` from any folder
    out = subprocess.run([PY, "-m", "mirrorbench.cli", *args], cwd=cwd, capture_output=True, text=True,
                         timeout=240, env=env, **kw)
    if check and out.returncode:
        raise AssertionError(f"mirrorbench {' '.join(args)} -> exit {out.returncode}\n{out.stderr[-3000:]}")
    return out


def files(d):
    """{relative path: bytes} of a dataset (everything the writer leaves)."""
    d = Path(d)
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def assert_same_dataset(a, b):
    fa, fb = files(a), files(b)
    assert sorted(fa) == sorted(fb)
    for k in fa:
        assert fa[k] == fb[k], k
    assert verify_dataset(a) == [] and verify_dataset(b) == []


def main_here(*args):
    """The CLI in this process (no interpreter start-up: the baselines of the comparisons)."""
    from mirrorbench.cli import main

    assert main(list(args)) == 0


def _kill_group(p: subprocess.Popen):
    try:
        os.killpg(p.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    p.wait(10)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The in-process dataset (today's path, no Dask) every distributed run must reproduce."""
    d = tmp_path_factory.mktemp("ref") / "ds"
    main_here(*RENDER, "--out", str(d), "--workers", "1")
    return d


def start_scheduler(tmp, procs: list) -> str:
    """A Dask scheduler on loopback (appended to ``procs``); returns its address."""
    sched_file = tmp / "scheduler.json"
    procs.append(subprocess.Popen([DASK, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                   "--scheduler-file", str(sched_file)], cwd=tmp, start_new_session=True,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
    for _ in range(300):
        if sched_file.is_file() and sched_file.stat().st_size:
            break
        time.sleep(0.1)
    return json.loads(sched_file.read_text())["address"]


def start_worker(address, tmp, procs: list, *extra, env=None) -> None:
    """A one-thread Dask worker on loopback (appended to ``procs``)."""
    procs.append(subprocess.Popen([DASK, "worker", address, "--nthreads", "1", "--host", "127.0.0.1",
                                   "--no-dashboard", *extra], cwd=tmp, env=env, start_new_session=True,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A scheduler and two workers on loopback, started outside any mirrorbench command."""
    tmp = tmp_path_factory.mktemp("cluster")
    procs = []
    try:
        address = start_scheduler(tmp, procs)
        assert address.startswith("tcp://127.0.0.1:")
        for i in range(2):
            start_worker(address, tmp, procs, "--name", f"w{i}", "--memory-limit", "0")
        from distributed import Client

        with Client(address, timeout=30) as c:
            c.wait_for_workers(2, timeout=60)
        yield address
    finally:
        for p in reversed(procs):
            _kill_group(p)


def worker_pids(address):
    from distributed import Client

    with Client(address, timeout=30) as c:
        return c.run(os.getpid)


def test_temporaries_are_collision_free(tmp_path):
    names = {temporary_name(tmp_path / "000001.png").name for _ in range(1000)}
    assert len(names) == 1000
    for n in names:
        stem, _, tag = n.partition(".tmp-")
        assert stem == "000001.png" and len(tag) == 32 and int(tag, 16) >= 0


def test_workers_1_never_imports_dask(tmp_path):
    code = ("import sys; from mirrorbench.cli import main; "
            f"rc = main({[*RENDER, '--out', str(tmp_path / 'ds'), '--workers', '1']!r}); "
            "print(rc, sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))")
    out = subprocess.run([PY, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True, timeout=120)
    assert out.stdout.strip().splitlines()[-1] == "0 []"


def test_local_cluster_matches_one_process(reference, tmp_path):
    out = cli(*RENDER, "--out", str(tmp_path / "w2"), "--workers", "2")
    assert "2 worker(s), 6 rendered, 0 resumed" in out.stdout
    assert_same_dataset(reference, tmp_path / "w2")


def test_external_scheduler_matches_one_process(reference, cluster, tmp_path):
    # a relative --out: the workers run in another folder and must still write here
    out = cli(*RENDER, "--out", "ext", "--scheduler", cluster, cwd=tmp_path)
    assert "2 worker(s), 6 rendered" in out.stdout
    assert_same_dataset(reference, tmp_path / "ext")
    # rerunning resumes everything: no frame rendered twice, nothing rewritten
    before = {p: p.stat().st_mtime_ns for p in (tmp_path / "ext" / "images").iterdir()}
    out = cli(*RENDER, "--out", "ext", "--scheduler", cluster, cwd=tmp_path)
    assert "0 rendered, 6 resumed" in out.stdout
    assert {p: p.stat().st_mtime_ns for p in (tmp_path / "ext" / "images").iterdir()} == before


def test_killed_worker_loses_and_duplicates_nothing(cluster, tmp_path):
    args = ["render", str(SCENE), "--frames", "16", "--spp", "4", "--seed", "3", "--set", "camera.scale=0.15",
            "--no-progress"]
    ref = tmp_path / "ref"
    main_here(*args, "--out", str(ref))
    d = tmp_path / "killed"
    p = subprocess.Popen([PY, "-m", "mirrorbench.cli", *args, "--out", str(d), "--scheduler", cluster], cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        t0 = time.time()
        while len(list((d / "gt").glob("*.json"))) < 3 and time.time() - t0 < 120:
            time.sleep(0.02)
        victim = sorted(worker_pids(cluster).values())[0]
        os.kill(victim, signal.SIGKILL)  # its nanny restarts it; its batch is redone
        stdout, stderr = p.communicate(timeout=180)
    finally:
        if p.poll() is None:
            _kill_group(p)
    assert p.returncode == 0, stderr
    assert 3 <= len(list((d / "gt").glob("*.json")))
    retried = int(stdout.split(" retried")[0].rsplit(" ", 1)[-1])
    assert retried >= 1, stdout
    assert_same_dataset(ref, d)
    man, gt = load_dataset(d)
    assert man["status"] == "complete" and sorted(gt.frame.unique()) == list(range(16))
    assert not gt.duplicated(["frame", "marker", "view"]).any()


def test_failing_frame_is_listed_and_the_rest_is_written(cluster, tmp_path):
    from mirrorbench.dataset.distributed import FramesFailed

    s = load_scene(SCENE, ["camera.scale=0.1", "rig.distance_m=1.0"])
    poses = default_frame_poses(s, 5, seed=0)
    bad = [(T.copy(), M) for T, M in poses]
    bad[2][0][0, 3] = np.nan  # an invalid per-frame parameter: a non-finite body pose
    d = tmp_path / "ds"
    with pytest.raises(FramesFailed, match=r"4 of 5 frame\(s\) written, 1 failed") as e:
        render_dataset(s, d, frame_poses=bad, spp=2, progress=False, scheduler=cluster)
    assert list(e.value.failed[str(d)]) == [2]
    assert "T_world_body must be a finite 4x4 matrix" in e.value.failed[str(d)][2]
    assert sorted(p.name for p in (d / "images").iterdir()) == [f"{f:06d}.png" for f in (0, 1, 3, 4)]
    man = json.loads((d / "manifest.json").read_text())
    assert man["status"] == "incomplete" and [x["frame"] for x in man["failed_frames"]] == [2]
    assert not (d / "ground_truth.parquet").exists()
    # fixed, the rerun renders exactly the failed frame and matches one process
    render_dataset(s, d, frame_poses=poses, spp=2, progress=False, scheduler=cluster)
    render_dataset(s, tmp_path / "one", frame_poses=poses, spp=2, progress=False)
    assert_same_dataset(tmp_path / "one", d)


def test_killed_client_resumes_by_rerunning(reference, tmp_path):
    args = [*RENDER, "--out", str(tmp_path / "ds"), "--workers", "2"]
    args[args.index("6")] = "40"  # 40 frames (the --frames 6 of RENDER replaced)
    p = subprocess.Popen([PY, "-m", "mirrorbench.cli", *args], cwd=ROOT, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        t0 = time.time()
        while len(list((tmp_path / "ds" / "gt").glob("*.json"))) < 3 and time.time() - t0 < 120:
            time.sleep(0.01)
        os.kill(p.pid, signal.SIGKILL)  # the client only: its workers notice and exit
        p.wait(10)
    finally:
        _kill_group(p)  # and every worker it spawned (same process group)
    man = json.loads((tmp_path / "ds" / "manifest.json").read_text())
    assert man["status"] == "incomplete"
    out = cli(*args)
    resumed = int(out.stdout.split(" resumed")[0].rsplit(" ", 1)[-1])
    assert resumed >= 3 and "wrote 40 frame(s)" in out.stdout
    main_here(*args[:args.index("--out")], "--out", str(tmp_path / "one"))
    assert_same_dataset(tmp_path / "one", tmp_path / "ds")
    # the first 6 frames are those of the 6-frame reference (a frame depends on (config, seed, f))
    a, b = load_dataset(reference)[1], load_dataset(tmp_path / "ds")[1]
    assert files(reference)["images/000005.png"] == files(tmp_path / "ds")["images/000005.png"]
    cols = [c for c in a.columns if c not in ("corners_px", "corner_visible") and not c.startswith("T_")]
    pd.testing.assert_frame_equal(a[cols], b[b.frame < 6][cols].reset_index(drop=True))


def test_mismatched_worker_is_refused(tmp_path):
    """A worker on another Mitsuba variant (here scalar_rgb) would render other bits: refused."""
    procs = []
    try:
        address = start_scheduler(tmp_path, procs)
        start_worker(address, tmp_path, procs, env=dict(os.environ, MIRRORBENCH_VARIANT="scalar_rgb"))
        out = cli(*RENDER, "--out", str(tmp_path / "ds"), "--scheduler", address, check=False)
        assert out.returncode == 2
        assert "refusing workers" in out.stderr and "variant scalar_rgb (client: llvm_ad_rgb)" in out.stderr
        assert not (tmp_path / "ds").exists()
    finally:
        for p in reversed(procs):
            _kill_group(p)


TINY_RUN = f"""
name = "tiny"
scene = "{SCENE}"
report = "table1"
frames = 2
spp = 4
detectors = ["opencv+cra", "gt"]
solvers = ["rpnp"]
sweep_mode = "zip"
[scene_overrides]
camera.scale = 0.25
[sweep]
"rig.distance_m" = [0.8, 1.8]
"sensor.enabled" = [false, true]
"video.codec" = ["none", "h264"]
[analysis]
search_pitch_deg = [10.0]
search_tilt_deg = [30.0]
search_height_m = [1.5]
"""
TIMING = ("det_time_s", "det_wall_s", "proc_time_s", "proc_wall_s", "solve_time_s")


def test_run_on_a_cluster_gives_the_same_datasets_and_tables(cluster, tmp_path):
    """`mirrorbench run --scheduler`: a clean point (frame batches) and a sensor + H.264 point (one
    sequence task) give the datasets and the tables of one process (timings aside)."""
    (tmp_path / "tiny.toml").write_text(TINY_RUN)
    base = ["run", str(tmp_path / "tiny.toml"), "--no-progress"]
    main_here(*base, "--out", str(tmp_path / "o1"), "--cache", str(tmp_path / "c1"))
    main_here(*base, "--out", str(tmp_path / "o2"), "--cache", str(tmp_path / "c2"), "--scheduler", cluster)
    from mirrorbench.bench.runner import FRAME_STORE_DIR

    # the datasets (the local run also keeps its linear renders in the frame store)
    c1, c2 = ([p for p in sorted((tmp_path / c).iterdir()) if p.name != FRAME_STORE_DIR] for c in ("c1", "c2"))
    assert [p.name for p in c1] == [p.name for p in c2] and len(c1) == 2
    for a, b in zip(c1, c2):
        assert_same_dataset(a, b)
    for name in ("frames", "detections", "poses"):
        a = pd.read_parquet(tmp_path / "o1" / f"{name}.parquet")
        b = pd.read_parquet(tmp_path / "o2" / f"{name}.parquet")
        keep = [c for c in a.columns if c not in TIMING]
        assert len(a) and list(a.columns) == list(b.columns)
        pd.testing.assert_frame_equal(a[keep], b[keep])
    assert (tmp_path / "o1" / "table1_detection_rate.csv").read_bytes() == \
        (tmp_path / "o2" / "table1_detection_rate.csv").read_bytes()
    info = json.loads((tmp_path / "o2" / "run.json").read_text())
    assert info["cluster"]["workers"] == 2 and info["cluster"]["rendered"] == 4
    assert "cluster" not in json.loads((tmp_path / "o1" / "run.json").read_text())


def test_postprocess_callable_is_one_sequence_task(cluster, tmp_path):
    """A user's postprocess (it may carry state) runs as one in-order task: same files as one process."""
    s = load_scene(SCENE, ["camera.scale=0.1", "rig.distance_m=1.0"])
    gray = lambda rgb, i: np.clip(rgb.mean(axis=2) * 255 + i, 0, 255).astype(np.uint8)  # noqa: E731
    render_dataset(s, tmp_path / "one", frames=3, spp=2, progress=False, postprocess=gray)
    summ = []
    from mirrorbench.dataset.distributed import render_dataset_distributed

    render_dataset_distributed(s, tmp_path / "ext", frames=3, spp=2, progress=False, postprocess=gray,
                               scheduler=cluster, summary_out=summ)
    assert summ[0].tasks == 1 and summ[0].rendered == 3
    assert_same_dataset(tmp_path / "one", tmp_path / "ext")
