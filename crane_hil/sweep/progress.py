"""Progress of a sweep: a tqdm bar on a terminal, one plain line per cell otherwise (logs, CI).

tqdm rather than rich: it is one small pure-Python package that already draws counts, rate and ETA
and degrades to a line on a dumb terminal; rich would bring a rendering engine for one bar.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


class Progress:
    """Counts cells done, safety stops and crashes out of ``total``; prints to ``stream``."""

    def __init__(self, total: int, stream: TextIO | None = None) -> None:
        self.stream = stream or sys.stdout
        self.total = total
        self.done = self.stops = self.crashed = 0
        self.started = time.monotonic()
        self.bar = None
        if self.stream.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, unit="cell", file=self.stream, dynamic_ncols=True, desc="sweep")

    def update(self, label: str, outcome: str, wall_s: float | None) -> None:
        self.done += 1
        self.stops += outcome.startswith("safety-stop")
        self.crashed += outcome.startswith("crashed")
        if self.bar is not None:
            self.bar.set_postfix(stops=self.stops, crashed=self.crashed, refresh=False)
            self.bar.update(1)
            return
        elapsed = time.monotonic() - self.started
        eta = elapsed / self.done * (self.total - self.done)
        wall = f"{wall_s:.1f} s" if wall_s is not None else "-"
        print(
            f"[{self.done}/{self.total}] {label}: {outcome} ({wall}); {self.stops} stops, "
            f"{self.crashed} crashed; ETA {_duration(eta)}",
            file=self.stream,
            flush=True,
        )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
