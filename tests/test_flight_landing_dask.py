"""`mirrorbench landing --workers N / --scheduler ADDRESS`: the serial run's files, retries, failures, errors.

The experiment is test_flight_landing's (synthetic frames, seconds a landing); nothing renders.
"""

import json
import socket
import time
from collections import Counter
from pathlib import Path

import pandas as pd
import pytest

from mirrorbench.cli import main

from test_flight_landing import experiment

#: Fields that hold the wall / CPU time of a landing (they differ between any two runs, serial too).
SUMMARY_TIME_FIELDS = ("wall_s", "cpu_s", "render_s_total", "wall_per_sim")
RUNS_TIME_COLUMNS = ["wall_s", "cpu_s", "render_s"]
#: validated_params*.toml lines that name the report folder, the time written and the signature over both.
PARAMS_RUN_LINES = ("report = ", "created_utc = ", "sha256 = ")
#: README.md lines that report the machine's load and the wall times.
README_TIME_LINES = ("- Machine: ", "- Wall time per landing")


def _files(d: Path) -> set:
    return {p.relative_to(d).as_posix() for p in d.rglob("*") if p.is_file()}


def _without(text: str, prefixes) -> list:
    return [ln for ln in text.splitlines() if not ln.startswith(prefixes)]


def _ids(exp: Path) -> list:
    from mirrorbench.flight.montecarlo import _jobs, load_experiment

    return [j["id"] for j in _jobs(load_experiment(exp))]


@pytest.mark.slow
def test_workers_write_the_serial_files(tmp_path):
    """One landing per controller serially and with --workers 2: every file the same, byte for byte,
    apart from the named time fields."""
    exp = experiment(tmp_path)
    a, b = tmp_path / "serial", tmp_path / "workers"
    t0 = time.perf_counter()
    assert main(["landing", str(exp), "--out", str(a), "--no-progress"]) == 0
    t_serial = time.perf_counter() - t0
    t0 = time.perf_counter()
    assert main(["landing", str(exp), "--out", str(b), "--no-progress", "--workers", "2"]) == 0
    t_workers = time.perf_counter() - t0
    print(f"serial {t_serial:.1f} s, --workers 2 {t_workers:.1f} s (ratio {t_workers / t_serial:.2f})")

    info = json.loads((b / "run.json").read_text())
    assert info["landings_flown_now"] == 2
    assert info["cluster"]["tasks"] == 2 and info["cluster"]["workers"] == 2
    assert info["cluster"]["workers_used"] == 2  # one landing each: they flew side by side
    assert info["cluster"]["resources"] == {"render": 1}
    assert "cluster" not in json.loads((a / "run.json").read_text())

    assert _files(a) == _files(b)
    assert not [p for p in (b / "flights").iterdir() if p.name.startswith(".tmp-")]
    checked = Counter()
    for rel in sorted(_files(a)):
        fa, fb = a / rel, b / rel
        name = fa.name
        if name == "summary.json":
            sa, sb = json.loads(fa.read_text()), json.loads(fb.read_text())
            assert all(k in sa for k in SUMMARY_TIME_FIELDS)
            for k in SUMMARY_TIME_FIELDS:
                sa.pop(k), sb.pop(k)
            assert sa == sb, rel
        elif name in ("runs.parquet", "runs.csv"):
            ra = pd.read_parquet(fa) if name.endswith("parquet") else pd.read_csv(fa)
            rb = pd.read_parquet(fb) if name.endswith("parquet") else pd.read_csv(fb)
            assert len(ra) == 2
            pd.testing.assert_frame_equal(ra.drop(columns=RUNS_TIME_COLUMNS), rb.drop(columns=RUNS_TIME_COLUMNS),
                                          check_exact=True)
        elif name.startswith("validated_params"):
            assert _without(fa.read_text(), PARAMS_RUN_LINES) == _without(fb.read_text(), PARAMS_RUN_LINES), rel
        elif name == "README.md":
            assert _without(fa.read_text(), README_TIME_LINES) == _without(fb.read_text(), README_TIME_LINES)
        elif name == "run.json":
            continue  # times, load, and the cluster's description
        else:  # flight.parquet, flight_params.toml, scene.toml, the plots, table2.csv, errors.csv, ...
            assert fa.read_bytes() == fb.read_bytes(), rel
        checked[name] += 1
    assert checked["flight.parquet"] == 2 and checked["summary.json"] == 2 and checked["table2.csv"] == 1


@pytest.fixture
def inprocess_cluster():
    """A scheduler and workers in this process (so that a test can patch what the tasks run):
    ``start({"a": {"render": 1}, "b": None})`` -> the scheduler's address."""
    from distributed import Scheduler, SpecCluster, Worker

    clusters = []

    def start(workers: dict):
        spec = {name: {"cls": Worker, "options": {"nthreads": 2, "host": "127.0.0.1", "name": name,
                                                  **({"resources": res} if res else {})}}
                for name, res in workers.items()}
        c = SpecCluster(workers=spec, scheduler={"cls": Scheduler, "options": {"host": "127.0.0.1",
                                                                               "dashboard_address": None}})
        clusters.append(c)
        return c.scheduler_address

    yield start
    for c in clusters:
        c.close()


