"""``mirrorbench doctor --no-render``: the environment and the Tello preset's derived numbers,
checked against the published facts computed here independently (docs/facts.md)."""

import re

from mirrorbench.cli import main


def test_doctor_prints_the_variant_and_the_derived_camera(capsys):
    assert main(["doctor", "--no-render"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"^variant\s+(llvm_ad_rgb|cuda_ad_rgb|scalar_rgb)$", out, re.M), out
    # f = 1.98 mm, fx = 1860 px at full resolution, 917.82 px in the stream, f/2.2
    pitch_um = 1.98e3 / 1860
    binning = 1860 / 917.81827939
    assert f"native pitch {pitch_um:.3f} um" in out and f"{binning:.2f}x binned" in out
    assert f"aperture radius {1.98 / (2 * 2.2):.2f} mm" in out
    # full well: the OV5647's 4.3 ke- per 1.4 um pixel scaled by area, times native px per stream px
    full_well_native = 4300 * (pitch_um / 1.4) ** 2
    m = re.search(r"full well (\d+) e-, read noise ([\d.]+) e-", out)
    assert m, out
    assert abs(int(m.group(1)) - full_well_native * binning**2) <= 1
    # read noise adds in quadrature over the binned native pixels: 4300 / 10^(68/20) e- each
    assert abs(float(m.group(2)) - 4300 / 10 ** (68 / 20) * binning) < 0.01
