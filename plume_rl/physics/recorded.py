"""Recorded plumes and flows: replay a concentration and flow time series from a file.

:class:`RecordedPlume` replays concentration and flow (the whole plume comes from the file); :class:`RecordedFlow`
replays only the flow, behind the :class:`~plume_rl.physics.flow.Flow` interface, so the simulated filaments of
:class:`~plume_rl.physics.filaments.FilamentPlume` can be carried by a measured or computed (CFD, DNS) flow.

File format (``.npz``, written by :func:`save_recording` and ``plume-rl record``):

==========  ===================  ==============================================================
key         shape / type         meaning
==========  ===================  ==============================================================
``c``       ``(T, ny, nx)``      concentration (same units as the simulator's, any float dtype)
``u``       ``(T, ny, nx)``      flow velocity along x (m/s)
``v``       ``(T, ny, nx)``      flow velocity along y (m/s)
``origin``  ``(2,)``             position ``(x, y)`` of grid node ``[:, 0, 0]`` (m)
``spacing`` ``(2,)``             node spacing ``(dx, dy)`` (m), both > 0
``dt``      scalar               time between frames (s), > 0
``source``  ``(2,)``             source position ``(x, y)`` (m)
==========  ===================  ==============================================================

A flow-only file (for :class:`RecordedFlow`) may leave out ``c`` and ``source``.

Node ``[t, j, i]`` sits at ``(origin[0] + i * dx, origin[1] + j * dy)`` at time ``t * dt``. Values between nodes and
frames are interpolated bilinearly in space and linearly in time; outside the grid the nearest edge value is used.
Each episode starts at a time drawn uniformly from the part of the record that leaves room for a full episode.
"""

from __future__ import annotations

import os
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

from plume_rl.files import atomic_write
from plume_rl.physics.grid import Rect, bilinear

__all__ = ["RecordedFlow", "RecordedPlume", "Recording", "load_recording", "save_recording"]

_FIELDS = ("c", "u", "v")


@dataclass(frozen=True)
class Recording:
    """A loaded recording (see the module docstring for the meaning of each field).

    Attributes:
        c: Concentration, shape ``(T, ny, nx)``; ``None`` in a flow-only recording.
        u: Flow along x (m/s), shape ``(T, ny, nx)``.
        v: Flow along y (m/s), shape ``(T, ny, nx)``.
        origin: Position of node ``(0, 0)`` (m).
        spacing: Node spacing ``(dx, dy)`` (m).
        dt: Time between frames (s).
        source: Source position (m); ``None`` in a flow-only recording.
    """

    c: np.ndarray | None
    u: np.ndarray
    v: np.ndarray
    origin: tuple[float, float]
    spacing: tuple[float, float]
    dt: float
    source: tuple[float, float] | None

    @property
    def region(self) -> Rect:
        """The rectangle the grid spans (m)."""
        _, ny, nx = self.u.shape
        x0, y0 = self.origin
        dx, dy = self.spacing
        return Rect(x0, x0 + (nx - 1) * dx, y0, y0 + (ny - 1) * dy)

    @property
    def duration(self) -> float:
        """Time spanned by the frames (s)."""
        return (self.u.shape[0] - 1) * self.dt


def _numbers(data: dict[str, np.ndarray], key: str) -> np.ndarray:
    """``data[key]`` as float64, or an all-NaN array if it does not hold numbers (the caller names file and key)."""
    try:
        return np.asarray(data[key], dtype=np.float64)
    except (TypeError, ValueError):
        return np.full(np.shape(data[key]), np.nan)


def _pair(data: dict[str, np.ndarray], key: str, path: Path) -> tuple[float, float]:
    arr = _numbers(data, key)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{path}: key '{key}' must be 2 finite numbers, got shape {arr.shape}")
    return float(arr[0]), float(arr[1])


