"""Monte Carlo campaigns as Dask tasks: one run is one task with its own random stream, and each run's result is
kept as it completes, so that an interrupted campaign resumes where it stopped.

Run ``k`` of a campaign draws from :func:`run_rng` ``(seed, k)``, the child ``k`` of ``SeedSequence(seed)``
(``SeedSequence(seed).spawn(k + 1)[k]``): its numbers depend on the seed and ``k`` only, never on the number of
workers, the order in which runs end, nor the campaign's size.  The runs' results are gathered in the order of
``k``, so a campaign's summary is bit-equal whatever the workers.

``workers = 1`` runs the tasks in this process without Dask; more start a ``dask.distributed.LocalCluster`` of that
many single-threaded worker processes for the whole campaign; ``scheduler`` (an address such as
``tcp://host:8786``) uses an existing cluster, whose workers must have gfnav installed.  With a ``work_dir`` each
result is written, as it completes, to ``work_dir/<group>/<k>.pkl`` (pickle, written under a temporary name and
renamed); a run whose file exists is read back instead of run again.
"""

from __future__ import annotations

import os
import pickle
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

    def size(self, default: int) -> int:
        """The number of runs: ``runs`` if given, else the experiment's ``default``."""
        return default if self.runs is None else self.runs

    def __enter__(self) -> Campaign:
        """Start the cluster (if the campaign uses one) in the background: it comes up while the experiment
        prepares its runs."""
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
                    finished, k, result = next(completed)
                    done[finished][k] = result
                    if self.work_dir is not None:
                        _write_atomically(self.work_dir / finished / f"{k:04d}.pkl",
                                          pickle.dumps(result, protocol=pickle.HIGHEST_PROTOCOL))
                    if finished == group:
                        report(len(done[group]), runs)
                yield group, [done[group][k] for k in range(runs)]
        finally:
            completed.close()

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
                    yield group, k, task(contexts[group], k)
            return
        from distributed import as_completed

        client = self._connect()
        futures = {}
        for group, ks in indices.items():
            if ks:
                shared = client.scatter(contexts[group], broadcast=True, hash=False)
                # Higher priority first: the runs in submission order (Dask's own order favours none).
                futures |= {client.submit(task, shared, k, pure=False, priority=-len(futures) - i): (group, k)
                            for i, k in enumerate(ks)}
        try:
            for future in as_completed(futures):
                yield *futures[future], future.result()
        finally:
            client.cancel(list(futures))

    def _connect(self):
        """The Dask client (started by :meth:`__enter__`, or now)."""
        if self._starting is not None:
            return self._starting.result()
        return self._client if self._client is not None else self._start()

    def _start(self):
        """Connect to ``scheduler``, else start a LocalCluster of ``workers`` single-threaded processes."""
        import logging

        from distributed import Client, LocalCluster

        if self.scheduler is not None:
            try:
                self._client = Client(self.scheduler)
            except (OSError, ValueError) as exc:
                raise InputError(f"cannot reach the Dask scheduler: {exc}", source=self.scheduler,
                                 where="--scheduler") from None
        else:
            import dask

            # The workers' statistical profiler samples every thread's stack each 10 ms: measured, it slowed the
            # runs by a third on the 2-core machine.
            with dask.config.set({"distributed.worker.profile.enabled": False}):
                self._cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                             silence_logs=logging.ERROR, dashboard_address=None,
                                             scheduler_kwargs=NO_FIXED_PORT)
            self._client = Client(self._cluster)
        return self._client


def _write_atomically(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` under a temporary name and rename it: an interrupted write leaves no file."""
    part = path.with_name(f"{path.name}.part-{os.getpid()}")
    part.write_bytes(data)
    os.replace(part, path)


#: In this process, results not kept: what an experiment's ``run`` uses when it is called without a campaign.
IN_PROCESS = Campaign()
