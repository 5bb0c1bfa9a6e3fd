"""Issue 10's quality bars for the learned policies on ``paper``: every bar on every training seed.

Usage::

    python benchmarks/quality_bars.py                                       # every recipe, its own frame budget
    python benchmarks/quality_bars.py --recipes lstm_ddpg_supervised --jobs 1     # seeds 0-4, one run at a time
    python benchmarks/quality_bars.py --recipes ddpg --seeds 0 --set ddpg:collector.total_frames=100000
    python benchmarks/quality_bars.py --report runs/quality_bars/bars/results.json   # print earlier results again

Each recipe is trained once per seed with ``plume-rl train`` on its frame budget (the same seed gives the same
policy however busy the machine is; wall time and frames/s are printed beside it) and its final policy is scored by
the evaluation protocol on ``--episodes`` test episodes (evaluation seed 0: the same episodes for every policy). The
classical baselines are scored on the same episodes: the protocol's episodes depend on the vehicles per wave, so
they run with the trainings' ``eval.num_envs`` (100; ``plume-rl evaluate`` defaults to 64, other episodes). Seeds:
0-4 for ``lstm_ddpg_supervised``, 0-2 for the others, unless ``--seeds`` is given. The trainings run through the
scale-out engine (Ray Tune, :func:`plume_rl.scaleout.engine.run_trials`): ``--jobs 2`` trains two runs side by
side, the cores shared among them (say so beside the times); ``--address`` runs them on a Ray cluster.

The bars, each checked on every seed (not on the mean):

1. ``ddpg`` ≥ 97.24 %, ``lstm_ddpg`` ≥ 98.03 %, ``lstm_ddpg_supervised`` ≥ 98.81 % success (Table I);
2. ``lstm_ddpg_supervised``: fewer mean steps than surge/cast at equal or better success; beside it, each seed
   against surge/cast episode by episode (:func:`plume_rl.evaluation.paired_comparison`: the episodes only one
   of the two found, McNemar's exact p-value on them, the paired steps difference with its 95 % interval);
3. convergence: the episodes until the 100-episode moving training success first reaches 95 %
   (:func:`plume_rl.evaluation.episodes_to_success`) against the paper's convergent episodes (330 supervised, 183
   LSTM-DDPG, 413 DDPG). The paper's "convergent episode" is where its training curve levels off; ours is the first
   time a moving window of training episodes, with exploration noise on, reaches 95 % success.

PPO and recurrent PPO have no Table I bar (the paper reports PPO as weaker); their rows stand beside the others.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

PAPER_SUCCESS = {"ddpg": 0.9724, "lstm_ddpg": 0.9803, "lstm_ddpg_supervised": 0.9881}
PAPER_CONVERGENCE = {"lstm_ddpg_supervised": 330, "lstm_ddpg": 183, "ddpg": 413}
DEFAULT_SEEDS = {"lstm_ddpg_supervised": [0, 1, 2, 3, 4]}
BASELINES = ("surge-cast", "dp", "upflow")
REACH_LEVEL = 0.95


def run_figures(recipe: str, seed: int, run_dir: Path) -> dict:
    """A finished run's test figures, training figures and convergence."""
    from plume_rl.evaluation import episodes_to_success, read_training_log
    from plume_rl.training.runner import TRAINING_FILE

    summary = json.loads((run_dir / "eval" / "summary.json").read_text())["summary"]
    training = json.loads((run_dir / TRAINING_FILE).read_text())
    log = run_dir / "episodes.csv"
    return {
        "recipe": recipe,
        "seed": seed,
        "run_dir": str(run_dir),
        "success": summary["success_rate"],
        "steps": summary["mean_steps"],
        "found_steps": summary.get("mean_steps_found"),
        "reward": summary["mean_reward"],
        "episodes_to_95": episodes_to_success(read_training_log(log).success, REACH_LEVEL) if log.is_file() else None,
        **{k: training.get(k) for k in ("frames", "pretrain_frames", "wall_s", "frames_per_s", "stopped_by")},
        "clone_validation": training.get("clone_validation_success"),
        "best_validation": training.get("best_validation_success"),
    }


