"""Progress reporting on standard error for long runs (rate-limited, one line per update)."""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")

__all__ = ["Progress", "progress", "step"]


def step(message: str) -> None:
    """One progress line, e.g. ``step("solving 1000000 samples")``."""
    print(f"gfnav: {message}", file=sys.stderr, flush=True)


class Progress:
    """Callback ``(k, total)`` printing ``label k/total`` at most every ``every`` s, and at the end."""

    def __init__(self, label: str, every: float = 2.0):
        self.label, self.every = label, every
        self.start = self.last = time.monotonic()

    def __call__(self, k: int, total: int) -> None:
        now = time.monotonic()
        if now - self.last >= self.every or k == total:
            self.last = now
            step(f"{self.label} {k}/{total} ({now - self.start:.1f} s)")


def progress(items: Iterable[T], total: int, label: str, every: float = 2.0) -> Iterator[T]:
    """Yield ``items``, reporting through :class:`Progress`."""
    report = Progress(label, every)
    for k, item in enumerate(items, start=1):
        yield item
        report(k, total)
