"""Every committed experiment file loads, and every sweep point (full and --quick) builds a valid
scene: a scene change (e.g. the office's walls) must not silently break a study that renders for
an hour before it reaches the bad point."""

from pathlib import Path

import pytest

from mirrorbench.bench.experiment import load_experiment, point_scene

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"
#: Experiments with their own command (and loader) rather than ``mirrorbench run``.
OWN_LOADER = {"calibration.toml", "landing.toml", "design.toml"}


@pytest.mark.parametrize("path", sorted(p for p in EXPERIMENTS.glob("*.toml") if p.name not in OWN_LOADER),
                         ids=lambda p: p.stem)
@pytest.mark.parametrize("quick", [False, True], ids=["full", "quick"])
def test_every_point_of_every_run_experiment_is_a_valid_scene(path, quick):
    exp = load_experiment(path)
    base = exp.base_scene(quick)
    points = exp.points(quick)
    assert points
    for p in points:
        point_scene(base, p, exp.source, exp.variants)


@pytest.mark.parametrize("quick", [False, True], ids=["full", "quick"])
def test_the_landing_experiment_loads(quick):
    from mirrorbench.flight.montecarlo import load_experiment as load_landing

    exp = load_landing(EXPERIMENTS / "landing.toml", quick=quick)
    assert exp.groups


def test_the_calibration_experiment_loads():
    from mirrorbench.calib.report import load_experiment as load_calibration

    load_calibration(EXPERIMENTS / "calibration.toml")


def test_a_point_outside_the_room_is_caught(tmp_path):
    """The check above can fail: the range study without its room override is refused."""
    from mirrorbench.errors import ConfigError

    text = (EXPERIMENTS / "range.toml").read_text().replace("room.enabled = false", "")
    text = text.replace('scene = "../scenes/', f'scene = "{EXPERIMENTS.parent}/scenes/')
    (tmp_path / "range.toml").write_text(text)
    with pytest.raises(ConfigError, match="inside the room"):
        exp = load_experiment(tmp_path / "range.toml")
        for p in exp.points(False):
            point_scene(exp.base_scene(False), p, exp.source, exp.variants)


def _sunlit_points_in_a_closed_room(path) -> list:
    exp = load_experiment(path)
    bad = []
    for quick in (False, True):
        base = exp.base_scene(quick)
        for p in exp.points(quick):
            sc = point_scene(base, p, exp.source, exp.variants)
            if sc.lighting.kind == "outdoor" and sc.room.enabled:
                bad.append(p)
    return bad


@pytest.mark.parametrize("path", sorted(p for p in EXPERIMENTS.glob("*.toml") if p.name not in OWN_LOADER),
                         ids=lambda p: p.stem)
def test_no_point_puts_the_sun_outside_a_closed_room(path):
    """Sunlight cannot reach the floor through the office's walls and ceiling: such a point renders
    black (the realism study's outdoor variants once did, 0 detections in 40 frames)."""
    assert not _sunlit_points_in_a_closed_room(path)


def test_a_sunlit_point_in_the_room_is_caught(tmp_path):
    text = (EXPERIMENTS / "realism.toml").read_text().replace("room.enabled = false", "")
    text = text.replace('scene = "../scenes/', f'scene = "{EXPERIMENTS.parent}/scenes/')
    (tmp_path / "realism.toml").write_text(text)
    assert _sunlit_points_in_a_closed_room(tmp_path / "realism.toml")
