"""``plume-rl reproduce`` on the smoke profile: every column of Table I, the paper's numbers beside ours."""

import pytest

from plume_rl.cli import main

pytestmark = pytest.mark.usefixtures("one_thread")


def test_reproduce_smoke_profile(tmp_path, capsys):
    out = tmp_path / "report"
    assert main(["reproduce", "--profile", "smoke", "--seeds", "0", "1", "--out", str(out)]) == 0
    table = capsys.readouterr().out
    assert (out / "table.md").read_text() == table
    for column in ("dp", "ddpg", "lstm_ddpg", "lstm_ddpg_supervised", "ppo", "surge-cast", "upflow"):
        assert column in table
    assert "(8 vehicles per wave, every column)" in table  # the baselines on the trainings' own test episodes
    assert "(98.81%)" in table and "(13.10%)" in table  # the paper's success rates beside ours
    assert " ± " in table  # two seeds: mean ± std
    assert "Success, worst seed" in table and "Success per seed" in table
    per_seed = next(line for line in table.splitlines() if line.startswith("| Success per seed"))
    cells = per_seed.split("|")[2:-1]  # dp, ddpg, ...: the baselines have one figure, learned methods one per seed
    assert cells[0].count("%") == 1 and cells[1].count("%") == 2
    assert "Episodes to 95 % training success" in table
    assert len(list((out / "runs").glob("*/seed*/*/policy.pt"))) == 8  # 4 learned methods x 2 seeds
    figures = sorted(p.name for p in (out / "figures").iterdir())
    assert figures == [
        "fig10_learning_supervised.png",
        "fig11_learning_lstm_ddpg_ppo.png",
        "fig6_plume_shapes.png",
        "fig7_dp_trajectories.png",
        "fig8_learning_ddpg_lstm_ddpg.png",
        "fig9_trajectories_after_training.png",
    ]
    assert main(["reproduce", "--profile", "smoke", "--out", str(out)]) == 2  # never overwritten
    assert main(["reproduce", "--profile", "nope"]) == 2
