"""Observation transforms: the paper's observable state, a history of (o, a) pairs, and the standard stack.

The paper (Section V-B) defines the observable state ``o = (v_flow, dir_agent, Δt_last, v_last_agent)``: the local
flow velocity, the vehicle's course over the last period, the time since the last detection, and the last action.
:class:`PlumeFeatures` computes the last three from the raw env output (``flow`` is already there);
:func:`standard_transforms` concatenates them with the concentration and detection into one ``observation`` vector.
:class:`ObservationActionHistory` exposes the last ``k`` ``(o, a)`` pairs for memoryless policies (the paper's DDPG
baseline).

Optional features (:data:`EXTRA_FEATURES`) go beyond the paper's observable state; a recipe asks for them with
``env.extra_features``, and they are appended after the standard ones.

Both transforms are stateful; they keep their state per batch row and refresh only the rows a partial reset names.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs import (
    CatTensors,
    Compose,
    EnvBase,
    InitTracker,
    ObservationNorm,
    RewardSum,
    Transform,
    TransformedEnv,
)

__all__ = [
    "EXTRA_FEATURES",
    "OBSERVATION_FEATURES",
    "ObservationActionHistory",
    "PlumeFeatures",
    "check_extra_features",
    "feature_scales",
    "observation_features",
    "stack_kwargs",
    "standard_transforms",
]

#: The entries concatenated, in this order, into the standard ``observation`` vector, with their widths.
OBSERVATION_FEATURES: tuple[tuple[str, int], ...] = (
    ("flow", 2),  # v_flow (m/s)
    ("course", 2),  # dir_agent: unit vector of the displacement over the last window
    ("time_since_detection", 1),  # Δt_last (s)
    ("last_action", 2),  # v_last_agent: (cos, sin) of the heading held in the last step
    ("log_concentration", 1),  # log(1 + c / threshold)
    ("detection", 1),  # 1.0 above threshold
)

#: Optional features, not in the paper's observable state, with their widths; appended in the order asked for.
EXTRA_FEATURES: dict[str, int] = {
    # 1.0 once the vehicle has detected the plume in this episode: before it, time_since_detection counts from the
    # start, so a vehicle still searching and one that has just lost the plume read the same otherwise
    "ever_detected": 1,
    # (x, y) of the vehicle from the point of its last detection (from its start point before the first), in m,
    # scaled by the distance it covers in lost_after: dead reckoning, as an AUV's navigation gives it; a search's
    # and a cast's spatial memory beyond the history's few steps
    "detection_offset": 2,
}


def check_extra_features(extra_features: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """The names as a tuple, each known (:data:`EXTRA_FEATURES`) and given once.

    Raises:
        ValueError: Naming the first unknown or repeated feature.
    """
    names = tuple(extra_features)
    for i, name in enumerate(names):
        if name not in EXTRA_FEATURES:
            raise ValueError(f"extra_features: unknown feature {name!r}; known: {sorted(EXTRA_FEATURES)}")
        if name in names[:i]:
            raise ValueError(f"extra_features: {name!r} is given twice")
    return names


def observation_features(extra_features: tuple[str, ...] | list[str] = ()) -> tuple[tuple[str, int], ...]:
    """The entries of the ``observation`` vector with their widths: :data:`OBSERVATION_FEATURES`, then the extras."""
    return OBSERVATION_FEATURES + tuple((k, EXTRA_FEATURES[k]) for k in check_extra_features(extra_features))


def _reset_mask(transform: Transform, tensordict: TensorDictBase | None, batch: int) -> torch.Tensor | None:
    """The rows a reset refreshes, shape ``(B,)``, or ``None`` for all of them."""
    if tensordict is None:
        return None
    key = transform.parent.reset_keys[0] if transform.parent is not None else "_reset"
    reset = tensordict.get(key, None)
    return None if reset is None else reset.reshape(batch)


class PlumeFeatures(Transform):
    """The paper's observable-state features from the raw env output.

    Writes ``course`` ``(B, 2)`` (unit vector of the displacement over the last ``window`` steps, zero before the
    vehicle has moved), ``time_since_detection`` ``(B, 1)`` (s; 0 at reset), ``last_action`` ``(B, 2)`` (``cos``,
    ``sin`` of the heading held during the last step) and ``log_concentration`` ``(B, 1)`` (``log(1 + c/threshold)``);
    and each of ``extra_features`` asked for: ``ever_detected`` ``(B, 1)`` (1.0 from the first detection of the
    episode on, the reset's own reading included) and ``detection_offset`` ``(B, 2)`` (m; the position less that of
    the last detection, or of the reset before the first; unscaled here, :func:`feature_scales` scales it).

    Args:
        threshold: Detection threshold used to scale the concentration (concentration units).
        window: Steps over which the course is measured.
        extra_features: Names from :data:`EXTRA_FEATURES` to write as well.
    """

    def __init__(self, threshold: float, window: int = 5, extra_features: tuple[str, ...] | list[str] = ()) -> None:
        if window < 1:
            raise ValueError(f"PlumeFeatures.window must be >= 1, got {window}")
        if threshold <= 0:
            raise ValueError(f"PlumeFeatures.threshold must be > 0, got {threshold}")
        self.extra_features = check_extra_features(extra_features)
        super().__init__(
            in_keys=["position", "heading", "detection", "time", "concentration"],
            out_keys=["course", "time_since_detection", "last_action", "log_concentration", *self.extra_features],
        )
        self.threshold = threshold
        self.window = window
        self._track: torch.Tensor | None = None  # (B, window + 1, 2) past positions, oldest first
        self._since: torch.Tensor | None = None  # (B, 1) s
        self._last_time: torch.Tensor | None = None  # (B, 1) s
        self._ever: torch.Tensor | None = None  # (B, 1) 1.0 once detected this episode
        self._anchor: torch.Tensor | None = None  # (B, 2) m, the last detection point (the start before the first)
        self._counts_detections = "ever_detected" in self.extra_features
        self._anchors = "detection_offset" in self.extra_features

    def _write(self, td: TensorDictBase) -> TensorDictBase:
        disp = self._track[:, -1] - self._track[:, 0]
        norm = disp.norm(dim=-1, keepdim=True)
        course = torch.where(norm > 1e-6, disp / norm.clamp_min(1e-6), torch.zeros_like(disp))
        heading = td.get("heading")
        td.set("course", course)
        td.set("time_since_detection", self._since.clone())
        td.set("last_action", torch.cat([heading.cos(), heading.sin()], dim=-1))
        td.set("log_concentration", torch.log1p(td.get("concentration") / self.threshold))
        if self._counts_detections:
            td.set("ever_detected", self._ever.clone())
        if self._anchors:
            td.set("detection_offset", self._track[:, -1] - self._anchor)
        return td

    def _reset(self, tensordict: TensorDictBase | None, tensordict_reset: TensorDictBase) -> TensorDictBase:
        pos, t = tensordict_reset.get("position"), tensordict_reset.get("time")
        b = pos.shape[0]
        mask = _reset_mask(self, tensordict, b)
        track = pos.unsqueeze(1).expand(b, self.window + 1, 2)
        ever = (tensordict_reset.get("detection") > 0.5).to(t.dtype) if self._counts_detections else None
        if self._track is None or self._track.shape[0] != b or mask is None:
            self._track = track.clone()
            self._since = torch.zeros_like(t)
            self._last_time = t.clone()
            self._ever = ever
            self._anchor = pos.clone() if self._anchors else None
        else:
            self._track = torch.where(mask.view(b, 1, 1), track, self._track)
            self._since = torch.where(mask.view(b, 1), torch.zeros_like(t), self._since)
            self._last_time = torch.where(mask.view(b, 1), t, self._last_time)
            if ever is not None:
                self._ever = torch.where(mask.view(b, 1), ever, self._ever)
            if self._anchors:
                self._anchor = torch.where(mask.view(b, 1), pos, self._anchor)
        return self._write(tensordict_reset)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        pos, t = next_tensordict.get("position"), next_tensordict.get("time")
        detected = next_tensordict.get("detection") > 0.5
        self._track = torch.cat([self._track[:, 1:], pos.unsqueeze(1)], dim=1)
        self._since = torch.where(detected, torch.zeros_like(t), self._since + (t - self._last_time))
        self._last_time = t.clone()
        if self._counts_detections:
            self._ever = torch.maximum(self._ever, detected.to(t.dtype))
        if self._anchors:
            self._anchor = torch.where(detected, pos, self._anchor)
        return self._write(next_tensordict)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError("PlumeFeatures is stateful: use it inside a TransformedEnv, not on stored data")

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        """Adds the four feature entries and the extras."""
        batch, dev = observation_spec.shape, observation_spec.device
        for key, width in (
            ("course", 2),
            ("time_since_detection", 1),
            ("last_action", 2),
            ("log_concentration", 1),
            *((k, EXTRA_FEATURES[k]) for k in self.extra_features),
        ):
            observation_spec[key] = Unbounded(shape=(*batch, width), dtype=torch.float32, device=dev)
        return observation_spec


class ObservationActionHistory(Transform):
    """The last ``length`` ``(o, a)`` pairs, flattened, for memoryless policies.

    At time ``t`` the entry ``history`` holds ``[(o_{t-k}, a_{t-k}), ..., (o_{t-1}, a_{t-1})]``, oldest first, each
    pair the concatenation of the observation vector and the action; missing pairs (early in an episode) are zeros,
    as in the paper. Shape ``(B, length · (obs_dim + act_dim))``.

    Args:
        length: Number of pairs ``k``.
        in_key: The observation vector.
        action_key: The action.
        out_key: Where the history is written.
    """

    def __init__(
        self, length: int, in_key: str = "observation", action_key: str = "action", out_key: str = "history"
    ) -> None:
        if length < 1:
            raise ValueError(f"ObservationActionHistory.length must be >= 1, got {length}")
        super().__init__(in_keys=[in_key], out_keys=[out_key])
        self.length = length
        self.action_key = action_key
        self._hist: torch.Tensor | None = None  # (B, length, obs_dim + act_dim)

    def _dims(self) -> tuple[int, int]:
        obs = self.parent.output_spec["full_observation_spec"][self.in_keys[0]]
        act = self.parent.full_action_spec[self.action_key]
        return obs.shape[-1], act.shape[-1]

    def _reset(self, tensordict: TensorDictBase | None, tensordict_reset: TensorDictBase) -> TensorDictBase:
        obs = tensordict_reset.get(self.in_keys[0])
        b = obs.shape[0]
        d = obs.shape[-1] + self._dims()[1]
        mask = _reset_mask(self, tensordict, b)
        zeros = torch.zeros(b, self.length, d, dtype=obs.dtype, device=obs.device)
        if self._hist is None or self._hist.shape[0] != b or mask is None:
            self._hist = zeros
        else:
            self._hist = torch.where(mask.view(b, 1, 1), zeros, self._hist)
        tensordict_reset.set(self.out_keys[0], self._hist.flatten(1))
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        pair = torch.cat([tensordict.get(self.in_keys[0]), tensordict.get(self.action_key)], dim=-1)
        self._hist = torch.cat([self._hist[:, 1:], pair.unsqueeze(1)], dim=1)
        next_tensordict.set(self.out_keys[0], self._hist.flatten(1))
        return next_tensordict

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError("ObservationActionHistory is stateful: use it inside a TransformedEnv")

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        """Adds the ``history`` entry."""
        obs = observation_spec[self.in_keys[0]]
        act_dim = self.parent.full_action_spec[self.action_key].shape[-1] if self.parent is not None else 1
        width = self.length * (obs.shape[-1] + act_dim)
        observation_spec[self.out_keys[0]] = Unbounded(
            shape=(*observation_spec.shape, width), dtype=obs.dtype, device=observation_spec.device
        )
        return observation_spec


def feature_scales(
    flow_speed: float,
    lost_after: float,
    device: torch.device | str = "cpu",
    extra_features: tuple[str, ...] | list[str] = (),
    vehicle_speed: float = 1.0,
) -> torch.Tensor:
    """Physical scales that bring each entry of the standard observation vector to order one.

    Args:
        flow_speed: Typical flow speed (m/s).
        lost_after: The scenario's lost timeout (s).
        device: Device of the result.
        extra_features: The extras appended to the vector (:data:`EXTRA_FEATURES`): ``ever_detected`` is of order
            one already; ``detection_offset`` is scaled by ``vehicle_speed · lost_after``, the farthest a vehicle
            gets from its last detection point before it is lost.
        vehicle_speed: The vehicle's speed over ground (m/s).

    Returns:
        Scales, shape ``(9 + extras,)``, in the order of :func:`observation_features`.
    """
    speed = max(flow_speed, 1e-3)
    extra_scale = {"ever_detected": 1.0, "detection_offset": max(vehicle_speed * lost_after, 1e-3)}
    extra = [extra_scale[k] for k in check_extra_features(extra_features) for _ in range(EXTRA_FEATURES[k])]
    return torch.tensor([speed, speed, 1.0, 1.0, lost_after, 1.0, 1.0, 1.0, 1.0, *extra], device=device)


def stack_kwargs(history: int, window: int, extra_features: tuple[str, ...] | list[str] = ()) -> dict[str, Any]:
    """The keyword arguments of :func:`standard_transforms` for a stack, as policy files and demonstrations record them.

    ``extra_features`` (a list) is there only when there are any, so files of the standard stack stay as they were.
    """
    out: dict[str, Any] = {"history": history, "window": window}
    if extra_features:
        out["extra_features"] = list(check_extra_features(extra_features))
    return out


def standard_transforms(
    env: EnvBase,
    *,
    history: int = 0,
    window: int = 5,
    normalize: bool = True,
    extra_features: tuple[str, ...] | list[str] = (),
) -> TransformedEnv:
    """Wraps a :class:`~plume_rl.envs.PlumeTracingEnv` in the standard observation stack.

    The stack is :class:`PlumeFeatures` → ``CatTensors`` into ``observation`` (:data:`OBSERVATION_FEATURES`, 9
    entries, then ``extra_features``; the raw keys are kept) → ``ObservationNorm`` with fixed physical scales
    (:func:`feature_scales`; no data needed, identical across runs) → optionally :class:`ObservationActionHistory` →
    ``InitTracker`` (``is_init``, needed by recurrent policies) → ``RewardSum`` (``episode_reward``).

    Args:
        env: The base env.
        history: Number of ``(o, a)`` pairs in ``history`` (0: no history entry).
        window: Steps over which the course is measured.
        normalize: Apply the fixed physical scaling to ``observation``.
        extra_features: Optional features appended to ``observation`` (:data:`EXTRA_FEATURES`).

    Returns:
        The transformed env.
    """
    sc = env.scenario
    extra = check_extra_features(extra_features)
    transforms: list[Transform] = [
        PlumeFeatures(threshold=max(sc.sensor.threshold, 1e-12), window=window, extra_features=extra),
        CatTensors([k for k, _ in observation_features(extra)], out_key="observation", del_keys=False, sort=False),
    ]
    if normalize:
        rows = getattr(env, "row_scenarios", None)  # a scenario mixture: each row is scaled by its own scenario
        if rows is None:
            scale = feature_scales(sc.flow.speed, sc.lost_after, env.device, extra, sc.vehicle_speed)
        else:
            scale = torch.stack(
                [feature_scales(r.flow.speed, r.lost_after, env.device, extra, r.vehicle_speed) for r in rows]
            )
        transforms.append(ObservationNorm(loc=torch.zeros_like(scale), scale=1.0 / scale, in_keys=["observation"]))
    if history:
        transforms.append(ObservationActionHistory(history))
    transforms += [InitTracker(), RewardSum()]
    return TransformedEnv(env, Compose(*transforms))
