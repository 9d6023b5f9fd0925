"""Campaign progress: a bar with ETA and live outcome counts on a terminal (tqdm), plain lines otherwise.

Wall-clock time is read here, in the shell, for display only; no run's result depends on it.
"""

from __future__ import annotations

import sys
import time
from collections import Counter
from typing import Any, Mapping, TextIO


class Progress:
    def __init__(self, total: int, done: int = 0, mode: str = "auto", interval_s: float = 10.0,
                 stream: TextIO | None = None) -> None:
        self.total, self.done, self.interval_s = total, done, interval_s
        self.stream = stream or sys.stderr
        self.counts: Counter = Counter()
        self.sim_s = 0.0
        self.t0 = self._last = time.monotonic()
        self._start_done = done
        if mode == "auto":
            mode = "bar" if self.stream.isatty() else "lines"
        self.mode = mode
        self._bar = None
        if mode == "bar":
            try:
                from tqdm import tqdm
            except ImportError:   # the hil extra is not installed: lines still say it all
                self.mode = "lines"
                return
            import shutil
            # a terminal that reports no size (0 x 0: some ptys, CI consoles) gets 100 x 20; with 0
            # rows tqdm would draw nothing at all
            size = shutil.get_terminal_size((100, 20))
            self._bar = tqdm(total=total, initial=done, unit="run", file=self.stream, ncols=size.columns or 100,
                             nrows=size.lines or 20, smoothing=0.05)

    def update(self, row: Mapping[str, Any]) -> None:
        self.done += 1
        self.counts[row["outcome"]] += 1
        self.sim_s += row["time_s"]
        if self._bar is not None:
            self._bar.set_postfix(self._postfix(), refresh=False)
            self._bar.update(1)
        elif self.mode == "lines":
            now = time.monotonic()
            if now - self._last >= self.interval_s or self.done == self.total:
                self._last = now
                print(self.line(), file=self.stream, flush=True)

    def _postfix(self) -> dict[str, int]:
        out = {k: self.counts.get(k, 0) for k in ("reached", "collision", "timeout")}
        if self.counts.get("error"):
            out["error"] = self.counts["error"]
        return out

    def line(self) -> str:
        el = max(1e-9, time.monotonic() - self.t0)
        new = self.done - self._start_done
        eta = (self.total - self.done) * el / new if new else float("nan")
        pct = 100.0 * self.done / self.total if self.total else 100.0
        counts = ", ".join(f"{k} {v}" for k, v in self._postfix().items())
        return (f"progress: {self.done}/{self.total} ({pct:.0f} %), {counts}; {self.sim_s / el:.0f} simulated s "
                f"per wall s; elapsed {_hms(el)}, ETA {_hms(eta)}")

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def _hms(s: float) -> str:
    if s != s:
        return "?"
    s = int(round(s))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"
