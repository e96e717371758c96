"""The running mission's progress line, as ``landair mission --wait`` (and ``make demo``) show it:

    [#########-----------]  45 %  leg 1/2  autonomous ground  312 m to go  ETA 41 s

From what the stack publishes: decision's ``MissionStatus`` (the leg), control's ``ModeStatus``
(mode and phase) and control's ``Progress`` along the current trajectory (distance to go and
ETA). The bar is the share of the current trajectory behind the vehicle: its length is the
first distance to go control reported for that plan (a re-plan starts a new bar). Pure: the
caller feeds messages and prints the lines; ``ProgressPrinter`` decides when.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TextIO

from schemas.planning import MissionStatus, Progress
from schemas.vehicle import ModeStatus

BAR_WIDTH = 20


def bar(fraction: float, width: int = BAR_WIDTH) -> str:
    """``fraction`` (clipped to 0..1) as ``[###---]`` of ``width`` cells."""
    filled = round(min(1.0, max(0.0, fraction)) * width)
    return "[" + "#" * filled + "-" * (width - filled) + "]"


@dataclass
class MissionProgress:
    """The latest of each message, and each plan's first distance to go (m)."""

    status: MissionStatus | None = None
    mode: ModeStatus | None = None
    progress: Progress | None = None
    lengths_m: dict[str, float] = field(default_factory=dict)

    def on_status(self, status: MissionStatus) -> None:
        """Decision's mission status."""
        self.status = status

    def on_mode(self, mode: ModeStatus) -> None:
        """Control's mode gate."""
        self.mode = mode

    def on_progress(self, progress: Progress) -> None:
        """Control's progress along its trajectory."""
        self.progress = progress
        self.lengths_m.setdefault(progress.plan_id, progress.distance_to_go_m)

    def fraction(self) -> float | None:
        """The share (0..1) of the current trajectory driven or flown (None: no progress)."""
        if self.progress is None:
            return None
        length = self.lengths_m[self.progress.plan_id]
        if length <= 0.0:
            return 1.0
        return 1.0 - self.progress.distance_to_go_m / length

    def line(self) -> str:
        """The progress line (what was not heard yet is left out)."""
        parts = []
        fraction = self.fraction()
        if fraction is not None:
            parts.append(f"{bar(fraction)} {100.0 * fraction:3.0f} %")
        if self.status is not None and self.status.leg_count:
            parts.append(f"leg {self.status.leg_index + 1}/{self.status.leg_count}")
        if self.mode is not None:
            parts.append(f"{self.mode.mode} {self.mode.phase}")
        if self.progress is not None:
            parts.append(
                f"{self.progress.distance_to_go_m:.0f} m to go  ETA {self.progress.eta_s:.0f} s"
            )
        return "  ".join(parts)

    def milestone(self) -> tuple[object, ...]:
        """What a log (not a terminal) prints a new line for: the leg, the mode and phase,
        and each tenth of the bar."""
        fraction = self.fraction()
        return (
            self.status.leg_index if self.status is not None else None,
            (self.mode.mode, self.mode.phase) if self.mode is not None else None,
            None if fraction is None else int(10.0 * min(1.0, max(0.0, fraction))),
        )


class ProgressPrinter:
    """Writes the progress line to ``stream``: in place on a terminal, else a new line at
    each milestone (``MissionProgress.milestone``), so that logs stay short."""

    def __init__(self, stream: TextIO, is_terminal: bool) -> None:
        self.stream = stream
        self.is_terminal = is_terminal
        self._shown: tuple[object, ...] | None = None
        self._width = 0

    def show(self, progress: MissionProgress) -> None:
        """Write ``progress``'s line when it is news."""
        line = progress.line()
        if not line:
            return
        if self.is_terminal:
            self.stream.write("\r" + line.ljust(self._width))
            self._width = len(line)
        elif progress.milestone() != self._shown:
            self.stream.write(line + "\n")
        self._shown = progress.milestone()
        self.stream.flush()

    def end_line(self) -> None:
        """Before other output: a terminal's line in place is finished."""
        if self.is_terminal and self._width:
            self.stream.write("\n")
            self.stream.flush()
            self._width = 0
