"""Experiment config schema: sweep expansion, quick overrides, clear errors before rendering."""

from pathlib import Path

import pytest

from mirrorbench.bench.experiment import experiment_from_dict, expand_values, load_experiment, point_scene
from mirrorbench.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
SCENE = str(ROOT / "scenes" / "table1_indoor.toml")


def base(**kw):
    d = {"name": "t", "scene": SCENE, "sweep": {"rig.distance_m": [1.6, 2.0]}}
    d.update(kw)
    return d


def test_range_expansion_includes_stop():
    v = expand_values({"start": 1.6, "stop": 4.2, "step": 0.2}, "x", "sweep.k")
    assert len(v) == 14 and v[0] == 1.6 and v[-1] == pytest.approx(4.2)
    assert v == pytest.approx([1.6 + 0.2 * i for i in range(14)])


def test_table1_config_is_the_papers_rig():
    e = load_experiment(ROOT / "experiments" / "table1.toml")
    d = [p["rig.distance_m"] for p in e.points()]
    assert [round(x * 100) for x in d] == list(range(160, 421, 20))
    sc = point_scene(e.base_scene(), e.points()[0])
    assert sc.rig.height_m == 1.5 and sc.marker.side_m == 0.25 and sc.marker.tilt_deg == 0
    assert sc.rig.distance_m == 1.6
    assert set(e.detectors) == {"opencv", "opencv+cra", "opencv+cra_authors"}
    assert len(e.points(quick=True)) < len(e.points())


def test_grid_and_zip_sweeps():
    e = experiment_from_dict(base(sweep={"rig.distance_m": [1.0, 2.0], "rig.height_m": [1.0, 1.5, 2.0]}))
    assert len(e.points()) == 6
    with pytest.raises(ConfigError, match="equal length"):
        experiment_from_dict(base(sweep_mode="zip", sweep={"rig.distance_m": [1.0, 2.0], "rig.height_m": [1.0]}))
    # nested TOML tables mean the same as quoted dotted keys
    e = experiment_from_dict(base(sweep={"rig": {"distance_m": [3.0]}}))
    assert e.points() == [{"rig.distance_m": 3.0}]


@pytest.mark.parametrize("bad, field", [
    ({"detectors": ["opencv", "yolo"]}, "detectors"),
    ({"solvers": "rpnp"}, "solvers"),
    ({"sweep": {"rig.distnce_m": [1.0]}}, "sweep.rig.distnce_m"),
    ({"sweep": {"rig.distance_m": [-1.0]}}, "rig.distance_m"),
    ({"sweep": {"rig.distance_m": {"start": 2, "stop": 1}}}, "sweep.rig.distance_m"),
    ({"frames": 0}, "frames"),
    ({"report": "nope"}, "report"),
    ({"scene": "nope.toml"}, "scene"),
    ({"evaluate": {"fx_rel": 2.0}}, "evaluate.fx_rel"),
    ({"quick": {"sweep": {"rig.height_m": [1.0]}}}, "quick.sweep.rig.height_m"),
    ({"bogus": 1}, "bogus"),
])
def test_bad_fields_name_the_field(bad, field):
    with pytest.raises(ConfigError) as ei:
        experiment_from_dict(base(**bad), "exp.toml")
    assert field in str(ei.value) and "allowed" in str(ei.value)
