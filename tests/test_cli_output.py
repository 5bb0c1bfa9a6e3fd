"""What the terminal shows: a light ``--help``, ``--version``, quiet by default, ``-v`` and ``-q``, "did you mean"."""

import subprocess
import sys

import pytest

from plume_rl import __version__
from plume_rl.cli import main

TINY_TRAIN = [
    "train",
    "ddpg",
    "scenario=steady",
    "env.num_envs=4",
    "env.overrides.max_steps=30",
    "env.overrides.plume.spin_up=20",
    "collector.frames_per_batch=64",
    "collector.total_frames=100",  # not a multiple of frames_per_batch: torchrl's collector warns about it
    "optim.updates_per_batch=2",
    "optim.batch_size=8",
    "eval.episodes=4",
    "eval.num_envs=4",
]


def _cli(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "plume_rl.cli", *args], capture_output=True, text=True, cwd=cwd, check=False
    )


def test_help_loads_no_torch_and_describes_the_command():
    code = "import sys; from plume_rl.cli import main; main(['--help']); print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip().endswith("False"), "plume-rl --help imported torch"
    assert "AUVs learn to trace a chemical plume" in out and "-q, --quiet" in out


def test_version(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"plume-rl {__version__}"


@pytest.mark.usefixtures("one_thread")
def test_a_tiny_training_prints_no_warning_unless_asked(tmp_path):
    quiet = _cli(*TINY_TRAIN, "--root", str(tmp_path / "a"))
    assert quiet.returncode == 0, quiet.stderr
    assert quiet.stderr.strip() == "", f"stderr was not clean:\n{quiet.stderr}"
    assert "success rate" in quiet.stdout
    loud = _cli("-v", *TINY_TRAIN, "--root", str(tmp_path / "b"))
    assert loud.returncode == 0 and "total_frames (100) is not exactly divisible" in loud.stderr


def test_quiet_shows_only_results_and_errors(capsys):
    assert main(["-q", "run", "--scenario", "steady", "--episodes", "2", "--num-envs", "2"]) == 0
    captured = capsys.readouterr()
    assert captured.out and captured.err == ""
    assert main(["-q", "run", "--scenario", "stedy"]) == 2
    assert "did you mean 'steady'?" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "hint"),
    [
        (["evaluate", "surge-cas", "--episodes", "2"], "did you mean 'surge-cast'?"),
        (["run", "--scenario", "paperr"], "did you mean 'paper'?"),
        (["train", "ddpg", "optim.lr_actr=1"], "did you mean 'lr_actor'?"),
        (["run", "--scenario", "steady", "--set", "plume.releas_rate=2"], "did you mean 'release_rate'?"),
    ],
)
def test_unknown_names_get_a_suggestion(argv, hint, capsys):
    assert main(argv) == 2
    assert hint in capsys.readouterr().err


def test_range_errors_name_the_dotted_key(capsys):
    assert main(["run", "--scenario", "steady", "--set", "plume.max_age=-1"]) == 2
    assert "'plume.max_age'" in capsys.readouterr().err
    assert main(["train", "ddpg", "optim.lr_actor=-1"]) == 2
    assert "'optim.lr_actor'" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "--scenario", "steady", "--episodes", "3", "--num-envs", "2"],
        ["evaluate", "upflow", "--scenario", "steady", "--episodes", "3", "--num-envs", "2"],
        ["demos", "upflow", "--scenario", "steady", "--episodes", "3", "--num-envs", "2", "--out", "DIR/demos"],
        ["record", "--scenario", "steady", "--steps", "3", "--grid", "11", "11", "--out", "DIR/plume.npz"],
    ],
    ids=["run", "evaluate", "demos", "record"],
)
def test_progress_bars_show_on_a_terminal_only(argv, tmp_path, capsys, monkeypatch):
    import plume_rl.progress

    argv = [a.replace("DIR", str(tmp_path)) for a in argv]
    assert main(argv) == 0
    assert "100%" not in capsys.readouterr().err  # not a terminal: no bar
    monkeypatch.setattr(plume_rl.progress, "stderr_is_terminal", lambda: True)
    argv = [a.replace(str(tmp_path), str(tmp_path / "tty")) for a in argv]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "100%" in err, f"no finished bar on a terminal: {err!r}"
