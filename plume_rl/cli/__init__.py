"""plume-rl: AUVs learn to trace a chemical plume to its source (TorchRL). Run baselines, train, evaluate, view.

The ``plume-rl`` command parses, calls the package's use cases and prints.

``plume-rl run`` rolls out a baseline policy on a scenario and prints the episode outcomes; ``plume-rl evaluate``
runs the evaluation protocol (fixed episodes, Table I's metrics) for one or more policies and writes their reports
(:func:`plume_rl.evaluation.compare.prepare_comparison`); ``plume-rl scenarios`` lists the built-in scenarios;
``plume-rl record POLICY --out FILE.rrd`` records episodes for the rerun viewer and ``plume-rl record --out
FILE.npz`` writes the simulator's plume to a recorded-plume file; ``plume-rl view FILE.rrd`` opens a recording in
the rerun viewer; ``plume-rl stats`` measures a plume's intermittency, width and meander (:mod:`plume_rl.analysis`);
``plume-rl demos`` writes expert demonstrations; ``plume-rl train`` and ``plume-rl reproduce``
train recipes; ``plume-rl sweep`` trains many seeds and grid values on Ray Tune and ``plume-rl aggregate`` reports
over run folders (:mod:`plume_rl.scaleout.cli`).

Each subcommand is one ``add_<name>(sub)`` function that adds its parser and sets ``func``; :func:`build_parser`
calls them in turn; each lives in the module of its job (:mod:`plume_rl.cli.evaluate`, :mod:`plume_rl.cli.record`,
:mod:`plume_rl.cli.train`). Options several subcommands share come from the parent parsers of
:mod:`plume_rl.cli.options`. Errors a user can fix (``ValueError``, ``FileNotFoundError``,
``FileExistsError``, and bad arguments) end the command with exit code 2 and one line on stderr.

Output: results go to stdout; progress and notes to stderr. By default torchrl's INFO log lines and warnings raised
by other libraries are hidden (``-v`` shows them); ``-q`` hides everything but the results and errors. Importing this
module, and ``plume-rl --help``, load no torch: each subcommand imports what it needs when it runs.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import logging
import os
import sys
import warnings
from collections.abc import Iterator, Sequence

from plume_rl.cli.evaluate import add_evaluate, add_run, add_scenarios
from plume_rl.cli.options import Parser
from plume_rl.cli.record import add_record, add_view
from plume_rl.cli.stats import add_stats
from plume_rl.cli.train import add_demos, add_reproduce, add_train

__all__ = ["build_parser", "main"]


# ------------------------------------------------------------------------------------------------ the command
def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``plume-rl``: one ``_add_<name>`` call per subcommand."""
    from plume_rl import __version__
    from plume_rl.scaleout.cli import add_aggregate, add_sweep

    parser = Parser(prog="plume-rl", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"plume-rl {__version__}")
    loud = parser.add_mutually_exclusive_group()
    loud.add_argument("-v", "--verbose", action="store_true", help="also show torchrl's log and library warnings")
    loud.add_argument("-q", "--quiet", action="store_true", help="show only results and errors")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    add_run(sub)
    add_evaluate(sub)
    add_scenarios(sub)
    add_record(sub)
    add_view(sub)
    add_stats(sub)
    add_demos(sub)
    add_train(sub)
    add_reproduce(sub)
    add_sweep(sub)
    add_aggregate(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``plume-rl`` console script."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        with _output(verbose=args.verbose, quiet=args.quiet):
            return args.func(args)
    except SystemExit as e:  # --help: argparse has printed it; return its code so that callers see it too
        return e.code if isinstance(e.code, int) else 2
    except (ValueError, FileNotFoundError, FileExistsError) as e:
        print(f"plume-rl: error: {e}", file=sys.stderr)
        return 2


@contextlib.contextmanager
def _output(*, verbose: bool, quiet: bool) -> Iterator[None]:
    """The command's stderr: torchrl's log level and other libraries' warnings (``-v``), or nothing (``-q``)."""
    level = "INFO" if verbose else "WARNING"
    os.environ.setdefault("RL_LOGGING_LEVEL", level)  # read when torchrl is first imported
    torchrl_log = logging.getLogger("torchrl")
    before = torchrl_log.level
    torchrl_log.setLevel(level)  # and if it already is
    try:
        with warnings.catch_warnings():
            if not verbose:
                warnings.filterwarnings("ignore")
                warnings.filterwarnings("default", module=r"plume_rl(\.|$)")  # plume-rl's own warnings still show
            with contextlib.redirect_stderr(io.StringIO()) if quiet else contextlib.nullcontext():
                yield
    finally:
        torchrl_log.setLevel(before)


if __name__ == "__main__":
    sys.exit(main())
