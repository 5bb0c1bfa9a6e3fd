"""Network factories and exploration modules (plume_rl.modules) on the real env."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.envs.utils import ExplorationType, check_env_specs, set_exploration_type
from torchrl.modules import TanhModule, set_recurrent_mode
from torchrl.objectives import ClipPPOLoss, DDPGLoss

from plume_rl.envs.factory import make_env
from plume_rl.modules import (
    PlumeEpsilonGreedy,
    gaussian_exploration,
    input_dim,
    lstm_actor,
    lstm_critic,
    lstm_gaussian_actor,
    lstm_value,
    make_primers,
    mlp_actor,
    mlp_critic,
    mlp_gaussian_actor,
    mlp_value,
    ou_exploration,
    q_critic,
    wrap_heading,
)
from plume_rl.modules.frames import _VectorHeading
from plume_rl.training.losses import circular_distance
from plume_rl.transforms.observation import standard_transforms

B, MAX_STEPS, OBS = 4, 30, 9


def make(history: int = 0, max_steps: int = MAX_STEPS):
    return standard_transforms(make_env("steady", B, seed=0, max_steps=max_steps), history=history)


def in_heading_range(x: torch.Tensor) -> bool:
    return bool(((x >= -math.pi - 1e-6) & (x <= math.pi + 1e-6)).all() and torch.isfinite(x).all())


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


# ------------------------------------------------------------------------------------------------------ MLPs


@pytest.mark.parametrize("history", [0, 3])
def test_mlp_actor_critic_shapes(history):
    env = make(history)
    keys = ["observation", "history"] if history else "observation"
    dim = input_dim(env, keys)
    assert dim == OBS + history * (OBS + 1)
    actor, critic = mlp_actor(dim, in_key=keys, hidden=(32, 32)), mlp_critic(dim, in_key=keys, hidden=(32,))
    td = env.rollout(5, actor, break_when_any_done=False)
    assert td["action"].shape == (B, 5, 1) and in_heading_range(td["action"])
    critic(td)
    assert td["state_action_value"].shape == (B, 5, 1)
    assert "action" in critic.in_keys and actor.out_keys[-1] == "action"
    # the output layer bounds the heading even for huge inputs
    big = TensorDict({k: torch.full((B, env.observation_spec[k].shape[-1]), 1e4) for k in actor.in_keys}, [B])
    assert in_heading_range(actor(big)["action"])


@pytest.mark.parametrize("distribution", ["tanh_normal", "normal"])
def test_mlp_gaussian_actor_and_value(distribution):
    env = make()
    actor, value = mlp_gaussian_actor(OBS, hidden=(32,), distribution=distribution), mlp_value(OBS, hidden=(32,))
    with torch.no_grad():
        td = env.rollout(5, actor, break_when_any_done=False)
    assert td["action"].shape == (B, 5, 1) and td["action_log_prob"].shape == (B, 5)
    if distribution == "tanh_normal":
        assert in_heading_range(td["action"])
    value(td)
    assert td["state_value"].shape == (B, 5, 1)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        a1, a2 = actor(td[:, 0].clone())["action"], actor(td[:, 0].clone())["action"]
    torch.testing.assert_close(a1, a2)
    loss = ClipPPOLoss(actor, value)
    td.set(("next", "state_value"), torch.zeros(B, 5, 1))
    td.set("advantage", torch.randn(B, 5, 1))
    td.set("value_target", torch.randn(B, 5, 1))
    out = loss(td)
    assert torch.isfinite(out["loss_objective"]) and torch.isfinite(out["loss_critic"])


# ------------------------------------------------------------------------------------------------------ LSTMs


def _recurrent_env(*modules, max_steps: int = MAX_STEPS):
    env = make(max_steps=max_steps)
    for primer in make_primers(*modules):
        env.append_transform(primer)
    return env


def test_primers_keys_and_specs():
    actor, critic = lstm_actor(OBS), lstm_critic(OBS)
    env = _recurrent_env(actor, critic)
    check_env_specs(env, seed=0)
    spec = env.observation_spec
    assert spec["actor_rec", "h"].shape == (B, 2, 64) and spec["critic_rec", "c"].shape == (B, 3, 64)
    with pytest.raises(ValueError, match="share"):
        make_primers(lstm_actor(OBS), lstm_actor(OBS))


def _first_steps(entries: dict, rec_keys: tuple[str, ...]) -> TensorDict:
    """8 one-step sequences ``[8, 1]`` of ``entries``: first steps, zero one-layer states (16) under ``rec_keys``."""
    states = {(k, x): torch.zeros(8, 1, 1, 16) for k in rec_keys for x in ("h", "c")}
    return TensorDict({**entries, "is_init": torch.ones(8, 1, 1, dtype=torch.bool), **states}, [8, 1])


def test_shortcut_heads_read_the_current_observation_beside_the_lstm():
    torch.manual_seed(0)
    entries = {"observation": torch.randn(8, 1, OBS), "action": torch.rand(8, 1, 1) * 2 - 1}
    td = _first_steps(entries, ("actor_rec", "critic_rec"))
    for shortcut in (False, True):
        actor = lstm_actor(OBS, hidden_size=16, num_layers=1, head=(16,), shortcut=shortcut)
        critic = q_critic(OBS, recurrent=True, hidden_size=16, head=(16,), num_q=1, shortcut=shortcut)
        # an LSTM that writes zeros whatever it reads: only the shortcut can tell the observations apart
        for lstm in (actor[0].lstm, critic.trunk.lstm):
            for p in lstm.parameters():
                torch.nn.init.zeros_(p)
        with torch.no_grad(), set_recurrent_mode(True):
            action = actor(td.clone())["action"]
            q = critic(td.clone())["state_action_value"]
            q_one_action = critic(td.clone().set("action", torch.zeros(8, 1, 1)))["state_action_value"]
        # without the shortcut only the critic's action input varies; with it, the observation too
        assert [bool(x.std(0).max() > 1e-4) for x in (action, q, q_one_action)] == [shortcut, True, shortcut]
        if shortcut:
            assert critic.embed_keys == ["critic_embed", "observation"]
    with pytest.raises(ValueError, match="shortcut needs a recurrent trunk"):
        q_critic(OBS, shortcut=True)


def test_recurrent_ppo_networks_read_the_window_and_the_shortcut():
    torch.manual_seed(0)
    hist = 6
    entries = {"observation": torch.randn(8, 1, OBS), "history": torch.randn(8, 1, hist)}
    td = _first_steps(entries, ("actor_rec", "value_rec"))
    keys = ["observation", "history"]
    for shortcut in (False, True):
        actor = lstm_gaussian_actor(OBS + hist, in_key=keys, hidden_size=16, head=(16,), shortcut=shortcut)
        value = lstm_value(OBS + hist, in_key=keys, hidden_size=16, head=(16,), shortcut=shortcut)
        with torch.no_grad(), set_recurrent_mode(True):  # the LSTMs read both entries
            base = value(td.clone())["state_value"]
            moved = value(td.clone().set("history", torch.randn(8, 1, hist)))["state_value"]
        assert not torch.allclose(base, moved)
        # LSTMs that write zeros whatever they read: only the shortcut can tell the inputs apart
        for net in (actor, value):
            for lstm in [m for m in net.modules() if isinstance(m, torch.nn.LSTM)]:
                for p in lstm.parameters():
                    torch.nn.init.zeros_(p)
        with torch.no_grad(), set_recurrent_mode(True):
            loc = actor(td.clone())["loc"]
            v = value(td.clone())["state_value"]
        assert [bool(x.std(0).max() > 1e-4) for x in (loc, v)] == [shortcut, shortcut]


@pytest.mark.parametrize(
    ("recurrent", "state", "resets"),
    [(False, True, True), (False, False, True), (True, True, False), (True, True, True)],
)
def test_the_selecting_lstm_gives_torchrls_lstm_module_numbers(recurrent, state, resets):
    """One step: every entry to the bit. Sequences: the output to the bit without resets after ``t = 0``, to float
    rounding with them (the pieces are padded and unrolled together, where ``LSTMModule`` packs them), in values and
    gradients; the next states, ``LSTMModule``'s placeholders, are not written."""
    from torchrl.modules import LSTMModule

    from plume_rl.modules.lstm import _lstm

    torch.manual_seed(0)
    lean = _lstm(5, 8, 2, "x", "y", "rec")
    ref = LSTMModule(input_size=5, hidden_size=8, num_layers=2, in_keys=lean.in_keys, out_keys=lean.out_keys)
    ref.load_state_dict(lean.state_dict())
    batch = (3, 6) if recurrent else (3,)
    is_init = torch.rand(*batch, 1) < 0.3
    if recurrent:
        is_init[:, 1:] &= resets
        assert bool(is_init[:, 1:].any()) == resets
    td = TensorDict(
        {
            "x": torch.randn(*batch, 5, requires_grad=True),
            "is_init": is_init,
            "rec": {"h": torch.randn(*batch, 2, 8), "c": torch.randn(*batch, 2, 8)},
            "other": torch.arange(math.prod(batch)).reshape(batch),  # an entry neither reads
            "next": {"reward": torch.randn(*batch, 1)},
        },
        batch_size=batch,
    )
    if not state:  # a first step: no state yet
        del td["rec"]
    with set_recurrent_mode(recurrent):
        a, b = lean(td.copy()), ref(td.copy())
    if not recurrent:
        assert set(a.keys(True, True)) == set(b.keys(True, True))
        for key in b.keys(True, True):
            assert torch.equal(a[key], b[key]), key
        return
    assert set(a.keys(True, True)) == set(td.keys(True, True)) | {"y"}
    grads = [
        torch.autograd.grad(out["y"].square().sum(), [td["x"], *net.parameters()]) for out, net in ((a, lean), (b, ref))
    ]
    if resets:
        torch.testing.assert_close(a["y"], b["y"], rtol=0, atol=1e-6)
        for ga, gb in zip(*grads, strict=True):
            torch.testing.assert_close(ga, gb, rtol=0, atol=1e-5)
    else:
        assert torch.equal(a["y"], b["y"])
        assert all(torch.equal(ga, gb) for ga, gb in zip(*grads, strict=True))


