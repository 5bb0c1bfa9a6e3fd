"""The keeper of the best actors by validation (``eval.keep_best``, ``eval.finalists``) and its final choice."""

import pytest
import torch

import plume_rl.training.finals
from plume_rl.training.finals import BestByValidation, WeightAverage, final_actors
from plume_rl.training.recipe import load_recipe


def _actor(tag: float) -> torch.nn.Module:
    """A stand-in actor whose one weight is its tag."""
    net = torch.nn.Linear(1, 1, bias=False)
    net.weight.data.fill_(tag)
    return net


def _tag(actor: torch.nn.Module) -> float:
    return float(actor.weight.detach())


@pytest.fixture
def scores(monkeypatch):
    """Validation scores by (tag, seed): the first validation on seed 1, the finalists' on seed 2.

    A key ``(tag, seed, "steps")`` sets that evaluation's mean steps (50 unless set).
    """
    table: dict[tuple, float] = {}
    calls = []

    def scoring(actor, *, seed, episodes, **_):
        calls.append((_tag(actor), seed, episodes))
        return {"success_rate": table[(_tag(actor), seed)], "mean_steps": table.get((_tag(actor), seed, "steps"), 50.0)}

    monkeypatch.setattr(plume_rl.training.finals, "validation_summary", scoring)
    return table, calls


def _keeper(finalists: int) -> BestByValidation:
    return BestByValidation(_actor(0.0), finalists=finalists, episodes=200, seed=1)


def test_one_finalist_keeps_the_best_and_ties_go_to_the_later(scores):
    table, _ = scores
    keeper = _keeper(1)
    assert keeper.best_success is None
    table.update({(1.0, 1): 0.9, (2.0, 1): 0.95, (3.0, 1): 0.8, (4.0, 1): 0.95})
    for tag in (1.0, 2.0, 3.0, 4.0):
        keeper(_actor(tag))
    assert _tag(keeper.best) == 4.0 and keeper.best_success == 0.95


def test_finalists_are_the_best_by_validation_and_the_second_scoring_chooses(scores):
    table, calls = scores
    keeper = _keeper(3)
    first = {1.0: 0.97, 2.0: 0.99, 3.0: 0.95, 4.0: 0.98, 5.0: 0.97}
    table.update({(t, 1): s for t, s in first.items()})
    for tag in first:
        keeper(_actor(tag))
    # 3.0 (0.95) never got in past three better ones; 1.0 (0.97) was displaced by the later 5.0 (0.97)
    assert sorted(_tag(a) for a in keeper.kept) == [2.0, 4.0, 5.0]
    assert _tag(keeper.best) == 2.0 and keeper.best_success == 0.99
    table.update({(2.0, 2): 0.981, (4.0, 2): 0.993, (5.0, 2): 0.984})
    rows = keeper.final_choice(episodes=1000, seed=2)
    # one row per finalist in order of arrival, scored on the other episodes; the best of those wins
    assert rows == [
        {"validation": 0.99, "finalist": 0.981, "finalist_steps": 50.0, "source": "actor"},
        {"validation": 0.98, "finalist": 0.993, "finalist_steps": 50.0, "source": "actor"},
        {"validation": 0.97, "finalist": 0.984, "finalist_steps": 50.0, "source": "actor"},
    ]
    assert calls[-3:] == [(2.0, 2, 1000), (4.0, 2, 1000), (5.0, 2, 1000)]
    assert _tag(keeper.best) == 4.0 and keeper.best_success == 0.98
    # the choice survives a checkpoint round trip, and a new arrival reopens it
    restored = _keeper(3)
    restored.load_state_dict(keeper.state_dict())
    assert _tag(restored.best) == 4.0
    table[(6.0, 1)] = 0.985
    keeper(_actor(6.0))
    assert _tag(keeper.best) == 2.0 and sorted(_tag(a) for a in keeper.kept) == [2.0, 4.0, 6.0]


