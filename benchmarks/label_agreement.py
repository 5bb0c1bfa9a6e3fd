"""How closely a learned policy follows surge/cast on its own states: the heading error by surge/cast's mode and leg.

Usage::

    python benchmarks/label_agreement.py runs/train/lstm_ddpg_supervised
    python benchmarks/label_agreement.py RUN --episodes 100 --trace 64      # and episode 64's steps, one per line

The policy of ``RUN`` (its ``policy.pt``) drives the evaluation protocol's test episodes (``--episodes``, evaluation
seed 0, ``--num-envs`` vehicles per wave: 100 gives the quality bars' episodes). A
:class:`~plume_rl.policies.SurgeCastPolicy` runs beside it on every step, as the DAgger labeller does in training,
and writes the heading it would have taken. Each step is counted under surge/cast's mode (``find``, ``surge``,
``cast``) and the legs completed in that mode's sequence (3 and more together). Per row it prints the steps, the
mean circular distance between the two headings (deg), the share of steps more than 45° apart, and, for a ``π ·
tanh`` output (``model.heading_output: tanh``), the share whose pre-activation exceeds 3 in magnitude (the heading
within 0.8° of the output's end, ``±π``: saturated). ``--trace`` prints, for the named episodes, every step's mode,
leg, detection, the learned and the labelled heading relative to the measured upflow direction (deg), and the
pre-activation.

The supervised recipe's clone loses the searches that surge/cast wins where this table's long casts (``cast``, legs
2 and more) disagree (docs/training.md, the twenty-sixth session).
"""

from __future__ import annotations

import argparse
import math

import torch

from plume_rl.evaluation.protocol import prepare_evaluation
from plume_rl.physics.geometry import upflow_heading, wrap_angle
from plume_rl.policies.surge_cast import SurgeCastPolicy

MODES = ("find", "surge", "cast")


class LabelAgreement:
    """An :class:`~plume_rl.evaluation.EpisodeObserver` that runs surge/cast beside the policy and tallies the gap."""

    def __init__(self, num_envs: int, trace: list[int]) -> None:
        self.num_envs, self.trace = num_envs, trace
        self.labeller: SurgeCastPolicy | None = None
        self.rows: dict[tuple[int, int], list[float]] = {}  # (mode, legs) -> [steps, sum |error|, > 45 deg, saturated]
        self.steps: dict[int, list[tuple]] = {e: [] for e in trace}

    def on_reset(self, wave, env, policy, td) -> None:  # noqa: D102
        self.labeller = SurgeCastPolicy(env)
        self.labeller.reset_rows(torch.ones(td.batch_size[0], dtype=torch.bool), td)

    def on_step(self, wave, step, td, active) -> None:  # noqa: D102
        label = self.labeller.act(td).reshape(-1)
        action = td.get("action").reshape(-1)
        error = wrap_angle(action - label).abs()
        param = td.get("action_param")
        saturated = param.abs().amax(-1) > 3.0 if param.shape[-1] == 1 else torch.zeros_like(error, dtype=torch.bool)
        mode, legs = self.labeller.mode, self.labeller.legs.clamp(max=3)
        for i in torch.nonzero(active).reshape(-1).tolist():
            row = self.rows.setdefault((int(mode[i]), int(legs[i])), [0, 0.0, 0, 0])
            row[0] += 1
            row[1] += float(error[i])
            row[2] += int(error[i] > math.radians(45.0))
            row[3] += int(saturated[i])
        up = upflow_heading(td.get("flow")).reshape(-1)
        for e in self.trace:
            i = e % self.num_envs
            if e // self.num_envs == wave and bool(active[i]):
                rel = [math.degrees(float(wrap_angle(h - up[i]))) for h in (action[i], label[i])]
                detection = int(td.get("detection").reshape(-1)[i] > 0.5)
                leg = int(self.labeller.legs[i])
                self.steps[e].append((step, MODES[int(mode[i])], leg, detection, *rel, param[i].tolist()))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", help="a run folder (its policy.pt) or a policy file")
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--num-envs", type=int, default=100)
    parser.add_argument("--trace", default="", help="episode indices to print step by step, e.g. 64,662")
    args = parser.parse_args()
    trace = [int(x) for x in args.trace.split(",") if x]
    evaluation = prepare_evaluation(args.run, "paper", episodes=args.episodes, num_envs=args.num_envs, seed=0)
    observer = LabelAgreement(args.num_envs, trace)
    report = evaluation.run(observer=observer)
    found = sum(r.outcome == "found" for r in report.records)
    print(f"{args.run}: {found} of {len(report.records)} found")
    print("| surge/cast's mode | legs | steps | mean error (deg) | > 45° | saturated tanh |")
    print("|---|---|---:|---:|---:|---:|")
    for (mode, legs), (n, total, far, sat) in sorted(observer.rows.items()):
        legs_s = f"{legs}+" if legs == 3 else str(legs)
        mean = math.degrees(total / n)
        print(f"| {MODES[mode]} | {legs_s} | {n} | {mean:.1f} | {100 * far / n:.1f} % | {100 * sat / n:.1f} % |")
    for e in trace:
        print(f"episode {e}: {report.records[e].outcome}; step, mode, leg, detection, learned, label (deg from upflow)")
        for step, mode, leg, det, learned, label, param in observer.steps[e]:
            pre = " ".join(f"{p:+.2f}" for p in param)
            print(f"{step:4d} {mode:5s} {leg} {det} {learned:+7.1f} {label:+7.1f}  pre-activation {pre}")


if __name__ == "__main__":
    main()
