"""Physics tests against analytic results (paper: Hu, Song & Chen 2019, section III-A; Farrell et al. 2002).

Every stochastic check uses a fixed ``torch.Generator`` seed and a tolerance of a few standard errors of the sampling
error, stated next to the assertion.
"""

from __future__ import annotations

import functools
import math

import pytest
import torch

from plume_rl.physics import (
    ColouredNoise,
    FarrellFlow,
    FilamentParams,
    FilamentPlume,
    Rect,
    UniformFlow,
    bilinear,
    draw_sources,
    gaussian_concentration,
    upflow_heading,
    wrap_angle,
)

CPU = torch.device("cpu")
BIG = Rect(-200.0, 200.0, -200.0, 200.0)  # big enough that no filament leaves it in these tests


pytestmark = pytest.mark.usefixtures("one_thread")


def gen(seed: int) -> torch.Generator:
    return torch.Generator(device=CPU).manual_seed(seed)


def run_plume(plume: FilamentPlume, batch: int, steps: int, dt: float, seed: int, source=None):
    g = gen(seed)
    if source is None:
        source = torch.zeros(batch, 2)
    state = plume.reset(batch, dt=dt, generator=g, device=CPU, source=source, spin_up=False)
    for _ in range(steps):
        state = plume.step(state, dt, generator=g)
    return state


def filaments_of_age(state, age: float):
    """Positions ``(B, 2)`` of the (one per plume) active filament of the given age."""
    sel = ((state["age"] - age).abs() < 1e-3) & state["active"]
    assert (sel.sum(1) == 1).all(), "expected exactly one filament of this age per plume"
    idx = sel.float().argmax(1)
    return state["pos"][torch.arange(state["pos"].shape[0]), idx]


# ---------------------------------------------------------------------------------------------------------------
# 1. Advection by a uniform flow: X(t) = X(0) + U t (eq. 3 without noise), and E[X(t)] = X(0) + U t with noise.
# ---------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "direction",
    [(0.0, 0.0), (30.0, 30.0), (135.0, 135.0), (-90.0, -90.0), (0.0, 360.0)],
    ids=["east", "30deg", "135deg", "south", "random-per-row"],
)
def test_filament_moves_exactly_U_t_without_dispersion(direction):
    flow = UniformFlow(speed=0.7, direction_deg=direction)
    params = FilamentParams(release_rate=2.0, max_age=20.0, dispersion=0.0)
    plume = FilamentPlume(flow, params, BIG, spin_up=0.0)
    source = torch.tensor([[3.0, -2.0]]).expand(6, 2).clone()
    state = run_plume(plume, 6, steps=50, dt=0.5, seed=1, source=source)  # 25 s > max_age: the ring has wrapped
    u = plume.mean_velocity(state)  # (B, 2)
    assert torch.allclose(u.norm(dim=-1), torch.full((6,), 0.7))
    assert state["active"].all()
    expected = source[:, None, :] + u[:, None, :] * state["age"][..., None]
    # exact up to float32 round-off of the accumulated steps (|pos| <= 17 m)
    torch.testing.assert_close(state["pos"], expected, atol=2e-5, rtol=0)


@pytest.mark.parametrize("age", [2.0, 7.5, 15.0])
def test_mean_displacement_is_U_t_with_dispersion(age):
    sigma, batch = 0.4, 4000
    flow = UniformFlow(speed=1.0, direction_deg=(60.0, 60.0))
    plume = FilamentPlume(flow, FilamentParams(release_rate=2.0, max_age=20.0, dispersion=sigma), BIG, spin_up=0.0)
    state = run_plume(plume, batch, steps=40, dt=0.5, seed=2)
    u = plume.mean_velocity(state)[0]
    mean = filaments_of_age(state, age).mean(0)
    se = sigma * math.sqrt(age / batch)  # standard error of the mean position per axis
    assert (mean - u * age).abs().max() < 5 * se, (mean, u * age, se)


# ---------------------------------------------------------------------------------------------------------------
# 2. Eq. 3: position variance per axis = sigma_n^2 * age, independent of the time step (sqrt(dt) scaling).
# ---------------------------------------------------------------------------------------------------------------


@functools.cache
def _spread_run(dt: float, seed: int, batch: int = 6000, sigma: float = 0.3):
    flow = UniformFlow(speed=1.0, direction_deg=(45.0, 45.0))
    plume = FilamentPlume(flow, FilamentParams(release_rate=2.0, max_age=20.0, dispersion=sigma), BIG, spin_up=0.0)
    state = run_plume(plume, batch, steps=round(22.0 / dt), dt=dt, seed=seed)
    return state, plume.mean_velocity(state)[0]


def spread_variance(dt: float, age: float, seed: int):
    """Per-axis variance of filaments of ``age`` about source + U age, pooled over both axes, and its SE."""
    state, u = _spread_run(dt, seed)
    r = filaments_of_age(state, age) - u * age  # source at the origin; the true mean is known to be 0
    var = r.square().mean().item()
    se = var * math.sqrt(2.0 / r.numel())  # SE of a Gaussian variance estimate with known mean
    return var, se


@pytest.mark.parametrize("age", [1.0, 5.0, 10.0, 20.0])
@pytest.mark.parametrize("dt", [1.0, 0.5], ids=["dt=1", "dt=0.5"])
def test_spread_variance_grows_linearly_with_age(dt, age):
    var, se = spread_variance(dt, age, seed=3)
    assert abs(var - 0.3**2 * age) < 5 * se, (var, 0.3**2 * age, se)


