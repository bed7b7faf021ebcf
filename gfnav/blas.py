"""One BLAS thread unless the environment says otherwise; call :func:`one_thread_by_default` before numpy loads.

gfnav's matrices are small (the filter's at most a few dozen rows), where BLAS threads cost more than they give:
a 24 × 24 matrix exponential took 36 µs on one thread and 670 µs with two on the 2-core machine.  The command line,
the experiments run as modules and the tests call it first; ``OPENBLAS_NUM_THREADS`` (or OMP/MKL) set by the user
wins.  This module imports nothing else.
"""

import os

__all__ = ["one_thread_by_default"]

_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def one_thread_by_default() -> None:
    """Set each BLAS thread-count variable to 1 where it is not set."""
    for name in _VARIABLES:
        os.environ.setdefault(name, "1")