def load_recording(path: str | os.PathLike, *, flow_only: bool = False) -> Recording:
    """Loads and validates a recording.

    Args:
        path: An ``.npz`` file in the format of the module docstring.
        flow_only: Require only the flow (``u``, ``v`` and the grid); ``c`` and ``source`` are then not loaded.

    Returns:
        The recording.

    Raises:
        FileNotFoundError: If the file does not exist.
        ValueError: If a key is missing or has the wrong shape, type or value; the message names the file and key.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"recorded plume file not found: {path}")
    try:
        npz = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as e:
        raise ValueError(f"{path}: not a readable .npz archive ({e})") from e
    if not isinstance(npz, np.lib.npyio.NpzFile):
        raise ValueError(f"{path}: not an .npz archive of named arrays (see plume_rl.physics.recorded)")
    data = {}
    with npz:
        for k in npz.files:
            try:
                data[k] = npz[k]
            except (OSError, ValueError, zipfile.BadZipFile) as e:
                raise ValueError(f"{path}: key '{k}' cannot be read ({e})") from e
    fields = _FIELDS[1:] if flow_only else _FIELDS
    required = (*fields, "origin", "spacing", "dt") + (() if flow_only else ("source",))
    missing = [k for k in required if k not in data]
    if missing:
        raise ValueError(f"{path}: missing key(s) {missing}; see plume_rl.physics.recorded for the format")
    shape = data[fields[0]].shape
    for k in fields:
        a = data[k]
        if a.ndim != 3 or a.shape != shape or not np.issubdtype(a.dtype, np.floating):
            raise ValueError(
                f"{path}: key '{k}' must be a float array of shape (T, ny, nx) = {shape}, got {a.dtype} {a.shape}"
            )
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{path}: key '{k}' contains NaN or inf")
    if shape[0] < 2 or shape[1] < 2 or shape[2] < 2:
        raise ValueError(f"{path}: key '{fields[0]}' needs at least 2 frames and 2x2 nodes, got shape {shape}")
    spacing = _pair(data, "spacing", path)
    if min(spacing) <= 0:
        raise ValueError(f"{path}: key 'spacing' must be > 0, got {spacing}")
    dt_arr = _numbers(data, "dt")
    if dt_arr.size != 1 or not (np.isfinite(dt_arr).all() and float(dt_arr.reshape(())) > 0):
        raise ValueError(f"{path}: key 'dt' must be one number > 0, got {data['dt']!r}")
    return Recording(
        c=None if flow_only else data["c"].astype(np.float32),
        u=data["u"].astype(np.float32),
        v=data["v"].astype(np.float32),
        origin=_pair(data, "origin", path),
        spacing=spacing,
        dt=float(dt_arr.reshape(())),
        source=None if flow_only else _pair(data, "source", path),
    )


def save_recording(path: str | os.PathLike, recording: Recording) -> Path:
    """Writes a recording atomically (to a temporary file, then renamed), refusing to overwrite.

    Args:
        path: Destination ``.npz`` file; must not exist.
        recording: What to write.

    Returns:
        The path written.
    """
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"recorded plume files end in .npz, got {path}")
    if recording.c is None or recording.source is None:
        raise ValueError("save_recording needs a full recording (c and source)")
    if path.exists():
        raise FileExistsError(f"{path} exists; refusing to overwrite it")
    return atomic_write(
        path,
        lambda f: np.savez_compressed(
            f,
            c=recording.c,
            u=recording.u,
            v=recording.v,
            origin=np.asarray(recording.origin),
            spacing=np.asarray(recording.spacing),
            dt=np.asarray(recording.dt),
            source=np.asarray(recording.source),
        ),
        overwrite=False,
    )


def _interpolate_in_time(field: torch.Tensor, t: torch.Tensor, dt: float) -> torch.Tensor:
    """Frames ``(T, C, ny, nx)`` at record times ``t`` ``(B,)`` (s), linear between frames, shape ``(B, C, ny, nx)``.

    Times outside the record take the first or last frame.
    """
    t_last = field.shape[0] - 1
    f = (t / dt).clamp(0.0, float(t_last))
    k0 = f.floor().long().clamp(max=max(t_last - 1, 0))
    w = (f - k0).view(-1, 1, 1, 1)
    return field[k0] * (1 - w) + field[(k0 + 1).clamp(max=t_last)] * w


class _Replay:
    """The clock shared by recorded flows and plumes: each row replays the record from its own start ``offset``.

    The state holds ``time`` ``(B,)`` (s since the episode start) and ``offset`` ``(B,)`` (record time at the start,
    s). Start times are drawn uniformly from the part of the record that leaves room for ``horizon`` seconds.
    """

    def __init__(self, recording: Recording, horizon: float, device: torch.device | str) -> None:
        self.recording = recording
        self.region = recording.region
        self.horizon = horizon
        self.device = torch.device(device)
        self._uv = torch.stack([torch.as_tensor(recording.u), torch.as_tensor(recording.v)], dim=1).to(self.device)

    def _clock(self, batch: int, generator: torch.Generator, device: torch.device) -> dict[str, torch.Tensor]:
        room = max(self.recording.duration - self.horizon, 0.0)
        offset = torch.rand(batch, generator=generator, device=device) * room
        return {"time": torch.zeros(batch, device=device), "offset": offset}

    def step(self, state: TensorDict, dt: float, *, generator: torch.Generator) -> TensorDict:
        """Moves the clock on by ``dt`` seconds."""
        out = state.clone(recurse=False)
        out["time"] = state["time"] + dt
        return out

    def _frames(self, state: TensorDict, field: torch.Tensor) -> torch.Tensor:
        return _interpolate_in_time(field, state["offset"] + state["time"], self.recording.dt)

    def velocity(self, state: TensorDict, points: torch.Tensor) -> torch.Tensor:
        """Flow velocity (m/s) at ``points`` (m, ``(B, P, 2)``), shape ``(B, P, 2)``."""
        return bilinear(self._frames(state, self._uv), points, self.recording.origin, self.recording.spacing)

    def mean_velocity(self, state: TensorDict) -> torch.Tensor:
        """Spatial mean of the recorded flow at each row's current time (m/s), shape ``(B, 2)``."""
        return self._frames(state, self._uv).mean(dim=(-2, -1))


