"""Costs of the optimal-control problem (1) with exact first and second derivatives.

A running cost works on all knots at once: x (N, n), u (N, m), t (N,). The
solver multiplies it by the step h (rectangle rule, consistent with the
zero-order-hold input). A terminal cost works on one state x (n,).

Any object with the same methods can be used: ``value`` and ``derivatives``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cofc_drake._validation import as_vector, as_weight_matrix


@dataclasses.dataclass
class RunningCostDerivatives:
    """Per-knot derivatives of L: lx (N, n), lu (N, m), lxx (N, n, n), lux (N, m, n), luu (N, m, m)."""

    lx: np.ndarray
    lu: np.ndarray
    lxx: np.ndarray
    lux: np.ndarray
    luu: np.ndarray


class QuadraticRunningCost:
    """L(x, u) = 1/2 (x - x_ref)' Wx (x - x_ref) + 1/2 (u - u_ref)' Wu (u - u_ref).

    Args:
        state_weight: Wx, (n, n) or its diagonal; zero when omitted.
        input_weight: Wu, (m, m) or its diagonal; zero when omitted.
        num_states: n; when omitted, taken from the weights or references given,
            else from the problem the cost is passed to (`sized_for`).
        num_inputs: m; likewise.
        state_reference: x_ref (default zero).
        input_reference: u_ref (default zero).

    Raises:
        ValueError: naming the argument whose size disagrees with n or m.
    """

    def __init__(self, *, num_states: int | None = None, num_inputs: int | None = None,
                 state_weight=None, input_weight=None, state_reference=None, input_reference=None):
        self._arguments = dict(state_weight=state_weight, input_weight=input_weight,
                               state_reference=state_reference, input_reference=input_reference)
        n = _size("num_states", num_states, state_weight, state_reference)
        m = _size("num_inputs", num_inputs, input_weight, input_reference)
        self._unsized = n is None or m is None
        if self._unsized:  # sizes come from the problem; until then the cost is a template
            self.state_weight = self.input_weight = None
            self.state_reference = self.input_reference = None
            return
        n, m = int(n), int(m)
        self.state_weight = as_weight_matrix(
            "state_weight", np.zeros((n, n)) if state_weight is None else state_weight, n)
        self.input_weight = as_weight_matrix(
            "input_weight", np.zeros((m, m)) if input_weight is None else input_weight, m)
        self.state_reference = as_vector(
            "state_reference", np.zeros(n) if state_reference is None else state_reference, n)
        self.input_reference = as_vector(
            "input_reference", np.zeros(m) if input_reference is None else input_reference, m)

    def sized_for(self, num_states: int, num_inputs: int) -> QuadraticRunningCost:
        """This cost with the sizes of a problem's system (itself when already sized)."""
        if not self._unsized:
            return self
        return QuadraticRunningCost(num_states=num_states, num_inputs=num_inputs, **self._arguments)

    def value(self, x: np.ndarray, u: np.ndarray, t: np.ndarray) -> np.ndarray:
        ex = x - self.state_reference
        eu = u - self.input_reference
        return 0.5 * (np.sum((ex @ self.state_weight) * ex, axis=1)
                      + np.sum((eu @ self.input_weight) * eu, axis=1))

    def derivatives(self, x: np.ndarray, u: np.ndarray, t: np.ndarray) -> RunningCostDerivatives:
        num_knots, n = x.shape
        m = u.shape[1]
        return RunningCostDerivatives(
            lx=(x - self.state_reference) @ self.state_weight,
            lu=(u - self.input_reference) @ self.input_weight,
            lxx=np.broadcast_to(self.state_weight, (num_knots, n, n)),
            lux=np.zeros((num_knots, m, n)),
            luu=np.broadcast_to(self.input_weight, (num_knots, m, m)),
        )

    def describe(self) -> dict:
        return {"type": "quadratic_running", "state_weight": self.state_weight.tolist(),
                "input_weight": self.input_weight.tolist(),
                "state_reference": self.state_reference.tolist(),
                "input_reference": self.input_reference.tolist()}


def _size(name: str, given, weight, reference) -> int | None:
    """The size a weight or reference implies, checked against the one given."""
    implied = None
    if weight is not None:
        shape = np.shape(weight)
        implied = shape[0] if len(shape) else None
    if implied is None and reference is not None:
        shape = np.shape(reference)
        implied = shape[0] if len(shape) else 1
    if given is None:
        return implied
    if int(given) < 1:
        raise ValueError(f"{name} must be >= 1, got {name}={given!r}")
    return int(given)


class QuadraticTerminalCost:
    """phi(x) = 1/2 (x - x_target)' W (x - x_target).

    The paper's (26) writes ||x(T) - xB||^2_Wx without the 1/2: pass W = 2 Wx.

    Args:
        weight: W, (n, n) or its diagonal.
        target: x_target (default zero).
    """

    def __init__(self, *, weight, target=None):
        weight = np.asarray(weight, dtype=float)
        n = weight.shape[0] if weight.ndim else 1
        self.weight = as_weight_matrix("weight", weight, n)
        self.target = as_vector("target", np.zeros(n) if target is None else target, n)

    def value(self, x: np.ndarray) -> float:
        e = x - self.target
        return float(0.5 * e @ self.weight @ e)

    def derivatives(self, x: np.ndarray):
        """Returns (phi_x, phi_xx)."""
        return (x - self.target) @ self.weight, self.weight.copy()

    def describe(self) -> dict:
        return {"type": "quadratic_terminal", "weight": self.weight.tolist(),
                "target": self.target.tolist()}


class QuadraticCostToGo:
    """phi(x) = r' (x - x_bar) + 1/2 (x - x_bar)' R (x - x_bar): the cost-to-go that the
    co-state ansatz (10), lambda = R dx + r, implies around a plan's state x_bar.

    Used as the terminal cost of a capped horizon, with R, r, x_bar of the offline
    solution at the cap's knot.
    """

    def __init__(self, *, R, r, x_bar):
        n = len(x_bar)
        self.R = as_weight_matrix("R", 0.5 * (np.asarray(R) + np.asarray(R).T), n)
        self.r = as_vector("r", r, n)
        self.x_bar = as_vector("x_bar", x_bar, n)

    @classmethod
    def trusted(cls, *, R: np.ndarray, r: np.ndarray, x_bar: np.ndarray) -> QuadraticCostToGo:
        """The same without the checks, for values already checked (CII checks a solution's
        R stack once, then builds one of these per step)."""
        cost = cls.__new__(cls)
        cost.R, cost.r, cost.x_bar = 0.5 * (R + R.T), r, x_bar
        return cost

    def value(self, x: np.ndarray) -> float:
        e = x - self.x_bar
        return float(self.r @ e + 0.5 * e @ self.R @ e)

    def derivatives(self, x: np.ndarray):
        return self.r + self.R @ (x - self.x_bar), self.R.copy()
