"""Threads of this process that prepare a policy's memory, each request offered to all of them.

`ThreadPreparer` is the ``worker="thread"`` of `PolicyController`. A request wakes every
one of its threads; the first to claim it runs it and the others go back to waiting
(with a ``backup_delay``, the threads after the first leave it to the first for that
long). The threads are kept on different cores (the process's cores dealt out in turn),
so a core that is busy with other work when the request comes costs at most the delay:
the thread on another core takes it. On the project's shared 2-core VM a kernel thread
(``kdamond``, the kernel's memory-access monitor) holds one core or the other for 1-4 ms
every half second, which a single preparation thread on that core waits out; two
threads, one per core, removed those misses (benchmarks/bench_cii.py, UR10 at 10 knots:
5-13 misses per run with one thread, 0-2 with two). One thread per core, two at most: a
third would only wake once more per request.

With a `priority`, the threads run under the real-time policy SCHED_FIFO where the operating
system allows it (Linux, with the permission: root, CAP_SYS_NICE or an ``rtprio`` limit), so
that no thread of the default policy takes their core in the middle of a preparation: on the
project's VM ``kdamond`` did, for 1.1-1.7 ms at a time, about once a second (the UR10's
CII at 1 ms, eight alternated runs each: 0-10 misses per run at 50 knots with the default
policy, 0-1 under SCHED_FIFO; 4-169 against 0-51 at 75 knots; docs/comparisons.md).
`above_caller` is the priority a real-time controller asks for: the lowest real-time one,
or one above the thread that makes the threads where that runs under a real-time policy
itself (a backup thread can then take its core).

`CompiledPreparer` runs CII's compiled preparation (`Policy.preparation` with a compiled
job) on threads of their own, which wait for its jobs inside compiled code
(`cofc_drake.kernels.loops.serve_iterations`, asleep on a futex): a job posted to them
starts without the interpreter, which a `ThreadPreparer`'s threads need first and which
another thread may hold for milliseconds (instrumented UR10 runs: both of those threads
starting 0.6-3.5 ms late together, neither on a run queue). Like a `ThreadPreparer`'s, they
are one per core, two at most, and the second leaves a job to the first for a backup delay;
the first to claim a job (`cofc_drake.kernels.signals.compare_and_swap` on the `Mailbox`'s
``claimed`` word) runs it. A job they decline, or whose compiled call raises, goes to the
`ThreadPreparer`, whose Python path decides. A real-time controller uses them only where
they get SCHED_FIFO: on the default policy they missed as many deadlines as the
`ThreadPreparer`'s threads (docs/comparisons.md). The same threads, in a forked child and
on a `Mailbox` in memory shared with it, are the compiled part of
`cofc_drake.controllers.process_worker`.

The preparation holds the interpreter except inside compiled code that releases it.
CII's compiled iteration runs as such code from start to end and signals its result
from there (`cofc_drake.controllers.base.Preparation`): the feedback does not wait for
the thread to get the interpreter back, which the simulation may keep for a while.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import math
import os
import queue
import threading
import time
import typing

import numpy as np

from cofc_drake.kernels.signals import post, wait_while_for


class _Job:
    """One request: the future its result goes to, its arguments, and the lock whose first
    holder runs it."""

    __slots__ = ("future", "args", "claim", "claimed")

    def __init__(self, future: concurrent.futures.Future, args: tuple):
        self.future = future
        self.args = args
        self.claim = threading.Lock()
        self.claimed = threading.Event()


def _allowed_cores() -> list[int] | None:
    """The cores this process may run on (None where the platform does not say)."""
    try:
        return sorted(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return None


def default_threads() -> int:
    """Threads of a `ThreadPreparer` by default: one per core this process may run on, two
    at most."""
    cores = _allowed_cores()
    count = len(cores) if cores is not None else (os.cpu_count() or 1)
    return max(1, min(2, count))


def above_caller() -> int | None:
    """The SCHED_FIFO priority just above the calling thread's: one more than its own under
    a real-time policy (at most the policy's highest), else the lowest real-time priority;
    None where the platform cannot set a thread's policy (not Linux)."""
    if not hasattr(os, "sched_getscheduler"):
        return None
    lowest, highest = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
    if os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR):
        return min(os.sched_getparam(0).sched_priority + 1, highest)
    return lowest


