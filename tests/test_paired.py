"""Two policies on the same episodes: McNemar's exact test, the paired steps difference, reading episodes.csv back."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from plume_rl.cli import main
from plume_rl.evaluation import (
    EpisodeRecord,
    EvaluationReport,
    discordant_episodes,
    evaluate,
    mcnemar_exact_p,
    paired_comparison,
    paired_table,
    read_episodes,
    write_report,
)

SCENARIO, OVER = "steady", {"max_steps": 60}


@pytest.fixture(autouse=True, scope="module")
def _single_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def ep(i: int, outcome: str, steps: int) -> EpisodeRecord:
    return EpisodeRecord(outcome, steps, 0.0, index=i, source_x=0.0, source_y=0.0, start_x=float(i), start_y=1.0)


def _report(policy: str, records: list[EpisodeRecord]) -> EvaluationReport:
    """A report of hand-made ``records``: paired_table reads only the name and the records."""
    return EvaluationReport(policy, SCENARIO, 0, len(records), len(records), tuple(records), 0.0, 0, 1)


def test_mcnemar_exact_p_is_the_two_sided_binomial_tail_of_the_discordant_episodes():
    assert mcnemar_exact_p(0, 0) == 1.0  # nothing tells the policies apart
    assert mcnemar_exact_p(5, 0) == pytest.approx(2 / 32)  # 2 P(X <= 0), X ~ Bin(5, 1/2)
    assert mcnemar_exact_p(2, 10) == pytest.approx(2 * (1 + 12 + 66) / 4096)  # 2 P(X <= 2), X ~ Bin(12, 1/2)
    assert mcnemar_exact_p(10, 2) == mcnemar_exact_p(2, 10)
    assert mcnemar_exact_p(3, 3) == 1.0  # capped at 1
    assert mcnemar_exact_p(1000, 990) == pytest.approx(mcnemar_exact_p(990, 1000))  # large counts stay finite
    with pytest.raises(ValueError, match=">= 0"):
        mcnemar_exact_p(-1, 2)


def test_paired_comparison_counts_the_discordant_episodes_and_pairs_the_steps():
    a = [ep(0, "found", 10), ep(1, "found", 20), ep(2, "lost", 100), ep(3, "found", 30)]
    b = [ep(0, "found", 12), ep(1, "out", 5), ep(2, "lost", 100), ep(3, "found", 36)]
    c = paired_comparison(a, b)
    assert (c["episodes"], c["found_both"], c["found_only_a"], c["found_only_b"]) == (4, 2, 1, 0)
    assert c["success_difference"] == pytest.approx(0.25)
    assert c["mcnemar_p"] == 1.0
    d = [-2.0, 15.0, 0.0, -6.0]  # a's steps less b's
    mean = sum(d) / 4
    se = math.sqrt(sum((x - mean) ** 2 for x in d) / 3 / 4)
    assert c["steps_difference"] == pytest.approx(mean)
    assert c["steps_difference_ci_low"] == pytest.approx(mean - 1.959963984540054 * se)
    assert c["steps_difference_ci_high"] == pytest.approx(mean + 1.959963984540054 * se)
    assert c["steps_difference_found_both"] == pytest.approx(-4.0)  # episodes 0 and 3
    flipped = paired_comparison(b, a)
    assert flipped["success_difference"] == -c["success_difference"]
    assert flipped["steps_difference"] == pytest.approx(-mean)
    # which episodes those are, for plume-rl record --episode-ids; in the table, listed up to 12 of each
    assert discordant_episodes(a, b) == ([1], []) and discordant_episodes(b, a) == ([], [1])
    many = [ep(i, "found", 10) for i in range(14)]
    none = [ep(i, "lost", 10) for i in range(14)]
    assert discordant_episodes(many, none) == (list(range(14)), [])
    table = paired_table([_report("none", none), _report("many", many)])  # many against none
    assert "| Episodes found only by it | 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, … (14 in all) |" in table
    assert "| Episodes found only by none | / |" in table


def test_paired_comparison_refuses_other_episodes_naming_the_first():
    a = [ep(0, "found", 10), ep(1, "found", 20)]
    with pytest.raises(ValueError, match="same episodes, got 2 and 1"):
        paired_comparison(a, a[:1])
    moved = [a[0], dataclasses.replace(a[1], start_x=7.5)]
    for compare in (paired_comparison, discordant_episodes):
        with pytest.raises(ValueError, match=r"episode 1 is not the same episode.*start_x"):
            compare(a, moved)


def test_evaluations_on_the_same_episodes_pair_and_read_back(tmp_path):
    upflow = evaluate("upflow", SCENARIO, episodes=16, seed=0, num_envs=8, overrides=OVER)
    rand = evaluate("random", SCENARIO, episodes=16, seed=0, num_envs=8, overrides=OVER)
    c = paired_comparison(rand.records, upflow.records)
    found = (sum(r.outcome == "found" for r in rand.records), sum(r.outcome == "found" for r in upflow.records))
    assert c["found_both"] + c["found_only_a"] == found[0] and c["found_both"] + c["found_only_b"] == found[1]
    assert c["success_difference"] == pytest.approx(rand.summary["success_rate"] - upflow.summary["success_rate"])
    assert c["steps_difference"] == pytest.approx(rand.summary["mean_steps"] - upflow.summary["mean_steps"])
    table = paired_table([upflow, rand])
    assert table.splitlines()[0] == "| against upflow | random |"
    assert f"| {int(c['found_only_a'])} / {int(c['found_only_b'])} |" in table
    # the episodes as written, read back: the same records (NaN where a float is undefined)
    back = read_episodes(write_report(rand, tmp_path / "rand"))
    assert len(back) == len(rand.records)
    for x, y in zip(back, rand.records, strict=True):
        for f in dataclasses.fields(EpisodeRecord):
            u, v = getattr(x, f.name), getattr(y, f.name)
            assert u == v or (isinstance(u, float) and math.isnan(u) and math.isnan(v)), f.name
    other = evaluate("upflow", SCENARIO, episodes=16, seed=1, num_envs=8, overrides=OVER)
    with pytest.raises(ValueError, match="not the same episode"):
        paired_comparison(other.records, upflow.records)


def test_read_episodes_names_the_file_line_and_column(tmp_path):
    rand = evaluate("random", SCENARIO, episodes=4, seed=0, num_envs=4, overrides=OVER)
    path = write_report(rand, tmp_path / "r") / "episodes.csv"
    lines = path.read_text().splitlines()
    (tmp_path / "cut.csv").write_text("\n".join(line.rsplit(",", 1)[0] for line in lines) + "\n")
    missing = r"cut.csv: not an evaluation's episodes.csv, missing column\(s\) \['start_y'\]"
    with pytest.raises(ValueError, match=missing):
        read_episodes(tmp_path / "cut.csv")
    header = lines[0].split(",")
    bad = lines[2].split(",")
    bad[header.index("steps")] = "many"
    (tmp_path / "bad.csv").write_text("\n".join([lines[0], lines[1], ",".join(bad)]) + "\n")
    with pytest.raises(ValueError, match=r"bad.csv, line 3: column 'steps' holds 'many', not a number"):
        read_episodes(tmp_path / "bad.csv")
    (tmp_path / "short.csv").write_text("\n".join([lines[0], ",".join(lines[1].split(",")[:5])]) + "\n")
    with pytest.raises(ValueError, match=r"short.csv, line 2: column '\w+' holds None, not a number"):
        read_episodes(tmp_path / "short.csv")
    with pytest.raises(FileNotFoundError):
        read_episodes(tmp_path / "none.csv")


def test_evaluate_prints_each_policy_against_the_first(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cli = ["--scenario", SCENARIO, "--set", "max_steps=60", "--episodes", "16", "--num-envs", "8"]
    assert main(["evaluate", "upflow", "random", *cli, "--out", str(tmp_path / "cmp")]) == 0
    stdout = capsys.readouterr().out
    assert "| against upflow | random |" in stdout and "McNemar exact p" in stdout
    assert (tmp_path / "cmp" / "table.md").read_text() in stdout
