"""What the subcommands of ``plume-rl`` share: the parser class, argument types and parent parsers."""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from typing import Any

__all__ = [
    "ArgumentError",
    "Parser",
    "device_arg",
    "episode_options",
    "evaluation_seed_arg",
    "overrides",
    "positive_float",
    "positive_int",
    "progress_option",
    "scenario_options",
    "seed_option",
]


# ------------------------------------------------------------------------------------------------ argument types
class ArgumentError(ValueError):
    """A bad command line, reported like any other user error (one line, exit code 2)."""


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line on stderr (``plume-rl: error: ...``), like the commands' own."""

    def error(self, message: str) -> None:  # type: ignore[override]  (raises instead of exiting)
        """Raises :class:`ArgumentError` with ``message`` (argparse would print the usage and exit)."""
        raise ArgumentError(f"{self.prog}: {message} (see {self.prog} --help)")


def _integer(text: str, low: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {text.strip()!r}") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"must be >= {low}, got {value}")
    return value


def positive_int(text: str) -> int:
    """An argparse type: an integer >= 1."""
    return _integer(text, 1)


def index_list(text: str) -> list[int]:
    """An argparse type: comma-separated integers >= 0, e.g. ``64,209,946``."""
    return [_integer(part, 0) for part in text.split(",")]


def positive_float(text: str) -> float:
    """An argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def evaluation_seed_arg(text: str) -> int:
    """An argparse type: an evaluation seed, ``0 <= S < 2**20``."""
    from plume_rl.evaluation.seeds import evaluation_seed

    try:
        value = int(text)
        evaluation_seed(value, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer in [0, {1 << 20}), got {text!r}") from None
    return value


def device_arg(text: str) -> str:
    """An argparse type: a torch device this machine has."""
    import torch

    try:
        dev = torch.device(text)
    except RuntimeError as e:
        raise argparse.ArgumentTypeError(f"{text!r} is not a torch device ({e})") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise argparse.ArgumentTypeError(f"{text!r}: CUDA is not available on this machine")
    return text


# ------------------------------------------------------------------------------------------------ shared options
def scenario_options() -> argparse.ArgumentParser:
    """``--scenario`` and ``--set KEY=VALUE`` (a new parser each call: parents share their actions)."""
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("--scenario", default="paper", help="built-in name or YAML path (default: %(default)s)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario value, e.g. --set max_steps=200 --set flow.speed=0.5 (repeatable)",
    )
    return p


def episode_options(episodes: int, num_envs: int, what: str = "episodes") -> argparse.ArgumentParser:
    """``--episodes`` and ``--num-envs``, both integers >= 1."""
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("--episodes", type=positive_int, default=episodes, help=f"{what} (default: %(default)s)")
    p.add_argument("--num-envs", type=positive_int, default=num_envs, help="parallel vehicles (default: %(default)s)")
    return p


def seed_option(help: str, type: Any = int) -> argparse.ArgumentParser:
    """``--seed`` (default 0)."""
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("--seed", type=type, default=0, help=f"{help} (default: %(default)s)")
    return p


def progress_option() -> argparse.ArgumentParser:
    """``--progress``."""
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("--progress", action="store_true", help="print progress on stderr")
    return p


def overrides(items: Sequence[str]) -> dict[str, Any]:
    """``--set KEY=VALUE`` items as nested scenario overrides."""
    from plume_rl.config import parse_overrides

    return parse_overrides(list(items), what="--set")
