"""Progress reporting on standard error: phase lines, and counted progress with rate and ETA.

:func:`step` lines (what a phase does, its results) always show.  Counted progress (:class:`Progress`,
:func:`progress`) and waits (:func:`waiting`) show according to the environment variable ``GFNAV_PROGRESS``:

* unset or ``auto``: on a terminal, one line updated in place; otherwise (a pipe, a file, a CI log) nothing;
* ``1``: also when standard error is not a terminal, as plain lines at most every few seconds;
* ``0``: never.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")

__all__ = ["ENVIRONMENT", "Progress", "display_mode", "progress", "step", "waiting"]

#: The environment variable that switches progress on (``1``), off (``0``) or to the default (``auto``).
ENVIRONMENT = "GFNAV_PROGRESS"
#: Least time between two redraws of the line on a terminal (s).
REDRAW = 0.2
_CLEAR = "\r\x1b[K"  # back to the start of the line and erase it
_screen = {"open": False}  # a progress line is on the terminal without its newline
_waits: list[object] = []  # the waits in progress, innermost last: only that one shows
_lock = threading.Lock()


def display_mode() -> str:
    """How progress shows now: ``"live"`` (one line redrawn in place), ``"lines"`` (plain lines) or ``"off"``."""
    wanted = os.environ.get(ENVIRONMENT, "auto").strip().lower()
    if wanted in ("0", "off", "no", "false"):
        return "off"
    terminal = sys.stderr.isatty()
    if terminal:
        return "live"
    return "lines" if wanted in ("1", "on", "yes", "true") else "off"


def _write(text: str, final: bool, live: bool) -> None:
    """``gfnav: text`` on stderr: redrawn in place (``live``; a newline once ``final``) or as one line."""
    with _lock:
        if live:
            sys.stderr.write(f"{_CLEAR}gfnav: {text}" + ("\n" if final else ""))
            _screen["open"] = not final
        else:
            sys.stderr.write(f"gfnav: {text}\n")
        sys.stderr.flush()


def step(message: str) -> None:
    """One progress line, e.g. ``step("solving 1000000 samples")`` (after erasing an unfinished live line)."""
    with _lock:
        if _screen["open"]:
            sys.stderr.write(_CLEAR)
            _screen["open"] = False
        print(f"gfnav: {message}", file=sys.stderr, flush=True)


def duration(seconds: float) -> str:
    """A duration for people: ``"0.3 s"``, ``"4.2 s"``, ``"42 s"``, ``"3 min 05 s"``, ``"2 h 07 min"``."""
    s = round(seconds)
    if seconds < 1:
        return f"{max(seconds, 0.0):.1f} s"
    if s < 60:
        return f"{seconds:.2g} s" if seconds < 10 else f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


def _rate(per_second: float) -> str:
    """``"2140/s"``, ``"4.99/s"`` or, below one a second, ``"3.5 s each"``."""
    if per_second >= 100:
        return f"{per_second:.0f}/s"
    return f"{per_second:.3g}/s" if per_second >= 1 else f"{duration(1 / per_second)} each"


class Progress:
    """Callback ``(k, total)``: ``label k/total (elapsed, rate, ETA)``, redrawn on a terminal, else a line at most
    every ``every`` s and at the end (:func:`display_mode`)."""

    def __init__(self, label: str, every: float = 2.0):
        self.label, self.every = label, every
        self.mode = display_mode()
        self.start = self.last = time.monotonic()
        self.first: tuple[int, float] | None = None  # (k, time) of the first call

    def due(self, final: bool = False) -> bool:
        """Whether a line shows now: always when ``final``, else after ``every`` s (a redraw: :data:`REDRAW`)."""
        if self.mode == "off":
            return False
        return final or time.monotonic() - self.last >= (REDRAW if self.mode == "live" else self.every)

    def show(self, text: str, final: bool = False) -> None:
        """Show ``text`` if it is :meth:`due`."""
        if self.due(final):
            self.last = time.monotonic()
            _write(text, final, self.mode == "live")

    def __call__(self, k: int, total: int) -> None:
        now, final = time.monotonic(), k >= total
        if self.first is None:  # the rate counts from the first item done: it may have compiled code
            self.first = (k, now)
        if not self.due(final):
            return
        text = f"{self.label} {k}/{total} ({now - self.start:.1f} s"
        k0, t0 = self.first
        if k > k0 and now > t0:
            rate = (k - k0) / (now - t0)
            text += f", {_rate(rate)}" + ("" if final else f", ETA {duration((total - k) / rate)}")
        self.show(text + ")", final)


def progress(items: Iterable[T], total: int, label: str, every: float = 2.0) -> Iterator[T]:
    """Yield ``items``, reporting through :class:`Progress`."""
    report = Progress(label, every)
    for k, item in enumerate(items, start=1):
        yield item
        report(k, total)


@contextlib.contextmanager
def waiting(label: str, about: float | None = None, finished: Callable[[], bool] | None = None,
            delay: float = 1.0) -> Iterator[None]:
    """Around a call that cannot count its work: from ``delay`` s after the start until the block ends (or
    ``finished()`` is true), show ``label`` with the time waited and, given the ``about`` s it is expected to
    take, the time left.  The watch runs on a daemon thread; nothing shows for a block shorter than ``delay``, and
    while a wait inside this one runs, only the inner one shows."""
    report = Progress(label, every=10.0)
    if report.mode == "off" or (finished is not None and finished()):
        yield
        return
    stop, me = threading.Event(), object()

    def watch() -> None:
        if stop.wait(delay):
            return
        report.last = -math.inf  # the first line at once, also as plain lines
        while finished is None or not finished():
            waited = time.monotonic() - report.start
            left = ("" if about is None else f", ETA {duration(about - waited)}" if waited < about
                    else ", longer than expected")
            if _waits[-1] is me:
                report.show(f"{label}: {duration(waited)}{left}")
            if stop.wait(REDRAW):
                break
        report.show(f"{label}: done in {duration(time.monotonic() - report.start)}", final=True)

    watcher = threading.Thread(target=watch, name="gfnav-progress", daemon=True)
    _waits.append(me)
    watcher.start()
    try:
        yield
    finally:
        stop.set()
        watcher.join()
        _waits.remove(me)