def test_final_choice_ties_go_to_the_better_first_score(scores):
    table, _ = scores
    keeper = _keeper(2)
    table.update({(1.0, 1): 0.99, (2.0, 1): 0.98, (1.0, 2): 0.985, (2.0, 2): 0.985})
    keeper(_actor(1.0))
    keeper(_actor(2.0))
    keeper.final_choice(episodes=1000, seed=2)
    assert _tag(keeper.best) == 1.0


def test_the_one_se_rule_takes_the_fewest_steps_among_those_the_success_cannot_separate(scores):
    table, _ = scores
    # 1,000 finalist episodes: 0.997 has a standard error of ~0.002 (add-one estimate), so 0.996 is within it, 0.993
    # is not; of 0.997 and 0.996 the latter takes fewer steps
    finalists = {1.0: (0.997, 45.3), 2.0: (0.996, 44.1), 3.0: (0.993, 44.0), 4.0: (0.995, 44.6)}
    for tag, (second, steps) in finalists.items():
        table.update({(tag, 1): 0.99, (tag, 2): second, (tag, 2, "steps"): steps})

    def choose(rule: str) -> float:
        keeper = _keeper(4)
        for tag in finalists:
            keeper(_actor(tag))
        rows = keeper.final_choice(rule, episodes=1000, seed=2)
        assert [r["finalist_steps"] for r in rows] == [table.get((t, 2, "steps")) for t in finalists]
        return _tag(keeper.best)

    assert choose("success") == 1.0
    assert choose("one_se") == 2.0
    # at 1000 / 1000 the band is ~0.001 wide: 0.999 falls outside it, and the fewer steps do not count
    table.update({(1.0, 2): 1.0, (2.0, 2): 0.999})
    assert choose("one_se") == 1.0
    # equal steps within the band: as the success rule (the better finalist success)
    table.update({(1.0, 2): 0.997, (2.0, 2): 0.996, (2.0, 2, "steps"): 45.3})
    assert choose("one_se") == 1.0
    with pytest.raises(ValueError, match="rule must be one of"):
        _keeper(1).final_choice("fastest", episodes=1000, seed=2)


def test_final_actors_choose_policy_pt(scores):
    table, calls = scores
    last = _actor(9.0)
    # without keep_best, or before any validation, policy.pt is the last actor
    finals, selection = final_actors(_keeper(2), last, keep_best=True, finalist_episodes=1000, finalist_seed=2)
    assert finals == {"policy.pt": last} and selection["selected"] == "last"
    keeper = _keeper(2)
    table.update({(1.0, 1): 0.99, (2.0, 1): 0.98, (1.0, 2): 0.97, (2.0, 2): 0.99})
    keeper(_actor(1.0))
    keeper(_actor(2.0))
    finals, selection = final_actors(keeper, last, keep_best=False, finalist_episodes=1000, finalist_seed=2)
    assert finals == {"policy.pt": last} and len(calls) == 2
    finals, selection = final_actors(keeper, last, keep_best=True, finalist_episodes=1000, finalist_seed=2)
    assert _tag(finals["policy.pt"]) == 2.0 and finals["policy-last.pt"] is last
    assert selection == {
        "selected": "best finalist",
        "finalists": [
            {"validation": 0.99, "finalist": 0.97, "finalist_steps": 50.0, "source": "actor"},
            {"validation": 0.98, "finalist": 0.99, "finalist_steps": 50.0, "source": "actor"},
        ],
        "finalist_rule": "success",
        "validation_success_rate": 0.98,
    }
    # one finalist: the best by validation, no second scoring
    one = _keeper(1)
    one(_actor(1.0))
    finals, selection = final_actors(one, last, keep_best=True, finalist_episodes=1000, finalist_seed=2)
    assert _tag(finals["policy.pt"]) == 1.0 and selection == {
        "selected": "best validation",
        "validation_success_rate": 0.99,
    }
    assert len(calls) == 5


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["eval.finalists=3", "eval.finalist_seed=1"], "finalist_seed \\(1\\) must differ"),
        (["eval.finalists=0"], "finalists"),
        (["eval.finalist_episodes=0"], "finalist_episodes"),
        (["eval.finalist_rule=fastest"], "finalist_rule must be"),
    ],
)
def test_finalist_settings_are_checked_at_load(overrides, message):
    with pytest.raises(ValueError, match=message):
        load_recipe("lstm_ddpg_supervised", overrides)


