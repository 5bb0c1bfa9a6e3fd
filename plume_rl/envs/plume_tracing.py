"""The plume-tracing environment: a thin TorchRL shell around the batched physics core."""

from __future__ import annotations

import math
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from plume_rl.envs.scenario import Scenario, build_plume_model, check_plume_memory, load_scenario
from plume_rl.physics import PlumeModel, draw_sources, wrap_angle

__all__ = ["OUTCOMES", "PlumeTracingEnv", "plume_tracing_specs"]

#: Episode outcomes, indexed by the ``outcome`` entry (0 while the episode runs).
OUTCOMES: tuple[str, ...] = ("running", "found", "lost", "out", "timeout")


class PlumeTracingEnv(EnvBase):
    """An AUV tracing a chemical plume to its source (Hu, Song & Chen 2019, Sections III and VI-A).

    ## Description
    A source on the seafloor releases filaments (eq. 2-3) into a turbulent flow. The vehicle moves at constant speed
    over ground in a 2-D rectangle and chooses its heading every step; it senses the concentration and the flow
    velocity where it is, and knows its own position (navigation). ``B = P · K`` vehicles run at once: ``P`` plume
    realisations, each shared by ``K`` vehicles (``vehicles_per_plume``), so one plume simulation serves ``K``
    episodes.

    ## Action
    ``action``, shape ``(B, 1)``: the heading (rad, anticlockwise from +x) in ``[-π, π]``.

    ## Observation
    ========================  ========  ==================================================================
    key                       shape     meaning
    ========================  ========  ==================================================================
    ``position``              (B, 2)    vehicle position (m)
    ``heading``               (B, 1)    heading held during the last step (rad); random at reset
    ``flow``                  (B, 2)    flow velocity at the vehicle (m/s), with sensor noise
    ``concentration``         (B, 1)    concentration reading, with sensor noise, clipped at 0
    ``detection``             (B, 1)    1.0 if the reading is at or above the threshold, else 0.0
    ``time``                  (B, 1)    time since the episode started (s)
    ``outcome``               (B, 1)    0 running, 1 found, 2 lost, 3 out, 4 timeout (see :data:`OUTCOMES`)
    ``("truth", "source")``   (B, 2)    the source position (m): ground truth for evaluation and plots,
                                        not for policies
    ``("vehicle", "since")``  (B, 1)    time since the last detection (s; 0 at reset): the ``lost`` timer
    ``("vehicle", "steps")``  (B, 1)    steps taken in the episode (int64): the time limit's counter
    ========================  ========  ==================================================================

    ## State
    The vehicles' state lives in the tensordict, as in TorchRL's ``PendulumEnv``: ``_step`` reads ``position``,
    ``time`` and the ``vehicle`` entries of its input (the ``state_spec``) and writes their new values, and
    ``_reset`` writes them for the rows it resets. The ``vehicle`` entries are the env's bookkeeping, not
    observations for policies. The env object holds the plumes (the physics core's TensorDict,
    :attr:`plume_state`, shared by the ``K`` vehicles of a plume and by the spares) and the generator.

    ## Reward (eq. 28, every value configurable in the scenario's ``reward:`` section)
    ``found`` (+100) on reaching the source within ``success_radius`` during the step; ``out`` (-100) on leaving
    the region; ``lost`` (-100) once ``lost_after`` seconds pass without a detection; otherwise ``detection`` (+1)
    or ``no_detection`` (0).

    ## Termination and truncation
    ``terminated`` is set by found, out and lost; ``truncated`` by reaching ``max_steps`` (outcome ``timeout``).

    ## Starting state
    On each reset the source is drawn from the scenario's ``source`` box, the flow realisation is drawn anew and the
    plume is spun up for ``plume.spin_up`` seconds; the vehicle starts downstream of the source (``start``). With
    ``K > 1``, a plume is redrawn only when all its ``K`` vehicles reset together (e.g. on a full reset); a vehicle
    that resets alone restarts on its running plume. With the scenario's ``episodes_per_plume`` ``E > 1``, a plume
    whose vehicles reset together in a partial reset is redrawn only every ``E``-th time: the next episode starts
    anew (start, heading, timers) on the running plume, whose source stays. A full reset always redraws every plume.

    Spinning up a plume takes ``spin_up / dt`` physics steps. So that a partial reset does not stall the batch, the
    env simulates ``spare_plumes`` extra plumes alongside the active ones, in the same batched step; a reset plume is
    replaced by a spare that has run for at least ``spin_up`` seconds, and that spare's row starts a fresh plume. If
    no spare is ready, the plume is spun up on the spot (correct, only slower) and the pool grows.

    Args:
        scenario: A :class:`Scenario`, a built-in name or a YAML path.
        num_plumes: Number of independent plume realisations ``P``.
        vehicles_per_plume: ``K``; defaults to the scenario's.
        device: Torch device.
        seed: Seed of the env's generator; ``None`` seeds it from the OS (nondeterministic), leaving torch's global
            generator untouched.
        spare_plumes: Plumes simulated ahead for partial resets; default ``ceil(P / episodes_per_plume)`` when
            ``K == 1`` and the plume needs a spin-up, else 0. The pool grows (up to ``4 P``) when resets outpace it.
    """

    batch_locked = True

    def __init__(
        self,
        scenario: Scenario | str = "paper",
        num_plumes: int = 1,
        vehicles_per_plume: int | None = None,
        *,
        device: torch.device | str = "cpu",
        seed: int | None = None,
        spare_plumes: int | None = None,
    ) -> None:
        self.scenario = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        if num_plumes < 1:
            raise ValueError(f"num_plumes must be >= 1, got {num_plumes}")
        self.num_plumes = num_plumes
        self.vehicles_per_plume = vehicles_per_plume or self.scenario.vehicles_per_plume
        if self.vehicles_per_plume < 1:
            raise ValueError(f"vehicles_per_plume must be >= 1, got {self.vehicles_per_plume}")
        super().__init__(device=device, batch_size=torch.Size([num_plumes * self.vehicles_per_plume]))
        self.model: PlumeModel = build_plume_model(self.scenario, device=str(self.device))
        if spare_plumes is None:
            needs = self.vehicles_per_plume == 1 and self.model.spin_up_time > 0
            spare_plumes = -(-num_plumes // self.scenario.episodes_per_plume) if needs else 0
        if spare_plumes < 0:
            raise ValueError(f"spare_plumes must be >= 0, got {spare_plumes}")
        check_plume_memory(self.scenario, num_plumes + spare_plumes)  # before any plume state is allocated
        self.spare_plumes = spare_plumes
        self.max_spare_plumes = max(spare_plumes, 4 * num_plumes if self.model.spin_up_time > 0 else 0)
        self._spare_age = torch.zeros(spare_plumes, device=self.device)
        self._steps_taken = 0  # env steps, and plumes replaced, since construction: the reset rate sizes the pool
        self._plumes_replaced = 0
        self.region = self.scenario.rect
        self.rng = torch.Generator(device=self.device)
        self._seed_rng(seed)
        self._plume: TensorDict | None = None
        self._served = torch.ones(num_plumes, dtype=torch.long, device=self.device)  # episodes on each active plume
        self._make_spec()

    # ------------------------------------------------------------------ TorchRL skeleton
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        s = self.scenario
        k, dt = self.vehicles_per_plume, s.dt
        action = tensordict.get("action").reshape(-1)
        _check_finite(action)  # before any state changes: a NaN heading would make a NaN position for good
        # an angle: wrap into [-pi, pi) rather than clip, so that a policy that overshoots still turns the right way
        heading = wrap_angle(action)
        old = tensordict.get("position")
        new = old + (s.vehicle_speed * dt) * torch.stack([heading.cos(), heading.sin()], dim=-1)
        self._plume = self.model.step(self._plume, dt, generator=self.rng)
        self._spare_age += dt
        self._steps_taken += 1
        time = tensordict.get("time").reshape(-1) + dt
        steps = tensordict.get(("vehicle", "steps")).reshape(-1) + 1
        conc, flow = self._sense(new)
        detected = conc >= s.sensor.threshold
        since = tensordict.get(("vehicle", "since")).reshape(-1)
        since = torch.where(detected, torch.zeros_like(since), since + dt)

        source = self.model.source(self._active).repeat_interleave(k, dim=0)
        found = _segment_distance(old, new, source) <= s.success_radius
        out = ~self.region.contains(new) & ~found
        lost = (since >= s.lost_after - 1e-6) & ~found & ~out
        terminated = found | out | lost
        truncated = (steps >= s.max_steps) & ~terminated
        r = s.reward
        reward = torch.where(detected, r.detection, r.no_detection)
        reward = torch.where(lost, r.lost, reward)
        reward = torch.where(out, r.out, reward)
        reward = torch.where(found, r.found, reward)
        outcome = found.long() * 1 + lost.long() * 2 + out.long() * 3 + truncated.long() * 4
        return self._observation(new, heading, time, since, steps, conc, flow, detected, outcome, source).update(
            {
                "reward": reward.unsqueeze(-1),
                "terminated": terminated.unsqueeze(-1),
                "truncated": truncated.unsqueeze(-1),
                "done": (terminated | truncated).unsqueeze(-1),
            }
        )

    def _reset(self, tensordict: TensorDictBase | None, **kwargs: Any) -> TensorDictBase:
        b, p, k = self.batch_size[0], self.num_plumes, self.vehicles_per_plume
        reset = tensordict.get("_reset", None) if tensordict is not None else None
        if reset is None or self._plume is None:
            mask = torch.ones(b, dtype=torch.bool, device=self.device)
        else:
            mask = reset.reshape(b).to(self.device)
        plume_mask = mask.view(p, k).all(dim=1)
        if self._plume is None:
            self._plume = self._new_plumes(p + self.spare_plumes)
            self._spare_age.fill_(self.model.spin_up_time)
            self._served.fill_(1)
        elif plume_mask.any():
            if reset is not None:  # a partial reset: a plume serves episodes_per_plume episodes before it is redrawn
                keep = plume_mask & (self._served < self.scenario.episodes_per_plume)
                self._served += keep.long()
                plume_mask = plume_mask & ~keep
            if plume_mask.any():
                self._replace_plumes(plume_mask.nonzero().squeeze(-1))
                self._served.masked_fill_(plume_mask, 1)
        start = self._draw_starts()
        heading = (torch.rand(b, generator=self.rng, device=self.device) * 2 - 1) * math.pi
        # Every row gets a fresh vehicle state; TorchRL keeps the rows that are not reset from the caller's data
        # (where they were left by the last step), so their values here are never used.
        pos = start
        prev = None if tensordict is None else tensordict.get("position", None)
        if prev is not None:  # a full tensordict given to reset(): read the other rows where they are
            pos = torch.where(mask.unsqueeze(-1), start, prev)
        zero = torch.zeros(b, device=self.device)
        steps = torch.zeros(b, dtype=torch.long, device=self.device)
        # Only plumes with a reset vehicle need a new reading: TorchRL keeps the other rows from the caller's data.
        conc, flow = self._sense(pos, None if reset is None else mask.view(p, k).any(dim=1))
        detected = conc >= self.scenario.sensor.threshold
        source = self.model.source(self._active).repeat_interleave(k, dim=0)
        outcome = torch.zeros(b, dtype=torch.long, device=self.device)
        false = torch.zeros(b, 1, dtype=torch.bool, device=self.device)
        obs = self._observation(pos, heading, zero, zero.clone(), steps, conc, flow, detected, outcome, source)
        return obs.update({"terminated": false, "truncated": false.clone(), "done": false.clone()})

    def _make_spec(self) -> None:
        specs = plume_tracing_specs(self.batch_size[0], self.device)
        self.observation_spec, self.state_spec = specs["observation"], specs["state"]
        self.action_spec, self.reward_spec, self.full_done_spec = specs["action"], specs["reward"], specs["done"]

    def _set_seed(self, seed: int | None) -> None:
        # A new seed starts everything afresh (spares included), so that set_seed(s); reset() repeats an episode.
        self._seed_rng(seed)
        self._plume = None

    def _seed_rng(self, seed: int | None) -> None:
        """Seeds the env's own generator; ``None`` draws a fresh seed from the OS, leaving torch's global one alone."""
        if seed is None:
            self.rng.seed()  # std::random_device: nondeterministic, and no global generator consumed or reseeded
        else:
            self.rng.manual_seed(seed)

    @property
    def generators(self) -> dict[str, torch.Generator]:
        """The env's random generators by name, for checkpoints: ``{"env": rng}``."""
        return {"env": self.rng}

    # ------------------------------------------------------------------ helpers
    @property
    def _active(self) -> TensorDict:
        """The ``P`` plumes the vehicles are on (rows ``P:`` of the state are spares); a view, cached per state."""
        if self.spare_plumes == 0:
            return self._plume
        cache = self.__dict__.get("_active_cache")
        if cache is None or cache[0] is not self._plume:
            cache = self.__dict__["_active_cache"] = (self._plume, self._plume[: self.num_plumes])
        return cache[1]

    def _replace_plumes(self, idx: torch.Tensor) -> None:
        """Gives the plumes ``idx`` new realisations, from ready spares where possible.

        When too few spares are ready, the missing plumes are spun up on the spot and, up to
        :attr:`max_spare_plumes`, fresh spares are added until the pool matches the observed reset rate: with ``r``
        plumes replaced per step and a spin-up of ``S`` steps, about ``1.25 r S`` spares are needed.
        """
        self.__dict__.pop("_active_cache", None)  # rows are about to be overwritten in place
        p, spin = self.num_plumes, self.model.spin_up_time
        ready = (self._spare_age >= spin - 1e-6).nonzero().squeeze(-1)
        m = min(idx.numel(), ready.numel())
        if m:
            spare_rows = ready[:m] + p
            self._plume[idx[:m]] = self._plume[spare_rows]
            self._plume[spare_rows] = self._new_plumes(m, spin_up=False, alongside=self._plume)
            self._spare_age[ready[:m]] = 0.0
        short = idx.numel() - m
        self._plumes_replaced += idx.numel()
        if short:
            self._plume[idx[m:]] = self._new_plumes(short, alongside=self._plume)
            rate = self._plumes_replaced / max(self._steps_taken, 1)
            target = math.ceil(1.25 * rate * spin / self.scenario.dt)
            grow = min(short, target - self.spare_plumes, self.max_spare_plumes - self.spare_plumes)
            if grow > 0:
                self._plume = torch.cat(
                    [self._plume, self._new_plumes(grow, spin_up=False, alongside=self._plume)], dim=0
                )
                self._spare_age = torch.cat([self._spare_age, torch.zeros(grow, device=self.device)])
                self.spare_plumes += grow

    def _new_plumes(self, n: int, spin_up: bool = True, alongside: TensorDict | None = None) -> TensorDict:
        """``n`` fresh plume realisations with sources drawn from the scenario, to join ``alongside`` if given."""
        src_cfg = self.scenario.source
        source = None
        if self.scenario.plume.model == "filaments":
            source = draw_sources(n, src_cfg.x, src_cfg.y, generator=self.rng, device=self.device)
        return self.model.reset(
            n,
            dt=self.scenario.dt,
            generator=self.rng,
            device=self.device,
            source=source,
            spin_up=spin_up,
            alongside=alongside,
        )

    def _draw_starts(self) -> torch.Tensor:
        """A start position for every vehicle (only the reset rows are used), shape ``(B, 2)``."""
        st, k, b = self.scenario.start, self.vehicles_per_plume, self.batch_size[0]
        source = self.model.source(self._active).repeat_interleave(k, dim=0)
        mean = self.model.mean_velocity(self._active).repeat_interleave(k, dim=0)
        e = mean / mean.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        n = torch.stack([-e[:, 1], e[:, 0]], dim=-1)
        u = torch.rand(b, 2, generator=self.rng, device=self.device)
        d = st.downstream[0] + (st.downstream[1] - st.downstream[0]) * u[:, :1]
        c = st.crosswind[0] + (st.crosswind[1] - st.crosswind[0]) * u[:, 1:]
        pos = source + d * e + c * n
        r, m = self.region, st.margin
        lo = torch.tensor([r.x_min + m, r.y_min + m], device=self.device)
        hi = torch.tensor([r.x_max - m, r.y_max - m], device=self.device)
        return torch.maximum(torch.minimum(pos, hi), lo)

    def _sense(self, pos: torch.Tensor, plumes: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Concentration ``(B,)`` and flow ``(B, 2)`` readings at the vehicles, with sensor noise.

        Args:
            pos: Vehicle positions (m), shape ``(B, 2)``.
            plumes: If given, a ``(P,)`` mask of the plumes to read; the other rows are zero.
        """
        p, k, sensor = self.num_plumes, self.vehicles_per_plume, self.scenario.sensor
        pts = pos.view(p, k, 2)
        if plumes is None or plumes.all():
            conc = self.model.concentration(self._active, pts).reshape(-1)
            flow = self.model.velocity(self._active, pts).reshape(-1, 2)
        else:
            idx = plumes.nonzero().squeeze(-1)
            c = torch.zeros(p, k, device=self.device)
            f = torch.zeros(p, k, 2, device=self.device)
            if idx.numel():  # none: a scenario mixture's block with no vehicle to reset
                sub = self._active[idx]
                c[idx] = self.model.concentration(sub, pts[idx])
                f[idx] = self.model.velocity(sub, pts[idx])
            conc, flow = c.reshape(-1), f.reshape(-1, 2)
        if sensor.concentration_noise > 0:
            noise = torch.randn(conc.shape, generator=self.rng, device=self.device)
            conc = (conc + sensor.concentration_noise * noise).clamp_min(0.0)
        if sensor.flow_noise > 0:
            flow = flow + sensor.flow_noise * torch.randn(flow.shape, generator=self.rng, device=self.device)
        return conc, flow

    def _observation(
        self,
        pos: torch.Tensor,
        heading: torch.Tensor,
        time: torch.Tensor,
        since: torch.Tensor,
        steps: torch.Tensor,
        conc: torch.Tensor,
        flow: torch.Tensor,
        detected: torch.Tensor,
        outcome: torch.Tensor,
        source: torch.Tensor,
    ) -> TensorDict:
        """The env's output from the vehicle state (``pos`` ``(B, 2)``, the others ``(B,)``) and the readings."""
        return TensorDict(
            {
                "position": pos,
                "heading": heading.unsqueeze(-1),
                "flow": flow,
                "concentration": conc.unsqueeze(-1),
                "detection": detected.to(torch.float32).unsqueeze(-1),
                "time": time.unsqueeze(-1),
                "outcome": outcome.unsqueeze(-1),
                "truth": {"source": source},
                "vehicle": {"since": since.unsqueeze(-1), "steps": steps.unsqueeze(-1)},
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    # ------------------------------------------------------------------ public queries
    @property
    def plume_state(self) -> TensorDict | None:
        """The physics state of the ``P`` plumes the vehicles are on (``None`` before the first reset)."""
        return None if self._plume is None else self._active

    def concentration_at(self, points: torch.Tensor) -> torch.Tensor:
        """Noise-free concentration of each plume at query points, e.g. a grid for plotting.

        Args:
            points: Positions (m), shape ``(P, N, 2)``.

        Returns:
            Concentration, shape ``(P, N)``.
        """
        if self._plume is None:
            raise RuntimeError("reset the env before querying the plume")
        return self.model.concentration(self._active, points.to(self.device))

    def flow_at(self, points: torch.Tensor) -> torch.Tensor:
        """Noise-free flow velocity of each plume at query points ``(P, N, 2)`` (m), shape ``(P, N, 2)`` (m/s)."""
        if self._plume is None:
            raise RuntimeError("reset the env before querying the plume")
        return self.model.velocity(self._active, points.to(self.device))


def plume_tracing_specs(b: int, dev: torch.device) -> dict[str, Composite | Bounded | Unbounded]:
    """The specs of ``b`` vehicles (the contract of :class:`PlumeTracingEnv` and of every env built like it).

    Returns:
        ``observation``, ``state`` (what ``_step`` reads besides the action), ``action``, ``reward`` and ``done``.
    """
    f32 = torch.float32
    observation = Composite(
        position=Unbounded(shape=(b, 2), dtype=f32, device=dev),
        heading=Bounded(low=-math.pi, high=math.pi, shape=(b, 1), dtype=f32, device=dev),
        flow=Unbounded(shape=(b, 2), dtype=f32, device=dev),
        concentration=Bounded(low=0.0, high=math.inf, shape=(b, 1), dtype=f32, device=dev),
        detection=Bounded(low=0.0, high=1.0, shape=(b, 1), dtype=f32, device=dev),
        time=Unbounded(shape=(b, 1), dtype=f32, device=dev),
        outcome=Categorical(len(OUTCOMES), shape=(b, 1), dtype=torch.long, device=dev),
        truth=Composite(source=Unbounded(shape=(b, 2), dtype=f32, device=dev), shape=(b,), device=dev),
        vehicle=Composite(
            since=Unbounded(shape=(b, 1), dtype=f32, device=dev),
            steps=Unbounded(shape=(b, 1), dtype=torch.long, device=dev),
            shape=(b,),
            device=dev,
        ),
        shape=(b,),
        device=dev,
    )
    # What _step reads besides the action: the vehicles' state, carried from one step to the next by TorchRL.
    state = Composite(
        position=observation["position"].clone(),
        time=observation["time"].clone(),
        vehicle=observation["vehicle"].clone(),
        shape=(b,),
        device=dev,
    )
    done = Categorical(2, shape=(b, 1), dtype=torch.bool, device=dev)
    return {
        "observation": observation,
        "state": state,
        "action": Bounded(low=-math.pi, high=math.pi, shape=(b, 1), dtype=f32, device=dev),
        "reward": Unbounded(shape=(b, 1), dtype=f32, device=dev),
        "done": Composite(done=done.clone(), terminated=done.clone(), truncated=done.clone(), shape=(b,), device=dev),
    }


def _check_finite(action: torch.Tensor) -> None:
    """Raises a ``ValueError`` naming the rows whose action (heading, rad) is NaN or infinite."""
    bad = ~torch.isfinite(action)
    if bool(bad.any()):
        rows = bad.nonzero().flatten().tolist()
        shown = ", ".join(map(str, rows[:10])) + (f" ... ({len(rows)} rows)" if len(rows) > 10 else "")
        values = ", ".join(str(float(action[r])) for r in rows[:3])
        raise ValueError(
            f"action: non-finite heading in row(s) {shown} of {action.numel()} (e.g. {values}); the step was not "
            "taken and the env's state is unchanged"
        )


def _segment_distance(a: torch.Tensor, b: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """Distance from points ``p`` to segments ``a→b``, all shape ``(B, 2)``, result ``(B,)``."""
    ab = b - a
    t = ((p - a) * ab).sum(-1) / ab.square().sum(-1).clamp_min(1e-12)
    closest = a + t.clamp(0.0, 1.0).unsqueeze(-1) * ab
    return (p - closest).norm(dim=-1)
