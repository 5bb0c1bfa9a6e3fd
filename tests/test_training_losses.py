"""Loss factories: DDPG with targets, circular behaviour cloning, PPO with GAE, on real env data."""

import math

import torch

import plume_rl
from plume_rl.modules import mlp_actor, mlp_critic, mlp_gaussian_actor, mlp_value
from plume_rl.training.losses import circular_bc_loss, circular_distance, ddpg_loss, ppo_loss


def _data(steps=20):
    env = plume_rl.make_env("steady", 4, seed=0, transforms=True, max_steps=30)
    actor = mlp_actor(9, hidden=(32,))
    with torch.no_grad():
        data = env.rollout(steps, actor, break_when_any_done=False)
    return actor, data


def test_circular_distance_is_smooth_across_pi():
    a = torch.tensor([math.pi - 0.05, 0.0, 1.0])
    b = torch.tensor([-math.pi + 0.05, math.pi, 1.0])
    d = circular_distance(a, b)
    assert d[0] < 0.01 and abs(float(d[1]) - 2.0) < 1e-6 and float(d[2]) == 0.0


def test_ddpg_loss_trains_and_soft_updates_targets():
    actor, data = _data()
    critic = mlp_critic(9, hidden=(32,))
    loss, target = ddpg_loss(actor, critic, gamma=0.95, tau=0.1)
    opt = torch.optim.Adam(loss.parameters(), lr=1e-3)
    before = [p.clone() for p in loss.target_value_network_params.values(True, True)]
    out = loss(data.reshape(-1))
    assert {"loss_actor", "loss_value"} <= set(out.keys())
    (out["loss_actor"] + out["loss_value"]).backward()
    opt.step()
    target.step()
    after = list(loss.target_value_network_params.values(True, True))
    assert any(not torch.equal(a, b) for a, b in zip(before, after, strict=True))


def test_circular_bc_pretraining_lowers_the_bc_loss():
    torch.manual_seed(0)
    _, data = _data()
    flat = data.reshape(-1).clone()
    flow = flat["flow"]
    flat["action"] = torch.atan2(-flow[:, 1:2], -flow[:, 0:1])  # the upflow expert's headings (≈ ±π here)
    student = mlp_actor(9, hidden=(64,))
    bc = circular_bc_loss(student)
    opt = torch.optim.Adam(bc.parameters(), lr=3e-3)
    first = float(bc(flat)["loss_bc"].detach())
    for _ in range(150):
        opt.zero_grad()
        bc(flat)["loss_bc"].backward()
        opt.step()
    assert float(bc(flat)["loss_bc"].detach()) < 0.5 * first


def test_ppo_loss_with_gae():
    env = plume_rl.make_env("steady", 4, seed=0, transforms=True, max_steps=30)
    actor, value = mlp_gaussian_actor(9, hidden=(32,)), mlp_value(9, hidden=(32,))
    with torch.no_grad():
        data = env.rollout(20, actor, break_when_any_done=False)
    loss, advantage = ppo_loss(actor, value, gamma=0.99, lmbda=0.95, clip_epsilon=0.2, entropy_coef=1e-3)
    with torch.no_grad():
        advantage(data)
    assert "advantage" in data.keys()
    out = loss(data.reshape(-1))
    total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
    total.backward()
    assert torch.isfinite(total)
