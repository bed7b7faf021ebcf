"""Monte Carlo campaigns as Dask tasks: one run is one task with its own random stream, and each run's result is
kept as it completes, so that an interrupted campaign resumes where it stopped.

Run ``k`` of a campaign draws from :func:`run_rng` ``(seed, k)``, the child ``k`` of ``SeedSequence(seed)``
(``SeedSequence(seed).spawn(k + 1)[k]``): its numbers depend on the seed and ``k`` only, never on the number of
workers, the order in which runs end, nor the campaign's size.  The runs' results are gathered in the order of
``k``, so a campaign's summary is bit-equal whatever the workers.

``workers = 1`` runs the tasks in this process without Dask; more start a ``dask.distributed.LocalCluster`` of that
many single-threaded worker processes for the whole campaign; ``scheduler`` (an address such as
``tcp://host:8786``) uses an existing cluster, whose workers must have gfnav installed.  :meth:`Campaign.submit`
runs one more task (a figure) ahead of the runs not yet started.  With a ``work_dir`` each
result is written, as it completes, to ``work_dir/<group>/<k>.pkl`` (pickle, written under a temporary name and
renamed); a run whose file exists is read back instead of run again.

A campaign times its phases in the gfnav process (:attr:`Campaign.seconds`: waiting for the cluster, submitting,
waiting for the runs (and their results), keeping their results, the experiment's own phases named with
:meth:`Campaign.timed`, shutting the cluster down) and the runs' own compute time wherever they ran;
:meth:`Campaign.record` is that account (the command line puts it in ``run.json``).
"""

from __future__ import annotations

import contextlib
import os
import pickle
import time
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import Future
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from gfnav.exceptions import InputError
from gfnav.progress import Progress

__all__ = ["IN_PROCESS", "NO_FIXED_PORT", "Campaign", "all_cores", "run_rng"]

T = TypeVar("T")

#: LocalCluster(scheduler_kwargs=…): the scheduler's HTTP server (metrics; no dashboard) on a free port, not 8787,
#: which another cluster may hold (Dask then warns on the console).
NO_FIXED_PORT = {"dashboard_address": ":0"}
#: glibc malloc settings of the workers (a campaign's runs allocate and free arrays of up to a few tens of MB, run
#: after run): arrays below 64 MiB come from the heap and what is freed is kept, not given back to the system and
#: faulted in again.  Measured on one campaign run in a thread: 8600 → 700 page faults, 0.050 → 0.018 s of system
#: time, 0.36 → 0.32 s.
WORKER_MALLOC = {"MALLOC_MMAP_THRESHOLD_": 64 * 2**20, "MALLOC_TRIM_THRESHOLD_": 256 * 2**20}


