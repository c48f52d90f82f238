"""Every committed report folder rebuilds byte for byte from its result tables alone.

For each ``reports/*/``: copy only the inputs (``run.json`` and the Parquet tables; a calibration
study's CSVs) into a temporary folder, run ``mirrorbench report`` there (no rendering) and compare
the README.md, every CSV the report writes and every plot with the committed ones. A report whose code
changed must be rebuilt (``mirrorbench report reports/NAME``) and committed with it."""

import json
import shutil
from pathlib import Path

import pytest

from mirrorbench.cli import main

REPORTS = Path(__file__).resolve().parents[1] / "reports"
FOLDERS = sorted(p for p in REPORTS.iterdir() if p.is_dir())


def test_every_report_folder_has_a_run_json_with_provenance():
    assert FOLDERS
    for d in FOLDERS:
        info = json.loads((d / "run.json").read_text())
        assert "dataset_code_hash" in info and "reuse_stale" in info, d.name


@pytest.mark.slow  # every committed report rebuilt (1.5-3.6 s each): in make test, not in the fast loop
@pytest.mark.parametrize("folder", FOLDERS, ids=[p.name for p in FOLDERS])
def test_report_rebuilds_byte_for_byte(folder, tmp_path, monkeypatch):
    info = json.loads((folder / "run.json").read_text())
    calibration = info.get("study") == "calibration"
    inputs = ["run.json"] + [p.name for p in folder.glob("*.parquet")]
    if calibration:
        inputs += [p.name for p in folder.glob("*.csv")]
    if info.get("kind") == "landing":
        # the landing Monte Carlo's per-flight logs and replay results (not their plots)
        inputs += [str(p.relative_to(folder)) for p in sorted(folder.glob("flights/*/*"))
                   if p.name in ("summary.json", "flight.parquet", "replay.json")]
    for name in inputs:
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(folder / name, tmp_path / name)
    # no renderer may be touched while reporting
    import mirrorbench.render.renderer as renderer

    def refuse(*a, **k):
        raise AssertionError("mirrorbench report rendered")

    monkeypatch.setattr(renderer.Renderer, "__init__", refuse)
    assert main(["report", str(tmp_path)]) == 0
    assert (tmp_path / "README.md").read_bytes() == (folder / "README.md").read_bytes(), (
        f"{folder.name}/README.md is not what the report code writes: rebuild it with `mirrorbench report "
        f"reports/{folder.name}`")
    if not calibration:
        for csv in folder.glob("*.csv"):
            assert (tmp_path / csv.name).read_bytes() == csv.read_bytes(), f"{folder.name}/{csv.name}"
    # the plots too (matplotlib is pinned; its PNGs carry no date): every committed one is redrawn
    pngs = sorted(folder.glob("*.png"))
    assert pngs, folder.name
    for png in pngs:
        assert (tmp_path / png.name).is_file(), f"{folder.name}/{png.name} is committed but the report does not draw it"
        assert (tmp_path / png.name).read_bytes() == png.read_bytes(), f"{folder.name}/{png.name}"
