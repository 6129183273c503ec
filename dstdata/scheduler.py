"""Running one task per shard on a Dask cluster (``--scheduler local[:N] | tcp://HOST:PORT``).

Every command that writes a domain or layer by whole shards can hand its shards to Dask:
the driver (the process running the command) plans, takes the write lease, submits one task
per shard with :func:`map_tasks`, and commits once every task is done.  Each task opens the
store by URL on its worker and writes its shard whole (arrays, then the table fragment
through a temporary name), so a task that Dask runs twice — its worker died mid-task —
writes the same bytes again.  A killed driver leaves the committed shards: rerunning the
command resumes (see ``docs/scale-out.md``).

``distributed`` is an optional dependency (the ``dask`` extra: ``pip install 'dst[dask]'``);
without it a ``--scheduler`` fails with a :class:`~dstdata.errors.MissingExtraError` naming the
extra, and every command still runs in-process.

How a command plugs in::

    from dstdata.scheduler import map_tasks

    tasks = [(store.url, name, shard, ...) for shard in writer.pending_shards()]
    for i, result in map_tasks(args.scheduler, write_one_shard, tasks,
                               progress=bar, count=lambda r: r):
        ...  # results arrive as tasks complete; i is the task's index in ``tasks``

``write_one_shard`` must be a module-level function (pickled by reference) taking one task
and writing without taking the lease (the driver holds it).
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import re
import signal
import uuid
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, TypeVar

from dstdata.errors import MissingExtraError, SchedulerError, UsageError

__all__ = ["SchedulerSpec", "connect", "map_tasks", "parse_scheduler", "process_pool", "resolve"]

log = logging.getLogger(__name__)

T = TypeVar("T")
R = TypeVar("R")

_LOCAL = re.compile(r"^local(?::(\d+))?$")
_REMOTE = re.compile(r"^(tcp|tls)://[^\s/:]+(:\d+)?/?$")


@dataclass(frozen=True)
class SchedulerSpec:
    """``local`` with ``workers`` processes (a ``LocalCluster`` started and stopped by the
    command), or ``address`` of a running scheduler (``tcp://host:8786``)."""

    text: str
    workers: int | None = None
    address: str | None = None

    @property
    def is_local(self) -> bool:
        return self.address is None


def parse_scheduler(text: str) -> SchedulerSpec:
    """Parse the ``--scheduler`` flag.

    >>> parse_scheduler("local:3").workers
    3
    >>> parse_scheduler("tcp://10.0.0.5:8786").address
    'tcp://10.0.0.5:8786'
    """
    text = text.strip()
    m = _LOCAL.match(text)
    if m:
        n = int(m.group(1)) if m.group(1) else max(1, os.cpu_count() or 1)
        if n < 1:
            raise UsageError(f"--scheduler {text!r}: local:N needs N ≥ 1 worker processes")
        return SchedulerSpec(text, workers=n)
    if _REMOTE.match(text):
        return SchedulerSpec(text, address=text.rstrip("/"))
    raise UsageError(
        f"--scheduler {text!r}: expected 'local', 'local:N' (N worker processes on this "
        "machine) or the address of a Dask scheduler such as 'tcp://HOST:8786'"
    )


def process_pool(workers: int, initializer: Callable[..., None] | None = None,
                 initargs: tuple[Any, ...] = ()) -> Any:
    """A ``spawn`` :class:`multiprocessing.pool.Pool` of ``workers`` processes on this host
    (``--workers``) whose processes ignore Ctrl-C: a terminal's Ctrl-C (SIGINT) reaches the
    whole process group, and only the parent, which holds the write lease and commits, stops
    (terminating the pool when it unwinds), so the workers print nothing and the store keeps
    what was committed.  ``initializer(*initargs)`` then runs in each worker."""
    return mp.get_context("spawn").Pool(workers, _worker_init, (initializer, initargs))


def _worker_init(initializer: Callable[..., None] | None, initargs: tuple[Any, ...]) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if initializer is not None:
        initializer(*initargs)


def resolve(scheduler: str | SchedulerSpec | Any) -> SchedulerSpec | Any:
    """``scheduler`` checked before any work starts: a string parsed
    (:class:`UsageError` when malformed), and Dask distributed importable
    (:class:`MissingExtraError` naming the ``dask`` extra otherwise).  A ``Client`` is
    returned as it is."""
    _distributed()
    return parse_scheduler(scheduler) if isinstance(scheduler, str) else scheduler


def _distributed() -> Any:
    try:
        import distributed
    except ImportError:
        raise MissingExtraError("--scheduler (one Dask task per shard; or run without it)",
                                module="distributed", extra="dask") from None
    return distributed


@contextmanager
def connect(scheduler: str | SchedulerSpec | Any) -> Iterator[Any]:
    """A ``distributed.Client`` for ``scheduler`` for the duration of the block: a string
    or :class:`SchedulerSpec` (``local:N`` starts a ``LocalCluster`` of N single-threaded
    worker processes and stops it afterwards), or a ``Client`` the caller owns (used as
    it is)."""
    distributed = _distributed()
    if isinstance(scheduler, distributed.Client):
        yield scheduler
        return
    spec = scheduler if isinstance(scheduler, SchedulerSpec) else parse_scheduler(scheduler)
    if spec.is_local:
        # Dask's own INFO lines (cluster start and close) only with -v
        quiet = max(logging.WARNING, logging.getLogger().getEffectiveLevel())
        logging.getLogger("distributed").setLevel(quiet)
        cluster = distributed.LocalCluster(
            n_workers=spec.workers, threads_per_worker=1, processes=True,
            dashboard_address=None, silence_logs=quiet,
        )
        try:
            client = distributed.Client(cluster)
            try:
                yield client
            finally:
                client.close()
        finally:
            cluster.close()
        return
    try:
        client = distributed.Client(spec.address)  # timeout: distributed.comm.timeouts.connect
    except (OSError, TimeoutError) as e:
        raise SchedulerError(
            f"--scheduler {spec.text}: cannot reach the Dask scheduler ({type(e).__name__}: "
            f"{e}); start one with `dask scheduler` and workers with `dask worker "
            f"{spec.address}`, or use --scheduler local:N"
        ) from None
    try:
        yield client
    finally:
        client.close()


def map_tasks(
    scheduler: str | SchedulerSpec | Any,
    fn: Callable[[T], R],
    tasks: Sequence[T],
    *,
    progress: Callable[[int], None] | None = None,
    count: Callable[[R], int] | None = None,
    name: str = "dst-shard",
) -> Iterator[tuple[int, R]]:
    """Run ``fn(task)`` for each of ``tasks``, one Dask task each, and yield ``(index in
    tasks, result)`` as tasks complete (in completion order).

    ``progress(count(result))`` is called for each completed task (``count`` defaults to 1):
    the progress bar follows the task stream.  A task that raises stops the run: the
    remaining tasks are cancelled and the error is re-raised here (a worker that *dies* is
    not an error — Dask reruns its task elsewhere).  Leaving the loop early cancels what is
    still pending.
    """
    if not tasks:
        return
    distributed = _distributed()
    with connect(scheduler) as client:
        run = uuid.uuid4().hex[:8]  # task keys unique to this call: dashboard-readable
        futures = [
            client.submit(fn, task, key=f"{name}-{run}-{i:06d}", pure=False)
            for i, task in enumerate(tasks)
        ]
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            for future in distributed.as_completed(futures):
                result = future.result()  # re-raises the task's own exception
                if progress is not None:
                    progress(1 if count is None else count(result))
                yield index[future.key], result
        finally:
            pending = [f for f in futures if not f.done()]
            if pending:
                client.cancel(pending)