def test_lstm_actor_resets_at_is_init_and_matches_recurrent_mode():
    actor = lstm_actor(OBS, hidden_size=16, head=(16,))
    env = _recurrent_env(actor, max_steps=12)
    with torch.no_grad():
        td = env.rollout(30, actor, break_when_any_done=False)
    init = td["is_init"].squeeze(-1)
    assert init[:, 0].all() and init[:, 1:].any(), "the rollout should cross at least one episode boundary"
    assert in_heading_range(td["action"])
    # the state fed to the actor at every episode start is zero, and nonzero (carried) after the first step
    h = td["actor_rec", "h"]
    assert h[init].abs().max() == 0
    assert (h[:, 1][~init[:, 1]].abs().sum(-1).sum(-1) > 0).all()
    # the action at an episode start equals a fresh run of the actor on that observation alone
    fresh = TensorDict(
        {
            "observation": td["observation"][init],
            "is_init": torch.ones(int(init.sum()), 1, dtype=torch.bool),
            ("actor_rec", "h"): torch.randn_like(h[init]),  # garbage: must be ignored at is_init
            ("actor_rec", "c"): torch.randn_like(h[init]),
        },
        [int(init.sum())],
    )
    with torch.no_grad():
        torch.testing.assert_close(actor(fresh)["action"], td["action"][init])
    # recurrent mode over [B, T] reproduces the step-by-step actions, from the whole rollout and from a slice that
    # starts mid-episode. It uses the state stored at the first step of each sub-sequence (the slice start and every
    # is_init step, where the primer stored zeros) and ignores the others, overwritten here.
    keys = ("observation", "is_init", ("actor_rec", "h"), ("actor_rec", "c"))
    for start in (0, 5):
        seq = td[:, start:].select(*keys).clone()
        unused = ~seq["is_init"].squeeze(-1)
        unused[:, 0] = False
        for k in keys[2:]:
            seq.get(k)[unused] = torch.randn_like(seq.get(k)[unused])
        with torch.no_grad(), set_recurrent_mode(True):
            torch.testing.assert_close(actor(seq)["action"], td["action"][:, start:], atol=1e-5, rtol=1e-5)
        with torch.no_grad():  # sanity: outside recurrent mode the overwritten states would change the actions
            assert not torch.allclose(actor(seq.clone())["action"], td["action"][:, start:], atol=1e-4)


