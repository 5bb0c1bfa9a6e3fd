"""Each finalist rule (``eval.finalist_rule``) applied to finished runs, without retraining: its choice and test score.

Usage::

    python benchmarks/finalist_rules.py runs/quality_bars/bars/runs/lstm_ddpg_supervised/seed*/lstm_ddpg_supervised
    python benchmarks/finalist_rules.py RUN --rules one_se --threads 1
    python benchmarks/finalist_rules.py RUN --rules one_se --set eval.fused=true eval.finalist_episodes=2500

The rule acts only after training, on the actors the keeper holds and the finalist episodes, so a run's last
checkpoint (which holds the keeper's state: the kept actors and their validation scores) gives its outcome under any
rule exactly: the keeper is rebuilt with the run's own validation settings (its saved config), loaded from the
checkpoint, its :meth:`~plume_rl.training.finals.BestByValidation.final_choice` called with each rule on the run's
finalist episodes, and the chosen actor scored on the run's test episodes. With the rule the run itself used, the
figures are the run's own ``eval/summary.json`` ones (printed beside them as ``run``). It prints one JSON line per run
and rule: the finalists' rows, the chosen finalist (by arrival), its test success and mean steps. The finalists'
evaluations make the cost: ``eval.finalists`` evaluations of ``eval.finalist_episodes`` episodes per rule, plus one
test; about a minute per rule and run for the supervised recipe. ``--set`` changes the finalist stage's settings
(``eval.finalist_episodes``, ``eval.finalist_seed``, ``eval.fused``) for every run; the kept actors stay the run's own,
chosen by its own validations, and the test stays the protocol's episodes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from plume_rl.policies.policy_file import load_policy
from plume_rl.runs.checkpoint import Checkpointer
from plume_rl.training.finals import BestByValidation, validation_summary
from plume_rl.training.recipe import load_recipe
from plume_rl.training.sections import FINALIST_RULES


def rule_outcomes(run_dir: Path, rules: list[str], overrides: list[str] = ()) -> list[dict]:
    """Every rule's choice among ``run_dir``'s finalists (its config and ``overrides``) and its test figures."""
    cfg = load_recipe(str(run_dir), list(overrides))
    state = Checkpointer(run_dir).load_last()
    if state is None or "keeper" not in state.get("modules", {}):
        raise FileNotFoundError(f"{run_dir}: no checkpoint with a keeper (eval.keep_best) to read the finalists from")
    actor, _, _ = load_policy(run_dir / "policy.pt")
    validation = {**cfg.validation_settings(), "device": "cpu"}  # the run's, on the CPU its policy loads to
    own = json.loads((run_dir / "eval" / "summary.json").read_text())["summary"]
    out = []
    for rule in rules:
        keeper = BestByValidation(actor, finalists=cfg.eval.finalists, **validation)
        keeper.load_state_dict(state["modules"]["keeper"])
        rows = keeper.final_choice(rule, episodes=cfg.eval.finalist_episodes, seed=cfg.eval.finalist_seed)
        arrival = sorted(int(o) for o in keeper.order if int(o) >= 0).index(int(keeper.order[int(keeper.chosen)]))
        # the chosen actor on the run's test episodes (a report of the choice, never an input to it)
        test_episodes = {"episodes": cfg.eval.episodes, "seed": cfg.eval.seed, "overrides": cfg.env.overrides}
        test = validation_summary(keeper.best, **{**validation, **test_episodes})
        out.append(
            {
                "run": str(run_dir),
                "rule": rule,
                "run_rule": cfg.eval.finalist_rule,
                "finalists": rows,
                "chosen": arrival,
                "success": test["success_rate"],
                "steps": round(test["mean_steps"], 3),
                "lost": int(test["lost"]),
                "out": int(test["out"]),
                "run_success": own["success_rate"],
                "run_steps": round(own["mean_steps"], 3),
            }
        )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="finished run folders (with checkpoints/ and eval/)")
    parser.add_argument("--rules", nargs="+", default=list(FINALIST_RULES), choices=FINALIST_RULES)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (evaluations are env-bound)")
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="finalist-stage overrides")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    for run in args.runs:
        for row in rule_outcomes(run, args.rules, args.set):
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