def _core_sets(threads: int) -> list[set[int] | None]:
    """Per thread the cores it may run on: the process's cores dealt out in turn, so that no
    two threads wait for the same core (None for every thread where there are fewer cores
    than threads, or the platform cannot restrict a thread)."""
    cores = _allowed_cores()
    if threads < 2 or cores is None or len(cores) < threads:
        return [None] * threads
    return [set(cores[i::threads]) for i in range(threads)]


def _checked_threads(threads) -> int:
    """`threads`, or `default_threads` for None; a ValueError for anything but a positive integer."""
    threads = default_threads() if threads is None else threads
    if not (isinstance(threads, int) and not isinstance(threads, bool) and threads >= 1):
        raise ValueError(f"threads must be a positive integer, got threads={threads!r}")
    return threads


def _check_delay(backup_delay) -> None:
    if not (isinstance(backup_delay, (int, float)) and not isinstance(backup_delay, bool)
            and math.isfinite(backup_delay) and backup_delay >= 0):
        raise ValueError(f"backup_delay must be a number of seconds >= 0, got backup_delay={backup_delay!r}")


def _check_priority(priority) -> None:
    if priority is None:
        return
    low, high = ((os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO))
                 if hasattr(os, "SCHED_FIFO") else (1, 99))
    if not (isinstance(priority, int) and not isinstance(priority, bool) and low <= priority <= high):
        raise ValueError(f"priority must be an integer SCHED_FIFO priority in [{low}, {high}], "
                         f"got priority={priority!r}")


def _run_at(threads, priority: int | None) -> int | None:
    """Puts started `threads` under SCHED_FIFO at `priority`, all or none; returns the
    priority they got (None: none asked for, or refused, each thread then keeping the
    policy it inherited)."""
    if priority is None or not hasattr(os, "sched_setscheduler"):
        return None
    ids = [thread.native_id for thread in threads]  # started threads have one
    inherited = [(os.sched_getscheduler(i), os.sched_getparam(i)) for i in ids]
    try:
        for i in ids:
            os.sched_setscheduler(i, os.SCHED_FIFO, os.sched_param(priority))
    except OSError:  # not permitted here: every thread keeps the policy it inherited
        for i, (policy, param) in zip(ids, inherited, strict=True):
            with contextlib.suppress(OSError):
                os.sched_setscheduler(i, policy, param)
        return None
    return priority


