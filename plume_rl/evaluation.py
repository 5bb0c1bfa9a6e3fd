"""The evaluation protocol behind Table I of Hu, Song & Chen (2019), and the episode runner it builds on.

**Seeds.** Evaluation episodes come from their own seeds, disjoint from every training seed: wave ``w`` of an
evaluation with seed ``s`` resets the env with :func:`evaluation_seed` ``(s, w) = 2**40 + s·2**20 + w``, and training
recipes take seeds below ``2**40`` (:func:`check_training_seed`).

**Waves.** :func:`evaluate` runs the episodes in waves of ``B`` (``num_envs``) parallel vehicles: for wave ``w`` the
env is reseeded and fully reset, then stepped (no automatic reset) until every row has finished; a row that finishes
early keeps stepping, but its later steps are ignored. Episode ``i = w·B + row``; the first ``episodes`` are kept.
Since the env's randomness depends only on the seed (policies have their own generators), every policy evaluated with
the same scenario, ``seed`` and ``num_envs`` meets exactly the same episodes: same sources, same starts, same plumes.

**Metrics** (:func:`summarize`): Table I's minimum / maximum / average episode reward (undiscounted return), average
steps and reward per step (average reward / average steps), the success rate with a Wilson 95 % interval, the
outcome breakdown, path efficiency and the distribution of the time to the source; plus wall time and throughput.
**Convergent episodes** of a training run come from its episode log (:func:`convergent_episode`,
:func:`convergence_from_log`). ``docs/evaluation.md`` defines every number precisely.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import shutil
import sys
import time
import uuid
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from plume_rl.envs.plume_tracing import OUTCOMES
from plume_rl.envs.scenario import Scenario
from plume_rl.files import safe_name

__all__ = [
    "EVAL_SEED_OFFSET",
    "EpisodeObserver",
    "EpisodeRecord",
    "Evaluation",
    "EvaluationReport",
    "TrainingLog",
    "check_training_seed",
    "convergence_from_log",
    "convergent_episode",
    "episodes_to_success",
    "default_out_dir",
    "evaluate",
    "evaluation_seed",
    "markdown_table",
    "prepare_evaluation",
    "read_training_log",
    "run_episodes",
    "summarize",
    "wilson_interval",
    "write_report",
]

#: Every evaluation seed is at least this; training seeds are below it.
EVAL_SEED_OFFSET: int = 1 << 40
#: Evaluation seeds ``s`` and waves ``w`` are both below this.
_SEED_LIMIT: int = 1 << 20
#: Two-sided 95 % standard-normal quantile.
_Z95: float = 1.959963984540054


# ---------------------------------------------------------------------------------------------------------- seeds
def evaluation_seed(seed: int, wave: int) -> int:
    """The env seed of wave ``wave`` of an evaluation with seed ``seed``: ``2**40 + seed·2**20 + wave``.

    Args:
        seed: The evaluation seed, ``0 <= seed < 2**20``.
        wave: The wave index, ``0 <= wave < 2**20``.

    Returns:
        A seed ``>= EVAL_SEED_OFFSET``, distinct for every ``(seed, wave)``.

    Raises:
        ValueError: If ``seed`` or ``wave`` is out of range.
    """
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < _SEED_LIMIT:
        raise ValueError(f"evaluation seed must be an integer in [0, {_SEED_LIMIT}), got {seed!r}")
    if isinstance(wave, bool) or not isinstance(wave, int) or not 0 <= wave < _SEED_LIMIT:
        raise ValueError(f"evaluation wave must be an integer in [0, {_SEED_LIMIT}), got {wave!r}")
    return EVAL_SEED_OFFSET + (seed << 20) + wave


def check_training_seed(seed: int) -> int:
    """Checks that a training seed cannot collide with an evaluation seed.

    Args:
        seed: An env seed a training recipe will use.

    Returns:
        ``seed``.

    Raises:
        ValueError: If ``seed`` is not an integer in ``[0, EVAL_SEED_OFFSET)``.
    """
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < EVAL_SEED_OFFSET:
        raise ValueError(
            f"training seed must be an integer in [0, 2**40) (seeds from 2**40 on are reserved for evaluation), "
            f"got {seed!r}"
        )
    return seed


# ---------------------------------------------------------------------------------------------------------- records
_NAN = float("nan")


@dataclass(frozen=True)
class EpisodeRecord:
    """One finished episode.

    Attributes:
        outcome: ``found``, ``lost``, ``out`` or ``timeout``.
        steps: Steps taken.
        reward: Undiscounted return.
        index: Episode index ``wave · B + row`` (-1 when not run by :func:`evaluate`).
        wave: Wave the episode ran in.
        row: Batch row it ran in.
        path_length: Length of the vehicle's path, the sum of the distances between successive positions (m).
        straight_distance: Distance from the start to the true source (m).
        path_efficiency: ``straight_distance / path_length`` for found episodes, NaN otherwise. It can exceed 1 by
            up to ``success_radius / path_length``, since an episode ends within ``success_radius`` of the source.
        time_to_source: ``steps · dt`` for found episodes, NaN otherwise (s).
        source_x: True source x (m).
        source_y: True source y (m).
        start_x: Start x (m).
        start_y: Start y (m).
    """

    outcome: str
    steps: int
    reward: float
    index: int = -1
    wave: int = -1
    row: int = -1
    path_length: float = _NAN
    straight_distance: float = _NAN
    path_efficiency: float = _NAN
    time_to_source: float = _NAN
    source_x: float = _NAN
    source_y: float = _NAN
    start_x: float = _NAN
    start_y: float = _NAN


@torch.no_grad()
def run_episodes(
    env: EnvBase, policy: Callable[[TensorDictBase], TensorDictBase], episodes: int, *, max_steps: int | None = None
) -> list[EpisodeRecord]:
    """Runs ``policy`` in the batched ``env`` until ``episodes`` episodes have finished.

    Every row of the batch runs episodes back to back (partial resets); the first ``episodes`` to finish are
    returned, in the order they finished (rows finishing on the same step in row order). This is the quick runner of
    ``plume-rl run``; the evaluation protocol, with fixed episodes, is :func:`evaluate`.

    Args:
        env: A plume-tracing env (base or transformed).
        policy: A callable taking and returning the env's tensordict (e.g. a TensorDict module).
        episodes: Number of episodes to collect.
        max_steps: Safety cap on env steps (default: enough for every row to finish ``episodes`` episodes).

    Returns:
        The finished episodes (``outcome``, ``steps``, ``reward``, ``row`` and ``time_to_source`` filled in).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    b = env.batch_size[0]
    dt = env.scenario.dt
    limit = max_steps or (episodes // b + 2) * env.scenario.max_steps + 1
    td = env.reset()
    ret = torch.zeros(b)
    steps = torch.zeros(b, dtype=torch.long)
    out: list[EpisodeRecord] = []
    for _ in range(limit):
        td = policy(td)
        td, nxt = env.step_and_maybe_reset(td)
        ret += td.get(("next", "reward")).reshape(b).cpu()
        steps += 1
        done = td.get(("next", "done")).reshape(b).cpu()
        if done.any():
            outcome = td.get(("next", "outcome")).reshape(b).cpu()
            for i in done.nonzero().flatten().tolist():
                o, n = OUTCOMES[int(outcome[i])], int(steps[i])
                out.append(EpisodeRecord(o, n, float(ret[i]), row=i, time_to_source=n * dt if o == "found" else _NAN))
            ret[done] = 0.0
            steps[done] = 0
            if len(out) >= episodes:
                return out[:episodes]
        td = nxt
    raise RuntimeError(f"only {len(out)} of {episodes} episodes finished within {limit} steps")


# ---------------------------------------------------------------------------------------------------------- metrics
def wilson_interval(successes: int, n: int, z: float = _Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion.

    ``(p̂ + z²/2n ± z·sqrt(p̂(1-p̂)/n + z²/4n²)) / (1 + z²/n)`` with ``p̂ = successes / n``.

    Args:
        successes: Number of successes.
        n: Number of trials (> 0).
        z: Standard-normal quantile (default: 95 % two-sided).

    Returns:
        ``(low, high)``, within ``[0, 1]``.
    """
    if n < 1 or not 0 <= successes <= n:
        raise ValueError(f"wilson_interval needs 0 <= successes <= n and n >= 1, got successes={successes}, n={n}")
    p = successes / n
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    low = 0.0 if successes == 0 else max(0.0, centre - half)  # exact bounds at the edges, free of rounding
    high = 1.0 if successes == n else min(1.0, centre + half)
    return low, high


def _quantile(values: list[float], q: float) -> float:
    return float(np.quantile(np.asarray(values, dtype=float), q)) if values else _NAN


def summarize(records: Sequence[EpisodeRecord]) -> dict[str, float]:
    """The metrics of a list of episodes (every one defined in ``docs/evaluation.md``).

    Keys: ``episodes``; ``found``, ``lost``, ``out``, ``timeout`` (counts) and ``frac_<outcome>``;
    ``success_rate`` with ``success_ci_low`` / ``success_ci_high`` (Wilson 95 %); ``min_reward``, ``max_reward``,
    ``mean_reward``; ``mean_steps``, ``mean_steps_found``; ``reward_per_step`` (``mean_reward / mean_steps``, as in
    Table I); ``path_efficiency_mean`` / ``_median`` and ``time_to_source_median`` / ``_q1`` / ``_q3`` / ``_p90`` (s)
    over the found episodes (linear-interpolated quantiles; NaN without found episodes or path data).

    Args:
        records: The episodes (at least one).

    Returns:
        The metrics, all as floats.
    """
    n = len(records)
    if n == 0:
        raise ValueError("summarize needs at least one episode")
    counts = Counter(r.outcome for r in records)
    found = [r for r in records if r.outcome == "found"]
    rewards = [r.reward for r in records]
    lo, hi = wilson_interval(counts["found"], n)
    s: dict[str, float] = {"episodes": float(n)}
    for o in OUTCOMES[1:]:
        s[o] = float(counts[o])
    s["success_rate"] = counts["found"] / n
    s["success_ci_low"], s["success_ci_high"] = lo, hi
    for o in OUTCOMES[1:]:
        s[f"frac_{o}"] = counts[o] / n
    s["min_reward"] = float(min(rewards))
    s["max_reward"] = float(max(rewards))
    s["mean_reward"] = math.fsum(rewards) / n
    s["mean_steps"] = sum(r.steps for r in records) / n
    s["mean_steps_found"] = sum(r.steps for r in found) / len(found) if found else _NAN
    s["reward_per_step"] = s["mean_reward"] / s["mean_steps"] if s["mean_steps"] > 0 else _NAN
    eff = [r.path_efficiency for r in found if not math.isnan(r.path_efficiency)]
    s["path_efficiency_mean"] = math.fsum(eff) / len(eff) if eff else _NAN
    s["path_efficiency_median"] = _quantile(eff, 0.5)
    tts = [r.time_to_source for r in found if not math.isnan(r.time_to_source)]
    for key, q in (("median", 0.5), ("q1", 0.25), ("q3", 0.75), ("p90", 0.9)):
        s[f"time_to_source_{key}"] = _quantile(tts, q)
    return s


# ---------------------------------------------------------------------------------------------------------- reports
@dataclass(frozen=True)
class EvaluationReport:
    """The result of :func:`evaluate`: the episodes, how they were run, and their metrics.

    Attributes:
        policy: The policy's name.
        scenario: The scenario's name.
        seed: The evaluation seed.
        episodes: Number of episodes.
        num_envs: Parallel vehicles ``B`` (the wave size).
        records: The episodes, by index.
        wall_time_s: Wall time of the rollouts (s), env construction excluded.
        vehicle_steps: Vehicle steps simulated, ignored steps of finished rows included (``B`` per env step).
        waves: Number of waves.
        device: Torch device the env ran on.
        scenario_source: The scenario as given (name or file).
        overrides: Scenario overrides.
        transforms: Keyword arguments of ``standard_transforms`` the policy ran with.
        policy_source: The policy file of a trained policy, else ``None``.
        convergent_episode: The convergent episode of the policy's training run, when known (see
            :func:`convergent_episode`).
    """

    policy: str
    scenario: str
    seed: int
    episodes: int
    num_envs: int
    records: tuple[EpisodeRecord, ...]
    wall_time_s: float
    vehicle_steps: int
    waves: int
    device: str = "cpu"
    scenario_source: str = ""
    overrides: dict[str, Any] = field(default_factory=dict)
    transforms: dict[str, Any] = field(default_factory=dict)
    policy_source: str | None = None
    convergent_episode: int | None = None

    @property
    def summary(self) -> dict[str, float]:
        """:func:`summarize` of the episodes, plus ``wall_time_s`` and ``steps_per_s`` (vehicle steps per second)."""
        s = summarize(self.records)
        s["wall_time_s"] = self.wall_time_s
        s["steps_per_s"] = self.vehicle_steps / self.wall_time_s if self.wall_time_s > 0 else _NAN
        return s

    def config(self) -> dict[str, Any]:
        """How the episodes were run: enough to run them again."""
        import torchrl

        import plume_rl

        return {
            "policy": self.policy,
            "policy_source": self.policy_source,
            "transforms": dict(self.transforms),
            "scenario": self.scenario,
            "scenario_source": self.scenario_source,
            "overrides": dict(self.overrides),
            "seed": self.seed,
            "episodes": self.episodes,
            "num_envs": self.num_envs,
            "waves": self.waves,
            "evaluation_seeds": [evaluation_seed(self.seed, w) for w in range(self.waves)],
            "device": self.device,
            "plume_rl_version": plume_rl.__version__,
            "torch_version": torch.__version__,
            "torchrl_version": torchrl.__version__,
        }


def _jsonable(value: Any) -> Any:
    """NaN and infinities become ``None`` (strict JSON); integral counts become ints."""
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


_COUNT_KEYS = ("episodes", *OUTCOMES[1:])


def _summary_json(report: EvaluationReport) -> str:
    summary = report.summary
    for k in _COUNT_KEYS:
        summary[k] = int(summary[k])
    data = {
        "config": report.config(),
        "summary": summary,
        "convergent_episode": report.convergent_episode,
    }
    return json.dumps(_jsonable(data), indent=2, allow_nan=False) + "\n"


def _episodes_csv(records: Sequence[EpisodeRecord]) -> str:
    names = [f.name for f in fields(EpisodeRecord)]
    order = ["index", "wave", "row", *[n for n in names if n not in ("index", "wave", "row")]]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(order)
    for r in records:
        d = asdict(r)
        w.writerow([repr(d[k]) if isinstance(d[k], float) else d[k] for k in order])
    return buf.getvalue()


def write_report(report: EvaluationReport, out_dir: str | os.PathLike) -> Path:
    """Writes ``summary.json`` (config and metrics) and ``episodes.csv`` (one row per episode) into ``out_dir``.

    The folder appears complete or not at all: the files are written into a temporary sibling folder that is then
    renamed to ``out_dir``. Nothing is overwritten: ``out_dir`` must not exist, or be an empty folder.

    Args:
        report: The report.
        out_dir: The destination folder.

    Returns:
        ``out_dir``.

    Raises:
        FileExistsError: If ``out_dir`` exists and is not an empty folder.
    """
    out = Path(out_dir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise FileExistsError(f"{out} exists and is not an empty folder; refusing to overwrite it")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        (tmp / "summary.json").write_text(_summary_json(report))
        (tmp / "episodes.csv").write_text(_episodes_csv(report.records))
        try:
            os.replace(tmp, out)  # atomic; fails if out is (or became) a non-empty folder
        except OSError as e:
            raise FileExistsError(f"{out} exists and is not an empty folder; refusing to overwrite it") from e
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def default_out_dir(policy: str, scenario: str, seed: int, root: str | os.PathLike = "runs/eval") -> Path:
    """A report folder that does not exist yet: ``root/<policy>-<scenario>-seed<S>``, then ``-1``, ``-2``, ...

    Args:
        policy: Policy name.
        scenario: Scenario name.
        seed: Evaluation seed.
        root: Parent folder.

    Returns:
        The first of the candidates that does not exist.
    """
    base = Path(root) / f"{safe_name(policy, 'policy')}-{safe_name(scenario, 'policy')}-seed{seed}"
    if not base.exists():
        return base
    i = 1
    while (cand := base.with_name(f"{base.name}-{i}")).exists():
        i += 1
    return cand


def _fmt(value: float | None, spec: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "/"
    return format(value, spec)


def _table_rows(report: EvaluationReport) -> list[tuple[str, str]]:
    s = report.summary
    counts = " / ".join(str(int(s[o])) for o in OUTCOMES[1:])
    tts = s["time_to_source_median"]
    tts_text = "/" if math.isnan(tts) else (f"{tts:.1f} [{s['time_to_source_q1']:.1f}, {s['time_to_source_q3']:.1f}]")
    return [
        ("Min reward", _fmt(s["min_reward"], ".1f")),
        ("Max reward", _fmt(s["max_reward"], ".1f")),
        ("Average reward", _fmt(s["mean_reward"], ".1f")),
        ("Average steps", _fmt(s["mean_steps"], ".1f")),
        ("Reward per step", _fmt(s["reward_per_step"], ".4f")),
        ("Convergent episodes", _fmt(report.convergent_episode, "d")),
        (
            "Success rate [95% CI]",
            f"{s['success_rate']:.2%} [{s['success_ci_low']:.1%}, {s['success_ci_high']:.1%}]",
        ),
        ("Found / lost / out / timeout", counts),
        (
            "Path efficiency, mean / median",
            "/"
            if math.isnan(s["path_efficiency_mean"])
            else f"{s['path_efficiency_mean']:.3f} / {s['path_efficiency_median']:.3f}",
        ),
        ("Time to source (s), median [Q1, Q3]", tts_text),
        ("Time to source (s), 90th percentile", _fmt(s["time_to_source_p90"], ".1f")),
        ("Episodes", str(int(s["episodes"]))),
        ("Wall time (s)", _fmt(s["wall_time_s"], ".1f")),
        ("Vehicle steps/s", _fmt(s["steps_per_s"], ".0f")),
    ]


def markdown_table(reports: Sequence[EvaluationReport]) -> str:
    """Table I as a Markdown table: one row per metric, one column per policy.

    Args:
        reports: The reports to compare (normally the same scenario, seed and episodes).

    Returns:
        The table, one line per row, ending with a newline.
    """
    if not reports:
        raise ValueError("markdown_table needs at least one report")
    columns = [_table_rows(r) for r in reports]
    names = [r.policy.replace("|", "\\|") for r in reports]
    lines = ["| | " + " | ".join(names) + " |", "|---|" + "---:|" * len(reports)]
    for i, (label, _) in enumerate(columns[0]):
        lines.append(f"| {label} | " + " | ".join(col[i][1] for col in columns) + " |")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------------------- evaluate
class EpisodeObserver(Protocol):
    """What :meth:`Evaluation.run` tells an observer (e.g. a rerun logger) about each wave."""

    def on_reset(self, wave: int, env: EnvBase, policy: TensorDictModuleBase, td: TensorDictBase) -> None:
        """Wave ``wave`` has just been reset; ``td`` holds its first observations."""
        ...

    def on_step(self, wave: int, step: int, td: TensorDictBase, active: torch.Tensor) -> None:
        """Step ``step`` (1-based) was taken.

        ``td`` holds the action and ``next``; ``active`` ``(B,)`` marks the rows whose episodes were still running
        during the step (the rest have finished and are ignored).
        """
        ...


@dataclass
class Evaluation:
    """An evaluation whose inputs are all checked and whose env and policy are built: :meth:`run` runs it.

    Made by :func:`prepare_evaluation`; :func:`evaluate` is ``prepare_evaluation(...).run()``. Preparing several
    evaluations before running any lets a caller (the CLI) reject bad input before spending time on episodes.

    Attributes:
        policy_name: The policy's name.
        env: The transformed env (``B = num_envs`` rows, no spare plumes).
        policy: The policy module.
        episodes: Episodes to run.
        seed: Evaluation seed.
        scenario_source: The scenario as given.
        overrides: Scenario overrides.
        transforms: Keyword arguments of ``standard_transforms``.
        policy_source: A trained policy's file, else ``None``.
    """

    policy_name: str
    env: EnvBase
    policy: TensorDictModuleBase
    episodes: int
    seed: int
    scenario_source: str
    overrides: dict[str, Any]
    transforms: dict[str, Any]
    policy_source: str | None = None

    @property
    def num_envs(self) -> int:
        """The wave size ``B``."""
        return self.env.batch_size[0]

    @property
    def waves(self) -> int:
        """Number of waves, ``ceil(episodes / B)``."""
        return -(-self.episodes // self.num_envs)

    @torch.no_grad()
    def _wave(self, w: int, observer: EpisodeObserver | None = None) -> tuple[list[EpisodeRecord], int]:
        env, policy, b = self.env, self.policy, self.num_envs
        sc = env.scenario
        env.set_seed(evaluation_seed(self.seed, w))
        td = env.reset()
        source = td.get(("truth", "source")).clone()
        start = td.get("position").clone()
        pos = start
        dev = start.device
        finished = torch.zeros(b, dtype=torch.bool, device=dev)
        steps = torch.zeros(b, dtype=torch.long, device=dev)
        ret = torch.zeros(b, device=dev)
        path = torch.zeros(b, device=dev)
        outcome = torch.zeros(b, dtype=torch.long, device=dev)
        if observer is not None:
            observer.on_reset(w, env, policy, td)
        limit = sc.max_steps + 1  # the env truncates every row at max_steps; one more is a safety margin
        n = 0
        while True:
            td = env.step(policy(td))
            n += 1
            nxt = td.get("next")
            active = ~finished
            new = nxt.get("position")
            ret += torch.where(active, nxt.get("reward").reshape(b), 0.0)
            path += torch.where(active, (new - pos).norm(dim=-1), 0.0)
            steps += active.long()
            done = nxt.get("done").reshape(b) & active
            outcome = torch.where(done, nxt.get("outcome").reshape(b), outcome)
            if observer is not None:
                observer.on_step(w, n, td, active)
            finished |= done
            if bool(finished.all()):
                break
            if n >= limit:
                raise RuntimeError(f"wave {w}: {int((~finished).sum())} rows did not finish within {n} steps")
            td, pos = step_mdp(td), new
        dist = (start - source).norm(dim=-1)
        cols = [t.cpu().tolist() for t in (outcome, steps, ret, path, dist)]
        src, st = source.cpu().tolist(), start.cpu().tolist()
        out = []
        for row, (o, k, r, p, d) in enumerate(zip(*cols, strict=True)):
            name = OUTCOMES[o]
            ok = name == "found"
            out.append(
                EpisodeRecord(
                    outcome=name,
                    steps=k,
                    reward=r,
                    index=w * b + row,
                    wave=w,
                    row=row,
                    path_length=p,
                    straight_distance=d,
                    path_efficiency=d / p if ok and p > 0 else _NAN,
                    time_to_source=k * sc.dt if ok else _NAN,
                    source_x=src[row][0],
                    source_y=src[row][1],
                    start_x=st[row][0],
                    start_y=st[row][1],
                )
            )
        return out, n * b

    def run(self, *, progress: bool = False, observer: EpisodeObserver | None = None) -> EvaluationReport:
        """Runs the waves and returns the report.

        Trained stochastic policies act deterministically (``ExplorationType.DETERMINISTIC``).

        Args:
            progress: Print one line per wave on stderr.
            observer: Sees every wave's reset and steps (e.g. a
                :class:`~plume_rl.viz.rerun_log.RerunEpisodeLogger`); ``None`` costs nothing.
        """
        records: list[EpisodeRecord] = []
        vehicle_steps = 0
        was_training = self.policy.training
        self.policy.eval()
        start = time.perf_counter()
        try:
            with set_exploration_type(ExplorationType.DETERMINISTIC):
                for w in range(self.waves):
                    recs, n = self._wave(w, observer)
                    records += recs
                    vehicle_steps += n
                    if progress:
                        print(
                            f"{self.policy_name}: wave {w + 1}/{self.waves} done, "
                            f"{min(len(records), self.episodes)} episodes, {time.perf_counter() - start:.1f} s",
                            file=sys.stderr,
                        )
        finally:
            self.policy.train(was_training)
        wall = time.perf_counter() - start
        return EvaluationReport(
            policy=self.policy_name,
            scenario=self.env.scenario.name,
            seed=self.seed,
            episodes=self.episodes,
            num_envs=self.num_envs,
            records=tuple(records[: self.episodes]),
            wall_time_s=wall,
            vehicle_steps=vehicle_steps,
            waves=self.waves,
            device=str(self.env.device),
            scenario_source=self.scenario_source,
            overrides=dict(self.overrides),
            transforms=dict(self.transforms),
            policy_source=self.policy_source,
        )


def prepare_evaluation(
    policy: Any,
    scenario: str | os.PathLike | Scenario,
    *,
    episodes: int = 1000,
    seed: int = 0,
    num_envs: int = 64,
    device: str = "cpu",
    overrides: dict[str, Any] | None = None,
) -> Evaluation:
    """Checks every input, builds the env and the policy, and runs nothing (see :func:`evaluate`).

    Raises:
        ValueError: On a bad ``episodes``, ``seed``, ``num_envs``, policy name, transforms or scenario value
            (:class:`~plume_rl.config.ConfigError` is a ``ValueError``).
        FileNotFoundError: If the scenario file or the policy path does not exist.
    """
    from plume_rl.envs.factory import make_env
    from plume_rl.policies.registry import PolicySpec, resolve_policy
    from plume_rl.transforms import standard_transforms

    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
    evaluation_seed(seed, 0)
    waves = -(-episodes // num_envs)
    evaluation_seed(seed, waves - 1)  # checks the wave count too
    overrides = dict(overrides or {})
    if isinstance(policy, PolicySpec):
        spec = policy
    elif isinstance(policy, str | os.PathLike):
        spec = resolve_policy(policy, seed=seed)
    elif isinstance(policy, TensorDictModuleBase):
        module = policy
        spec = PolicySpec(name=type(module).__name__, transforms={}, factory=lambda env: module)
    else:
        raise ValueError(f"policy must be a name, a path, a PolicySpec or a TensorDict module, got {policy!r}")
    base = make_env(scenario, num_envs, seed=evaluation_seed(seed, 0), device=device, spare_plumes=0, **overrides)
    try:
        env = standard_transforms(base, **spec.transforms)
    except TypeError as e:
        raise ValueError(f"policy '{spec.name}': bad transforms {spec.transforms}: {e}") from e
    source = scenario.name if isinstance(scenario, Scenario) else os.fspath(scenario)
    return Evaluation(
        policy_name=spec.name,
        env=env,
        policy=spec.build(env),
        episodes=episodes,
        seed=seed,
        scenario_source=source,
        overrides=overrides,
        transforms=dict(spec.transforms),
        policy_source=None if spec.source is None else str(spec.source),
    )


def evaluate(
    policy: Any,
    scenario: str | os.PathLike | Scenario,
    *,
    episodes: int = 1000,
    seed: int = 0,
    num_envs: int = 64,
    device: str = "cpu",
    overrides: dict[str, Any] | None = None,
    progress: bool = False,
) -> EvaluationReport:
    """Evaluates a policy on fixed episodes (the protocol of Table I).

    The env is built with ``num_envs`` rows, no spare plumes and the policy's standard transforms. Wave ``w``
    reseeds it with :func:`evaluation_seed` ``(seed, w)``, fully resets it (stateful policies see ``is_init`` on
    every row) and steps it without automatic resets until every row is done; steps of finished rows are ignored.
    Episode ``w·B + row``; the first ``episodes`` are kept. The same ``scenario``, ``overrides``, ``seed`` and
    ``num_envs`` give every policy the same episodes, and the same report (wall time aside) when run again.

    Args:
        policy: A :class:`~plume_rl.policies.registry.PolicySpec`, a name or path for
            :func:`~plume_rl.policies.registry.resolve_policy` (``random`` is seeded with ``seed``), or a TensorDict
            module (run with the default transforms; its own state, e.g. a generator, is not reset between calls).
        scenario: A built-in scenario name, a YAML path or a :class:`~plume_rl.envs.Scenario`.
        episodes: Number of episodes (>= 1).
        seed: Evaluation seed, ``0 <= seed < 2**20``.
        num_envs: Parallel vehicles ``B``, a multiple of the scenario's ``vehicles_per_plume``.
        device: Torch device of the env and the policy.
        overrides: Scenario values to replace, e.g. ``{"max_steps": 200}``.
        progress: Print one line per wave on stderr.

    Returns:
        The report.
    """
    prepared = prepare_evaluation(
        policy, scenario, episodes=episodes, seed=seed, num_envs=num_envs, device=device, overrides=overrides
    )
    return prepared.run(progress=progress)


# ---------------------------------------------------------------------------------------------------------- training
def convergent_episode(success: Sequence[float | bool], *, window: int = 50, band: float = 0.05) -> int | None:
    """The episode after which a training run's success rate stays within ``band`` of its final value.

    With ``x_1, ..., x_T`` the per-episode successes (1 found, 0 not; fractions allowed), the moving success rate
    ``m_t = (x_{t-window+1} + ... + x_t) / window`` is defined for ``t >= window`` and the final rate is
    ``f = m_T``. The convergent episode is the smallest ``t >= window`` such that ``|m_{t'} - f| <= band`` for every
    ``t'`` in ``[t, T]`` (1-based episode count). It always exists when ``T >= window`` (``t = T`` qualifies); a
    result of ``T`` means the run had not settled by its end, and a dip out of the band after an early plateau
    moves the answer past the dip.

    Args:
        success: Per-episode success, in training order.
        window: Episodes in the moving window (>= 1).
        band: Allowed distance from the final rate (>= 0), as a fraction (0.05 = 5 points).

    Returns:
        The convergent episode, or ``None`` when there are fewer than ``window`` episodes.
    """
    if isinstance(window, bool) or not isinstance(window, int) or window < 1:
        raise ValueError(f"window must be an integer >= 1, got {window!r}")
    if not band >= 0:
        raise ValueError(f"band must be >= 0, got {band!r}")
    x = np.asarray([float(v) for v in success], dtype=np.float64)
    if x.size and not np.isfinite(x).all():
        raise ValueError("success values must be finite")
    t_max = x.size
    if t_max < window:
        return None
    c = np.concatenate([[0.0], np.cumsum(x)])
    m = (c[window:] - c[:-window]) / window  # m[i] is m_t for t = window + i
    off = np.abs(m - m[-1]) > band + 1e-9  # tolerance for the rounding of the sums
    if not off.any():
        return window
    return window + int(np.flatnonzero(off)[-1]) + 1


def episodes_to_success(success: Sequence[float | bool], level: float, *, window: int = 100) -> int | None:
    """The first episode at which a training run's moving success rate reaches ``level``.

    With the moving rate ``m_t`` of :func:`convergent_episode` over ``window`` episodes, the answer is the smallest
    ``t >= window`` with ``m_t >= level``. Unlike :func:`convergent_episode` it does not ask the rate to stay there:
    over thousands of short episodes a 50-episode window leaves any ±5-point band by chance (its standard error at
    90 % success is 4.2 points), so the convergent episode of a long run lands near its end.

    Args:
        success: Per-episode success, in training order.
        level: The success rate to reach, in ``[0, 1]``.
        window: Episodes in the moving window (>= 1).

    Returns:
        The episode, or ``None`` when the rate never reaches ``level`` (or there are fewer than ``window`` episodes).
    """
    if isinstance(window, bool) or not isinstance(window, int) or window < 1:
        raise ValueError(f"window must be an integer >= 1, got {window!r}")
    if not 0 <= level <= 1:
        raise ValueError(f"level must be in [0, 1], got {level!r}")
    x = np.asarray([float(v) for v in success], dtype=np.float64)
    if x.size < window:
        return None
    c = np.concatenate([[0.0], np.cumsum(x)])
    m = (c[window:] - c[:-window]) / window
    hit = np.flatnonzero(m >= level - 1e-9)
    return window + int(hit[0]) if hit.size else None


@dataclass(frozen=True)
class TrainingLog:
    """A training run's episode log, sorted by episode.

    Attributes:
        path: The file read.
        episode: Episode numbers.
        outcome: Outcome names (``found``, ``lost``, ``out``, ``timeout``).
        steps: Steps per episode.
        reward: Undiscounted return per episode.
    """

    path: Path
    episode: tuple[int, ...]
    outcome: tuple[str, ...]
    steps: tuple[int, ...]
    reward: tuple[float, ...]

    @property
    def success(self) -> tuple[bool, ...]:
        """Whether each episode found the source."""
        return tuple(o == "found" for o in self.outcome)


_LOG_COLUMNS = ("episode", "outcome", "steps", "reward")


def _parse_outcome(text: str, where: str) -> str:
    text = text.strip()
    if text in OUTCOMES[1:]:
        return text
    try:
        code = int(text)
    except ValueError:
        code = -1
    if 1 <= code < len(OUTCOMES):
        return OUTCOMES[code]
    raise ValueError(f"{where}: bad outcome {text!r}; expected one of {list(OUTCOMES[1:])} or a code 1-4")


def read_training_log(path: str | os.PathLike) -> TrainingLog:
    """Reads a training run's ``episodes.csv``.

    The file has a header and one row per finished training episode, with at least the columns ``episode``
    (integer), ``outcome`` (``found`` / ``lost`` / ``out`` / ``timeout``, or its code 1-4), ``steps`` (integer) and
    ``reward`` (number); other columns are ignored. Rows are sorted by ``episode``.

    Args:
        path: The CSV file.

    Returns:
        The log.

    Raises:
        FileNotFoundError: If the file does not exist.
        ValueError: If a column is missing, a value does not parse, or an episode number repeats (the message names
            the file and line).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"training log not found: {path}")
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        header = reader.fieldnames or []
        missing = [c for c in _LOG_COLUMNS if c not in header]
        if missing:
            raise ValueError(f"{path}: missing column(s) {missing}; a training log needs {list(_LOG_COLUMNS)}")
        rows = []
        for line, rec in enumerate(reader, start=2):
            where = f"{path}, line {line}"
            try:
                ep, steps = int(rec["episode"]), int(rec["steps"])
                reward = float(rec["reward"])
            except (TypeError, ValueError) as e:
                raise ValueError(f"{where}: cannot parse episode/steps/reward: {e}") from e
            rows.append((ep, _parse_outcome(rec["outcome"] or "", where), steps, reward))
    rows.sort(key=lambda r: r[0])
    eps = [r[0] for r in rows]
    dup = [e for e, n in Counter(eps).items() if n > 1]
    if dup:
        raise ValueError(f"{path}: episode {dup[0]} appears more than once")
    return TrainingLog(
        path=path,
        episode=tuple(eps),
        outcome=tuple(r[1] for r in rows),
        steps=tuple(r[2] for r in rows),
        reward=tuple(r[3] for r in rows),
    )


def convergence_from_log(path: str | os.PathLike, window: int = 50, band: float = 0.05) -> int | None:
    """:func:`convergent_episode` of the successes in a training log (:func:`read_training_log`)."""
    return convergent_episode(read_training_log(path).success, window=window, band=band)