def test_a_checkpoint_of_the_single_best_keeper_still_loads(scores):
    # before finalists the keeper's state was the best actor (``best.*``) and its score: --resume reads it into slot 0
    old = {"best.weight": torch.tensor([[7.0]]), "score": torch.tensor(0.93)}
    keeper = _keeper(3)
    keeper.load_state_dict(old)
    assert _tag(keeper.best) == 7.0 and keeper.best_success == 0.93
    table, _ = scores
    table[(8.0, 1)] = 0.9
    keeper(_actor(8.0))  # a worse newcomer fills an empty slot, the old best stays best
    assert _tag(keeper.best) == 7.0 and sorted(_tag(a) for a in keeper.kept) == [0.0, 7.0, 8.0]
    empty = _keeper(1)
    empty.load_state_dict({"best.weight": torch.tensor([[1.0]]), "score": torch.tensor(-1.0)})
    assert empty.best_success is None


def test_finalists_without_keep_best_load_and_score_nothing():
    # the supervised recipe ships 4 finalists; turning keep_best off keeps it loadable (policy.pt: the last actor)
    cfg = load_recipe("lstm_ddpg_supervised", ["eval.keep_best=false"])
    assert cfg.eval.finalists == 4 and not cfg.eval.keep_best


def test_kept_actors_remember_whether_they_were_the_actor_or_its_average(scores):
    table, _ = scores
    keeper = _keeper(2)
    table.update({(1.0, 1): 0.9, (2.0, 1): 0.95, (1.0, 2): 0.9, (2.0, 2): 0.96})
    keeper(_actor(1.0))
    keeper(_actor(2.0), source="average")
    rows = keeper.final_choice(episodes=1000, seed=2)
    assert [r["source"] for r in rows] == ["actor", "average"] and _tag(keeper.best) == 2.0
    with pytest.raises(ValueError, match="source must be one of"):
        keeper(_actor(3.0), source="target")
    # a checkpoint from before the sources were kept: every kept actor was the actor
    state = {k: v for k, v in keeper.state_dict().items() if k != "sources"}
    restored = _keeper(2)
    restored.load_state_dict(state)
    assert restored.sources.tolist() == [0, 0] and _tag(restored.best) == 2.0


def test_the_weight_average_is_an_exponential_moving_average_of_the_weights():
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.LayerNorm(4))
    net[1].register_buffer("count", torch.zeros(()))
    average = WeightAverage(net, 0.9)
    expected = [p.detach().clone() for p in net.parameters()]
    for _ in range(5):
        with torch.no_grad():
            for p in net.parameters():
                p.add_(torch.randn_like(p))
            net[1].count += 1
        average.update()
        expected = [0.9 * e + 0.1 * p.detach() for e, p in zip(expected, net.parameters(), strict=True)]
    for a, e in zip(average.average.parameters(), expected, strict=True):
        torch.testing.assert_close(a, e)
        assert not a.requires_grad
    assert float(average.average[1].count) == 5.0  # buffers are copied, not averaged
    assert not list(average.parameters(recurse=False)) and "average.0.weight" in average.state_dict()
    assert not any(k.startswith("_net") for k in average.state_dict())  # the trained net is not part of it
    average.restart()
    for a, p in zip(average.average.parameters(), net.parameters(), strict=True):
        assert torch.equal(a, p)
    for bad in (0.0, 1.0, -0.5):
        with pytest.raises(ValueError, match="decay"):
            WeightAverage(net, bad)


@pytest.mark.parametrize(
    ("recipe", "overrides", "message"),
    [
        ("lstm_ddpg", ["eval.average_decay=1.0"], "average_decay"),
        ("lstm_ddpg", ["eval.average_decay=-0.1"], "average_decay"),
        ("ppo", ["eval.average_decay=0.99"], "not used by algorithm 'ppo'"),
    ],
)
def test_the_weight_average_settings_are_checked_at_load(recipe, overrides, message):
    with pytest.raises(ValueError, match=message):
        load_recipe(recipe, overrides)
