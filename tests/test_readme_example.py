"""The README's Python API example runs as written and its pose agrees with the exact ground truth."""

import contextlib
import io
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.render


def readme_example() -> str:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Python API", 1)[1]
    return section.split("```python\n", 1)[1].split("```", 1)[0]


def test_the_readme_python_example_runs_and_recovers_the_marker(monkeypatch):
    monkeypatch.chdir(ROOT)  # the example's scene path is relative to the repository
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(readme_example(), "README.md#python-api", "exec"), {})
    m = re.fullmatch(r"forward view, outer marker: position error (\d+\.\d+) cm\n", out.getvalue())
    assert m, out.getvalue()
    # 3 m away in the forward view at 960x720 the fused detector + R-PnP measure 1.0 cm
    assert float(m.group(1)) < 1.5