class ThreadPreparer:
    """Runs ``prepare(*args)`` (a policy's: k, x, u, memory) on the first free of `threads`
    threads; ``submit(*args)`` returns a future of (its result, seconds it ran).

    Args:
        prepare: The policy's ``prepare``.
        threads: How many threads wait for each request (default `default_threads`).
        backup_delay: The threads after the first leave a request to the first this long
            [s] before they may claim it (default 0: any thread at once). The first thread
            is then the one that prepares unless its core is held up, and the others do
            not compete with the simulation for their cores meanwhile.
        name: Prefix of the threads' names.
        priority: SCHED_FIFO priority of the threads (default None: the policy of the
            thread that makes them). Where the operating system refuses it, they keep
            that policy (see `priority`).

    Raises:
        ValueError: for a `threads` that is not a positive integer, a `backup_delay` that
            is not a finite number of seconds >= 0, or a `priority` outside SCHED_FIFO's
            range.
    """

    def __init__(self, prepare: typing.Callable, *, threads: int | None = None, backup_delay: float = 0.0,
                 name: str = "preparation", priority: int | None = None):
        threads = _checked_threads(threads)
        _check_delay(backup_delay)
        _check_priority(priority)
        self._prepare = prepare
        self._lock = threading.Lock()
        self._closed = False
        self._pending: _Job | None = None
        self._queues = [queue.SimpleQueue() for _ in range(threads)]
        cores = _core_sets(threads)
        self._threads = tuple(
            threading.Thread(target=self._serve, args=(requests, allowed, backup_delay if i else 0.0),
                             name=f"{name}-{i}", daemon=True)
            for i, (requests, allowed) in enumerate(zip(self._queues, cores, strict=True)))
        for thread in self._threads:
            thread.start()
        self._priority = _run_at(self._threads, priority)

    @property
    def threads(self) -> tuple[threading.Thread, ...]:
        return self._threads

    @property
    def priority(self) -> int | None:
        """The SCHED_FIFO priority the threads run at, or None: they run under the policy of
        the thread that made them (none was asked for, or the operating system refused it)."""
        return self._priority

    def submit(self, *args) -> concurrent.futures.Future:
        """Offers ``prepare(*args)`` to every thread.

        Raises:
            RuntimeError: after `shutdown`.
        """
        job = _Job(concurrent.futures.Future(), args)
        with self._lock:
            if self._closed:
                raise RuntimeError("the preparation threads have been shut down")
            self._pending = job
        for requests in self._queues:
            requests.put(job)
        return job.future

    def _serve(self, requests: queue.SimpleQueue, cores: set[int] | None, delay: float) -> None:
        if cores:
            try:
                os.sched_setaffinity(0, cores)  # this thread's own
            except OSError:  # not allowed here: the scheduler places it
                pass
        while True:
            job = requests.get()
            if job is None:
                return
            if delay and job.claimed.wait(delay):  # the first thread has it
                continue
            if not job.claim.acquire(blocking=False):  # another thread has it
                continue
            job.claimed.set()
            if not job.future.set_running_or_notify_cancel():
                continue
            try:
                start = time.perf_counter()
                prepared = self._prepare(*job.args)
                result = (prepared, time.perf_counter() - start)
            except BaseException as error:  # handed to the waiting feedback
                job.future.set_exception(error)
            else:
                job.future.set_result(result)
            job = None  # the memory is not kept while waiting

    def shutdown(self, wait: bool = False, cancel_futures: bool = True) -> None:
        """Ends the threads after the preparation they run (a request not started is
        cancelled when `cancel_futures`); waits for them when `wait`."""
        with self._lock:
            self._closed = True
            pending, self._pending = self._pending, None
        if cancel_futures and pending is not None:
            pending.future.cancel()  # only if no thread has started it
        for requests in self._queues:
            requests.put(None)
        if wait:
            for thread in self._threads:
                if thread is not threading.current_thread():
                    thread.join()


class DeclinedJobError(Exception):
    """A compiled job that declined (`CompiledIteration.run` status -1): its Python path
    has to run on a thread of the interpreter."""


