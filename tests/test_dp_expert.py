"""The DP expert (Algorithm 1): block transition operator, recursions checked by hand, sparse = dense, the policy."""

import math

import pytest
import torch
from tensordict import TensorDict

import plume_rl
from plume_rl.physics.grid import Rect
from plume_rl.policies.blocks import (
    BlockGrid,
    apply_backward,
    apply_forward,
    dense_transition,
    transition_stencil,
)
from plume_rl.policies.dp_expert import (
    DenseHMMSourceMap,
    DPExpert,
    HMMSourceMap,
    MeasuredFlowMap,
    update_source_probability,
)

pytestmark = pytest.mark.usefixtures("one_thread")


def _uniform(b, m, u, v=0.0):
    f = torch.zeros(b, m, 2)
    f[..., 0], f[..., 1] = u, v
    return f


# ---------------------------------------------------------------- the transition operator
def test_sparse_operators_equal_dense_matrix():
    g = BlockGrid(Rect(0, 20, 0, 15), 4, 3)
    gen = torch.Generator().manual_seed(0)
    flow = 2 * torch.randn(3, g.m, 2, generator=gen)
    s, n = transition_stencil(flow, g, 1.0, diffusivity=0.5)
    a = dense_transition(s, n)
    x = torch.rand(3, g.m, generator=gen)
    torch.testing.assert_close(apply_forward(x, s, n), torch.bmm(x.unsqueeze(1), a).squeeze(1))
    torch.testing.assert_close(apply_backward(x, s, n), torch.bmm(a, x.unsqueeze(-1)).squeeze(-1))


def test_stencil_is_a_substochastic_local_matrix():
    g = BlockGrid(Rect(0, 50, 0, 50), 10, 10)
    flow = 3 * torch.randn(2, g.m, 2, generator=torch.Generator().manual_seed(1))
    s, n = transition_stencil(flow, g, 1.0, diffusivity=1.0)
    assert n > 1  # 3 m/s over 5 m blocks needs sub-steps (stability guard)
    assert (s >= 0).all() and (s[:, 1:].sum(1) <= 0.9 + 1e-6).all()
    a = dense_transition(s, 1)  # one sub-step: only the block itself and its 4 neighbours
    assert ((a > 0).sum(-1) <= 5).all()
    a = dense_transition(s, n)
    assert (a >= 0).all() and (a.sum(-1) <= 1 + 1e-5).all()
    assert (a.sum(-1) < 1 - 1e-3).any()  # chemicals leave through the boundary


def test_stencil_mean_displacement_is_u_dt():
    # upwind advection moves the mean of a blob by exactly (u, v) dt away from the boundary
    g = BlockGrid(Rect(0, 100, 0, 100), 20, 20)
    u, v, dt = 1.3, -0.6, 1.0
    s, n = transition_stencil(_uniform(1, g.m, u, v), g, dt, diffusivity=0.7)
    c = g.centers()
    p = torch.zeros(1, g.m)
    p[0, g.index(torch.tensor([50.0, 50.0]))] = 1.0
    q = apply_forward(p, s, n)
    mean0, mean1 = (p[0, :, None] * c).sum(0), (q[0, :, None] * c).sum(0)
    torch.testing.assert_close(mean1 - mean0, torch.tensor([u * dt, v * dt]), atol=1e-5, rtol=0)
    assert math.isclose(float(q.sum()), 1.0, abs_tol=1e-6)


def test_stencil_rejects_bad_parameters():
    g = BlockGrid(Rect(0, 10, 0, 10), 2, 2)
    with pytest.raises(ValueError, match="diffusivity"):
        transition_stencil(_uniform(1, 4, 1.0), g, 1.0, diffusivity=-1)
    with pytest.raises(ValueError, match="max_outflow"):
        transition_stencil(_uniform(1, 4, 1.0), g, 1.0, max_outflow=0)
    with pytest.raises(ValueError, match="nx"):
        BlockGrid(Rect(0, 10, 0, 10), 0, 2)


