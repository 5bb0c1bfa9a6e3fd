"""Ablation of the DP expert's three changes to Algorithm 1 (docs/dp-expert.md), on training seeds.

Usage::

    python benchmarks/dp_ablation.py                      # paper, 2 waves of 64 vehicles (128 episodes)
    python benchmarks/dp_ablation.py --scenario meander --waves 4

Each configuration runs the same episodes: wave ``w`` reseeds the env with ``--seed + w`` (training-side seeds, far
below the evaluation seeds of :mod:`plume_rl.evaluation`, so nothing is tuned on the test episodes) and steps it
until every vehicle is done. Prints success rate, outcome fractions and mean steps per configuration.
"""

from __future__ import annotations

import argparse
import time

import torch

import plume_rl
from plume_rl.evaluation import check_training_seed
from plume_rl.policies.dp_expert import PAPER_CONFIG, DPExpert

CONFIGS: dict[str, dict] = {
    "dp (defaults)": {},
    "without not-found-here": {"search_update": False},
    "target argmax alpha": {"target": "alpha"},
    "eq. 15 update": {"update": "paper"},
    "eq. 15, without not-found-here": {"update": "paper", "search_update": False},
    "dp-paper (as printed)": dict(PAPER_CONFIG),
}


def run(config: dict, scenario: str, num_envs: int, waves: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Outcomes and lengths of ``waves · num_envs`` episodes of :class:`DPExpert` ``(**config)``."""
    env = plume_rl.make_env(scenario, num_envs, seed=seed, transforms=True, spare_plumes=0)
    pol = DPExpert(env, **config)
    outcomes, lengths = [], []
    for w in range(waves):
        env.set_seed(seed + w)
        td = env.reset()
        done = torch.zeros(num_envs, dtype=torch.bool)
        oc = torch.zeros(num_envs, dtype=torch.long)
        steps = torch.zeros(num_envs)
        for t in range(env.scenario.max_steps):
            td = env.step(pol(td))
            new = td["next", "done"].reshape(-1) & ~done
            oc[new] = td["next", "outcome"].reshape(-1)[new]
            steps[new] = t + 1
            done |= new
            if done.all():
                break
            td = td["next"]
        outcomes.append(oc)
        lengths.append(steps)
    return torch.cat(outcomes), torch.cat(lengths)


def main() -> None:
    """Runs every configuration and prints a table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--num-envs", type=int, default=64)
    ap.add_argument("--waves", type=int, default=2)
    ap.add_argument("--seed", type=int, default=5000)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    check_training_seed(args.seed + args.waves)
    torch.set_num_threads(args.threads)
    print(f"scenario {args.scenario}, {args.waves} x {args.num_envs} episodes, seeds {args.seed}..")
    print(f"{'configuration':<34}{'found':>8}{'lost':>8}{'out':>8}{'timeout':>9}{'steps':>8}{'time':>8}")
    for name, cfg in CONFIGS.items():
        t0 = time.perf_counter()
        oc, st = run(cfg, args.scenario, args.num_envs, args.waves, args.seed)
        fr = [float((oc == i).float().mean()) for i in range(1, 5)]
        print(
            f"{name:<34}{fr[0]:>8.1%}{fr[1]:>8.1%}{fr[2]:>8.1%}{fr[3]:>9.1%}{float(st.mean()):>8.0f}"
            f"{time.perf_counter() - t0:>7.0f}s",
            flush=True,
        )


if __name__ == "__main__":
    main()
