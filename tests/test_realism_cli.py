"""`mirrorbench realism stream` and `realism limits`: bad input is one clear line and no files;
tiny runs write the contract's files and columns; the ideal sheet of the limits study against a
hand computation."""

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENE = str(ROOT / "scenes/table1_indoor.toml")


def _cli(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "mirrorbench.cli", *args], cwd=cwd, capture_output=True, text=True)


@pytest.mark.parametrize("args,needle", [
    (["stream", SCENE, "--distances", "9"], "distance 9.0 m is outside 0.2-5 m"),
    (["stream", SCENE, "--frames", "5", "--warmup", "5"], "--warmup must be in [0, --frames)"),
    (["stream", SCENE, "--set", "sensor.isp.black_offset=0.9"], "black_offset"),
    (["limits", SCENE, "--dictionaries", "DICT_9X9_1"], "unknown dictionary 'DICT_9X9_1'"),
    (["limits", SCENE, "--sides", "2"], "--sides must be within 4-60 px"),
    (["limits", SCENE, "--angles", "80"], "--angles must be within 0-70 deg"),
])
def test_bad_input_is_one_clear_line_and_writes_nothing(tmp_path, args, needle):
    out = tmp_path / "out"
    r = _cli("realism", *args, "--out", str(out), "--no-progress")
    assert r.returncode == 2, r.stderr
    assert needle in r.stderr and r.stderr.count("\n") == 1, r.stderr
    assert not out.exists()


@pytest.mark.render
def test_a_tiny_stream_run_writes_the_contract(tmp_path):
    out = tmp_path / "sr"
    r = _cli("realism", "stream", SCENE, "--distances", "0.3", "0.35", "--frames", "4", "--warmup", "1",
             "--spp", "2", "--window-spp", "4", "--set", "camera.scale=0.25", "--out", str(out),
             "--cache", str(tmp_path / "cache"), "--no-progress")
    assert r.returncode == 0, r.stderr
    rows = list(csv.DictReader(open(out / "stream_realism.csv")))
    assert list(rows[0]) == ["distance_m", "edge_10_90_px", "white_std_dn", "black_dn", "white_dn", "n_edges"]
    assert [float(x["distance_m"]) for x in rows] == [0.3, 0.35]
    for x in rows:
        assert int(x["n_edges"]) == 142 and float(x["black_dn"]) < float(x["white_dn"])
    assert (out / "edge_profile.png").stat().st_size > 0 and "real median" in r.stdout
    assert "real" in (out / "README.md").read_text()


@pytest.mark.render
def test_a_tiny_limits_run_writes_the_contract(tmp_path):
    out = tmp_path / "lim"
    r = _cli("realism", "limits", SCENE, "--dictionaries", "DICT_4X4_100", "--angles", "0", "--sides", "14", "22",
             "--stages", "render", "stream", "--frames", "3", "--warmup", "1", "--spp", "1", "--window-spp", "4",
             "--out", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr
    rows = list(csv.DictReader(open(out / "limits.csv")))
    assert list(rows[0])[:8] == ["dictionary", "view_angle_deg", "side_px_50", "side_px_50_lo", "side_px_50_hi",
                                 "side_px_90", "side_px_90_lo", "side_px_90_hi"]
    assert "n" in rows[0] and rows[0]["dictionary"] == "DICT_4X4_100"
    assert int(rows[0]["n"]) == 24 * 2 * 2   # 24 markers x 2 sides x 2 scored frames
    rates = list(csv.DictReader(open(out / "rates.csv")))
    assert {x["stage"] for x in rates} == {"render", "stream"}


def test_ideal_sheet_mixes_light_or_display_values_as_stated():
    from mirrorbench.bench import marker_limits as ml
    from mirrorbench.optics.camera import CameraModel
    from mirrorbench.sensor.isp import srgb_eotf, srgb_oetf

    cam = CameraModel.tello()
    rng = np.random.default_rng(0)
    lay = ml.layout(cam, 20.0, 0.0, rng)
    x0, y0, w, h = lay.window
    # a uniformly white sheet in front of a background of the same light: nothing changes
    white = ml.Sheet(np.full((80, 80), 0.8, np.float32), 0.04 * 8 / 6, 0.04, 1, "DICT_4X4_100")
    bg = np.full((h, w, 3), 0.4, np.float32)
    out = ml.ideal_window(cam, lay, [white] * len(lay.T_cam_planes), bg)
    assert np.allclose(out, 0.4, atol=1e-6)
    # a half-black sheet: a pixel across its middle mixes the two halves
    half = np.full((80, 80), 0.8, np.float32)
    half[:, :40] = 0.04
    sheet = ml.Sheet(half, 0.04 * 8 / 6, 0.04, 1, "DICT_4X4_100")
    lin = ml.ideal_window(cam, lay, [sheet] * len(lay.T_cam_planes), bg)
    k = 0.5
    disp = ml.ideal_window(cam, lay, [sheet] * len(lay.T_cam_planes), bg, display_exposure=k)
    u, v = lay.centres_px[0]
    # the sheet's centre column: the pixel containing the split has both halves
    i, j = int(round(v)) - y0, int(round(u)) - x0
    a = lin[i, j - 3, 0]                     # wholly on the black half (3 px left of the split)
    b = lin[i, j + 3, 0]                     # wholly on the white half
    assert a < b
    m_lin, m_disp = lin[i, j, 0], disp[i, j, 0]
    f = (m_lin - a) / (b - a)                # the white fraction of the split pixel
    expect_disp = srgb_eotf(np.array((1 - f) * srgb_oetf(np.array(a * k)) + f * srgb_oetf(np.array(b * k)))) / k
    assert 0.0 < f < 1.0 and m_disp == pytest.approx(float(expect_disp), rel=2e-3)
    assert m_disp < m_lin   # mixing in display values darkens a mixed pixel relative to mixing light
