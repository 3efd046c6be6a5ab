"""The ``pgg`` command line.

Each subpackage registers its own commands; this module only builds the
parser and dispatches. Commands return an exit code; pgg errors are printed
as one line on stderr with exit code 2.
"""

from __future__ import annotations

import argparse
import re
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


#: A comma-separated list of numbers whose first is negative (``-122.4,37.7,...``):
#: argparse takes it for an option, so ``--bbox -122.4,...`` was "expected one argument".
_NEGATIVE_LIST = re.compile(r"^-\d*\.?\d+(?:[eE][-+]?\d+)?(?:,[^,]*)+$")


def join_negative_values(argv: Sequence[str]) -> list[str]:
    """``--opt -1,2,...`` as ``--opt=-1,2,...``, so a value list that starts with a
    negative number (a western or southern bbox) reaches its option."""
    out: list[str] = []
    for token in argv:
        if (out and out[-1].startswith("--") and "=" not in out[-1]
                and _NEGATIVE_LIST.match(token)):
            out[-1] = f"{out[-1]}={token}"
        else:
            out.append(token)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``pgg`` console script."""
    parser = build_parser()
    args = parser.parse_args(join_negative_values(sys.argv[1:] if argv is None else argv))
    if hasattr(signal, "SIGPIPE") and args.command not in SERVING:
        # `pgg map info X | head` ends quietly; a server keeps Python's SIG_IGN, or a
        # client that leaves before its answer would kill it (EPIPE, not a signal)
        signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    try:
        code: int = args.func(args)
    except PggError as exc:
        print(f"pgg: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C: one line and the shell's 128 + SIGINT, no traceback
        print(f"pgg {args.command}: interrupted", file=sys.stderr)
        return 130
    return code


if __name__ == "__main__":
    sys.exit(main())
