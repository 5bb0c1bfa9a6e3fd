"""Issue 4's quality bars for the learned policies on ``paper``, over several training seeds.

Usage::

    python benchmarks/quality_bars.py                                  # 3 seeds, 20-min budgets, 1,000 episodes
    python benchmarks/quality_bars.py --seeds 0 1 --jobs 2 --budget-min 20 --recipes lstm_ddpg_supervised
    python benchmarks/quality_bars.py --set lstm_ddpg:collector.time_budget_min=10   # per-recipe overrides

Each recipe is trained once per seed with ``plume-rl train`` (``collector.time_budget_min`` = ``--budget-min``,
which counts the expert's demonstrations and the pretraining too) and its final policy is scored by the evaluation
protocol on ``--episodes`` evaluation episodes (seed 0: the same episodes for every policy). The classical
baselines are evaluated on the same episodes. ``--jobs 2`` trains two runs side by side, one thread each, so each
run gets half of a 2-core machine: a conservative reading of "20 minutes on this 2-core CPU".

It prints one row per run, the mean ± std per recipe, and each bar as PASS / MISS with its margin (``--report
results.json ...`` prints them again from earlier runs, merged):

1. supervised LSTM-DDPG: success ≥ 95 % (the paper: 98.81 %) within the budget;
2. LSTM-DDPG ≥ DDPG in success, with fewer steps;
3. convergent episodes fewer than the paper's (330 supervised, 183 LSTM-DDPG, 413 DDPG); the table also gives the
   episodes until the 100-episode moving training success first reaches 90 %
   (:func:`plume_rl.evaluation.episodes_to_success`);
4. the supervised LSTM-DDPG beats every classical baseline in mean steps to the source (over the episodes that
   found it) at equal or better success.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import statistics
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

PAPER_CONVERGENCE = {"lstm_ddpg_supervised": 330, "lstm_ddpg": 183, "ddpg": 413}
BASELINES = ("surge-cast", "infotaxis", "dp", "upflow")
REACH_LEVEL = 0.9


def _one_thread() -> None:
    import torch

    torch.set_num_threads(1)


def train_one(recipe: str, seed: int, overrides: list[str], root: str) -> dict:
    """Trains ``recipe`` with ``seed`` and returns its final evaluation, convergence and training time."""
    from plume_rl.evaluation import convergence_from_log
    from plume_rl.training.runner import train

    t0 = time.perf_counter()
    run_dir, summary = train(recipe, [*overrides, f"seed={seed}"], root=Path(root) / f"seed{seed}")
    wall = time.perf_counter() - t0
    log = run_dir / "episodes.csv"
    elapsed = None
    with (run_dir / "metrics.csv").open(newline="") as f:
        for row in csv.reader(f):
            if row[1] == "time/elapsed_s":
                elapsed = float(row[2])
    return {
        "recipe": recipe,
        "seed": seed,
        "run_dir": str(run_dir),
        "success": summary["success_rate"],
        "steps": summary["mean_steps"],
        "found_steps": summary.get("mean_steps_found"),
        "reward": summary["mean_reward"],
        "convergent": convergence_from_log(log) if log.is_file() else None,
        "train_s": elapsed,
        "wall_s": wall,
    }


def _mean_std(values: list[float]) -> str:
    if len(values) == 1:
        return f"{values[0]:.4g}"
    return f"{statistics.mean(values):.4g} ± {statistics.stdev(values):.2g}"


def main() -> None:
    """Runs the trainings and the baselines, prints the bars."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--recipes", nargs="+", default=["lstm_ddpg_supervised", "lstm_ddpg", "ddpg"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--budget-min", type=float, default=20.0)
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--jobs", type=int, default=2)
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
    from plume_rl.training.config import load_recipe

    per_recipe: dict[str, list[str]] = {r: [] for r in args.recipes}
    for item in args.set:
        recipe, sep, kv = item.partition(":")
        if not sep or recipe not in per_recipe:
            raise SystemExit(f"--set {item!r}: expected RECIPE:KEY=VALUE with RECIPE one of {args.recipes}")
        per_recipe[recipe].append(kv)
    common = [f"collector.time_budget_min={args.budget_min}", f"eval.episodes={args.episodes}"]
    for r in args.recipes:  # every config error before any training
        load_recipe(r, [*common, *per_recipe[r]])
    out = create_run_dir("bars", args.out)
    print(f"report folder: {out}", flush=True)

    jobs = [(r, s, [*common, *per_recipe[r]], str(out / r)) for r in args.recipes for s in args.seeds]
    with ProcessPoolExecutor(max_workers=args.jobs, initializer=_one_thread if args.jobs > 1 else None) as pool:
        futures = [pool.submit(train_one, *j) for j in jobs]
        results = []
        for fut in futures:
            res = fut.result()
            results.append(res)
            print(json.dumps(res), flush=True)

    from plume_rl.evaluation import evaluate

    base = {}
    for name in args.baselines:
        s = evaluate(name, "paper", episodes=args.episodes).summary
        base[name] = {"success": s["success_rate"], "steps": s["mean_steps"], "found_steps": s["mean_steps_found"]}
    (out / "results.json").write_text(json.dumps({"runs": results, "baselines": base}, indent=1))

    report(results, base)


def _reach(run: dict) -> int | None:
    """Episodes until the run's 100-episode moving training success rate first reaches 90 %."""
    from plume_rl.evaluation import episodes_to_success, read_training_log

    log = Path(run["run_dir"]) / "episodes.csv"
    return episodes_to_success(read_training_log(log).success, REACH_LEVEL) if log.is_file() else None


def report(results: list[dict], base: dict[str, dict]) -> None:
    """Prints the per-recipe table and the bars from the runs' results and the baselines' summaries."""
    recipes = list(dict.fromkeys(x["recipe"] for x in results))
    by = {r: [x for x in results if x["recipe"] == r] for r in recipes}
    cols = ["recipe", "seeds", "success", "mean steps", "steps to the source", "convergent episodes"]
    print("\n| " + " | ".join([*cols, "episodes to 90 %", "training s"]) + " |")
    print("|---|---|---|---|---|---|---|---|")
    for r, rows in by.items():
        conv = [x["convergent"] for x in rows if x["convergent"] is not None]
        reach = [_reach(x) for x in rows]
        found = [x["found_steps"] for x in rows if x["found_steps"] == x["found_steps"]]  # NaN: nothing found
        print(
            f"| {r} | {len(rows)} | {_mean_std([x['success'] for x in rows])} | {_mean_std([x['steps'] for x in rows])}"
            f" | {_mean_std(found) if found else '/'}"
            f" | {conv}"
            f" | {reach}"
            f" | {_mean_std([x['train_s'] for x in rows if x['train_s'] is not None])} |"
        )
    for name, b in base.items():
        print(f"| {name} (baseline) | - | {b['success']:.4g} | {b['steps']:.4g} | {b['found_steps']:.4g} | / | / | - |")

    def mean(r: str, key: str) -> float:
        vals = [x[key] for x in by[r] if x[key] == x[key]]
        return statistics.mean(vals) if vals else float("nan")

    print("\nBars:")
    if "lstm_ddpg_supervised" in by:
        worst = min(x["success"] for x in by["lstm_ddpg_supervised"])
        m = mean("lstm_ddpg_supervised", "success")
        slowest = max(x["train_s"] or 0.0 for x in by["lstm_ddpg_supervised"]) / 60
        verdict = "PASS" if m >= 0.95 else "MISS"
        print(
            f"1. supervised success >= 95%: {verdict} (mean {m:.2%}, worst seed {worst:.2%}; "
            f"longest training {slowest:.1f} min)"
        )
    if {"lstm_ddpg", "ddpg"} <= by.keys():
        ds = mean("lstm_ddpg", "success") - mean("ddpg", "success")
        dk = mean("lstm_ddpg", "steps") - mean("ddpg", "steps")
        verdict = "PASS" if ds >= 0 and dk < 0 else "MISS"
        print(f"2. LSTM-DDPG >= DDPG in success, fewer steps: {verdict} (Δsuccess {ds:+.2%}, Δsteps {dk:+.1f})")
    for r, paper in PAPER_CONVERGENCE.items():
        if r in by:
            conv = [x["convergent"] for x in by[r]]
            ok = all(c is not None and c < paper for c in conv)
            print(f"3. {r} converges in < {paper} episodes: {'PASS' if ok else 'MISS'} ({conv})")
    if "lstm_ddpg_supervised" in by:
        ms, mk = mean("lstm_ddpg_supervised", "success"), mean("lstm_ddpg_supervised", "found_steps")
        for name, b in base.items():
            ok = ms >= b["success"] and mk < b["found_steps"]
            print(
                f"4. supervised vs {name}: {'PASS' if ok else 'MISS'} (success {ms:.2%} vs {b['success']:.2%}, "
                f"steps to the source {mk:.1f} vs {b['found_steps']:.1f})"
            )


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()
