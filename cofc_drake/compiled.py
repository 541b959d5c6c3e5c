"""The solver's sequential loops compiled with numba, for systems whose f compiles too.

A roll-out, the sweep's forward pass (13)-(14) with one input, and the proximal forward
pass with its gains all advance the discrete map one knot at a time; from Python each
knot costs several microseconds of interpreter overhead, which is what limits CII's
preparation in real time. For a system with a `SymbolicVectorField` (Expression
support), this module writes f's expressions and those three loops as one Python
module, compiles it with numba (``nopython``, ``nogil``: a compiled loop also leaves
the interpreter to the simulation while it runs) and keeps it in a cache directory,
so that a second process loads the machine code instead of compiling again (a few
seconds the first time per distinct system).

The arithmetic is that of the Python loops, operation for operation, on IEEE doubles
without fast-math, so the results agree to rounding (tested). Anything that fails to
compile leaves the Python loops in use, with a warning.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import pathlib
import sys
import warnings

import numpy as np

from cofc_drake.files import write_text_atomically

CACHE_ENV = "COFC_DRAKE_CACHE"
"""Environment variable naming the cache directory (default ~/.cache/cofc-drake)."""

_VERSION = "2"  # part of the module's hash: a change of the template recompiles

_HEADER = '''"""Compiled by cofc_drake.compiled for one vector field; safe to delete."""
import math

import numpy as np
from numba import njit

sin, cos, tan, asin, acos = math.sin, math.cos, math.tan, math.asin, math.acos
atan, atan2, sinh, cosh, tanh = math.atan, math.atan2, math.sinh, math.cosh, math.tanh
exp, log, sqrt, ceil, floor = math.exp, math.log, math.sqrt, math.ceil, math.floor


@njit(cache=True, nogil=True)
def if_then_else(condition, a, b):
    return a if condition else b


@njit(cache=True, nogil=True)
def field(X, U, T, out):
{assignments}


@njit(cache=True, nogil=True)
def step(x, u, t, h, out):
{step}


@njit(cache=True, nogil=True)
def rollout(x0, u, t0, h):
    x = np.empty((u.shape[0] + 1, x0.shape[0]))
    x[0] = x0
    for k in range(u.shape[0]):
        step(x[k], u[k], t0 + k * h, h, x[k + 1])
    return x


@njit(cache=True, nogil=True)
def sweep_forward_single_input(plan_x, plan_u, gain, gradient, curvature, low, high, u_low, u_high, t0, h):
    """The m = 1 forward pass of `SuccessiveApproximationSolver.forward`; returns
    (x, u, max |du|, finite)."""
    num = plan_u.shape[0]
    x = np.empty_like(plan_x)
    u = np.empty_like(plan_u)
    x[0] = plan_x[0]
    largest = 0.0
    for k in range(num):
        b = 0.0
        for i in range(x.shape[1]):
            b += gain[k, i] * (x[k, i] - plan_x[k, i])
        b += gradient[k]
        du = min(max(-b / curvature[k], low[k]), high[k])
        u[k, 0] = min(max(plan_u[k, 0] + du, u_low), u_high)
        largest = max(largest, abs(du))
        if not math.isfinite(du):
            return x, u, largest, False
        step(x[k], u[k], t0 + k * h, h, x[k + 1])
    return x, u, largest, True


@njit(cache=True, nogil=True)
def value_recursion(a, lxx, lx, R_end, r_end):
    """(11)-(12): R_k = l_xx,k + A_k' R_{k+1} A_k, r_k = l_x,k + A_k' r_{k+1}, symmetrised."""
    num, n = a.shape[0], a.shape[1]
    R = np.empty((num + 1, n, n))
    r = np.empty((num + 1, n))
    R[num] = R_end
    r[num] = r_end
    ra = np.empty((n, n))
    for k in range(num - 1, -1, -1):
        for i in range(n):
            for j in range(n):
                value = 0.0
                for l in range(n):
                    value += R[k + 1, i, l] * a[k, l, j]
                ra[i, j] = value
        for i in range(n):
            for j in range(n):
                value = 0.0
                for l in range(n):
                    value += a[k, l, i] * ra[l, j]
                R[k, i, j] = lxx[k, i, j] + value
            value = 0.0
            for l in range(n):
                value += a[k, l, i] * r[k + 1, l]
            r[k, i] = lx[k, i] + value
    for k in range(num + 1):
        for i in range(n):
            for j in range(i + 1, n):
                mean = 0.5 * (R[k, i, j] + R[k, j, i])
                R[k, i, j] = mean
                R[k, j, i] = mean
    return R, r


@njit(cache=True, nogil=True)
def gains_rollout(plan_x, plan_u, du, gains, a, b, alpha, u_min, u_max, t0, h):
    """The proximal forward pass: u_k = clip(u*_k + alpha du_k + K_k (x_k - x*_k - dx^lin_k)),
    dx^lin_{k+1} = A_k dx^lin_k + alpha B_k du_k."""
    num, n = plan_u.shape[0], plan_x.shape[1]
    m = plan_u.shape[1]
    x = np.empty_like(plan_x)
    u = np.empty_like(plan_u)
    x[0] = plan_x[0]
    predicted = np.zeros(n)
    following = np.empty(n)
    deviation = np.empty(n)
    for k in range(num):
        for i in range(n):
            deviation[i] = x[k, i] - plan_x[k, i] - predicted[i]
        for j in range(m):
            value = 0.0
            for i in range(n):
                value += gains[k, j, i] * deviation[i]
            value = plan_u[k, j] + alpha * du[k, j] + value
            u[k, j] = min(max(value, u_min[j]), u_max[j])
        step(x[k], u[k], t0 + k * h, h, x[k + 1])
        for i in range(n):
            value = 0.0
            for l in range(n):
                value += a[k, i, l] * predicted[l]
            for j in range(m):
                value += alpha * (b[k, i, j] * du[k, j])
            following[i] = value
        predicted[:] = following
    return x, u
'''

_RK4 = '''    n = x.shape[0]
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    point = np.empty(n)
    half = 0.5 * h
    field(x, u, t, k1)
    for i in range(n):
        point[i] = x[i] + half * k1[i]
    field(point, u, t + half, k2)
    for i in range(n):
        point[i] = x[i] + half * k2[i]
    field(point, u, t + half, k3)
    for i in range(n):
        point[i] = x[i] + h * k3[i]
    field(point, u, t + h, k4)
    sixth = h / 6.0
    for i in range(n):
        out[i] = x[i] + sixth * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])'''

_SEMI_IMPLICIT = '''    n = x.shape[0]
    nq = n // 2
    xdot = np.empty(n)
    field(x, u, t, xdot)
    for i in range(nq, n):
        out[i] = x[i] + h * xdot[i]
    for i in range(nq):
        out[i] = x[i] + h * out[nq + i]'''


def cache_directory() -> pathlib.Path:
    """Where compiled modules live: $COFC_DRAKE_CACHE/compiled or ~/.cache/cofc-drake/compiled."""
    root = os.environ.get(CACHE_ENV) or pathlib.Path.home() / ".cache" / "cofc-drake"
    return pathlib.Path(root) / "compiled"


def module_source(f_texts: list[str], integrator: str) -> str:
    """The module for f's expressions (in X[i], U[j], T) and `integrator` ("rk4" or
    "semi_implicit_euler")."""
    assignments = "\n".join(f"    out[{i}] = {text}" for i, text in enumerate(f_texts))
    step = {"rk4": _RK4, "semi_implicit_euler": _SEMI_IMPLICIT}[integrator]
    return _HEADER.replace("{assignments}", assignments).replace("{step}", step)


_LOADED: dict[str, object] = {}


def _array(values) -> np.ndarray:
    """A C-contiguous, writable float64 array: the one layout the loops are compiled for
    (another would make numba compile again, mid-run)."""
    return np.require(values, dtype=np.float64, requirements=["C", "W"])


class CompiledLoops:
    """The compiled module's loops, taking any float arrays (each passed to the machine
    code as a C-contiguous float64 array)."""

    def __init__(self, module):
        self._module = module

    def step(self, x, u, t: float, h: float) -> np.ndarray:
        out = np.empty(len(x))
        self._module.step(_array(x), _array(u), float(t), float(h), out)
        return out

    def rollout(self, x0, u, t0: float, h: float) -> np.ndarray:
        return self._module.rollout(_array(x0), _array(u), float(t0), float(h))

    def sweep_forward_single_input(self, plan_x, plan_u, gain, gradient, curvature, low, high,
                                   u_low: float, u_high: float, t0: float, h: float):
        return self._module.sweep_forward_single_input(
            _array(plan_x), _array(plan_u), _array(gain), _array(gradient), _array(curvature),
            _array(low), _array(high), float(u_low), float(u_high), float(t0), float(h))

    def value_recursion(self, a, lxx, lx, R_end, r_end):
        return self._module.value_recursion(_array(a), _array(lxx), _array(lx), _array(R_end), _array(r_end))

    def gains_rollout(self, plan_x, plan_u, du, gains, a, b, alpha: float, u_min, u_max,
                      t0: float, h: float):
        return self._module.gains_rollout(
            _array(plan_x), _array(plan_u), _array(du), _array(gains), _array(a), _array(b),
            float(alpha), _array(u_min), _array(u_max), float(t0), float(h))


def _warm_up(module, n: int, m: int) -> None:
    """Compiles (or loads) every kernel for float64 arrays by calling it on zeros."""
    x, u = np.zeros((3, n)), np.zeros((2, m))
    module.rollout(x[0], u, 0.0, 0.01)
    if m == 1:
        module.sweep_forward_single_input(x, u, np.zeros((2, n)), np.zeros(2), np.ones(2), -np.ones(2),
                                          np.ones(2), -1.0, 1.0, 0.0, 0.01)
    module.gains_rollout(x, u, u, np.zeros((2, m, n)), np.zeros((2, n, n)), np.zeros((2, n, m)), 1.0,
                         -np.ones(m), np.ones(m), 0.0, 0.01)
    module.value_recursion(np.zeros((2, n, n)), np.zeros((2, n, n)), np.zeros((2, n)), np.eye(n), np.zeros(n))


def load_kernels(f_texts: list[str], integrator: str, num_inputs: int) -> CompiledLoops | None:
    """The loops of `module_source`, compiled (or loaded from the cache) and run once on
    zeros here, or None, with a warning, when numba cannot compile them."""
    source = module_source(f_texts, integrator)
    digest = hashlib.sha256((_VERSION + source).encode()).hexdigest()[:20]
    if digest in _LOADED:
        return _LOADED[digest]
    name = f"cofc_drake_compiled_{digest}"
    try:
        directory = cache_directory()
        directory.mkdir(parents=True, exist_ok=True)
        path = directory / f"{name}.py"
        if not path.exists() or path.read_text() != source:
            write_text_atomically(path, source)
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module  # numba's cache locates functions through their module
        spec.loader.exec_module(module)
        module = CompiledLoops(module)
        _warm_up(module, len(f_texts), num_inputs)
    except Exception as error:  # no numba, an unwritable cache, an expression numba rejects
        warnings.warn(f"the compiled loops are not available ({type(error).__name__}: {error}); "
                      "using the Python loops", RuntimeWarning, stacklevel=2)
        module = None
    _LOADED[digest] = module
    return module
