"""The classical baselines: surge/cast (Li et al. 2006) and infotaxis (Vergassola et al. 2007)."""

from __future__ import annotations

import copy
import math

import pytest
import torch
from tensordict import TensorDict

import plume_rl
from plume_rl.evaluation import run_episodes, summarize
from plume_rl.policies import RandomHeadingPolicy
from plume_rl.policies.infotaxis import InfotaxisPolicy, segment_distance
from plume_rl.policies.surge_cast import CAST, FIND, SURGE, SurgeCastPolicy
from plume_rl.transforms import standard_transforms

POLICIES = [SurgeCastPolicy, InfotaxisPolicy]


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def steady():
    """An env only for its scenario (never reset here): 100 m x 100 m, flow 1 m/s along +x, success radius 2 m."""
    return plume_rl.make_env("steady", 4, seed=0)


def obs(b, *, pos=(60.0, 50.0), flow=(1.0, 0.0), det=0.0, t=0.0, init=None):
    """A hand-made observation; scalars are broadcast to every row."""

    def rows(x, width):
        x = torch.as_tensor(x, dtype=torch.float32)
        return x.expand(b, width).clone() if x.dim() <= 1 else x.clone()

    td = TensorDict(
        {
            "position": rows(pos, 2),
            "heading": torch.zeros(b, 1),
            "flow": rows(flow, 2),
            "concentration": rows(det, 1).reshape(b, 1),
            "detection": rows(det, 1).reshape(b, 1),
            "time": rows(t, 1).reshape(b, 1),
        },
        batch_size=[b],
    )
    if init is not None:
        td.set("is_init", torch.as_tensor(init, dtype=torch.bool).reshape(b, 1))
    return td


def state(policy) -> dict[str, torch.Tensor]:
    if isinstance(policy, SurgeCastPolicy):
        names = ["mode", "last_time", "last_point", "side", "sign", "leg_end", "legs", "mean_flow"]
    else:
        names = ["posterior", "mean_flow", "_count", "_prev"]
    return {n: getattr(policy, n).clone() for n in names}


def wrapped(angle: float | torch.Tensor) -> torch.Tensor:
    a = torch.as_tensor(angle)
    return torch.remainder(a + math.pi, 2 * math.pi) - math.pi


# ---------------------------------------------------------------------------------------------------- both policies
@pytest.mark.parametrize("transformed", [False, True], ids=["bare", "transforms"])
@pytest.mark.parametrize("cls", POLICIES)
def test_action_shape_and_rollout(cls, transformed):
    env = plume_rl.make_env("steady", 3, seed=0, plume={"spin_up": 20.0})
    if transformed:
        env = standard_transforms(env)
    policy = cls(env)
    td = env.rollout(6, policy, break_when_any_done=False)
    assert td["action"].shape == (3, 6, 1)
    assert torch.isfinite(td["action"]).all()
    assert (td["action"].abs() <= math.pi + 1e-6).all()


@pytest.mark.parametrize("key", ["is_init", "time"])
@pytest.mark.parametrize("cls", POLICIES)
def test_resets_only_rows_that_start(cls, key, steady):
    b = 4
    policy = cls(steady)
    policy(obs(b, init=[True] * b))
    for t in range(1, 6):  # some history: detections in rows 0 and 1
        det = torch.tensor([1.0, 1.0, 0.0, 0.0]) * (t % 2)
        pos = torch.tensor([[60.0 - t, 50.0], [60.0 - t, 40.0], [60.0, 50.0 + t], [70.0, 50.0 - t]])
        policy(obs(b, pos=pos, det=det.unsqueeze(-1), t=float(t), init=[False] * b))
    starts = torch.tensor([True, False, True, False])
    new_pos = torch.tensor([[80.0, 30.0], [55.0, 40.0], [75.0, 60.0], [70.0, 44.0]])
    times = torch.where(starts, 0.0, 6.0).unsqueeze(-1)
    init = starts if key == "is_init" else None
    td = obs(b, pos=new_pos, flow=(0.9, 0.2), t=times, init=init)

    cont = copy.deepcopy(policy)  # the same policy, told that no row starts
    no_start = obs(b, pos=new_pos, flow=(0.9, 0.2), t=6.0, init=[False] * b)
    fresh = cls(steady)  # a new policy, every row starting
    all_start = obs(b, pos=new_pos, flow=(0.9, 0.2), t=0.0, init=[True] * b)
    a = policy(td)["action"]
    a_cont = cont(no_start)["action"]
    fresh(all_start)

    s, s_cont, s_fresh = state(policy), state(cont), state(fresh)
    for name in s:
        torch.testing.assert_close(s[name][~starts], s_cont[name][~starts], msg=name)
        torch.testing.assert_close(s[name][starts], s_fresh[name][starts], msg=name)
    torch.testing.assert_close(a[~starts], a_cont[~starts])


