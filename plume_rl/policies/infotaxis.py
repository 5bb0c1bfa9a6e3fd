"""Infotaxis (Vergassola, Villermaux & Shraiman 2007, Nature 445): move to where the source position is learnt fastest.

Each vehicle keeps a posterior :math:`P(\\mathbf r_0)` over the source position on the ``m`` blocks of a
:class:`~plume_rl.policies.blocks.BlockGrid`. Every step it

1. zeroes the blocks whose centre lies within the success radius of the segment it just travelled ("not found
   here": the episode would have ended had the source been there);
2. multiplies the posterior by the likelihood of what it sensed, :math:`h(\\mathbf r \\mid \\mathbf r_0)` for a
   detection or :math:`1 - h` for none, and renormalises;
3. picks, among ``n_headings`` headings each moving ``vehicle_speed · dt``, the one of least expected entropy change

   .. math::
       \\overline{\\Delta S}(\\mathbf r_j) = P_f(-S) + (1 - P_f)\\left[p_{hit} \\Delta S_{hit}
       + (1 - p_{hit}) \\Delta S_{miss}\\right],

   with :math:`P_f` the posterior mass the move would find (within the success radius of the move) and
   :math:`p_{hit} = \\sum_k P'_k h_k` the predicted chance of a detection there under the posterior :math:`P'` that
   the source was not found. With :math:`w = P' (1 - P_f) h` this is
   :math:`\\overline{\\Delta S} + S = Z_{hit}\\log Z_{hit} - \\sum w \\log w + (\\text{same for a miss})`, so one move
   costs ``O(m)`` and a step ``O(m · n_headings)`` per row, batched over rows.

The detection probability :math:`h` comes from the vehicle's own running-mean flow :math:`\\bar{\\mathbf u}` (speed
:math:`U`, direction :math:`\\hat e`), in the wind frame: :math:`x'` downwind and :math:`y'` crosswind of a candidate
source. Two models:

``"gaussian"`` (default): the filament plume of the scenario seen through the threshold. Filaments released at rate
    :math:`q` with amount :math:`Q` spread to :math:`\\sigma_i^2 = \\sigma_0^2 + 2 D t` at age :math:`t = x'/U`, so the
    instantaneous plume has centreline concentration :math:`C_c = q Q / (U \\sqrt{2\\pi} \\sigma_i)` and is above the
    threshold :math:`c_{th}` within :math:`|y'| < w = \\sigma_i \\sqrt{2 \\ln(C_c / c_{th})}`; the plume meanders
    about the mean wind by a crosswind offset :math:`\\sim N(0, \\sigma_m^2)`, :math:`\\sigma_m^2 = (\\theta x')^2 +
    \\sigma_0^2`. The chance of being inside the band, :math:`\\Phi((y'+w)/\\sigma_m) - \\Phi((y'-w)/\\sigma_m)`, is
    replaced by the Gaussian of the same peak and variance (one ``exp`` instead of two ``erf`` per block and move):
    :math:`h = p_{fa} + (p_{max} - p_{fa})\\,\\mathrm{erf}(w / \\sqrt 2 \\sigma_m)\\,
    \\exp(-y'^2 / 2(\\sigma_m^2 + w^2/3))`. Upwind of a candidate (:math:`x' < 0`) the upwind distance is added to
    :math:`|y'|` (in quadrature), so only the blob around the source itself is seen there. The width and meander are
    evaluated at each candidate move's own :math:`x'`: taking them at the current position instead (cheaper) breaks the
    upwind/downwind asymmetry infotaxis relies on (success on ``paper`` fell from ~0.8 to ~0.15).
``"turbulent"``: the classic hit rate of Vergassola et al.,
    :math:`R(\\mathbf r \\mid \\mathbf r_0) = \\frac{R}{\\ln(\\lambda / a)} e^{U x' / 2D} K_0(|\\mathbf r -
    \\mathbf r_0| / \\lambda)`, :math:`\\lambda = \\sqrt{D\\tau / (1 + U^2 \\tau / 4D)}`, and
    :math:`h = 1 - e^{-R\\,dt}` clipped to :math:`[p_{fa}, p_{max}]`; :math:`K_0(z)` is taken as
    :math:`e^{-z}\\sqrt{\\pi / 2z} / (1 + 1/8z)` (within 3 % for :math:`z \\ge 1`; below, :math:`h` saturates), since
    ``torch.special``'s Bessel function costs more than the rest of the step.

All model parameters default to the scenario's values (see :class:`InfotaxisPolicy`).
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase

from plume_rl.physics.geometry import wrap_angle
from plume_rl.policies.base import PlumePolicy
from plume_rl.policies.blocks import BlockGrid

__all__ = ["InfotaxisPolicy", "segment_distance"]

#: Exponents are clamped at ``-_EXP_CAP`` before ``exp`` (``e^-30 ≈ 1e-13``, far below any ``false_rate``): ``exp``
#: of arguments that underflow takes a slow path on CPU.
_EXP_CAP = 30.0


def segment_distance(a: torch.Tensor, b: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Distance (m) from points to segments ``a → b``.

    Args:
        a: Segment starts (m), shape ``(..., 2)``.
        b: Segment ends (m), shape ``(..., 2)``, broadcastable with ``a``.
        points: Query points (m), shape ``(..., 2)``, broadcastable with ``a`` and ``b``.

    Returns:
        Distances, the broadcast shape without the last dimension.
    """
    ab = b - a
    t = ((points - a) * ab).sum(-1) / ab.square().sum(-1).clamp_min(1e-12)
    closest = a + t.clamp(0.0, 1.0).unsqueeze(-1) * ab
    return (points - closest).norm(dim=-1)


