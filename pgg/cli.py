"""The ``pgg`` command line.

Each subpackage registers its own commands; this module only builds the
parser and dispatches. Commands return an exit code; pgg errors are printed
as one line on stderr with exit code 2.
"""

from __future__ import annotations

import argparse
import signal
import sys
from collections.abc import Sequence

from pgg.errors import PggError

SERVING = frozenset({"serve"})
"""Subcommands that serve clients over sockets: they keep SIGPIPE ignored."""


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every subcommand registered."""
    from pgg.demo import add_demo_command
    from pgg.eval.cli import add_eval_command
    from pgg.osm.cli import add_map_commands
    from pgg.perception.models_cli import add_models_command
    from pgg.serve import add_serve_commands
    from pgg.sim.cli import add_simulate_command

    parser = argparse.ArgumentParser(
        prog="pgg", description="Physico-geospatial grounding for mobile robots.")
    sub = parser.add_subparsers(dest="command", required=True)
    add_map_commands(sub)
    add_demo_command(sub)
    add_simulate_command(sub)
    add_serve_commands(sub)
    add_eval_command(sub)
    add_models_command(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``pgg`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if hasattr(signal, "SIGPIPE") and args.command not in SERVING:
        # `pgg map info X | head` ends quietly; a server keeps Python's SIG_IGN, or a
        # client that leaves before its answer would kill it (EPIPE, not a signal)
        signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    try:
        code: int = args.func(args)
    except PggError as exc:
        print(f"pgg: error: {exc}", file=sys.stderr)
        return 2
    return code


if __name__ == "__main__":
    sys.exit(main())