def run_rng(seed: int, *key: int) -> np.random.Generator:
    """The random stream of the run ``key`` (e.g. its index ``k``, or ``(case, k)``) of a campaign of ``seed``."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


def all_cores() -> int:
    """The number of cores this process may run on."""
    return len(os.sched_getaffinity(0))


class Campaign:
    """How a campaign runs: its size, where its tasks run and where their results are kept.

    ``runs``: the campaign's size (None: the experiment's own); ``workers``: local worker processes (1: in this
    process); ``scheduler``: the address of an existing Dask scheduler (``workers`` is then ignored);
    ``work_dir``: the folder of the runs' results (None: not kept).  Use it as a context manager: a cluster it
    started is shut down at the end.
    """

    def __init__(self, runs: int | None = None, workers: int = 1, scheduler: str | None = None,
                 work_dir: Path | None = None):
        self.runs, self.workers, self.scheduler, self.work_dir = runs, workers, scheduler, work_dir
        self._client: Any = None
        self._cluster: Any = None
        self._starting: Future | None = None  # the background start of the cluster (see __enter__)
        self._clock = _PhaseClock()
        self._compute: list[tuple[float, float, float]] = []  # each run's start (epoch s), wall and CPU seconds
        self._kept_bytes = 0
        self._opened, self._opened_at = time.perf_counter(), time.time()

    @property
    def seconds(self) -> dict[str, float]:
        """Wall seconds of each phase in the gfnav process, each phase without the phases timed inside it."""
        return self._clock.seconds

    def timed(self, phase: str) -> contextlib.AbstractContextManager[None]:
        """Count the wall time of the ``with`` block as ``phase`` (e.g. an experiment's figures)."""
        return self._clock(phase)

    def record(self) -> dict:
        """The account of the campaign so far: where its runs ran, how many ran here, their compute time where
        they ran (wall: sum and median; CPU: sum; s), the bytes of the results kept, the wall seconds of each phase
        in the gfnav process, when the first run started and the last one ended (s since the campaign was opened;
        the clocks of other machines may differ), the time since the campaign was opened and the CPU time of the
        gfnav process."""
        started, wall, cpu = np.reshape(self._compute, (-1, 3)).T
        return {"workers": self.workers if self.scheduler is None else None, "scheduler": self.scheduler,
                "runs_computed": len(self._compute), "run_compute_s": {
                    "sum": float(np.sum(wall)), "median": float(np.median(wall)) if self._compute else None,
                    "cpu_sum": float(np.sum(cpu))},
                "runs_from_s": float(np.min(started) - self._opened_at) if self._compute else None,
                "runs_until_s": float(np.max(started + wall) - self._opened_at) if self._compute else None,
                "kept_result_bytes": self._kept_bytes, "phases_s": dict(self.seconds),
                "elapsed_s": time.perf_counter() - self._opened, "process_cpu_s": time.process_time()}

    def size(self, default: int) -> int:
        """The number of runs: ``runs`` if given, else the experiment's ``default``."""
        return default if self.runs is None else self.runs

    def __enter__(self) -> Campaign:
        """Start the cluster (if the campaign uses one) in the background: it comes up while the experiment
        prepares its runs."""
        self._opened, self._opened_at = time.perf_counter(), time.time()
        if self.scheduler is not None or self.workers > 1:
            from concurrent.futures import ThreadPoolExecutor

            pool = ThreadPoolExecutor(1)
            self._starting = pool.submit(self._start)
            pool.shutdown(wait=False)
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Shut down the client and the cluster this campaign started (if any)."""
        if self._client is None and self._starting is None:
            return
        with self.timed("cluster shutdown"):
            if self._starting is not None:
                self._starting.exception()  # wait for it: a cluster still starting would be left running
                self._starting = None
            if self._client is not None:
                self._client.close()
            if self._cluster is not None:
                self._cluster.close()
            self._client = self._cluster = None

    def map(self, task: Callable[[Any, int], T], context: Any, runs: int, group: str, label: str) -> list[T]:
        """``[task(context, k) for k in range(runs)]``, each call a task; results kept in ``work_dir/group``.

        ``task`` must be importable by name (a module-level function) and ``context`` picklable: with Dask the
        context is sent once to every worker.  ``label`` names the runs in the progress lines.
        """
        return next(self.map_groups(task, {group: context}, runs, label))[1]

    def map_groups(self, task: Callable[[Any, int], T], contexts: Mapping[str, Any], runs: int,
                   label: str) -> Iterator[tuple[str, list[T]]]:
        """:meth:`map` for several groups at once: yields ``(group, results)`` in the order of ``contexts``, each as
        soon as its runs are done.  With Dask every group's tasks are submitted at the start, so what the caller
        does with one group's results (a summary, figures) overlaps the other groups' runs."""
        done = {group: self._kept(group, runs) for group in contexts}
        missing = {group: [k for k in range(runs) if k not in done[group]] for group in contexts}
        completed = self._run(task, contexts, missing)
        try:
            for group in contexts:
                name, kept = label if len(contexts) == 1 else f"{label} {group}", len(done[group])
                report = Progress(f"{name} ({kept} kept from an interrupted campaign)" if kept else name)
                while len(done[group]) < runs:
                    with self.timed("waiting for the runs"):
                        finished, k, result = next(completed)
                    done[finished][k] = result
                    if self.work_dir is not None:
                        with self.timed("keeping the results (pickle, write)"):
                            data = pickle.dumps(result, protocol=pickle.HIGHEST_PROTOCOL)
                            _write_atomically(self.work_dir / finished / f"{k:04d}.pkl", data)
                        self._kept_bytes += len(data)
                    if finished == group:
                        report(len(done[group]), runs)
                yield group, [done[group][k] for k in range(runs)]
        finally:
            completed.close()

    def submit(self, task: Callable[..., T], *args: Any) -> Callable[[], T]:
        """``task(*args)`` as one task that goes before the runs not yet started (e.g. a figure, drawn while the
        runs go on); returns the function that waits for its result.  In this process: ``task`` runs now."""
        if self.scheduler is None and self.workers == 1:
            result = task(*args)
            return lambda: result
        return self._connect().submit(task, *args, pure=False, priority=1).result

    def _kept(self, group: str, runs: int) -> dict[int, Any]:
        """The results of ``group`` kept in the working folder (which it creates), by run index."""
        if self.work_dir is None:
            return {}
        folder = self.work_dir / group
        folder.mkdir(parents=True, exist_ok=True)
        return {k: pickle.loads((folder / f"{k:04d}.pkl").read_bytes()) for k in range(runs)
                if (folder / f"{k:04d}.pkl").exists()}

    def _run(self, task: Callable[[Any, int], T], contexts: Mapping[str, Any],
             indices: Mapping[str, list[int]]) -> Iterator[tuple[str, int, T]]:
        """Yield ``(group, k, task(contexts[group], k))`` for each ``k`` of ``indices[group]``, in the order they
        complete (in this process: group by group, in order)."""
        if not any(indices.values()):
            return
        if self.scheduler is None and self.workers == 1:
            for group, ks in indices.items():
                for k in ks:
                    with self.timed("running the runs here"):
                        timed_result = _timed_call(task, contexts[group], k)
                    yield group, k, self._computed(*timed_result)
            return
        from distributed import as_completed

        with self.timed("waiting for the cluster"):
            client = self._connect()
        futures = {}
        with self.timed("submitting the runs"):
            for group, ks in indices.items():
                if ks:
                    shared = client.scatter(contexts[group], broadcast=True, hash=False)
                    # Higher priority first: the runs in submission order (Dask's own order favours none).
                    futures |= {client.submit(_timed_call, task, shared, k, pure=False,
                                              priority=-len(futures) - i): (group, k) for i, k in enumerate(ks)}
        try:  # each result is fetched as soon as its run ends, while this process does something else
            for future, timed_result in as_completed(futures, with_results=True):
                yield *futures[future], self._computed(*timed_result)
        finally:
            client.cancel(list(futures))

    def _computed(self, started: float, wall: float, cpu: float, result: T) -> T:
        """``result``, its run's start (``time.time()``) and compute time (``wall`` and ``cpu`` seconds) counted."""
        self._compute.append((started, wall, cpu))
        return result

    def _connect(self):
        """The Dask client (started by :meth:`__enter__`, or now)."""
        if self._starting is not None:
            return self._starting.result()
        return self._client if self._client is not None else self._start()

    def _start(self):
        """Connect to ``scheduler``, else start a LocalCluster of ``workers`` single-threaded processes."""
        start = time.perf_counter()
        try:
            return self._start_now()
        finally:  # on its own thread: not nested in the phases of the gfnav process's thread
            self._clock.add("cluster start (in the background)", time.perf_counter() - start)

    def _start_now(self):
        import logging

        from distributed import Client, LocalCluster

        if self.scheduler is not None:
            try:
                self._client = Client(self.scheduler)
            except (OSError, ValueError) as exc:
                raise InputError(f"cannot reach the Dask scheduler: {exc}", source=self.scheduler,
                                 where="--scheduler") from None
        else:
            import multiprocessing

            import dask

            # The workers' statistical profiler samples every thread's stack each 10 ms: measured, it slowed the
            # runs by a third on the 2-core machine.  Worker processes forked from a fork server (where the system
            # has one) start and stop faster than fresh interpreters ("spawn", Dask's default): measured on the
            # 2-core machine, a 2-worker cluster started in 1.8 s instead of 2.5 s and shut down in 0.06 s
            # instead of 0.9 s.  Dask's nannies start workers with MALLOC_TRIM_THRESHOLD_=65536 (to give memory
            # back to the system sooner); that fixes glibc's mmap threshold at 128 kB, so every larger numpy array
            # is mapped and zeroed afresh: measured, 48 500 page faults a campaign run instead of 7900 and 0.16 s
            # of system time instead of 0.04 s.  The workers keep the single-threaded BLAS, and their malloc keeps
            # what a run frees for the next (WORKER_MALLOC: 700 page faults a run in a worker's thread, 0.02 s of
            # system time).
            method = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
            environ = {name: value for name, value in dask.config.get("distributed.nanny.pre-spawn-environ").items()
                       if not name.startswith("MALLOC_")} | WORKER_MALLOC
            with dask.config.set({"distributed.worker.profile.enabled": False,
                                  "distributed.worker.multiprocessing-method": method,
                                  "distributed.nanny.pre-spawn-environ": environ}):
                self._cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                             silence_logs=logging.ERROR, dashboard_address=None,
                                             scheduler_kwargs=NO_FIXED_PORT)
            self._client = Client(self._cluster)
        return self._client


