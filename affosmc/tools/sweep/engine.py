"""The Dask side of sweeps and tuning: a client, the numba warm-up per worker, batches of runs.

By default an embedded ``LocalCluster`` runs one single-threaded worker process per core,
bound to 127.0.0.1, dashboards off. ``--scheduler tcp://HOST:8786`` (or the environment's
``DASK_SCHEDULER_ADDRESS``) uses an existing cluster instead; its workers need this package
installed. Every worker compiles or loads the numba kernels once, when it joins (a worker
plugin), never per task.

A task is a batch of runs (``runs.compute_batch``). A task that raises is retried once; a
worker that dies mid-task has its task rescheduled by the scheduler (the embedded cluster
allows one such death per task). A batch that fails for good is handed to the caller's
``on_failure`` with what happened to it, its attempts counted (``how_failed``: "twice", "once
(result lost after 132 s)"), which reports it: nothing is dropped silently. The embedded cluster hands a
worker one task at a time (``worker-saturation: 1.0``): Dask counts a worker's death against
every task the worker holds, so with a queued task behind the one that killed it, an innocent
batch in the queue of two dying workers would be failed too (seen in tests/test_sweep.py).

Ctrl-C is the command's: the terminal sends SIGINT to the whole process group, and the embedded
cluster's worker processes ignore it (forked by a fork server of the cluster's own, started with SIGINT
ignored and stopped when the cluster closes: nothing is left running in-process). While a
client is open a Ctrl-C silences Dask's logging at once and raises KeyboardInterrupt (held back while
the cluster starts or closes); the workers are terminated and the cluster closed, so the command
prints one line of its own.

Fetching a finished task's result is bounded (``result_timeout_s``): 120 s, plus the batch's
simulated time at 20 simulated seconds a second (a batch computes at ~1000; a default batch of
240 simulated seconds gets 132 s). The fetch is milliseconds, or the recompute of one batch when
the worker that held the result died; a worker that died or hangs holding a finished result,
with no recompute scheduled, once kept a sweep waiting for good. Past the bound the batch is a
failed one (``ResultLostError``), handed to ``on_failure`` like any other.

A batch running is bounded the same way (``Batches``): once a second the client looks at the
scheduler's processing lists (the tasks each worker has), and a batch is timed from the first look
that finds it on a worker: on the embedded cluster a worker has one task at a time, so that is when
it starts running (the worker itself cannot be asked: a frozen one does not answer); an external
scheduler with ``worker-saturation`` above 1 may hand a worker the next task while one runs, which
then waits that long besides, a fraction of a second against the bound. Still on the same worker past
the bound (its worker frozen or hung mid-task; Dask gives up on such a worker only when its
heartbeats have been missing for ``worker-ttl``, 5 min), the batch is cancelled and run once more,
on another worker if there is one, as a task that raises is; hung again it fails
(``BatchHungError``). Until Dask gives up on a frozen worker, each batch the scheduler hands it goes
the same way.
"""

from __future__ import annotations

import asyncio
import gc
import hashlib
import logging
import os
import pathlib
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import CancelledError
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from typing import Any

import dask
from distributed import Client, KilledWorker, LocalCluster, WorkerPlugin, as_completed
from distributed.comm.addressing import get_address_host_port

from .runs import RunSpec, compute_batch, warm_up

LOG = logging.getLogger(__name__)

SCHEDULER_ENV = "DASK_SCHEDULER_ADDRESS"
TARGET_TASK_SIM_S = 240.0  # simulated seconds per task (~0.2 s of compute): Dask's ~ms overhead stays small
MAX_BATCH = 64
RESULT_WAIT_FLOOR_S = 120.0  # s: a replacement worker starting and loading its kernels on a loaded machine
RESULT_WAIT_SIM_SPEED = 20.0  # simulated s per wall s a recompute is allowed at the slowest (~1000 nominal)
RUN_LOOK_S = 1.0  # s between two looks at the batches each worker has (the running bound's resolution)


