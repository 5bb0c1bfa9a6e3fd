"""Measure a plume: a scenario's simulated plumes or recorded files, read in the frame of their time-mean flow.

:func:`measure` takes one or more :class:`~plume_rl.physics.Recording` s (each read in its own mean-flow frame, then
pooled) and returns :class:`PlumeStatistics`; :func:`measure_scenario` records a scenario's plumes first and
:func:`measure_files` loads recorded ``.npz`` files. :mod:`plume_rl.analysis.report` writes the Markdown table and
the plots.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from plume_rl.analysis.sampling import MeanFlowFrame, across_line, along_path, on_grid
from plume_rl.analysis.statistics import CrossSection, PathDetections, cross_section, path_detections
from plume_rl.physics import Recording, load_recording

__all__ = ["PlumeStatistics", "measure", "measure_files", "measure_scenario"]

#: Crosswind half-length of the lines across the mean flow (m).
LINE_HALF_LENGTH = 40.0
#: Spacing of the samples along those lines, in grid spacings.
LINE_SPACING = 0.5


@dataclass(frozen=True)
class PlumeStatistics:
    """What :func:`measure` found; lengths in m, times in s, concentrations in the recording's units.

    Attributes:
        label: What was measured (a scenario with its seeds, or files).
        sources: One line per recording: where it came from (scenario and seed, or file).
        threshold: Detection threshold used.
        dt: Time between frames.
        frames: Frames per recording.
        downstream: The distances downstream of the source of :attr:`sections`.
        sections: The cross-section statistics at each of :attr:`downstream`, pooled over the recordings.
        profile: Distances of a finer sweep downstream (every 2.5 m) and their cross-sections, for the plots.
        speed: Speed of the path sensors (m/s).
        start_downstream: The start region's downstream range.
        start_crosswind: The start region's crosswind range.
        paths: Detection statistics of sensors moving straight upflow from the start region.
    """

    label: str
    sources: list[str]
    threshold: float
    dt: float
    frames: int
    downstream: tuple[float, ...]
    sections: list[CrossSection]
    profile: list[tuple[float, CrossSection]] = field(repr=False)
    speed: float
    start_downstream: tuple[float, float]
    start_crosswind: tuple[float, float]
    paths: PathDetections = field(repr=False)


def measure(
    recordings: Sequence[Recording],
    *,
    threshold: float,
    downstream: Sequence[float] = (10.0, 20.0, 30.0),
    start_downstream: tuple[float, float] = (20.0, 50.0),
    start_crosswind: tuple[float, float] = (-10.0, 10.0),
    speed: float = 1.0,
    start_frames: int = 5,
    label: str = "recording",
    sources: Sequence[str] | None = None,
) -> PlumeStatistics:
    """The statistics of one or more recordings of a plume (see :mod:`plume_rl.analysis`).

    Args:
        recordings: Recordings with a concentration and a source, all with the same ``dt``.
        threshold: Detection threshold (concentration units), > 0 or 0 for any non-zero reading.
        downstream: Distances downstream of the source (m) for the table's cross-sections.
        start_downstream: Downstream range of the start region (m): the path sensors start on an 11 x 11 grid over
            it and ``start_crosswind``, at ``start_frames`` start frames per point spread over the record's first half.
        start_crosswind: Crosswind range of the start region (m).
        speed: Speed of the path sensors over ground (m/s), moving straight against the mean flow.
        start_frames: Start frames per start point of the path sensors.
        label: A name for the measured plume.
        sources: One description per recording (default ``label`` with its index).

    Raises:
        ValueError: On no recordings, differing ``dt``, a recording without concentration or mean flow, a negative
            threshold, or a non-positive speed.
    """
    recordings = list(recordings)
    if not recordings:
        raise ValueError("measure needs at least one recording")
    if not np.isfinite(threshold) or threshold < 0:
        raise ValueError(f"threshold must be a finite number >= 0, got {threshold!r}")
    if not np.isfinite(speed) or speed <= 0:
        raise ValueError(f"speed must be a finite number > 0, got {speed!r}")
    if start_frames < 1:
        raise ValueError(f"start_frames must be >= 1, got {start_frames!r}")
    dts = {float(r.dt) for r in recordings}
    if len(dts) != 1:
        raise ValueError(f"the recordings have different frame intervals dt: {sorted(dts)}")
    if sources is not None and len(sources) != len(recordings):
        raise ValueError(f"sources names {len(sources)} recordings, got {len(recordings)}")
    frames = [MeanFlowFrame.of(r) for r in recordings]
    dt = dts.pop()
    step = LINE_SPACING * min(min(r.spacing) for r in recordings)
    y = np.arange(-LINE_HALF_LENGTH, LINE_HALF_LENGTH + step / 2, step)

    def section(d: float) -> CrossSection:
        # only the offsets on every recording's grid are read (the statistics would leave the others out)
        on = np.logical_and.reduce(
            [on_grid(r, f.to_world(np.full_like(y, d), y)) for r, f in zip(recordings, frames, strict=True)]
        )
        lines = [across_line(r, f, d, y[on]) for r, f in zip(recordings, frames, strict=True)]
        return cross_section(lines, y[on], threshold, dt)

    reach = max(max(r.region.width, r.region.height) for r in recordings)
    profile = [(float(d), section(float(d))) for d in np.arange(2.5, reach, 2.5)]
    profile = [(d, s) for d, s in profile if s.crosswind.size >= 2]
    series = []
    gs, gn = np.meshgrid(np.linspace(*start_downstream, 11), np.linspace(*start_crosswind, 11))
    for r, f in zip(recordings, frames, strict=True):
        t = r.c.shape[0] if r.c is not None else 0
        starts = np.linspace(0, max(t // 2 - 1, 0), start_frames).round().astype(np.int64)
        s0 = np.repeat(gs.reshape(-1), starts.size)
        n0 = np.repeat(gn.reshape(-1), starts.size)
        k0 = np.tile(starts, gs.size)
        steps = int(np.ceil(start_downstream[1] / (speed * dt)))
        series.extend(along_path(r, f, s0, n0, speed, steps, k0))
    return PlumeStatistics(
        label=label,
        sources=list(sources) if sources is not None else [f"{label} [{i}]" for i in range(len(recordings))],
        threshold=float(threshold),
        dt=dt,
        frames=int(recordings[0].c.shape[0]) if recordings[0].c is not None else 0,
        downstream=tuple(float(d) for d in downstream),
        sections=[section(float(d)) for d in downstream],
        profile=profile,
        speed=float(speed),
        start_downstream=(float(start_downstream[0]), float(start_downstream[1])),
        start_crosswind=(float(start_crosswind[0]), float(start_crosswind[1])),
        paths=path_detections(series, threshold, dt),
    )


def measure_scenario(
    scenario: Any,
    *,
    plumes: int = 1,
    steps: int = 150,
    grid: tuple[int, int] = (101, 101),
    seed: int = 0,
    threshold: float | None = None,
    downstream: Sequence[float] = (10.0, 20.0, 30.0),
    **overrides: Any,
) -> PlumeStatistics:
    """Records ``plumes`` plumes of a scenario (seeds ``seed``, ``seed + 1``, ...) and measures them.

    The threshold (unless given), the start region and the path sensors' speed are the scenario's. Each plume is
    recorded as :func:`plume_rl.envs.record.record` does: ``steps + 1`` frames on a ``grid`` of nodes over the
    region, after the spin-up.
    """
    from plume_rl.envs.record import record
    from plume_rl.envs.scenario import load_scenario

    sc = load_scenario(scenario, **overrides)
    if plumes < 1:
        raise ValueError(f"plumes must be >= 1, got {plumes}")
    recs = [record(sc, steps=steps, grid=grid, seed=seed + i) for i in range(plumes)]
    return measure(
        recs,
        threshold=sc.sensor.threshold if threshold is None else threshold,
        downstream=downstream,
        start_downstream=tuple(sc.start.downstream),
        start_crosswind=tuple(sc.start.crosswind),
        speed=sc.vehicle_speed,
        label=f"{sc.name} (seeds {seed}-{seed + plumes - 1})" if plumes > 1 else f"{sc.name} (seed {seed})",
        sources=[
            f"scenario {sc.name}, seed {seed + i}, {steps + 1} frames, grid {grid[0]} x {grid[1]}"
            for i in range(plumes)
        ],
    )


def measure_files(paths: Sequence[str | os.PathLike], *, threshold: float, **kwargs: Any) -> PlumeStatistics:
    """Loads recorded-plume ``.npz`` files (docs/recorded-plumes.md) and measures them; ``kwargs`` go to ``measure``."""
    files = [Path(p) for p in paths]
    recs = [load_recording(p) for p in files]
    for p, r in zip(files, recs, strict=True):
        if r.c is None or r.source is None:
            raise ValueError(f"{p}: plume statistics need the keys 'c' and 'source' (this is a flow-only recording)")
    label = files[0].name if len(files) == 1 else f"{len(files)} files"
    return measure(recs, threshold=threshold, label=label, sources=[str(p) for p in files], **kwargs)
