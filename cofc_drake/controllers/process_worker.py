"""A forked process that prepares a policy's memory, the arrays handed over in shared memory.

`ProcessPreparer` is the ``worker="process"`` of `PolicyController`. It forks one child
that inherits the policy. The child serves two kinds of request.

A compiled job (CII's compiled iteration, `submit_compiled`) crosses without pickling. For
each compiled loops the child is given, a shared anonymous mapping made before the fork
holds a `cofc_drake.controllers.thread_worker.Mailbox` and room for a job's arrays, and
two threads of the child wait on the mailbox in compiled code, one per core, the second
taking a job only when the first has not within a backup delay (as a
`cofc_drake.controllers.thread_worker.CompiledPreparer`'s). The parent copies the job's
inputs into the mapping, writes their addresses (a fork leaves the mapping at the same
address in both processes) and wakes those threads with a futex; the one that claims the
job runs it there and wakes the parent the same way, and the parent copies the results
into the job's own arrays and builds the plan from them, as for a job run on a thread of
its own.

Any other request (k, x, u, memory) and its reply (prepared memory, seconds) are each
pickled with protocol 5, the contiguous arrays as out-of-band buffers: their bytes are
copied once into another pair of shared mappings (one for each direction), and only the
pickle stream and the buffers' places cross a pipe. The receiving side copies each buffer
out of the mapping before the next message can overwrite it. A message whose buffers do
not fit its mapping is pickled whole into the pipe instead (correct, only slower). Strided
and broadcast arrays are pickled in the stream, as ever.

One request is in flight at a time (the controller starts no second preparation while
one is pending), so the child reads a mapping while the parent leaves it alone and the
other way round. No helper thread runs in the parent: a request is written and a reply
read in the controller's own events, so the simulation's thread is the only one that
wants the interpreter.
"""

from __future__ import annotations

import concurrent.futures
import ctypes
import mmap
import multiprocessing
import multiprocessing.connection
import pickle
import signal
import sys
import time
import weakref

import numpy as np

from cofc_drake.controllers.thread_worker import (
    Mailbox,
    _check_delay,
    _check_priority,
    _CompiledFuture,
    default_threads,
    start_compiled_threads,
)
from cofc_drake.kernels.signals import FUTEX_AVAILABLE
from cofc_drake.pools import single_threaded_openmp

_PR_SET_PDEATHSIG = 1
_PARENT_ENDS: weakref.WeakSet = weakref.WeakSet()
"""The parent's end of every live preparer's pipe. A fork copies them all into the new
child, which closes its copies first thing: a pipe whose parent end lives on in some
child would never tell its own child that the parent has closed it."""
_LEAST_CAPACITY = 8 << 20  # bytes per direction; pages the mapping never touches cost nothing
_ALIGNMENT = 64


