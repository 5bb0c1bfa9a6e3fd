"""Moth-inspired surge/cast plume tracing (Li, Farrell, Pang & Arrieta 2006, IEEE T-RO 22(2)).

Every vehicle runs its own three-state machine, from its own measurements only (flow, detection, position, time):

* **find plume** — before the first detection: zigzag across the (running-mean) flow, legs at ``±find_angle`` from
  upflow, so that the vehicle sweeps crosswind while it works its way upflow. The first leg lasts half as long as the
  others so that the sweep is centred on the start, and goes to the side of upflow that the vehicle's (random)
  initial heading points to; once the vehicle has moved, to the side its held heading points to (the same for
  surge/cast's own paths; a learner it labels that set off the other way is told to carry on there, not to turn
  round); legs grow by ``find_growth``.
* **track-in / surge** — within ``lambda_`` seconds of the last detection: head against the flow measured right now,
  offset by ``surge_offset`` towards the side on which the plume was last re-acquired (the plume's centre lies on the
  side the vehicle was casting towards when it hit the plume's edge).
* **track-out / cast** — once ``lambda_`` seconds pass without a detection: cast across the running-mean flow,
  alternating sides, legs of ``cast_leg · cast_growth^k`` seconds (the first one towards the side of the last
  re-acquisition). The legs make ``cast_angle`` with upflow: above ``π/2`` they drift back downflow, where the plume
  that was just lost is carried. While the vehicle is more than ``cast_return`` metres upflow of the last detection
  point, the legs make ``cast_angle_back`` (more downflow) with upflow instead: a vehicle that overshot the source is
  brought back to where the plume is, just downstream of it.

Any detection returns the vehicle to surge and restarts the casting sequence. The tuned defaults and what they score
are in :class:`SurgeCastPolicy`.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase

from plume_rl.physics.geometry import upflow_heading, wrap_angle
from plume_rl.policies.base import PlumePolicy

__all__ = ["SurgeCastPolicy"]

#: Modes of the state machine, as stored in :attr:`SurgeCastPolicy.mode`.
FIND, SURGE, CAST = 0, 1, 2


class SurgeCastPolicy(PlumePolicy):
    """Surge upflow on detection, cast crosswind with growing legs after losing the plume, zigzag before finding it.

    State, one entry per batch row (tensors of shape ``(B,)`` unless noted; allocated on the first call and whenever
    the batch size changes): :attr:`mode` (``0`` find, ``1`` surge, ``2`` cast), the last detection time and point,
    the side of the last re-acquisition, the current cast/zigzag side, leg end time and leg count, and the running-mean
    flow.

    The defaults were tuned briefly on ``paper`` (64 envs, env seed 0, 128-256 episodes; every variant tried scored
    0.98-1.00, so they sit on a plateau): success 0.988 in 45 steps on average (``UpflowPolicy``: 0.20), 1.00 on
    ``steady`` (``UpflowPolicy``: 0.18). The cast's return to the last detection point is what turns overshoots of the
    source into second passes over it. (Tuning figures, on training seeds; the evaluation figures are in
    ``docs/baselines.md``.)

    Args:
        env: The env the policy runs in (base env or a ``TransformedEnv`` around it); its scenario gives ``dt``.
        lambda_: Time after the last detection during which the vehicle keeps surging (s).
        surge_offset: Heading offset during surge towards the side of the last re-acquisition (rad).
        find_angle: Angle of the find-plume zigzag legs from upflow (rad).
        find_leg: Duration of a full find-plume leg (s); the first is half of it.
        find_growth: Growth factor of successive find-plume legs.
        cast_angle: Angle of the cast legs from upflow (rad); ``π/2`` is crosswind, more drifts downflow.
        cast_leg: Duration of the first cast leg (s).
        cast_growth: Growth factor of successive cast legs.
        cast_return: Distance upflow of the last detection point beyond which the legs turn back downflow (m);
            ``inf`` disables the return.
        cast_angle_back: Angle of the cast legs from upflow while returning (rad).
        flow_tau: Time constant of the running-mean flow used for zigzag and cast directions (s).
    """

    def __init__(
        self,
        env: EnvBase,
        *,
        lambda_: float = 2.0,
        surge_offset: float = 0.0,
        find_angle: float = math.radians(70.0),
        find_leg: float = 16.0,
        find_growth: float = 1.2,
        cast_angle: float = math.radians(100.0),
        cast_leg: float = 4.0,
        cast_growth: float = 1.5,
        cast_return: float = 4.0,
        cast_angle_back: float = math.radians(135.0),
        flow_tau: float = 10.0,
    ) -> None:
        super().__init__()
        if lambda_ < 0 or cast_leg <= 0 or find_leg <= 0 or flow_tau <= 0:
            raise ValueError("lambda_ must be >= 0 and cast_leg, find_leg, flow_tau > 0")
        if cast_growth < 1 or find_growth < 1:
            raise ValueError("cast_growth and find_growth must be >= 1")
        scenario = getattr(env, "base_env", env).scenario
        self.dt = float(scenario.dt)
        self.lambda_ = float(lambda_)
        self.surge_offset = float(surge_offset)
        self.find_angle = float(find_angle)
        self.find_leg = float(find_leg)
        self.find_growth = float(find_growth)
        self.cast_angle = float(cast_angle)
        self.cast_leg = float(cast_leg)
        self.cast_growth = float(cast_growth)
        self.cast_return = float(cast_return)
        self.cast_angle_back = float(cast_angle_back)
        self.flow_tau = float(flow_tau)
        # per-row state, allocated on the env's device by the first reset
        self.mode: torch.Tensor | None = None  # (B,) long: FIND, SURGE, CAST
        self.last_time = torch.empty(0, device="cpu")  # (B,) s, time of the last detection
        self.last_point = torch.empty(0, 2, device="cpu")  # (B, 2) m, last detection point
        self.side = torch.empty(0, device="cpu")  # (B,) ±1, side of the last re-acquisition
        self.sign = torch.empty(0, device="cpu")  # (B,) ±1, side of the current zigzag / cast leg
        self.leg_end = torch.empty(0, device="cpu")  # (B,) s, end of the current leg
        self.legs = torch.empty(0, device="cpu")  # (B,) long, legs completed in the current zigzag / cast sequence
        self.mean_flow = torch.empty(0, 2, device="cpu")  # (B, 2) m/s, running-mean flow

    # ------------------------------------------------------------------ state
    def _allocate(self, td: TensorDictBase) -> None:
        pos = td.get("position")
        b, dev = pos.shape[0], pos.device
        self.mode = torch.zeros(b, dtype=torch.long, device=dev)
        self.last_time = torch.zeros(b, device=dev)
        self.last_point = pos.clone()
        self.side = torch.ones(b, device=dev)
        self.sign = torch.ones(b, device=dev)
        self.leg_end = torch.zeros(b, device=dev)
        self.legs = torch.zeros(b, dtype=torch.long, device=dev)
        self.mean_flow = td.get("flow").clone()

    def reset_rows(self, mask: torch.Tensor, tensordict: TensorDictBase) -> None:
        """Returns rows ``mask`` ``(B,)`` to *find plume*, with the first zigzag leg starting now."""
        if self.mode is None or self.mode.shape[0] != mask.shape[0]:
            self._allocate(tensordict)
            mask = torch.ones_like(mask)
        t = tensordict.get("time").reshape(-1)
        pos, flow = tensordict.get("position"), tensordict.get("flow")
        m2 = mask.unsqueeze(-1)
        self.mode = torch.where(mask, FIND, self.mode)
        self.last_time = torch.where(mask, t, self.last_time)
        self.last_point = torch.where(m2, pos, self.last_point)
        self.side = torch.where(mask, 1.0, self.side)
        # first zigzag leg: half a leg, towards the side of upflow the vehicle's random initial heading points to;
        # a function of what the vehicle observes, not of its row in the batch, so that a learner can imitate it
        up = upflow_heading(flow)
        cross = torch.sin(tensordict.get("heading").reshape(-1) - up)
        first = torch.where(cross >= 0, 1.0, -1.0)
        self.sign = torch.where(mask, first, self.sign)
        self.leg_end = torch.where(mask, t + 0.5 * self.find_leg, self.leg_end)
        self.legs = torch.where(mask, 0, self.legs)
        self.mean_flow = torch.where(m2, flow, self.mean_flow)

    # ------------------------------------------------------------------ policy
    def act(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Advances every row's state machine by one observation and returns the heading (rad), shape ``(B, 1)``."""
        if self.mode is None or self.mode.shape[0] != tensordict.batch_size[0]:
            self.reset_rows(torch.ones(tensordict.batch_size[0], dtype=torch.bool), tensordict)
        t = tensordict.get("time").reshape(-1)
        pos, flow = tensordict.get("position"), tensordict.get("flow")
        detected = tensordict.get("detection").reshape(-1) > 0.5

        alpha = 1.0 - math.exp(-self.dt / self.flow_tau)
        self.mean_flow = self.mean_flow + alpha * (flow - self.mean_flow)
        up_now = upflow_heading(flow)
        up_mean = upflow_heading(self.mean_flow)

        # a detection: surge; a re-acquisition while casting sets the side the plume lies on
        self.side = torch.where(detected & (self.mode == CAST), self.sign, self.side)
        self.last_time = torch.where(detected, t, self.last_time)
        self.last_point = torch.where(detected.unsqueeze(-1), pos, self.last_point)
        self.mode = torch.where(detected, SURGE, self.mode)

        # surge ran out: start casting, the first leg towards the side of the last re-acquisition
        start_cast = (self.mode == SURGE) & (t - self.last_time > self.lambda_ + 1e-6)
        self.mode = torch.where(start_cast, CAST, self.mode)
        self.sign = torch.where(start_cast, self.side, self.sign)
        self.legs = torch.where(start_cast, 0, self.legs)
        self.leg_end = torch.where(start_cast, t + self.cast_leg, self.leg_end)

        # on the first zigzag leg, once the vehicle has moved, the side is the one its held heading points to: for
        # surge/cast's own paths the side it chose at reset; for a learner it labels (DAgger) that started on the other
        # side of upflow, "carry on and alternate from there", not "turn round" (labels it can follow from its past)
        moved = (self.mode == FIND) & (self.legs == 0) & (t > self.last_time + 1e-6)
        held = torch.sin(tensordict.get("heading").reshape(-1) - up_mean)
        self.sign = torch.where(moved & (held != 0), torch.sign(held), self.sign)

        # legs that ended flip side and grow
        cast, find = self.mode == CAST, self.mode == FIND
        turn = (cast | find) & (t >= self.leg_end - 1e-6)
        self.legs = torch.where(turn, self.legs + 1, self.legs)
        self.sign = torch.where(turn, -self.sign, self.sign)
        base = torch.where(cast, torch.full_like(t, self.cast_leg), torch.full_like(t, self.find_leg))
        growth = torch.where(cast, torch.full_like(t, self.cast_growth), torch.full_like(t, self.find_growth))
        self.leg_end = torch.where(turn, t + base * growth.pow(self.legs.to(t.dtype)), self.leg_end)

        # cast legs drift downflow; far upflow of the last detection point they turn back towards it
        e_up = torch.stack([up_mean.cos(), up_mean.sin()], dim=-1)
        ahead = ((pos - self.last_point) * e_up).sum(-1)  # m upflow of the last detection point
        cast_angle = torch.where(ahead > self.cast_return, self.cast_angle_back, self.cast_angle)

        heading = torch.where(
            self.mode == SURGE,
            up_now + self.surge_offset * self.side,
            torch.where(cast, up_mean + self.sign * cast_angle, up_mean + self.sign * self.find_angle),
        )
        return wrap_angle(heading).unsqueeze(-1)