class RecordedFlow(_Replay):
    """A recorded flow behind the :class:`~plume_rl.physics.flow.Flow` interface (filaments are still simulated).

    Args:
        recording: The data (``c`` and ``source`` are not used).
        horizon: Longest episode plus spin-up (s); start times are drawn so that it fits in the record when possible.
        device: Device the fields are kept on.
    """

    def __init__(self, recording: Recording, horizon: float = 0.0, device: torch.device | str = "cpu") -> None:
        super().__init__(recording, horizon, device)

    def init(self, batch: int, *, generator: torch.Generator, device: torch.device) -> TensorDict:
        """``batch`` replays starting at random record times."""
        return TensorDict(self._clock(batch, generator, device), batch_size=[batch], device=device)


class RecordedPlume(_Replay):
    """Replays a :class:`Recording` as a plume model with the same interface as the filament plume.

    The state holds ``time``, ``offset`` (see the replay clock) and ``source`` ``(B, 2)``.

    Args:
        recording: The data.
        horizon: Longest episode (s); start times are drawn so that it fits in the record when possible.
        device: Device the fields are kept on.
    """

    def __init__(self, recording: Recording, horizon: float = 0.0, device: torch.device | str = "cpu") -> None:
        if recording.c is None or recording.source is None:
            raise ValueError("RecordedPlume needs a recording with concentration 'c' and 'source'")
        super().__init__(recording, horizon, device)
        self.spin_up_time = 0.0
        self._c = torch.as_tensor(recording.c, device=self.device).unsqueeze(1)  # (T, 1, ny, nx)

    def reset(
        self,
        batch: int,
        *,
        dt: float,
        generator: torch.Generator,
        device: torch.device,
        source: torch.Tensor | None = None,
        spin_up: bool = True,
        alongside: TensorDict | None = None,
    ) -> TensorDict:
        """Episode starts at random times of the record; the source is the recorded one.

        Args:
            batch: Number of plumes.
            dt: The env step (s); unused, the record is interpolated in time.
            generator: Source of randomness for the start times.
            device: Device of the state.
            source: Must be ``None``: a recorded plume's source is fixed by the file.
            spin_up: Unused: a recording needs no spin-up.
            alongside: Unused: every row replays the record on its own clock.
        """
        if source is not None:
            raise ValueError("RecordedPlume: the source position comes from the file and cannot be drawn")
        state = self._clock(batch, generator, device)
        state["source"] = torch.tensor(self.recording.source, device=device).expand(batch, 2).clone()
        return TensorDict(state, batch_size=[batch], device=device)

    def concentration(self, state: TensorDict, points: torch.Tensor) -> torch.Tensor:
        """Concentration at ``points`` (m, ``(B, P, 2)``), shape ``(B, P)``."""
        frames = self._frames(state, self._c)
        return bilinear(frames, points, self.recording.origin, self.recording.spacing)[..., 0]

    def source(self, state: TensorDict) -> torch.Tensor:
        """Source positions (m), shape ``(B, 2)``."""
        return state["source"]