@pytest.mark.parametrize("age", [5.0, 15.0])
def test_spread_variance_does_not_depend_on_dt(age):
    v1, se1 = spread_variance(1.0, age, seed=4)
    v2, se2 = spread_variance(0.5, age, seed=5)
    # pompy's dt scaling would give v(dt=0.5) = v(dt=1) / 2; sqrt(dt) scaling makes them agree within sampling error.
    assert abs(v1 - v2) < 5 * math.hypot(se1, se2), (v1, v2)


# ---------------------------------------------------------------------------------------------------------------
# 3. Eq. 1: the time-averaged cross-stream profile is Gaussian with sigma_y^2 = sigma_0^2 + (gamma + sigma_n^2) x / U.
# ---------------------------------------------------------------------------------------------------------------


def test_time_averaged_profile_is_gaussian_with_eq1_width():
    s0, gamma, sigma_n, speed, dt = 0.5, 0.02, 0.3, 1.0, 0.5
    params = FilamentParams(
        release_rate=10.0, max_age=34.0, initial_size=s0, growth_rate=gamma, dispersion=sigma_n, amount=1.0
    )  # max_age covers ages up to x/U + 5 sigma_y/U at the farthest station
    plume = FilamentPlume(UniformFlow(speed=speed), params, BIG, spin_up=params.max_age)
    batch, snapshots, every, dy = 48, 16, 4, 0.5
    g = gen(6)
    state = plume.reset(batch, dt=dt, generator=g, device=CPU, source=torch.zeros(batch, 2))
    xs = [8.0, 16.0, 24.0]
    y = torch.arange(-9.0, 9.0 + 1e-6, dy)  # > 5 sigma_y on each side; dy < sigma_y/2 keeps moment sums exact
    points = torch.stack([torch.tensor(xs)[:, None].expand(-1, y.numel()), y.expand(len(xs), -1)], -1)
    points = points.reshape(1, -1, 2).expand(batch, -1, 2)
    acc = torch.zeros(batch, points.shape[1])
    for _ in range(snapshots):  # snapshots 2 s apart, after a spin-up of max_age
        for _ in range(every):
            state = plume.step(state, dt, generator=g)
        acc += plume.concentration(state, points)
    profiles = (acc / snapshots).reshape(batch, len(xs), -1)  # (B, X, P): time average per plume
    k = gamma + sigma_n**2
    widths = []
    for i, x in enumerate(xs):
        prof = profiles[:, i]
        pooled = prof.mean(0)
        var = ((pooled * y**2).sum() / pooled.sum()).item()  # second moment (the centre line is y = 0 exactly)
        per_plume = (prof * y**2).sum(1) / prof.sum(1)
        se = per_plume.std().item() / math.sqrt(batch)  # plumes are independent
        pred = s0**2 + k * x / speed
        # The longitudinal spread of the filaments mixes ages near x/U; for this continuous release it adds
        # (gamma + sigma_n^2)^2 / U^2 to the profile variance (0.0121 m^2 here, ~1% of pred), a second-order
        # correction not in eq. 1.
        assert abs(var - pred) < 5 * se + (k / speed) ** 2, (x, var, pred, se)
        # Gaussian shape: the normalised profile matches exp(-y^2 / 2 var) to 3% of its peak (seen: <= 1.1%).
        shape = pooled / (pooled.sum() * dy) * math.sqrt(2 * math.pi * var)
        assert (shape - torch.exp(-(y**2) / (2 * var))).abs().max() < 0.03, x
        # Mass flux through the section: U * integral of c dy = release_rate * Q (seen: within 0.3%).
        flux = speed * pooled.sum().item() * dy
        assert flux == pytest.approx(params.release_rate * params.amount, rel=0.02), x
        widths.append(var)
    assert widths[0] < widths[1] < widths[2]


# ---------------------------------------------------------------------------------------------------------------
# 4. Coloured noise: stationary std = g sqrt(omega / (4 zeta)).
# ---------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "noise, h, duration, channels",
    [
        (ColouredNoise(gain=0.5, damping=0.5, bandwidth=2.0), 0.002, 5.0, 40000),
        (ColouredNoise(gain=1.0, damping=0.1, bandwidth=0.2), 0.01, 150.0, 10000),
    ],
    ids=["fast", "pompy-defaults"],
)
def test_coloured_noise_stationary_std(noise, h, duration, channels):
    g = gen(7)
    # from rest: after `duration` (>= 6 relaxation times 1 / (2 zeta omega) of the variance) it is stationary
    state = torch.zeros(channels, 2)
    for _ in range(round(duration / h)):
        state = noise.step(state, h, generator=g)
    std = noise.stationary_std()
    assert std == pytest.approx(noise.gain * math.sqrt(noise.bandwidth / (4 * noise.damping)))
    x, xd = state[:, 0], state[:, 1]
    # left: transient exp(-2 zeta omega T) of the variance; Euler-Maruyama bias of the variance ~ h omega / (2 zeta)
    transient = math.exp(-2 * noise.damping * noise.bandwidth * duration)
    bias = h * noise.bandwidth / (2 * noise.damping)
    se = 1.0 / math.sqrt(2 * channels)  # relative SE of an empirical std
    assert abs(x.std().item() / std - 1) < 5 * se + bias + transient
    assert abs(xd.std().item() / (noise.bandwidth * std) - 1) < 5 * se + bias + transient


