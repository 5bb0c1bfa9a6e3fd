"""Scale-out: sweeps of many trainings on Ray Tune, and one aggregated report over run folders.

:mod:`~plume_rl.scaleout.spec` turns a recipe, a seed range and a grid into checked trials;
:mod:`~plume_rl.scaleout.engine` runs them on Ray Tune (locally or on a cluster) and resumes interrupted sweeps;
:mod:`~plume_rl.scaleout.aggregate` reads finished run folders and writes the report.
"""

from plume_rl.scaleout.aggregate import ConfigSummary, RunResult, aggregate_runs, summarise, write_report
from plume_rl.scaleout.spec import SweepError, SweepSpec, Trial, parse_grid, parse_seeds

__all__ = [
    "ConfigSummary",
    "RunResult",
    "SweepError",
    "SweepSpec",
    "Trial",
    "aggregate_runs",
    "parse_grid",
    "parse_seeds",
    "summarise",
    "write_report",
]