def _timed_call(task: Callable[[Any, int], T], context: Any, k: int) -> tuple[float, float, float, T]:
    """``(started, wall, cpu, task(context, k))``: a run, when it started (``time.time()``) and its compute time
    (wall and CPU seconds of its thread) where it runs (a Dask task)."""
    started, start, cpu = time.time(), time.perf_counter(), time.thread_time()
    result = task(context, k)
    return started, time.perf_counter() - start, time.thread_time() - cpu, result


class _PhaseClock:
    """Wall seconds by phase (:attr:`seconds`); a phase timed inside another is not counted in the outer one."""

    def __init__(self):
        self.seconds: dict[str, float] = {}
        self._inner: list[float] = []  # per open phase, the seconds of the phases timed inside it

    def add(self, phase: str, seconds: float) -> None:
        """Count ``seconds`` as ``phase``."""
        self.seconds[phase] = self.seconds.get(phase, 0.0) + seconds

    @contextlib.contextmanager
    def __call__(self, phase: str) -> Iterator[None]:
        """Count the wall time of the ``with`` block, less that of the phases timed inside it, as ``phase``."""
        start = time.perf_counter()
        self._inner.append(0.0)
        try:
            yield
        finally:
            elapsed, inner = time.perf_counter() - start, self._inner.pop()
            self.add(phase, elapsed - inner)
            if self._inner:
                self._inner[-1] += elapsed


def _write_atomically(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` under a temporary name and rename it: an interrupted write leaves no file."""
    part = path.with_name(f"{path.name}.part-{os.getpid()}")
    part.write_bytes(data)
    os.replace(part, path)


#: In this process, results not kept: what an experiment's ``run`` uses when it is called without a campaign.
IN_PROCESS = Campaign()
