"""A flag that compiled code raises for another thread, without the interpreter.

A preparation that runs as one compiled call on a worker thread (CII's, see
`cofc_drake.kernels.loops.sweep_iteration_into`) writes its results into arrays the
feedback thread gave it and then raises a flag. The feedback reads the flag instead of
waiting for the worker to return to Python: the worker needs the interpreter again
before its call can return, and the simulation thread may hold it for a while (up to
the interpreter's switch interval, 5 ms by default, when the two keep taking it in
turn). For the results to be visible before the flag, the flag is raised after a
memory fence and read before one (`raise_signal`, `signalled`).

A signal is an int64 array of `SIGNAL_SIZE`: [raised (0 or 1), the compiled call's
start and end on the monotonic clock, ns]. On Linux that clock is the one of
``time.perf_counter``.
"""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

SIGNAL_SIZE = 3
"""Entries of a signal array: raised, start [ns], end [ns]."""


@intrinsic
def memory_fence(typingctx):
    """A sequentially consistent fence: no load or store moves across it, in the compiler
    or in the processor."""

    def codegen(context, builder, signature, args):
        builder.fence("seq_cst")
        return context.get_dummy_value()

    return types.void(), codegen


@intrinsic
def monotonic_ns(typingctx):
    """The monotonic clock (``clock_gettime(CLOCK_MONOTONIC)``) in ns, callable without the
    interpreter. The C library's function is called by name, so that cached machine code
    stays valid in another process."""

    def codegen(context, builder, signature, args):
        i32, i64 = ir.IntType(32), ir.IntType(64)
        spec = cgutils.alloca_once(builder, ir.ArrayType(i64, 2))  # struct timespec on LP64
        function = cgutils.get_or_insert_function(builder.module, ir.FunctionType(i32, [i32, spec.type]),
                                                  "clock_gettime")
        builder.call(function, [ir.Constant(i32, 1), spec])  # CLOCK_MONOTONIC
        zero = ir.Constant(i32, 0)
        seconds = builder.load(builder.gep(spec, [zero, zero]))
        nanoseconds = builder.load(builder.gep(spec, [zero, ir.Constant(i32, 1)]))
        return builder.add(builder.mul(seconds, ir.Constant(i64, 1_000_000_000)), nanoseconds)

    return types.int64(), codegen


@njit(cache=True, nogil=True)
def raise_signal(signal, start_ns):
    """Records the call's start and the end (now) and raises the flag, after everything
    written before it."""
    signal[1] = start_ns
    signal[2] = monotonic_ns()
    memory_fence()
    signal[0] = 1


@njit(cache=True, nogil=True)
def signalled(signal):
    """Whether the flag is raised; when it is, what was written before it is visible to
    this thread's reads that follow."""
    raised = signal[0] != 0
    memory_fence()
    return raised


def new_signal() -> np.ndarray:
    """A lowered signal."""
    return np.zeros(SIGNAL_SIZE, dtype=np.int64)


def signal_seconds(signal: np.ndarray) -> float:
    """Wall time from the call's start to the flag [s] (of a raised signal)."""
    return float(signal[2] - signal[1]) * 1e-9
