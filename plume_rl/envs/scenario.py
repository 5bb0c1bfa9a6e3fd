"""Scenarios: everything that defines a plume-tracing task, loaded from ``envs/*.yaml``.

A scenario file has the sections below (every key optional unless marked; units in brackets). Loading checks every key
and type and names the offending key and file. See ``docs/scenarios.md`` for the full reference.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Literal

from plume_rl.config import ConfigError, available_configs, check, load_config
from plume_rl.physics import (
    ColouredNoise,
    FarrellFlow,
    FilamentParams,
    FilamentPlume,
    PlumeModel,
    RecordedFlow,
    RecordedPlume,
    Rect,
    UniformFlow,
    load_recording,
)

__all__ = [
    "FlowConfig",
    "PlumeConfig",
    "RewardConfig",
    "Scenario",
    "SensorConfig",
    "StartConfig",
    "SourceConfig",
    "available_scenarios",
    "build_plume_model",
    "check_plume_memory",
    "load_scenario",
    "scenario_dir",
]


@dataclass(frozen=True)
class FlowConfig:
    """The flow (``flow:`` section).

    Attributes:
        kind: ``uniform`` (steady, the same everywhere), ``farrell`` (Farrell et al. 2002 meandering wind) or
            ``recorded`` (replayed from ``path``; the simulated filaments are carried by it).
        path: A recorded flow file (``.npz`` with ``u``, ``v``, ``origin``, ``spacing``, ``dt``; see
            :mod:`plume_rl.physics.recorded`), relative to the scenario file. Required when ``kind: recorded``.
        speed: Mean flow speed [m/s].
        direction_deg: Range the mean direction is drawn from per plume [degrees anticlockwise from +x].
        grid: Grid nodes ``[nx, ny]`` of the Farrell model.
        diffusivity: ``[Kx, Ky]`` of the Farrell model [m²/s].
        noise_gain: Gain of the corner coloured noise [m/s]; its stationary std is ``gain·sqrt(bandwidth/(4·damping))``.
        noise_damping: Damping ratio of the corner noise [-].
        noise_bandwidth: Angular frequency of the corner noise [rad/s].
        substeps: Explicit sub-steps of the Farrell model per env step.
    """

    kind: Literal["uniform", "farrell", "recorded"] = "farrell"
    path: str | None = None
    speed: float = 1.0
    direction_deg: tuple[float, float] = (0.0, 0.0)
    grid: tuple[int, int] = (21, 21)
    diffusivity: tuple[float, float] = (2.0, 2.0)
    noise_gain: float = 0.5
    noise_damping: float = 0.1
    noise_bandwidth: float = 0.2
    substeps: int = 3


@dataclass(frozen=True)
class PlumeConfig(FilamentParams):
    """The plume (``plume:`` section): the filament parameters, and how the plume is made.

    The filament parameters are those of :class:`~plume_rl.physics.FilamentParams`, inherited, not restated:
    ``release_rate`` [1/s], ``max_age`` [s], ``initial_size`` [m], ``growth_rate`` [m²/s], ``dispersion`` [m/√s],
    ``amount`` [concentration·m²] and ``region_margin`` [m]; :meth:`to_params` hands them to the physics.

    Attributes:
        model: ``filaments`` (simulated, eq. 2-3) or ``recorded`` (replayed from ``path``).
        path: A recorded plume file (``.npz``, see :mod:`plume_rl.physics.recorded`); relative paths are taken from
            the scenario file's folder. Required when ``model: recorded``.
        spin_up: Simulated time before ``t = 0`` so that a plume exists at the start [s].
        compile: Run the filament kernel under ``torch.compile`` (about 2x faster for many plumes, ~30 s warm-up).
        fast_noise: Draw random-walk normals only for live filaments (same statistics, about half the draws).
        fused: Run the filament step and the concentration as fused loops over the live filaments (Numba; another
            random stream with the same statistics; see :mod:`plume_rl.physics.fused`).
    """

    model: Literal["filaments", "recorded"] = "filaments"
    path: str | None = None
    spin_up: float = 120.0
    compile: bool = False
    fast_noise: bool = False
    fused: bool = False

    def to_params(self) -> FilamentParams:
        """The filament parameters alone, for :class:`~plume_rl.physics.FilamentPlume`."""
        return FilamentParams(**{f.name: getattr(self, f.name) for f in fields(FilamentParams)})


@dataclass(frozen=True)
class SourceConfig:
    """Where the source is drawn from per plume (``source:`` section), uniform in a box.

    Attributes:
        x: Range of the source x [m].
        y: Range of the source y [m].
    """

    x: tuple[float, float] = (20.0, 40.0)
    y: tuple[float, float] = (30.0, 70.0)


@dataclass(frozen=True)
class StartConfig:
    """Where the vehicle starts, relative to the source and the plume's mean flow (``start:`` section).

    The start is ``source + d·ê + c·n̂`` with ``ê`` the mean-flow direction and ``n̂`` its normal, ``d`` and ``c``
    uniform in the ranges below, then clipped into the region (less ``margin``). Downstream starts are where the
    plume can be met.

    Attributes:
        downstream: Range of the distance along the mean flow [m].
        crosswind: Range of the offset across it [m].
        margin: Distance kept from the region's edges [m].
    """

    downstream: tuple[float, float] = (20.0, 50.0)
    crosswind: tuple[float, float] = (-10.0, 10.0)
    margin: float = 2.0


@dataclass(frozen=True)
class SensorConfig:
    """The vehicle's sensors (``sensor:`` section).

    Attributes:
        threshold: Concentration at or above which a detection is reported [concentration].
        concentration_noise: Std of additive Gaussian noise on the concentration reading [concentration].
        flow_noise: Std of additive Gaussian noise on each flow component [m/s].
    """

    threshold: float = 0.1
    concentration_noise: float = 0.0
    flow_noise: float = 0.0


@dataclass(frozen=True)
class RewardConfig:
    """Rewards of eq. 28 (``reward:`` section).

    Attributes:
        detection: Reward for a step that ends with a detection.
        no_detection: Reward for a step without one.
        found: Reward for reaching the source (replaces the step reward).
        lost: Reward when no detection has occurred for ``lost_after`` seconds.
        out: Reward for leaving the region.
    """

    detection: float = 1.0
    no_detection: float = 0.0
    found: float = 100.0
    lost: float = -100.0
    out: float = -100.0


@dataclass(frozen=True)
class Scenario:
    """A plume-tracing task.

    Attributes:
        name: Short name.
        description: One line shown in listings.
        region: ``[x_min, x_max, y_min, y_max]`` of the search region [m].
        dt: Env step [s].
        max_steps: Steps before an episode is truncated (``timeout``).
        vehicle_speed: Vehicle speed over ground [m/s].
        success_radius: Distance to the source that counts as found [m].
        lost_after: Time without detection after which the episode ends as ``lost`` [s].
        vehicles_per_plume: Vehicles ``K`` that share each plume realisation.
        episodes_per_plume: Successive episodes a plume realisation serves before it is redrawn (partial resets;
            a full reset, as in the evaluation protocol, always redraws). More than 1 saves spin-ups at ``K = 1``.
        flow: The flow.
        plume: The plume.
        source: Source distribution.
        start: Start distribution.
        sensor: Sensors.
        reward: Rewards.
    """

    name: str = "custom"
    description: str = ""
    region: tuple[float, float, float, float] = (0.0, 100.0, 0.0, 100.0)
    dt: float = 1.0
    max_steps: int = 500
    vehicle_speed: float = 1.0
    success_radius: float = 2.0
    lost_after: float = 60.0
    vehicles_per_plume: int = 1
    episodes_per_plume: int = 1
    flow: FlowConfig = field(default_factory=FlowConfig)
    plume: PlumeConfig = field(default_factory=PlumeConfig)
    source: SourceConfig = field(default_factory=SourceConfig)
    start: StartConfig = field(default_factory=StartConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    base_dir: str = "."  # folder relative paths are taken from; set by the loader

    def __post_init__(self) -> None:
        for name in ("dt", "max_steps", "vehicle_speed", "success_radius", "lost_after"):
            check(name, getattr(self, name), gt=0)
        check("vehicles_per_plume", self.vehicles_per_plume, ge=1)
        check("episodes_per_plume", self.episodes_per_plume, ge=1, integer=True)
        for name in ("threshold", "concentration_noise", "flow_noise"):
            check(f"sensor.{name}", getattr(self.sensor, name), ge=0)
        Rect(*self.region)
        if self.plume.model == "recorded" and not self.plume.path:
            raise ValueError("'plume.path' is required when plume.model is 'recorded'")
        if self.flow.kind == "recorded" and not self.flow.path:
            raise ValueError("'flow.path' is required when flow.kind is 'recorded'")

    @property
    def rect(self) -> Rect:
        """The search region."""
        return Rect(*self.region)


def scenario_dir() -> Path:
    """The folder of the built-in scenario files (the repository's ``envs/``)."""
    return Path(__file__).resolve().parent.parent / "scenarios"


def available_scenarios() -> list[str]:
    """Names of the built-in scenarios."""
    return available_configs(scenario_dir())


def load_scenario(scenario: str | os.PathLike | Scenario = "paper", **overrides: Any) -> Scenario:
    """Loads a scenario by name or path, with optional overrides.

    Args:
        scenario: A built-in name (see :func:`available_scenarios`), a path to a YAML file, or a :class:`Scenario`.
        **overrides: Values that replace the file's; nested sections are given as dicts, e.g.
            ``flow={"speed": 0.5}``.

    Returns:
        The validated scenario.

    Raises:
        FileNotFoundError: If the name or path does not exist.
        ConfigError: If a key is unknown, a value has the wrong type or is invalid; the message names key and file.
    """
    sc, _ = load_config(Scenario, scenario, search_dir=scenario_dir(), what="scenario", overrides=overrides)
    return sc


def _resolve(scenario: Scenario, path: str | None) -> Path:
    """A data path from a scenario, relative paths taken from the scenario file's folder."""
    out = Path(path or "")
    return out if out.is_absolute() else Path(scenario.base_dir) / out


#: Bytes of plume state per filament slot: position (2 x float32), age (float32), the active flag (bool).
SLOT_BYTES = 13


def _machine_bytes() -> int | None:
    """Physical memory of this machine (bytes), ``None`` where the OS does not say."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return None


def check_plume_memory(scenario: Scenario, plumes: int, *, limit_bytes: int | None = None) -> None:
    """Refuses, before anything is allocated, a filament plume whose state alone would not fit in memory.

    The state is ``capacity = ceil(plume.release_rate * plume.max_age)`` ring slots per plume, :data:`SLOT_BYTES` each,
    for ``plumes`` plumes (active and spare). A lower bound of what a run needs (the step's temporaries come on top),
    so it never refuses a configuration that fits.

    Args:
        scenario: The scenario.
        plumes: Plumes simulated at once.
        limit_bytes: The memory to compare with (default: this machine's physical memory).

    Raises:
        ConfigError: If the state exceeds ``limit_bytes``; the message names the keys and the size.
    """
    p = scenario.plume
    limit = _machine_bytes() if limit_bytes is None else limit_bytes
    if p.model != "filaments" or limit is None:
        return
    capacity = math.ceil(p.release_rate * p.max_age)
    need = capacity * plumes * SLOT_BYTES
    if need > limit:
        raise ConfigError(
            f"scenario {scenario.name!r}: plume.release_rate {p.release_rate:g} /s x plume.max_age {p.max_age:g} s = "
            f"{capacity:,} filament slots per plume, x {plumes:,} plumes x {SLOT_BYTES} bytes = {need / 2**30:,.1f} "
            f"GiB of plume state, more than this machine's {limit / 2**30:,.1f} GiB: lower plume.release_rate or "
            "plume.max_age, or simulate fewer plumes (num_envs, vehicles_per_plume)"
        )


def build_plume_model(scenario: Scenario, device: str = "cpu") -> PlumeModel:
    """The physics backend a scenario describes.

    Args:
        scenario: The scenario.
        device: Device of recorded fields.

    Returns:
        A :class:`~plume_rl.physics.FilamentPlume` or :class:`~plume_rl.physics.RecordedPlume`.
    """
    region = scenario.rect
    p = scenario.plume
    horizon = scenario.max_steps * scenario.dt
    if p.model == "recorded":
        return RecordedPlume(load_recording(_resolve(scenario, p.path)), horizon=horizon, device=device)
    f = scenario.flow
    if f.kind == "uniform":
        flow = UniformFlow(speed=f.speed, direction_deg=f.direction_deg)
    elif f.kind == "recorded":
        recording = load_recording(_resolve(scenario, f.path), flow_only=True)
        flow = RecordedFlow(recording, horizon=horizon + p.spin_up, device=device)
    else:
        try:
            flow = FarrellFlow(
                region=region,
                shape=f.grid,
                speed=f.speed,
                direction_deg=f.direction_deg,
                diffusivity=f.diffusivity,
                noise=ColouredNoise(gain=f.noise_gain, damping=f.noise_damping, bandwidth=f.noise_bandwidth),
                substeps=f.substeps,
            )
            flow.check_time_step(scenario.dt)
        except ValueError as e:
            raise ConfigError(f"'flow' in scenario '{scenario.name}': {e}") from e
    try:
        model = FilamentPlume(
            flow, p.to_params(), region, spin_up=p.spin_up, compile=p.compile, fast_noise=p.fast_noise, fused=p.fused
        )
    except ValueError as e:
        raise ConfigError(f"'plume' in scenario '{scenario.name}': {e}") from e
    try:
        model.releases_per_step(scenario.dt)
    except ValueError as e:
        raise ConfigError(f"'plume.release_rate' and 'dt' in scenario '{scenario.name}': {e}") from e
    return model