def test_coloured_noise_init_is_stationary_distribution():
    noise = ColouredNoise(gain=0.8, damping=0.1, bandwidth=0.2)
    n = 40000
    z = noise.init((n // 4, 4), generator=gen(8), device=CPU).reshape(n, 2)
    std = noise.stationary_std()
    se = 1.0 / math.sqrt(2 * n)
    assert abs(z[:, 0].std().item() / std - 1) < 5 * se
    assert abs(z[:, 1].std().item() / (noise.bandwidth * std) - 1) < 5 * se
    assert abs(z[:, 0].mean().item()) < 5 * std / math.sqrt(n)
    assert abs(torch.corrcoef(z.T)[0, 1].item()) < 5 / math.sqrt(n)  # x and x' uncorrelated when stationary


def test_coloured_noise_stays_stationary_from_init_and_autocorrelation():
    # x'' + 2 zeta w x' + w^2 x = g w^2 xi has the autocorrelation
    # R(tau) / R(0) = exp(-zeta w tau) (cos w_d tau + zeta / sqrt(1 - zeta^2) sin w_d tau), w_d = w sqrt(1 - zeta^2)
    noise = ColouredNoise(gain=0.5, damping=0.3, bandwidth=2.0)
    channels, h, lag = 20000, 0.002, 1.0
    g = gen(9)
    s0 = noise.init((channels,), generator=g, device=CPU)
    s = s0
    for _ in range(round(lag / h)):
        s = noise.step(s, h, generator=g)
    std = noise.stationary_std()
    zeta, w = noise.damping, noise.bandwidth
    wd = w * math.sqrt(1 - zeta**2)
    rho = math.exp(-zeta * w * lag) * (math.cos(wd * lag) + zeta / math.sqrt(1 - zeta**2) * math.sin(wd * lag))
    bias = h * w / (2 * zeta)
    assert abs(s[:, 0].std().item() / std - 1) < 5 / math.sqrt(2 * channels) + bias
    emp = torch.corrcoef(torch.stack([s0[:, 0], s[:, 0]]))[0, 1].item()
    assert abs(emp - rho) < 5 * (1 - rho**2) / math.sqrt(channels) + bias, (emp, rho)


def test_coloured_noise_stationary_std_at_paper_substep():
    noise = ColouredNoise(gain=0.5, damping=0.1, bandwidth=0.2)  # paper.yaml: dt = 1 s, substeps = 3
    h, channels = 1.0 / 3.0, 20000
    g = gen(10)
    s = noise.init((channels,), generator=g, device=CPU)
    for _ in range(round(200.0 / h)):  # 8 relaxation times of the variance
        s = noise.step(s, h, generator=g)
    assert abs(s[:, 0].std().item() / noise.stationary_std() - 1) < 0.05


# ---------------------------------------------------------------------------------------------------------------
# 5. Farrell flow: uniform flow is a fixed point; a transverse shear mode decays diffusively.
# ---------------------------------------------------------------------------------------------------------------


def test_farrell_uniform_mean_flow_is_a_fixed_point():
    flow = FarrellFlow(
        region=Rect(0.0, 100.0, -25.0, 25.0),
        shape=(21, 11),
        speed=1.3,
        direction_deg=(0.0, 360.0),
        diffusivity=(2.0, 2.0),
        noise=ColouredNoise(gain=0.0),
        substeps=2,
    )
    g = gen(11)
    state = flow.init(5, generator=g, device=CPU)
    for _ in range(60):
        state = flow.step(state, 1.0, generator=g)
    mean = state["mean"]
    assert torch.allclose(mean.norm(dim=-1), torch.full((5,), 1.3))
    expected = mean[:, :, None, None].expand_as(state["uv"])
    torch.testing.assert_close(state["uv"], expected, atol=1e-5, rtol=0)
    pts = torch.rand(5, 30, 2, generator=g) * torch.tensor([100.0, 50.0]) + torch.tensor([0.0, -25.0])
    torch.testing.assert_close(flow.velocity(state, pts), mean[:, None, :].expand(5, 30, 2), atol=1e-5, rtol=0)


def test_farrell_shear_mode_decays_diffusively():
    # u = U0 + eps sin(pi y / L), v = 0: (u.grad)u = 0, so du/dt = Ky/2 d2u/dy2 and the mode decays as
    # exp(-Ky/2 (pi/L)^2 t). the explicit 3-point Laplacian gives exactly (1 - h Ky/2 lam)^n with
    # lam = 2 (1 - cos(pi dy / L)) / dy^2. The x edges (value U0) are 50 m from the middle column, out of reach of
    # advection (U0 t = 5 m) and x-diffusion (sqrt(Kx t) ~ 1 m) in the 10 s checked.
    u0, eps, length, ky, kx = 0.5, 0.1, 10.0, 2.0, 0.1
    flow = FarrellFlow(
        region=Rect(0.0, 100.0, 0.0, length),
        shape=(21, 21),
        speed=u0,
        diffusivity=(kx, ky),
        noise=ColouredNoise(gain=0.0),
        substeps=1,
    )
    h, steps = 0.1, 100
    flow.check_time_step(h)
    g = gen(12)
    state = flow.init(2, generator=g, device=CPU)
    nx, ny = flow.shape
    _, dy = flow.spacing
    yj = torch.arange(ny) * dy
    mode = torch.sin(math.pi * yj / length)  # zero at both y edges
    uv = state["uv"].clone()
    uv[:, 0, :, 1:-1] = u0 + eps * mode[:, None]  # interior columns; the x edges stay at U0 (the boundary blend)
    uv[:, 1] = 0.0
    state["uv"] = uv
    for _ in range(steps):
        state = flow.step(state, h, generator=g)
    t = h * steps
    mid = nx // 2
    amp = ((state["uv"][:, 0, :, mid] - u0) * mode).sum(-1) / mode.square().sum()
    lam = 2 * (1 - math.cos(math.pi * dy / length)) / dy**2
    discrete = (1 - h * 0.5 * ky * lam) ** steps
    continuous = math.exp(-0.5 * ky * (math.pi / length) ** 2 * t)
    torch.testing.assert_close(amp / eps, torch.full((2,), discrete), rtol=1e-3, atol=0)
    torch.testing.assert_close(amp / eps, torch.full((2,), continuous), rtol=0.01, atol=0)
    # the profile stays a pure sine mode, and v stays zero
    resid = state["uv"][:, 0, :, mid] - u0 - amp[:, None] * mode
    assert resid.abs().max() < 1e-3 * eps
    assert state["uv"][:, 1].abs().max() < 1e-6


def test_farrell_2d_diffusion_mode_amplification_at_stability_limit():
    # No mean flow, no noise: the explicit scheme on u = eps sin(p pi i/(nx-1)) sin(q pi j/(ny-1)) (zero on all
    # edges) multiplies it by G = 1 - h (Dx lam_x + Dy lam_y), lam = 2(1 - cos(.))/d^2, per step; at the stability limit
    # h = 1 / (2 (Dx/dx^2 + Dy/dy^2)) the highest mode has |G| < 1 (but close to it).
    flow = FarrellFlow(
        region=Rect(0.0, 10.0, 0.0, 5.0),
        shape=(11, 21),
        speed=0.0,
        diffusivity=(1.0, 0.5),
        noise=ColouredNoise(gain=0.0),
        substeps=1,
    )
    (dx, dy), (nx, ny) = flow.spacing, flow.shape
    d_x, d_y = 0.5, 0.25
    h = flow.stable_time_step()
    assert h == pytest.approx(1.0 / (2 * (d_x / dx**2 + d_y / dy**2)))
    g = gen(13)
    state = flow.init(1, generator=g, device=CPU)
    eps, steps = 1e-4, 30
    for p, q in [(1, 1), (nx - 2, ny - 2), (3, 5)]:
        ti, tj = p * math.pi / (nx - 1), q * math.pi / (ny - 1)
        mode = torch.sin(tj * torch.arange(ny))[:, None] * torch.sin(ti * torch.arange(nx))[None, :]
        s = state.clone()
        uv = torch.zeros_like(s["uv"])
        uv[:, 0] = eps * mode
        s["uv"] = uv
        for _ in range(steps):
            s = flow.step(s, h, generator=g)
        amp = (s["uv"][0, 0] * mode).sum() / mode.square().sum()
        gain = 1 - h * (d_x * 2 * (1 - math.cos(ti)) / dx**2 + d_y * 2 * (1 - math.cos(tj)) / dy**2)
        assert abs(gain) < 1
        assert amp.item() / eps == pytest.approx(gain**steps, rel=1e-3, abs=1e-5), (p, q)


# ---------------------------------------------------------------------------------------------------------------
# 6. The stability guard.
# ---------------------------------------------------------------------------------------------------------------


def test_stability_guard():
    noise = ColouredNoise(gain=0.5, damping=0.1, bandwidth=0.2)
    flow = FarrellFlow(
        region=Rect(0.0, 100.0, 0.0, 50.0), shape=(21, 11), speed=1.0, diffusivity=(2.0, 2.0), noise=noise, substeps=3
    )
    (dx, dy), (d_x, d_y) = flow.spacing, (1.0, 1.0)
    u_max = 1.0 + 4 * noise.stationary_std()
    expected = 1.0 / (u_max / dx + u_max / dy + 2 * d_x / dx**2 + 2 * d_y / dy**2)  # monotone upwind scheme
    limit = flow.stable_time_step()
    assert limit == pytest.approx(expected)
    flow.check_time_step(3 * limit * 0.999)  # h = dt / substeps just below the limit: passes
    flow.check_time_step(limit)
    with pytest.raises(ValueError, match="stability"):
        flow.check_time_step(3 * limit * 1.001)
    one = FarrellFlow(region=flow.region, shape=flow.shape, speed=1.0, diffusivity=(2.0, 2.0), noise=noise)
    with pytest.raises(ValueError, match="stability"):
        one.check_time_step(1.5 * limit)
    g = gen(14)
    state = one.init(2, generator=g, device=CPU)
    with pytest.raises(ValueError, match="stability"):
        one.step(state, 1.5 * limit, generator=g)


def test_fused_substep_equals_the_eager_substep():
    from plume_rl.physics.flow import upwind_substep, upwind_substep_fused

    g = gen(22)
    uv = torch.randn(3, 2, 7, 9, generator=g)
    bnd = torch.randn(3, 2, 7, 9, generator=g)
    args = (0.05, 0.04, 0.1, 0.08)
    fused = upwind_substep_fused(uv, bnd.clone(), *args)
    torch.testing.assert_close(upwind_substep(uv, bnd.clone(), *args), fused)
    # upwind form: on a 1-D profile with u > 0, advection reads only the upstream (west) neighbour
    line = torch.zeros(1, 2, 3, 5)
    line[:, 0] = 1.0
    line[:, 0, 1, 3] = 2.0  # a bump east of the centre node (1, 2) must not reach it through advection
    out = upwind_substep_fused(line, line.clone(), 0.0, 0.0, 0.1, 0.0)
    assert out[0, 0, 1, 2] == 1.0 and out[0, 0, 1, 3] < 2.0


def test_farrell_scheme_obeys_the_maximum_principle_on_meander():
    # The upwind scheme is monotone under the guard: every new interior value is a convex combination of old values,
    # so no component leaves [min, max] of the old field and the new boundary. Central advection broke this on
    # 'meander' (cell Peclet |u| dx / D ~ 10) and blew up after ~50 s. One sub-step per call, so the boundary the
    # step used is the new state's edge.
    import dataclasses

    from plume_rl.envs.scenario import build_plume_model, load_scenario

    flow = build_plume_model(load_scenario("meander")).flow
    h = flow.substep(1.0)
    one = dataclasses.replace(flow, substeps=1)
    g = gen(21)
    state = one.init(32, generator=g, device=CPU)
    for _ in range(6 * 300):
        old = state["uv"]
        state = one.step(state, h, generator=g)
        new = state["uv"]
        edge = torch.cat([new[..., 0, :], new[..., -1, :], new[..., :, 0], new[..., :, -1]], dim=-1)  # (B, 2, E)
        hi = torch.maximum(old.flatten(2).amax(-1), edge.amax(-1))
        lo = torch.minimum(old.flatten(2).amin(-1), edge.amin(-1))
        inner = new[..., 1:-1, 1:-1].flatten(2)
        assert (inner.amax(-1) <= hi + 1e-5).all() and (inner.amin(-1) >= lo - 1e-5).all()
    assert torch.isfinite(state["uv"]).all()


@pytest.mark.parametrize("diffusivity", [(0.0, 2.0), (2.0, 0.0), (0.0, 0.0)], ids=["Kx=0", "Ky=0", "both=0"])
def test_farrell_rejects_zero_diffusivity(diffusivity):
    with pytest.raises(ValueError, match="diffusivity"):
        FarrellFlow(region=Rect(0.0, 10.0, 0.0, 10.0), diffusivity=diffusivity)


# ---------------------------------------------------------------------------------------------------------------
# 7. Bilinear interpolation.
# ---------------------------------------------------------------------------------------------------------------


def _bilinear_field(coef: torch.Tensor, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """f_c = a + b x + c y + d x y; ``coef`` (B, C, 4), x/y broadcastable -> (B, C, ...)."""
    a, b, c, d = (coef[..., k].reshape(*coef.shape[:2], *([1] * x.dim())) for k in range(4))
    return a + b * x + c * y + d * x * y


def _bilinear_at(coef: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
    """The same field at points ``(B, P, 2)``, shape ``(B, P, C)``."""
    x, y = pts[..., 0, None], pts[..., 1, None]  # (B, P, 1)
    a, b, c, d = (coef[:, None, :, k] for k in range(4))  # (B, 1, C)
    return a + b * x + c * y + d * x * y


def test_bilinear_reproduces_bilinear_fields_and_clamps():
    g = gen(15)
    bsz, ch, ny, nx = 3, 2, 5, 7
    origin, spacing = (-1.0, 2.0), (0.5, 0.25)
    xn = origin[0] + spacing[0] * torch.arange(nx, dtype=torch.float64)
    yn = origin[1] + spacing[1] * torch.arange(ny, dtype=torch.float64)
    coef = torch.randn(bsz, ch, 4, generator=g, dtype=torch.float64)
    field = _bilinear_field(coef, xn[None, :], yn[:, None])  # (B, C, ny, nx)
    x_hi, y_hi = xn[-1].item(), yn[-1].item()
    # random interior points, plus the corners and edges exactly
    inside = torch.rand(bsz, 200, 2, generator=g, dtype=torch.float64)
    lo = torch.tensor(origin, dtype=torch.float64)
    inside = lo + inside * (torch.tensor([x_hi, y_hi], dtype=torch.float64) - lo)
    corners = torch.tensor(
        [[origin[0], origin[1]], [x_hi, origin[1]], [origin[0], y_hi], [x_hi, y_hi]], dtype=torch.float64
    ).expand(bsz, 4, 2)
    pts = torch.cat([inside, corners], 1)
    got = bilinear(field, pts, origin, spacing)  # (B, P, C)
    want = _bilinear_at(coef, pts)
    torch.testing.assert_close(got, want, rtol=1e-12, atol=1e-12)
    # outside: the value at the nearest point of the grid (clamp each coordinate)
    far = torch.randn(bsz, 100, 2, generator=g, dtype=torch.float64) * 20.0
    clamped = torch.stack([far[..., 0].clamp(origin[0], x_hi), far[..., 1].clamp(origin[1], y_hi)], -1)
    assert (far != clamped).any(-1).float().mean() > 0.5
    got = bilinear(field, far, origin, spacing)
    want = _bilinear_at(coef, clamped)
    torch.testing.assert_close(got, want, rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------------------------------------------------------
# 8. Ring buffer.
# ---------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("flow_kind", ["uniform", "farrell"])
def test_ring_buffer_memory_is_bounded(flow_kind):
    region = Rect(-5.0, 15.0, -5.0, 5.0)
    if flow_kind == "uniform":
        flow = UniformFlow(speed=1.0, direction_deg=(-30.0, 30.0))
    else:
        flow = FarrellFlow(
            region=region,
            shape=(11, 6),
            speed=1.0,
            direction_deg=(-30.0, 30.0),
            noise=ColouredNoise(gain=0.5),
            substeps=2,
        )
    params = FilamentParams(release_rate=2.0, max_age=12.0, dispersion=0.3, region_margin=1.0)
    plume = FilamentPlume(flow, params, region, spin_up=0.0)
    bsz, dt, cap = 4, 0.5, params.capacity
    assert cap == math.ceil(params.release_rate * params.max_age) == plume.capacity
    g = gen(16)
    state = plume.reset(bsz, dt=dt, generator=g, device=CPU, source=torch.zeros(bsz, 2), spin_up=False)
    for step in range(300):  # 150 s = 12.5 max_age
        state = plume.step(state, dt, generator=g)
        assert state["pos"].shape == (bsz, cap, 2)
        assert state["age"].shape == state["active"].shape == (bsz, cap)
        assert (state["active"].sum(1) <= cap).all()
        assert state["age"].max() <= params.max_age + 1e-4
        outside = ~region.contains(state["pos"], params.region_margin)
        assert not (outside & state["active"]).any(), step
    assert outside.any()  # the check above was not vacuous: filaments did leave
    assert state["time"][0].item() == pytest.approx(150.0)


def test_ring_holds_exactly_the_last_capacity_releases():
    # rate * max_age = 24 is a multiple of rate * dt = 2: after the ring has wrapped, the ages are exactly the j / rate
    # for j = 1 .. capacity (the newest release is dt / n old, the oldest max_age).
    params = FilamentParams(release_rate=4.0, max_age=6.0, dispersion=0.0)
    plume = FilamentPlume(UniformFlow(), params, BIG, spin_up=0.0)
    state = run_plume(plume, 2, steps=57, dt=0.5, seed=17)
    assert state["active"].all()
    ages = state["age"].sort(1).values
    expected = torch.arange(1, params.capacity + 1) / params.release_rate
    torch.testing.assert_close(ages, expected.expand(2, -1), atol=1e-4, rtol=0)


def test_ring_overwrites_oldest_when_capacity_not_multiple_of_releases():
    params = FilamentParams(release_rate=2.0, max_age=3.5, dispersion=0.0)  # capacity 7, 2 releases per 1 s step
    plume = FilamentPlume(UniformFlow(), params, BIG, spin_up=0.0)
    state = run_plume(plume, 1, steps=10, dt=1.0, seed=18)
    ages = state["age"].sort(1).values
    expected = torch.arange(1, params.capacity + 1) / params.release_rate  # 0.5, 1.0, ..., 3.5
    torch.testing.assert_close(ages, expected[None], atol=1e-4, rtol=0)


# ---------------------------------------------------------------------------------------------------------------
# 9. Spin-up alongside running plumes: the ring pointer in the state.
# ---------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("spin_up", [15.0, 3.0], ids=["full-ring", "partial-ring"])
def test_spin_up_aligns_ring_with_existing_batch(spin_up):
    params = FilamentParams(release_rate=2.0, max_age=10.0, dispersion=0.3)
    plume = FilamentPlume(UniformFlow(speed=1.0, direction_deg=(0.0, 360.0)), params, BIG, spin_up=spin_up)
    dt, g = 0.5, gen(19)
    n_new = plume.releases_per_step(dt)
    s1 = plume.reset(3, dt=dt, generator=g, device=CPU, source=torch.zeros(3, 2))
    assert s1["active"].any(1).all() and (s1["time"] == 0).all()
    for _ in range(7):  # move the shared pointer by 7 releases (not a multiple of the capacity 20)
        s1 = plume.step(s1, dt, generator=g)
    src2 = torch.tensor([[5.0, 5.0], [-3.0, 1.0]])
    s2 = plume.reset(2, dt=dt, generator=g, device=CPU, source=src2, alongside=s1)
    written = round(spin_up / dt) * n_new  # slots the spin-up wrote
    assert s2["active"].sum(1).tolist() == [min(written, plume.capacity)] * 2
    assert (s2["time"] == 0).all()
    fresh = plume.reset(2, dt=dt, generator=g, device=CPU, source=src2, spin_up=False)
    assert not fresh["active"].any()
    both = torch.cat([s1, s2], 0)
    before_active = both["active"].clone()
    both = plume.step(both, dt, generator=g)
    newest = both["age"] <= dt + 1e-6  # slots just written
    assert newest.sum(1).tolist() == [n_new] * 5
    assert (newest == newest[:1]).all(), "newest filaments are not in the same slots in every row"
    # every slot the spin-up wrote has the same age in the spun-up rows as in the existing rows
    spun = before_active[3:].all(0)
    assert spun.sum() == min(written, plume.capacity)
    ages = both["age"][:, spun]
    torch.testing.assert_close(ages, ages[:1].expand_as(ages), atol=1e-5, rtol=0)
    # and the newest filaments sit near their own source
    d = (both["pos"][newest].reshape(5, n_new, 2) - both["source"][:, None]).norm(dim=-1)
    assert d.max() < 1.0 * dt + 5 * params.dispersion * math.sqrt(dt)


# ---------------------------------------------------------------------------------------------------------------
# 10. Gaussian filaments carry their amount.
# ---------------------------------------------------------------------------------------------------------------


def test_gaussian_concentration_integrates_to_amount():
    h = 0.05
    axis = torch.arange(-8.0, 8.0 + 1e-9, h, dtype=torch.float64)
    gy, gx = torch.meshgrid(axis, axis, indexing="ij")
    pts = torch.stack([gx.reshape(-1), gy.reshape(-1)], -1)[None]  # (1, P, 2)
    pos = torch.tensor([[[0.3, -0.7]]], dtype=torch.float64)
    for var, q in [(0.3, 2.5), (1.0, 1.0), (2.0, 0.1)]:
        c = gaussian_concentration(
            pts, pos, torch.tensor([[var]], dtype=torch.float64), torch.tensor([[q]], dtype=torch.float64)
        )
        assert (c.sum() * h * h).item() == pytest.approx(q, rel=1e-6)  # Riemann sum of a Gaussian: spectrally exact
        peak = gaussian_concentration(
            pos, pos, torch.tensor([[var]], dtype=torch.float64), torch.tensor([[q]], dtype=torch.float64)
        )
        assert peak.item() == pytest.approx(q / (2 * math.pi * var), rel=1e-12)


def test_plume_concentration_variance_is_initial_plus_growth_times_age():
    # one active filament of age a: c integrates to Q and has per-axis second moment sigma_0^2 + gamma a
    params = FilamentParams(
        release_rate=1.0, max_age=30.0, initial_size=0.4, growth_rate=0.05, dispersion=0.2, amount=3.0
    )
    plume = FilamentPlume(UniformFlow(speed=0.2), params, BIG, spin_up=0.0)
    state = run_plume(plume, 1, steps=12, dt=1.0, seed=20)
    active = torch.zeros_like(state["active"])
    k = int(state["age"][0].argmax())
    active[0, k] = True
    state["active"] = active
    age, centre = state["age"][0, k].item(), state["pos"][0, k]
    var = params.initial_size**2 + params.growth_rate * age
    h = 0.04
    axis = torch.arange(-6.0, 6.0 + 1e-6, h)
    gy, gx = torch.meshgrid(axis + centre[1], axis + centre[0], indexing="ij")
    pts = torch.stack([gx.reshape(-1), gy.reshape(-1)], -1)[None]
    c = plume.concentration(state, pts)[0]
    assert (c.sum() * h * h).item() == pytest.approx(params.amount, rel=1e-4)
    m2 = (c * (pts[0] - centre).square().sum(-1)).sum() / c.sum() / 2
    assert m2.item() == pytest.approx(var, rel=1e-3)


def test_concentration_is_linear_in_filaments():
    g = gen(21)
    pts = torch.randn(2, 50, 2, generator=g, dtype=torch.float64)
    pos = torch.randn(2, 6, 2, generator=g, dtype=torch.float64)
    var = torch.rand(2, 6, generator=g, dtype=torch.float64) + 0.1
    w = torch.rand(2, 6, generator=g, dtype=torch.float64)
    total = gaussian_concentration(pts, pos, var, w)
    parts = sum(gaussian_concentration(pts, pos[:, i : i + 1], var[:, i : i + 1], w[:, i : i + 1]) for i in range(6))
    torch.testing.assert_close(total, parts)
    part2 = gaussian_concentration(pts, pos[:, 2:3], var[:, 2:3], w[:, 2:3])
    w0 = w.clone()
    w0[:, 2] = 0.0  # a switched-off slot contributes nothing
    torch.testing.assert_close(gaussian_concentration(pts, pos, var, w0), total - part2)


def test_farrell_corner_noise_has_the_stationary_std_at_the_paper_substep():
    # The Farrell flow must drive its corners with the same (semi-implicit) noise update as ColouredNoise: the fully
    # explicit update would sit ~22 % above stationary_std() at the paper's h = 1/3 s.
    noise = ColouredNoise(gain=0.5, damping=0.1, bandwidth=0.2)
    flow = FarrellFlow(Rect(0.0, 100.0, 0.0, 100.0), noise=noise, substeps=3)
    g = torch.Generator().manual_seed(3)
    state = flow.init(512, generator=g, device=torch.device("cpu"))
    for _ in range(150):  # 50 s per 50 steps; sample after the stationary draw has been kept for a while
        state = flow.step(state, 1.0, generator=g)
    x = state["noise"][..., 0].reshape(-1).double()
    n = x.numel()
    expected = noise.stationary_std()
    assert abs(x.std().item() - expected) < 5 * expected / math.sqrt(2 * n) + 0.01 * expected, (x.std(), expected)


# ---------------------------------------------------------------------------------------------------------------
# 11. A pure core: the model holds no per-episode state, the ring pointer is in the plume state.
# ---------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("fast_noise", [False, True], ids=["dense-noise", "fast-noise"])
def test_independent_states_of_one_model_do_not_interfere(fast_noise):
    params = FilamentParams(release_rate=2.0, max_age=5.0, dispersion=0.3)  # capacity 10: the rings wrap
    plume = FilamentPlume(UniformFlow(speed=1.0, direction_deg=(0.0, 360.0)), params, BIG, spin_up=2.0)
    plume.fast_noise = fast_noise
    attrs = dict(vars(plume))
    dt = 0.5

    def run(interleave: bool) -> dict:
        ga, gb = gen(31), gen(32)
        a = plume.reset(2, dt=dt, generator=ga, device=CPU, source=torch.zeros(2, 2))
        b = plume.reset(3, dt=dt, generator=gb, device=CPU, source=torch.ones(3, 2))
        for _ in range(7):
            a = plume.step(a, dt, generator=ga)
            if interleave:  # another run on the same model, in between
                b = plume.step(b, dt, generator=gb)
        return a

    alone, shared = run(False), run(True)
    for key in ("pos", "age", "active", "slot", "time"):
        assert torch.equal(alone[key], shared[key]), key
    assert vars(plume) == attrs, "the model's attributes changed while it ran"


def test_ring_pointer_is_part_of_the_state():
    params = FilamentParams(release_rate=2.0, max_age=3.5, dispersion=0.0)  # capacity 7, 2 releases per 1 s step
    plume = FilamentPlume(UniformFlow(), params, BIG, spin_up=0.0)
    g = gen(33)
    state = plume.reset(2, dt=1.0, generator=g, device=CPU, source=torch.zeros(2, 2), spin_up=False)
    assert state["slot"].dtype == torch.long and state["slot"].tolist() == [0, 0]
    for k in range(1, 6):
        before = state
        state = plume.step(state, 1.0, generator=g)
        assert state["slot"].tolist() == [2 * k % 7] * 2
        assert before["slot"].tolist() == [2 * (k - 1) % 7] * 2  # the input state is left as it was
    # the same state stepped again gives the same plume: nothing but the state and the generator matters
    g1, g2 = gen(34), gen(34)
    assert torch.equal(plume.step(state, 1.0, generator=g1)["pos"], plume.step(state, 1.0, generator=g2)["pos"])
    # rows keep their own pointer: a batch of rows from different runs writes each row's own next slots
    other = plume.step(plume.reset(1, dt=1.0, generator=g, device=CPU, source=torch.zeros(1, 2)), 1.0, generator=g)
    both = plume.step(torch.cat([state[:1], other], 0), 1.0, generator=g)
    assert both["slot"].tolist() == [(state["slot"][0].item() + 2) % 7, 4]
    assert both["age"][1, 2:4].tolist() == [1.0, 0.5] and both["active"][1].sum().item() == 4


# ---------------------------------------------------------------------------------------------------------------
# 12. Geometry: angle wrapping, the upflow heading, the source draw.
# ---------------------------------------------------------------------------------------------------------------


def test_wrap_angle_removes_whole_turns():
    x = torch.linspace(-math.pi + 1e-6, math.pi - 1e-6, 101, dtype=torch.float64)
    for k in range(-3, 4):
        torch.testing.assert_close(wrap_angle(x + 2 * math.pi * k), x, atol=1e-12, rtol=0)
    y = torch.rand(10_000, generator=gen(35), dtype=torch.float64) * 200 - 100
    w = wrap_angle(y)
    assert ((w >= -math.pi) & (w < math.pi)).all()
    turns = (y - w) / (2 * math.pi)
    torch.testing.assert_close(turns, turns.round(), atol=1e-9, rtol=0)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_wrap_angle_boundaries(dtype):
    pi = torch.tensor(math.pi, dtype=dtype)
    edges = torch.stack([pi, -pi, torch.zeros((), dtype=dtype)])
    assert wrap_angle(edges).tolist() == [-pi.item(), -pi.item(), 0.0]  # [-π, π): π maps to -π, exactly
    assert wrap_angle(edges).dtype == dtype
    # odd multiples of π, rounded: just inside one end of the range or the other
    odd = wrap_angle(torch.stack([3 * pi, -3 * pi, 5 * pi, -7 * pi]))
    eps = 16 * torch.finfo(dtype).eps * math.pi
    assert ((odd.abs() - math.pi).abs() < eps).all() and (odd >= -pi).all() and (odd < pi).all()


def test_upflow_heading_of_axis_aligned_flows():
    flow = 0.3 * torch.tensor([[-1.0, 0.0], [0.0, 1.0], [0.0, -1.0], [1.0, 1.0], [-1.0, -1.0]])
    torch.testing.assert_close(
        upflow_heading(flow), torch.tensor([0.0, -math.pi / 2, math.pi / 2, -3 * math.pi / 4, math.pi / 4])
    )
    assert upflow_heading(torch.tensor([[0.3, 0.0]])).abs().item() == pytest.approx(math.pi)  # +x flow: ±π
    assert upflow_heading(flow, keepdim=True).shape == (5, 1)
    assert upflow_heading(flow.expand(4, 5, 2)).shape == (4, 5)


def test_draw_sources_is_uniform_in_the_box_and_reproducible():
    x, y = (15.0, 45.0), (25.0, 75.0)
    src = draw_sources(4000, x, y, generator=gen(36))
    assert src.shape == (4000, 2) and src.dtype == torch.float32
    assert ((src[:, 0] >= x[0]) & (src[:, 0] <= x[1]) & (src[:, 1] >= y[0]) & (src[:, 1] <= y[1])).all()
    # uniform: mean at the centre within 5 standard errors (width / sqrt(12 n))
    for j, (lo, hi) in enumerate((x, y)):
        se = (hi - lo) / math.sqrt(12 * src.shape[0])
        assert abs(src[:, j].mean().item() - 0.5 * (lo + hi)) < 5 * se
    assert torch.equal(src, draw_sources(4000, x, y, generator=gen(36)))
    assert not torch.equal(src, draw_sources(4000, x, y, generator=gen(37)))
    fixed = draw_sources(3, (30.0, 30.0), (50.0, 50.0), generator=gen(38))
    assert torch.equal(fixed, torch.tensor([[30.0, 50.0]] * 3))