@pytest.mark.slow
def test_scheduler_retries_once_then_names_the_failed_landing(tmp_path, capsys, monkeypatch, inprocess_cluster):
    from mirrorbench.flight import montecarlo

    exp = experiment(tmp_path)
    out = tmp_path / "report"
    bad, flaky = sorted(_ids(exp))
    real = montecarlo.fly_landing
    calls, on = Counter(), Counter()

    def fly(job, out_dir, pool):
        from distributed import get_worker

        calls[job["id"]] += 1
        on[get_worker().name] += 1
        time.sleep(0.2)
        if job["id"] == bad or calls[job["id"]] == 1:
            (Path(out_dir) / "flight.parquet").parent.mkdir(parents=True, exist_ok=True)
            (Path(out_dir) / "flight.parquet").write_bytes(b"half")  # a half-written flight
            raise RuntimeError(f"injected failure {calls[job['id']]}")
        return real(job, out_dir, pool)

    monkeypatch.setattr(montecarlo, "fly_landing", fly)
    addr = inprocess_cluster({"a": {"render": 1}, "b": None})
    assert main(["landing", str(exp), "--out", str(out), "--no-progress", "--scheduler", addr]) == 2
    err = capsys.readouterr().err
    assert f"{bad}: RuntimeError: injected failure 2" in err and "1 of 2 landing(s) failed" in err
    assert flaky not in err
    assert calls == {bad: 2, flaky: 2}      # retries=1: each tried twice
    assert on == {"a": 4}                   # resources={"render": 1}: never on b, which declares none
    flights = out / "flights"
    assert sorted(p.name for p in flights.iterdir()) == [flaky]  # nothing half-written, no temporaries
    assert (flights / flaky / "summary.json").is_file()
    assert pd.read_parquet(flights / flaky / "flight.parquet")["detected"].any()
    assert not (out / "runs.parquet").exists() and not (out / "README.md").exists()

    # rerun on a cluster that declares no resource: only the failed landing is submitted, and runs
    monkeypatch.setattr(montecarlo, "fly_landing", real)
    addr = inprocess_cluster({"c": None})
    assert main(["landing", str(exp), "--out", str(out), "--no-progress", "--scheduler", addr]) == 0
    info = json.loads((out / "run.json").read_text())
    assert info["cluster"]["tasks"] == 1 and info["cluster"]["resources"] == {}
    assert info["landings_flown_now"] == 1
    assert sorted(pd.read_parquet(out / "runs.parquet")["landing_id"]) == [bad, flaky]


def test_cluster_argument_errors(tmp_path, capsys, monkeypatch):
    """Refused like `run` refuses them, before any cluster starts or anything is written."""
    exp = experiment(tmp_path)
    out = tmp_path / "never"
    for bad in ("0", "-1", "two"):
        msgs = []
        for cmd in (["landing", str(exp)], ["run", "experiments/table1.toml"]):
            with pytest.raises(SystemExit) as e:
                main([*cmd, "--out", str(out), "--workers", bad])
            assert e.value.code == 2
            msgs.append(capsys.readouterr().err.splitlines()[-1].split(": error: ", 1)[1])
        assert msgs[0] == msgs[1] and "expected an integer >= 1" in msgs[0]
    for addr, why in (("bogus", "missing port"), ("nonsense://h:1", "unknown address scheme"),
                      ("tcp://127.0.0.1:port", "invalid literal"), ("tcp://:8786", "no host")):
        t0 = time.perf_counter()
        assert main(["landing", str(exp), "--out", str(out), "--scheduler", addr]) == 2
        err = capsys.readouterr().err
        assert f"--scheduler {addr}: not a Dask scheduler address" in err and why in err, err
        assert time.perf_counter() - t0 < 5
    from mirrorbench.dataset import distributed

    monkeypatch.setattr(distributed, "CONNECT_S", 1)
    with socket.socket() as s:  # a loopback port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert main(["landing", str(exp), "--out", str(out), "--scheduler", f"tcp://127.0.0.1:{port}"]) == 2
    assert f"--scheduler tcp://127.0.0.1:{port}: cannot connect" in capsys.readouterr().err
    assert main(["landing", str(exp), "--out", str(out), "--workers", "2", "--report-only"]) == 2
    assert "--report-only flies none" in capsys.readouterr().err
    assert main(["landing", "fit-dynamics", str(tmp_path / "x.parquet"), "--workers", "2"]) == 2
    assert "not fit-dynamics" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.render
def test_rendered_landing_on_workers_is_the_serial_one(tmp_path):
    """A short rendered landing (480x360 at 1 spp, sensor + H.264, 5 s): the worker's Mitsuba scene and
    Dr.Jit threads give the same frames, hence the same detections and flight, as this process."""
    exp = experiment(tmp_path, '[params.strategy]\nmax_flight_s = 5.0\n').read_text()
    exp = exp.replace('controllers = ["cascade", "paper"]', 'controllers = ["cascade"]').replace(
        'frames = "synthetic"', 'frames = "render"\nspp = 1\nblur = false\ncontrol_hz = 2.0')
    (tmp_path / "landing.toml").write_text(exp)
    exp = tmp_path / "landing.toml"
    (lid,) = _ids(exp)
    a, b = tmp_path / "serial", tmp_path / "workers"
    assert main(["landing", str(exp), "--out", str(a), "--no-progress"]) == 0
    assert main(["landing", str(exp), "--out", str(b), "--no-progress", "--workers", "2"]) == 0
    fa, fb = a / "flights" / lid, b / "flights" / lid
    flight = pd.read_parquet(fa / "flight.parquet")
    assert flight["detected"].sum() >= 3  # the rendered frames decide the flight
    for name in ("flight.parquet", "flight_params.toml", "scene.toml", "flight_xyz.png"):
        assert (fa / name).read_bytes() == (fb / name).read_bytes(), name
    sa, sb = json.loads((fa / "summary.json").read_text()), json.loads((fb / "summary.json").read_text())
    assert sa["render_s_total"] > 0 and sb["render_s_total"] > 0
    for k in SUMMARY_TIME_FIELDS:
        sa.pop(k), sb.pop(k)
    assert sa == sb
    assert json.loads((b / "run.json").read_text())["cluster"]["tasks"] == 1
