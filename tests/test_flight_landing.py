"""The landing Monte Carlo end to end on synthetic frames (seconds), its resumability and its errors."""

import json
from pathlib import Path

import pandas as pd
import pytest

from mirrorbench.cli import main
from mirrorbench.flight.params import verify_validated_params

ROOT = Path(__file__).resolve().parents[1]


def experiment(tmp_path: Path, extra: str = "", name: str = "landing_test", controllers=("cascade", "paper"),
               seed: int = 2) -> Path:
    """A one-landing synthetic-frame experiment in ``tmp_path`` (``extra``: more TOML tables)."""
    p = tmp_path / "landing.toml"
    ctrl = ", ".join(f'"{c}"' for c in controllers)
    p.write_text(f'''name = "{name}"
scene = "{ROOT / 'scenes' / 'table1_indoor.toml'}"
controllers = [{ctrl}]
landings = 1
seed = {seed}
[start]
distance_m = [2.6, 2.8]
lateral_m = [-0.1, 0.1]
height_m = 1.5
[params.fidelity]
frames = "synthetic"
[replay]
flights = 0
[criteria]
success_rate_min = 0.5
{extra}
''')
    return p


@pytest.mark.slow
def test_landing_report_contract_and_resume(tmp_path, capsys, monkeypatch):
    exp = experiment(tmp_path)
    out = tmp_path / "report"
    assert main(["landing", str(exp), "--out", str(out), "--no-progress"]) == 0
    runs = pd.read_csv(out / "runs.csv")
    for col in ("controller", "seed", "landed", "landing_error_m", "duration_s", "step1_s", "step2_s", "step3_s",
                "step4_s"):
        assert col in runs.columns
    assert sorted(runs["controller"]) == ["cascade", "paper"]
    assert runs["seed"].nunique() == 1  # paired: the same seed and start for both controllers
    assert runs["start_distance_m"].nunique() == 1
    assert runs["landed"].all()
    t2 = pd.read_csv(out / "table2.csv")
    assert set(t2.loc[t2["run"] == "Average", "controller"]) == {"cascade", "paper", "paper (Table 2)"}
    readme = (out / "README.md").read_text()
    assert "## Results" in readme and "33.52" in readme and "6.125" in readme
    for png in ("fig13_landing_errors.png", "step_times.png", "fig12_cascade.png", "fig12_paper.png"):
        assert (out / png).stat().st_size > 10_000
        assert png in readme
    P = verify_validated_params(out / "validated_params.toml")
    assert P.controller.name in ("cascade", "paper")
    info = json.loads((out / "run.json").read_text())
    assert info["landings_flown_now"] == 2
    before = (out / "runs.csv").read_text()
    assert main(["landing", str(exp), "--out", str(out), "--no-progress"]) == 0  # resumed: nothing to fly
    assert json.loads((out / "run.json").read_text())["landings_flown_now"] == 0
    assert (out / "runs.csv").read_text() == before
    (out / "README.md").unlink()
    assert main(["landing", str(exp), "--out", str(out), "--report-only"]) == 0  # from the tables alone
    assert "## Results" in (out / "README.md").read_text()
    assert main(["landing", str(exp), "--out", str(tmp_path / "empty"), "--report-only"]) == 2
    assert "runs.parquet" in capsys.readouterr().err
    # a report rebuilt after the flight code changed keeps the code hash the landings were flown with
    from mirrorbench.errors import ConfigError
    from mirrorbench.flight import params as fp

    monkeypatch.setattr(fp, "code_sha256", lambda: "f" * 64)
    assert main(["landing", str(exp), "--out", str(out), "--report-only"]) == 0
    assert "**Stale**" in (out / "README.md").read_text()
    with pytest.raises(ConfigError, match="code_sha256"):
        verify_validated_params(out / "validated_params.toml")


@pytest.mark.parametrize("extra, field", [
    ("bogus = 1", "bogus"),
    ("[sensitivity.sweep]\n\"dynamics.rc_gain_xy_mps\" = [-1.0]", "dynamics.rc_gain_xy_mps"),
    ("[outdoor]\nscene = \"nowhere.toml\"", "outdoor.scene"),
])
def test_landing_experiment_errors(tmp_path, capsys, extra, field):
    exp = experiment(tmp_path, extra)
    out = tmp_path / "never"
    assert main(["landing", str(exp), "--out", str(out)]) == 2
    assert field in capsys.readouterr().err
    assert not out.exists()


def test_shipped_experiment_parses():
    from mirrorbench.flight.montecarlo import _jobs, load_experiment

    exp = load_experiment(ROOT / "experiments" / "landing.toml")
    main_jobs = [j for j in _jobs(exp) if j["group"].name == "main"]
    assert len(main_jobs) == 10 * len(exp.controllers)
    assert exp.groups[0].frames == "render"
    q = load_experiment(ROOT / "experiments" / "landing.toml", quick=True)
    assert q.groups[0].landings == 1