class _Region:
    """A shared anonymous mapping that holds one message's out-of-band buffers."""

    def __init__(self, capacity: int):
        self.capacity = capacity
        self.mapping = mmap.mmap(-1, capacity)  # MAP_SHARED | MAP_ANONYMOUS: shared with the fork
        self.view = memoryview(self.mapping)

    def pack(self, value) -> tuple:
        """(stream, places) of `value`; places is None when its buffers travel in the stream."""
        buffers = []
        stream = pickle.dumps(value, protocol=5, buffer_callback=buffers.append)
        raws = [buffer.raw() for buffer in buffers]
        if sum(raw.nbytes + _ALIGNMENT for raw in raws) > self.capacity:
            return pickle.dumps(value, protocol=5), None
        places, offset = [], 0
        for raw in raws:
            self.view[offset:offset + raw.nbytes] = raw.cast("B")
            places.append((offset, raw.nbytes))
            offset += -(-raw.nbytes // _ALIGNMENT) * _ALIGNMENT
        return stream, places

    def unpack(self, stream: bytes, places):
        """The value `pack` wrote, its arrays copied out of the mapping."""
        if places is None:
            return pickle.loads(stream)
        return pickle.loads(stream, buffers=[bytearray(self.view[o:o + n]) for o, n in places])


class _CompiledChannel:
    """A compiled job's way to the child without pickling: a shared mapping that holds a
    `Mailbox` and, after it, the job's arrays. The parent copies the job's inputs into the
    mapping and posts the job; a thread of the child, waiting in compiled code
    (`serve_compiled`), claims it and runs it on the mapping's arrays, which a fork leaves
    at the same addresses in both processes; the parent copies the results out into the
    job's own arrays once the child has posted it done.

    Args:
        loops: The compiled loops the child runs the jobs on.
        capacity: Bytes of the mapping (a job whose arrays do not fit is not taken).
    """

    def __init__(self, loops, capacity: int):
        self.loops = loops
        self.mapping = mmap.mmap(-1, capacity)
        self.mailbox = Mailbox(self.mapping)
        self._capacity = capacity
        self._layouts: dict[tuple, tuple | None] = {}  # per shapes of a job's arrays

    def _layout(self, arrays) -> tuple | None:
        """(views, addresses) of the mapping's arrays for a job's `arrays`; None when they
        do not fit."""
        key = tuple((array.shape, array.dtype.str) for array in arrays)
        if key not in self._layouts:
            views, offset = [], -(-Mailbox.NBYTES // _ALIGNMENT) * _ALIGNMENT
            for array in arrays:
                if offset + array.nbytes > self._capacity:
                    self._layouts[key] = None
                    return None
                views.append(np.frombuffer(self.mapping, dtype=array.dtype, count=array.size,
                                           offset=offset).reshape(array.shape))
                offset += -(-array.nbytes // _ALIGNMENT) * _ALIGNMENT
            self._layouts[key] = (views, [view.ctypes.data for view in views])
        return self._layouts[key]

    def submit(self, job, alive) -> _CompiledFuture | None:
        """Posts `job` (a `CompiledIteration`; the previous one must be done); None when its
        arrays do not fit the mapping. `alive` tells whether the child still runs."""
        arrays, values, sizes = job.served()
        layout = self._layout(arrays)
        if layout is None:
            return None
        views, addresses = layout
        inputs = job.SERVED_INPUTS
        for view, array in zip(views[:inputs], arrays[:inputs], strict=True):
            np.copyto(view, array)
        np.copyto(views[-1], arrays[-1])  # the signal, lowered

        def collect():  # the outputs, then the signal: `job.done()` only once they are there
            for view, array in zip(views[inputs:], arrays[inputs:], strict=True):
                np.copyto(array, view)

        sequence = self.mailbox.post_job(addresses, values, sizes)
        return _CompiledFuture(self.mailbox, sequence, job, collect=collect, alive=alive)


def _serve(connection, requests: _Region, replies: _Region, prepare, channels, priority, delay) -> None:
    """The child's loop: a request in, its reply out, until the pipe closes; meanwhile the
    threads of each compiled channel run the jobs posted to it."""
    for end in list(_PARENT_ENDS):  # this child's copies of the parents' ends (its own's too)
        end.close()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    if sys.platform.startswith("linux"):  # the kernel ends the child when the parent dies
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
        single_threaded_openmp()  # the parent's OpenMP pool did not come with the fork
    granted = [start_compiled_threads(channel.loops, channel.mailbox, threads=default_threads(), delay=delay,
                                      priority=priority, name=f"compiled-preparation-{i}")[1]
               for i, channel in enumerate(channels)]
    connection.send(("ready", None if not granted or None in granted else granted[0]))
    try:
        _answer(connection, requests, replies, prepare)
    finally:
        for channel in channels:
            channel.mailbox.close()


def _answer(connection, requests: _Region, replies: _Region, prepare) -> None:
    """The child's answers to the pickled requests, until the pipe closes."""
    while True:
        try:
            stream, places = connection.recv()
        except (EOFError, OSError):
            return
        try:
            k, x, u, memory = requests.unpack(stream, places)
            start = time.perf_counter()
            prepared = prepare(k, x, u, memory)
            reply = ("done", *replies.pack((prepared, time.perf_counter() - start)))
        except Exception as error:  # sent back: the parent decides what a failure means
            try:
                pickle.dumps(error)
            except Exception:
                error = RuntimeError(f"{type(error).__name__}: {error}")
            reply = ("error", error, None)
        try:
            connection.send(reply)
        except (BrokenPipeError, OSError):
            return


def process_has_ended(process: multiprocessing.Process, timeout: float = 0.0) -> bool:
    """Whether a child process has exited (waiting up to `timeout` seconds), read from its
    sentinel, which the operating system closes when the process ends."""
    try:
        sentinel = process.sentinel
    except ValueError:  # closed after a join: it has ended
        return True
    return bool(multiprocessing.connection.wait([sentinel], timeout=timeout))


class PendingPreparation:
    """The reply to one request, read from the pipe when asked for (a future's interface:
    `done`, `result`)."""

    def __init__(self, preparer: ProcessPreparer, failure: BaseException | None = None):
        self._preparer = preparer
        self._outcome = None if failure is None else ("error", failure)

    def done(self) -> bool:
        if self._outcome is None and not self._preparer.closed:
            self._read(0.0)
        return self._outcome is not None or self._preparer.closed

    def result(self, timeout: float | None = None):
        """(prepared memory, seconds); raises concurrent.futures.TimeoutError when no reply
        came within `timeout` seconds (ask again later), CancelledError after `shutdown`,
        or the preparation's own exception."""
        if self._outcome is None:
            if self._preparer.closed:
                raise concurrent.futures.CancelledError("the preparation process was shut down")
            if not self._read(timeout):
                raise concurrent.futures.TimeoutError()
        kind, value = self._outcome
        if kind == "error":
            raise value
        return value

    def _read(self, timeout) -> bool:
        connection = self._preparer.connection
        if not connection.poll(timeout):  # EOFError / OSError when the child died
            return False
        kind, payload, places = connection.recv()
        self._preparer.in_flight = False
        self._outcome = (("error", payload) if kind == "error"
                         else ("done", self._preparer.replies.unpack(payload, places)))
        return True


def array_bytes(value) -> int:
    """Bytes of the out-of-band buffers (the contiguous arrays) of `value` pickled with
    protocol 5: what `ProcessPreparer` writes into shared memory."""
    buffers = []
    pickle.dumps(value, protocol=5, buffer_callback=buffers.append)
    return sum(buffer.raw().nbytes for buffer in buffers)


class ProcessPreparer:
    """One forked child running `prepare(k, x, u, memory) -> memory` and, on the compiled
    loops it is given, compiled jobs (`submit_compiled`), whose arrays cross in shared
    memory and nothing is pickled.

    Args:
        prepare: The function the child calls (inherited through the fork, never pickled).
        capacity: Bytes of shared memory per direction, and per compiled channel (at
            least 8 MiB; pages never touched cost nothing).
        loops: The compiled loops (`CompiledLoops`) whose jobs the child runs compiled
            (default none; where the platform has no futexes, none is used), on threads
            as a `cofc_drake.controllers.thread_worker.CompiledPreparer`'s: one per core,
            two at most, the ones after the first leaving each job to it for
            `backup_delay`.
        backup_delay: How long the compiled threads after the first leave a job to it
            [s] (default 0: any of them at once).
        priority: SCHED_FIFO priority of those threads, as for
            `cofc_drake.controllers.thread_worker.ThreadPreparer` (see `priority`).

    Raises:
        ValueError: for a `backup_delay` that is not a number of seconds >= 0 or a
            `priority` outside SCHED_FIFO's range.
        RuntimeError: when the child does not start.
    """

    def __init__(self, prepare, *, capacity: int = 0, loops=(), backup_delay: float = 0.0,
                 priority: int | None = None):
        _check_delay(backup_delay)
        _check_priority(priority)
        capacity = max(int(capacity), _LEAST_CAPACITY)
        self.requests, self.replies = _Region(capacity), _Region(capacity)
        loops = tuple({id(each): each for each in loops}.values()) if FUTEX_AVAILABLE else ()
        self._channels = tuple(_CompiledChannel(each, capacity) for each in loops)
        self._loops = loops
        context = multiprocessing.get_context("fork")
        self.connection, child_end = multiprocessing.Pipe(duplex=True)
        _PARENT_ENDS.add(self.connection)
        self.process = context.Process(
            target=_serve,
            args=(child_end, self.requests, self.replies, prepare, self._channels, priority, backup_delay),
            name="preparation", daemon=True)
        self.process.start()
        child_end.close()
        self.closed = False
        self.in_flight = False
        self.compiled_jobs = 0
        """Jobs posted to the child's compiled threads."""
        self.pickled_jobs = 0
        """Requests pickled to the child."""
        try:
            ready = self.connection.recv() if self.connection.poll(60.0) else None
        except (EOFError, OSError):  # the child died first
            ready = None
        if not (isinstance(ready, tuple) and ready[:1] == ("ready",)):
            self.shutdown()
            raise RuntimeError("the preparation process did not start")
        self._priority = ready[1]

    @property
    def loops(self) -> tuple:
        """The compiled loops whose jobs `submit_compiled` takes."""
        return self._loops

    @property
    def priority(self) -> int | None:
        """The SCHED_FIFO priority of the child's compiled threads, or None: none asked for,
        no such threads, or the operating system refused it (they then run under the
        policy of the thread that forked the child)."""
        return self._priority

    def _alive(self) -> bool:
        return not self.closed and not process_has_ended(self.process)

    def submit_compiled(self, job):
        """Posts a compiled job (`cofc_drake.solvers.solver.CompiledIteration`; the previous
        one must be done) to the child's thread for its loops; returns a future of (job,
        seconds), whose `result` copies the job's results into its arrays. None when the
        child has no thread for its loops or its arrays do not fit the shared mapping (then
        `submit` the request instead).

        Raises:
            RuntimeError: after `shutdown`.
        """
        if self.closed:
            raise RuntimeError("the preparation process was shut down")
        for channel in self._channels:
            if channel.loops is job.loops:
                future = channel.submit(job, self._alive)
                self.compiled_jobs += future is not None
                return future
        return None

    def submit(self, k, x, u, memory) -> PendingPreparation:
        """Sends one request (one at a time); a memory that does not pickle gives a pending
        preparation that fails with that error."""
        if self.closed:
            raise RuntimeError("the preparation process was shut down")
        if self.in_flight:
            raise RuntimeError("a preparation is still in flight")
        try:
            stream, places = self.requests.pack((k, x, u, memory))
        except Exception as error:
            return PendingPreparation(self, error)
        try:
            self.connection.send((stream, places))
        except OSError as error:  # a broken pipe: the child died
            raise concurrent.futures.BrokenExecutor(f"the preparation process is gone ({error})") from error
        self.in_flight = True
        self.pickled_jobs += 1
        return PendingPreparation(self)

    def shutdown(self, wait: bool = False, cancel_futures: bool = True) -> None:
        """Closes the pipe: an idle child leaves at once, a busy one when its preparation
        ends (or when `cofc_drake.controllers.base` terminates it). Never waits."""
        del wait, cancel_futures  # an Executor's signature; nothing is queued here
        if not self.closed:
            self.closed = True
            self.connection.close()
