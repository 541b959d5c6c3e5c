"""Compiles the loops of `cofc_drake.kernels.loops` for one plant, caches the machine code.

For a plant whose f has a source form (a `SymbolicVectorField`'s expressions, or a
system's own ``compiled_field``, e.g. the UR10 model's M(q)^-1 u), `module_source` writes
one Python module: the plant's ``field`` (and ``field_jacobian`` where it has one), then
the text of `cofc_drake.kernels.integrators` with ``step`` bound to the plant's
integrator, then the text of `cofc_drake.kernels.loops`, each without its import of the
stubs in `cofc_drake.kernels.plant`. `load_kernels` compiles it with numba and keeps
it in a cache directory named by its hash, so that a second process loads the machine
code instead of compiling again (a few seconds the first time per distinct plant).
Anything that fails to compile leaves the numpy loops (`cofc_drake.kernels.python`)
in use, with a warning.
"""

from __future__ import annotations

import hashlib
import importlib.util
import pathlib
import sys
import warnings

import numpy as np

from cofc_drake.files import write_text_atomically
from cofc_drake.kernels.cache import (
    PACKAGE_CACHE,
    cache_directory,
    interrupted_writes_removed,
    require_private,
)
from cofc_drake.kernels.signals import new_signal
from cofc_drake.kernels.source import FieldSource

_VERSION = "4"  # part of the module's hash: a change of the header recompiles
_TEMPLATES = ("cofc_drake.kernels.integrators", "cofc_drake.kernels.loops")
"""The modules whose text a compiled module holds, in this order."""
_DEPENDENCIES = ("cofc_drake.kernels.qp", "cofc_drake.kernels.multibody", "cofc_drake.kernels.signals")
"""The modules a compiled module calls: their text is part of its hash, because numba's
cache does not see a change in the functions a module calls."""
STUB_IMPORT = "from cofc_drake.kernels.plant import"
"""The line of a template that imports the stubs; a compiled module defines them instead."""
STEPS = {"rk4": "rk4_step", "semi_implicit_euler": "semi_implicit_euler_step"}
"""The integrator kernel of each `DiscreteDynamics` integrator."""
_JACOBIAN_KERNELS = {"rk4": "rk4_steps_and_jacobians", "semi_implicit_euler": "steps_and_jacobians"}
"""The kernel of `cofc_drake.kernels.loops` giving each integrator's map with its A and B."""

_HEADER = '''"""Compiled by cofc_drake.kernels.compiler for one vector field; safe to delete."""
import math

import numpy as np
from numba import njit

sin, cos, tan, asin, acos = math.sin, math.cos, math.tan, math.asin, math.acos
atan, atan2, sinh, cosh, tanh = math.atan, math.atan2, math.sinh, math.cosh, math.tanh
exp, log, sqrt, ceil, floor = math.exp, math.log, math.sqrt, math.ceil, math.floor
{preamble}


@njit(cache=True, nogil=True)
def if_then_else(condition, a, b):
    return a if condition else b


@njit(cache=True, nogil=True, inline="always")
def states(count):
    if count != {num_states}:
        raise ValueError("an array whose number of states is not this module's plant's")
    return {num_states}


@njit(cache=True, nogil=True, inline="always")
def inputs(count):
    if count != {num_inputs}:
        raise ValueError("an array whose number of inputs is not this module's plant's")
    return {num_inputs}


@njit(cache=True, nogil=True)
def field(X, U, T, out):
{assignments}
{extra}
'''


def _module_text(name: str) -> str:
    """The source of the module `name` (a template or a dependency)."""
    return pathlib.Path(importlib.util.find_spec(name).origin).read_text()


def _without_stub_import(text: str, name: str) -> str:
    lines = text.splitlines(keepends=True)
    stubs = [i for i, line in enumerate(lines) if line.startswith(STUB_IMPORT)]
    if len(stubs) != 1:
        raise RuntimeError(f"{name} must import the plant's stubs in one line ({STUB_IMPORT} ...)")
    del lines[stubs[0]]
    return "".join(lines)