class Mailbox:
    """Where the threads of a compiled worker (`serve_compiled`) find its jobs and report
    them: the int32 words ``request`` (the job's sequence number; -1 ends the threads),
    ``claimed`` (the last one a thread took) and ``finished`` (the last one done), the last
    job's ``status`` (1 a descent, 0 none, -1 declined), and the job's 27 array
    ``addresses``, 8 scalar ``values`` and 3 ``sizes`` (as
    `cofc_drake.kernels.loops.serve_iterations` reads them).

    Args:
        buffer: A writable buffer to lay the mailbox out at the start of (a mapping shared
            with a forked worker, whose waits and posts then reach the other process);
            default None: arrays of its own.
    """

    FIELDS = (("request", np.int32, 1), ("claimed", np.int32, 1), ("finished", np.int32, 1),
              ("status", np.int64, 1),
              ("addresses", np.int64, 27), ("values", np.float64, 8), ("sizes", np.int64, 3))
    NBYTES = 8 * sum(count for _, _, count in FIELDS)
    """Bytes it takes at the start of a buffer (each field on 8 bytes of its own per entry)."""

    def __init__(self, buffer=None):
        offset = 0
        for name, dtype, count in self.FIELDS:
            if buffer is None:
                field = np.zeros(count, dtype=dtype)
            else:
                field = np.frombuffer(buffer, dtype=dtype, count=count, offset=offset)
                field[:] = 0
            setattr(self, name, field)
            offset += -(-field.nbytes // 8) * 8
        self.sequence = 0
        """The sequence number of the last job posted (kept by the side that posts)."""

    def post_job(self, addresses, values, sizes) -> int:
        """Writes a job's addresses, values and sizes and wakes the worker; returns the
        job's sequence number."""
        self.addresses[:] = addresses
        self.values[:] = values
        self.sizes[:] = sizes
        self.sequence += 1
        post(self.request, np.int32(self.sequence))
        return self.sequence

    def close(self) -> None:
        """Ends the worker after the job it runs."""
        post(self.request, np.int32(-1))


def serve_compiled(loops, mailbox: Mailbox, cores: set[int] | None = None, delay: float = 0.0) -> None:
    """A compiled worker thread's body: runs the jobs posted to `mailbox` that it claims on
    `loops` (their `serve_iterations`, asleep inside compiled code between jobs) until it
    is closed; with a `delay` [s], it leaves each job that long to the mailbox's other
    threads first. A job whose compiled call raises (a LinAlgError on a non-finite value,
    say) is reported declined, and its Python path decides."""
    if cores:
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, cores)  # this thread's own
    seen, delay_ns = 0, int(delay * 1e9)
    while True:
        try:
            loops.serve_iterations(mailbox.request, mailbox.claimed, delay_ns, mailbox.addresses,
                                   mailbox.values, mailbox.sizes, mailbox.finished, mailbox.status, seen)
            return
        except Exception:  # raised in the compiled call, which this thread claimed: reported declined
            seen = int(mailbox.request[0])
            if seen < 0:  # closed meanwhile: nothing left to report
                return
            mailbox.status[0] = -1
            post(mailbox.finished, np.int32(seen))


def start_compiled_threads(loops, mailbox: Mailbox, *, threads: int, delay: float, priority: int | None,
                           name: str, keep=None) -> tuple[tuple[threading.Thread, ...], int | None]:
    """Starts `threads` daemon threads serving `mailbox` (`serve_compiled`), on different
    cores as a `ThreadPreparer`'s, the first taking each job at once and the others after
    `delay` [s]; returns them and the SCHED_FIFO priority they got (see `_run_at`). `keep`
    is held by every thread while it runs."""
    started = tuple(
        threading.Thread(target=_serve_keeping, args=(keep, loops, mailbox, cores, delay if i else 0.0),
                         name=f"{name}-{i}", daemon=True)
        for i, cores in enumerate(_core_sets(threads)))
    for thread in started:
        thread.start()
    return started, _run_at(started, priority)


def _serve_keeping(keep, loops, mailbox, cores, delay) -> None:
    del keep  # only kept alive (by the thread's arguments)
    serve_compiled(loops, mailbox, cores, delay)


