"""Progress lines on stderr, shared by the commands and the scenes (nothing when quiet).

On a terminal one line is rewritten in place (``\\r``, padded with blanks over the rest of a
longer previous line); elsewhere (a log, a pipe) full lines are printed, fewer of them.
"""

from __future__ import annotations

import sys
import time


class _Line:
    def __init__(self, quiet: bool):
        self.quiet = bool(quiet)
        self.tty = sys.stderr.isatty()
        self.width = 0
        self.shown = False

    def _print(self, line: str) -> None:
        self.shown = True
        if self.tty:
            print(f"\r{line:<{self.width}}", end="", file=sys.stderr, flush=True)
            self.width = max(self.width, len(line))
        else:
            print(line, file=sys.stderr, flush=True)

    def close(self) -> None:
        """End the rewritten line (a newline on a terminal, if anything was shown)."""
        if not self.quiet and self.tty and self.shown:
            print(file=sys.stderr)


class CountLines(_Line):
    """Progress over ``total`` items (frames): off a terminal a line at every tenth of the items
    done since ``start`` and at the end."""

    def __init__(self, total: int, quiet: bool, start: int = 0):
        super().__init__(quiet)
        self.total, self.start = int(total), int(start)
        self.every = max(1, self.total // 10)

    def show(self, done: int, line: str) -> None:
        if self.quiet:
            return
        if self.tty or done == self.total or (done - self.start) % self.every == 0:
            self._print(line)


class TimedLines(_Line):
    """Progress of work of unknown length: nothing for the first ``delay`` seconds, then at most a
    line a second on a terminal, one every ``plain_every`` seconds elsewhere (``force``: now)."""

    def __init__(self, quiet: bool, delay: float = 0.0, plain_every: float = 5.0):
        super().__init__(quiet)
        self.t0 = self.last = time.perf_counter()
        self.delay, self.plain_every = float(delay), float(plain_every)

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def show(self, line: str, force: bool = False) -> None:
        now = time.perf_counter()
        if self.quiet:
            return
        if not force and (now - self.t0 < self.delay or now - self.last < (1.0 if self.tty else self.plain_every)):
            return
        self.last = now
        self._print(line)
