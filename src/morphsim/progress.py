"""Labelled progress for long commands, on stderr (stdout stays free for results and JSON).

In a terminal a stage is one line rewritten in place (``case2: [####      ] 12/34 runs, 95 s,
ETA 170 s``). Elsewhere (CI, ``nohup``, ``| tee``) the same stage writes plain, timestamped log
lines: one when it starts, one at most every ``every_s`` seconds while it counts, and one when it
ends, so a log shows what ran and for how long without carriage returns.

The core takes a plain callable ``report(label, done=None, total=None)``; :class:`Reporter` is
the one the command line passes in.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TextIO

__all__ = ["ReportFn", "Reporter", "report_function", "silent"]

#: What the core calls: ``report("H-infinity nodes", 120, 1353)`` or ``report("message")``.
ReportFn = Callable[..., None]


class Reporter:
    """Progress lines on ``stream`` (default stderr), a bar in a terminal, log lines otherwise.

    Parameters
    ----------
    prefix
        Put before every line, e.g. ``"paper"``.
    stream
        Where to write (default ``sys.stderr`` at call time).
    interactive
        Rewrite lines in place (default: whether ``stream`` is a terminal).
    every_s
        Least time between two log lines of one counting stage when not interactive, s.
    quiet
        Write nothing (library use, tests).
    """

    def __init__(
        self,
        prefix: str = "morphsim",
        stream: TextIO | None = None,
        interactive: bool | None = None,
        every_s: float = 15.0,
        quiet: bool = False,
    ) -> None:
        self.prefix = prefix
        self._stream = stream
        self._interactive = interactive
        self.every_s = float(every_s)
        self.quiet = bool(quiet)
        self._open: str | None = None  # label of an unfinished in-place line
        self._started: dict[str, float] = {}
        self._last_log: dict[str, float] = {}

    @property
    def stream(self) -> TextIO:
        return self._stream or sys.stderr

    @property
    def interactive(self) -> bool:
        if self._interactive is not None:
            return self._interactive
        return bool(getattr(self.stream, "isatty", lambda: False)())

    # The callable the core receives -----------------------------------------------------------
    def __call__(self, label: str, done: int | None = None, total: int | None = None) -> None:
        if done is None or total is None:
            self.log(label)
        else:
            self.count(label, done, total)

    def log(self, message: str) -> None:
        """One line, always."""
        self._end_line()
        self._write(f"{self._stamp()}{self.prefix}: {message}\n")

    def count(self, label: str, done: int, total: int, unit: str = "") -> None:
        """``done`` of ``total`` in stage ``label``; the ETA is from the mean rate so far."""
        now = time.perf_counter()
        t0 = self._started.setdefault(label, now)
        elapsed = now - t0
        unit = f" {unit}" if unit else ""
        eta = f", ETA {elapsed / done * (total - done):.0f} s" if 0 < done < total else ""
        text = f"{label}: {done}/{total}{unit}, {elapsed:.0f} s{eta}"
        if self.interactive:
            bar = "#" * int(20 * done / max(total, 1))
            self._write(f"\r{self.prefix}: {label}: [{bar:<20}] {text[len(label) + 2 :]}\033[K")
            self._open = label
            if done >= total:
                self._end_line()
            return
        last = self._last_log.get(label)
        if done >= total or last is None or now - last >= self.every_s:
            self._last_log[label] = now
            self._write(f"{self._stamp()}{self.prefix}: {text}\n")
        if done >= total:
            self._started.pop(label, None)
            self._last_log.pop(label, None)

    @contextmanager
    def stage(self, label: str) -> Iterator[None]:
        """Log ``label`` when it starts and ``label: done in X s`` (or ``failed``) at its end."""
        self.log(f"{label} ...")
        t0 = time.perf_counter()
        try:
            yield
        except BaseException:
            self.log(f"{label}: failed after {time.perf_counter() - t0:.1f} s")
            raise
        self.log(f"{label}: done in {time.perf_counter() - t0:.1f} s")

    # Plumbing ---------------------------------------------------------------------------------
    def _stamp(self) -> str:
        return "" if self.interactive else time.strftime("%H:%M:%S ")

    def _end_line(self) -> None:
        if self._open is not None:
            self._write("\n")
            self._open = None

    def _write(self, text: str) -> None:
        if self.quiet:
            return
        try:
            self.stream.write(text)
            self.stream.flush()
        except (BrokenPipeError, ValueError):  # a closed log must not stop the work
            self.quiet = True


def silent(label: str, done: int | None = None, total: int | None = None) -> None:
    """A report function that reports nothing (the core's default)."""


def report_function(progress: ReportFn | bool | None) -> ReportFn:
    """What a ``progress`` argument means: a report function as it is, True for a
    :class:`Reporter` on stderr, False or None for :func:`silent`."""
    if progress is True:
        return Reporter()
    return progress or silent
