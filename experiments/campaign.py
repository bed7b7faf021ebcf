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
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from gfnav.progress import Progress

__all__ = ["IN_PROCESS", "Campaign", "all_cores", "run_rng"]

T = TypeVar("T")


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

    def size(self, default: int) -> int:
        """The number of runs: ``runs`` if given, else the experiment's ``default``."""
        return default if self.runs is None else self.runs

    def __enter__(self) -> Campaign:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Shut down the client and the cluster this campaign started (if any)."""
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
        folder = None if self.work_dir is None else self.work_dir / group
        results: dict[int, T] = {}
        if folder is not None:
            folder.mkdir(parents=True, exist_ok=True)
            for k in range(runs):
                if (folder / f"{k:04d}.pkl").exists():
                    results[k] = pickle.loads((folder / f"{k:04d}.pkl").read_bytes())
        report = Progress(f"{label} ({len(results)} kept from an interrupted campaign)" if results else label)
        missing = [k for k in range(runs) if k not in results]
        for k, result in self._run(task, context, missing):
            results[k] = result
            if folder is not None:
                _write_atomically(folder / f"{k:04d}.pkl", pickle.dumps(result, protocol=pickle.HIGHEST_PROTOCOL))
            report(len(results), runs)
        return [results[k] for k in range(runs)]

    def _run(self, task: Callable[[Any, int], T], context: Any, indices: list[int]):
        """Yield ``(k, task(context, k))`` for each of ``indices``, in the order they complete."""
        if not indices:
            return
        if self.scheduler is None and self.workers == 1:
            for k in indices:
                yield k, task(context, k)
            return
        from distributed import as_completed

        client = self._connect()
        shared = client.scatter(context, broadcast=True, hash=False)
        futures = {client.submit(task, shared, k, pure=False): k for k in indices}
        try:
            for future in as_completed(futures):
                yield futures[future], future.result()
        finally:
            client.cancel(list(futures))

    def _connect(self):
        """The Dask client: to ``scheduler``, else to a LocalCluster of ``workers`` processes started once."""
        if self._client is None:
            import logging

            from distributed import Client, LocalCluster

            if self.scheduler is not None:
                self._client = Client(self.scheduler)
            else:
                self._cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                             dashboard_address=None, silence_logs=logging.ERROR)
                self._client = Client(self._cluster)
        return self._client


def _write_atomically(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` under a temporary name and rename it: an interrupted write leaves no file."""
    part = path.with_name(f"{path.name}.part-{os.getpid()}")
    part.write_bytes(data)
    os.replace(part, path)


#: In this process, results not kept: what an experiment's ``run`` uses when it is called without a campaign.
IN_PROCESS = Campaign()
