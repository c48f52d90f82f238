"""The flat public API of the subpackages that have one: every listed name resolves (lazily) to
the object its defining module holds, is documented, and unknown names still raise."""

import importlib
import subprocess
import sys

import pytest

LAZY = ("mirrorbench.bench", "mirrorbench.calib", "mirrorbench.flight", "mirrorbench.render")


@pytest.mark.parametrize("pkg", LAZY)
def test_public_names_resolve_to_their_definitions(pkg):
    mod = importlib.import_module(pkg)
    assert mod.__all__, pkg
    for name in mod.__all__:
        obj = getattr(mod, name)
        home = importlib.import_module(mod._API[name])
        assert obj is getattr(home, name)
        assert obj.__module__ == home.__name__, f"{pkg}.{name} is re-exported, not defined, in {home.__name__}"
        assert (obj.__doc__ or "").strip(), f"{pkg}.{name} has no docstring"
        assert name in dir(mod)
    with pytest.raises(AttributeError, match="no_such_name"):
        getattr(mod, "no_such_name")
    # submodules still import through the lazy package
    sub = importlib.import_module(next(iter(mod._API.values())))
    assert sub.__name__.startswith(pkg + ".")


def test_importing_the_render_api_loads_no_mitsuba():
    # a fresh interpreter: the flat API is lazy, so the package import pulls in no Mitsuba/Dr.Jit
    code = ("import sys, mirrorbench.render as r; assert 'Renderer' in dir(r); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('mitsuba', 'drjit')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", out


def test_every_cli_command_is_registered_and_documented_in_the_readme():
    """The command modules all import and register (no silently skipped stage), and the README
    names exactly the commands the parser has: a command added or removed without its docs fails."""
    import argparse
    import re
    from pathlib import Path

    from mirrorbench.cli import build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    registered = set(sub.choices)
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    documented = set(re.findall(r"`mirrorbench ([a-z][a-z-]*)", readme)) | set(
        re.findall(r"^\s*mirrorbench ([a-z][a-z-]*)", readme, re.M))
    assert {"render", "detect", "run", "report", "calibrate", "fly", "landing", "tello-sim", "doctor"} <= registered
    assert registered - documented == set(), "commands the README does not mention"
    assert documented - registered == set(), "the README names commands the CLI does not have"