# ---------------------------------------------------------------- the recursions, by hand on a chain
def test_recursions_on_a_chain_by_hand():
    # 1 x 4 chain, flow +x, no diffusion: a block keeps (1 - c) and passes c to its east neighbour
    g = BlockGrid(Rect(0, 20, 0, 5), 4, 1)
    c = 0.4
    s, n = transition_stencil(_uniform(1, 4, c * 5.0), g, 1.0)
    assert n == 1
    eps_d = 0.5
    hmm = HMMSourceMap(1, g, horizon=10, epsilon_d=eps_d, epsilon_nd=0.1)
    e = torch.eye(4)
    hmm.reset_rows(torch.tensor([True]), prior=e[:1, :].clone())  # pi = e0: the source is in block 0
    # t0, vehicle in block 0, detection: beta = Psi(t0) e0 = e0, pi stays e0, alpha = pi
    hmm.update(s, n, torch.tensor([0]), torch.tensor([True]))
    torch.testing.assert_close(hmm.beta[0], e[0])
    torch.testing.assert_close(hmm.pi[0], e[0])
    torch.testing.assert_close(hmm.alpha[0], e[0])
    # t1, vehicle in block 1, detection: beta = (I + A) e1 / 2 = ((2 - c) e1 + c e0) / 2
    hmm.update(s, n, torch.tensor([1]), torch.tensor([True]))
    beta = ((2 - c) * e[1] + c * e[0]) / 2
    torch.testing.assert_close(hmm.beta[0], beta)
    pi = (1 - eps_d) * e[0] + eps_d * beta / beta.norm()
    pi = pi / pi.sum()
    torch.testing.assert_close(hmm.pi[0], pi)
    # alpha(t1) = (pi + 1 * alpha(t0) A) / 2, alpha(t0) A = e0 A = (1 - c) e0 + c e1
    torch.testing.assert_close(hmm.alpha[0], (pi + (1 - c) * e[0] + c * e[1]) / 2)
    # t2, vehicle in block 2, no detection: beta = (I + A + A^2) e2 / 3
    hmm.update(s, n, torch.tensor([2]), torch.tensor([False]))
    a = dense_transition(s, n)[0]
    beta2 = (e[2] + a @ e[2] + a @ a @ e[2]) / 3
    torch.testing.assert_close(hmm.beta[0], beta2)
    torch.testing.assert_close(beta2, torch.tensor([c * c, 2 * c * (1 - c) + c, 1 + (1 - c) + (1 - c) ** 2, 0]) / 3)


def test_update_source_probability():
    pi = torch.full((2, 4), 0.25)
    beta = torch.tensor([[1.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]])
    out = update_source_probability(pi, beta, torch.tensor([True, False]), 0.5, 0.5, pi)
    torch.testing.assert_close(out.sum(-1), torch.ones(2))
    assert (out >= 0).all()
    assert out[0, 0] > 0.25 > out[1, 0]  # a detection raises the blocks in beta, a miss lowers them
    # a miss that would drive pi negative is clamped at zero
    assert out[1, 0] == 0.0
    # a row that would vanish falls back on the prior
    flat = torch.full((1, 100), 0.01)  # (1 + 0.5) 0.01 - 0.5 * 0.1 < 0 everywhere
    prior = torch.zeros(1, 100)
    prior[0, 7] = 1.0
    out = update_source_probability(flat, torch.ones(1, 100), torch.tensor([False]), 0.5, 0.5, prior)
    torch.testing.assert_close(out, prior)


# ---------------------------------------------------------------- sparse = dense
def _random_drive(maps, steps, seed, reset_at=()):
    g = maps[0].grid
    gen = torch.Generator().manual_seed(seed)
    b = maps[0].pi.shape[0]
    for t in range(steps):
        flow = torch.randn(b, g.m, 2, generator=gen) + torch.tensor([1.0, 0.0])
        s, n = transition_stencil(flow, g, 1.0, diffusivity=0.3)
        block = torch.randint(0, g.m, (b,), generator=gen)
        det = torch.rand(b, generator=gen) < 0.4
        searched = torch.rand(b, generator=gen) * 0.2
        if t in reset_at:
            mask = torch.rand(b, generator=gen) < 0.5
            for mp in maps:
                mp.reset_rows(mask)
        for mp in maps:
            mp.update(s, n, block, det, searched)