class WarmNumba(WorkerPlugin):
    """Loads (or compiles into the cache) every kernel of a batch once, when a worker starts."""

    name = "affosmc-warm-numba"

    def setup(self, worker: Any) -> None:
        warm_up()


class IgnoreInterrupt(WorkerPlugin):
    """An embedded worker process ignores SIGINT: a Ctrl-C at the terminal reaches the whole process
    group, and the command, not each worker, handles it (closing the cluster)."""

    name = "affosmc-ignore-interrupt"

    def setup(self, worker: Any) -> None:
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextmanager
def _sigint_ignored() -> Iterator[None]:
    """SIGINT ignored in this process for the block (in the main thread; elsewhere Python cannot)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _silence_dask() -> None:
    """No more log lines in this process (Dask's configuration gives some of its and tornado's loggers
    levels of their own): after a Ctrl-C the command ends, and the races of a shutdown mid-task (a
    cancelled ``sync`` call, a worker folder removed twice, an unread error collected later) are none of
    the user's business. The command's own last line is a print."""
    logging.disable(logging.CRITICAL)


class _Interrupts:
    """The SIGINT handler while a client is open (main thread only): Dask is silenced at once, before any
    of its threads can log the interrupted call; the KeyboardInterrupt is raised unless ``defer`` (the
    cluster starting, or closing), when it is only noted in ``caught``."""

    def __init__(self) -> None:
        self.caught = False
        self.defer = False
        self._previous: Any = None
        self._installed = False

    def _handler(self, signum: int, frame: Any) -> None:
        self.caught = True
        _silence_dask()
        if not self.defer:
            raise KeyboardInterrupt

    def __enter__(self) -> _Interrupts:
        global _ACTIVE
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handler)
            self._installed = True
            _ACTIVE = self
        return self

    def __exit__(self, *exc: object) -> None:
        global _ACTIVE
        if self._installed:
            signal.signal(signal.SIGINT, self._previous)
            _ACTIVE = None


_ACTIVE: _Interrupts | None = None  # the handler of the open client


@contextmanager
def interrupts_held() -> Iterator[None]:
    """A Ctrl-C during the block is raised at its end (a few storage writes that belong together: a
    trial asked and named, a trial told); outside a client's lifetime, nothing changes."""
    active = _ACTIVE
    if active is None or active.defer:
        yield
        return
    active.defer = True
    try:
        yield
    finally:
        active.defer = False
    if active.caught:
        raise KeyboardInterrupt


@contextmanager
def _deaf_forkserver() -> Iterator[None]:
    """A fork server of the command's own, started while SIGINT is ignored, for the block: it keeps the
    ignored SIGINT it started with and hands it to every worker process it forks (restarted ones too) from
    their first instruction, so the terminal's Ctrl-C (sent to the whole process group) reaches only the
    command. SIGINT is ignored here for the few milliseconds of starting one process.

    multiprocessing keeps one fork server per process. One that runs already (a notebook's, started with
    whatever SIGINT handling that process had) is set aside for the block, untouched, and in use again
    after it; the command's own is stopped at the end of the block (the block closes the cluster first),
    so that a command run in-process (``cli.main``) leaves no process behind."""
    from multiprocessing import forkserver

    from distributed.utils import get_mp_context

    get_mp_context()  # sets Dask's fork server preload (distributed) before the server starts
    server: Any = forkserver._forkserver  # the process's fork server (multiprocessing keeps one)
    with server._lock:
        before = {k: v for k, v in vars(server).items() if k.startswith("_forkserver_")}  # pid, pipe, address
        for k in before:
            setattr(server, k, None)
    try:
        with _sigint_ignored():
            forkserver.ensure_running()
        yield
    finally:
        with server._lock:
            _stop_forkserver(server)
            vars(server).update(before)


