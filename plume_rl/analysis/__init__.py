"""Plume statistics: how intermittent and how meandering a plume is, measured on a scenario or a recording.

Everything is measured in the frame of each recording's time-mean flow (:mod:`plume_rl.analysis.sampling`), as
functions of the distance downstream of the source: the time-mean profile and its width, intermittency (the share of
time above the detection threshold) on the centreline and across it, the concentration PDF and fluctuation
intensity, the centreline's meander amplitude and time scale, the whiff and blank durations on the centreline, and
the detections of sensors moving straight upflow from the start region (:mod:`plume_rl.analysis.statistics`).
``plume-rl stats`` and :func:`measure_scenario` / :func:`measure_files` are the entry points;
:func:`~plume_rl.analysis.report.write_report` writes the Markdown table and the PNG plots. docs/plume-statistics.md
defines each statistic.
"""

from plume_rl.analysis.measure import PlumeStatistics, measure, measure_files, measure_scenario
from plume_rl.analysis.report import plot_statistics, to_markdown, write_files, write_report
from plume_rl.analysis.sampling import MeanFlowFrame
from plume_rl.analysis.statistics import CrossSection, PathDetections, cross_section, path_detections, runs

__all__ = [
    "CrossSection",
    "MeanFlowFrame",
    "PathDetections",
    "PlumeStatistics",
    "cross_section",
    "measure",
    "measure_files",
    "measure_scenario",
    "path_detections",
    "plot_statistics",
    "runs",
    "to_markdown",
    "write_files",
    "write_report",
]
