"""Local process pools that a Ctrl-C or a failure ends at once.

A terminal's Ctrl-C reaches every process of the job. In a plain
``ProcessPoolExecutor`` each worker then prints its own KeyboardInterrupt traceback, and
leaving the pool waits for the tasks in flight, which can take minutes and looks as if the
Ctrl-C were ignored. The workers of `process_pool` ignore SIGINT, so that only the job's
process hears it; they die with that process (Linux), and when the pool is left by an
exception they are terminated rather than waited for.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import ctypes
import signal
import sys

from cofc_drake._validation import pool_size

_PR_SET_PDEATHSIG = 1


def single_threaded_openmp() -> None:
    """Makes every OpenMP region of this process run on its own thread (GNU OpenMP, where loaded).

    A forked child inherits the parent's OpenMP thread pool without its threads: the first
    parallel region then waits for them for good, spinning (proxsuite's dense QP, the box QPs
    of a forked start, once the parent had solved one itself). On one thread libgomp does
    not use the pool. The project's QPs are a few variables each, where the threads bought
    nothing anyway.
    """
    try:
        with open("/proc/self/maps") as maps:
            libraries = {line.split()[-1] for line in maps if "libgomp" in line}
    except OSError:
        return
    for library in libraries:
        ctypes.CDLL(library).omp_set_num_threads(1)


def _prepare_worker(initializer, initargs) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the job's own process handles Ctrl-C
    if sys.platform.startswith("linux"):  # the kernel ends the worker when the job's process dies
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
        single_threaded_openmp()
    if initializer is not None:
        initializer(*initargs)


@contextlib.contextmanager
def process_pool(workers: int, tasks: int, *, mp_context=None, initializer=None, initargs=()):
    """A ``ProcessPoolExecutor`` of `pool_size` (workers, tasks) processes.

    Left normally, it waits for its tasks as usual. Left by an exception (KeyboardInterrupt
    included), it cancels what has not started and terminates its workers without waiting
    for the tasks in flight.
    """
    pool = concurrent.futures.ProcessPoolExecutor(
        pool_size(workers, tasks), mp_context=mp_context, initializer=_prepare_worker,
        initargs=(initializer, initargs))
    try:
        yield pool
    except BaseException:
        stop_now(pool)
        raise
    pool.shutdown(wait=True)


def stop_now(pool: concurrent.futures.ProcessPoolExecutor) -> None:
    """Cancels the pool's pending tasks and terminates its workers (it is not waited for)."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(timeout=5)
        if process.is_alive():
            process.kill()
