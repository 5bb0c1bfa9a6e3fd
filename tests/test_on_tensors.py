"""The networks' forward on a dict of tensors, and the TD3 update built on it, against their tensordict references."""

import copy

import pytest
import torch
from tensordict import TensorDict
from torchrl.modules import set_recurrent_mode

from plume_rl.modules import lstm_actor, mlp_actor, q_critic, wrap_heading
from plume_rl.modules.on_tensors import entries_of, forward_entries
from plume_rl.training.dagger import EXPERT_ACTION_KEY
from plume_rl.training.losses import circular_distance, masked_mean
from plume_rl.training.replay import MASK_KEY, TRAJ_KEY
from plume_rl.training.td3 import TD3Learner

pytestmark = pytest.mark.usefixtures("one_thread")

OBS, HIST, B, T = 5, 6, 4, 7


def _batch(recurrent: bool, *, resets: bool = False, seed: int = 0) -> TensorDict:
    """``[B, T]`` slices (some starting an episode) or ``[B * T]`` transitions: every entry a learner reads."""
    g = torch.Generator().manual_seed(seed)
    shape = (B, T) if recurrent else (B * T,)

    def randn(*s):
        return torch.randn(*shape, *s, generator=g)

    is_init = torch.zeros(*shape, 1, dtype=torch.bool)
    if recurrent:
        is_init[::2, 0] = True
        if resets:
            is_init[1, 4] = True
    td = TensorDict(
        {
            "observation": randn(OBS),
            "history": randn(HIST),
            "flow": randn(2),
            "action": randn(1),
            "is_init": is_init,
            TRAJ_KEY: torch.arange(B * T).reshape(shape) - 6,  # some expert rows (negative ids)
            EXPERT_ACTION_KEY: randn(1),
            "next": {
                "observation": randn(OBS),
                "history": randn(HIST),
                "flow": randn(2),
                "reward": randn(1),
                "terminated": torch.rand(*shape, 1, generator=g) < 0.2,
            },
        },
        batch_size=shape,
    )
    if recurrent:
        for rec, layers in (("actor_rec", 2), ("critic_rec", 1)):
            for part in ("h", "c"):
                td.set((rec, part), randn(layers, 8))
                td.set(("next", rec, part), randn(layers, 8))
        mask = torch.ones(shape, dtype=torch.bool)
        mask[2, 5:] = False
        td.set(MASK_KEY, mask)
    return td


def _networks(recurrent: bool, frame: str, shortcut: bool, layer_norm: bool, heading: str = "tanh"):
    torch.manual_seed(0)
    keys = ["observation", "history"]
    if recurrent:
        actor = lstm_actor(
            OBS + HIST,
            in_key=keys,
            hidden_size=8,
            num_layers=2,
            head=(16,),
            frame=frame,
            shortcut=shortcut,
            heading_output=heading,
        )
    else:
        actor = mlp_actor(OBS + HIST, in_key=keys, hidden=(16, 16), frame=frame, heading_output=heading)
    critic = q_critic(
        OBS + HIST,
        in_key=keys,
        recurrent=recurrent,
        hidden_size=8,
        head=(16, 16),
        num_q=2,
        layer_norm=layer_norm,
        frame=frame,
        shortcut=shortcut,
    )
    return actor, critic


CASES = [  # recurrent, frame, shortcut, layer_norm, the actor's heading output
    (False, "absolute", False, True, "tanh"),
    (False, "upflow", False, False, "tanh"),
    (False, "upflow", False, True, "vector"),
    (True, "absolute", False, True, "tanh"),
    (True, "upflow", True, False, "tanh"),
    (True, "upflow", True, True, "vector"),
    (True, "absolute", True, True, "tanh"),
]


@pytest.mark.parametrize(
    ("recurrent", "frame", "shortcut", "layer_norm", "heading", "resets"),
    [(*case, resets) for case in CASES for resets in ([False, True] if case[0] else [False])],
)
def test_forward_entries_gives_the_tensordict_forwards_numbers_and_gradients(
    recurrent, frame, shortcut, layer_norm, heading, resets
):
    actor, critic = _networks(recurrent, frame, shortcut, layer_norm, heading)
    batch = _batch(recurrent, resets=resets)
    for sequences in [False, True] if recurrent else [False]:
        td, entries = batch.clone(), entries_of(batch.clone())
        with set_recurrent_mode(sequences):
            actor(td)
            critic(td)
        forward_entries(actor, entries, batch.shape, recurrent=sequences)
        critic.embed_entries(entries, batch.shape, recurrent=sequences)
        qs = critic.q_entries(entries, batch.shape)
        outputs = ["action", "action_param", *critic.embed_keys]
        if not sequences:  # one step also gives the next states; sequences give only the outputs (see the module)
            outputs += [k for k in td.keys(True, True) if k[0] == "next" and k[1].endswith("_rec")]
        for key in outputs:
            assert torch.equal(entries[key], td.get(key)), key
        for j, q in enumerate(qs):
            assert torch.equal(q, td.get(("q", str(j)))), j
        grads = []
        for loss in (td.get(("q", "1")).sum() + td.get("action").sum(), qs[1].sum() + entries["action"].sum()):
            params = [*actor.parameters(), *critic.parameters()]
            grads.append(torch.autograd.grad(loss, params, allow_unused=True))
        for a, b in zip(*grads, strict=True):
            assert (a is None and b is None) or torch.equal(a, b)


