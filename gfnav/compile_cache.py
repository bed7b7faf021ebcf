"""Where numba caches gfnav's compiled kernels: beside the sources when they are writable, else a user directory.

numba caches a compiled function next to its source (``__pycache__``), else in the user's cache directory (which
needs a home); with neither it refuses to compile a cached function ("cannot cache function …: no locator
available").  :func:`ensure_cache_dir`, run when gfnav is imported, sets ``NUMBA_CACHE_DIR`` when the package
directory is not writable and the user has not set it: ``$XDG_CACHE_HOME/gfnav`` or ``~/.cache/gfnav`` when that
can be created, else ``<temp dir>/gfnav-numba-<uid>``.  :func:`announce_compile` says so while a function compiles
(the first run on a fresh checkout; later runs load the cache).  This module imports nothing beyond the standard
library and gfnav.progress.
"""

import contextlib
import os
import tempfile
from pathlib import Path

from gfnav.progress import waiting

__all__ = ["announce_compile", "ensure_cache_dir"]


def _writable(path: Path) -> bool:
    """Whether files can be created in ``path`` (creating it if needed)."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return os.access(path, os.W_OK | os.X_OK)


def ensure_cache_dir(package_dir: Path = Path(__file__).parent) -> str | None:
    """Set ``NUMBA_CACHE_DIR`` if numba could not cache beside ``package_dir``; the directory set, or None."""
    if "NUMBA_CACHE_DIR" in os.environ or os.access(package_dir, os.W_OK):
        return None
    base = os.environ.get("XDG_CACHE_HOME") or (os.path.join(os.environ["HOME"], ".cache") if "HOME" in os.environ
                                                 else None)
    candidates = ([Path(base) / "gfnav"] if base else []) + [Path(tempfile.gettempdir()) / f"gfnav-numba-{os.getuid()}"]
    for place in candidates:
        if _writable(place):
            os.environ["NUMBA_CACHE_DIR"] = str(place)
            return str(place)
    return None


def announce_compile(dispatcher, what: str, about: float) -> contextlib.AbstractContextManager[None]:
    """Around the first call of the numba ``dispatcher``: while it has no compiled signature after a second
    (compiling, not loading the cache), show "compiling WHAT once (about N s; cached afterwards)" and the time
    waited (:func:`gfnav.progress.waiting`); ``about`` is the measured compile time (s).  A plain function (not
    compiled, e.g. a test's stand-in) is not announced."""
    if getattr(dispatcher, "signatures", True):
        return contextlib.nullcontext()
    return waiting(f"compiling {what} once (about {about:.0f} s; cached afterwards)", about,
                   finished=lambda: bool(dispatcher.signatures))
