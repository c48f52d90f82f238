"""Flight parameter validation and the validated-parameters gate."""

from pathlib import Path

import pytest

from mirrorbench.config.scene import load_scene
from mirrorbench.errors import ConfigError
from mirrorbench.flight import params as fp
from mirrorbench.flight.params import (FlightParams, flight_params_from_dict, load_validated_params,
                                       verify_validated_params, write_validated_params)

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def validated(tmp_path):
    exp = tmp_path / "landing.toml"
    exp.write_text('name = "landing"\n')
    scene = load_scene(ROOT / "scenes" / "table1_indoor.toml")
    P = FlightParams().with_overrides({"controller.name": "cascade", "controller.cascade.v_max_mps": 0.5})
    path = write_validated_params(tmp_path / "validated_params.toml", P, experiment_path=exp, scene=scene,
                                  criteria={"success_rate_min": 0.9}, metrics={"cascade": {"n": 10, "success_rate": 1.0}},
                                  passed=True)
    return path, P


def test_round_trip(validated):
    path, P = validated
    got = verify_validated_params(path)
    assert got == P
    v = load_validated_params(path)
    assert v.validation["passed"] is True and v.rig["marker"]["side_m"] == 0.25
    assert v.validation["code_sha256"] == fp.code_sha256()


def test_edited_file_is_refused(validated):
    path, _ = validated
    text = path.read_text()
    assert "v_max_mps = 0.5" in text
    path.write_text(text.replace("v_max_mps = 0.5", "v_max_mps = 0.9"))
    with pytest.raises(ConfigError, match="signature.sha256"):
        verify_validated_params(path)


def test_foreign_truncated_and_missing_files_are_refused(tmp_path, validated):
    path, _ = validated
    other = tmp_path / "other.toml"
    other.write_text('[validation]\npassed = true\n')
    with pytest.raises(ConfigError, match="format.name"):
        verify_validated_params(other)
    lines = path.read_text().splitlines()
    cut = tmp_path / "cut.toml"
    cut.write_text("\n".join(line for line in lines if not line.startswith("sha256")) + "\n")
    with pytest.raises(ConfigError, match="signature"):
        verify_validated_params(cut)
    with pytest.raises(ConfigError, match="no such file"):
        verify_validated_params(tmp_path / "nope.toml")


def test_failed_validation_and_other_code_are_refused(tmp_path, validated, monkeypatch):
    path, P = validated
    exp = tmp_path / "landing.toml"
    scene = load_scene(ROOT / "scenes" / "table1_indoor.toml")
    failed = write_validated_params(tmp_path / "failed.toml", P, experiment_path=exp, scene=scene, criteria={},
                                    metrics={}, passed=False)
    with pytest.raises(ConfigError, match="validation.passed"):
        verify_validated_params(failed)
    monkeypatch.setattr(fp, "code_sha256", lambda: "0" * 64)
    with pytest.raises(ConfigError, match="validation.code_sha256"):
        verify_validated_params(path)
    assert verify_validated_params(path, check_code=False) == P


def test_flight_params_errors_name_the_field():
    with pytest.raises(ConfigError, match="strategy.target_timeout_s"):
        flight_params_from_dict({"strategy": {"target_timeout_s": -1}}, "x.toml")
    with pytest.raises(ConfigError, match="dynamics.nope"):
        flight_params_from_dict({"dynamics": {"nope": 1}}, "x.toml")
    with pytest.raises(ConfigError, match="controller.name"):
        flight_params_from_dict({"controller": {"name": "fastest"}}, "x.toml")
    with pytest.raises(ConfigError, match="wind.preset"):
        from mirrorbench.flight.wind import WindModel

        WindModel(flight_params_from_dict({"wind": {"preset": "hurricane"}}).wind)


def _flight_imports(path):
    """flight/ modules a source file imports (at module level or inside functions), by AST."""
    import ast

    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        for n in names:
            parts = n.split(".")
            if parts[:2] == ["mirrorbench", "flight"] and len(parts) >= 3:
                out.add(f"flight/{parts[2]}.py")
    return out


def test_every_flight_module_is_classified_and_validated_code_imports_only_validated_flight_code():
    """A new flight/ module must be put in VALIDATED_CODE or NOT_VALIDATED_FLIGHT_CODE (with a
    reason); a validated module may import from flight/ only validated modules and the logger,
    else a change to code a real flight runs would not change the code hash the gate checks."""
    from pathlib import Path

    pkg = Path(fp.__file__).resolve().parents[1]
    files = {f"flight/{p.name}" for p in (pkg / "flight").glob("*.py")}
    validated = {c for c in fp.VALIDATED_CODE if c.startswith("flight/")}
    unvalidated = set(fp.NOT_VALIDATED_FLIGHT_CODE)
    assert not validated & unvalidated
    assert files == validated | unvalidated, (files - validated - unvalidated, (validated | unvalidated) - files)
    allowed = validated | {"flight/log.py", "flight/__init__.py"}
    for f in sorted(validated):
        bad = {m for m in _flight_imports(pkg / f) if (pkg / m).is_file()} - allowed
        assert not bad, f"{f} imports unvalidated {sorted(bad)}"
