"""The progress bar of a training run."""

from __future__ import annotations

import math

from plume_rl.progress import progress_bar

__all__ = ["ProgressBar"]


class ProgressBar:
    """A tqdm progress bar over env frames that also shows episodes finished and the running success rate.

    Args:
        total_frames: Frames the run will collect.
        initial: Frames already collected (when resuming).
        disable: True/False to force; None (default) shows it only when stderr is a terminal.
    """

    def __init__(self, total_frames: int, *, initial: int = 0, disable: bool | None = None) -> None:
        self.episodes = 0
        self.success_rate = math.nan
        show = None if disable is None else not disable
        self._bar = progress_bar(total_frames, unit="frame", show=show, initial=initial, unit_scale=True)

    @property
    def n(self) -> int:
        """Frames counted so far."""
        return int(self._bar.n)

    def update(self, frames: int, *, episodes: int = 0, success_rate: float | None = None) -> None:
        """Advances the bar.

        Args:
            frames: Frames collected since the last update.
            episodes: Episodes finished since the last update.
            success_rate: The running success rate in [0, 1] (shown as a percentage), if known.
        """
        self.episodes += int(episodes)
        if success_rate is not None:
            self.success_rate = float(success_rate)
        postfix = {"episodes": self.episodes}
        if not math.isnan(self.success_rate):
            postfix["success"] = f"{100 * self.success_rate:.1f}%"
        self._bar.set_postfix(postfix, refresh=False)
        self._bar.update(frames)

    def close(self) -> None:
        """Closes the bar."""
        self._bar.close()

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