def module_source(field: FieldSource | list[str], integrator: str, num_inputs: int) -> str:
    """The module for f (a `FieldSource`, or f's expressions in X[i], U[j], T),
    `integrator` ("rk4" or "semi_implicit_euler") and `num_inputs` inputs. The plant's
    sizes are constants of the module (its ``states`` and ``inputs``), so that its loops
    compile for them (the same arithmetic bit for bit; the UR10's CII backward pass at
    50 knots takes 122 us, 147 us with the sizes read from its arrays)."""
    if not isinstance(field, FieldSource):
        field = FieldSource.of_expressions(field)
    if integrator not in STEPS:
        raise ValueError(f"integrator must be one of {tuple(STEPS)}, got integrator={integrator!r}")
    plant = (_HEADER.replace("{preamble}", field.preamble).replace("{assignments}", field.body)
             .replace("{extra}", field.extra).replace("{num_states}", str(int(field.num_states)))
             .replace("{num_inputs}", str(int(num_inputs))))
    integrators, loops = (_without_stub_import(_module_text(name), name) for name in _TEMPLATES)
    return f"{plant}\n\n{integrators}\n\nstep = {STEPS[integrator]}\n\n\n{loops}"


_LOADED: dict[str, object] = {}


def as_contiguous(values) -> np.ndarray:
    """A C-contiguous, writable float64 array: the one layout the loops are compiled for
    (another would make numba compile again, mid-run)."""
    if isinstance(values, np.ndarray) and values.dtype == np.float64 and values.flags.c_contiguous \
            and values.flags.writeable:
        return values
    return np.require(values, dtype=np.float64, requirements=["C", "W"])


_array = as_contiguous


class CompiledLoops:
    """The loops of a compiled module (the `cofc_drake.kernels.python.PythonLoops`
    interface), taking any float arrays (each passed to the machine code as a
    C-contiguous float64 array). What the module lacks, or cannot settle, goes to
    `fallback`: the Jacobians of a plant without ``field_jacobian``, and a forward pass
    whose box QP the compiled method could not settle."""

    compiled = True

    def __init__(self, module, fallback):
        self._module = module
        self.fallback = fallback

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

    def sweep_forward(self, plan_x, plan_u, open_loop, closed_loop, shifted, gain, gradient, lower, upper,
                      u_min, u_max, t0: float, h: float, *, qp):
        x, u, largest, ok = self._module.sweep_forward(
            _array(plan_x), _array(plan_u), _array(open_loop), _array(closed_loop), _array(shifted),
            _array(gain), _array(gradient), _array(lower), _array(upper), _array(u_min), _array(u_max),
            float(t0), float(h))
        if ok:
            return x, u, largest, True
        # a QP the compiled method could not settle, or a value that is not finite: the
        # numpy pass decides (with `qp`, and finding the same non-finite value if there is one)
        return self.fallback.sweep_forward(plan_x, plan_u, open_loop, closed_loop, shifted, gain, gradient,
                                           lower, upper, u_min, u_max, t0, h, qp=qp)

    @property
    def has_jacobians(self) -> bool:
        """Whether the plant's Jacobian is compiled (``field_jacobian``): `steps_and_jacobians`
        in machine code for either integrator, and for semi-implicit Euler `sweep_iteration`."""
        return hasattr(self._module, "field_jacobian")

    def steps_and_jacobians(self, x, u, t, h: float, *, integrator: str):
        if self.has_jacobians and integrator in _JACOBIAN_KERNELS:
            kernel = getattr(self._module, _JACOBIAN_KERNELS[integrator])
            return kernel(_array(x), _array(u), _array(t), float(h))
        return self.fallback.steps_and_jacobians(x, u, t, h, integrator=integrator)

    @property
    def has_iteration(self) -> bool:
        """Whether `sweep_iteration` runs (the plant's Jacobian compiled; it is the
        semi-implicit Euler map's, see `cofc_drake.kernels.loops.sweep_iteration`)."""
        return self.has_jacobians

    def sweep_iteration(self, x_measured, u_measured, u_plan, t0: float, h: float, q, x_ref, w, u_ref,
                        big_r, small_r, x_bar, floor: float, mu: float, factor: float, mu_min: float,
                        mu_max: float, rounding: float, u_min, u_max):
        arrays = [_array(v) for v in (x_measured, u_measured, u_plan)]
        costs = [_array(v) for v in (q, x_ref, w, u_ref, big_r, small_r, x_bar)]
        return self._module.sweep_iteration(*arrays, float(t0), float(h), *costs, float(floor), float(mu),
                                            float(factor), float(mu_min), float(mu_max), float(rounding),
                                            _array(u_min), _array(u_max))

    def sweep_iteration_into(self, x_measured, u_measured, u_plan, t0: float, h: float, q, x_ref, w, u_ref,
                             big_r, small_r, x_bar, floor: float, mu: float, factor: float, mu_min: float,
                             mu_max: float, rounding: float, u_min, u_max, outputs, signal) -> int:
        """`sweep_iteration` into `outputs` (C-contiguous float64 arrays, as
        `cofc_drake.kernels.loops.sweep_iteration_into` takes them), raising `signal`."""
        arrays = [_array(v) for v in (x_measured, u_measured, u_plan)]
        costs = [_array(v) for v in (q, x_ref, w, u_ref, big_r, small_r, x_bar)]
        return self._module.sweep_iteration_into(
            *arrays, float(t0), float(h), *costs, float(floor), float(mu), float(factor), float(mu_min),
            float(mu_max), float(rounding), _array(u_min), _array(u_max), *outputs, signal)

    def serve_iterations(self, request, claimed, delay_ns: int, addresses, values, sizes, done, status,
                         seen: int) -> None:
        """`cofc_drake.kernels.loops.serve_iterations` (a worker thread's loop; see there)."""
        self._module.serve_iterations(request, claimed, delay_ns, addresses, values, sizes, done, status,
                                      seen)

    def value_recursion(self, a, lxx, lx, R_end, r_end):
        return self._module.value_recursion(_array(a), _array(lxx), _array(lx), _array(R_end), _array(r_end))

    def gains_rollout(self, plan_x, plan_u, du, gains, a, b, alpha: float, u_min, u_max,
                      t0: float, h: float):
        return self._module.gains_rollout(
            _array(plan_x), _array(plan_u), _array(du), _array(gains), _array(a), _array(b),
            float(alpha), _array(u_min), _array(u_max), float(t0), float(h))