def _stop_forkserver(server: Any, timeout_s: float = 10.0) -> None:
    """Stop the fork server ``server`` started (if any), as multiprocessing's own ``_stop`` does, without
    waiting forever: it ends once this process and every process it forked have closed their end of its
    "alive" pipe. A forked process still running after ``timeout_s`` (the cluster closes its workers
    first) is killed, and so is the server."""
    from multiprocessing import util

    pid = server._forkserver_pid
    if pid is None:
        return
    os.close(server._forkserver_alive_fd)
    deadline = time.monotonic() + timeout_s
    try:
        while os.waitpid(pid, os.WNOHANG)[0] == 0:
            if time.monotonic() > deadline:
                for child in _children_of(pid):
                    with suppress(ProcessLookupError):
                        os.kill(child, signal.SIGKILL)
                with suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
                break
            time.sleep(0.005)
    except ChildProcessError:  # reaped elsewhere: gone
        pass
    address = server._forkserver_address
    if address and not util.is_abstract_socket_namespace(address):
        with suppress(OSError):
            os.unlink(address)
    for k in [k for k in vars(server) if k.startswith("_forkserver_")]:
        setattr(server, k, None)


def _children_of(pid: int) -> list[int]:
    """The child processes of ``pid`` (Linux's /proc; elsewhere none known)."""
    try:
        tasks = list(pathlib.Path(f"/proc/{pid}/task").iterdir())
        return [int(c) for task in tasks for c in (task / "children").read_text().split()]
    except (OSError, ValueError):
        return []


@dataclass
class ClusterInfo:
    address: str
    workers: int
    embedded: bool

    def describe(self) -> str:
        kind = "embedded LocalCluster" if self.embedded else "scheduler"
        return f"{kind} {self.address}, {self.workers} worker{'s' if self.workers != 1 else ''}"


def scheduler_address(option: str | None) -> str | None:
    """The scheduler to use: the option, else ``DASK_SCHEDULER_ADDRESS``, else None (embedded)."""
    return option or os.environ.get(SCHEDULER_ENV) or None


class SchedulerUnavailableError(Exception):
    """The ``--scheduler`` (or ``DASK_SCHEDULER_ADDRESS``) cannot be reached or is not an address."""


@contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None) -> Iterator[tuple[Client, ClusterInfo]]:
    """A connected client (warm-up plugin registered) and a description of its cluster."""
    address = scheduler_address(scheduler)
    if address:
        try:
            # Checked before any Client exists: a Client that fails in its constructor is left
            # half-built, and its finaliser can block a later client's IO loop from starting.
            get_address_host_port(address)
            client = Client(address, timeout="30s")
        except (OSError, ValueError, TimeoutError) as exc:  # no scheduler there, or not an address
            raise SchedulerUnavailableError(f"{address}: {exc}") from exc
        with _Interrupts() as interrupts:
            try:
                client.register_plugin(WarmNumba())
                n = len(client.scheduler_info(n_workers=-1).get("workers", {}))
                yield client, ClusterInfo(address, n, embedded=False)
            finally:
                interrupts.defer = True  # a second Ctrl-C does not cut the close short
                client.close()
        return
    n = workers or os.cpu_count() or 1
    with dask.config.set({"distributed.scheduler.allowed-failures": 1,
                          "distributed.scheduler.worker-saturation": 1.0,
                          # the workers, restarted ones too, are forked by a fork server that ignores SIGINT
                          "distributed.worker.multiprocessing-method": "forkserver"}), _Interrupts() as interrupts:
        interrupts.defer = True  # a Ctrl-C while the cluster starts waits until it can be closed
        with _deaf_forkserver():  # stopped once the cluster is closed
            # A Client that failed to connect earlier in this process (a bad --scheduler) closes itself when
            # it is collected; collected while LocalCluster starts its event loop, it waits on that loop's
            # lock, which this thread holds: a deadlock. Collect it now.
            gc.collect()
            # No dashboards; the scheduler's plain HTTP routes (health, metrics) on a free loopback port.
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                   dashboard_address=None, worker_dashboard_address=None,
                                   scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"},
                                   silence_logs=logging.ERROR)
            client = Client(cluster)
            try:
                interrupts.defer = False
                if interrupts.caught:
                    raise KeyboardInterrupt
                client.register_plugin(IgnoreInterrupt())
                client.register_plugin(WarmNumba())
                yield client, ClusterInfo(cluster.scheduler_address, n, embedded=True)
            finally:
                interrupts.defer = True
                if interrupts.caught:  # no graceful close: a busy worker would log the races of its shutdown
                    _terminate_workers(cluster)
                client.close()
                cluster.close()