# ---------------------------------------------------------------------------------------------------- surge / cast
def test_surge_heads_upflow_on_detection(steady):
    policy = SurgeCastPolicy(steady, find_angle=math.radians(70.0))
    a = policy(obs(2, flow=(1.0, 0.0), init=[True, True]))["action"]  # no detection yet: zigzag
    assert (policy.mode == FIND).all()
    dev = wrapped(a.squeeze(-1) - math.pi).abs()
    torch.testing.assert_close(dev, torch.full((2,), math.radians(70.0)))
    # a detection in row 0 under a flow towards +y: heads -y, the upflow
    td = obs(2, flow=(0.0, 1.0), det=torch.tensor([[1.0], [0.0]]), t=1.0, init=[False, False])
    a = policy(td)["action"].squeeze(-1)
    assert policy.mode.tolist() == [SURGE, FIND]
    assert wrapped(a[0] + math.pi / 2).abs() < 1e-5
    # an offset surge leans towards the side of the last re-acquisition (+1 before any cast)
    offset = SurgeCastPolicy(steady, surge_offset=0.3)
    offset(obs(1, init=[True]))
    a = offset(obs(1, det=1.0, t=1.0, init=[False]))["action"]
    assert wrapped(a - (math.pi + 0.3)).abs().item() < 1e-5


def run_runs(signs: list[int]) -> list[int]:
    """Lengths of the runs of equal values, the last (unfinished) one dropped."""
    runs, n = [], 1
    for prev, cur in zip(signs, signs[1:], strict=False):
        if cur == prev:
            n += 1
        else:
            runs.append(n)
            n = 1
    return runs


def test_cast_alternates_with_growing_legs(steady):
    policy = SurgeCastPolicy(
        steady, lambda_=1.0, cast_leg=2.0, cast_growth=2.0, cast_angle=math.pi / 2, cast_return=math.inf
    )
    pos = torch.tensor([[60.0, 50.0]])
    policy(obs(1, pos=pos, det=1.0, init=[True]))  # detected at t = 0
    signs, modes = [], []
    for t in range(1, 34):
        a = policy(obs(1, pos=pos, det=0.0, t=float(t), init=[False]))["action"]
        pos = pos + torch.cat([a.cos(), a.sin()], dim=-1)
        modes.append(int(policy.mode))
        if modes[-1] == CAST:
            assert a.cos().abs().item() < 1e-5  # crosswind
            signs.append(1 if a.sin().item() > 0 else -1)
    assert modes[0] == SURGE and modes[1] == CAST  # surge lasts lambda_ = 1 s
    assert run_runs(signs)[:3] == [2, 4, 8]
    # the casting spread is centred: back and forth across the loss point
    assert abs(pos[0, 1].item() - 50.0) < 20.0


