"""``quad-offboard`` command line: one subcommand per module in :mod:`quad_offboard.commands`.

Each command module exposes ``HELP`` (one line), ``add_arguments(parser)`` and ``run(args) -> int``.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from quad_offboard import __version__
from quad_offboard.config import ConfigError

#: What ``quad-offboard --help`` says (plain text: argparse prints it as it is).
DESCRIPTION = ("Offboard multivariable MRAC for quadrotors over MAVLink: design the controller, simulate it, "
               "fly it against PX4, ArduPilot or the bundled SITL (quad-sitl). Scenarios, vehicles, "
               "controllers and configurations are given by bundled name or as YAML files.")
EPILOG = "Run quad-offboard COMMAND --help for the options of one command."

COMMANDS = ("design", "simulate", "fly", "demo", "plot", "report", "bench", "keygen", "impair")
# campaigns (quad_offboard/campaign): the module of "campaign-report" is commands/campaign_report.py
COMMANDS += ("campaign", "campaign-report")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The whole command line, or with *only* the parser of that one command (its module alone is
    imported: ``fly`` does not pay for ``design``'s scipy.signal, in start-up time and memory)."""
    parser = argparse.ArgumentParser(prog="quad-offboard", description=DESCRIPTION, epilog=EPILOG)
    parser.add_argument("--version", action="version", version=f"quad-offboard {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS if only is None else (only,):
        try:
            mod = importlib.import_module(f"quad_offboard.commands.{name.replace('-', '_')}")
        except ModuleNotFoundError as exc:
            if exc.name != f"quad_offboard.commands.{name.replace('-', '_')}":
                raise
            continue
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv[0] if argv and argv[0] in COMMANDS else None)
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except ConfigError as exc:
        print(f"quad-offboard {args.command}: configuration error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"quad-offboard {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
