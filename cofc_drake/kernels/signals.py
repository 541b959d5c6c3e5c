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

import platform
import sys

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


_SYS_FUTEX = {"x86_64": 202, "aarch64": 98}.get(platform.machine(), -1)
"""The futex system call's number on this machine (-1: none known, `FUTEX_AVAILABLE` False)."""
FUTEX_AVAILABLE = sys.platform.startswith("linux") and _SYS_FUTEX > 0
"""Whether compiled code can wait for and wake another thread here (`wait_while`, `post`)."""
_FUTEX_WAIT, _FUTEX_WAKE = 0, 1  # not the _PRIVATE ones: a word in a shared mapping wakes another process


@intrinsic
def _futex(typingctx, address, operation, value, timeout):
    """``syscall(SYS_futex, address, operation, value, timeout, 0, 0)`` (integers), called
    by name like `monotonic_ns`'s clock."""

    def codegen(context, builder, signature, args):
        i64 = ir.IntType(64)
        function = cgutils.get_or_insert_function(builder.module, ir.FunctionType(i64, [i64], var_arg=True),
                                                  "syscall")
        values = [context.cast(builder, arg, kind, types.int64)
                  for arg, kind in zip(args, signature.args, strict=True)]
        return builder.call(function, [ir.Constant(i64, _SYS_FUTEX), *values, ir.Constant(i64, 0),
                                       ir.Constant(i64, 0)])

    return types.int64(address, operation, value, timeout), codegen


@intrinsic
def float_pointer(typingctx, address):
    """The float64 pointer at an integer address (for ``numba.carray``)."""

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(signature.return_type))

    return types.CPointer(types.float64)(address), codegen


@intrinsic
def int_pointer(typingctx, address):
    """The int64 pointer at an integer address (for ``numba.carray``)."""

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(signature.return_type))

    return types.CPointer(types.int64)(address), codegen


@intrinsic
def compare_and_swap(typingctx, word, expected, value):
    """Atomically: if the int32 word[0] is `expected`, sets it to `value`; returns whether
    it did (sequentially consistent, as `memory_fence`). Of threads (or processes, for a
    word in a shared mapping) that race to claim the same value, exactly one succeeds."""

    def codegen(context, builder, signature, args):
        i32 = ir.IntType(32)
        array = context.make_array(signature.args[0])(context, builder, args[0])
        pointer = builder.bitcast(array.data, i32.as_pointer())
        old, new = (context.cast(builder, arg, kind, types.int32)
                    for arg, kind in zip(args[1:], signature.args[1:], strict=True))
        swapped = builder.cmpxchg(pointer, old, new, "seq_cst", "seq_cst")
        return builder.extract_value(swapped, 1)

    return types.boolean(word, expected, value), codegen


@njit(cache=True, nogil=True)
def wait_while_for(word, seen, timeout_ns):
    """`wait_while` for at most `timeout_ns` (a bound on each sleep, woken early by `post`);
    returns the word's value, `seen` when the time ran out."""
    spec = np.empty(2, dtype=np.int64)  # struct timespec, relative
    deadline = monotonic_ns() + timeout_ns
    while True:
        memory_fence()
        current = word[0]
        if current != seen:
            memory_fence()
            return current
        left = deadline - monotonic_ns()
        if left <= 0:
            return seen
        spec[0] = left // 1_000_000_000
        spec[1] = left % 1_000_000_000
        _futex(word.ctypes.data, _FUTEX_WAIT, seen, spec.ctypes.data)


@njit(cache=True, nogil=True)
def wait_while(word, seen):
    """Waits, asleep, until the int32 word[0] is no longer `seen` (for good: a bound of
    about 146 years); returns its value."""
    return wait_while_for(word, seen, 1 << 62)


@njit(cache=True, nogil=True)
def post(word, value):
    """Sets the int32 word[0] to `value` after everything written before, and wakes every
    thread in `wait_while` on it, in this process or, for a word in a mapping shared with
    a forked process, in that one."""
    memory_fence()
    word[0] = value
    memory_fence()
    _futex(word.ctypes.data, _FUTEX_WAKE, 1 << 30, 0)