def _terminate_workers(cluster: LocalCluster) -> None:
    """SIGTERM to the embedded cluster's worker processes (ours: their nannies run in this process)."""
    for nanny in list(cluster.workers.values()):
        pid = getattr(nanny, "pid", None)
        if isinstance(pid, int) and pid > 0:
            with suppress(ProcessLookupError):
                os.kill(pid, signal.SIGTERM)


def batch_size(duration_s: float, n_runs: int, n_workers: int) -> int:
    """Runs per task: enough simulated time per task, and still several tasks per worker."""
    by_time = max(1, min(MAX_BATCH, round(TARGET_TASK_SIM_S / duration_s)))
    by_spread = max(1, n_runs // max(1, 4 * n_workers))
    return max(1, min(by_time, by_spread))


def make_batches(specs: Sequence[RunSpec], size: int) -> list[list[RunSpec]]:
    """Consecutive runs of one batch group (same array shapes), at most ``size`` a batch."""
    groups: dict[tuple[Any, ...], list[RunSpec]] = {}
    for s in specs:
        groups.setdefault(s.batch_group(), []).append(s)
    return [g[i:i + size] for g in groups.values() for i in range(0, len(g), size)]


def _task_key(batch: Sequence[RunSpec], keys: Sequence[str]) -> str:
    return "affosmc-runs-" + hashlib.sha256("".join(keys).encode()).hexdigest()[:20]


TASK_RETRIES = 1  # a task that raises is run again once


class ResultLostError(Exception):
    """A task reported finished whose result did not arrive within ``result_timeout_s``, or whose fetch failed;
    ``what`` says which, for the line that lists the failed batch."""

    def __init__(self, message: str, what: str) -> None:
        super().__init__(message)
        self.what = what


def result_timeout_s(batch: Sequence[RunSpec]) -> float:
    """How long the result of a finished batch may take to arrive (see the module docstring)."""
    return RESULT_WAIT_FLOOR_S + sum(s.duration_s for s in batch) / RESULT_WAIT_SIM_SPEED


def batch_rows(fut: Any, timeout_s: float) -> list[dict[str, Any]]:
    """The rows of a finished batch's future; ResultLostError when they do not arrive within ``timeout_s``."""
    try:
        rows: list[dict[str, Any]] = fut.result(timeout=timeout_s)
    except TimeoutError as exc:
        raise ResultLostError(f"the task finished but its result did not arrive within {timeout_s:.0f} s "
                              "(the worker holding it died or hangs)", f"result lost after {timeout_s:.0f} s") from exc
    except Exception as exc:  # the fetch failed (a connection lost): the task itself ran once
        raise ResultLostError(f"the task finished but fetching its result failed: {type(exc).__name__}: {exc}",
                              "result could not be fetched") from exc
    return rows


class BatchHungError(Exception):
    """A batch still on its worker ``bound_s`` after it got it (the worker frozen or hung mid-task): cancelled."""

    def __init__(self, message: str, bound_s: float) -> None:
        super().__init__(message)
        self.bound_s = bound_s


def _times(n: int) -> str:
    return {1: "once", 2: "twice"}.get(n, f"{n} times")


def _attempts(exc: BaseException, retries: int) -> tuple[int | None, str]:
    """How many times a batch that failed with ``exc`` ran (None: not known), and what became of it."""
    if isinstance(exc, ResultLostError):
        return 1, exc.what
    if isinstance(exc, BatchHungError):
        return 1, f"still running after {exc.bound_s:.0f} s, cancelled"
    if isinstance(exc, KilledWorker):
        n = exc.allowed_failures + 1
        return n, "its worker died each time" if n > 1 else "its worker died"
    if isinstance(exc, (CancelledError, asyncio.CancelledError)):
        return None, "the scheduler cancelled it"
    if isinstance(exc, TaskLostError):
        return None, str(exc)
    return retries + 1, ""  # it raised every time


def how_failed(exc: BaseException, hung_before: BatchHungError | None = None) -> str:
    """What became of a failed batch, with the true count of its attempts, for the line that lists it (after
    "FAILED "): ``twice`` (it raised, and raised again when retried), ``twice (its worker died each time)``
    (Dask's allowed failures + 1 deaths), ``once (result lost after 132 s)`` (computed once, its result never
    came), ``twice (still running after 132 s each time, cancelled)``, ``(the scheduler cancelled it)``.
    ``hung_before``: the first attempt hung, and ``exc`` is what its retry (no retries of its own) raised."""
    n, what = _attempts(exc, TASK_RETRIES if hung_before is None else 0)
    if hung_before is not None:
        if isinstance(exc, BatchHungError):
            what = f"still running after {exc.bound_s:.0f} s each time, cancelled"
        else:
            what = f"still running after {hung_before.bound_s:.0f} s, cancelled; then {what or 'raised'}"
        n = None if n is None else n + 1
    if n is None:
        return f"({what})"
    return f"{_times(n)} ({what})" if what else _times(n)


class TaskLostError(Exception):
    """A task that ended neither finished, failed nor cancelled (its status names how)."""


def failure_of(fut: Any) -> BaseException:
    """What a failed (or cancelled) future raised."""
    try:
        exc = fut.exception()
    except BaseException as lost:  # cancelled: the scheduler lost the task
        exc = lost
    return exc if isinstance(exc, BaseException) else TaskLostError(f"task {fut.status}")


@dataclass
class Ended:
    """A batch handed back by ``Batches``: its rows, or its final failure and how it failed (``how_failed``)."""

    tag: Any
    batch: list[RunSpec]
    rows: list[dict[str, Any]] | None = None
    error: BaseException | None = None
    how: str = ""


@dataclass
class _Attempt:
    batch: list[RunSpec]
    tag: Any
    key: str | None
    hung_before: BatchHungError | None = None  # this is the retry of an attempt that hung
    worker: str | None = None  # the worker the scheduler had it on at the last look
    since: float = 0.0  # time.monotonic() of the first look that found it on that worker
    hung: BatchHungError | None = None  # found hung, and cancelled


class Batches:
    """Batches submitted to the cluster, each handed back as an ``Ended`` as soon as it ends, in any order;
    ``submit`` may be called while iterating. See the module docstring for the bounds."""

    def __init__(self, client: Client, fn: Callable[[list[RunSpec]], list[dict[str, Any]]] = compute_batch,
                 timeout_s: Callable[[Sequence[RunSpec]], float] = result_timeout_s,
                 run_timeout_s: Callable[[Sequence[RunSpec]], float] = result_timeout_s,
                 look_s: float = RUN_LOOK_S) -> None:
        self.client = client
        self.fn = fn
        self.timeout_s = timeout_s
        self.run_timeout_s = run_timeout_s
        self.look_s = look_s
        self._ac = as_completed(loop=client.loop)
        self._attempts: dict[Any, _Attempt] = {}  # future -> its attempt
        self._workers: list[str] = []  # every worker, at the last look
        self._next_look = 0.0

    def submit(self, batch: Sequence[RunSpec], tag: Any, key: str | None = None) -> None:
        self._submit(_Attempt(list(batch), tag, key))

    def _submit(self, attempt: _Attempt, workers: Sequence[str] = ()) -> None:
        retry = attempt.hung_before is not None
        key = f"{attempt.key}-retry" if retry and attempt.key else attempt.key
        where: dict[str, Any] = {"workers": list(workers), "allow_other_workers": True} if workers else {}
        fut = self.client.submit(self.fn, attempt.batch, key=key, retries=0 if retry else TASK_RETRIES, pure=False,
                                 **where)
        self._attempts[fut] = attempt
        self._ac.add(fut)

    def cancel(self) -> None:
        """Cancel every batch not handed back yet; none of them will be."""
        futures = list(self._attempts)
        self._attempts.clear()
        if futures:
            self.client.cancel(futures)

    def __iter__(self) -> Iterator[Ended]:
        while not self._ac.is_empty():
            self._look()
            ready = self._ac.next_batch(block=False)
            if not ready:
                with self._ac.thread_condition:
                    self._ac.thread_condition.wait(timeout=0.1)
            for fut in ready:
                attempt = self._attempts.pop(fut, None)
                try:
                    ended = self._end(fut, attempt) if attempt is not None else None
                    if ended is not None:
                        yield ended
                finally:  # released once handed over (and dealt with)
                    fut.release()

    def _end(self, fut: Any, attempt: _Attempt) -> Ended | None:
        """What became of an attempt that ended; None when it is run once more (it hung the first time)."""
        if attempt.hung is not None and attempt.hung_before is None:  # once more, on another worker if any
            others = [w for w in self._workers if w != attempt.worker]
            self._submit(_Attempt(attempt.batch, attempt.tag, attempt.key, hung_before=attempt.hung), others)
            return None
        error: BaseException
        if attempt.hung is not None:
            error = attempt.hung
        elif fut.status == "finished":
            try:
                return Ended(attempt.tag, attempt.batch, rows=batch_rows(fut, self.timeout_s(attempt.batch)))
            except ResultLostError as exc:  # lost, or failed while fetched: the batch failed
                error = exc
        else:
            error = failure_of(fut)
        return Ended(attempt.tag, attempt.batch, error=error, how=how_failed(error, attempt.hung_before))

    def _look(self) -> None:
        """Every ``look_s``: which worker has each batch (the scheduler's processing lists); one still on the
        same worker ``run_timeout_s`` after a look first found it there is cancelled, as hung."""
        now = time.monotonic()
        if now < self._next_look or not self._attempts:
            return
        self._next_look = now + self.look_s
        try:
            processing = self.client.processing()
        except Exception as exc:  # the scheduler not answering now (the futures say so if it is gone): next look
            LOG.debug("no look at the workers' tasks: %s", exc)
            return
        self._workers = list(processing)
        on = {key: worker for worker, keys in processing.items() for key in keys}
        for fut, attempt in self._attempts.items():
            worker = on.get(fut.key)
            if attempt.hung is not None:
                continue
            if worker != attempt.worker:  # handed to a worker (again, after a death), or off it
                attempt.worker, attempt.since = worker, now
            elif worker is not None and now - attempt.since > (bound := self.run_timeout_s(attempt.batch)):
                attempt.hung = BatchHungError(f"still running {bound:.0f} s after {worker} got it (the worker "
                                              "frozen or hung); cancelled", bound)
                fut.cancel()


def run_batches(client: Client, batches: Sequence[Sequence[RunSpec]], keys: Sequence[Sequence[str]],
                on_rows: Callable[[Sequence[RunSpec], Sequence[str], list[dict[str, Any]]], None],
                on_failure: Callable[[Sequence[RunSpec], BaseException, str], None],
                timeout_s: Callable[[Sequence[RunSpec]], float] = result_timeout_s,
                run_timeout_s: Callable[[Sequence[RunSpec]], float] = result_timeout_s) -> None:
    """Submit every batch; hand each result (or its final failure, with ``how_failed``) over as soon as it
    arrives.

    A batch still running ``run_timeout_s(batch)`` after its worker got it is cancelled and run once more
    (``BatchHungError`` when that hangs too); a result that does not arrive within ``timeout_s(batch)`` of
    its task finishing, or whose fetch fails, is that batch's failure (``ResultLostError``)."""
    runner = Batches(client, timeout_s=timeout_s, run_timeout_s=run_timeout_s)
    for batch, batch_keys in zip(batches, keys, strict=True):
        runner.submit(batch, list(batch_keys), key=_task_key(batch, batch_keys))
    for ended in runner:
        if ended.error is None:
            on_rows(ended.batch, ended.tag, ended.rows or [])
        else:
            on_failure(ended.batch, ended.error, ended.how)
