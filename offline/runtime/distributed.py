"""Where the offline build's independent jobs run: a Dask cluster or local worker processes.

The build's jobs that do not depend on each other — per width and bit depth the
SMF fine-tuning (paper §3.1.2), the baseline's training, per width the NSGA-II search
(paper §3.3.1, MLP-based parallelism) and the exact front's parts — run on a Dask
distributed cluster when ``--scheduler ADDR`` is given (``Client(ADDR)``), on a
``LocalCluster`` of worker processes on this machine otherwise, and in this process with
one worker. One code path either way: ``Jobs.submit`` and ``Jobs.gather``; ``open_jobs``
makes the choice from ``--scheduler`` and ``--workers`` (docs/deploy-dask.md).

What a lost worker costs: the scheduler gives a task whose worker died to another worker
(``distributed.scheduler.allowed-failures``, 3 by default), and ``retries`` on every
submit re-runs a task that raised; each job is resumable by itself (its own checkpoint,
the shared profiling memo), so a retried job continues where the lost one stopped and gives
the same result. Workers only compute: they write checkpoints and the memo in the scene's
work folder (which must therefore be the same path on every worker: a shared file system
for a multi-machine cluster, docs/deploy-dask.md), and return their results to the build,
which alone writes the store and publishes the catalog, atomically.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import multiprocessing
import re
import threading
import uuid
from collections.abc import Callable, Iterator, Sequence
from types import TracebackType
from typing import Any

from nerfhub.errors import InputError

#: up to this many CPUs the default (``--workers 0``) is this process: a training's or a
#: profile's threads already fill one or two cores, and each worker process imports JAX and
#: compiles its own steps (the comparison: docs/deploy-dask.md)
IN_PROCESS_UP_TO_CPUS = 2
#: the default LocalCluster's size cap (a build has at most widths × bits + 1 jobs at once)
MAX_LOCAL_WORKERS = 16
#: re-runs of a job that raised (a lost worker is rescheduled by the scheduler anyway)
RETRIES = 2
#: seconds to reach a scheduler before the address is reported unreachable
CONNECT_TIMEOUT_S = 10.0

_ADDRESS = re.compile(
    r"^(?:(?P<scheme>tcp|tls)://)?(?P<host>\[[0-9a-fA-F:.]+\]|[^:/\s\[\]]+):(?P<port>\d{1,5})$"
)

Event = tuple[Any, ...]


def check_address(address: str) -> str:
    """The scheduler address in Dask's form (``tcp://host:port``); ``host:port`` gets tcp.

    Raises ``InputError`` naming the address when it is not ``[tcp|tls://]host:port``.
    """
    m = _ADDRESS.match(address.strip())
    if m is None or not 0 < int(m["port"]) < 65536:
        raise InputError(
            f"--scheduler {address!r}: not a Dask scheduler address (expected "
            "tcp://HOST:PORT, as `dask scheduler` prints)"
        )
    return f"{m['scheme'] or 'tcp'}://{m['host']}:{int(m['port'])}"


def in_process_default(cpus: int | None = None) -> bool:
    """Whether ``--workers 0`` means this process on a machine of ``cpus`` (default: this
    one's) CPUs."""
    return (multiprocessing.cpu_count() if cpus is None else cpus) <= IN_PROCESS_UP_TO_CPUS


@contextlib.contextmanager
def open_jobs(scheduler: str | None, workers: int) -> Iterator[Jobs | None]:
    """Where a build's independent jobs run, open for the ``with`` block: ``scheduler``'s
    cluster, else a LocalCluster of ``workers`` processes (0: one per CPU, at most
    ``MAX_LOCAL_WORKERS``; this process on up to ``IN_PROCESS_UP_TO_CPUS`` CPUs), else
    None (this process) with ``workers`` 1. Open it before writing anything, so that a bad
    address leaves the store untouched."""
    if scheduler is not None:
        check_address(scheduler)
        jobs = Jobs.open(scheduler)
    elif workers == 1 or (workers == 0 and in_process_default()):
        yield None
        return
    else:
        jobs = Jobs.open(None, workers or min(multiprocessing.cpu_count(), MAX_LOCAL_WORKERS))
    with jobs:
        yield jobs


class Jobs:
    """The cluster a build's jobs run on, and the progress events its jobs send back.

    ``Jobs.open(scheduler, workers)``: ``Client(scheduler)`` when given, else a
    ``LocalCluster`` of ``workers`` single-threaded worker processes (0: one per CPU).
    A job reports progress with ``report(event)`` (``nerfhub.offline.runtime.distributed``); the
    build sees the events in ``gather``'s ``on_event``.
    """

    def __init__(self, client: Any, cluster: Any = None, address: str = "local") -> None:
        self.client = client
        self.cluster = cluster
        self.address = address
        self.topic = f"nerfhub-progress-{uuid.uuid4().hex[:12]}"
        self._events: collections.deque[Event] = collections.deque()
        self._lock = threading.Lock()
        client.subscribe_topic(self.topic, self._on_topic)

    @classmethod
    def open(cls, scheduler: str | None = None, workers: int = 0) -> Jobs:
        from distributed import Client

        if scheduler is not None:
            address = check_address(scheduler)
            try:
                client = Client(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
            except (OSError, TimeoutError) as exc:
                raise InputError(
                    f"--scheduler {scheduler}: cannot reach a Dask scheduler at {address} "
                    f"({type(exc).__name__}: {exc}); start one with `dask scheduler`"
                ) from None
            return cls(client, None, address)
        from distributed import LocalCluster

        n = workers or multiprocessing.cpu_count()
        cluster = LocalCluster(
            n_workers=n,
            threads_per_worker=1,  # XLA and numba use every core of a worker themselves
            processes=True,
            # a free port: None means 8787, which a second build on the machine would find
            # taken (a warning, an error under pytest's -W error)
            dashboard_address="127.0.0.1:0",
            memory_limit=0,  # the OS decides; the nanny must not kill a training job
            silence_logs=logging.ERROR,
        )
        return cls(Client(cluster, set_as_default=False), cluster, "local")

    @property
    def n_workers(self) -> int:
        return len(self.client.scheduler_info(n_workers=-1)["workers"])

    def share(self, value: Any) -> Any:
        """``value`` sent to the cluster once, as a future every job can take as argument.

        Not ``scatter``: scattered data lives only on the workers that hold it and is lost
        with them, failing every job that needs it. A task returning ``value`` is kept in
        the scheduler's graph (one copy), so a lost result is recomputed elsewhere.
        """
        import dask

        with dask.config.set({"distributed.admin.large-graph-warning-threshold": "16GB"}):
            return self.client.submit(_identity, value, key=f"input-{uuid.uuid4().hex}", pure=False)

    def submit(self, fn: Callable[..., Any], *args: Any, key: str) -> Any:
        """Run ``fn(*args, topic)`` on a worker (the topic lets it ``report``)."""
        return self.client.submit(
            fn, *args, self.topic, key=f"{key}-{uuid.uuid4().hex[:8]}", retries=RETRIES, pure=False
        )

    def gather(
        self, futures: dict[Any, Any], on_event: Callable[[Event], None] | None = None
    ) -> Iterator[tuple[Any, Any]]:
        """``(tag, result)`` of ``futures`` (``{future: tag}``) as they finish; the jobs'
        progress events go to ``on_event`` meanwhile. A job that failed for good raises."""
        from distributed import as_completed

        pending = as_completed(list(futures), loop=self.client.loop)
        while not pending.is_empty():
            self._drain(on_event)
            batch = pending.next_batch(block=False)
            if not batch:
                threading.Event().wait(0.05)
            for fut in batch:
                yield futures[fut], fut.result()
        self._drain(on_event)

    def _on_topic(self, event: tuple[float, Any]) -> None:
        with self._lock:
            self._events.append(tuple(event[1]))

    def _drain(self, on_event: Callable[[Event], None] | None) -> None:
        while True:
            with self._lock:
                if not self._events:
                    return
                ev = self._events.popleft()
            if on_event is not None:
                on_event(ev)

    def close(self) -> None:
        try:
            self.client.unsubscribe_topic(self.topic)
        finally:
            self.client.close()
            if self.cluster is not None:
                self.cluster.close()

    def __enter__(self) -> Jobs:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _identity(value: Any) -> Any:
    return value


def report(topic: str | None, event: Sequence[Any]) -> None:
    """Send a progress event from inside a job (a no-op outside a Dask worker)."""
    if topic is None:
        return
    from distributed import get_worker

    try:
        worker = get_worker()
    except ValueError:
        return
    worker.log_event(topic, list(event))
