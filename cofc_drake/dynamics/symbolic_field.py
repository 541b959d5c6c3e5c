"""A fast path for systems with Expression support: f and its Jacobian compiled to numpy.

The system's own DoCalcTimeDerivatives is evaluated once on symbolic state,
input and time; Drake's `Jacobian` differentiates the result, and both are
turned into Python functions, one evaluating a single point with `math`, one
evaluating many points at once with numpy. No derivative is written by hand and
nothing is approximated: the functions compute the same expressions Drake built.

Systems without Expression support, or whose expressions are too large to be
worth compiling (a MultibodyPlant's M(q)^-1 u, say), use the AutoDiffXd path.
"""

from __future__ import annotations

import math
import re

import numpy as np
from pydrake.symbolic import Expression, Jacobian, MakeVectorVariable, Variable

_MAX_EXPRESSION_CHARS = 200_000

_VECTOR_NAMESPACE = {
    "sin": np.sin, "cos": np.cos, "tan": np.tan, "asin": np.arcsin, "acos": np.arccos,
    "atan": np.arctan, "atan2": np.arctan2, "sinh": np.sinh, "cosh": np.cosh, "tanh": np.tanh,
    "exp": np.exp, "log": np.log, "sqrt": np.sqrt, "pow": np.power, "abs": np.abs,
    "min": np.minimum, "max": np.maximum, "ceil": np.ceil, "floor": np.floor,
    "if_then_else": np.where,
}
_SCALAR_NAMESPACE = {
    "sin": math.sin, "cos": math.cos, "tan": math.tan, "asin": math.asin, "acos": math.acos,
    "atan": math.atan, "atan2": math.atan2, "sinh": math.sinh, "cosh": math.cosh,
    "tanh": math.tanh, "exp": math.exp, "log": math.log, "sqrt": math.sqrt, "pow": pow,
    "abs": abs, "min": min, "max": max, "ceil": math.ceil, "floor": math.floor,
    "if_then_else": lambda c, a, b: a if c else b,
}
_ALLOWED = re.compile(r"^[\w\s\.\+\-\*/\(\),<>=!&|\[\]]*$")


class SymbolicVectorField:
    """f(x, u, t) of a float System and its Jacobian [f_x, f_u], compiled from Expressions.

    Args:
        system: The float system; must support ToSymbolic.
        input_port_index: Index of the control input.
        context: Float context whose numeric parameters are used.

    Raises:
        ValueError: if the system cannot be converted or its expressions are
            too large or use a function this compiler does not know.
    """

    def __init__(self, system, *, input_port_index: int, context):
        try:
            symbolic = system.ToSymbolic()
        except RuntimeError as error:
            raise ValueError("system does not support Expression scalars") from error
        sym_context = symbolic.CreateDefaultContext()
        for i in range(context.num_numeric_parameter_groups()):
            sym_context.get_mutable_numeric_parameter(i).SetFromVector(
                context.get_numeric_parameter(i).CopyToVector())
        n = context.num_continuous_states()
        m = system.get_input_port(input_port_index).size()
        x = MakeVectorVariable(n, "cofcx")
        u = MakeVectorVariable(m, "cofcu")
        t = Variable("cofct")
        sym_context.SetTime(Expression(t))
        sym_context.SetContinuousState(x)
        symbolic.get_input_port(input_port_index).FixValue(sym_context, u)
        try:
            f = symbolic.EvalTimeDerivatives(sym_context).CopyToVector()
        except RuntimeError as error:
            raise ValueError(f"symbolic evaluation failed: {error}") from error
        jac = Jacobian(f, np.concatenate([x, u]))
        f_text = [self._translate(e) for e in f]
        j_text = [self._translate(e) for e in jac.ravel()]
        if sum(map(len, f_text)) + sum(map(len, j_text)) > _MAX_EXPRESSION_CHARS:
            raise ValueError("expressions too large to compile")
        self.num_states, self.num_inputs = n, m
        self.f_texts = f_text  # f's expressions in X[i], U[j], T (`cofc_drake.kernels.compiler`)
        self.jacobian_texts = j_text  # [f_x, f_u]'s, row by row (n rows of n + m)
        self._f_scalar = self._compile(f_text, _SCALAR_NAMESPACE)
        self._f_vector = self._compile(f_text, _VECTOR_NAMESPACE)
        self._j_vector = self._compile(j_text, _VECTOR_NAMESPACE)

    @staticmethod
    def _translate(expression) -> str:
        text = str(expression)
        text = re.sub(r"cofcx\((\d+)\)", r"X[\1]", text)
        text = re.sub(r"cofcu\((\d+)\)", r"U[\1]", text)
        text = text.replace("cofct", "T")
        if not _ALLOWED.match(text):
            raise ValueError(f"cannot compile expression {text[:80]!r}")
        return text

    @staticmethod
    def _compile(texts, namespace):
        source = "lambda X, U, T: (" + ", ".join(texts) + ",)"
        return eval(compile(source, "<cofc_drake symbolic field>", "eval"), dict(namespace))  # noqa: S307

    def f(self, x, u, t: float = 0.0) -> np.ndarray:
        """f at one point."""
        return np.array(self._f_scalar(x.tolist(), u.tolist(), float(t)))

    def rk4_step(self, x: list, u: list, t: float, h: float) -> list:
        """One classical RK4 step on Python floats (see `DiscreteDynamics.step`)."""
        f = self._f_scalar
        half = 0.5 * h
        k1 = f(x, u, t)
        k2 = f([a + half * b for a, b in zip(x, k1, strict=True)], u, t + half)
        k3 = f([a + half * b for a, b in zip(x, k2, strict=True)], u, t + half)
        k4 = f([a + h * b for a, b in zip(x, k3, strict=True)], u, t + h)
        sixth = h / 6.0
        return [a + sixth * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4, strict=True)]

    def f_many(self, x: np.ndarray, u: np.ndarray, t: np.ndarray) -> np.ndarray:
        """f at K points: x (K, n), u (K, m), t (K,) -> (K, n)."""
        return self._columns(self._f_vector(x.T, u.T, t), len(x))

    def jacobian_many(self, x: np.ndarray, u: np.ndarray, t: np.ndarray) -> np.ndarray:
        """[f_x, f_u] at K points -> (K, n, n + m)."""
        k = len(x)
        flat = self._columns(self._j_vector(x.T, u.T, t), k)
        return flat.reshape(k, self.num_states, self.num_states + self.num_inputs)

    @staticmethod
    def _columns(values, k: int) -> np.ndarray:
        """(K, len(values)) from per-entry results, constants broadcast over the K points."""
        out = np.empty((k, len(values)))
        for i, value in enumerate(values):
            out[:, i] = value
        return out
