"""The plume statistics as a Markdown report and PNG plots (what ``plume-rl stats`` writes)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from plume_rl.analysis.measure import PlumeStatistics
from plume_rl.analysis.statistics import CrossSection
from plume_rl.files import atomic_directory, atomic_write_text

__all__ = ["PLOTS", "plot_statistics", "to_markdown", "write_files", "write_report"]

#: The PNG files :func:`plot_statistics` writes.
PLOTS = ("profiles.png", "downstream.png", "pdf.png")


def _f(x: float, digits: int = 2) -> str:
    return "—" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def _durations(d: np.ndarray) -> str:
    return "—" if d.size == 0 else f"{d.mean():.1f} / {np.median(d):.1f} ({d.size})"


def to_markdown(stats: PlumeStatistics) -> str:
    """The report: what was measured, one column per downstream distance, and the path sensors' detections."""
    head = "| | " + " | ".join(f"{d:g} m" for d in stats.downstream) + " |"
    rule = "|---|" + "---:|" * len(stats.downstream)

    def row(name: str, values: list[str]) -> str:
        return f"| {name} | " + " | ".join(values) + " |"

    s: list[CrossSection] = stats.sections
    lines = [
        f"# Plume statistics: {stats.label}",
        "",
        *[f"- {src}" for src in stats.sources],
        f"- threshold {stats.threshold:g}; {stats.frames} frames per recording, {stats.dt:g} s apart; read in the "
        "frame of each recording's time-mean flow",
        "",
        "Downstream of the source:",
        "",
        head,
        rule,
        row("Time-mean concentration on the centreline", [_f(x.peak, 3) for x in s]),
        row("Crosswind width of the time-mean plume (m)", [_f(x.width) for x in s]),
        row("Instantaneous width (m)", [_f(x.instantaneous_width) for x in s]),
        row("Intermittency on the centreline", [_f(x.axis_intermittency) for x in s]),
        row("Intermittency 1 width off the centreline", [_f(_off_axis(x)) for x in s]),
        row("Fluctuation intensity on the centreline", [_f(x.intensity) for x in s]),
        row("Concentration on the centreline, median / 90th percentile", [_percentiles(x) for x in s]),
        row("Meander amplitude (m)", [_f(x.meander) for x in s]),
        row("Meander in instantaneous widths", [_f(x.meander / x.instantaneous_width) for x in s]),
        row("Meander time scale (s)", [_f(x.meander_time, 1) for x in s]),
        row("Whiffs on the centreline, mean / median s (count)", [_durations(x.whiffs) for x in s]),
        row("Blanks on the centreline, mean / median s (count)", [_durations(x.blanks) for x in s]),
        "",
        f"Sensors moving straight upflow at {stats.speed:g} m/s from the start region (downstream "
        f"{stats.start_downstream[0]:g}–{stats.start_downstream[1]:g} m, crosswind {stats.start_crosswind[0]:g}–"
        f"{stats.start_crosswind[1]:g} m), {stats.paths.paths} paths:",
        "",
        "| | |",
        "|---|---:|",
        f"| Paths with a detection | {_f(stats.paths.detected)} |",
        f"| Time to the first detection, median (s) | {_median(stats.paths.first_detection)} |",
        f"| Share of samples above threshold | {_f(stats.paths.fraction)} |",
        f"| Whiffs, mean / median s (count) | {_durations(stats.paths.whiffs)} |",
        f"| Blanks, mean / median s (count) | {_durations(stats.paths.blanks)} |",
        "",
    ]
    return "\n".join(lines)


def _off_axis(x: CrossSection) -> float:
    if not np.isfinite(x.width):
        return float("nan")
    return float(np.mean([np.interp(x.centre + k * x.width, x.crosswind, x.intermittency) for k in (-1, 1)]))


def _percentiles(x: CrossSection) -> str:
    if x.axis_samples.size == 0 or not np.isfinite(x.centre):
        return "—"
    q50, q90 = np.percentile(x.axis_samples, [50, 90])
    return f"{q50:.3f} / {q90:.3f}"


def _median(d: np.ndarray) -> str:
    return "—" if d.size == 0 else f"{np.median(d):.1f}"


def plot_statistics(stats: PlumeStatistics, folder: str | os.PathLike) -> list[Path]:
    """Writes :data:`PLOTS` into ``folder`` (created if missing; each written atomically) and returns their paths."""
    from plume_rl.viz.figures import new_figure, save_png

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    fig, ax = new_figure(1, 2, size=(10, 3.8))
    for d, x in zip(stats.downstream, stats.sections, strict=True):
        ax[0, 0].plot(x.crosswind, x.mean, label=f"{d:g} m")
        ax[0, 1].plot(x.crosswind, x.intermittency, label=f"{d:g} m")
    ax[0, 0].set(xlabel="crosswind (m)", ylabel="time-mean concentration", title="Mean profile")
    ax[0, 1].set(xlabel="crosswind (m)", ylabel=f"share of time > {stats.threshold:g}", title="Intermittency")
    ax[0, 1].set_ylim(0, 1.02)
    ax[0, 0].legend(title="downstream")
    out.append(save_png(fig, folder / PLOTS[0]))
    fig, ax = new_figure(1, 2, size=(10, 3.8))
    d = np.array([p for p, _ in stats.profile])
    sec = [x for _, x in stats.profile]
    ax[0, 0].plot(d, [x.width for x in sec], label="time-mean width")
    ax[0, 0].plot(d, [x.instantaneous_width for x in sec], label="instantaneous width")
    ax[0, 0].plot(d, [x.meander for x in sec], label="meander amplitude")
    ax[0, 0].set(xlabel="downstream (m)", ylabel="m", title="Widths and meander")
    ax[0, 0].legend()
    ax[0, 1].plot(d, [x.axis_intermittency for x in sec], label="on the centreline")
    ax[0, 1].plot(d, [_off_axis(x) for x in sec], label="1 width off it")
    ax[0, 1].set(xlabel="downstream (m)", ylabel=f"share of time > {stats.threshold:g}", title="Intermittency")
    ax[0, 1].set_ylim(0, 1.02)
    ax[0, 1].legend()
    out.append(save_png(fig, folder / PLOTS[1]))
    fig, ax = new_figure(1, 1, size=(5, 3.8))
    for dist, x in zip(stats.downstream, stats.sections, strict=True):
        if x.axis_samples.size and np.isfinite(x.peak) and x.peak > 0:
            ax[0, 0].hist(x.axis_samples / x.peak, bins=40, density=True, histtype="step", label=f"{dist:g} m")
    ax[0, 0].set(xlabel="concentration / time-mean (centreline)", ylabel="density", title="Concentration PDF")
    ax[0, 0].legend(title="downstream")
    out.append(save_png(fig, folder / PLOTS[2]))
    return out


def write_report(stats: PlumeStatistics, folder: str | os.PathLike) -> Path:
    """Writes ``stats.md`` and the plots into a new (or empty) ``folder``, all at once; returns the report's path.

    Raises:
        FileExistsError: If ``folder`` exists and is not an empty folder (nothing is overwritten).
    """
    with atomic_directory(folder, allow_empty=True) as tmp:
        write_files(stats, tmp)
    return Path(folder) / "stats.md"


def write_files(stats: PlumeStatistics, folder: str | os.PathLike) -> Path:
    """Writes ``stats.md`` and :data:`PLOTS` into the existing ``folder`` (see :func:`write_report`)."""
    plot_statistics(stats, folder)
    return atomic_write_text(Path(folder) / "stats.md", to_markdown(stats), overwrite=False)
