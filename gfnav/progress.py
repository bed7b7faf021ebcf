"""Progress reporting on standard error for long runs (rate-limited, one line per update)."""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")

__all__ = ["progress", "step"]


def step(message: str) -> None:
    """One progress line, e.g. ``step("solving 1000000 samples")``."""
    print(f"gfnav: {message}", file=sys.stderr, flush=True)


def progress(items: Iterable[T], total: int, label: str, every: float = 2.0) -> Iterator[T]:
    """Yield ``items``, printing ``label k/total`` at most every ``every`` seconds and at the end."""
    start = last = time.monotonic()
    for k, item in enumerate(items, start=1):
        yield item
        now = time.monotonic()
        if now - last >= every or k == total:
            last = now
            print(f"gfnav: {label} {k}/{total} ({now - start:.1f} s)", file=sys.stderr, flush=True)
