"""``plume-rl train``: load a recipe, make (or reopen) its run folder, and run the recipe's script.

The scripts live beside the recipe files, ``recipes/train_<family>.py`` (``ddpg`` for ``ddpg`` and ``lstm_ddpg``,
``ppo`` for ``ppo`` and ``lstm_ppo``). Each has one function ``main(cfg, run_dir, *, resume)``, a flat sequence of
commented blocks calling factories of this package.
"""

from __future__ import annotations

import importlib.util
import json
import os
from pathlib import Path
from types import ModuleType
from typing import Any

from plume_rl.config import check, from_dict, to_dict
from plume_rl.training.recipe import RecipeConfig, load_recipe, recipe_dir

__all__ = ["RERUN_FILE", "SCRIPTS", "TRAINING_FILE", "load_script", "train"]

#: The rerun recording ``train(..., rerun_episodes=n)`` writes into the run folder.
RERUN_FILE = "episodes.rrd"
#: The training figures (frames, wall time, frames/s, what stopped the run) written into the run folder at the end.
TRAINING_FILE = "training.json"

#: The script that trains each algorithm, in the recipe folder.
SCRIPTS: dict[str, str] = {
    "ddpg": "train_ddpg.py",
    "lstm_ddpg": "train_ddpg.py",
    "ppo": "train_ppo.py",
    "lstm_ppo": "train_ppo.py",
}


def load_script(algorithm: str) -> ModuleType:
    """Imports the training script of ``algorithm`` from the recipe folder."""
    path = recipe_dir() / SCRIPTS[algorithm]
    if not path.is_file():
        raise FileNotFoundError(f"no training script for '{algorithm}': {path} is missing")
    spec = importlib.util.spec_from_file_location(f"plume_rl_recipe_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


def train(
    recipe: str | os.PathLike | None = None,
    overrides: list[str] | tuple[str, ...] = (),
    *,
    resume: str | os.PathLike | None = None,
    root: str | os.PathLike = "runs/train",
    rerun_episodes: int = 0,
) -> tuple[Path, dict[str, Any]]:
    """Trains a recipe in a new run folder, or resumes a run from its last checkpoint.

    Everything is checked before anything runs: the recipe and overrides (:func:`load_recipe`), or, on resume, the
    run folder and its saved ``config.yaml``.

    Args:
        recipe: A built-in recipe name or a YAML path (not with ``resume``).
        overrides: ``key=value`` items applied to the recipe (not with ``resume``: a resumed run keeps its config).
        resume: A run folder to continue.
        root: Where new run folders are made (``<root>/<recipe name>``, suffixed ``-1``, ``-2``, ... if taken).
        rerun_episodes: After training, record this many evaluation episodes of the final policy to
            ``RUN_DIR/episodes.rrd`` for the rerun viewer (0: none; see :func:`plume_rl.viz.rerun_log.record_episodes`).

    Returns:
        ``(run_dir, summary)``: the run folder and the final evaluation's summary; its ``training`` entry (frames,
        wall time, frames/s) is also written to ``RUN_DIR/training.json``.

    Raises:
        plume_rl.runs.RunDirBusy: If ``resume`` names a folder another training holds
            (:func:`plume_rl.runs.hold_run_dir`); nothing in it has changed.
    """
    from plume_rl.runs import create_run_dir, hold_run_dir, load_config, open_run_dir, save_config

    check("rerun_episodes", rerun_episodes, ge=0, integer=True)
    if resume is not None:
        if recipe is not None or overrides:
            raise ValueError("--resume continues a run with its saved config: give no recipe and no overrides")
        run_dir = open_run_dir(resume)
        cfg = from_dict(RecipeConfig, load_config(run_dir), source=str(run_dir / "config.yaml"))
        if rerun_episodes:
            from plume_rl.viz.rerun_log import check_rrd_path

            check_rrd_path(run_dir / RERUN_FILE)
        script = load_script(cfg.algorithm)
        with hold_run_dir(run_dir):  # a second training of this folder is refused meanwhile
            summary = _finish(script.main(cfg, run_dir, resume=True), cfg, run_dir, rerun_episodes)
    else:
        cfg = load_recipe(recipe if recipe is not None else "lstm_ddpg_supervised", overrides)
        script = load_script(cfg.algorithm)
        run_dir = create_run_dir(cfg.name, root)
        with hold_run_dir(run_dir):
            save_config(run_dir, to_dict(cfg))
            summary = _finish(script.main(cfg, run_dir, resume=False), cfg, run_dir, rerun_episodes)
    return run_dir, summary


def _finish(summary: dict[str, Any], cfg: RecipeConfig, run_dir: Path, rerun_episodes: int) -> dict[str, Any]:
    """The rerun recording, if asked for, then ``training.json``: the last file, which says the run has finished."""
    from plume_rl.files import atomic_write_text

    if rerun_episodes:
        from plume_rl.viz.rerun_log import record_episodes

        record_episodes(
            run_dir,
            cfg.scenario,
            out=run_dir / RERUN_FILE,
            episodes=rerun_episodes,
            seed=cfg.eval.seed,
            overrides=dict(cfg.env.overrides),
        )
    # last: a run folder with this file has finished (the sweeps' engine never runs it again)
    atomic_write_text(run_dir / TRAINING_FILE, json.dumps(summary.get("training") or {}, indent=1) + "\n")
    return summary
