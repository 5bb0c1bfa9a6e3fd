"""The TD3 learner, padded episodes, recomputed recurrent states and expert labels, against their references."""

import copy
import math

import pytest
import torch
from tensordict import TensorDict

from plume_rl.envs import make_env
from plume_rl.modules import lstm_actor, make_primers, mlp_actor, q_critic
from plume_rl.policies import SurgeCastPolicy
from plume_rl.training.cloning import BehaviourCloning
from plume_rl.training.dagger import EXPERT_ACTION_KEY, ExpertLabeller
from plume_rl.training.losses import masked_bc_loss
from plume_rl.training.replay import (
    DISCOUNT_KEY,
    MASK_KEY,
    TRAJ_KEY,
    episode_bounds,
    pad_episodes,
    recompute_states,
)
from plume_rl.training.td3 import TD3Learner
from plume_rl.transforms import standard_transforms

pytestmark = pytest.mark.usefixtures("one_thread")

OBS = 4


def _bandit_batch(n: int, generator: torch.Generator) -> TensorDict:
    """One-step episodes: observation (cos θ*, sin θ*, 0, 0), reward cos(action − θ*), then the episode ends."""
    target = (torch.rand(n, 1, generator=generator) * 2 - 1) * math.pi
    obs = torch.cat([target.cos(), target.sin(), torch.zeros(n, 2)], -1)
    action = (torch.rand(n, 1, generator=generator) * 2 - 1) * math.pi
    nxt = {
        "observation": obs,
        "reward": torch.cos(action - target),
        "terminated": torch.ones(n, 1, dtype=torch.bool),
        "done": torch.ones(n, 1, dtype=torch.bool),
    }
    td = TensorDict({"observation": obs, "action": action, "next": nxt}, batch_size=[n])
    td.set(TRAJ_KEY, torch.arange(n))
    return td, target


def test_td3_learns_a_heading_bandit():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    actor = mlp_actor(OBS, hidden=(64, 64))
    critic = q_critic(OBS, head=(64, 64), num_q=2, layer_norm=True)
    learner = TD3Learner(actor, critic, gamma=0.9, tau=0.05, lr_actor=1e-3, lr_critic=3e-3, policy_noise=0.1)
    test, target = _bandit_batch(512, g)
    with torch.no_grad():
        before = torch.cos(actor(test.copy()).get("action") - target).mean()
    for _ in range(600):
        learner.update(_bandit_batch(128, g)[0])
    with torch.no_grad():
        after = torch.cos(actor(test.copy()).get("action") - target).mean()
    assert abs(float(before)) < 0.3 and float(after) > 0.9


def _plain_update(learner: TD3Learner, batch: TensorDict) -> None:
    """The reference for :meth:`TD3Learner.update` (DDPG settings): full backward passes, one lerp per parameter."""
    mask = torch.ones_like(batch.get(("next", "reward")))
    loss_value, cur = learner.critic_loss(batch, mask)
    learner.opt_critic.zero_grad(set_to_none=True)
    loss_value.backward()
    torch.nn.utils.clip_grad_norm_(learner.critic.parameters(), learner.max_grad_norm)
    learner.opt_critic.step()
    loss_actor, _ = learner.actor_loss(cur, mask, 0.0)
    learner.opt_actor.zero_grad(set_to_none=True)
    loss_actor.backward()  # also fills the critic's gradients, which the next critic step discards
    torch.nn.utils.clip_grad_norm_(learner.actor.parameters(), learner.max_grad_norm)
    learner.opt_actor.step()
    with torch.no_grad():
        for net, target in ((learner.actor, learner.target_actor), (learner.critic, learner.target_critic)):
            for p, tp in zip(net.parameters(), target.parameters(), strict=True):
                tp.copy_(tp + learner.tau * (p - tp))


def test_update_matches_the_plain_reference_bit_for_bit():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(3)
    actor, critic = mlp_actor(OBS, hidden=(32, 32)), q_critic(OBS, head=(32, 32))
    kwargs = dict(gamma=0.9, tau=0.25, lr_actor=1e-3, lr_critic=1e-3, policy_noise=0.0, actor_every=1)
    fast, plain = TD3Learner(actor, critic, **kwargs), TD3Learner(copy.deepcopy(actor), copy.deepcopy(critic), **kwargs)
    # the reference's Adam loops over the parameters (torch's default on the CPU); the learner's is multi-tensor
    plain.opt_actor = torch.optim.Adam(plain.actor.parameters(), lr=1e-3, foreach=False)
    plain.opt_critic = torch.optim.Adam(plain.critic.parameters(), lr=1e-3, foreach=False)
    for _ in range(5):
        batch, _ = _bandit_batch(64, g)
        fast.update(batch.clone())
        _plain_update(plain, batch.clone())
    for (name, a), b in zip(fast.state_dict().items(), plain.state_dict().values(), strict=True):
        if name != "updates":
            assert torch.equal(a, b), name
    moved = zip(actor.state_dict().values(), fast.target_actor.state_dict().values(), strict=True)
    assert any(not torch.equal(a, b) for a, b in moved)  # the targets trail the networks