def test_find_plume_zigzag_and_cast_return(steady):
    policy = SurgeCastPolicy(steady, find_leg=4.0, find_growth=1.0)
    signs = []
    for t in range(16):
        a = policy(obs(1, t=float(t), init=[t == 0]))["action"]
        dev = wrapped(a.squeeze() - math.pi)
        assert abs(dev.abs().item() - policy.find_angle) < 1e-5
        signs.append(1 if dev.item() > 0 else -1)
    assert run_runs(signs) == [2, 4, 4, 4]
    # far upflow of the last detection point, the cast legs turn back downflow
    back = SurgeCastPolicy(steady, lambda_=1.0, cast_return=3.0, cast_angle_back=math.radians(135.0))
    back(obs(1, pos=(50.0, 50.0), det=1.0, init=[True]))
    a = back(obs(1, pos=(40.0, 50.0), t=5.0, init=[False]))["action"]
    assert int(back.mode) == CAST
    assert abs(wrapped(a.squeeze() - math.pi).abs().item() - math.radians(135.0)) < 1e-5


def first_leg_sides(policy, held=None, steps=7):
    """Upflow -x, initial heading +y; the side of upflow of each heading the policy returns at t = 1 ... steps.

    ``held``: the heading the vehicle holds in its first step instead of the policy's own (a learner that went its way);
    after that it holds what the policy says.
    """
    td = obs(1, t=0.0, init=[True])
    td.set("heading", torch.tensor([[math.pi / 2]]))  # sin(pi/2 - pi) < 0: surge/cast's side at reset is -1
    first = policy(td)["action"]
    held, sides = (first if held is None else held), []
    for t in range(1, steps + 1):
        td = obs(1, t=float(t), init=[False])
        td.set("heading", held)
        held = policy(td)["action"]
        sides.append(1 if wrapped(held - math.pi).item() > 0 else -1)
    return first, sides


def test_the_first_find_leg_follows_the_side_the_vehicle_took(steady):
    """A learner it labels (DAgger) that set off on the other side of upflow is told to carry on there."""
    policy = SurgeCastPolicy(steady, find_leg=4.0, find_growth=1.0)
    up, angle = math.pi, policy.find_angle  # flow along +x: upflow is -x
    a, sides = first_leg_sides(policy, held=torch.tensor([[up + angle]]))  # the vehicle went the other way
    assert abs(wrapped(a - (up - angle)).item()) < 1e-5
    assert sides == [1, -1, -1, -1, -1, 1, 1]  # its side until the half leg ends at 2 s, then 4 s legs from there
    # surge/cast's own path is unchanged: its held heading is on the side it chose
    _, own_sides = first_leg_sides(SurgeCastPolicy(steady, find_leg=4.0, find_growth=1.0))
    assert own_sides == [-s for s in sides]


# ---------------------------------------------------------------------------------------------------- infotaxis
def test_infotaxis_bayes_update(steady):
    policy = InfotaxisPolicy(steady)
    assert policy.posterior is None
    policy(obs(2, pos=(60.0, 50.0), det=torch.tensor([[0.0], [1.0]]), init=[True, True]))
    post = policy.posterior
    assert post.shape == (2, policy.grid.m)
    torch.testing.assert_close(post.sum(-1), torch.ones(2))
    upwind = policy.grid.index(torch.tensor([45.0, 50.0]))  # 15 m upwind, on the axis
    aside = policy.grid.index(torch.tensor([45.0, 90.0]))  # as far upwind, 40 m crosswind
    downwind = policy.grid.index(torch.tensor([75.0, 50.0]))  # a source downwind is not seen
    assert post[0, upwind] < post[0, aside]  # a miss: sources upwind become less likely
    assert post[1, upwind] > 10 * post[1, aside]  # a hit: much more likely
    assert post[1, upwind] > 10 * post[1, downwind]


def test_infotaxis_turbulent_likelihood(steady):
    policy = InfotaxisPolicy(steady, likelihood="turbulent", spread_angle=0.3)
    h = policy.hit_probability(torch.tensor([[[60.0, 50.0]]]), torch.tensor([[1.0, 0.0]]))[0, 0]
    c = policy.centers
    on_axis = h[policy.grid.index(torch.tensor([45.0, 50.0]))]
    assert on_axis > 10 * h[policy.grid.index(torch.tensor([45.0, 90.0]))]
    assert on_axis > 10 * h[policy.grid.index(torch.tensor([75.0, 50.0]))]
    assert ((h >= policy.false_rate - 1e-7) & (h <= policy.hit_max + 1e-7)).all()
    assert torch.isfinite(h).all() and h.shape == (c.shape[0],)


