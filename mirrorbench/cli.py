"""The ``mirrorbench`` command. Each stage registers its own subcommands (``commands.py``)."""

from __future__ import annotations

import argparse
import importlib
import sys

from mirrorbench import __version__
from mirrorbench.errors import MirrorbenchError

#: Modules exposing ``register(subparsers)``; each adds parsers with ``set_defaults(func=...)``.
COMMAND_MODULES = (
    "mirrorbench.dataset.commands",   # render
    "mirrorbench.dataset.doctor",     # doctor
    "mirrorbench.pose.commands",      # detect (detection + pose: it lives at the pose stage)
    "mirrorbench.bench.commands",     # run, report
    "mirrorbench.bench.realism_commands",  # realism stream, realism limits
    "mirrorbench.calib.commands",     # calibrate
    "mirrorbench.flight.commands",    # fly, landing
    "mirrorbench.flight.sdk_commands",  # tello-sim
    "mirrorbench.design.commands",    # design
)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mirrorbench", description=__doc__)
    p.add_argument("--version", action="version", version=f"mirrorbench {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except MirrorbenchError as e:
        print(f"mirrorbench {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"mirrorbench {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