def test_sparse_maps_equal_dense_maps():
    g = BlockGrid(Rect(0, 30, 0, 20), 6, 4)
    kw = dict(epsilon_d=0.3, epsilon_nd=0.05)
    sparse, dense = HMMSourceMap(5, g, horizon=40, **kw), DenseHMMSourceMap(5, g, **kw)
    _random_drive([sparse, dense], 30, seed=3, reset_at=(10, 21))
    for name in ("pi", "alpha", "beta"):
        torch.testing.assert_close(getattr(sparse, name), getattr(dense, name), atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(sparse.count, dense.count)
    # Psi is the time average of Phi(t_n, t_i) (eq. 14) and Phi(t_n, t_0) the product of the A's (eq. 7)
    assert torch.allclose(dense.psi.sum(-1), dense.psi.sum(-1).clamp(0, 1))


def test_short_horizon_truncates_old_releases_only():
    g = BlockGrid(Rect(0, 30, 0, 20), 6, 4)
    short, dense = HMMSourceMap(4, g, horizon=5), DenseHMMSourceMap(4, g)
    _random_drive([short, dense], 4, seed=4)
    torch.testing.assert_close(short.beta, dense.beta)  # n < horizon: exact
    _random_drive([short, dense], 20, seed=5)
    assert not torch.allclose(short.beta, dense.beta, atol=1e-6)  # n > horizon: old releases dropped
    assert (short.beta <= dense.beta + 1e-6).all()


def test_maps_reject_bad_parameters():
    g = BlockGrid(Rect(0, 10, 0, 10), 2, 2)
    with pytest.raises(ValueError, match="epsilon_d"):
        HMMSourceMap(1, g, epsilon_d=1.5)
    with pytest.raises(ValueError, match="horizon"):
        HMMSourceMap(1, g, horizon=0)


# ---------------------------------------------------------------- flow from the vehicle's measurements
def test_measured_flow_map():
    g = BlockGrid(Rect(0, 100, 0, 100), 10, 10)
    fm = MeasuredFlowMap(1, g.centers(), length_scale=10.0)
    est = fm.update(torch.tensor([[50.0, 50.0]]), torch.tensor([[1.0, 0.5]]), 1.0)
    torch.testing.assert_close(est, torch.tensor([1.0, 0.5]).expand(1, g.m, 2))  # one reading: everywhere
    est = fm.update(torch.tensor([[10.0, 10.0]]), torch.tensor([[0.0, -1.0]]), 1.0)
    near = g.index(torch.tensor([10.0, 10.0]))
    far = g.index(torch.tensor([90.0, 90.0]))
    mid = g.index(torch.tensor([50.0, 50.0]))
    assert est[0, near, 1] < -0.8 and est[0, mid, 1] > 0.3  # each reading dominates near where it was taken
    assert -0.6 < est[0, far, 1] < 0.1  # far from both: near the mean of the readings
    fm.reset_rows(torch.tensor([True]))
    assert fm.wsum.abs().sum() == 0


# ---------------------------------------------------------------- the policy
def test_dp_expert_policy_runs_on_bare_and_transformed_env():
    for transforms in (False, True):
        env = plume_rl.make_env("steady", 4, seed=0, transforms=transforms, max_steps=30)
        pol = DPExpert(env, blocks=(10, 10))
        data = env.rollout(30, pol, break_when_any_done=False)
        assert data["action"].shape == (4, 30, 1)
        assert torch.isfinite(data["action"]).all()
        assert pol.pi.shape == (4, 100) and torch.allclose(pol.pi.sum(-1), torch.ones(4))
        assert pol.alpha.shape == (4, 100)


def test_dp_expert_resets_only_starting_rows():
    env = plume_rl.make_env("steady", 3, seed=0, transforms=True)
    pol = DPExpert(env, blocks=(10, 10))
    td = env.reset()
    for _ in range(5):
        td = env.step(pol(td))["next"]
    before = pol.pi.clone()
    td.set("is_init", torch.tensor([[False], [True], [False]]))
    pol(td)
    assert int(pol.map.count[1]) == 1 and int(pol.map.count[0]) == 6 and int(pol.map.count[2]) == 6
    assert not torch.allclose(pol.pi[1], before[1])


def test_dp_expert_oracle_flow_is_the_true_field():
    env = plume_rl.make_env("paper", 2, seed=0)
    pol = DPExpert(env, oracle_flow=True)
    td = env.reset()
    pol(td)
    truth = env.flow_at(pol.centers.expand(2, -1, -1))
    torch.testing.assert_close(pol.flow_map, truth)


def test_dp_expert_search_update_discounts_the_searched_block():
    # a vehicle that stays in a block and does not end the episode there lowers that block's source probability
    env = plume_rl.make_env("steady", 1, seed=0)
    pos = torch.tensor([[50.0, 50.0]])
    result = {}
    for search in (False, True):
        pol = DPExpert(env, blocks=(10, 10), search_update=search)
        k = int(pol.grid.index(pos))
        for t in range(4):
            td = TensorDict(
                {
                    "position": pos,
                    "flow": torch.tensor([[1.0, 0.0]]),
                    "detection": torch.ones(1, 1),
                    "time": torch.full((1, 1), float(t)),
                },
                batch_size=[1],
            )
            pol(td)
        result[search] = float(pol.pi[0, k])
    assert pol.searched_fraction == pytest.approx(2 * 2.0 * 1.0 * 1.0 / 100.0)
    assert result[True] < result[False]


def test_dp_expert_sparse_and_dense_policies_agree():
    env = plume_rl.make_env("steady", 2, seed=1, transforms=True, max_steps=25)
    a, b = DPExpert(env, blocks=(6, 6)), DPExpert(env, blocks=(6, 6), dense=True)
    td = env.reset()
    for _ in range(25):
        ta, tb = a(td.clone()), b(td.clone())
        torch.testing.assert_close(a.pi, b.pi, atol=1e-5, rtol=1e-4)
        torch.testing.assert_close(ta["action"], tb["action"])
        td = env.step_and_maybe_reset(ta)[1]


def test_dp_expert_rejects_bad_options():
    env = plume_rl.make_env("steady", 1, seed=0)
    with pytest.raises(ValueError, match="prior"):
        DPExpert(env, prior="nowhere")
    with pytest.raises(ValueError, match="target"):
        DPExpert(env, target="beta")
    with pytest.raises(ValueError, match="diffusivity"):
        DPExpert(env, diffusivity=-1.0)


def test_registry_dp_paper_is_the_paper_config():
    from plume_rl.policies import registry
    from plume_rl.policies.dp_expert import PAPER_CONFIG

    module, cls, kwargs = registry._BUILTINS["dp-paper"]
    assert (module, cls) == ("plume_rl.policies.dp_expert", "DPExpert")
    assert {k: v for k, v in kwargs.items() if k != "env"} == PAPER_CONFIG
