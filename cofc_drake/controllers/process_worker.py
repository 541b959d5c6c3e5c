"""A forked process that prepares a policy's memory, the arrays handed over in shared memory.

`ProcessPreparer` is the ``worker="process"`` of `PolicyController`. It forks one child
that inherits the policy and waits on a pipe. A request (k, x, u, memory) and its reply
(prepared memory, seconds) are each pickled with protocol 5, the contiguous arrays as
out-of-band buffers: their bytes are copied once into a shared anonymous mapping made
before the fork (one for each direction), and only the pickle stream and the buffers'
places cross the pipe. The receiving side copies each buffer out of the mapping before
the next message can overwrite it. A message whose buffers do not fit its mapping is
pickled whole into the pipe instead (correct, only slower). Strided and broadcast arrays
are pickled in the stream, as ever.

One request is in flight at a time (the controller starts no second preparation while
one is pending), so the child reads its mapping while the parent leaves it alone and the
other way round. No helper thread runs in the parent: a request is written and a reply
read in the controller's own events, so the simulation's thread is the only one that
wants the interpreter.
"""

from __future__ import annotations

import concurrent.futures
import ctypes
import mmap
import multiprocessing
import pickle
import signal
import sys
import time
import weakref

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


def _serve(connection, requests: _Region, replies: _Region, prepare) -> None:
    """The child's loop: a request in, its reply out, until the pipe closes."""
    for end in list(_PARENT_ENDS):  # this child's copies of the parents' ends (its own's too)
        end.close()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    if sys.platform.startswith("linux"):  # the kernel ends the child when the parent dies
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    connection.send_bytes(b"ready")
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
    """One forked child running `prepare(k, x, u, memory) -> memory`.

    Args:
        prepare: The function the child calls (inherited through the fork, never pickled).
        capacity: Bytes of shared memory per direction (at least 8 MiB).
    """

    def __init__(self, prepare, *, capacity: int = 0):
        capacity = max(int(capacity), _LEAST_CAPACITY)
        self.requests, self.replies = _Region(capacity), _Region(capacity)
        context = multiprocessing.get_context("fork")
        self.connection, child_end = multiprocessing.Pipe(duplex=True)
        _PARENT_ENDS.add(self.connection)
        self.process = context.Process(target=_serve, args=(child_end, self.requests, self.replies, prepare),
                                       name="preparation", daemon=True)
        self.process.start()
        child_end.close()
        self.closed = False
        self.in_flight = False
        if not self.connection.poll(60.0) or self.connection.recv_bytes() != b"ready":
            self.shutdown()
            raise RuntimeError("the preparation process did not start")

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
        return PendingPreparation(self)

    def shutdown(self, wait: bool = False, cancel_futures: bool = True) -> None:
        """Closes the pipe: an idle child leaves at once, a busy one when its preparation
        ends (or when `cofc_drake.controllers.base` terminates it). Never waits."""
        del wait, cancel_futures  # an Executor's signature; nothing is queued here
        if not self.closed:
            self.closed = True
            self.connection.close()