def test_fused_adam_matches_the_default_to_rounding():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(4)
    actor, critic = mlp_actor(OBS, hidden=(32, 32)), q_critic(OBS, head=(32, 32), num_q=2)
    kwargs = dict(gamma=0.9, tau=0.25, lr_actor=1e-3, lr_critic=1e-3, policy_noise=0.0, actor_every=1)
    fused = TD3Learner(actor, critic, fused_adam=True, **kwargs)
    default = TD3Learner(copy.deepcopy(actor), copy.deepcopy(critic), **kwargs)
    assert fused.opt_critic.defaults["fused"] and fused.opt_actor.defaults["fused"]
    assert default.opt_critic.defaults["foreach"] and not default.opt_critic.defaults["fused"]
    for _ in range(5):
        batch, _ = _bandit_batch(64, g)
        fused.update(batch.clone())
        default.update(batch.clone())
    pairs = list(zip(fused.state_dict().values(), default.state_dict().values(), strict=True))
    assert all(torch.allclose(a.float(), b.float(), atol=1e-5) for a, b in pairs)
    assert any(not torch.equal(a, b) for a, b in pairs)  # another rounding: a run with it is another draw


def test_td_target_is_the_clipped_double_q_and_ends_at_termination():
    torch.manual_seed(0)
    actor, critic = mlp_actor(OBS, hidden=(16,)), q_critic(OBS, head=(16,), num_q=2)
    learner = TD3Learner(actor, critic, gamma=0.5, tau=0.1, lr_actor=1e-3, lr_critic=1e-3, policy_noise=0.0)
    batch, _ = _bandit_batch(8, torch.Generator().manual_seed(1))
    batch.set(("next", "terminated"), torch.tensor([True, False] * 4).unsqueeze(-1))
    y = learner.td_target(batch)
    nxt = batch.get("next").copy()
    with torch.no_grad():
        learner.target_actor(nxt)
        q = torch.minimum(*learner.target_critic.q(nxt))
    r = batch.get(("next", "reward"))
    expected = torch.where(batch.get(("next", "terminated")), r, r + 0.5 * q)
    torch.testing.assert_close(y, expected)
    # n-step transitions bootstrap with their own discount, gamma^m
    discount = torch.tensor([0.5, 0.25, 0.125, 0.5] * 2).unsqueeze(-1)
    batch.set(DISCOUNT_KEY, discount)
    expected = torch.where(batch.get(("next", "terminated")), r, r + discount * q)
    torch.testing.assert_close(learner.td_target(batch), expected)


def _episodes(lengths: list[int], dim: int = OBS) -> TensorDict:
    ids = torch.cat([torch.full((n,), -(i + 1)) for i, n in enumerate(lengths)])
    t = torch.cat([torch.arange(n) for n in lengths])
    td = TensorDict(
        {"observation": torch.randn(len(ids), dim), "action": torch.randn(len(ids), 1), "step": t}, [len(ids)]
    )
    td.set(TRAJ_KEY, ids)
    td.set("is_init", (t == 0).unsqueeze(-1))
    return td


def test_pad_episodes_keeps_every_step_in_order_and_masks_the_padding():
    data = _episodes([3, 1, 4])
    starts, lengths = episode_bounds(data.get(TRAJ_KEY))
    assert starts.tolist() == [0, 3, 4] and lengths.tolist() == [3, 1, 4]
    padded = pad_episodes(data)
    assert padded.shape == (3, 4)
    mask = padded.get(MASK_KEY)
    assert mask.sum(1).tolist() == [3, 1, 4]
    torch.testing.assert_close(padded.get("observation")[mask], data.get("observation"))
    assert (padded.get("step")[0] == torch.tensor([0, 1, 2, 2])).all()  # padding repeats the last step


def test_behaviour_cloning_gathers_only_what_the_actor_reads_and_steps_as_on_the_whole_data():
    torch.manual_seed(0)
    actor = lstm_actor(OBS, hidden_size=8, head=(8,))
    data = _episodes([3, 2, 9, 4])
    data.set("junk", torch.randn(len(data), 64))  # e.g. the critic's stored states: nothing the actor reads
    data.set(("next", "observation"), torch.randn(len(data), OBS))
    reference = copy.deepcopy(actor)
    opt = torch.optim.Adam(reference.parameters(), lr=1e-3, foreach=False)  # the cloner's is multi-tensor
    padded = pad_episodes(data)
    cloning = BehaviourCloning(actor, data, recurrent=True, batch_size=2, lr=1e-3)
    assert set(cloning.demos.keys(True, True)) == {"observation", "is_init", "action", TRAJ_KEY, MASK_KEY}
    for step in range(3):
        torch.manual_seed(step)
        loss = cloning.step()
        torch.manual_seed(step)  # the same episodes, from all the data
        ref = masked_bc_loss(reference, padded[torch.randint(4, (2,))], recurrent=True)
        opt.zero_grad()
        ref.backward()
        opt.step()
        assert loss == float(ref.detach())
    for a, b in zip(actor.state_dict().values(), reference.state_dict().values(), strict=True):
        assert torch.equal(a, b)