def _xlogx(x: torch.Tensor) -> torch.Tensor:
    return torch.special.xlogy(x, x)


class InfotaxisPolicy(PlumePolicy):
    """Infotaxis on a block grid, batched over vehicles.

    On ``paper`` (64 envs, env seed 0, 256 episodes) the defaults find the source in 0.78 of the episodes (0.95 with
    ``prior="source_box"``; 0.73 on ``steady``); 128-episode variants of ``spread_angle`` (0.1-0.45), ``hit_max``,
    ``false_rate``, ``wind_tau`` and the turbulent likelihood all scored 0.73-0.80. Almost every failure is ``lost``
    before the first detection: from a flat prior, one-step-greedy infotaxis sweeps crosswind to one side and does not
    come back within ``lost_after``; once it has detected the plume it nearly always reaches the source. A step costs
    ``O(B · m · n_headings)``: ~60 ms for ``B = 64`` on one CPU thread with 50 × 50 blocks (~30 ms with 40 × 40, which
    scored 0.70). (Tuning figures, on training seeds; the evaluation figures are in ``docs/baselines.md``.)

    Attributes:
        grid: The block grid of the posterior.
        centers: Block centres (m), shape ``(m, 2)``.
        prior: The prior over blocks, shape ``(m,)``, sums to 1.
        posterior: The posterior over the source block of every row, shape ``(B, m)`` (``None`` before the first
            call); row-major blocks, ``posterior.view(B, ny, nx)`` for images.
        mean_flow: The running-mean flow of every row (m/s), shape ``(B, 2)``.
        last_delta: The expected entropy change of every candidate heading at the last step, shape
            ``(B, n_headings)`` (``+inf`` for moves that leave the region).

    Args:
        env: The env the policy runs in (base env or a ``TransformedEnv`` around it); its scenario gives the region,
            speed, ``dt``, success radius, threshold and the plume parameters behind the defaults.
        blocks: Blocks ``(nx, ny)`` of the posterior grid. The default 50 × 50 gives 2 m blocks on ``paper``, the
            success radius.
        likelihood: ``"gaussian"`` or ``"turbulent"`` (see the module docstring).
        prior: ``"region"`` (uniform over the region) or ``"source_box"`` (uniform over the blocks whose centre lies
            in the scenario's source box).
        n_headings: Candidate headings, evenly spaced from 0.
        diffusivity: Plume diffusivity ``D`` (m²/s). Default: ``(dispersion² + growth_rate) / 2`` for ``gaussian``
            (filament random walk plus filament growth); for ``turbulent`` that plus the meander term
            ``U θ² L / 2`` with ``L`` the middle of the scenario's start distances, which gives the Gaussian model's
            spread there.
        spread_angle: Meander spread ``θ`` of the plume about the running-mean wind (rad, std).
        lifetime: Particle lifetime ``τ`` of the turbulent model (s); default the filament ``max_age``.
        emission_rate: Emission rate ``R`` of the turbulent model (1/s); default the filament ``release_rate``.
        sensor_size: Sensor size ``a`` of the turbulent model (m); default the filament ``initial_size``.
        hit_max: Largest detection probability ``p_max`` (patchiness: even on the plume a reading may miss).
        false_rate: Smallest detection probability ``p_fa`` (model mismatch: a detection that no candidate explains).
        wind_tau: Time constant of the running-mean flow (s); ``None`` for the plain mean since the episode start.
        seed: Seed of the generator that breaks ties between headings.
    """

    def __init__(
        self,
        env: EnvBase,
        *,
        blocks: tuple[int, int] = (50, 50),
        likelihood: Literal["gaussian", "turbulent"] = "gaussian",
        prior: Literal["region", "source_box"] = "region",
        n_headings: int = 8,
        diffusivity: float | None = None,
        spread_angle: float = 0.3,
        lifetime: float | None = None,
        emission_rate: float | None = None,
        sensor_size: float | None = None,
        hit_max: float = 0.9,
        false_rate: float = 0.01,
        wind_tau: float | None = None,
        seed: int = 0,
    ) -> None:
        super().__init__()
        if likelihood not in ("gaussian", "turbulent"):
            raise ValueError(f"likelihood must be 'gaussian' or 'turbulent', got {likelihood!r}")
        if prior not in ("region", "source_box"):
            raise ValueError(f"prior must be 'region' or 'source_box', got {prior!r}")
        if n_headings < 1:
            raise ValueError(f"n_headings must be >= 1, got {n_headings}")
        if not 0 <= false_rate < hit_max <= 1:
            raise ValueError(f"need 0 <= false_rate < hit_max <= 1, got {false_rate}, {hit_max}")
        if wind_tau is not None and wind_tau <= 0:
            raise ValueError(f"wind_tau must be > 0 or None, got {wind_tau}")
        sc = getattr(env, "base_env", env).scenario
        p = sc.plume
        self.grid = BlockGrid(sc.rect, int(blocks[0]), int(blocks[1]))
        self.centers = self.grid.centers()
        self.likelihood = likelihood
        self.dt = float(sc.dt)
        self.step_length = float(sc.vehicle_speed * sc.dt)
        self.success_radius = float(sc.success_radius)
        self.threshold = max(float(sc.sensor.threshold), 1e-12)
        self.flow_speed = float(sc.flow.speed)
        self.spread_angle = float(spread_angle)
        self.initial_size = float(p.initial_size)
        self.line_rate = float(p.release_rate * p.amount)  # chemical released per second
        base_d = 0.5 * (p.dispersion**2 + p.growth_rate)
        if diffusivity is None:
            diffusivity = base_d
            if likelihood == "turbulent":
                ref = 0.5 * (sc.start.downstream[0] + sc.start.downstream[1])
                diffusivity += 0.5 * self.flow_speed * self.spread_angle**2 * ref
        if diffusivity <= 0:
            raise ValueError(f"diffusivity must be > 0, got {diffusivity}")
        self.diffusivity = float(diffusivity)
        self.lifetime = float(p.max_age if lifetime is None else lifetime)
        self.emission_rate = float(p.release_rate if emission_rate is None else emission_rate)
        self.sensor_size = float(p.initial_size if sensor_size is None else sensor_size)
        self.hit_max = float(hit_max)
        self.false_rate = float(false_rate)
        self.wind_tau = wind_tau
        self.generator = torch.Generator().manual_seed(seed)
        angles = torch.arange(n_headings, dtype=torch.float32, device="cpu") * (2 * math.pi / n_headings)
        self.headings = wrap_angle(angles)
        self.moves = self.step_length * torch.stack([self.headings.cos(), self.headings.sin()], dim=-1)
        r = sc.rect
        if prior == "source_box":
            sx, sy = sc.source.x, sc.source.y
            c = self.centers
            inside = (c[:, 0] >= sx[0]) & (c[:, 0] <= sx[1]) & (c[:, 1] >= sy[0]) & (c[:, 1] <= sy[1])
            if not inside.any():  # a box thinner than a block: its nearest block
                mid = torch.tensor([0.5 * (sx[0] + sx[1]), 0.5 * (sy[0] + sy[1])], device="cpu")
                inside = torch.zeros_like(inside)
                inside[self.grid.index(mid)] = True
            weights = inside.float()
        else:
            weights = torch.ones(self.grid.m, device="cpu")
        self.prior = weights / weights.sum()
        self.region = r
        self.posterior: torch.Tensor | None = None
        # the constants above and this state start on the CPU; the first reset moves them to the env's device
        self.mean_flow = torch.empty(0, 2, device="cpu")
        self.last_delta = torch.empty(0, n_headings, device="cpu")
        self._count = torch.empty(0, device="cpu")
        self._prev = torch.empty(0, 2, device="cpu")

    # ------------------------------------------------------------------ model
    def _frame(self, pos: torch.Tensor, wind: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Wind-frame coordinates of ``pos`` ``(B, 2)`` relative to every block: ``down, cross`` ``(B, m)``.

        Also returns the wind unit vector ``e`` ``(B, 2)`` and speed ``u`` ``(B,)`` (m/s, floored at a tenth of the
        scenario's flow speed).
        """
        u = wind.norm(dim=-1).clamp_min(0.1 * self.flow_speed + 1e-6)
        e = wind / u.unsqueeze(-1)
        rx = pos[:, 0:1] - self.centers[:, 0]  # (B, m)
        ry = pos[:, 1:2] - self.centers[:, 1]
        ex, ey = e[:, 0:1], e[:, 1:2]
        return rx * ex + ry * ey, ry * ex - rx * ey, e, u

    def _shape(self, down: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Gaussian model: the peak and ``1 / (2 σ²)`` of the crosswind profile at downwind distances ``down``.

        Args:
            down: Downwind distance (m), shape ``(B, ...)``.
            u: Wind speed (m/s), shape ``(B,)``.

        Returns:
            ``(peak, inv)`` shaped like ``down``: the chance that the meandering plume covers its axis, and the
            inverse of twice the variance of the covered band (1/m²).
        """
        # in-place arithmetic throughout: on CPU this is several times faster than fresh tensors of (B, H, m)
        uu = u.view(-1, *([1] * (down.dim() - 1)))
        s0 = self.initial_size**2
        xp = down.clamp_min(0.0)
        var_i = torch.addcmul(torch.full((), s0, device=down.device), xp, 2.0 * self.diffusivity / uu)
        level = torch.log(self.line_rate / (uu * math.sqrt(2 * math.pi) * self.threshold))
        w2 = var_i.log().mul_(-0.5).add_(level).clamp_min_(0.0).mul_(var_i).mul_(2.0)  # squared half-width
        var_m = xp.square_().mul_(self.spread_angle**2).add_(s0)  # meander variance
        peak = torch.div(w2, var_m).mul_(0.5).sqrt_().erf_()
        inv = var_m.add_(w2, alpha=1.0 / 3.0).reciprocal_().mul_(0.5)
        return peak, inv

    def _hit(
        self, down: torch.Tensor, cross: torch.Tensor, u: torch.Tensor, shape: tuple[torch.Tensor, torch.Tensor] | None
    ) -> torch.Tensor:
        """Detection probability from wind-frame offsets ``down, cross`` (m, shape ``(B, ...)``).

        ``shape`` is :meth:`_shape`'s output at ``down`` (Gaussian model); ignored by the turbulent model.
        """
        if self.likelihood == "gaussian":
            peak, inv = shape
            up = down.clamp_max(0.0)  # upwind of the source: the distance to it counts
            y2 = torch.addcmul(cross.square(), up, up)
            # exponents are floored: exp of arguments that underflow takes a slow path on CPU
            g = y2.mul_(inv).clamp_max_(_EXP_CAP).neg_().exp_().mul_(peak)
            return g.mul_(self.hit_max - self.false_rate).add_(self.false_rate)
        uu = u.view(-1, *([1] * (down.dim() - 1)))
        dd, tau, a = self.diffusivity, self.lifetime, self.sensor_size
        lam = torch.sqrt(dd * tau / (1.0 + uu.square() * tau / (4.0 * dd)))
        log_norm = math.log(self.emission_rate * math.sqrt(math.pi / 2)) - torch.log(torch.log(lam / a).clamp_min(0.1))
        z = torch.addcmul(cross.square(), down, down).sqrt_().clamp_min_(a).div_(lam)
        # e^z K0(z) ~ sqrt(pi / 2z) / (1 + 1/8z) = sqrt(pi/2) sqrt(z) / (z + 1/8): within 3 % for z >= 1, and h
        # saturates at hit_max at smaller z anyway
        rate = torch.mul(down, uu / (2.0 * dd)).sub_(z).add_(log_norm).clamp_(-_EXP_CAP, 30.0).exp_()
        rate.mul_(z.sqrt()).div_(z.add_(0.125))
        h = rate.mul_(-self.dt).exp_().neg_().add_(1.0)
        return h.clamp_(self.false_rate, self.hit_max)

    def hit_probability(self, points: torch.Tensor, wind: torch.Tensor) -> torch.Tensor:
        """Detection probability at vehicle positions for a source in every block.

        Args:
            points: Vehicle positions (m), shape ``(B, N, 2)``.
            wind: Mean flow of every row (m/s), shape ``(B, 2)``.

        Returns:
            ``h``, shape ``(B, N, m)``, in ``[false_rate, hit_max]``.
        """
        b, n = points.shape[:2]
        down, cross, _, u = self._frame(points.reshape(b * n, 2), wind.repeat_interleave(n, dim=0))
        shape = self._shape(down, u) if self.likelihood == "gaussian" else None
        return self._hit(down, cross, u, shape).view(b, n, -1)

    # ------------------------------------------------------------------ state
    def _allocate(self, tensordict: TensorDictBase) -> None:
        pos = tensordict.get("position")
        b, dev = pos.shape[0], pos.device
        self.centers = self.centers.to(dev)
        self.prior = self.prior.to(dev)
        self.moves = self.moves.to(dev)
        self.headings = self.headings.to(dev)
        self.posterior = self.prior.expand(b, -1).clone()
        self.mean_flow = tensordict.get("flow").clone()
        self._count = torch.zeros(b, device=dev)
        self._prev = pos.clone()
        self.last_delta = torch.zeros(b, self.moves.shape[0], device=dev)

    def reset_rows(self, mask: torch.Tensor, tensordict: TensorDictBase) -> None:
        """Gives rows ``mask`` ``(B,)`` the prior, a fresh running-mean flow and their start as the last position."""
        if self.posterior is None or self.posterior.shape[0] != mask.shape[0]:
            self._allocate(tensordict)
            mask = torch.ones_like(mask)
        m2 = mask.unsqueeze(-1)
        self.posterior = torch.where(m2, self.prior, self.posterior)
        self.mean_flow = torch.where(m2, tensordict.get("flow"), self.mean_flow)
        self._count = torch.where(mask, 0.0, self._count)
        self._prev = torch.where(m2, tensordict.get("position"), self._prev)

    # ------------------------------------------------------------------ policy
    def update(self, tensordict: TensorDictBase) -> None:
        """The Bayesian update of every row from its observation: "not found here", then the detection likelihood."""
        pos, flow = tensordict.get("position"), tensordict.get("flow")
        detected = tensordict.get("detection").reshape(-1, 1) > 0.5
        self._count = self._count + 1
        if self.wind_tau is None:
            rate = (1.0 / self._count).unsqueeze(-1)
        else:
            rate = 1.0 - math.exp(-self.dt / self.wind_tau)
        self.mean_flow = self.mean_flow + rate * (flow - self.mean_flow)

        near = segment_distance(self._prev.unsqueeze(1), pos.unsqueeze(1), self.centers) <= self.success_radius
        h = self.hit_probability(pos.unsqueeze(1), self.mean_flow).squeeze(1)
        post = self.posterior * torch.where(detected, h, 1.0 - h) * (~near)
        total = post.sum(-1, keepdim=True)
        # a posterior the data wiped out (the source is not where the model can put it): start over from the prior
        fallback = self.prior * (~near)
        post = torch.where(total > 1e-30, post, fallback)
        self.posterior = post / post.sum(-1, keepdim=True).clamp_min(1e-30)
        self._prev = pos.clone()

    def _window(self, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Blocks whose centre lies within the success radius of each target ``(B, H, 2)``.

        Returns:
            ``(index, valid)``, both ``(B, H, W)``: block indices (clamped to the grid) and whether each is a distinct
            block within the radius.
        """
        g, r = self.grid, self.region
        nwx = math.ceil(self.success_radius / g.dx + 0.5)
        nwy = math.ceil(self.success_radius / g.dy + 0.5)
        ix = ((target[..., 0] - r.x_min) / g.dx).floor().long()
        iy = ((target[..., 1] - r.y_min) / g.dy).floor().long()
        ox = torch.arange(-nwx, nwx + 1, device=target.device)
        oy = torch.arange(-nwy, nwy + 1, device=target.device)
        oy, ox = torch.meshgrid(oy, ox, indexing="ij")
        cx = ix.unsqueeze(-1) + ox.reshape(-1)
        cy = iy.unsqueeze(-1) + oy.reshape(-1)
        in_grid = (cx >= 0) & (cx < g.nx) & (cy >= 0) & (cy < g.ny)
        index = cy.clamp(0, g.ny - 1) * g.nx + cx.clamp(0, g.nx - 1)
        near = (self.centers[index] - target.unsqueeze(-2)).norm(dim=-1) <= self.success_radius
        return index, in_grid & near

    def expected_entropy_change(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Expected entropy change (nats) of every candidate move, shape ``(B, n_headings)``; ``+inf`` if it leaves.

        The move to target ``j`` finds the source with probability ``P_f`` (the posterior mass within the success
        radius of the target); otherwise it senses with probability ``h`` from the posterior ``P'`` that excludes those
        blocks. With ``w = P' (1 - P_f) h``, ``ΔS + S = Z log Z - Σ w log w`` summed over hit and miss, which is
        ``Σ_hit,miss Z log Z - Σ_k (1 - F_k) P_k (log P_k + b(h_k))`` with ``b(h) = h log h + (1-h) log(1-h)`` and
        ``F`` the found blocks: full sums over the blocks minus the few found ones.
        """
        pos = tensordict.get("position")
        post = self.posterior  # (B, m)
        b = post.shape[0]
        down, cross, e, u = self._frame(pos, self.mean_flow)
        n = torch.stack([-e[:, 1], e[:, 0]], dim=-1)
        d_down = (self.moves @ e.T).T.unsqueeze(-1)  # (B, H, 1): the move in the wind frame
        d_cross = (self.moves @ n.T).T.unsqueeze(-1)
        down_t, cross_t = down.unsqueeze(1) + d_down, cross.unsqueeze(1) + d_cross
        shape = self._shape(down_t, u) if self.likelihood == "gaussian" else None
        h = self._hit(down_t, cross_t, u, shape)  # (B, H, m)
        miss = 1.0 - h
        hb = miss.clamp_min(1e-30).log_().mul_(miss)  # b(h) = h log h + (1 - h) log(1 - h)
        hb.addcmul_(h, h.clamp_min(1e-30).log_())
        s_hit = torch.bmm(h, post.unsqueeze(-1)).squeeze(-1)  # (B, H): Σ_k P_k h_k
        s_b = torch.bmm(hb, post.unsqueeze(-1)).squeeze(-1)
        plogp = torch.special.xlogy(post, post)
        # the blocks each move would find
        target = pos.unsqueeze(1) + self.moves  # (B, H, 2)
        index, valid = self._window(target)
        flat = index.reshape(b, -1)
        pf = post.gather(1, flat).view_as(index) * valid  # (B, H, W)
        p_found = pf.sum(-1)
        h_f = h.gather(2, index)
        hb_f = hb.gather(2, index)
        z_hit = s_hit - (pf * h_f).sum(-1)
        z_miss = (1.0 - p_found) - z_hit
        kept_plogp = plogp.sum(-1, keepdim=True) - (plogp.gather(1, flat).view_as(index) * valid).sum(-1)
        kept_b = s_b - (pf * hb_f).sum(-1)
        entropy = -plogp.sum(-1, keepdim=True)
        delta = _xlogx(z_hit.clamp_min(0)) + _xlogx(z_miss.clamp_min(0)) - kept_plogp - kept_b - entropy
        r = self.region
        inside = (target[..., 0] >= r.x_min) & (target[..., 0] <= r.x_max)
        inside &= (target[..., 1] >= r.y_min) & (target[..., 1] <= r.y_max)
        return torch.where(inside, delta, torch.inf)

    def act(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Updates every row's posterior and returns the heading of least expected entropy (rad), shape ``(B, 1)``."""
        if self.posterior is None or self.posterior.shape[0] != tensordict.batch_size[0]:
            self.reset_rows(torch.ones(tensordict.batch_size[0], dtype=torch.bool), tensordict)
        self.update(tensordict)
        delta = self.expected_entropy_change(tensordict)
        self.last_delta = delta
        jitter = 1e-6 * torch.rand(delta.shape, generator=self.generator, device="cpu").to(delta.device)
        best = (delta + jitter).argmin(-1)
        return self.headings[best].unsqueeze(-1)