def _reference_update(learner: TD3Learner, batch: TensorDict, bc_weight: float) -> dict[str, float]:
    """:meth:`TD3Learner.update` as it was written on tensordicts (every network called on the tensordict)."""
    rec = learner.recurrent
    mask = batch.get(MASK_KEY, None)
    reward = batch.get(("next", "reward"))
    mask = torch.ones_like(reward) if mask is None else mask.reshape(reward.shape).to(reward.dtype)
    with torch.no_grad():
        nxt = batch.get("next").copy()
        if rec:
            nxt.set("is_init", torch.zeros_like(batch.get("is_init")))
        with set_recurrent_mode(rec):
            learner.target_actor(nxt)
            learner.target_critic.embed(nxt)
        a = nxt.get("action")
        eps = (torch.randn_like(a) * learner.policy_noise).clamp(-learner.noise_clip, learner.noise_clip)
        nxt.set("action", wrap_heading(a + eps))
        q_next = torch.stack(learner.target_critic.q(nxt)).min(0).values
        terminated = batch.get(("next", "terminated")).to(reward.dtype)
        y = reward + learner.gamma * (1.0 - terminated) * q_next
    cur = batch.copy()
    with set_recurrent_mode(rec):
        learner.critic.embed(cur)
    losses = [
        masked_mean(torch.nn.functional.smooth_l1_loss(q, y, reduction="none"), mask) for q in learner.critic.q(cur)
    ]
    loss_value = torch.stack(losses).sum()
    learner.opt_critic.zero_grad(set_to_none=True)
    loss_value.backward()
    torch.nn.utils.clip_grad_norm_(learner.critic.parameters(), learner.max_grad_norm)
    learner.opt_critic.step()
    learner.updates += 1
    td = cur.copy()
    for key in learner.critic.embed_keys:
        td.set(key, td.get(key).detach())
    with set_recurrent_mode(rec):
        learner.actor(td)
    q = learner.critic.heads[0](td).get(("q", "0"))
    q_term = -masked_mean(q, mask) / masked_mean(q.detach().abs(), mask).clamp_min(1e-3)
    bc = masked_mean(circular_distance(td.get("action"), td.get(EXPERT_ACTION_KEY)), mask)
    loss_actor = q_term + bc_weight * bc
    learner.opt_actor.zero_grad(set_to_none=True)
    params = list(learner.actor.parameters())
    loss_actor.backward(inputs=params)
    torch.nn.utils.clip_grad_norm_(params, learner.max_grad_norm)
    learner.opt_actor.step()
    learner.soft_update()
    return {
        name: float(x.detach()) for name, x in (("loss_value", loss_value), ("loss_actor", loss_actor), ("loss_bc", bc))
    }


@pytest.mark.parametrize(("recurrent", "frame", "shortcut", "layer_norm", "heading"), CASES)
def test_td3_update_on_tensors_is_the_tensordict_update_to_the_bit(recurrent, frame, shortcut, layer_norm, heading):
    actor, critic = _networks(recurrent, frame, shortcut, layer_norm, heading)
    kwargs = dict(gamma=0.9, tau=0.1, lr_actor=1e-3, lr_critic=1e-3, policy_noise=0.2, actor_every=1)
    kwargs["recurrent"] = recurrent
    fast = TD3Learner(actor, critic, **kwargs)
    ref = TD3Learner(copy.deepcopy(actor), copy.deepcopy(critic), **kwargs)
    for i in range(4):
        batch = _batch(recurrent, resets=i == 3, seed=i)  # the last with a reset inside a slice
        torch.manual_seed(i)
        got = fast.update(batch.clone(), bc_weight=0.5)
        torch.manual_seed(i)
        want = _reference_update(ref, batch.clone(), 0.5)
        for key, value in want.items():
            assert got[key] == value, key
    for (name, a), b in zip(fast.state_dict().items(), ref.state_dict().values(), strict=True):
        assert torch.equal(a, b), name
