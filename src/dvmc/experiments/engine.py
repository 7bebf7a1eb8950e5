"""The one way dvmc runs trials in parallel: Dask (``dask.distributed``).

``run_trials(fn, tasks, engine)`` calls ``fn(task)`` for every task and hands each result back as
it arrives. Where the trials run is the :class:`Engine`:

* ``jobs == 1`` and no scheduler: in this process, one after the other (no cluster to start; the
  results are the same, every trial being seeded);
* otherwise, without a scheduler: a :class:`distributed.LocalCluster` of ``jobs`` worker
  *processes* (one thread each, ``jobs = 0``: one per core) on loopback, started for the call
  and closed after it;
* ``scheduler = "tcp://HOST:PORT"``: an existing Dask scheduler, so that a campaign spreads over
  every machine whose ``dask worker tcp://HOST:PORT`` joined it (each needs dvmc installed, the
  same version). Nothing is started or stopped there.

``fn`` must be a module-level function (workers import it by name) and the tasks picklable.
A task that raises on a worker raises here (its original exception) unless ``on_error`` turns it
into a result; a worker process that dies (segfault, out of memory) ends its task with
``distributed.KilledWorker`` after Dask's retries, which ``on_error`` sees the same way.
"""

from __future__ import annotations

import logging
import os
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from dvmc.errors import ConfigError, check_int

log = logging.getLogger(__name__)

#: a scheduler address: tcp://HOST:PORT (tls:// with a configured security too)
_ADDRESS = re.compile(r"^(tcp|tls)://[A-Za-z0-9_.\-\[\]:]+:\d{1,5}$")
CONNECT_TIMEOUT_S = 10.0


@dataclass(frozen=True)
class Engine:
    """Where trials run: ``jobs`` local worker processes (0: one per core) or a scheduler."""

    jobs: int = 0
    scheduler: str | None = None
    progress: bool = True

    def __post_init__(self) -> None:
        check_int("--jobs", self.jobs, minimum=0)
        if self.jobs > 256:
            raise ConfigError("--jobs", self.jobs, "must be <= 256 worker processes")
        if self.scheduler is not None and not _ADDRESS.match(self.scheduler):
            raise ConfigError("--scheduler", self.scheduler, "must be an address "
                              "tcp://HOST:PORT of a running Dask scheduler")

    @property
    def n_jobs(self) -> int:
        return self.jobs if self.jobs > 0 else (os.cpu_count() or 1)

    @property
    def in_process(self) -> bool:
        return self.scheduler is None and self.n_jobs == 1

    def describe(self) -> str:
        if self.scheduler:
            return f"Dask scheduler {self.scheduler}"
        if self.in_process:
            return "this process"
        return f"a local Dask cluster of {self.n_jobs} worker processes"


def _client(engine: Engine, n_tasks: int):
    """A connected :class:`distributed.Client` and the cluster it owns (None for a scheduler)."""
    from distributed import Client, LocalCluster

    # Dask logs every connection at INFO; dvmc shows them only with ``dvmc -v``
    quiet = logging.INFO if logging.getLogger("dvmc").isEnabledFor(logging.INFO) \
        else logging.WARNING
    logging.getLogger("distributed").setLevel(quiet)
    if engine.scheduler:
        try:
            return Client(engine.scheduler, timeout=f"{CONNECT_TIMEOUT_S}s"), None
        except (OSError, TimeoutError) as exc:
            raise ConfigError("--scheduler", engine.scheduler,
                              f"cannot be reached within {CONNECT_TIMEOUT_S:.0f} s "
                              f"({type(exc).__name__})") from exc
    cluster = LocalCluster(
        n_workers=max(1, min(engine.n_jobs, n_tasks)), threads_per_worker=1, processes=True,
        host="127.0.0.1", scheduler_port=0, dashboard_address="127.0.0.1:0",
        silence_logs=quiet,
    )
    return Client(cluster), cluster


def run_trials(
    fn: Callable[[Any], Any],
    tasks: Sequence[Any],
    engine: Engine,
    desc: str = "trials",
    *,
    on_result: Callable[[int, Any], None] | None = None,
    on_error: Callable[[int, BaseException], Any] | None = None,
    bar: Any = None,
) -> list[Any]:
    """Run ``fn(task)`` for every task on ``engine``; return the results in the order of ``tasks``.

    ``on_result(i, result)`` is called in this process as each result arrives (in completion
    order), e.g. to append a row to a table; ``on_error(i, exc)`` turns a failed task into a
    result (without it the first failure is raised). ``bar``: a tqdm bar to advance (default: a
    new one, shown if ``engine.progress``).
    """
    from tqdm import tqdm

    results: list[Any] = [None] * len(tasks)
    own_bar = bar is None
    if own_bar:
        bar = tqdm(total=len(tasks), desc=desc, unit="trial", disable=not engine.progress)

    def done(i: int, value: Any) -> None:
        results[i] = value
        if on_result is not None:
            on_result(i, value)
        bar.update()

    def failed(i: int, exc: BaseException) -> None:
        if on_error is None:
            raise exc
        done(i, on_error(i, exc))

    try:
        if not tasks:
            return results
        if engine.in_process:
            for i, t in enumerate(tasks):
                try:
                    value = fn(t)
                except Exception as exc:  # noqa: BLE001 - handed to on_error
                    failed(i, exc)
                else:
                    done(i, value)
            return results
        from distributed import as_completed

        client, cluster = _client(engine, len(tasks))
        try:
            log.info("running %d %s on %s (%s)", len(tasks), desc, engine.describe(),
                     client.dashboard_link if cluster is None else "loopback")
            futures = [client.submit(fn, t, pure=False) for t in tasks]
            index = {f.key: i for i, f in enumerate(futures)}
            for fut in as_completed(futures):
                i = index[fut.key]
                if fut.status == "finished":
                    done(i, fut.result())
                else:
                    failed(i, fut.exception())
                fut.release()
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
        return results
    finally:
        if own_bar:
            bar.close()


__all__ = ["Engine", "run_trials"]
