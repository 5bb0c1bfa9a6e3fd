"""The ``plume-rl`` command: it parses, calls the package's use cases and prints.

``plume-rl run`` rolls out a baseline policy on a scenario and prints the episode outcomes; ``plume-rl evaluate``
runs the evaluation protocol (fixed episodes, Table I's metrics) for one or more policies and writes their reports
(:func:`plume_rl.evaluation.compare.prepare_comparison`); ``plume-rl scenarios`` lists the built-in scenarios;
``plume-rl record POLICY --out FILE.rrd`` records episodes for the rerun viewer and ``plume-rl record --out
FILE.npz`` writes the simulator's plume to a recorded-plume file; ``plume-rl view FILE.rrd`` opens a recording in
the rerun viewer; ``plume-rl demos`` writes expert demonstrations; ``plume-rl train`` and ``plume-rl reproduce``
train recipes; ``plume-rl sweep`` trains many seeds and grid values on Ray Tune and ``plume-rl aggregate`` reports
over run folders (:mod:`plume_rl.scaleout.cli`).

Each subcommand is one ``add_<name>(sub)`` function that adds its parser and sets ``func``; :func:`build_parser`
calls them in turn; each lives in the module of its job (:mod:`plume_rl.cli.evaluate`, :mod:`plume_rl.cli.record`,
:mod:`plume_rl.cli.train`). Options several subcommands share come from the parent parsers of
:mod:`plume_rl.cli.options`. Errors a user can fix (``ValueError``, ``FileNotFoundError``,
``FileExistsError``, and bad arguments) end the command with exit code 2 and one line on stderr.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from plume_rl.cli.evaluate import add_evaluate, add_run, add_scenarios
from plume_rl.cli.options import Parser
from plume_rl.cli.record import add_record, add_view
from plume_rl.cli.train import add_demos, add_reproduce, add_train

__all__ = ["build_parser", "main"]


# ------------------------------------------------------------------------------------------------ the command
def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``plume-rl``: one ``_add_<name>`` call per subcommand."""
    from plume_rl.scaleout.cli import add_aggregate, add_sweep

    parser = Parser(prog="plume-rl", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    add_run(sub)
    add_evaluate(sub)
    add_scenarios(sub)
    add_record(sub)
    add_view(sub)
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
        return args.func(args)
    except SystemExit as e:  # --help: argparse has printed it; return its code so that callers see it too
        return e.code if isinstance(e.code, int) else 2
    except (ValueError, FileNotFoundError, FileExistsError) as e:
        print(f"plume-rl: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
