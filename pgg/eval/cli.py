"""``pgg eval``: the paper's Tables I-III from files, as markdown, LaTeX or JSON.

File formats are in :mod:`pgg.eval.files`. Errors surface as
:class:`~pgg.errors.InvalidInput` (or :class:`~pgg.errors.NotFound`), which
the ``pgg`` main prints as ``pgg: error: ...`` with exit code 2.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from pgg.eval.files import report_from_files
from pgg.eval.render import FORMATS, render


def add_eval_command(subparsers: Any) -> None:
    """Register ``pgg eval`` on an ``argparse`` subparsers object."""
    parser = subparsers.add_parser(
        "eval", help="print the paper's evaluation Tables I-III from files",
        description="Table I from --matches, Table II from --descriptions, Table III from "
                    "two or more --ratings CSVs; give any of them.")
    parser.add_argument("--matches", default=None, metavar="FILE",
                        help="JSONL, one window per line: predicted/truth(/detected) OSM ids "
                             "per category and object counts (Table I)")
    parser.add_argument("--descriptions", default=None, metavar="FILE",
                        help="JSONL, one description per line: text, facts, counts, "
                             "optional manual labels (Table II)")
    parser.add_argument("--ratings", nargs="+", default=[], metavar="FILE",
                        help="two or more CSVs (window_id,category,label), one per rater "
                             "(Table III)")
    parser.add_argument("--format", choices=list(FORMATS), default="markdown",
                        help="output format (default markdown)")
    parser.add_argument("--seed", type=int, default=0,
                        help="bootstrap seed (default 0; same seed, same intervals)")
    parser.add_argument("--resamples", type=int, default=2000,
                        help="bootstrap resamples (default 2000)")
    parser.add_argument("--digits", type=int, default=2,
                        help="decimals in markdown and LaTeX (default 2)")
    parser.set_defaults(func=run_eval)


def run_eval(args: argparse.Namespace) -> int:
    """Run ``pgg eval``: print the tables on stdout; returns the exit code."""
    report = report_from_files(args.matches, args.descriptions, args.ratings,
                               seed=args.seed, n_resamples=args.resamples)
    sys.stdout.write(render(report, args.format, args.digits))
    return 0