def _mean_std(values: list[float], spec: str = "{:.4g}") -> str:
    if not values:
        return "/"
    if len(values) == 1:
        return spec.format(values[0])
    return f"{spec.format(statistics.mean(values))} ± {spec.format(statistics.stdev(values))}"


def main() -> None:
    """Runs the trainings and the baselines, prints the bars."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--recipes", nargs="+", default=["lstm_ddpg_supervised", "lstm_ddpg", "ddpg", "ppo", "lstm_ppo"])
    ap.add_argument("--seeds", nargs="+", type=int, default=None, help="default: 0-4 supervised, 0-2 the others")
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--jobs", type=int, default=1, help="trainings side by side (the cores shared among them)")
    ap.add_argument("--address", default=None, help="a Ray cluster to train on")
    ap.add_argument("--set", nargs="*", default=[], metavar="RECIPE:KEY=VALUE", help="per-recipe overrides")
    ap.add_argument("--baselines", nargs="*", default=list(BASELINES), help="classical baselines to score (none: skip)")
    ap.add_argument("--out", default="runs/quality_bars")
    ap.add_argument("--report", nargs="+", metavar="RESULTS_JSON", help="only print the bars of earlier results")
    args = ap.parse_args()
    if args.report:  # merge the runs and baselines of earlier invocations
        results, base = [], {}
        for path in args.report:
            data = json.loads(Path(path).read_text())
            results += data["runs"]
            base.update(data["baselines"])
        report(results, base)
        return

    from plume_rl.runs import create_run_dir
    from plume_rl.scaleout.engine import check_address, run_trials, trial_resources
    from plume_rl.scaleout.spec import SweepError, Trial, check_trials, evaluation_layout

    per_recipe: dict[str, list[str]] = {r: [] for r in args.recipes}
    for item in args.set:
        recipe, sep, kv = item.partition(":")
        if not sep or recipe not in per_recipe:
            raise SystemExit(f"--set {item!r}: expected RECIPE:KEY=VALUE with RECIPE one of {args.recipes}")
        per_recipe[recipe].append(kv)
    common = [f"eval.episodes={args.episodes}"]
    trials = [
        Trial(r, r, s, (*common, *per_recipe[r], f"seed={s}"), r)
        for r in args.recipes
        for s in (args.seeds if args.seeds is not None else DEFAULT_SEEDS.get(r, [0, 1, 2]))
    ]
    configs = check_trials(trials)  # every config error before any training
    try:  # the test episodes depend on the vehicles per wave: the baselines run with the trainings' eval.num_envs
        eval_envs = evaluation_layout(trials, configs)
    except SweepError as e:
        raise SystemExit(str(e)) from e
    cpus, num_cpus = trial_resources(args.jobs, args.address)
    check_address(args.address)
    out = create_run_dir("bars", args.out)
    print(f"report folder: {out}", flush=True)

    outcome = run_trials(trials, out, address=args.address, cpus_per_trial=cpus, num_cpus=num_cpus)
    for trial_id, error in outcome.failed.items():
        print(f"training {trial_id} failed: {error}", flush=True)
    done = [t for t in trials if t.trial_id in outcome.finished]
    results = [run_figures(t.recipe, t.seed, outcome.finished[t.trial_id]) for t in done]
    for x in results:
        print(json.dumps(x), flush=True)
    (out / "results.json").write_text(json.dumps({"runs": results, "baselines": {}}, indent=1))

    from plume_rl.config import to_jsonable
    from plume_rl.evaluation import evaluate, paired_comparison, read_episodes

    base = {}
    for name in args.baselines:
        rep = evaluate(name, "paper", episodes=args.episodes, num_envs=eval_envs)
        s = rep.summary
        base[name] = {
            "success": s["success_rate"],
            "steps": s["mean_steps"],
            "found_steps": s["mean_steps_found"],
            "num_envs": eval_envs,
        }
        if name == "surge-cast":  # every run against it, episode by episode (the same test episodes)
            for x in results:
                c = paired_comparison(read_episodes(Path(x["run_dir"]) / "eval"), rep.records)
                x["against_surge_cast"] = to_jsonable(c, finite=True)  # strict JSON: NaN as null
    (out / "results.json").write_text(json.dumps({"runs": results, "baselines": base}, indent=1))
    report(results, base)


def report(results: list[dict], base: dict[str, dict]) -> None:
    """Prints one row per run, the per-recipe mean ± std and worst seed, the baselines, and the bars."""
    print("\n| recipe | seed | success | mean steps | steps to the source | episodes to 95 % | frames | wall min |")
    print("|---|---|---|---|---|---|---|---|")
    for x in results:
        wall = f"{x['wall_s'] / 60:.1f}" if x.get("wall_s") else "/"
        fps = f" ({x['frames_per_s']:.0f}/s)" if x.get("frames_per_s") else ""
        stop = " (time cap)" if x.get("stopped_by") == "time cap" else ""
        found = "/" if x.get("found_steps") is None else f"{x['found_steps']:.1f}"  # None: no episode found
        print(
            f"| {x['recipe']} | {x['seed']} | {x['success']:.2%} | {x['steps']:.1f} | {found} |"
            f" {x['episodes_to_95'] or 'never'} | {x.get('frames')}{fps}{stop} | {wall} |"
        )
    recipes = list(dict.fromkeys(x["recipe"] for x in results))
    by = {r: [x for x in results if x["recipe"] == r] for r in recipes}
    print("\n| recipe | seeds | success mean ± std | worst seed | mean steps |")
    print("|---|---|---|---|---|")
    for r, rows in by.items():
        s = [x["success"] for x in rows]
        print(
            f"| {r} | {len(rows)} | {_mean_std(s, '{:.2%}')} | {min(s):.2%} | "
            f"{_mean_std([x['steps'] for x in rows], '{:.1f}')} |"
        )
    for name, b in base.items():
        label = f"{name} (baseline, {b.get('num_envs', 64)} per wave)"
        print(f"| {label} | - | {b['success']:.2%} | - | {b['steps']:.1f} |")

    print("\nBars (every seed):")
    for r, paper in PAPER_SUCCESS.items():
        if r in by:
            worst = min(x["success"] for x in by[r])
            verdict = "PASS" if worst >= paper else "MISS"
            print(f"1. {r} >= {paper:.2%} on every seed: {verdict} (worst seed {worst:.2%})")
    if "lstm_ddpg_supervised" in by and "surge-cast" in base:
        b = base["surge-cast"]
        ok = all(x["success"] >= b["success"] and x["steps"] < b["steps"] for x in by["lstm_ddpg_supervised"])
        print(
            f"2. supervised: fewer steps than surge/cast ({b['steps']:.1f}) at >= its success ({b['success']:.2%}) "
            f"on every seed: {'PASS' if ok else 'MISS'}"
        )
        for x in by["lstm_ddpg_supervised"]:
            if c := x.get("against_surge_cast"):  # the same episodes, paired: what the two success rates rest on
                print(
                    f"   seed {x['seed']}: found only by it / only by surge/cast {c['found_only_a']:.0f} / "
                    f"{c['found_only_b']:.0f} (McNemar exact p = {c['mcnemar_p']:.3g}), steps "
                    f"{c['steps_difference']:+.2f} [{c['steps_difference_ci_low']:+.2f}, "
                    f"{c['steps_difference_ci_high']:+.2f}] (95 %)"
                )
    for r, paper in PAPER_CONVERGENCE.items():
        if r in by:
            reach = [x["episodes_to_95"] for x in by[r]]
            ok = all(c is not None and c < paper for c in reach)
            print(f"3. {r} reaches 95 % training success in < {paper} episodes: {'PASS' if ok else 'MISS'} ({reach})")


if __name__ == "__main__":
    main()