def test_recompute_states_matches_a_step_by_step_rollout():
    torch.manual_seed(0)
    actor = lstm_actor(OBS, hidden_size=8, num_layers=2, head=(8,))
    data = _episodes([5, 2, 7])
    for k in (("actor_rec", "h"), ("actor_rec", "c"), ("next", "actor_rec", "h"), ("next", "actor_rec", "c")):
        data.set(k, torch.full((data.shape[0], 2, 8), 9.0))  # garbage to be overwritten
    recompute_states(data, actor)
    # reference: each episode alone, one step at a time, carrying the state by hand
    for start, n in zip(*episode_bounds(data.get(TRAJ_KEY)), strict=True):
        h = c = torch.zeros(1, 2, 8)
        for t in range(int(n)):
            i = int(start) + t
            step = TensorDict(
                {"observation": data["observation"][i : i + 1], "is_init": data["is_init"][i : i + 1]}, [1]
            )
            step.set(("actor_rec", "h"), h)
            step.set(("actor_rec", "c"), c)
            torch.testing.assert_close(data.get(("actor_rec", "h"))[i : i + 1], h)
            with torch.no_grad():
                actor(step)
            h, c = step.get(("next", "actor_rec", "h")), step.get(("next", "actor_rec", "c"))
            torch.testing.assert_close(data.get(("next", "actor_rec", "h"))[i : i + 1], h)


def test_recurrent_losses_ignore_padded_steps():
    torch.manual_seed(0)
    actor = lstm_actor(OBS, hidden_size=8, head=(8,))
    critic = q_critic(OBS, recurrent=True, hidden_size=8, head=(8,))
    learner = TD3Learner(actor, critic, gamma=0.9, tau=0.1, lr_actor=1e-3, lr_critic=1e-3, recurrent=True)
    b, t = 3, 5
    td = TensorDict(
        {
            "observation": torch.randn(b, t, OBS),
            "action": torch.randn(b, t, 1),
            "is_init": torch.zeros(b, t, 1, dtype=torch.bool),
            TRAJ_KEY: torch.zeros(b, t, dtype=torch.long),
            "next": {
                "observation": torch.randn(b, t, OBS),
                "reward": torch.randn(b, t, 1),
                "terminated": torch.zeros(b, t, 1, dtype=torch.bool),
            },
        },
        [b, t],
    )
    for key in ("actor_rec", "critic_rec"):
        for part in ("h", "c"):
            td.set((key, part), torch.randn(b, t, *(2 if key == "actor_rec" else 1, 8)))
            td.set(("next", key, part), torch.randn(b, t, *(2 if key == "actor_rec" else 1, 8)))
    td["is_init"][:, 0] = True
    mask = torch.ones(b, t, dtype=torch.bool)
    mask[1, 3:] = False
    td.set(MASK_KEY, mask)
    other = td.clone()
    other["next", "reward"][1, 3:] = 1e3  # only padded steps differ
    other["action"][1, 3:] = 2.0
    m = mask.unsqueeze(-1).float()
    torch.manual_seed(1)
    a, _ = learner.critic_loss(td, m)
    torch.manual_seed(1)
    b_, _ = learner.critic_loss(other, m)
    torch.testing.assert_close(a, b_)
    torch.testing.assert_close(masked_bc_loss(actor, td, recurrent=True), masked_bc_loss(actor, other, recurrent=True))


def test_expert_labeller_writes_the_experts_heading_and_leaves_the_action():
    env = standard_transforms(make_env("paper", 4, seed=0))
    labeller = ExpertLabeller(SurgeCastPolicy(env))
    reference = SurgeCastPolicy(env)
    td = env.reset()
    for _ in range(5):
        td.set("action", torch.full((4, 1), 0.25))
        labeller(td)
        expected = reference(td.copy()).get("action")
        torch.testing.assert_close(td.get(EXPERT_ACTION_KEY), expected)
        assert (td.get("action") == 0.25).all()
        td = env.step_mdp(env.step(td))


def test_primers_cover_the_critic_trunk():
    actor = lstm_actor(OBS, hidden_size=8)
    critic = q_critic(OBS, recurrent=True, hidden_size=8)
    keys = {k for p in make_primers(actor, critic) for k in p.primers.keys(True, True)}
    assert ("critic_rec", "h") in keys and ("actor_rec", "h") in keys