@pytest.mark.parametrize("kind", ["gaussian", "ou", "plume"])
def test_collector_with_lstm_actor_and_exploration(kind):
    actor = lstm_actor(OBS, hidden_size=16, head=(16,))
    env = _recurrent_env(actor, max_steps=12)
    spec = env.action_spec_unbatched
    explore = {"gaussian": gaussian_exploration, "ou": ou_exploration, "plume": PlumeEpsilonGreedy}[kind](spec)
    collector = Collector(env, TensorDictSequential(actor, explore), frames_per_batch=B * 5, total_frames=B * 15)
    try:
        for batch in collector:
            explore.step(batch.numel())
            assert batch.shape == (B, 5) and in_heading_range(batch["action"])
            assert ("next", "actor_rec", "h") in batch.keys(True)
    finally:
        collector.shutdown()


def _zero_output_layer(actor) -> None:
    last = [m for m in actor.modules() if isinstance(m, torch.nn.Linear)][-1]
    torch.nn.init.zeros_(last.weight)
    torch.nn.init.zeros_(last.bias)


@pytest.mark.parametrize("recurrent", [False, True])
def test_upflow_frame_actor_steers_relative_to_the_measured_upflow(recurrent):
    actor = lstm_actor(OBS, hidden_size=8, head=(8,), frame="upflow") if recurrent else mlp_actor(OBS, frame="upflow")
    env = _recurrent_env(actor) if recurrent else make()
    _zero_output_layer(actor)  # pre-activation 0: relative heading 0
    with torch.no_grad():
        td = actor(env.reset())
    u = td["flow"]
    assert wrap_heading(td["action"] - torch.atan2(-u[..., 1:], -u[..., :1])).abs().max() < 1e-5
    # a relative heading of +pi/2 is the upflow direction turned a quarter left; the action stays in [-pi, pi]
    td = env.reset()[:3]
    td["flow"] = torch.tensor([[-1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    with torch.no_grad():
        last = [m for m in actor.modules() if isinstance(m, torch.nn.Linear)][-1]
        last.bias.fill_(math.atanh(0.5))  # pi * tanh = pi/2
        heading = actor(td)["action"].squeeze(-1)
    # upflow is 0 (flow along -x), pi (flow along +x) and -pi/2 (flow along +y)
    assert wrap_heading(heading - torch.tensor([math.pi / 2, -math.pi / 2, 0.0])).abs().max() < 1e-5
    assert in_heading_range(heading)


@pytest.mark.parametrize("recurrent", [False, True])
@pytest.mark.parametrize("frame", ["absolute", "upflow"])
def test_vector_heading_output_is_atan2_of_two_entries_starting_at_zero(recurrent, frame):
    kw = dict(frame=frame, heading_output="vector")
    actor = lstm_actor(OBS, hidden_size=8, head=(8,), **kw) if recurrent else mlp_actor(OBS, **kw)
    env = _recurrent_env(actor) if recurrent else make()
    last = [m for m in actor.modules() if isinstance(m, torch.nn.Linear)][-1]
    assert last.out_features == 2 and last.bias.tolist() == [1.0, 0.0]  # an untrained actor heads at 0 rad
    td = env.reset()[:4]
    td["flow"] = torch.tensor([[-1.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    up = torch.tensor([0.0, math.pi, -math.pi / 2, math.pi / 2]) if frame == "upflow" else torch.zeros(4)
    with torch.no_grad():
        torch.nn.init.zeros_(last.weight)
        last.bias.copy_(torch.tensor([-1.0, -1.0]))  # atan2(-1, -1) = -3/4 pi
        out = actor(td)
    assert out["action_param"].shape == (4, 2)
    heading = out["action"].squeeze(-1)
    assert wrap_heading(heading - up + 0.75 * math.pi).abs().max() < 1e-5
    assert in_heading_range(heading)
    with pytest.raises(ValueError, match="heading_output must be one of"):
        mlp_actor(OBS, heading_output="sine")


def test_vector_heading_turns_through_downflow_where_the_tanh_output_saturates():
    """A cast's turn, -105 deg to +102 deg from upflow, learned by the circular loss from the pre-activation.

    The loss's gradient turns the heading the short way, through straight downflow (+-pi): the pi tanh output ends
    there and saturates (docs/training.md, the twenty-sixth session), the atan2 output passes it.
    """
    start, target = math.radians(-105.0), torch.tensor([math.radians(102.0)])
    tanh_out = TanhModule(in_keys=["p"], out_keys=["a"], low=-math.pi, high=math.pi)
    vector_out = _VectorHeading()
    finals = {}
    for name, p0, head in (
        ("tanh", torch.tensor([math.atanh(start / math.pi)]), lambda p: tanh_out(TensorDict(p=p))["a"]),
        ("vector", torch.tensor([math.cos(start), math.sin(start)]), vector_out),
    ):
        p = p0.clone().requires_grad_(True)
        opt = torch.optim.SGD([p], lr=0.5)
        for _ in range(200):
            loss = circular_distance(head(p), target).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        with torch.no_grad():
            finals[name] = (float(circular_distance(head(p), target).mean()), p.detach())
    assert finals["vector"][0] < 1e-3  # reached +102 deg
    tanh_loss, tanh_p = finals["tanh"]
    assert tanh_loss > 0.5 and float(tanh_p) < -2.5  # stuck at the end, -pi, its tanh saturated
    # at the origin the vector output's gradient is finite
    z = torch.zeros(2, requires_grad=True)
    vector_out(z).sum().backward()
    assert torch.isfinite(z.grad).all()


@pytest.mark.parametrize("recurrent", [False, True])
def test_upflow_frame_gaussian_actor_centres_on_the_measured_upflow(recurrent):
    if recurrent:
        actor = lstm_gaussian_actor(OBS, hidden_size=8, head=(8,), frame="upflow", scale_init=0.1)
        env = _recurrent_env(actor)
    else:
        actor, env = mlp_gaussian_actor(OBS, hidden=(8,), frame="upflow", scale_init=0.1), make()
    _zero_output_layer(actor)  # loc pre-activation 0: mean heading = upflow
    td = env.reset()[:3]
    td["flow"] = torch.tensor([[-1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        out = actor(td.clone())
    # upflow is 0 (flow along -x), pi (flow along +x) and -pi/2 (flow along +y)
    expected = torch.tensor([0.0, math.pi, -math.pi / 2])
    assert wrap_heading(out["action"].squeeze(-1) - expected).abs().max() < 1e-5
    # sampled: the log-probability is that of a Normal around the upflow mean, whatever the flow's direction
    with torch.no_grad():
        out = actor(td.clone())
    loc, scale = out["loc"].squeeze(-1), out["scale"].squeeze(-1)
    assert wrap_heading(loc - expected).abs().max() < 1e-5
    ref = torch.distributions.Normal(loc, scale).log_prob(out["action"].squeeze(-1))
    torch.testing.assert_close(out["action_log_prob"], ref)
    with pytest.raises(ValueError, match="normal"):
        mlp_gaussian_actor(OBS, frame="upflow", distribution="tanh_normal")


def test_upflow_frame_critic_sees_the_relative_heading():
    critic = mlp_critic(OBS, frame="upflow")
    flow = torch.tensor([[1.0, 0.0], [0.0, -2.0]])
    obs = torch.zeros(2, OBS)
    upflow = torch.atan2(-flow[:, 1:], -flow[:, :1])
    td = critic(TensorDict({"observation": obs, "flow": flow, "action": upflow}, [2]))
    assert torch.allclose(td["critic_action_features"], torch.tensor([[1.0, 0.0], [1.0, 0.0]]), atol=1e-6)
    # continuous across the wrap: headings pi - 1e-4 and -pi + 1e-4 are 2e-4 apart for the critic too
    a = torch.tensor([[math.pi - 1e-4], [-math.pi + 1e-4]])
    td = critic(TensorDict({"observation": obs, "flow": flow[:1].expand(2, 2), "action": a}, [2]))
    assert (td["state_action_value"][0] - td["state_action_value"][1]).abs() < 1e-3
    with pytest.raises(ValueError, match="frame"):
        mlp_critic(OBS, frame="egocentric")


def test_lstm_critic_and_ddpg_loss():
    actor, critic = lstm_actor(OBS, hidden_size=16, head=(16,)), lstm_critic(OBS, hidden_size=16, head=(16,))
    env = _recurrent_env(actor, critic)
    with torch.no_grad():
        td = env.rollout(10, actor, break_when_any_done=False)
    with set_recurrent_mode(True):
        q = critic(td.clone())["state_action_value"]
    assert q.shape == (B, 10, 1)
    # the critic's state in the env stays the primer's zeros (only the actor runs while collecting)
    assert td["critic_rec", "h"].abs().max() == 0
    loss = DDPGLoss(actor, critic, delay_actor=False, delay_value=False)
    out = loss(td)
    assert torch.isfinite(out["loss_actor"]) and torch.isfinite(out["loss_value"])
    (out["loss_actor"] + out["loss_value"]).backward()
    assert all(p.grad is not None for p in critic.parameters())


def test_lstm_gaussian_actor_and_value():
    actor, value = lstm_gaussian_actor(OBS, hidden_size=16), lstm_value(OBS, hidden_size=16)
    env = _recurrent_env(actor, value, max_steps=8)
    check_env_specs(env, seed=0)
    with torch.no_grad():
        td = env.rollout(12, actor, break_when_any_done=False)
    assert (
        td["action"].shape == (B, 12, 1) and td["action_log_prob"].shape == (B, 12) and in_heading_range(td["action"])
    )
    with torch.no_grad(), set_recurrent_mode(True):
        v = value(td.clone())["state_value"]
        lp = actor.get_dist(td.clone()).log_prob(td["action"])
    assert v.shape == (B, 12, 1)
    torch.testing.assert_close(lp.reshape(B, 12), td["action_log_prob"], atol=1e-4, rtol=1e-4)


# ------------------------------------------------------------------------------------------------ exploration


def _td(since: list[float]) -> TensorDict:
    n = len(since)
    return TensorDict({"action": torch.full((n, 1), 3.0), "time_since_detection": torch.tensor(since).view(n, 1)}, [n])


def test_plume_epsilon_greedy_noise_only_off_plume():
    explore = PlumeEpsilonGreedy(eps_init=0.0, eps_end=0.0, sigma_init=1.0, sigma_end=1.0, calm_after=5.0)
    td = explore(_td([0.0, 5.0, 5.5, 100.0] * 8))
    a = td["action"].view(8, 4)
    assert (a[:, :2] == 3.0).all() and (a[:, 2:] != 3.0).all() and in_heading_range(a)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        assert (explore(_td([100.0] * 8))["action"] == 3.0).all()
    # eps = 1: lost rows get a uniform random heading
    uniform = PlumeEpsilonGreedy(eps_init=1.0, eps_end=1.0, sigma_init=0.0, sigma_end=0.0, calm_after=5.0)
    a = uniform(_td([0.0] * 500 + [50.0] * 500))["action"].squeeze(-1)
    assert (a[:500] == 3.0).all() and a[500:].std() > 1.4 and in_heading_range(a)


def test_plume_epsilon_greedy_correlated_noise_is_an_ar1_process_reset_at_episode_start():
    torch.manual_seed(0)
    tau, n, steps = 8.0, 2000, 40
    explore = PlumeEpsilonGreedy(eps_init=0.0, eps_end=0.0, sigma_init=0.5, sigma_end=0.5, correlation_steps=tau)
    noise = []
    for t in range(steps):
        td = _td([50.0] * n)
        td.set("action", torch.zeros(n, 1))  # far from ±π: no wrap
        td.set("is_init", torch.full((n, 1), t == 20))  # every episode restarts at step 20
        noise.append(explore(td)["action"].squeeze(-1))
    x = torch.stack(noise)  # (steps, n)
    rho = math.exp(-1.0 / tau)

    def corr(a, b):
        return float(torch.corrcoef(torch.stack([a, b]))[0, 1])

    assert x.std(1).sub(0.5).abs().max() < 0.05  # stationary: sigma at every step, the first one too
    assert corr(x[10], x[11]) == pytest.approx(rho, abs=0.05) and corr(x[10], x[14]) == pytest.approx(rho**4, abs=0.05)
    assert abs(corr(x[19], x[20])) < 0.07  # drawn afresh at is_init
    # correlation_steps = 0: the white noise of the paper's module, draw for draw
    torch.manual_seed(1)
    white = PlumeEpsilonGreedy(eps_init=0.0, eps_end=0.0, sigma_init=0.5, sigma_end=0.5)(_td([50.0] * 8))["action"]
    torch.manual_seed(1)
    torch.testing.assert_close(white, wrap_heading(3.0 + torch.randn(8, 1) * 0.5))
    with pytest.raises(ValueError, match="correlation_steps"):
        PlumeEpsilonGreedy(correlation_steps=-1.0)


def test_plume_epsilon_greedy_on_env_and_fallback():
    env = make()
    actor = mlp_actor(OBS, hidden=(16,))
    explore = PlumeEpsilonGreedy(sigma_init=1.0, sigma_end=1.0, calm_after=2.0)
    with torch.no_grad():
        td = env.rollout(MAX_STEPS, TensorDictSequential(actor, explore), break_when_any_done=False)
        clean = actor(td.clone())["action"]
    calm = td["time_since_detection"] <= 2.0
    torch.testing.assert_close(td["action"][calm], clean[calm])
    if (~calm).any():
        assert (td["action"][~calm] != clean[~calm]).any()
    # the bare env has no time_since_detection: tracked from detection / time / is_init
    fb = PlumeEpsilonGreedy(eps_init=0.0, eps_end=0.0, sigma_init=1.0, sigma_end=1.0, calm_after=2.0)
    steps = [(0.0, 1.0, True), (1.0, 0.0, False), (2.0, 0.0, False), (3.0, 0.0, False), (4.0, 1.0, False)]
    noisy = []
    for t, det, init in steps:
        td = TensorDict(
            {
                "action": torch.zeros(1, 1),
                "time": torch.tensor([[t]]),
                "detection": torch.tensor([[det]]),
                "is_init": torch.tensor([[init]]),
            },
            [1],
        )
        noisy.append(bool(fb(td)["action"].item() != 0.0))
    assert noisy == [False, False, False, True, False]


def test_gaussian_and_ou_anneal():
    env = make()
    spec = env.action_spec_unbatched
    g = gaussian_exploration(spec, sigma_init=1.0, sigma_end=0.2, annealing_num_steps=100)
    o = ou_exploration(spec, eps_init=1.0, eps_end=0.5, annealing_num_steps=100)
    p = PlumeEpsilonGreedy(spec, eps_init=0.4, eps_end=0.1, sigma_init=1.0, sigma_end=0.5, annealing_num_steps=100)
    for m in (g, o, p):
        m.step(50)
    assert g.sigma.item() == pytest.approx(0.6) and o.eps.item() == pytest.approx(0.75)
    assert p.eps.item() == pytest.approx(0.25) and p.sigma.item() == pytest.approx(0.75)
    for m in (g, o, p):
        m.step(1000)
    assert g.sigma.item() == pytest.approx(0.2) and o.eps.item() == pytest.approx(0.5)
    assert p.eps.item() == pytest.approx(0.1) and p.sigma.item() == pytest.approx(0.5)
    actor = mlp_actor(OBS, hidden=(16,))
    for m in (g, o):
        policy = TensorDictSequential(actor, m)
        with torch.no_grad():
            td = env.rollout(5, policy, break_when_any_done=False)
            clean = actor(td.clone())["action"]
            assert in_heading_range(td["action"]) and not torch.allclose(td["action"], clean)
            with set_exploration_type(ExplorationType.DETERMINISTIC):
                torch.testing.assert_close(policy(td.clone())["action"], clean)


def test_wrap_heading():
    x = torch.tensor([0.0, math.pi + 0.5, -math.pi - 0.5, 7 * math.pi])
    torch.testing.assert_close(wrap_heading(x).cos(), x.cos())
    assert in_heading_range(wrap_heading(x))
