"""The aided error-state EKF (closed loop), one idea per module.

* :mod:`~gfnav.filter.error_state` — the error state: blocks, offsets, names, units, pack/unpack;
* :mod:`~gfnav.filter.config` — :class:`FilterConfig` from gfnav/data/filter_default.toml (the defaults);
* :mod:`~gfnav.filter.model` — the continuous error model, sensitivities, centripetal and reset Jacobians
  (the readable specification);
* :mod:`~gfnav.filter.kernel` — its compiled per-interval loop (numba);
* :mod:`~gfnav.filter.kalman` — Joseph and Cholesky updates, the χ² gate, NIS bands;
* :mod:`~gfnav.filter.measurements` — the aiding measurement models;
* :mod:`~gfnav.filter.runner` — :func:`run_filter` and :class:`FilterResult`;
* :mod:`~gfnav.filter.smoother` — the RTS smoother over a run;
* :mod:`~gfnav.filter.report` — summary, observability, navigation errors.

Nothing is imported here: the compiled modules (kernel, kalman, runner) load numba when used.
"""