def test_infotaxis_visited_cells_have_zero_probability(steady):
    policy = InfotaxisPolicy(steady)
    path = [torch.tensor([[60.0 - t, 50.0 + 0.5 * t]]) for t in range(8)]
    for t, p in enumerate(path):
        policy(obs(1, pos=p, det=float(t % 3 == 0), t=float(t), init=[t == 0]))
    post = policy.posterior[0]
    dist = torch.stack([segment_distance(a, b, policy.centers) for a, b in zip(path, path[1:], strict=False)]).amin(0)
    visited = dist.squeeze(0) <= policy.success_radius
    assert visited.sum() >= 8
    assert (post[visited] == 0).all()
    assert (post[~visited] > 0).all()
    torch.testing.assert_close(post.sum(), torch.tensor(1.0))


def test_infotaxis_prefers_the_move_that_finds(steady):
    policy = InfotaxisPolicy(steady)
    td = obs(1, pos=(50.5, 51.0), init=[True])
    policy(td)
    post = torch.zeros(1, policy.grid.m)
    post[0, policy.grid.index(torch.tensor([53.0, 51.0]))] = 0.5  # 2.5 m east: reachable in one move
    post[0, policy.grid.index(torch.tensor([11.0, 91.0]))] = 0.5  # far away
    policy.posterior = post
    delta = policy.expected_entropy_change(td)[0]
    finds = (policy.moves + td["position"] - torch.tensor([53.0, 51.0])).norm(dim=-1) <= policy.success_radius
    assert finds[0] and finds.sum() < len(finds)
    torch.testing.assert_close(delta[finds], torch.full((int(finds.sum()),), -math.log(2.0)))
    assert (delta[~finds] > -math.log(2.0) + 1e-3).all()


def test_infotaxis_source_box_prior_and_determinism(steady):
    boxed = InfotaxisPolicy(steady, prior="source_box")
    c = boxed.centers
    box = steady.scenario.source
    inside = (c[:, 0] >= box.x[0]) & (c[:, 0] <= box.x[1]) & (c[:, 1] >= box.y[0]) & (c[:, 1] <= box.y[1])
    assert (boxed.prior[~inside] == 0).all() and (boxed.prior[inside] > 0).all()

    def actions(seed):
        env = plume_rl.make_env("steady", 4, seed=3, plume={"spin_up": 20.0})
        return env.rollout(12, InfotaxisPolicy(env, seed=seed), break_when_any_done=False)["action"]

    torch.testing.assert_close(actions(5), actions(5), rtol=0, atol=0)


# ---------------------------------------------------------------------------------------------------- performance
@pytest.fixture(scope="module")
def random_success():
    env = plume_rl.make_env("steady", 32, seed=1)
    return summarize(run_episodes(env, RandomHeadingPolicy(seed=0), 64))["success_rate"]


@pytest.mark.parametrize("cls", POLICIES)
def test_beats_random_on_steady(cls, random_success):
    env = plume_rl.make_env("steady", 32, seed=1)
    summary = summarize(run_episodes(env, cls(env), 64))
    assert summary["success_rate"] > random_success + 0.2


def test_first_zigzag_side_follows_the_initial_heading_not_the_batch_row(steady):
    # flow along +x: upflow is pi; headings pi/2 (+y) and -pi/2 lie on either side of it
    def first_sides(headings):
        policy = SurgeCastPolicy(steady)
        td = obs(len(headings), init=[True] * len(headings))
        td.set("heading", torch.tensor(headings).reshape(-1, 1))
        dev = wrapped(policy(td)["action"].squeeze(-1) - math.pi)
        return torch.sign(dev).tolist()

    a = first_sides([math.pi / 2, -math.pi / 2, math.pi / 2])
    b = first_sides([-math.pi / 2, math.pi / 2, math.pi / 2])
    assert a[0] == -a[1] and a[0] == a[2]  # the same heading, the same side, whatever the row
    assert b == [a[1], a[0], a[2]]