def iteration_shapes(num: int, n: int, m: int) -> tuple:
    """The shapes of `sweep_iteration_into`'s outputs for `num` knots, n states and m inputs:
    x_lin, x, u, H, G, g, R, r, [status, cost, mu], A, B, l_x, l_u, phi_x."""
    return ((num + 1, n), (num + 1, n), (num, m), (num, m, m), (num, m, n), (num, m), (num + 1, n, n),
            (num + 1, n), (3,), (num, n, n), (num, n, m), (num, n), (num, m), (n,))


def _point(at, n: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """The (x, u) of a warm-up: `at`, or zeros when None."""
    if at is None:
        return np.zeros(n), np.zeros(m)
    return np.asarray(at[0], dtype=float).copy(), np.asarray(at[1], dtype=float).copy()


def _warm_up(module, n: int, m: int, integrator: str, at=None) -> None:
    """Compiles (or loads) every kernel of a compiled module that `integrator` uses, for
    float64 arrays, by calling it at the state and input `at` (x (n,), u (m,); zeros when
    None), where f must be defined: a plant singular at the origin is compiled at its x0."""
    x0, u0 = _point(at, n, m)
    x, u = np.tile(x0, (3, 1)), np.tile(u0, (2, 1))
    module.step(x[0], u[0], 0.0, 0.01, np.empty(n))  # on its own too, as Python calls it (not only inlined)
    module.rollout(x[0], u, 0.0, 0.01)
    if m == 1:
        module.sweep_forward_single_input(x, u, np.zeros((2, n)), np.zeros(2), np.ones(2), -np.ones(2),
                                          np.ones(2), -1.0, 1.0, 0.0, 0.01)
    module.gains_rollout(x, u, u, np.zeros((2, m, n)), np.zeros((2, n, n)), np.zeros((2, n, m)), 1.0,
                         -np.ones(m), np.ones(m), 0.0, 0.01)
    module.value_recursion(np.zeros((2, n, n)), np.zeros((2, n, n)), np.zeros((2, n)), np.eye(n), np.zeros(n))
    if m > 1:
        eye = np.broadcast_to(np.eye(m), (2, m, m)).copy()
        module.sweep_forward(x, u, np.full((2, m), 2.0), np.zeros((2, m, n)), eye, np.zeros((2, m, n)),
                             -2.0 * np.ones((2, m)), -np.ones((2, m)), np.ones((2, m)), -np.ones(m),
                             np.ones(m), 0.0, 0.01)
    if hasattr(module, "field_jacobian"):
        getattr(module, _JACOBIAN_KERNELS[integrator])(x[:2], u, np.zeros(2), 0.01)
    if hasattr(module, "field_jacobian") and integrator == "semi_implicit_euler":
        zero_n, zero_m = np.zeros(n), np.zeros(m)
        args = (x0, u0, u, 0.01, 0.01, np.eye(n), x0, np.eye(m), zero_m, np.eye(n), x0,
                zero_n, 1e-6, 1e-6, 4.0, 1e-9, 1e6, 1e-12, -np.ones(m), np.ones(m))
        module.sweep_iteration(*args)
        outputs = [np.empty(shape) for shape in iteration_shapes(2, n, m)]
        module.sweep_iteration_into(*args, *outputs, new_signal())
        stopped, words = np.full(1, -1, dtype=np.int32), np.zeros(1, dtype=np.int32)
        module.serve_iterations(stopped, words.copy(), 0, np.zeros(27, dtype=np.int64),  # returns at once
                                np.zeros(8), np.zeros(3, dtype=np.int64), words, np.zeros(1, dtype=np.int64),
                                0)


def load_kernels(field: FieldSource | list[str], integrator: str, num_inputs: int, *,
                 jacobian_texts: list[str] | None = None, fallback=None, at=None) -> CompiledLoops | None:
    """The loops of `module_source`, compiled (or loaded from the cache) and run once here at
    the state and input `at` ((x, u), where f is defined; zeros when None), as
    `CompiledLoops` over `fallback` (a `PythonLoops`), or None, with a warning that says
    why (and at which state and input the first call failed), when numba cannot compile them.
    A `field` given as f's expressions comes with its Jacobian's, if any, as `jacobian_texts`
    (`FieldSource.of_expressions`)."""
    if not isinstance(field, FieldSource):
        try:
            field = FieldSource.of_expressions(field, jacobian_texts)
        except ValueError as error:  # an expression that does not parse
            _unavailable(error, stacklevel=3)
            return None
    source = module_source(field, integrator, num_inputs)
    # numba's cache does not see a change in the functions a module calls: the kernels'
    # own sources are part of the name, so that a new version compiles afresh
    dependencies = "".join(_module_text(name) for name in _DEPENDENCIES)
    digest = hashlib.sha256((_VERSION + source + dependencies).encode()).hexdigest()[:20]
    if digest not in _LOADED:
        _LOADED[digest] = _compiled_module(f"cofc_drake_compiled_{digest}", source, field.num_states,
                                           num_inputs, integrator, at)
    module = _LOADED[digest]
    return None if module is None else CompiledLoops(module, fallback)


def _compiled_module(name: str, source: str, num_states: int, num_inputs: int, integrator: str, at=None):
    directory = cache_directory()
    try:
        require_private(directory)
        directory.mkdir(mode=0o700, parents=True, exist_ok=True)
        path = directory / f"{name}.py"
        if not path.exists() or path.read_text() != source:
            write_text_atomically(path, source)
        with interrupted_writes_removed(directory / "__pycache__", PACKAGE_CACHE):
            spec = importlib.util.spec_from_file_location(name, path)
            module = importlib.util.module_from_spec(spec)
            sys.modules[name] = module  # numba's cache locates functions through their module
            spec.loader.exec_module(module)
            try:
                _warm_up(module, num_states, num_inputs, integrator, at)
            except (ArithmeticError, ValueError) as error:  # f is not defined there: say where
                x, u = _point(at, num_states, num_inputs)
                raise type(error)(f"{error}, evaluating f at x = {x.tolist()}, u = {u.tolist()}") from error
        return module
    except Exception as error:  # no numba, an unwritable cache, an expression numba rejects
        _unavailable(error, stacklevel=4)
        return None


def _unavailable(error: Exception, *, stacklevel: int) -> None:
    """Warns, at the caller of `load_kernels` (`stacklevel` counted from here), that `error`
    leaves the Python loops in use."""
    warnings.warn(f"the compiled loops are not available ({type(error).__name__}: {error}); "
                  "using the Python loops", RuntimeWarning, stacklevel=stacklevel)