class _CompiledFuture:
    """The outcome of one job of a compiled worker (a future's `done`, `result`, `cancel`).

    Args:
        mailbox: The worker's `Mailbox`.
        sequence: The job's sequence number.
        job: The job (a `CompiledIteration`).
        collect: Called once when the job is done, before `result` returns (a forked
            worker's: copies the results out of the shared mapping into the job's arrays).
        alive: Whether the worker still runs, asked after a wait timed out (a forked
            worker's; default: a thread of this process, always).
    """

    def __init__(self, mailbox: Mailbox, sequence: int, job, *, collect=None, alive=None):
        self._mailbox, self._sequence, self._job = mailbox, sequence, job
        self._collect, self._alive = collect, alive

    def done(self) -> bool:
        return int(self._mailbox.finished[0]) >= self._sequence

    def cancel(self) -> bool:
        return False  # a job runs once it is posted

    def result(self, timeout: float | None = None):
        """(job, seconds) once its worker is done; concurrent.futures.TimeoutError when it
        is not within `timeout` seconds, `DeclinedJobError` when it declined,
        concurrent.futures.BrokenExecutor when its worker process is gone."""
        finished = self._mailbox.finished
        if int(finished[0]) < self._sequence:
            wait_ns = 3_600_000_000_000 if timeout is None else max(int(timeout * 1e9), 0)
            if wait_while_for(finished, np.int32(self._sequence - 1), wait_ns) < self._sequence:
                if self._alive is not None and not self._alive():
                    raise concurrent.futures.BrokenExecutor("the preparation process is gone")
                raise concurrent.futures.TimeoutError()
        if int(self._mailbox.status[0]) < 0:
            raise DeclinedJobError()
        if self._collect is not None:
            self._collect()
            self._collect = None
        return self._job, self._job.seconds


class CompiledPreparer:
    """Runs compiled jobs (`cofc_drake.solvers.solver.CompiledIteration`, one at a time) on
    threads that wait for them inside compiled code (`serve_compiled`): posting a job
    wakes them directly, and neither starting the job nor signalling its result needs the
    interpreter, which another thread may hold meanwhile (a `ThreadPreparer`'s threads
    need it to start). As a `ThreadPreparer`'s, the threads are kept on different cores,
    and the ones after the first leave a job to the first for `backup_delay`; the first
    to claim it runs it.

    Args:
        loops: The plant's compiled loops (`CompiledLoops`) the jobs run on.
        threads: How many threads wait for each job (default `default_threads`).
        backup_delay: As for `ThreadPreparer` [s].
        priority: SCHED_FIFO priority of the threads, as for `ThreadPreparer`.
        name: Prefix of the threads' names.
    """

    def __init__(self, loops, *, threads: int | None = None, backup_delay: float = 0.0,
                 priority: int | None = None, name: str = "compiled-preparation"):
        threads = _checked_threads(threads)
        _check_delay(backup_delay)
        _check_priority(priority)
        self._mailbox = Mailbox()
        self.finished = self._mailbox.finished
        """The sequence number of the last job done (int32)."""
        self.status = self._mailbox.status
        """The last job's status (1 a descent, 0 none, -1 declined)."""
        self._held = [None]  # the job in flight with its arrays, alive until the next one
        self._closed = False
        self._threads, self._priority = start_compiled_threads(
            loops, self._mailbox, threads=threads, delay=backup_delay, priority=priority, name=name,
            keep=self._held)

    @property
    def priority(self) -> int | None:
        return self._priority

    @property
    def threads(self) -> tuple[threading.Thread, ...]:
        return self._threads

    def submit(self, job) -> _CompiledFuture:
        """Posts `job` (a `CompiledIteration`; the previous one must be done).

        Raises:
            RuntimeError: after `shutdown`.
        """
        if self._closed:
            raise RuntimeError("the compiled preparation threads have been shut down")
        arrays, values, sizes = job.served()
        self._held[0] = (job, arrays)
        sequence = self._mailbox.post_job([array.ctypes.data for array in arrays], values, sizes)
        return _CompiledFuture(self._mailbox, sequence, job)

    def shutdown(self, wait: bool = False, cancel_futures: bool = True) -> None:
        """Ends the threads after the job they run; waits for them when `wait`."""
        del cancel_futures  # a posted job runs; nothing is queued
        if not self._closed:
            self._closed = True
            self._mailbox.close()
        if wait:
            for thread in self._threads:
                if thread is not threading.current_thread():
                    thread.join()
